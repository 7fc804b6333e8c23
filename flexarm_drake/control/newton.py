"""Optimal trajectories by the report's Newton's-like method in closed-loop form.

`solve_trajectory` minimizes the report's tracking cost

    J(u) = sum_{t=0}^{TT-2} [1/2 (x_t - x_des,t)^T Q_t (x_t - x_des,t)
                             + 1/2 (u_t - u_des,t)^T R_t (u_t - u_des,t)]
           + 1/2 (x_{TT-1} - x_des,TT-1)^T QT (x_{TT-1} - x_des,TT-1)

over the inputs u_0 .. u_{TT-2}, with x_{t+1} = f(x_t, u_t) the discrete dynamics of
`flexarm_drake.model.dynamics` and x_0 fixed. Each iteration solves the costate equation
backwards, which gives the gradient dJ/du_t = R_t (u_t - u_des,t) + B_t^T lambda_{t+1};
takes the descent direction from the affine LQ problem whose Hessian keeps Q, R and QT
and drops the dynamics' second derivatives (the report's regularization, so the LQ
problem is convex); and runs an Armijo line search along the report's closed-loop update
u+_t = u_t + K_t (x+_t - x_t) + gamma sigma_t, x+ rolled out through the nonlinear
dynamics, so every iterate is dynamically feasible. It stops when the 2-norm of the
gradient over all input samples falls below the tolerance.

Two choices go beyond the report, both options: ``hessian="exact"`` adds the dynamics'
second derivatives weighted by the costate to the LQ problem wherever that keeps it
convex, which is Newton's method proper and converges quadratically (the report's
regularized Hessian, the default, converges linearly); and the Armijo search accepts
a full step that lowers ||grad J|| when the decrease it predicts is below the
round-off of J itself (`ArmijoSettings`), without which no line search can reach
||grad J|| ~ 1e-6 on the study's 16,000- and 26,000-step problems.

The sequential passes run in `flexarm_drake.control.newton_kernels` (numba, compiled once and
cached on disk); the Jacobians along the trajectory come vectorized from
`flexarm_drake.model.dynamics.discrete_jacobians`. Failures (no decrease found, iteration
limit, non-finite values) are reported in `NewtonResult.status`; bad arguments raise
ValueError.
"""

from __future__ import annotations

import dataclasses
import math
import time
import typing

import numpy as np

from flexarm_drake.checks import (
    as_finite_array,
    check_dt,
    check_non_negative_int,
    check_positive,
    check_positive_int,
    check_signal,
    check_weight_stack,
)
from flexarm_drake.control import newton_kernels
from flexarm_drake.model.dynamics import (
    DEFAULT_DT,
    NUM_INPUTS,
    NUM_STATES,
    check_method,
    discrete_jacobians,
)
from flexarm_drake.model.params import ArmParameters, check_params

HESSIANS = ("regularized", "exact")


