"""Dynamics of the flexible arm: the report's equations, their discretization, Jacobians.

The arm obeys (report, eq. 1.1)

    M(theta) theta_ddot + C(theta, theta_dot) + F theta_dot + G(theta) = [u, 0]

with the state x = [theta1, theta2, theta1_dot, theta2_dot] (rad, rad/s; theta1 of the
first link from the downward vertical, theta2 of the second link relative to the first)
and the input u, the torque on the first joint (N m). Here C is the Coriolis/centrifugal
*vector* of the report (it already contains the velocities).

`continuous_dynamics` gives xdot = f(x, u); `discrete_dynamics` one step of forward
Euler (the report's method) or of the classical Runge-Kutta method with the input held
over the step; `discrete_jacobians` their exact analytic Jacobians A = dx_next/dx and
B = dx_next/du. Every function is vectorized over time: a state of shape (4,) or
(4, TT) with an input of shape (1,) or (1, TT) evaluates all TT steps at once; matrices
over time come back as (TT, rows, cols) stacks.

Where the equations are written:

- `_accelerations` (with `ModelCoefficients`) is the one formulation behind
  `continuous_dynamics`, `discrete_dynamics`, `rollout` and the ``*_generic`` functions;
  the latter run it on Drake's scalar types too (AutoDiffXd, symbolic Expression), so
  `flexarm_drake.systems.plant.FlexibleArm` and the C++ `SymbolicFlexibleArm` evaluate it as well.
- `_continuous_derivative_and_jacobians` is a separate, hand-differentiated copy
  behind `discrete_jacobians`; tests/test_dynamics.py checks it against AutoDiffXd
  through the formulation above and against central differences.
- `mass_matrix`, `coriolis_vector` and `gravity_vector` write the terms of the report's
  equation separately; tests/test_dynamics.py checks that `continuous_dynamics`
  solves it with them, and tests/test_multibody.py checks them against Drake's
  MultibodyPlant.
- `flexarm_drake.control.newton_kernels` holds numba-compiled copies of the step and of its
  Jacobian (for complex arguments); tests/test_newton.py checks that its rollout is
  bit-identical to `rollout` and that its second derivatives match differences of
  `discrete_jacobians`.
"""

from __future__ import annotations

import math
import typing

import numpy as np

from flexarm_drake.checks import check_dt, check_signal
from flexarm_drake.model.params import ArmParameters, check_params

NUM_STATES = 4
NUM_INPUTS = 1
METHODS = ("euler", "rk4")
DEFAULT_DT = 1e-3


# ----------------------------------------------------------------------------------
# The equations for any scalar type (the shared formulation; see the module docstring)
# ----------------------------------------------------------------------------------


class ModelCoefficients(typing.NamedTuple):
    """The seven numbers the equations of motion depend on (any scalar type).

    M = [[a + 2 b cos t2, d + b cos t2], [d + b cos t2, d]], the gravity torques
    gravity1 sin t1 + gravity2 sin(t1 + t2) and gravity2 sin(t1 + t2), and the joint
    frictions f1, f2. Physical parameters with the same coefficients give the same arm;
    `model_coefficients` computes them from `ArmParameters`.
    """

    a: float
    b: float
    d: float
    gravity1: float
    gravity2: float
    f1: float
    f2: float


def model_coefficients(p: ArmParameters) -> ModelCoefficients:
    """The `ModelCoefficients` of the parameters ``p`` (any scalar type, unchecked)."""
    return ModelCoefficients(
        a=p.I1 + p.I2 + p.m1 * p.r1**2 + p.m2 * (p.l1**2 + p.r2**2),
        b=p.m2 * p.l1 * p.r2,
        d=p.I2 + p.m2 * p.r2**2,
        gravity1=p.g * (p.m1 * p.r1 + p.m2 * p.l1),
        gravity2=p.g * p.m2 * p.r2,
        f1=p.f1,
        f2=p.f2,
    )


def _inertia_constants(p: ArmParameters):
    """Return the constants (a, b, d) of M = [[a + 2 b cos t2, d + b cos t2], [., d]]."""
    c = model_coefficients(p)
    return c.a, c.b, c.d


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


def coefficient_state_derivative(x, u, c: ModelCoefficients, sin, cos):
    """xdot = f(x, u) from the `ModelCoefficients` ``c``, for any scalar type."""
    acc1, acc2 = _accelerations(x[0], x[1], x[2], x[3], u, c, sin, cos)
    return (x[2], x[3], acc1, acc2)


