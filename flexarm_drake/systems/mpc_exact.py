"""The exact, unblocked MPC tracking law as a Drake system: `ExactMpcController`.

The controller of `flexarm_drake.control.exact_qp.ExactTrackingQp` (the sparse QP
without move blocking, solved by Clarabel) with the ports of `MpcController`.
"""

from __future__ import annotations

import typing

import numpy as np
from numpy.typing import ArrayLike
from pydrake.common.value import AbstractValue
from pydrake.solvers import SolverOptions
from pydrake.systems.framework import (
    BasicVector,
    Context,
    InputPort,
    OutputPort,
    ValueProducer,
)

from flexarm_drake.control.exact_qp import (
    ExactTrackingQp,
)
from flexarm_drake.control.mpc_qp import DEFAULT_HORIZON
from flexarm_drake.control.tracking_problem import ReferenceLike
from flexarm_drake.model.dynamics import NUM_INPUTS
from flexarm_drake.systems.mpc_records import RECORD_FIELDS, MpcLawBase


class MpcStep(typing.NamedTuple):
    """What `ExactMpcController` does at one sample, a pure function of the Context.

    The torque u [N m]; the new discrete state [k, du_0 .. du_{N-1}] after a successful
    solve (None keeps the stored plan); the "solve_record" output (8,).
    """

    u: float
    plan: np.ndarray | None
    record: np.ndarray


class ExactMpcController(MpcLawBase):
    """The exact (unblocked) MPC tracking law as a Drake system; see the module docstring.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon, Q, R, terminal, x_bounds, solver_options, unconstrained_first
        As for `ExactTrackingQp`.
    control_period : float, optional
        Period of the solves [s], a whole multiple of the reference's dt; None means dt.
        Between solves the plan's inputs are applied open loop.
    qp : ExactTrackingQp, optional
        The problem, shared between controllers; then the arguments above are ignored.

    Raises
    ------
    ValueError
        On bad state bounds, weights, horizon, terminal or control period, naming it.

    Notes
    -----
    The ports of `MpcController`; in "solve_record", "solver_run_time_s" holds
    Clarabel's solve time and "status" a code of `STATUS_CODES` or
    `STATUS_UNCONSTRAINED`.

    The discrete state is the last successful plan [k, du_0 .. du_{N-1}] (k = -1: none
    yet), the fallback; each sample is solved once, in a cache entry shared by the
    outputs, and a periodic update every dt stores the new plan.
    """

    def __init__(
        self,
        reference: ReferenceLike = None,
        *,
        horizon: int = DEFAULT_HORIZON,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        terminal: str | ArrayLike = "lqr",
        x_bounds: tuple[ArrayLike, ArrayLike] | None = None,
        control_period: float | None = None,
        solver_options: SolverOptions | None = None,
        unconstrained_first: bool = True,
        qp: ExactTrackingQp | None = None,
    ):
        if qp is None:
            if reference is None:
                raise ValueError("ExactMpcController needs a reference or qp")
            qp = ExactTrackingQp(
                reference,
                horizon=horizon,
                Q=Q,
                R=R,
                terminal=terminal,
                x_bounds=x_bounds,
                solver_options=solver_options,
                unconstrained_first=unconstrained_first,
            )
        elif not isinstance(qp, ExactTrackingQp):
            raise ValueError(f"qp must be an ExactTrackingQp; got {type(qp).__name__}")
        MpcLawBase.__init__(self, qp.reference, control_period, "exact_mpc_controller")
        self._qp = qp
        self._horizon = qp.horizon
        self._plan_index = self.DeclareDiscreteState(
            np.concatenate([[-1.0], np.zeros(self._horizon)])
        )
        self._step = self.DeclareCacheEntry(
            description="exact mpc step",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=self._calc_step
            ),
        )
        step_ticket = {self._step.ticket()}
        self.DeclareVectorOutputPort(
            "torque",
            BasicVector(NUM_INPUTS),
            lambda context, output: output.SetAtIndex(0, self._step.Eval(context).u),
            prerequisites_of_calc=step_ticket,
        )
        self.DeclareVectorOutputPort(
            "solve_record",
            BasicVector(len(RECORD_FIELDS)),
            lambda context, output: output.SetFromVector(self._step.Eval(context).record),
            prerequisites_of_calc=step_ticket,
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._dt, offset_sec=0.0, update=self._store_plan
        )

    @property
    def qp(self) -> ExactTrackingQp:
        """The problem this controller solves."""
        return self._qp

    def get_measured_state_input_port(self) -> InputPort:
        return self._measured_state

    def get_torque_output_port(self) -> OutputPort:
        return self.GetOutputPort("torque")

    def get_solve_record_output_port(self) -> OutputPort:
        return self.GetOutputPort("solve_record")

    def last_plan(self, context: Context) -> tuple[int, np.ndarray] | None:
        """(k, du) of the plan stored in ``context``: du (N,) the planned u - u_ref[k + j]."""
        state = context.get_discrete_state(self._plan_index).value()
        if state[0] < 0:
            return None
        return int(state[0]), state[1:].copy()

    def _planned_deviation(self, plan: np.ndarray, k: int) -> float:
        """du of the stored plan for sample k (0, i.e. u_ref, where no plan covers it)."""
        offset = k - int(plan[0])
        if plan[0] < 0 or offset < 0 or offset >= self._horizon:
            return 0.0
        return float(plan[1 + offset])

    def _solve(self, k: int, x: np.ndarray, plan: np.ndarray, bounded: bool, bounds):
        result = self._qp._solve(k, x, bounds if bounded else None)
        record = (1.0, result.solve_time_s, result.solver_time_s, result.iterations, result.status)
        return record, result.du if result.success else None

    def _calc_step(self, context, value) -> None:
        plan = context.get_discrete_state(self._plan_index).value()
        k, u, record, du = self._law_step(context, plan, plan[0] < 0)
        value.set_value(
            MpcStep(u, None if du is None else np.concatenate([[float(k)], du]), record)
        )

    def _store_plan(self, context, discrete_state) -> None:
        plan = self._step.Eval(context).plan
        if plan is not None:
            discrete_state.get_mutable_vector(self._plan_index).SetFromVector(plan)