@dataclasses.dataclass(frozen=True)
class ArmijoSettings:
    """Backtracking (Armijo) line search along the closed-loop update.

    A step gamma is accepted when J(gamma) <= J(0) + c gamma slope, with slope the
    directional derivative of J along the descent direction (negative). Trials are
    initial_step * beta^k, k = 0 .. max_trials - 1. The change J(gamma) - J(0) is
    summed step by step from the differences of the two trajectories (not as the
    difference of two totals), so it is accurate down to the round-off of the rollout
    itself.

    That round-off sets a floor: a floating-point rollout over TT steps perturbs J by
    about 1e-14 |J| (measured on Tasks 1 and 2), which near the optimum is as large
    as the decrease a full step can bring (about ||grad J||^2 / 2 at ||grad J|| ~ 1e-6).
    There the Armijo test cannot tell a decrease from an increase, so, for the first
    trial only, when the first-order decrease -gamma slope and the measured change are
    both within ``cost_noise_relative |J|``, the step is accepted if it lowers ||grad
    J|| instead (the record's ``rule`` says "round-off"). The stopping test is on the
    gradient, which the adjoint computes without that cancellation.

    Attributes
    ----------
    c : float
        Sufficient-decrease constant, 0 < c < 1. The default 1e-4 (Nocedal & Wright)
        accepts the full Newton step near the optimum; the report's 0.5 sits exactly at
        the decrease of a full step on a quadratic, so round-off rejects it there.
    beta : float
        Step reduction factor, 0 < beta < 1.
    max_trials : int
        Largest number of step sizes tried per iteration.
    initial_step : float
        First step size tried, > 0.
    cost_noise_relative : float
        Relative size of the round-off of J (>= 0; 0 disables the round-off rule).
    """

    c: float = 1e-4
    beta: float = 0.7
    max_trials: int = 20
    initial_step: float = 1.0
    cost_noise_relative: float = 1e-13

    def __post_init__(self):
        if not (isinstance(self.c, (int, float)) and 0.0 < self.c < 1.0):
            raise ValueError(f"ArmijoSettings.c must be in (0, 1); got {self.c!r}")
        if not (isinstance(self.beta, (int, float)) and 0.0 < self.beta < 1.0):
            raise ValueError(f"ArmijoSettings.beta must be in (0, 1); got {self.beta!r}")
        if isinstance(self.max_trials, bool) or not (
            isinstance(self.max_trials, int) and self.max_trials >= 1
        ):
            raise ValueError(
                f"ArmijoSettings.max_trials must be a positive integer; got {self.max_trials!r}"
            )
        if not (
            isinstance(self.initial_step, (int, float))
            and math.isfinite(self.initial_step)
            and self.initial_step > 0.0
        ):
            raise ValueError(
                f"ArmijoSettings.initial_step must be positive; got {self.initial_step!r}"
            )
        if not (
            isinstance(self.cost_noise_relative, (int, float))
            and 0.0 <= self.cost_noise_relative < 1e-3
        ):
            raise ValueError(
                "ArmijoSettings.cost_noise_relative must be in [0, 1e-3); got "
                f"{self.cost_noise_relative!r}"
            )

    def as_dict(self) -> dict:
        """The settings as a plain dict (for saving and cache keys)."""
        return dataclasses.asdict(self)

    @classmethod
    def seed(cls) -> ArmijoSettings:
        """The report's line search: c = 0.5, beta = 0.7, 20 trials, first step 1."""
        return cls(c=0.5)


@dataclasses.dataclass(frozen=True)
class FixedStep:
    """A fixed step size instead of a line search (the report's ``fixedStepsize``).

    Every iteration takes u+ = u + K (x+ - x) + step sigma with no decrease test, so the
    cost need not fall; a step whose rollout is not finite ends the solve with a status.

    Attributes
    ----------
    step : float
        The step size, 0 < step <= 1.
    """

    step: float

    def __post_init__(self):
        if isinstance(self.step, bool) or not (
            isinstance(self.step, (int, float)) and 0.0 < self.step <= 1.0
        ):
            raise ValueError(f"FixedStep.step must be in (0, 1]; got {self.step!r}")


@dataclasses.dataclass(frozen=True)
class LineSearchRecord:
    """The Armijo line search of one iteration.

    Attributes
    ----------
    iteration : int
        Index k of the iterate the search started from (0 = the initial guess).
    cost : float
        J at the start of the search, J(0).
    slope : float
        Directional derivative of J along the descent direction at step 0 (< 0).
    c : float
        Sufficient-decrease constant used (0 for a fixed step).
    step_sizes : numpy.ndarray
        Step sizes tried, in order.
    costs : numpy.ndarray
        Cost of the closed-loop update at each tried step (NaN where it diverged).
    changes : numpy.ndarray
        J(step) - J(0) at each tried step, summed from the trajectory differences
        (what the Armijo test compares with c step slope).
    accepted : bool
        True when the last trial was accepted.
    rule : str
        "armijo", "round-off" (see `ArmijoSettings`), "fixed" (a `FixedStep`) or ""
        when nothing was accepted.
    curve_step_sizes, curve_costs : numpy.ndarray
        Extra samples of J(gamma) on a grid, for plots (empty unless requested).
    """

    iteration: int
    cost: float
    slope: float
    c: float
    step_sizes: np.ndarray
    costs: np.ndarray
    changes: np.ndarray
    accepted: bool
    rule: str
    curve_step_sizes: np.ndarray
    curve_costs: np.ndarray


@dataclasses.dataclass(frozen=True)
class Iterate:
    """One iterate of the method: x (4, TT), u (1, TT), its cost and gradient norm."""

    iteration: int
    x: np.ndarray
    u: np.ndarray
    cost: float
    grad_norm: float


