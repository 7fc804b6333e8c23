"""Dynamics of the flexible arm: the report's equations, their discretization, Jacobians.

The arm obeys (report, eq. 1.1)

    M(theta) theta_ddot + C(theta, theta_dot) + F theta_dot + G(theta) = [u, 0]

with the state x = [theta1, theta2, theta1_dot, theta2_dot] (rad, rad/s; theta1 of the
first link from the downward vertical, theta2 of the second link relative to the first)
and the input u, the torque on the first joint (N m). C is the Coriolis/centrifugal
*vector* of the report (it already contains the velocities).

The equations depend on the parameters only through seven numbers, the
`ModelCoefficients`; `model_coefficients` derives them from `ArmParameters` (or from
any object with its fields, of any scalar type) and is the one place that does.
`continuous_dynamics` gives xdot = f(x, u); `discrete_dynamics` one step of forward
Euler (the report's method) or of the classical Runge-Kutta method with the input held
over the step; `discrete_jacobians` their exact analytic Jacobians A = dx_next/dx and
B = dx_next/du. The public functions are vectorized over time: a state of shape (4,) or
(4, TT) with an input of shape (1,) or (1, TT) evaluates all TT steps at once; matrices
over time come back as (TT, rows, cols) stacks.

Where the equations are written:

- `_accelerations` is the one formulation behind `continuous_dynamics`,
  `discrete_dynamics`, `rollout` and the ``*_generic`` functions, which also run it on
  Drake's scalar types (AutoDiffXd, symbolic Expression) for the Drake plants.
- `_derivative_and_jacobians` is a hand-differentiated copy behind
  `discrete_jacobians`; tests/test_dynamics.py checks it against AutoDiffXd through
  the formulation above and against central differences, and tests/test_multibody.py
  checks the equations against Drake's MultibodyPlant.
- `flexarm_drake.control.newton_kernels` holds numba-compiled copies of the step and of
  its Jacobian; tests/test_newton.py checks that its rollout is bit-identical to
  `rollout` and its second derivatives against differences of `discrete_jacobians`.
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

# The generic equations' state (four components of any scalar type, or arrays over time)
# and the sin or cos of that type (math's, numpy's, pydrake's).
Signal = Sequence[Any] | np.ndarray
Function = Callable[[Any], Any]

NUM_STATES = 4
NUM_INPUTS = 1
METHODS = ("euler", "rk4")
DEFAULT_DT = 1e-3


class ModelCoefficients(typing.NamedTuple):
    """The seven numbers the equations of motion depend on (any scalar type).

    M = [[a + 2 b cos t2, d + b cos t2], [d + b cos t2, d]], the gravity torques
    gravity1 sin t1 + gravity2 sin(t1 + t2) and gravity2 sin(t1 + t2), and the joint
    frictions f1, f2. Physical parameters with the same coefficients give the same arm.
    """

    a: float
    b: float
    d: float
    gravity1: float
    gravity2: float
    f1: float
    f2: float


def model_coefficients(p: ArmParameters | ParameterValues) -> ModelCoefficients:
    """The `ModelCoefficients` of the parameters ``p`` (an `ArmParameters` or anything
    with its fields, of any scalar type; unchecked)."""
    return ModelCoefficients(
        a=p.I1 + p.I2 + p.m1 * p.r1**2 + p.m2 * (p.l1**2 + p.r2**2),
        b=p.m2 * p.l1 * p.r2,
        d=p.I2 + p.m2 * p.r2**2,
        gravity1=p.g * (p.m1 * p.r1 + p.m2 * p.l1),
        gravity2=p.g * p.m2 * p.r2,
        f1=p.f1,
        f2=p.f2,
    )


# ----------------------------------------------------------------------------------
# The equations for any scalar type (the shared formulation; see the module docstring)
# ----------------------------------------------------------------------------------


def _accelerations(theta1, theta2, w1, w2, u, c: ModelCoefficients, sin, cos):
    """Joint accelerations from the report's equations, for any scalar type.

    The arguments may be floats, numpy arrays (one entry per time step) or Drake
    scalars; ``sin`` and ``cos`` are the matching functions.
    """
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


def coefficient_state_derivative(
    x: Signal, u: Any, c: ModelCoefficients, sin: Function, cos: Function
) -> tuple[Any, ...]:
    """xdot = f(x, u) from the `ModelCoefficients` ``c``, for any scalar type."""
    acc1, acc2 = _accelerations(x[0], x[1], x[2], x[3], u, c, sin, cos)
    return (x[2], x[3], acc1, acc2)


def coefficient_discrete_step(
    x: Signal,
    u: Any,
    c: ModelCoefficients,
    dt: float,
    method: str,
    sin: Function,
    cos: Function,
) -> tuple[Any, ...]:
    """One step of the discrete map from the `ModelCoefficients` ``c`` (any scalar type).

    ``method`` is "euler" (x + dt f(x, u)) or "rk4" (classical Runge-Kutta with u held
    over the step); unchecked.
    """
    k1 = coefficient_state_derivative(x, u, c, sin, cos)
    if method == "euler":
        return tuple(xi + dt * ki for xi, ki in zip(x, k1))
    half = 0.5 * dt
    k2 = coefficient_state_derivative(
        tuple(xi + half * ki for xi, ki in zip(x, k1)), u, c, sin, cos
    )
    k3 = coefficient_state_derivative(
        tuple(xi + half * ki for xi, ki in zip(x, k2)), u, c, sin, cos
    )
    k4 = coefficient_state_derivative(tuple(xi + dt * ki for xi, ki in zip(x, k3)), u, c, sin, cos)
    sixth = dt / 6.0
    return tuple(
        xi + sixth * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)
    )


def state_derivative_generic(
    x: Signal, u: Any, p: ArmParameters | ParameterValues, sin: Function, cos: Function
) -> tuple[Any, ...]:
    """xdot = f(x, u) as a tuple of four components from the parameters ``p`` (any
    scalar type: floats, arrays over time, AutoDiffXd or Expression; unchecked)."""
    return coefficient_state_derivative(x, u, model_coefficients(p), sin, cos)


def discrete_step_generic(
    x: Signal,
    u: Any,
    p: ArmParameters | ParameterValues,
    dt: float,
    method: str,
    sin: Function,
    cos: Function,
) -> tuple[Any, ...]:
    """One step of the discrete map as a tuple of four components from the parameters
    ``p`` (any scalar type; unchecked)."""
    return coefficient_discrete_step(x, u, model_coefficients(p), dt, method, sin, cos)


def discrete_dynamics_unchecked(
    x: Sequence[float], u: float, p: ArmParameters | ParameterValues, dt: float, method: str
) -> tuple[float, ...]:
    """One step of the discrete map for one float sample, as a tuple of four floats:
    the arithmetic of `discrete_dynamics` without its checks."""
    return discrete_step_generic(x, u, p, dt, method, math.sin, math.cos)


# ----------------------------------------------------------------------------------
# Public, vectorized, float entry points
# ----------------------------------------------------------------------------------


def check_method(method: Any) -> str:
    """Return ``method`` or raise ValueError unless it is one of METHODS."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    return method


