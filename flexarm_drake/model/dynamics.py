"""The arm's equations (report, eq. 1.1), their discretization and analytic Jacobians.

M(theta) theta_ddot + C(theta, theta_dot) + F theta_dot + G(theta) = [u, 0], with the
state x = [theta1, theta2, theta1_dot, theta2_dot] (rad, rad/s; theta1 from the downward
vertical, theta2 relative to the first link) and u the torque on the first joint [N m];
the parameters enter only through the seven `ModelCoefficients`. `accelerations` works
for any scalar type (floats, arrays, AutoDiffXd, Expression) and is behind the dynamics,
the rollout and the Drake plants; `acceleration_jacobian` differentiates it by hand
(behind `discrete_jacobians` and `flexarm_drake.control.newton_kernels`). The public
functions take x (4,) or (4, TT) with u (1,) or (1, TT); matrix sequences are
(TT, rows, cols).
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_dt, check_signal
from flexarm_drake.model.params import ArmParameters, ParameterValues, check_params

# The generic equations' state (any scalar type, or arrays over time), sin or cos of that
# type, and parameters (anything with the fields `model_coefficients` reads).
Signal = Sequence[Any] | np.ndarray
Function = Callable[[Any], Any]
ParamsLike = ArmParameters | ParameterValues
Step = tuple[Any, ...]

NUM_STATES = 4
NUM_INPUTS = 1
METHODS = ("euler", "rk4")
DEFAULT_DT = 1e-3


class ModelCoefficients(typing.NamedTuple):
    """The seven numbers the equations depend on (any scalar type): M = [[a + 2 b cos t2,
    d + b cos t2], [d + b cos t2, d]], the gravity torques gravity1 sin t1 + gravity2
    sin(t1 + t2) and gravity2 sin(t1 + t2), the joint frictions f1, f2."""

    a: float
    b: float
    d: float
    gravity1: float
    gravity2: float
    f1: float
    f2: float


def model_coefficients(p: ParamsLike) -> ModelCoefficients:
    """The `ModelCoefficients` of ``p``, an `ArmParameters` or anything with its fields."""
    return ModelCoefficients(
        a=p.I1 + p.I2 + p.m1 * p.r1**2 + p.m2 * (p.l1**2 + p.r2**2),
        b=p.m2 * p.l1 * p.r2,
        d=p.I2 + p.m2 * p.r2**2,
        gravity1=p.g * (p.m1 * p.r1 + p.m2 * p.l1),
        gravity2=p.g * p.m2 * p.r2,
        f1=p.f1,
        f2=p.f2,
    )


def accelerations(
    theta1: Any, theta2: Any, w1: Any, w2: Any, u: Any,
    c: ModelCoefficients, sin: Function, cos: Function,
) -> tuple[Any, Any]:  # fmt: skip
    """Joint accelerations, for any scalar type (``sin``, ``cos`` the matching functions)."""
    s2 = sin(theta2)
    c2 = cos(theta2)
    s1 = sin(theta1)
    s12 = sin(theta1 + theta2)
    m11 = c.a + 2.0 * c.b * c2
    m12 = c.d + c.b * c2
    m22 = c.d
    gravity1 = c.gravity1 * s1 + c.gravity2 * s12
    gravity2 = c.gravity2 * s12
    tau1 = u + c.b * s2 * w2 * (w2 + 2.0 * w1) - c.f1 * w1 - gravity1
    tau2 = -c.b * s2 * w1 * w1 - c.f2 * w2 - gravity2
    det = m11 * m22 - m12 * m12
    acc1 = (m22 * tau1 - m12 * tau2) / det
    acc2 = (m11 * tau2 - m12 * tau1) / det
    return acc1, acc2


def acceleration_jacobian(
    theta1: Any, theta2: Any, w1: Any, w2: Any, u: Any, c: ModelCoefficients | np.ndarray
) -> tuple[Any, Any, Step, Step]:
    """acc1, acc2 and their derivatives d acc / dz, z = (x, u), as two 5-tuples.

    numpy's sin and cos, on float or complex scalars or arrays; ``c`` is a
    `ModelCoefficients` or its array.
    """
    a, b, d, g1, g2, f1, f2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    s2 = np.sin(theta2)
    c2 = np.cos(theta2)
    s1 = np.sin(theta1)
    c1 = np.cos(theta1)
    s12 = np.sin(theta1 + theta2)
    c12 = np.cos(theta1 + theta2)
    m11 = a + 2.0 * b * c2
    m12 = d + b * c2
    m22 = d
    det = m11 * m22 - m12 * m12
    inv11 = m22 / det
    inv12 = -m12 / det
    inv22 = m11 / det
    tau1 = u + b * s2 * w2 * (w2 + 2.0 * w1) - f1 * w1 - g1 * s1 - g2 * s12
    tau2 = -b * s2 * w1 * w1 - f2 * w2 - g2 * s12
    acc1 = inv11 * tau1 + inv12 * tau2
    acc2 = inv12 * tau1 + inv22 * tau2
    # d acc / dz = M^-1 (d tau / dz - dM / dz acc); only theta2 enters M.
    dm11 = -2.0 * b * s2
    dm12 = -b * s2
    v1_0 = -g1 * c1 - g2 * c12
    v2_0 = -g2 * c12
    v1_1 = b * c2 * w2 * (w2 + 2.0 * w1) - g2 * c12 - (dm11 * acc1 + dm12 * acc2)
    v2_1 = -b * c2 * w1 * w1 - g2 * c12 - dm12 * acc1
    v1_2 = 2.0 * b * s2 * w2 - f1
    v2_2 = -2.0 * b * s2 * w1
    v1_3 = 2.0 * b * s2 * (w1 + w2)
    row1 = (
        inv11 * v1_0 + inv12 * v2_0,
        inv11 * v1_1 + inv12 * v2_1,
        inv11 * v1_2 + inv12 * v2_2,
        inv11 * v1_3 + inv12 * -f2,
        inv11,
    )
    row2 = (
        inv12 * v1_0 + inv22 * v2_0,
        inv12 * v1_1 + inv22 * v2_1,
        inv12 * v1_2 + inv22 * v2_2,
        inv12 * v1_3 + inv22 * -f2,
        inv12,
    )
    return acc1, acc2, row1, row2


def coefficient_state_derivative(
    x: Signal, u: Any, c: ModelCoefficients, sin: Function, cos: Function
) -> Step:
    """xdot = f(x, u) as a 4-tuple from the coefficients ``c``, for any scalar type."""
    acc1, acc2 = accelerations(x[0], x[1], x[2], x[3], u, c, sin, cos)
    return (x[2], x[3], acc1, acc2)


def coefficient_discrete_step(
    x: Signal, u: Any, c: ModelCoefficients, dt: float, method: str, sin: Function, cos: Function
) -> Step:
    """One step of the discrete map (forward Euler or RK4, u held) as a 4-tuple."""
    k1 = coefficient_state_derivative(x, u, c, sin, cos)
    if method == "euler":
        return tuple(xi + dt * ki for xi, ki in zip(x, k1))
    stages = [k1]
    for h in (0.5 * dt, 0.5 * dt, dt):  # k2, k3, k4 at x + h k_{previous}
        y = tuple(xi + h * ki for xi, ki in zip(x, stages[-1]))
        stages.append(coefficient_state_derivative(y, u, c, sin, cos))
    k2, k3, k4 = stages[1:]
    sixth = dt / 6.0
    return tuple(
        xi + sixth * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)
    )


def state_derivative_generic(
    x: Signal, u: Any, p: ParamsLike, sin: Function, cos: Function
) -> Step:
    """`coefficient_state_derivative` from the parameters ``p`` (unchecked)."""
    return coefficient_state_derivative(x, u, model_coefficients(p), sin, cos)


def discrete_step_generic(
    x: Signal, u: Any, p: ParamsLike, dt: float, method: str, sin: Function, cos: Function
) -> Step:
    """`coefficient_discrete_step` from the parameters ``p`` (unchecked)."""
    return coefficient_discrete_step(x, u, model_coefficients(p), dt, method, sin, cos)


def check_method(method: Any) -> str:
    """Return ``method`` or raise ValueError unless it is one of METHODS."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    return method