@dataclasses.dataclass(frozen=True)
class NewtonResult:
    """Outcome of `solve_trajectory`.

    Attributes
    ----------
    x : numpy.ndarray, shape (4, TT)
        Final state trajectory, the rollout of u from x0 by the compiled kernel, which
        is bit-identical to `flexarm_drake.model.dynamics.rollout`: x[:, t+1] =
        discrete_dynamics(x[:, t], u[:, t]) holds exactly.
    u : numpy.ndarray, shape (1, TT)
        Final inputs [N m]; u[:, -1] = u_des[:, -1] (the terminal equilibrium input for
        the study's references; it drives no step and has no cost).
    K : numpy.ndarray, shape (TT, 1, 4)
        Feedback gains of the regularized LQ problem at the final iterate (the
        time-varying LQR gains of Q, R and QT along the trajectory), in the report's
        sign convention u = u_ref + K (x - x_ref); K[-1] is the one-step gain of QT.
    gradient : numpy.ndarray, shape (1, TT)
        dJ/du at the final iterate (last entry 0: u[:, -1] is not a variable).
    QT : numpy.ndarray, shape (4, 4)
        Terminal weight used (the DARE solution when none was given).
    converged : bool
        True when ||grad J|| < tolerance.
    status : str
        What happened, in words.
    iterations : int
        Number of Newton steps taken.
    costs, grad_norms : numpy.ndarray, shape (iterations + 1,)
        J and ||grad J|| at every iterate, the initial guess first.
    descent_norms : numpy.ndarray, shape (iterations + 1,)
        ||delta u||, the 2-norm of the descent direction computed at every iterate
        (the report's figures 2.10 and 3.9); NaN where none was computed.
    step_sizes : numpy.ndarray, shape (iterations,)
        Accepted step size of each iteration.
    hessians : tuple of str
        The LQ Hessian each step used, "regularized" or "exact".
    line_searches : tuple of LineSearchRecord
        Every Armijo search, including a final failed one.
    iterates : tuple of Iterate
        Every iterate (empty when ``keep_iterates`` is False).
    wall_time_s : float
        Wall time of the solve [s], without the optional line-search curve samples.
    """

    x: np.ndarray
    u: np.ndarray
    K: np.ndarray
    gradient: np.ndarray
    QT: np.ndarray
    converged: bool
    status: str
    iterations: int
    costs: np.ndarray
    grad_norms: np.ndarray
    descent_norms: np.ndarray
    step_sizes: np.ndarray
    hessians: tuple[str, ...]
    line_searches: tuple[LineSearchRecord, ...]
    iterates: tuple[Iterate, ...]
    wall_time_s: float

    @property
    def cost(self) -> float:
        """Cost J of the returned trajectory."""
        return float(self.costs[-1])

    @property
    def grad_norm(self) -> float:
        """||grad J|| of the returned trajectory."""
        return float(self.grad_norms[-1])


# ----------------------------------------------------------------------------------
# Argument checking
# ----------------------------------------------------------------------------------


def _finite_signal(value, name: str, rows: int, length=None, min_length: int = 0):
    """`check_signal` of a finite copy of ``value`` (a non-finite entry is named first)."""
    array = as_finite_array(value, name)
    return check_signal(array, name, rows, length=length, min_length=min_length, finite=False)


def _check_tracking_costs(x_des, u_des, Q, R, min_length: int):
    """(x_des (4, TT), u_des (1, TT), Q (TT, 4, 4), R (TT, 1, 1)), checked."""
    x_des = _finite_signal(x_des, "x_des", NUM_STATES, min_length=min_length)
    n = x_des.shape[1]
    u_des = _finite_signal(u_des, "u_des", NUM_INPUTS, n)
    Q_stack = check_weight_stack(Q, "Q", NUM_STATES, n, definite=False)
    R_stack = check_weight_stack(R, "R", NUM_INPUTS, n, definite=True)
    return x_des, u_des, Q_stack, R_stack


def _check_terminal_weight(QT) -> np.ndarray:
    """QT as a (4, 4) array, symmetric positive semidefinite."""
    return check_weight_stack(QT, "QT", NUM_STATES, 1, definite=False)[0].copy()


def _check_initial_state(x0, x_des: np.ndarray) -> np.ndarray:
    """x0 as a finite (4,) array; None means x_des[:, 0]."""
    if x0 is None:
        return x_des[:, 0].copy()
    x0 = as_finite_array(x0, "x0")
    if x0.shape != (NUM_STATES,):
        raise ValueError(f"x0 must have shape (4,); got shape {x0.shape}")
    return x0


