"""The exact, unblocked MPC tracking law as a Drake system: `ExactMpcController`.

The controller of `flexarm_drake.control.exact_qp.ExactTrackingQp` (the sparse N-step
QP without move blocking, solved by Clarabel), with the interface of `MpcController`:
inputs "measured_state" and "u_bounds", outputs "torque" and "solve_record" in the
layout of `flexarm_drake.systems.mpc.RECORD_FIELDS`.
"""

from __future__ import annotations

import math
import typing

import numpy as np
from numpy.typing import ArrayLike
from pydrake.common.value import AbstractValue
from pydrake.solvers import SolverOptions
from pydrake.systems.framework import (
    BasicVector,
    Context,
    InputPort,
    LeafSystem,
    OutputPort,
    ValueProducer,
)

from flexarm_drake.checks import check_control_period
from flexarm_drake.control.exact_qp import (
    STATUS_CODES,
    STATUS_UNCONSTRAINED,
    ExactSolution,
    ExactTrackingQp,
    default_solver_options,
)
from flexarm_drake.control.mpc_qp import DEFAULT_HORIZON
from flexarm_drake.control.tracking_problem import ReferenceLike
from flexarm_drake.model.dynamics import NUM_INPUTS, NUM_STATES
from flexarm_drake.systems.mpc import RECORD_FIELDS
from flexarm_drake.systems.signals import sample_index

__all__ = [
    "STATUS_CODES",
    "STATUS_UNCONSTRAINED",
    "ExactMpcController",
    "ExactSolution",
    "ExactTrackingQp",
    "MpcStep",
    "default_solver_options",
]


class MpcStep(typing.NamedTuple):
    """What `ExactMpcController` does at one sample, a pure function of the Context.

    Attributes
    ----------
    u : float
        The torque [N m].
    plan : numpy.ndarray or None
        The new discrete state [k, v_0 .. v_{nb-1}] after a successful solve (the block
        deviations v of the plan from sample k); None keeps the stored plan.
    record : numpy.ndarray, shape (8,)
        The "solve_record" output, in `RECORD_FIELDS` order.
    """

    u: float
    plan: np.ndarray | None
    record: np.ndarray