def coefficient_discrete_step(x, u, c: ModelCoefficients, dt: float, method: str, sin, cos):
    """One step of the discrete map from the `ModelCoefficients` ``c`` (any scalar type).

    ``method`` is "euler" (x + dt f(x, u)) or "rk4" (classical Runge-Kutta with u held
    over the step). No argument checking is done here.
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


def state_derivative_generic(x, u, p: ArmParameters, sin, cos):
    """Return xdot = f(x, u) as a tuple of four components, for any scalar type.

    ``x`` is any sequence of four components and ``u`` one component (floats, arrays
    over time, AutoDiffXd or Expression); no argument checking is done here.
    """
    return coefficient_state_derivative(x, u, model_coefficients(p), sin, cos)


def discrete_step_generic(x, u, p: ArmParameters, dt: float, method: str, sin, cos):
    """Return one step of the discrete map as a tuple of four components.

    ``method`` is "euler" (x + dt f(x, u)) or "rk4" (classical Runge-Kutta with u held
    over the step). Works on any scalar type; no argument checking is done here.
    """
    return coefficient_discrete_step(x, u, model_coefficients(p), dt, method, sin, cos)


# ----------------------------------------------------------------------------------
# Argument checking
# ----------------------------------------------------------------------------------


def check_method(method) -> str:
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


def _check_theta(theta, name: str) -> np.ndarray:
    return check_signal(theta, name, 2, single=True)


# ----------------------------------------------------------------------------------
# The report's matrices, for inspection and the MultibodyPlant cross-check
# ----------------------------------------------------------------------------------


def mass_matrix(theta, params: ArmParameters | None = None) -> np.ndarray:
    """Mass matrix M(theta) [kg m^2]: (2, 2) for theta of shape (2,), (TT, 2, 2) for (2, TT)."""
    p = check_params(params)
    theta = _check_theta(theta, "theta")
    a, b, d = _inertia_constants(p)
    c2 = np.cos(theta[1])
    m = np.empty(c2.shape + (2, 2))
    m[..., 0, 0] = a + 2.0 * b * c2
    m[..., 0, 1] = d + b * c2
    m[..., 1, 0] = d + b * c2
    m[..., 1, 1] = d
    return m


def coriolis_vector(theta, theta_dot, params: ArmParameters | None = None) -> np.ndarray:
    """Coriolis/centrifugal vector C(theta, theta_dot) [N m], shaped like theta."""
    p = check_params(params)
    theta = _check_theta(theta, "theta")
    theta_dot = _check_theta(theta_dot, "theta_dot")
    if theta.shape != theta_dot.shape:
        raise ValueError(
            f"theta and theta_dot must have the same shape; got {theta.shape} and "
            f"{theta_dot.shape}"
        )
    b = p.m2 * p.l1 * p.r2
    s2 = np.sin(theta[1])
    w1, w2 = theta_dot
    return np.array([-b * w2 * s2 * (w2 + 2.0 * w1), b * s2 * w1**2])


def gravity_vector(theta, params: ArmParameters | None = None) -> np.ndarray:
    """Gravity torques G(theta) [N m], shaped like theta."""
    p = check_params(params)
    theta = _check_theta(theta, "theta")
    s12 = np.sin(theta[0] + theta[1])
    return np.array(
        [
            p.g * (p.m1 * p.r1 + p.m2 * p.l1) * np.sin(theta[0]) + p.g * p.m2 * p.r2 * s12,
            p.g * p.m2 * p.r2 * s12,
        ]
    )


def friction_matrix(params: ArmParameters | None = None) -> np.ndarray:
    """Viscous friction matrix F = diag(f1, f2) [N m s/rad]."""
    p = check_params(params)
    return np.diag([p.f1, p.f2])


# ----------------------------------------------------------------------------------
# Public, vectorized, float entry points
# ----------------------------------------------------------------------------------


def _state_derivative_array(x: np.ndarray, u: np.ndarray, p: ArmParameters) -> np.ndarray:
    if x.ndim == 1:
        return np.array(state_derivative_generic(x.tolist(), float(u[0]), p, math.sin, math.cos))
    return np.array(state_derivative_generic(x, u[0], p, np.sin, np.cos))


def continuous_dynamics(x, u, params: ArmParameters | None = None) -> np.ndarray:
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
    return _state_derivative_array(x, u, p)


def discrete_dynamics_unchecked(x, u: float, p: ArmParameters, dt: float, method: str):
    """One step of the discrete map for one float sample, as a tuple of four floats.

    The arithmetic of `discrete_dynamics` for a single sample without argument checks:
    the hot path of the Drake plant and of sequential rollouts.
    """
    return discrete_step_generic(x, u, p, dt, method, math.sin, math.cos)


def discrete_dynamics(
    x, u, params: ArmParameters | None = None, dt: float = DEFAULT_DT, method: str = "euler"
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


def _continuous_derivative_and_jacobians(x: np.ndarray, u: np.ndarray, p: ArmParameters):
    """Return f (4, TT), df/dx (TT, 4, 4) and df/du (TT, 4, 1) for x (4, TT), u (TT,)."""
    theta1, theta2, w1, w2 = x
    a, b, d = _inertia_constants(p)
    s2 = np.sin(theta2)
    c2 = np.cos(theta2)
    s1 = np.sin(theta1)
    c1 = np.cos(theta1)
    s12 = np.sin(theta1 + theta2)
    c12 = np.cos(theta1 + theta2)
    g1 = p.g * (p.m1 * p.r1 + p.m2 * p.l1)
    g2 = p.g * p.m2 * p.r2

    m11 = a + 2.0 * b * c2
    m12 = d + b * c2
    m22 = d
    det = m11 * m22 - m12 * m12
    inv11 = m22 / det
    inv12 = -m12 / det
    inv22 = m11 / det

    tau1 = u + b * s2 * w2 * (w2 + 2.0 * w1) - p.f1 * w1 - g1 * s1 - g2 * s12
    tau2 = -b * s2 * w1 * w1 - p.f2 * w2 - g2 * s12
    acc1 = inv11 * tau1 + inv12 * tau2
    acc2 = inv12 * tau1 + inv22 * tau2

    # d(acc)/dz = M^-1 (d tau/dz - dM/dz acc); only theta2 enters M.
    dtau1 = (
        -g1 * c1 - g2 * c12,  # theta1
        b * c2 * w2 * (w2 + 2.0 * w1) - g2 * c12,  # theta2
        2.0 * b * s2 * w2 - p.f1,  # theta1_dot
        2.0 * b * s2 * (w1 + w2),  # theta2_dot
    )
    dtau2 = (
        -g2 * c12,
        -b * c2 * w1 * w1 - g2 * c12,
        -2.0 * b * s2 * w1,
        np.full_like(w1, -p.f2),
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


def discrete_jacobians(
    x, u, params: ArmParameters | None = None, dt: float = DEFAULT_DT, method: str = "euler"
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
    single = x.ndim == 1
    if single:
        x = x[:, None]
        u = u[:, None]
    A, B = _discrete_jacobians_batch(x, u[0], p, dt, method)
    if single:
        return A[0], B[0]
    return A, B


def _discrete_jacobians_batch(x: np.ndarray, u: np.ndarray, p, dt: float, method: str):
    """A (TT, 4, 4) and B (TT, 4, 1) for checked x (4, TT) and u (TT,)."""
    identity = np.eye(NUM_STATES)
    k1, j1x, j1u = _continuous_derivative_and_jacobians(x, u, p)
    if method == "euler":
        return identity + dt * j1x, dt * j1u
    # Chain rule through the Runge-Kutta stages, input held over the step.
    half = 0.5 * dt
    k2, j2x, j2u = _continuous_derivative_and_jacobians(x + half * k1, u, p)
    k3, j3x, j3u = _continuous_derivative_and_jacobians(x + half * k2, u, p)
    _, j4x, j4u = _continuous_derivative_and_jacobians(x + dt * k3, u, p)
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


def rollout(
    x0, u, params: ArmParameters | None = None, dt: float = DEFAULT_DT, method: str = "euler"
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
    n = u.shape[1]
    x = np.empty((NUM_STATES, n))
    state = x0.tolist()
    x[:, 0] = state
    inputs = u[0].tolist()
    for t in range(n - 1):
        try:
            state = discrete_dynamics_unchecked(state, inputs[t], p, dt, method)
        except (OverflowError, ValueError):  # math.sin of an angle that overflowed
            raise FloatingPointError(
                f"rollout diverged to a non-finite state by step {t + 1}"
            ) from None
        x[:, t + 1] = state
    if not np.all(np.isfinite(x)):
        bad = int(np.argmax(~np.all(np.isfinite(x), axis=0)))
        raise FloatingPointError(f"rollout diverged to a non-finite state at step {bad}")
    return x
