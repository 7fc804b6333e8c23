"""The exact, unblocked MPC tracking law: the sparse N-step QP solved by Clarabel.

`flexarm_drake.systems.mpc` condenses the tracking QP and groups its N inputs into move blocks
to make it small. This module solves the same problem without blocking, as stated in
that module's docstring,

    min   sum_{j=0}^{N-1} (dx_j' Q dx_j + du_j' R du_j) + dx_N' P_T dx_N
    s.t.  dx_0 = x - x_ref[k],   dx_{j+1} = A_{k+j} dx_j + B_{k+j} du_j,
          u_min <= u_ref[k+j] + du_j <= u_max    for j = 0 .. N-1 (optional)
          x_min <= x_ref[k+j] + dx_j <= x_max    for j = 1 .. N   (optional)

with the input bounds and the state bounds at every step, indices beyond TT - 1 held
at the last sample, and the same terminal weights (``terminal="lqr"``: the TVLQR
cost-to-go P_{k+N}). With one move block per step `MpcController` poses the identical
problem, which is how the two are tested against each other.

- `ExactTrackingQp` is the problem along a reference in sparse form: the states and
  the inputs are the variables (5 N + 4 of them), the dynamics 4 (N + 1) equality rows.
  It is ONE `MathematicalProgram`, built once: a solve for start sample k overwrites
  the coefficients of the dynamics (`UpdateCoefficients` with a sparse matrix whose
  pattern is fixed), of the terminal cost, and the bounds (`set_bounds`), then calls
  `ClarabelSolver` (an interior-point method: about 10 iterations whatever the active
  set; unscaled OSQP does not converge on this problem in 4,000, see
  `/work/shared/DRAKE_NOTES.md`). Memory is O(N) for the program and O(TT) for the
  linearization along the reference (36 doubles per sample); nothing of size TT N^2,
  unlike the condensed precompute.
- Before calling Clarabel, `ExactTrackingQp.solve` computes the *unconstrained*
  optimum of the same QP by a Riccati sweep over the horizon (microseconds) and
  returns it when it meets every bound: for a convex QP a feasible unconstrained
  minimizer is the constrained minimizer, so this is exact, not an approximation. The
  QP solver only runs when a bound would be active somewhere in the horizon (the
  saturated transients); ``unconstrained_first=False`` always calls it.
- `ExactMpcController` is the Drake LeafSystem with the interface of `MpcController`
  (inputs "measured_state" and "u_bounds", outputs "torque" and "solve_record" in the
  layout of `flexarm_drake.systems.mpc.RECORD_FIELDS`), so
  `flexarm_drake.diagrams.tracking.build_tracking_diagram` wires it and
  `flexarm_drake.systems.mpc.records_from_log` reads its records.
"""

from __future__ import annotations

import math
import threading
import time
import typing

import numpy as np
import scipy.sparse
from numba import njit
from numpy.typing import ArrayLike
from pydrake.common.value import AbstractValue
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions
from pydrake.systems.framework import (
    BasicVector,
    Context,
    InputPort,
    LeafSystem,
    OutputPort,
    ValueProducer,
)

from flexarm_drake.checks import check_bounds_pair, check_control_period, check_input_bounds
from flexarm_drake.control.mpc_qp import (
    DEFAULT_HORIZON,
    check_horizon,
    check_tracking_weights,
    extend_last,
    horizon_linearization,
)
from flexarm_drake.control.tracking_problem import (
    ReferenceLike,
    TrackingReference,
    as_tracking_reference,
)
from flexarm_drake.model.dynamics import NUM_INPUTS, NUM_STATES
from flexarm_drake.systems.mpc import RECORD_FIELDS
from flexarm_drake.systems.signals import sample_index

