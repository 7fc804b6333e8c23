"""Linear time-varying MPC tracking of a reference, solved by OSQP through Drake.

At every control sample k the `MpcController` measures x and solves, over N steps of
the linearization (A_t, B_t) of the discrete model about the reference,

    min   sum_{j=0}^{N-1} (dx_j' Q dx_j + du_j' R du_j) + dx_N' P_T dx_N
    s.t.  dx_0 = x - x_ref[k],   dx_{j+1} = A_{k+j} dx_j + B_{k+j} du_j,
          du_j = v_b for every step j of move block b            (move blocking)
          u_min <= u_ref[k+j] + du_j <= u_max    for j = 0 .. N-1 (optional)
          x_min <= x_ref[k+j] + dx_j <= x_max    at the block ends j (optional)

and applies u = u_ref[k] + du_0, projected onto the input bounds. Samples beyond the
last are held at it. P_T is by default the TVLQR cost-to-go P_{k+N} of the same Q and R,
so that without active constraints or blocking the law is the TVLQR law;
``terminal="Q"`` uses Q (the report's choice), or a 4x4 matrix may be given.

How it is made fast:

- *Condensing.* The states are eliminated: the QP has only the nb block inputs,
  ``min 0.5 v' H_k v + (F_k dx_0)' v`` with box bounds.
- *Move blocking.* The N inputs form nb blocks that grow geometrically along the
  horizon (`geometric_move_blocks`: 16 for N = 400). A block's input bounds are the
  intersection of its steps', so the bounds hold at every step.
- *Precomputation.* H_k and F_k depend only on the reference;
  `flexarm_drake.control.mpc_qp.condense_tracking_qp` computes them for every k at
  once. Per period the controller updates the coefficients of a `MathematicalProgram`
  built once and calls `OsqpSolver`, warm-started with the previous plan.
- *Scaling.* The variables are scaled so that OSQP's Hessian has a unit diagonal: with
  R = 1e-4 the raw entries span decades and OSQP otherwise stalls.
- *The unconstrained minimizer first.* Without state bounds each solve first forms
  w* = -H_k^-1 F_k dx_0 (a precomputed gain): when it meets the input box it is the
  QP's solution, exactly, and OSQP is not called.

If a solve fails (infeasible state bounds, iteration limit, ...) the controller applies
the previous plan's input (u_ref where no plan covers it), clipped to the bounds,
counts the event and keeps the plan; it never outputs NaN. Every solve is recorded on
the "solve_record" output port (`records_from_log` reads the log: `MpcSolveRecords`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from pydrake.solvers import (
    BoundingBoxConstraint,
    LinearConstraint,
    MathematicalProgram,
    OsqpSolver,
    QuadraticCost,
    SolverOptions,
)
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import Demultiplexer, ZeroOrderHold

from flexarm_drake.checks import check_bounds_pair, check_control_period
from flexarm_drake.control.mpc_qp import (
    DEFAULT_HORIZON,
    CondensedTrackingQp,
    block_end_maps,
    block_input_bounds,
    block_reference_extrema,
    condense_tracking_qp,
)
from flexarm_drake.control.tracking_problem import ReferenceLike
from flexarm_drake.model.dynamics import NUM_STATES
from flexarm_drake.systems.mpc_records import (
    RECORD_FIELDS,
    UNCONSTRAINED_OPTIMUM,
    MpcSolveRecords,
    records_from_log,
)
from flexarm_drake.systems.signals import sample_index

# Block boxes kept for this many input bounds (a campaign's draws each bring theirs).
_BOX_MEMO = 8
__all__ = [
    "RECORD_FIELDS",
    "UNCONSTRAINED_OPTIMUM",
    "MpcController",
    "MpcLaw",
    "MpcSolveRecords",
    "default_solver_options",
    "records_from_log",
]

# OSQP's status_val of a solved problem (osqp/include/constants.h).
OSQP_SOLVED = 1


def default_solver_options() -> SolverOptions:
    """OSQP options: tolerances 1e-6, quiet, at most 4,000 iterations, no polishing."""
    options = SolverOptions()
    solver_id = OsqpSolver.id()
    options.SetOption(solver_id, "eps_abs", 1e-6)
    options.SetOption(solver_id, "eps_rel", 1e-6)
    # Polishing off: OSQP 1.0 prints a line whenever it finds nothing to polish (no
    # active bound), whatever "verbose" says; the tolerances above give the accuracy.
    options.SetOption(solver_id, "polishing", 0)
    options.SetOption(solver_id, "verbose", 0)
    options.SetOption(solver_id, "max_iter", 4000)
    return options


class MpcLaw(LeafSystem):
    """The MPC law without memory: one solve from the measurement and the last plan.

    The Python part of `MpcController` (use that: it checks the arguments, named as
    there). Ports: inputs "measured_state" (4), "u_bounds" (2) and "plan" (1 + nb, as
    `MpcController` holds it); output "step" (1 + 8 + 1 + nb): [u, the solve record
    (`RECORD_FIELDS`), the plan to hold next].
    """

    def __init__(
        self,
        condensed: CondensedTrackingQp,
        *,
        x_bounds: tuple[ArrayLike, ArrayLike] | None = None,
        control_period: float | None = None,
        solver_options: SolverOptions | None = None,
    ):
        LeafSystem.__init__(self)
        self._x_bounds = check_bounds_pair(x_bounds, "x_bounds", NUM_STATES)
        self._data = condensed
        reference = self._data.reference
        self._dt = reference.dt
        self._num_samples = reference.num_steps
        self._samples_per_solve = check_control_period(control_period, self._dt)
        self._x_ref = np.ascontiguousarray(reference.x_ref.T)
        self._u_ref = np.ascontiguousarray(reference.u_ref[0])
        self._block_lengths = np.asarray(self._data.block_lengths)
        self._block_starts = self._data.block_starts
        self._block_end_steps = self._block_starts + self._block_lengths
        # _shifted_blocks[s, b]: the block of a plan made s samples ago that covers the
        # start of block b now (the last block beyond the plan's horizon).
        shifts = np.arange(self._data.horizon + 1)[:, None]
        self._shifted_blocks = self._data.block_of_step[
            np.minimum(shifts + self._block_starts[None, :], self._data.horizon - 1)
        ]
        self._block_u_ref_max, self._block_u_ref_min = block_reference_extrema(
            self._data.u_ref_extended, self._block_starts, self._block_lengths, self._num_samples
        )
        self._solver = OsqpSolver()
        self._solver_options = (
            default_solver_options() if solver_options is None else solver_options
        )
        self._build_programs()
        self._boxes: dict = {}

        self.set_name("mpc_controller")
        num_blocks = self._data.num_blocks
        self._measured_state = self.DeclareVectorInputPort(
            "measured_state", BasicVector(NUM_STATES)
        )
        self._u_bounds = self.DeclareVectorInputPort("u_bounds", BasicVector(2))
        self._plan = self.DeclareVectorInputPort("plan", BasicVector(1 + num_blocks))
        self.DeclareVectorOutputPort(
            "step",
            BasicVector(1 + len(RECORD_FIELDS) + 1 + num_blocks),
            self._calc_step,
            prerequisites_of_calc={
                self.time_ticket(),
                self.input_port_ticket(self._measured_state.get_index()),
                self.input_port_ticket(self._plan.get_index()),
                self.input_port_ticket(self._u_bounds.get_index()),
            },
        )

    # -- construction helpers ---------------------------------------------------------

    def input_bounds(self, context: Context) -> tuple[float, float]:
        """(u_min, u_max) at the "u_bounds" port (infinite when it is not connected)."""
        if not self._u_bounds.HasValue(context):
            return (-math.inf, math.inf)
        values = self._u_bounds.Eval(context)
        return float(values[0]), float(values[1])

    def check_u_bounds(self, bounds: tuple[float, float]) -> None:
        """Raise ValueError if a move block cannot keep u within ``bounds`` somewhere."""
        u_min, u_max = bounds  # u_min < u_max: the caller checked them
        empty = np.nonzero(
            np.any(u_min - self._block_u_ref_min > u_max - self._block_u_ref_max, axis=1)
        )[0]
        if empty.size:
            raise ValueError(
                f"u_bounds {tuple(bounds)} cannot be met by a move block of the horizon "
                f"starting at sample {empty[0]}: u_ref varies by more than "
                "u_max - u_min within the block (use shorter blocks or wider bounds)"
            )

    def _build_programs(self) -> None:
        """The QPs, built once: without and with the input box; solves only update them."""
        self._scratch_lock = threading.Lock()
        num_blocks = self._data.num_blocks
        self._programs = {}
        for boxed in (False, True):
            prog = MathematicalProgram()
            v = prog.NewContinuousVariables(num_blocks, "v")
            cost = prog.AddQuadraticCost(
                self._data.hessians[0], np.zeros(num_blocks), v, is_convex=True
            ).evaluator()
            box = None
            if boxed:
                box = prog.AddBoundingBoxConstraint(
                    -np.inf * np.ones(num_blocks), np.inf * np.ones(num_blocks), v
                ).evaluator()
            state_constraint = None
            if self._x_bounds is not None:
                rows = NUM_STATES * num_blocks
                state_constraint = prog.AddLinearConstraint(
                    np.zeros((rows, num_blocks)),
                    -np.inf * np.ones(rows),
                    np.inf * np.ones(rows),
                    v,
                ).evaluator()
            self._programs[boxed] = _Program(prog, v, cost, box, state_constraint)

    # -- accessors ------------------------------------------------------------------

    @property
    def condensed(self) -> CondensedTrackingQp:
        """The precomputed QP data."""
        return self._data

    @property
    def dt(self) -> float:
        return self._dt

    # -- the law ----------------------------------------------------------------------

    def _planned_deviation(self, plan: np.ndarray, k: int) -> float:
        """du of the held plan for sample k (0, i.e. u_ref, where no plan covers it)."""
        offset = k - (int(plan[0]) - 1)
        if plan[0] < 1 or offset < 0 or offset >= self._data.horizon:
            return 0.0
        return float(plan[1 + self._data.block_of_step[offset]])

    def _initial_guess(self, plan: np.ndarray, k: int) -> np.ndarray | None:
        """The held plan shifted to start at k, at the block starts, scaled."""
        if plan[0] < 1:
            return None
        shift = min(max(k - (int(plan[0]) - 1), 0), self._data.horizon)
        return plan[1:][self._shifted_blocks[shift]] / self._data.variable_scales[k]

    def _calc_step(self, context, output) -> None:
        k = sample_index(context.get_time(), self._dt, self._num_samples)
        x = self._measured_state.Eval(context)
        plan = self._plan.Eval(context)
        u_min, u_max = self.input_bounds(context)
        record = [0.0, math.nan, math.nan, -1.0, 0.0, 0.0, math.nan, math.nan]
        new_plan = plan
        if not (
            math.isfinite(x[0])
            and math.isfinite(x[1])
            and math.isfinite(x[2])
            and math.isfinite(x[3])
        ):
            # A non-finite measurement cannot be fed to the QP: fall back.
            record[5] = 1.0
            u = float(self._u_ref[k]) + self._planned_deviation(plan, k)
        elif k % self._samples_per_solve == 0 or plan[0] < 1:
            box = self._block_box(u_min, u_max)
            u, solution = self._solve(k, x, plan, (u_min, u_max), record, box)
            if solution is not None:
                new_plan = np.concatenate([[k + 1.0], solution])
        else:
            u = float(self._u_ref[k]) + self._planned_deviation(plan, k)
        u = min(max(u, u_min), u_max)
        record[7] = u
        output.SetFromVector(np.concatenate([[u], record, new_plan]))

    def _block_box(self, u_min: float, u_max: float):
        """The box of the scaled block inputs for every start k, for the bounds given.

        Block b's box is the intersection over its steps j of
        u_min - u_ref[k + j] <= v_b <= u_max - u_ref[k + j]; None when unbounded.
        A pure function of the bounds, memoized (`_BOX_MEMO` entries): the bounds reach
        the law through an input port, which Drake re-evaluates every step, while the
        box costs O(TT N) to compute.
        """
        key = (u_min, u_max)
        box = self._boxes.get(key)
        if box is None and key not in self._boxes:
            if math.isfinite(u_min) or math.isfinite(u_max):
                data = self._data
                lower, upper = block_input_bounds(
                    data.u_ref_extended,
                    u_min,
                    u_max,
                    data.block_of_step,
                    data.num_blocks,
                    data.horizon,
                    self._num_samples,
                )
                box = (lower / data.variable_scales, upper / data.variable_scales)
            with self._scratch_lock:  # Contexts may be simulated in several threads
                if len(self._boxes) >= _BOX_MEMO:
                    self._boxes.pop(next(iter(self._boxes)))
                self._boxes[key] = box
        return box

    def _solve(self, k: int, x: np.ndarray, plan: np.ndarray, bounds, record: list, box):
        """Solve the QP of sample k; returns (u before clipping, the block inputs or None).

        Without state bounds, the minimizer of the QP without bounds is tried first: when
        it meets the input box it is the solution (the QP is convex), exactly, and OSQP
        is not called (status `UNCONSTRAINED_OPTIMUM`). Otherwise OSQP solves the QP.
        """
        data = self._data
        u_min, u_max = bounds
        bounded = box is not None
        program = self._programs[bounded]
        dx = x - self._x_ref[k]
        start = time.perf_counter()
        if program.state_constraint is None:
            free = data.unconstrained_gains[k] @ dx
            if not bounded or ((box[0][k] <= free).all() and (free <= box[1][k]).all()):
                solution = free * data.variable_scales[k]
                elapsed = time.perf_counter() - start
                record[0:5] = (1.0, elapsed, 0.0, 0.0, float(UNCONSTRAINED_OPTIMUM))
                u = float(self._u_ref[k] + solution[0])
                if bounded:
                    record[6] = max(u - u_max, u_min - u, 0.0)
                return u, solution
        # The program is scratch space shared by every Context: filled and solved
        # under the lock, so that Contexts simulated in other threads wait.
        with self._scratch_lock:
            program.cost.UpdateCoefficients(data.hessians[k], data.linear_maps[k] @ dx, 0.0, True)
            if program.box is not None:  # the bounded program
                lower, upper = box
                program.box.set_bounds(lower[k], upper[k])
            if program.state_constraint is not None:
                self._update_state_constraint(program, k, dx)
            result = self._solver.Solve(
                program.prog, self._initial_guess(plan, k), self._solver_options
            )
        elapsed = time.perf_counter() - start
        details = result.get_solver_details()
        # The block inputs are the program's only decision variables, in order.
        solution = result.get_x_val() * data.variable_scales[k]
        record[0:5] = (1.0, elapsed, details.run_time, details.iter, details.status_val)
        if result.is_success() and np.isfinite(solution).all():
            u = float(self._u_ref[k] + solution[0])
            if bounded:
                # OSQP meets the bounds to its tolerance; record by how much it missed
                # them (the output is their projection).
                record[6] = max(u - u_max, u_min - u, 0.0)
            return u, solution
        record[5] = 1.0
        return float(self._u_ref[k]) + self._planned_deviation(plan, k), None

    def _update_state_constraint(self, program, k: int, dx: np.ndarray) -> None:
        data = self._data
        Phi, G = block_end_maps(
            data.A,
            data.B,
            k,
            data.block_of_step,
            self._block_lengths.astype(float),
            data.num_blocks,
            data.horizon,
        )
        steps = np.minimum(k + self._block_end_steps, self._num_samples - 1)
        x_ref_ends = self._x_ref[steps]  # (nb, 4)
        free = Phi @ dx  # (nb, 4)
        assert self._x_bounds is not None  # called for a QP with state bounds only
        x_min, x_max = self._x_bounds
        lower = (x_min - x_ref_ends - free).reshape(-1)
        upper = (x_max - x_ref_ends - free).reshape(-1)
        G = G.reshape(-1, data.num_blocks) * data.variable_scales[k]
        program.state_constraint.UpdateCoefficients(G, lower, upper)


def _condensed_data(condensed, reference, horizon, Q, R, terminal, move_blocks):
    """``condensed`` checked, or the QP data of the other arguments when it is None."""
    if condensed is None:
        if reference is None:
            raise ValueError("MpcController needs a reference or condensed data")
        return condense_tracking_qp(
            reference, horizon=horizon, Q=Q, R=R, terminal=terminal, move_blocks=move_blocks
        )
    if not isinstance(condensed, CondensedTrackingQp):
        raise ValueError(
            f"condensed must be a CondensedTrackingQp; got {type(condensed).__name__}"
        )
    return condensed


class MpcController(Diagram):
    """Linear time-varying MPC tracking law (see the module docstring), a Drake system.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
        Ignored when ``condensed`` is given (its reference is used).
    horizon, Q, R, terminal, move_blocks
        As for `condense_tracking_qp`.
    x_bounds : (array_like (4,), array_like (4,)), optional
        State limits (x_min, x_max), imposed on the predicted states at the block ends.
    control_period : float, optional
        Period of the solves [s], a whole multiple of the reference's dt; None means dt.
        Between solves the plan's inputs are applied open loop.
    condensed : CondensedTrackingQp, optional
        Precomputed data (shared between controllers of the same reference and
        weights); then reference, horizon, Q, R, terminal and move_blocks are ignored.
    solver_options : pydrake.solvers.SolverOptions, optional
        OSQP options; None means `default_solver_options()`.

    Raises
    ------
    ValueError
        On bad x bounds, horizon, weights (Q, terminal PSD; R PD) or control period.

    Notes
    -----
    Ports: inputs "measured_state" (4) and "u_bounds" (2: (u_min, u_max) [N m], the
    QP's input constraints; unbounded when not connected); outputs "torque" (1, direct
    feedthrough) and "solve_record" (8, `RECORD_FIELDS`). `check_u_bounds` refuses
    limits that a move block cannot meet.

    Everything that changes during a run is in the Context. The diagram holds an
    `MpcLaw` (Python, no memory: its output "step" is [u, record, next plan] for the
    sample k = round(t / dt)), a `Demultiplexer` into the ports above, and a
    `ZeroOrderHold` of period dt that holds the plan [k + 1, v_0 .. v_{nb-1}] (0: none
    yet) and feeds it back as the warm start and the fallback. The hold samples at t_k
    like the plant, so the torque applied at t_k is the solution for x[k]. The law's
    `MathematicalProgram`s are scratch space, overwritten and solved under a lock by
    every solve, so Contexts of one diagram may be simulated in several threads.
    """

    def __init__(
        self,
        reference: ReferenceLike = None,
        *,
        horizon: int = DEFAULT_HORIZON,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        terminal: str | ArrayLike = "lqr",
        move_blocks: int | Sequence[int] | None = None,
        x_bounds: tuple[ArrayLike, ArrayLike] | None = None,
        control_period: float | None = None,
        condensed: CondensedTrackingQp | None = None,
        solver_options: SolverOptions | None = None,
    ):
        Diagram.__init__(self)
        x_bounds = check_bounds_pair(x_bounds, "x_bounds", NUM_STATES)
        law = MpcLaw(
            _condensed_data(condensed, reference, horizon, Q, R, terminal, move_blocks),
            x_bounds=x_bounds,
            control_period=control_period,
            solver_options=solver_options,
        )
        builder = DiagramBuilder()
        self._law = builder.AddNamedSystem("mpc_law", law)
        num_blocks = self._law.condensed.num_blocks
        split = builder.AddNamedSystem(
            "mpc_step", Demultiplexer([1, len(RECORD_FIELDS), 1 + num_blocks])
        )
        self._plan_hold = builder.AddNamedSystem(
            "plan_hold", ZeroOrderHold(self._law.dt, 1 + num_blocks)
        )
        builder.Connect(self._law.GetOutputPort("step"), split.get_input_port())
        builder.Connect(split.get_output_port(2), self._plan_hold.get_input_port())
        builder.Connect(self._plan_hold.get_output_port(), self._law.GetInputPort("plan"))
        builder.ExportInput(self._law.GetInputPort("measured_state"), "measured_state")
        builder.ExportInput(self._law.GetInputPort("u_bounds"), "u_bounds")
        builder.ExportOutput(split.get_output_port(0), "torque")
        builder.ExportOutput(split.get_output_port(1), "solve_record")
        builder.BuildInto(self)
        self.set_name("mpc_controller")

    @property
    def law(self) -> MpcLaw:
        """The Python system that solves the QPs."""
        return self._law

    @property
    def condensed(self) -> CondensedTrackingQp:
        """The precomputed QP data."""
        return self._law.condensed

    @property
    def dt(self) -> float:
        return self._law.dt

    def get_measured_state_input_port(self) -> InputPort:
        return self.GetInputPort("measured_state")

    def get_torque_output_port(self) -> OutputPort:
        return self.GetOutputPort("torque")

    def get_solve_record_output_port(self) -> OutputPort:
        return self.GetOutputPort("solve_record")

    def check_u_bounds(self, u_bounds: tuple[float, float]) -> None:
        """Raise ValueError if a move block cannot keep u within ``u_bounds`` somewhere."""
        self._law.check_u_bounds(u_bounds)

    def last_plan(self, context: Context) -> tuple[int, np.ndarray] | None:
        """(k, du) of the plan held in ``context``: du (N,) the planned u - u_ref[k + j]."""
        hold = self.GetSubsystemContext(self._plan_hold, context)
        state = hold.get_discrete_state_vector().value()
        if state[0] < 1:
            return None
        return int(state[0]) - 1, np.repeat(state[1:], np.asarray(self.condensed.block_lengths))


@dataclasses.dataclass(frozen=True)
class _Program:
    """One QP of the controller and the handles its solves update."""

    prog: MathematicalProgram
    v: np.ndarray
    cost: QuadraticCost
    box: BoundingBoxConstraint | None
    state_constraint: LinearConstraint | None