def _check_state_and_input(x, u) -> tuple[np.ndarray, np.ndarray]:
    x = check_signal(x, "x", NUM_STATES, single=True)
    u = check_signal(u, "u", NUM_INPUTS, single=True)
    if x.ndim != u.ndim or (x.ndim == 2 and x.shape[1] != u.shape[1]):
        raise ValueError(
            "x and u must both be single samples, shapes (4,) and (1,), or both sequences "
            f"of the same length, shapes (4, TT) and (1, TT); got {x.shape} and {u.shape}"
        )
    return x, u


def continuous_dynamics(
    x: ArrayLike, u: ArrayLike, params: ArmParameters | None = None
) -> np.ndarray:
    """Time derivative of the state, xdot = f(x, u).

    Parameters
    ----------
    x : array_like, shape (4,) or (4, TT)
        State [theta1, theta2, theta1_dot, theta2_dot] in rad and rad/s.
    u : array_like, shape (1,) or (1, TT)
        Torque on the first joint [N m].
    params : ArmParameters, optional
        Physical parameters; None means set 3.

    Returns
    -------
    numpy.ndarray, shape like x
        [theta1_dot, theta2_dot, theta1_ddot, theta2_ddot].

    Raises
    ------
    ValueError
        On wrong shapes or non-finite values.
    """
    p = check_params(params)
    x, u = _check_state_and_input(x, u)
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
    """State at the next time step, x_next = f_d(x, u).

    Parameters
    ----------
    x : array_like, shape (4,) or (4, TT)
        State(s) at time t (rad, rad/s).
    u : array_like, shape (1,) or (1, TT)
        Torque(s) at time t [N m], held constant over the step.
    params : ArmParameters, optional
        Physical parameters; None means set 3.
    dt : float
        Time step [s], > 0. Default 1e-3 (the report's).
    method : {"euler", "rk4"}
        Forward Euler (the report's discretization) or classical Runge-Kutta.

    Returns
    -------
    numpy.ndarray, shape like x
        The state one step later, for every column at once.

    Raises
    ------
    ValueError
        On wrong shapes, non-finite values, dt <= 0, an unknown method, or a step
        that overflows to a non-finite state (a huge input or velocity).
    """
    p = check_params(params)
    x, u = _check_state_and_input(x, u)
    dt = check_dt(dt)
    method = check_method(method)
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            if x.ndim == 1:
                x_next = np.array(
                    discrete_dynamics_unchecked(x.tolist(), float(u[0]), p, dt, method)
                )
            else:
                x_next = np.array(discrete_step_generic(x, u[0], p, dt, method, np.sin, np.cos))
        except (OverflowError, ValueError):  # math.sin of an overflowed angle (RK4 stages)
            x_next = np.full(x.shape, np.inf)
    if not np.all(np.isfinite(x_next)):
        raise ValueError(
            "x and u must keep the next state finite: the step overflows (|u| up to "
            f"{float(np.max(np.abs(u))):.3g} N m, |x| up to {float(np.max(np.abs(x))):.3g})"
        )
    return x_next