def final_point_terminal_weight(
    x_final,
    u_final,
    Q,
    R,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> np.ndarray:
    """The report's terminal cost: the DARE solution at the final desired point.

    Linearizes the discrete dynamics at (x_final, u_final) with `discrete_jacobians`
    and returns `flexarm_drake.control.lqr.terminal_weight_from_dare` of that
    linearization and Q, R.

    Raises
    ------
    ValueError
        When the DARE has no stabilizing solution for these weights.
    """
    from flexarm_drake.control import lqr  # here: python-control takes about 1 s to import

    A, B = discrete_jacobians(x_final, u_final, params, dt, method)
    try:
        return lqr.terminal_weight_from_dare(A, B, Q, R)
    except ValueError as error:
        raise ValueError(
            f"QT=None needs the DARE at the final desired point, which failed ({error}); "
            "pass QT explicitly"
        ) from None


# ----------------------------------------------------------------------------------
# The method
# ----------------------------------------------------------------------------------


def trajectory_cost(x, u, x_des, u_des, Q, R, QT) -> float:
    """The cost J of a trajectory, evaluated with plain numpy (no compiled code).

    Parameters
    ----------
    x, x_des : array_like, shape (4, TT)
    u, u_des : array_like, shape (1, TT)
    Q : (4, 4) or (TT, 4, 4); R : (1, 1) or (TT, 1, 1); QT : (4, 4)

    Returns
    -------
    float
        The stage costs of t = 0 .. TT-2 plus the terminal cost at TT-1.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    n = x.shape[1]
    Q = np.broadcast_to(np.asarray(Q, dtype=float), (n, NUM_STATES, NUM_STATES))
    R = np.broadcast_to(np.asarray(R, dtype=float), (n, NUM_INPUTS, NUM_INPUTS))
    ex = (x - np.asarray(x_des, dtype=float)).T
    eu = (u - np.asarray(u_des, dtype=float)).T
    stage = np.einsum("ti,tij,tj->", ex[:-1], Q[:-1], ex[:-1]) + np.einsum(
        "ti,tij,tj->", eu[:-1], R[:-1], eu[:-1]
    )
    terminal = ex[-1] @ np.asarray(QT, dtype=float) @ ex[-1]
    return float(0.5 * (stage + terminal))


def cost_and_gradient(
    u,
    x_des,
    u_des,
    Q,
    R,
    QT,
    *,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
    x0=None,
):
    """J(u) and its gradient by the costate equation, at any input sequence.

    The rollout and the adjoint pass of `solve_trajectory` at one point (for checks
    against finite differences and for inspection).

    Parameters
    ----------
    u : array_like, shape (1, TT)
        Inputs [N m]; u[:, -1] drives no step and has no cost.
    x_des, u_des, Q, R, QT, params, dt, method, x0
        As for `solve_trajectory` (QT is required here).

    Returns
    -------
    cost : float
    gradient : numpy.ndarray, shape (1, TT)
        dJ/du_t (last entry 0).
    x : numpy.ndarray, shape (4, TT)
        The rollout of u from x0.

    Raises
    ------
    ValueError
        On bad arguments, or when the rollout is not finite.
    """
    params = check_params(params)
    dt = check_dt(dt)
    method = check_method(method)
    x_des, u_des, Q_stack, R_stack = _check_tracking_costs(x_des, u_des, Q, R, min_length=0)
    n = x_des.shape[1]
    u = np.ascontiguousarray(_finite_signal(u, "u", NUM_INPUTS, n))
    QT = _check_terminal_weight(QT)
    x0 = _check_initial_state(x0, x_des)
    constants = newton_kernels.model_constants(params)
    code = newton_kernels.METHOD_CODES[method]
    weights = (x_des, u_des, Q_stack, np.ascontiguousarray(R_stack[:, 0, 0]), QT)
    x = np.empty((NUM_STATES, n))
    cost = newton_kernels.rollout_cost(x0, u, constants, dt, code, *weights, x)
    if not math.isfinite(cost):
        raise ValueError("the rollout of u is not finite")
    A, B = discrete_jacobians(x, u, params, dt, method)
    gradient = newton_kernels.backward_pass(
        A, np.ascontiguousarray(B[:, :, 0]), x, u, *weights, False, constants, dt, code
    )[0]
    return float(cost), gradient[None, :], x


class BackwardPass(typing.NamedTuple):
    """What `newton_kernels.backward_pass` returns, by name (see there for the shapes)."""

    gradient: np.ndarray
    K: np.ndarray
    sigma: np.ndarray
    delta_u: np.ndarray
    slope: float
    convex: bool


@dataclasses.dataclass(frozen=True)
class _Problem:
    """The checked data of `solve_trajectory`: the cost, the model, the initial guess."""

    x_des: np.ndarray
    u_des: np.ndarray
    Q: np.ndarray  # (TT, 4, 4)
    R: np.ndarray  # (TT, 1, 1)
    QT: np.ndarray
    x0: np.ndarray
    u_init: np.ndarray
    params: ArmParameters
    dt: float
    method: str


@dataclasses.dataclass(frozen=True)
class _Settings:
    """The checked settings of `solve_trajectory`'s iterations."""

    max_iterations: int
    tolerance: float
    line_search: ArmijoSettings | FixedStep
    line_search_curve_samples: int
    hessian: str


def _check_problem(x_des, u_des, Q, R, QT, params, dt, method, x0, u_init) -> _Problem:
    """The data arguments of `solve_trajectory`, checked (ValueError naming a bad one)."""
    params = check_params(params)
    dt = check_dt(dt)
    method = check_method(method)
    x_des, u_des, Q_stack, R_stack = _check_tracking_costs(x_des, u_des, Q, R, min_length=2)
    n = x_des.shape[1]
    if QT is None:
        QT = final_point_terminal_weight(
            x_des[:, -1], u_des[:, -1], Q_stack[-1], R_stack[-1], params, dt, method
        )
    QT = _check_terminal_weight(QT)
    x0 = _check_initial_state(x0, x_des)
    if u_init is None:
        u = np.full((1, n), u_des[0, 0])
    else:
        u = _finite_signal(u_init, "u_init", NUM_INPUTS, n)  # a copy
    u[:, -1] = u_des[:, -1]
    return _Problem(
        x_des=x_des,
        u_des=u_des,
        Q=Q_stack,
        R=R_stack,
        QT=QT,
        x0=x0,
        u_init=u,
        params=params,
        dt=dt,
        method=method,
    )


def _check_settings(
    max_iterations, tolerance, line_search, line_search_curve_samples, hessian
) -> _Settings:
    """The settings arguments of `solve_trajectory`, checked (ValueError naming a bad one)."""
    max_iterations = check_positive_int(max_iterations, "max_iterations")
    check_positive(tolerance, "tolerance")
    if line_search is None:
        line_search = ArmijoSettings()
    if not isinstance(line_search, (ArmijoSettings, FixedStep)):
        raise ValueError(
            "line_search must be an ArmijoSettings, a FixedStep or None; got "
            f"{type(line_search).__name__}"
        )
    if hessian not in HESSIANS:
        raise ValueError(f"hessian must be one of {HESSIANS}; got {hessian!r}")
    return _Settings(
        max_iterations=max_iterations,
        tolerance=tolerance,
        line_search=line_search,
        line_search_curve_samples=check_non_negative_int(
            line_search_curve_samples, "line_search_curve_samples"
        ),
        hessian=hessian,
    )


class _Kernels:
    """The compiled passes of the method on one problem: rollouts and backward passes."""

    def __init__(self, problem: _Problem):
        self._problem = problem
        self._constants = newton_kernels.model_constants(problem.params)
        self._method_code = newton_kernels.METHOD_CODES[problem.method]
        R_scalars = np.ascontiguousarray(problem.R[:, 0, 0])
        self._weights = (problem.x_des, problem.u_des, problem.Q, R_scalars, problem.QT)

    def rollout(self, x0, u):
        """(J, x) of the open-loop rollout of u from x0."""
        x = np.empty((NUM_STATES, u.shape[1]))
        cost = newton_kernels.rollout_cost(
            x0, u, self._constants, self._problem.dt, self._method_code, *self._weights, x
        )
        return cost, x

    def closed_loop(self, x, u, K, sigma, step):
        """(J, J - J(x, u), x_new, u_new) of the report's closed-loop update of size step."""
        x_new = np.empty_like(x)
        u_new = np.empty_like(u)
        cost, change = newton_kernels.closed_loop_cost(
            x,
            u,
            K,
            sigma,
            step,
            self._constants,
            self._problem.dt,
            self._method_code,
            *self._weights,
            x_new,
            u_new,
        )
        return cost, change, x_new, u_new

    def linearize(self, x, u, second_order: bool) -> BackwardPass:
        """The backward pass at (x, u), with the exact Hessian when second_order."""
        problem = self._problem
        A, B = discrete_jacobians(x, u, problem.params, problem.dt, problem.method)
        return BackwardPass(
            *newton_kernels.backward_pass(
                A,
                np.ascontiguousarray(B[:, :, 0]),
                x,
                u,
                *self._weights,
                second_order,
                self._constants,
                problem.dt,
                self._method_code,
            )
        )


def _descent_direction(kernels: _Kernels, x, u, hessian: str, pending: BackwardPass | None):
    """(backward pass, Hessian used) of the iterate (x, u).

    Newton's step where the exact LQ problem is convex (every pivot R + B^T P B > 0 means
    the reduced Hessian is positive definite); the regularized step elsewhere (far from
    the optimum), reusing ``pending`` (the regularized pass of an accepted trial) if any.
    """
    if hessian == "exact":
        exact = kernels.linearize(x, u, True)
        if exact.convex and exact.slope < 0.0:
            return exact, "exact"
    return (pending if pending is not None else kernels.linearize(x, u, False)), "regularized"


@dataclasses.dataclass
class _LineSearchOutcome:
    """What one line search found: its record, the accepted iterate, timing."""

    record: LineSearchRecord
    accepted: tuple | None  # (cost, x, u) of the accepted trial
    pending: BackwardPass | None  # the regularized pass computed for a round-off step
    plot_time_s: float  # spent sampling J(gamma) for plots, not part of the solve


def _line_search(
    kernels: _Kernels,
    x,
    u,
    direction: BackwardPass,
    cost: float,
    grad_norm: float,
    iteration: int,
    line_search: ArmijoSettings | FixedStep,
    curve_samples: int,
) -> _LineSearchOutcome:
    """Search along the closed-loop update of ``direction`` (fixed step or Armijo)."""
    K, sigma, slope = direction.K, direction.sigma, direction.slope
    trial_steps = []
    trial_costs = []
    trial_changes = []
    accepted = None
    pending = None
    rule = ""
    if isinstance(line_search, FixedStep):
        trial_cost, change, x_trial, u_trial = kernels.closed_loop(
            x, u, K, sigma, line_search.step
        )
        trial_steps.append(line_search.step)
        trial_costs.append(trial_cost)
        trial_changes.append(change)
        if math.isfinite(trial_cost):
            accepted, rule = (trial_cost, x_trial, u_trial), "fixed"
    # Below this size a change of J is round-off of the rollout and its sum, so the
    # Armijo test cannot tell a decrease from an increase (see ArmijoSettings).
    armijo = isinstance(line_search, ArmijoSettings)
    noise = line_search.cost_noise_relative * max(abs(cost), 1.0) if armijo else 0.0
    step = line_search.initial_step if armijo else 1.0
    for trial in range(line_search.max_trials if armijo else 0):
        trial_cost, change, x_trial, u_trial = kernels.closed_loop(x, u, K, sigma, step)
        trial_steps.append(step)
        trial_costs.append(trial_cost)
        trial_changes.append(change)
        if not math.isfinite(trial_cost):
            step *= line_search.beta
            continue
        if change <= line_search.c * step * slope:
            accepted, rule = (trial_cost, x_trial, u_trial), "armijo"
            break
        if trial == 0 and -slope * step <= noise and change <= noise:
            trial_lin = kernels.linearize(x_trial, u_trial, False)
            if float(np.linalg.norm(trial_lin.gradient)) < grad_norm:
                accepted, rule = (trial_cost, x_trial, u_trial), "round-off"
                pending = trial_lin
                break
        step *= line_search.beta
    curve_start = time.perf_counter()
    curve_end = line_search.initial_step if armijo else line_search.step
    curve_steps = np.linspace(0.0, curve_end, curve_samples)
    curve_costs = np.array([kernels.closed_loop(x, u, K, sigma, s)[0] for s in curve_steps])
    plot_time = time.perf_counter() - curve_start
    record = LineSearchRecord(
        iteration=iteration,
        cost=cost,
        slope=slope,
        c=line_search.c if armijo else 0.0,
        step_sizes=np.array(trial_steps),
        costs=np.array(trial_costs),
        changes=np.array(trial_changes),
        accepted=accepted is not None,
        rule=rule,
        curve_step_sizes=curve_steps,
        curve_costs=curve_costs,
    )
    return _LineSearchOutcome(record, accepted, pending, plot_time)


def _failed_search_status(record: LineSearchRecord, line_search, iteration: int) -> str:
    """The status of a run whose line search accepted no step."""
    if isinstance(line_search, FixedStep):
        return (
            f"non-finite values: the fixed step {line_search.step:g} diverged at "
            f"iteration {iteration}"
        )
    diverged = sum(not math.isfinite(c) for c in record.costs)
    return (
        f"no decrease found: the Armijo search rejected {len(record.step_sizes)} step "
        f"sizes down to {record.step_sizes[-1]:.3g} at iteration {iteration}"
        + (f" ({diverged} of them diverged)" if diverged else "")
    )


@dataclasses.dataclass
class _Iterations:
    """What the iterations of `solve_trajectory` reach and record (see `NewtonResult`)."""

    x: np.ndarray
    u: np.ndarray
    cost: float
    gradient: np.ndarray
    K: np.ndarray  # (TT, 4)
    costs: list
    grad_norms: list = dataclasses.field(default_factory=list)
    descent_norms: list = dataclasses.field(default_factory=list)
    step_sizes: list = dataclasses.field(default_factory=list)
    hessians: list = dataclasses.field(default_factory=list)
    line_searches: list = dataclasses.field(default_factory=list)
    iterates: list = dataclasses.field(default_factory=list)
    iteration: int = 0
    converged: bool = False
    status: str = ""
    plot_time_s: float = 0.0  # spent sampling J(gamma) for plots, not part of the solve


def _stop_status(grad_norm: float, slope: float, iteration: int, settings: _Settings):
    """(status, converged) if the method stops at this iterate; ("", False) to go on."""
    if not (math.isfinite(grad_norm) and math.isfinite(slope)):
        return f"non-finite values: gradient or descent direction at iteration {iteration}", False
    if grad_norm < settings.tolerance:
        status = (
            f"converged in {iteration} iterations: ||grad J|| = {grad_norm:.3g} < "
            f"{settings.tolerance:.3g}"
        )
        return status, True
    if iteration >= settings.max_iterations:
        status = (
            f"iteration limit: {settings.max_iterations} iterations without ||grad J|| < "
            f"{settings.tolerance:.3g} (last {grad_norm:.3g})"
        )
        return status, False
    return "", False


def _iterate(
    kernels: _Kernels, problem: _Problem, settings: _Settings, keep_iterates: bool, callback
) -> _Iterations:
    """Newton steps from the initial guess until the method stops (`_Iterations.status`)."""
    n = problem.x_des.shape[1]
    cost, x = kernels.rollout(problem.x0, problem.u_init)
    run = _Iterations(
        x=x,
        u=problem.u_init,
        cost=cost,
        gradient=np.zeros(n),
        K=np.zeros((n, NUM_STATES)),
        costs=[cost],
    )
    if not math.isfinite(cost):
        run.status = "non-finite values: the initial guess diverges in the rollout"
        run.grad_norms.append(math.nan)
    pending = None  # the regularized backward pass of an accepted trial, reused
    while not run.status:
        direction, used = _descent_direction(kernels, run.x, run.u, settings.hessian, pending)
        run.gradient, run.K = direction.gradient, direction.K
        grad_norm = float(np.linalg.norm(direction.gradient))
        run.grad_norms.append(grad_norm)
        run.descent_norms.append(float(np.linalg.norm(direction.delta_u)))
        if callback is not None:
            callback(run.iteration, run.cost, grad_norm)
        if keep_iterates:
            run.iterates.append(
                Iterate(run.iteration, run.x.copy(), run.u.copy(), run.cost, grad_norm)
            )
        run.status, run.converged = _stop_status(
            grad_norm, direction.slope, run.iteration, settings
        )
        if run.status:
            break
        run.hessians.append(used)
        outcome = _line_search(
            kernels,
            run.x,
            run.u,
            direction,
            run.cost,
            grad_norm,
            run.iteration,
            settings.line_search,
            settings.line_search_curve_samples,
        )
        run.plot_time_s += outcome.plot_time_s
        run.line_searches.append(outcome.record)
        if outcome.accepted is None:
            run.status = _failed_search_status(outcome.record, settings.line_search, run.iteration)
            break
        pending = outcome.pending
        run.cost, run.x, run.u = outcome.accepted
        run.costs.append(run.cost)
        run.step_sizes.append(float(outcome.record.step_sizes[-1]))
        run.iteration += 1
    return run


def solve_trajectory(
    x_des,
    u_des,
    Q,
    R,
    QT=None,
    *,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
    x0=None,
    u_init=None,
    max_iterations: int = 50,
    tolerance: float = 1e-6,
    line_search: ArmijoSettings | FixedStep | None = None,
    line_search_curve_samples: int = 0,
    keep_iterates: bool = True,
    hessian: str = "regularized",
    callback=None,
) -> NewtonResult:
    """Optimal trajectory tracking a desired curve, by the Newton's-like method.

    Parameters
    ----------
    x_des : array_like, shape (4, TT)
        Desired states (rad, rad/s), TT >= 2.
    u_des : array_like, shape (1, TT)
        Desired inputs [N m]. u_des[:, -1] becomes the last input sample of the result
        (for the study's references, the equilibrium input of the final point).
    Q : array_like, shape (4, 4) or (TT, 4, 4)
        Stage state weights, symmetric positive semidefinite.
    R : array_like, shape (1, 1) or (TT, 1, 1)
        Stage input weights, positive definite.
    QT : array_like, shape (4, 4), optional
        Terminal weight, symmetric positive semidefinite. None means the DARE solution
        of the linearization at (x_des[:, -1], u_des[:, -1]) with Q and R of the last
        sample (`final_point_terminal_weight`).
    params : ArmParameters, optional
        None means set 3.
    dt : float
        Time step [s].
    method : {"euler", "rk4"}
        Discretization, as in `flexarm_drake.model.dynamics.discrete_dynamics`.
    x0 : array_like, shape (4,), optional
        Initial state; None means x_des[:, 0].
    u_init : array_like, shape (1, TT), optional
        Initial input guess; None means the report's guess, the constant u_des[:, 0].
        Its last sample is replaced by u_des[:, -1].
    max_iterations : int
        Largest number of Newton steps.
    tolerance : float
        Stop when ||grad J|| (2-norm over all input samples) < tolerance.
    line_search : ArmijoSettings or FixedStep, optional
        None means ``ArmijoSettings()`` (c = 1e-4, beta = 0.7, 20 trials, first step
        1); ``ArmijoSettings.seed()`` gives the report's c = 0.5; ``FixedStep(step)`` the
        report's fixed step size, with no decrease test.
    line_search_curve_samples : int
        When > 0, also evaluate J on that many step sizes in [0, initial_step] at every
        iteration (for the Armijo plots; costs one rollout each).
    keep_iterates : bool
        Keep every iterate (x, u) in the result, for plots of intermediate iterates.
    hessian : {"regularized", "exact"}
        The Hessian of the LQ problem giving the descent direction. "regularized" (the
        report's) keeps Q, R and QT and drops the dynamics' second derivatives: always
        convex, converges linearly near the optimum. "exact" adds the costate-weighted
        second derivatives lambda_{t+1}^T d^2 f / d(x, u)^2 (by the complex step, see
        `flexarm_drake.control.newton_kernels`), which is Newton's method on J(u) and
        converges quadratically; at iterates where that LQ problem is not convex
        (far from the optimum) the regularized step is taken instead.
    callback : callable(iteration, cost, grad_norm), optional
        Called once per iteration with the iterate's cost and gradient norm (for
        progress reports); its return value is ignored.

    Returns
    -------
    NewtonResult
        ``converged`` False with a ``status`` on an iteration limit, a line search
        that found no decrease, or non-finite values.

    Raises
    ------
    ValueError
        When shapes disagree, Q or QT is not symmetric positive semidefinite, R is not
        positive definite, data are not finite, or a setting is out of range.
    """
    start_time = time.perf_counter()
    problem = _check_problem(x_des, u_des, Q, R, QT, params, dt, method, x0, u_init)
    settings = _check_settings(
        max_iterations, tolerance, line_search, line_search_curve_samples, hessian
    )
    kernels = _Kernels(problem)
    run = _iterate(kernels, problem, settings, keep_iterates, callback)
    K = run.K
    if settings.hessian == "exact" and math.isfinite(run.cost):
        # Report the regularized gains (the tracking LQR of Q, R, QT) in either mode.
        K = kernels.linearize(run.x, run.u, False).K
    return NewtonResult(
        x=run.x,
        u=run.u,
        K=K[:, None, :].copy(),
        gradient=run.gradient[None, :].copy(),
        QT=problem.QT,
        converged=run.converged,
        status=run.status,
        iterations=run.iteration,
        costs=np.array(run.costs),
        grad_norms=np.array(_padded(run.grad_norms, len(run.costs))),
        descent_norms=np.array(_padded(run.descent_norms, len(run.costs))),
        step_sizes=np.array(run.step_sizes),
        hessians=tuple(run.hessians),
        line_searches=tuple(run.line_searches),
        iterates=tuple(run.iterates),
        wall_time_s=time.perf_counter() - start_time - run.plot_time_s,
    )


def _padded(values: list, length: int) -> list:
    """``values`` followed by NaN up to ``length`` entries (none computed at a last iterate
    that ended the run)."""
    return values + [math.nan] * (length - len(values))