def _check_arguments(x, u, params, dt=DEFAULT_DT, method="euler"):
    x = check_signal(x, "x", NUM_STATES, single=True)
    u = check_signal(u, "u", NUM_INPUTS, single=True)
    if x.ndim != u.ndim or (x.ndim == 2 and x.shape[1] != u.shape[1]):
        raise ValueError(
            "x and u must both be single samples, shapes (4,) and (1,), or both sequences "
            f"of the same length, shapes (4, TT) and (1, TT); got {x.shape} and {u.shape}"
        )
    return x, u, check_params(params), check_dt(dt), check_method(method)


def continuous_dynamics(
    x: ArrayLike, u: ArrayLike, params: ArmParameters | None = None
) -> np.ndarray:
    """Time derivative of the state, xdot = f(x, u), shaped like x.

    ``x`` (4,) or (4, TT) is the state [theta1, theta2, theta1_dot, theta2_dot] [rad,
    rad/s], ``u`` (1,) or (1, TT) the torque on the first joint [N m], ``params`` an
    `ArmParameters` (None: set 3). ValueError on wrong shapes or non-finite values.
    """
    x, u, p, _, _ = _check_arguments(x, u, params)
    if x.ndim == 1:
        return np.array(state_derivative_generic(x.tolist(), float(u[0]), p, math.sin, math.cos))
    return np.array(state_derivative_generic(x, u[0], p, np.sin, np.cos))