class ExactMpcController(LeafSystem):
    """The exact (unblocked) MPC tracking law as a Drake system; see the module docstring.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
        Ignored when ``qp`` is given (its reference is used).
    horizon, Q, R, terminal, x_bounds, solver_options, unconstrained_first
        As for `ExactTrackingQp` (ignored when ``qp`` is given).
    control_period : float, optional
        Period of the solves [s], a whole multiple of the reference's dt; None means dt.
        Between solves the plan's inputs are applied open loop.
    qp : ExactTrackingQp, optional
        The problem, shared by controllers of the same reference and weights.

    Raises
    ------
    ValueError
        On bad state bounds, weights, horizon, terminal or control period, naming it.

    Notes
    -----
    Ports: inputs "measured_state" (4) and "u_bounds" (2: (u_min, u_max) [N m],
    unbounded when not connected); outputs "torque" (1, direct feedthrough) and
    "solve_record" (8, `flexarm_drake.systems.mpc.RECORD_FIELDS`: "solver_run_time_s" holds
    Clarabel's solve time, "status" a code of `STATUS_CODES` or
    `STATUS_UNCONSTRAINED`, "iterations" 0 where no QP was solved).

    As `MpcController`: the discrete state is the last successful plan
    [k, du_0 .. du_{N-1}] (k = -1: none yet), the fallback when a solve fails (its
    input for the current sample, u_ref where no plan covers it, clipped to the
    bounds); at time t the sample k = round(t / dt) is solved once, in a cache entry
    shared by the outputs, and a periodic discrete update every dt stores the new
    plan. The output reads only the Context; the program of `ExactTrackingQp` is
    scratch space whose coefficients every solve overwrites, under a lock (Contexts of
    one diagram may be simulated in several threads at once).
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
        LeafSystem.__init__(self)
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
        self._qp = qp
        reference = qp.reference
        self._dt = reference.dt
        self._num_samples = reference.num_steps
        self._horizon = qp.horizon
        self._samples_per_solve = check_control_period(control_period, self._dt)
        self._x_ref = np.ascontiguousarray(reference.x_ref.T)
        self._u_ref = np.ascontiguousarray(reference.u_ref[0])

        self.set_name("exact_mpc_controller")
        self._plan_index = self.DeclareDiscreteState(
            np.concatenate([[-1.0], np.zeros(self._horizon)])
        )
        self._measured_state = self.DeclareVectorInputPort(
            "measured_state", BasicVector(NUM_STATES)
        )
        self._u_bounds = self.DeclareVectorInputPort("u_bounds", BasicVector(2))
        self._step = self.DeclareCacheEntry(
            description="exact mpc step",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=self._calc_step
            ),
            prerequisites_of_calc={
                self.time_ticket(),
                self.input_port_ticket(self._measured_state.get_index()),
                self.xd_ticket(),
                self.input_port_ticket(self._u_bounds.get_index()),
            },
        )
        step_ticket = {self._step.ticket()}
        self.DeclareVectorOutputPort(
            "torque", BasicVector(NUM_INPUTS), self._calc_torque, prerequisites_of_calc=step_ticket
        )
        self.DeclareVectorOutputPort(
            "solve_record",
            BasicVector(len(RECORD_FIELDS)),
            self._calc_record,
            prerequisites_of_calc=step_ticket,
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._dt, offset_sec=0.0, update=self._store_plan
        )

    # -- accessors ------------------------------------------------------------------

    @property
    def qp(self) -> ExactTrackingQp:
        """The problem this controller solves."""
        return self._qp

    @property
    def dt(self) -> float:
        return self._dt

    def get_measured_state_input_port(self) -> InputPort:
        return self._measured_state

    def get_torque_output_port(self) -> OutputPort:
        return self.GetOutputPort("torque")

    def get_solve_record_output_port(self) -> OutputPort:
        return self.GetOutputPort("solve_record")

    def input_bounds(self, context: Context) -> tuple[float, float]:
        """(u_min, u_max) at the "u_bounds" port (infinite when it is not connected)."""
        if not self._u_bounds.HasValue(context):
            return (-math.inf, math.inf)
        values = self._u_bounds.Eval(context)
        return float(values[0]), float(values[1])

    def last_plan(self, context: Context) -> tuple[int, np.ndarray] | None:
        """(k, du) of the plan stored in ``context``: du (N,) the planned u - u_ref[k + j]."""
        state = context.get_discrete_state(self._plan_index).value()
        if state[0] < 0:
            return None
        return int(state[0]), state[1:].copy()

    # -- the law ----------------------------------------------------------------------

    def _planned_deviation(self, plan: np.ndarray, k: int) -> float:
        """du of the stored plan for sample k (0, i.e. u_ref, where no plan covers it)."""
        offset = k - int(plan[0])
        if plan[0] < 0 or offset < 0 or offset >= self._horizon:
            return 0.0
        return float(plan[1 + offset])

    def _calc_step(self, context, value) -> None:
        k = sample_index(context.get_time(), self._dt, self._num_samples)
        x = np.asarray(self._measured_state.Eval(context), dtype=float)
        plan = context.get_discrete_state(self._plan_index).value()
        u_min, u_max = self.input_bounds(context)
        record = np.array([0.0, np.nan, np.nan, -1.0, 0.0, 0.0, np.nan, np.nan])
        new_plan = None
        if not np.all(np.isfinite(x)):
            # A non-finite measurement cannot be fed to the QP: fall back.
            record[5] = 1.0
            u = float(self._u_ref[k]) + self._planned_deviation(plan, k)
        elif k % self._samples_per_solve == 0 or plan[0] < 0:
            bounded = math.isfinite(u_min) or math.isfinite(u_max)
            solution = self._qp._solve(k, x, (u_min, u_max) if bounded else None)
            record[0:5] = (
                1.0,
                solution.solve_time_s,
                solution.solver_time_s,
                solution.iterations,
                solution.status,
            )
            if solution.success:
                u = float(self._u_ref[k] + solution.du[0])
                if bounded:
                    # Clarabel meets the bounds to its tolerance; record by how much it
                    # missed them (the output is their projection).
                    record[6] = max(u - u_max, u_min - u, 0.0)
                new_plan = np.concatenate([[float(k)], solution.du])
            else:
                record[5] = 1.0
                u = float(self._u_ref[k]) + self._planned_deviation(plan, k)
        else:
            u = float(self._u_ref[k]) + self._planned_deviation(plan, k)
        u = min(max(u, u_min), u_max)
        record[7] = u
        value.set_value(MpcStep(u, new_plan, record))

    def _calc_torque(self, context, output) -> None:
        output.SetAtIndex(0, self._step.Eval(context).u)

    def _calc_record(self, context, output) -> None:
        output.SetFromVector(self._step.Eval(context).record)

    def _store_plan(self, context, discrete_state) -> None:
        plan = self._step.Eval(context).plan
        if plan is not None:
            discrete_state.get_mutable_vector(self._plan_index).SetFromVector(plan)