def _derivative_and_jacobians(x: np.ndarray, u: np.ndarray, c: ModelCoefficients):
    """Return f (4, TT), df/dx (TT, 4, 4) and df/du (TT, 4, 1) for x (4, TT), u (TT,)."""
    theta1, theta2, w1, w2 = x
    a, b, d, g1, g2 = c.a, c.b, c.d, c.gravity1, c.gravity2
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

    tau1 = u + b * s2 * w2 * (w2 + 2.0 * w1) - c.f1 * w1 - g1 * s1 - g2 * s12
    tau2 = -b * s2 * w1 * w1 - c.f2 * w2 - g2 * s12
    acc1 = inv11 * tau1 + inv12 * tau2
    acc2 = inv12 * tau1 + inv22 * tau2

    # d(acc)/dz = M^-1 (d tau/dz - dM/dz acc); only theta2 enters M.
    dtau1 = (
        -g1 * c1 - g2 * c12,  # theta1
        b * c2 * w2 * (w2 + 2.0 * w1) - g2 * c12,  # theta2
        2.0 * b * s2 * w2 - c.f1,  # theta1_dot
        2.0 * b * s2 * (w1 + w2),  # theta2_dot
    )
    dtau2 = (
        -g2 * c12,
        -b * c2 * w1 * w1 - g2 * c12,
        -2.0 * b * s2 * w1,
        np.full_like(w1, -c.f2),
    )
    dm11 = -2.0 * b * s2
    dm12 = -b * s2

    n = x.shape[1]
    jac_x = np.zeros((n, 4, 4))
    jac_x[:, 0, 2] = 1.0
    jac_x[:, 1, 3] = 1.0
    for j in range(4):
        v1 = dtau1[j]
        v2 = dtau2[j]
        if j == 1:
            v1 = v1 - (dm11 * acc1 + dm12 * acc2)
            v2 = v2 - dm12 * acc1
        jac_x[:, 2, j] = inv11 * v1 + inv12 * v2
        jac_x[:, 3, j] = inv12 * v1 + inv22 * v2
    jac_u = np.zeros((n, 4, 1))
    jac_u[:, 2, 0] = inv11
    jac_u[:, 3, 0] = inv12
    f = np.array([w1, w2, acc1, acc2])
    return f, jac_x, jac_u