# Codes of the "status" record field (Clarabel reports a status name; these follow the
# signs of OSQP's status_val that `flexarm_drake.systems.mpc` records: > 0 solved).
STATUS_UNCONSTRAINED = 10  # the unconstrained optimum met every bound; no QP solve
STATUS_CODES = {
    "Solved": 1,
    "AlmostSolved": 2,
    "MaxIterations": -2,
    "PrimalInfeasible": -3,
    "DualInfeasible": -4,
    "AlmostPrimalInfeasible": -5,
    "AlmostDualInfeasible": -6,
    "MaxTime": -7,
    "NumericalError": -8,
    "InsufficientProgress": -9,
}
STATUS_OTHER = -10  # any other status name
# Clarabel's absolute and relative duality-gap tolerances (see default_solver_options).
GAP_TOLERANCE = 1e-11


def default_solver_options() -> SolverOptions:
    """Clarabel options of the exact MPC (quiet, at most 100 iterations).

    The duality-gap tolerances are 1e-11 (Clarabel's default 1e-8): the gap is relative
    to the objective, some 1e5 in a saturated transient, while with R = 1e-4 the cost
    is nearly flat along the inputs, so the default leaves the first input off by up
    to 0.2 N m (measured on the 0.4 transient; 1e-11 brings that below 1e-3 N m for
    one or two more iterations, 9-12 in all). Iterative refinement of the KKT solves is
    off: it took about 60 % of the solve time here (7-10 ms per solve instead of 17-19
    ms, 400 steps, measured under load), and the first input it changes by 5e-12 N m.
    """
    options = SolverOptions()
    solver_id = ClarabelSolver.id()
    options.SetOption(solver_id, "verbose", False)
    options.SetOption(solver_id, "max_iter", 100)
    options.SetOption(solver_id, "tol_gap_abs", GAP_TOLERANCE)
    options.SetOption(solver_id, "tol_gap_rel", GAP_TOLERANCE)
    options.SetOption(solver_id, "iterative_refinement_enable", False)
    return options


@njit(cache=True)
def _unconstrained_plan(A, b, Q, r, P_T, k, N, dx0):
    """The unconstrained optimum of the QP from start k: du (N,), dx (N + 1, 4).

    Backward Riccati sweep from P_N = P_T over A[k + j], b[k + j] (the arrays are the
    reference's linearization extended by N samples), then the forward rollout of
    du_j = K_j dx_j, K_j = -(r + b'P b)^-1 b' P A.
    """
    gains = np.empty((N, 4))
    P = P_T.copy()
    Pb = np.empty(4)
    PA = np.empty((4, 4))
    P_next = np.empty((4, 4))
    for j in range(N - 1, -1, -1):
        a = A[k + j]
        bj = b[k + j]
        for i in range(4):
            Pb[i] = P[i, 0] * bj[0] + P[i, 1] * bj[1] + P[i, 2] * bj[2] + P[i, 3] * bj[3]
        scale = r + bj[0] * Pb[0] + bj[1] * Pb[1] + bj[2] * Pb[2] + bj[3] * Pb[3]
        for i in range(4):
            for c in range(4):
                PA[i, c] = (
                    P[i, 0] * a[0, c] + P[i, 1] * a[1, c] + P[i, 2] * a[2, c] + (P[i, 3] * a[3, c])
                )
        for c in range(4):  # K = -(b' P A) / scale
            gains[j, c] = (
                -(bj[0] * PA[0, c] + bj[1] * PA[1, c] + bj[2] * PA[2, c] + (bj[3] * PA[3, c]))
                / scale
            )
        # P <- Q + A' P (A + b K), symmetrized
        for i in range(4):
            for c in range(4):
                total = Q[i, c]
                for m in range(4):
                    closed = PA[m, c] + Pb[m] * gains[j, c]
                    total += a[m, i] * closed
                P_next[i, c] = total
        for i in range(4):
            for c in range(4):
                P[i, c] = 0.5 * (P_next[i, c] + P_next[c, i])
    du = np.empty(N)
    dx = np.empty((N + 1, 4))
    dx[0] = dx0
    for j in range(N):
        a = A[k + j]
        bj = b[k + j]
        v = (
            gains[j, 0] * dx[j, 0]
            + gains[j, 1] * dx[j, 1]
            + gains[j, 2] * dx[j, 2]
            + gains[j, 3] * dx[j, 3]
        )
        du[j] = v
        for i in range(4):
            dx[j + 1, i] = (
                a[i, 0] * dx[j, 0]
                + a[i, 1] * dx[j, 1]
                + a[i, 2] * dx[j, 2]
                + a[i, 3] * dx[j, 3]
                + bj[i] * v
            )
    return du, dx