def discrete_dynamics(
    x: ArrayLike,
    u: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> np.ndarray:
    """State at the next time step, x_next = f_d(x, u), for every column at once.

    ``x``, ``u``, ``params`` as for `continuous_dynamics` (u held over the step); ``dt``
    the time step [s] > 0; ``method`` "euler" (the report's) or "rk4". Returns an array
    shaped like x.

    ValueError on wrong shapes, non-finite values, dt <= 0, an unknown method, or a step
    that overflows to a non-finite state.
    """
    x, u, p, dt, method = _check_arguments(x, u, params, dt, method)
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            x_next = np.array(
                discrete_step_generic(x.tolist(), float(u[0]), p, dt, method, math.sin, math.cos)
                if x.ndim == 1
                else discrete_step_generic(x, u[0], p, dt, method, np.sin, np.cos)
            )
        except (OverflowError, ValueError):  # math.sin of an overflowed angle (RK4 stages)
            x_next = np.full(x.shape, np.inf)
    if not np.all(np.isfinite(x_next)):
        raise ValueError(
            "x and u must keep the next state finite: the step overflows (|u| up to "
            f"{float(np.max(np.abs(u))):.3g} N m, |x| up to {float(np.max(np.abs(x))):.3g})"
        )
    return x_next


def _derivative_and_jacobians(x: np.ndarray, u: np.ndarray, c: ModelCoefficients):
    """f (4, TT), df/dx (TT, 4, 4) and df/du (TT, 4, 1) for x (4, TT), u (TT,)."""
    acc1, acc2, row1, row2 = acceleration_jacobian(x[0], x[1], x[2], x[3], u, c)
    jac = np.zeros((x.shape[1], 4, 5))  # d f / d (x, u)
    jac[:, 0, 2] = 1.0
    jac[:, 1, 3] = 1.0
    jac[:, 2] = np.transpose(row1)
    jac[:, 3] = np.transpose(row2)
    return np.array([x[2], x[3], acc1, acc2]), jac[:, :, :4].copy(), jac[:, :, 4:].copy()


def discrete_jacobians_unchecked(
    x: np.ndarray, u: np.ndarray, p: ArmParameters, dt: float, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """`discrete_jacobians` of x (4, TT), u (1, TT), unchecked: A (TT, 4, 4), B (TT, 4, 1)."""
    c = model_coefficients(p)
    u = u[0]
    identity = np.eye(NUM_STATES)
    k1, j1x, j1u = _derivative_and_jacobians(x, u, c)
    if method == "euler":
        return identity + dt * j1x, dt * j1u
    # Chain rule through the Runge-Kutta stages, input held over the step.
    half = 0.5 * dt
    k2, j2x, j2u = _derivative_and_jacobians(x + half * k1, u, c)
    k3, j3x, j3u = _derivative_and_jacobians(x + half * k2, u, c)
    _, j4x, j4u = _derivative_and_jacobians(x + dt * k3, u, c)
    dk2x = j2x + half * (j2x @ j1x)
    dk2u = j2u + half * (j2x @ j1u)
    dk3x = j3x + half * (j3x @ dk2x)
    dk3u = j3u + half * (j3x @ dk2u)
    dk4x = j4x + dt * (j4x @ dk3x)
    dk4u = j4u + dt * (j4x @ dk3u)
    sixth = dt / 6.0
    A = identity + sixth * (j1x + 2.0 * dk2x + 2.0 * dk3x + dk4x)
    B = sixth * (j1u + 2.0 * dk2u + 2.0 * dk3u + dk4u)
    return A, B


def discrete_jacobians(
    x: ArrayLike,
    u: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of `discrete_dynamics` (same arguments): A = dx_next/dx of
    shape (4, 4) or (TT, 4, 4) and B = dx_next/du of shape (4, 1) or (TT, 4, 1).

    Raises ValueError on wrong shapes, non-finite values, dt <= 0 or an unknown method.
    """
    x, u, p, dt, method = _check_arguments(x, u, params, dt, method)
    A, B = discrete_jacobians_unchecked(x.reshape(4, -1), u.reshape(1, -1), p, dt, method)
    return (A[0], B[0]) if x.ndim == 1 else (A, B)


def rollout(
    x0: ArrayLike,
    u: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> np.ndarray:
    """Simulate the discrete map from ``x0`` under the input sequence ``u``.

    ``x0`` (4,) is the initial state; ``u`` (1, TT) the inputs, u[:, t] acting from
    step t to t + 1 (the last drives no step); ``params``, ``dt``, ``method`` as for
    `discrete_dynamics`. Returns x (4, TT), x[:, 0] = x0.

    Raises
    ------
    ValueError
        On wrong shapes, non-finite values, dt <= 0 or an unknown method.
    FloatingPointError
        If the simulated state overflows (the message gives the step).
    """
    x0 = check_signal(x0, "x0", NUM_STATES, single=True)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (4,); got {x0.shape}")
    u = check_signal(u, "u", NUM_INPUTS)
    p, dt, method = check_params(params), check_dt(dt), check_method(method)
    c = model_coefficients(p)
    x = np.empty((NUM_STATES, u.shape[1]))
    state = x0.tolist()
    x[:, 0] = state
    inputs = u[0].tolist()
    for t in range(u.shape[1] - 1):
        try:
            state = coefficient_discrete_step(state, inputs[t], c, dt, method, math.sin, math.cos)
        except (OverflowError, ValueError):  # math.sin of an angle that overflowed
            x[:, t + 1] = math.inf
            break
        x[:, t + 1] = state
    if not np.all(np.isfinite(x)):
        bad = int(np.argmax(~np.all(np.isfinite(x), axis=0)))
        raise FloatingPointError(f"rollout diverged to a non-finite state at step {bad}")
    return x