def discrete_jacobians_unchecked(
    x: np.ndarray, u: np.ndarray, p: ArmParameters, dt: float, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """A (TT, 4, 4) and B (TT, 4, 1) of `discrete_jacobians` along a float trajectory
    x (4, TT), u (1, TT), for callers that have checked their arguments."""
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
    dk1x, dk1u = j1x, j1u
    dk2x = j2x + half * (j2x @ dk1x)
    dk2u = j2u + half * (j2x @ dk1u)
    dk3x = j3x + half * (j3x @ dk2x)
    dk3u = j3u + half * (j3x @ dk2u)
    dk4x = j4x + dt * (j4x @ dk3x)
    dk4u = j4u + dt * (j4x @ dk3u)
    sixth = dt / 6.0
    A = identity + sixth * (dk1x + 2.0 * dk2x + 2.0 * dk3x + dk4x)
    B = sixth * (dk1u + 2.0 * dk2u + 2.0 * dk3u + dk4u)
    return A, B


def discrete_jacobians(
    x: ArrayLike,
    u: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of `discrete_dynamics`: A = dx_next/dx and B = dx_next/du.

    Parameters
    ----------
    x, u, params, dt, method
        As for `discrete_dynamics`.

    Returns
    -------
    A : numpy.ndarray, shape (4, 4) or (TT, 4, 4)
    B : numpy.ndarray, shape (4, 1) or (TT, 4, 1)

    Raises
    ------
    ValueError
        On wrong shapes, non-finite values, dt <= 0 or an unknown method.
    """
    p = check_params(params)
    x, u = _check_state_and_input(x, u)
    dt = check_dt(dt)
    method = check_method(method)
    if x.ndim == 1:
        A, B = discrete_jacobians_unchecked(x[:, None], u[:, None], p, dt, method)
        return A[0], B[0]
    return discrete_jacobians_unchecked(x, u, p, dt, method)


def rollout(
    x0: ArrayLike,
    u: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> np.ndarray:
    """Simulate the discrete map from ``x0`` under the input sequence ``u``.

    Parameters
    ----------
    x0 : array_like, shape (4,)
        Initial state.
    u : array_like, shape (1, TT)
        Inputs; u[:, t] acts from step t to t + 1.
    params, dt, method
        As for `discrete_dynamics`.

    Returns
    -------
    numpy.ndarray, shape (4, TT)
        x[:, 0] = x0 and x[:, t + 1] = discrete_dynamics(x[:, t], u[:, t]); the last
        input sample only matters as the terminal input (it drives no further step).

    Raises
    ------
    ValueError
        On wrong shapes, non-finite values, dt <= 0 or an unknown method.
    FloatingPointError
        If the simulated state overflows (the message gives the step).
    """
    p = check_params(params)
    x0 = check_signal(x0, "x0", NUM_STATES, single=True)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (4,); got {x0.shape}")
    u = check_signal(u, "u", NUM_INPUTS, single=True)
    if u.ndim != 2:
        raise ValueError(f"u must have shape (1, TT); got {u.shape}")
    dt = check_dt(dt)
    method = check_method(method)
    c = model_coefficients(p)
    n = u.shape[1]
    x = np.empty((NUM_STATES, n))
    state = x0.tolist()
    x[:, 0] = state
    inputs = u[0].tolist()
    for t in range(n - 1):
        try:
            state = coefficient_discrete_step(state, inputs[t], c, dt, method, math.sin, math.cos)
        except (OverflowError, ValueError):  # math.sin of an angle that overflowed
            raise FloatingPointError(
                f"rollout diverged to a non-finite state by step {t + 1}"
            ) from None
        x[:, t + 1] = state
    if not np.all(np.isfinite(x)):
        bad = int(np.argmax(~np.all(np.isfinite(x), axis=0)))
        raise FloatingPointError(f"rollout diverged to a non-finite state at step {bad}")
    return x