class ExactSolution(typing.NamedTuple):
    """One solve of the exact tracking QP.

    Attributes
    ----------
    success : bool
        Whether a plan was found (Clarabel solved the QP, or the unconstrained optimum
        met every bound).
    du : numpy.ndarray, shape (N,)
        The planned deviations u - u_ref[k + j] [N m] (NaN when not successful).
    dx : numpy.ndarray, shape (N + 1, 4)
        The predicted deviations x - x_ref[k + j] (NaN when not successful).
    objective : float
        The QP's optimal value (the predicted cost of the plan).
    status : int
        `STATUS_UNCONSTRAINED`, or Clarabel's status as in `STATUS_CODES`.
    reason : str
        The status in words ("unconstrained optimum feasible", or Clarabel's name).
    iterations : int
        Clarabel's iterations (0 when it was not called).
    solve_time_s : float
        Wall time of the whole solve (coefficient updates and solver) [s].
    solver_time_s : float
        Clarabel's own solve time [s] (0 when it was not called).
    """

    success: bool
    du: np.ndarray
    dx: np.ndarray
    objective: float
    status: int
    reason: str
    iterations: int
    solve_time_s: float
    solver_time_s: float


class ExactTrackingQp:
    """The unblocked sparse MPC tracking QP along a reference (see the module docstring).

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon, Q, R, terminal
        As for `flexarm_drake.control.mpc_qp.condense_tracking_qp` (N >= 1 steps, the
        report's MPC weights by default, the TVLQR terminal weight).
    x_bounds : (array_like (4,), array_like (4,)), optional
        State limits (x_min, x_max) on the predicted states dx_1 .. dx_N.
    solver_options : pydrake.solvers.SolverOptions, optional
        Clarabel options; None means `default_solver_options()`.
    unconstrained_first : bool
        Return the unconstrained optimum when it meets every bound (exact, and
        microseconds instead of milliseconds); False always calls Clarabel.

    Raises
    ------
    ValueError
        On a bad reference, horizon, weight, terminal or x_bounds, naming it.

    Notes
    -----
    The program is scratch space: `solve` overwrites all its coefficients and bounds
    first, so a result depends on its arguments alone, and fills and solves it under a
    lock, so that `solve` may be called from several threads at once.
    """

    def __init__(
        self,
        reference: ReferenceLike,
        *,
        horizon: int = DEFAULT_HORIZON,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        terminal: str | ArrayLike = "lqr",
        x_bounds: tuple[ArrayLike, ArrayLike] | None = None,
        solver_options: SolverOptions | None = None,
        unconstrained_first: bool = True,
    ):
        self._reference = as_tracking_reference(reference)
        self._horizon = check_horizon(horizon)
        self._Q, self._R, self._terminal, terminal_matrix = check_tracking_weights(Q, R, terminal)
        self._x_bounds = check_bounds_pair(x_bounds, "x_bounds", NUM_STATES)
        if not isinstance(unconstrained_first, bool):
            raise ValueError(
                f"unconstrained_first must be True or False; got {unconstrained_first!r}"
            )
        self._unconstrained_first = unconstrained_first
        self._solver = ClarabelSolver()
        self._solver_options = (
            default_solver_options() if solver_options is None else solver_options
        )
        self._linearize(terminal_matrix)
        self._build_program()

    # -- data along the reference -------------------------------------------------

    def _linearize(self, terminal_matrix) -> None:
        reference, N = self._reference, self._horizon
        self._A, self._B, self._terminal_weights, _ = horizon_linearization(
            reference, N, self._Q, self._R, self._terminal, terminal_matrix
        )
        self._x_ref = extend_last(np.asarray(reference.x_ref.T), N + 1)
        self._u_ref = extend_last(np.asarray(reference.u_ref[0]), N)
        for array in (self._terminal_weights, self._A, self._B, self._x_ref, self._u_ref):
            array.setflags(write=False)

    # -- the program ----------------------------------------------------------------

    def _build_program(self) -> None:
        """One MathematicalProgram with fixed sparsity; `solve` only updates it."""
        self._scratch_lock = threading.Lock()
        N = self._horizon
        n = NUM_STATES
        prog = MathematicalProgram()
        dx = prog.NewContinuousVariables(n * (N + 1), "dx")  # dx_j = dx[4 j : 4 j + 4]
        du = prog.NewContinuousVariables(N, "du")
        variables = np.concatenate([dx, du])
        # Rows 0..3: dx_0 = dx_init; rows 4 (j + 1) + i: dx_{j+1} - A dx_j - B du_j = 0.
        # The entries in a fixed order (identity, then -A, then -B) and the permutation
        # of that order into CSC storage: a solve writes the new values through it.
        rows, cols = [], []
        eye_rows = np.arange(n * (N + 1))
        rows.append(eye_rows)
        cols.append(eye_rows)
        j, i, c = np.meshgrid(np.arange(N), np.arange(n), np.arange(n), indexing="ij")
        rows.append((n * (j + 1) + i).reshape(-1))
        cols.append((n * j + c).reshape(-1))
        steps, states = np.meshgrid(np.arange(N), np.arange(n), indexing="ij")
        rows.append((n * (steps + 1) + states).reshape(-1))
        cols.append((n * (N + 1) + steps).reshape(-1))
        row, col = np.concatenate(rows), np.concatenate(cols)
        order = scipy.sparse.csc_matrix(
            (np.arange(1, row.size + 1, dtype=float), (row, col)),
            shape=(n * (N + 1), variables.size),
        )
        self._csc_indices = order.indices.copy()
        self._csc_indptr = order.indptr.copy()
        self._csc_permutation = order.data.astype(np.int64) - 1
        self._csc_shape = order.shape
        self._identity_values = np.ones(n * (N + 1))
        self._rhs = np.zeros(n * (N + 1))
        self._dynamics = prog.AddLinearEqualityConstraint(
            self._dynamics_matrix(0), self._rhs, variables
        ).evaluator()
        # Stage costs dx_j' Q dx_j + R du_j^2 are fixed: one 5x5 term per step.
        stage = np.zeros((n + 1, n + 1))
        stage[:n, :n] = 2.0 * self._Q
        stage[n, n] = 2.0 * self._R[0, 0]
        for step in range(N):
            prog.AddQuadraticCost(
                stage,
                np.zeros(n + 1),
                np.concatenate([dx[n * step : n * step + n], du[step : step + 1]]),
                is_convex=True,
            )
        self._terminal_cost = prog.AddQuadraticCost(
            2.0 * self._terminal_weights[0], np.zeros(n), dx[n * N :], is_convex=True
        ).evaluator()
        self._input_box = prog.AddBoundingBoxConstraint(
            np.full(N, -np.inf), np.full(N, np.inf), du
        ).evaluator()
        self._state_box = None
        if self._x_bounds is not None:
            self._state_box = prog.AddBoundingBoxConstraint(
                np.full(n * N, -np.inf), np.full(n * N, np.inf), dx[n:]
            ).evaluator()
        self._prog = prog
        self._dx_vars = dx
        self._du_vars = du

    def _dynamics_matrix(self, k: int) -> scipy.sparse.csc_matrix:
        N = self._horizon
        values = np.concatenate(
            [
                self._identity_values,
                -self._A[k : k + N].reshape(-1),
                -self._B[k : k + N].reshape(-1),
            ]
        )
        return scipy.sparse.csc_matrix(
            (values[self._csc_permutation], self._csc_indices, self._csc_indptr),
            shape=self._csc_shape,
        )

    # -- accessors ------------------------------------------------------------------

    @property
    def reference(self) -> TrackingReference:
        """The `TrackingReference`."""
        return self._reference

    @property
    def horizon(self) -> int:
        """N, prediction steps."""
        return self._horizon

    @property
    def Q(self) -> np.ndarray:
        return self._Q.copy()

    @property
    def R(self) -> np.ndarray:
        return self._R.copy()

    @property
    def x_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(x_min, x_max) on the predicted states, or None."""
        return self._x_bounds

    @property
    def terminal_weights(self) -> np.ndarray:
        """P_T of the horizon starting at k, shape (TT, 4, 4) (read-only)."""
        return self._terminal_weights

    @property
    def program(self) -> MathematicalProgram:
        """The scratch program (for inspection: its size, its constraints)."""
        return self._prog

    def memory_bytes(self) -> dict:
        """Bytes of the data this object holds: the program's coefficients (O(N)) and
        the linearization along the reference (O(TT))."""
        N, n = self._horizon, NUM_STATES
        nonzeros = self._csc_permutation.size
        program = 8 * (
            nonzeros  # dynamics matrix values
            + self._csc_indices.size
            + self._csc_indptr.size
            + self._rhs.size
            + N * (n + 1) ** 2  # stage cost Hessians
            + n * n
            + 2 * N  # input box
            + (2 * n * N if self._x_bounds is not None else 0)
        )
        along_reference = sum(
            array.nbytes
            for array in (self._terminal_weights, self._A, self._B, self._x_ref, self._u_ref)
        )
        return {"program": int(program), "reference_data": int(along_reference)}

    # -- solving --------------------------------------------------------------------

    def objective(self, k: int, du: np.ndarray, dx: np.ndarray) -> float:
        """The QP's cost of a plan du (N,), dx (N + 1, 4) from start k."""
        Q, r = self._Q, float(self._R[0, 0])
        stage = np.einsum("ji,ic,jc->", dx[:-1], Q, dx[:-1]) + r * float(du @ du)
        return float(stage + dx[-1] @ self._terminal_weights[k] @ dx[-1])

    def _input_limits(self, k: int, u_bounds) -> tuple[np.ndarray, np.ndarray]:
        u_ref = self._u_ref[k : k + self._horizon]
        return u_bounds[0] - u_ref, u_bounds[1] - u_ref

    def _state_limits(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        x_ref = self._x_ref[k + 1 : k + self._horizon + 1]
        assert self._x_bounds is not None  # called for a QP with state bounds only
        x_min, x_max = self._x_bounds
        return (x_min - x_ref), (x_max - x_ref)

    def _within_bounds(self, k: int, du, dx, u_bounds) -> bool:
        if u_bounds is not None:
            low, high = self._input_limits(k, u_bounds)
            if np.any(du < low) or np.any(du > high):
                return False
        if self._x_bounds is not None:
            low, high = self._state_limits(k)
            if np.any(dx[1:] < low) or np.any(dx[1:] > high):
                return False
        return True

    def check_start(self, k: int, x: ArrayLike) -> tuple[int, np.ndarray]:
        """(k, x) checked: k an integer sample in [0, TT), x a finite (4,) state."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"k must be an integer sample index; got {k!r}")
        if not 0 <= k < self._reference.num_steps:
            raise ValueError(
                f"k must be a sample index in [0, {self._reference.num_steps}); got {k}"
            )
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NUM_STATES,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be a finite state of shape (4,); got {x!r}")
        return int(k), x

    def solve(
        self, k: int, x: ArrayLike, u_bounds: tuple[float, float] | None = None
    ) -> ExactSolution:
        """Solve the QP of start sample k for the measured state x.

        Parameters
        ----------
        k : int
            Start sample, 0 <= k < TT.
        x : array_like, shape (4,)
            Measured state (finite).
        u_bounds : (float, float), optional
            Input bounds (u_min, u_max) [N m] at every step; None or infinite for none.

        Returns
        -------
        ExactSolution
            A failed solve (infeasible state bounds, iteration limit, ...) has
            ``success`` False, its status and reason, and NaN plans: it is a status to
            act on, never a plan.

        Raises
        ------
        ValueError
            On a bad k, x or u_bounds, naming it.
        """
        k, x = self.check_start(k, x)
        bounds = check_input_bounds(u_bounds)
        if bounds is not None and not (math.isfinite(bounds[0]) or math.isfinite(bounds[1])):
            bounds = None
        return self._solve(k, x, bounds)

    def _solve(self, k: int, x: np.ndarray, u_bounds) -> ExactSolution:
        """`solve` after the checks (the controller's per-sample entry point)."""
        start = time.perf_counter()
        N, n = self._horizon, NUM_STATES
        dx0 = x - self._x_ref[k]
        P_T = self._terminal_weights[k]
        if self._unconstrained_first:
            du, dx = _unconstrained_plan(
                self._A, self._B, self._Q, float(self._R[0, 0]), P_T, k, N, dx0
            )
            if self._within_bounds(k, du, dx, u_bounds):
                return ExactSolution(
                    True,
                    du,
                    dx,
                    self.objective(k, du, dx),
                    STATUS_UNCONSTRAINED,
                    "unconstrained optimum feasible",
                    0,
                    time.perf_counter() - start,
                    0.0,
                )
        # The program is scratch space shared by every caller: filled and solved under
        # the lock, so that callers in other threads (Contexts of one diagram) wait.
        with self._scratch_lock:
            self._rhs[:n] = dx0
            self._dynamics.UpdateCoefficients(self._dynamics_matrix(k), self._rhs)
            self._terminal_cost.UpdateCoefficients(2.0 * P_T, np.zeros(n), 0.0, True)
            if u_bounds is None:
                self._input_box.set_bounds(np.full(N, -np.inf), np.full(N, np.inf))
            else:
                self._input_box.set_bounds(*self._input_limits(k, u_bounds))
            if self._state_box is not None:
                low, high = self._state_limits(k)
                self._state_box.set_bounds(low.reshape(-1), high.reshape(-1))
            result = self._solver.Solve(self._prog, None, self._solver_options)
        elapsed = time.perf_counter() - start
        details = result.get_solver_details()
        reason = str(details.status)
        status = STATUS_CODES.get(reason, STATUS_OTHER)
        # Only "Solved": Drake counts Clarabel's "AlmostSolved" as a success too, and
        # here that status came with plans of 1e10 N m on an infeasible problem.
        if result.is_success() and reason == "Solved":
            # dx and du are the program's only variables, in this order.
            values = result.get_x_val()
            dx = values[: n * (N + 1)].reshape(N + 1, n)
            du = values[n * (N + 1) :]
            if np.all(np.isfinite(du)) and np.all(np.isfinite(dx)):
                return ExactSolution(
                    True,
                    du,
                    dx,
                    self.objective(k, du, dx),
                    status,
                    reason,
                    int(details.iterations),
                    elapsed,
                    float(details.solve_time),
                )
            reason = f"{reason} with a non-finite solution"
            status = STATUS_OTHER
        return ExactSolution(
            False,
            np.full(N, np.nan),
            np.full((N + 1, n), np.nan),
            math.nan,
            status,
            reason,
            int(details.iterations),
            elapsed,
            float(details.solve_time),
        )


# ----------------------------------------------------------------------------------
# The controller block
# ----------------------------------------------------------------------------------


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
