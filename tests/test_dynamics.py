"""The hand-written dynamics: Jacobians against AutoDiffXd and finite differences,
vectorized against per-step evaluation, and the argument checks."""

import numpy as np
import pydrake.math as drake_math
import pytest
from helpers import coriolis_vector, gravity_vector, mass_matrix
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from flexarm_drake.model.dynamics import (
    METHODS,
    continuous_dynamics,
    discrete_dynamics,
    discrete_jacobians,
    discrete_step_generic,
    rollout,
)
from flexarm_drake.model.params import ArmParameters

PARAMETER_SETS = [ArmParameters.from_set(n) for n in (1, 2, 3)]


def random_samples(seed, count):
    rng = np.random.default_rng(seed)
    x = np.vstack([rng.uniform(-np.pi, np.pi, (2, count)), rng.uniform(-3.0, 3.0, (2, count))])
    u = rng.uniform(-40.0, 40.0, (1, count))
    return x, u


def autodiff_jacobians(x, u, params, dt, method):
    variables = InitializeAutoDiff(np.concatenate([x, u]))[:, 0]
    x_next = discrete_step_generic(
        list(variables[:4]), variables[4], params, dt, method, drake_math.sin, drake_math.cos
    )
    x_next = np.array(x_next)
    jacobian = ExtractGradient(x_next)
    return ExtractValue(x_next)[:, 0], jacobian[:, :4], jacobian[:, 4:]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("params", PARAMETER_SETS)
def test_jacobians_match_autodiff(method, params):
    x, u = random_samples(1, 40)
    for dt in (1e-3, 2e-2):
        A, B = discrete_jacobians(x, u, params, dt, method)
        for t in range(x.shape[1]):
            value, A_ad, B_ad = autodiff_jacobians(x[:, t], u[:, t], params, dt, method)
            np.testing.assert_allclose(
                value, discrete_dynamics(x[:, t], u[:, t], params, dt, method), rtol=0, atol=1e-14
            )
            np.testing.assert_allclose(A[t], A_ad, rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(B[t], B_ad, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("method", METHODS)
def test_jacobians_match_central_differences(method):
    params = ArmParameters()
    x, u = random_samples(2, 10)
    dt, h = 1e-2, 1e-6
    for t in range(x.shape[1]):
        A, B = discrete_jacobians(x[:, t], u[:, t], params, dt, method)
        A_fd = np.empty((4, 4))
        for j in range(4):
            step = np.zeros(4)
            step[j] = h
            A_fd[:, j] = (
                discrete_dynamics(x[:, t] + step, u[:, t], params, dt, method)
                - discrete_dynamics(x[:, t] - step, u[:, t], params, dt, method)
            ) / (2 * h)
        B_fd = (
            discrete_dynamics(x[:, t], u[:, t] + h, params, dt, method)
            - discrete_dynamics(x[:, t], u[:, t] - h, params, dt, method)
        )[:, None] / (2 * h)
        np.testing.assert_allclose(A, A_fd, atol=1e-8)
        np.testing.assert_allclose(B, B_fd, atol=1e-8)


@pytest.mark.parametrize("method", METHODS)
def test_vectorized_equals_per_step(method):
    x, u = random_samples(3, 200)
    params = ArmParameters.from_set(2)
    x_next = discrete_dynamics(x, u, params, 1e-3, method)
    xdot = continuous_dynamics(x, u, params)
    A, B = discrete_jacobians(x, u, params, 1e-3, method)
    assert x_next.shape == (4, 200) and xdot.shape == (4, 200)
    assert A.shape == (200, 4, 4) and B.shape == (200, 4, 1)
    for t in range(200):
        np.testing.assert_allclose(
            x_next[:, t],
            discrete_dynamics(x[:, t], u[:, t], params, 1e-3, method),
            rtol=1e-15,
            atol=1e-15,
        )
        np.testing.assert_allclose(
            xdot[:, t], continuous_dynamics(x[:, t], u[:, t], params), rtol=1e-15, atol=1e-14
        )
        A_t, B_t = discrete_jacobians(x[:, t], u[:, t], params, 1e-3, method)
        np.testing.assert_allclose(A[t], A_t, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(B[t], B_t, rtol=1e-15, atol=1e-15)


def test_continuous_dynamics_solves_the_seed_equation():
    """M q_ddot + C + F q_dot + G = [u, 0] at the computed accelerations."""
    params = ArmParameters()
    x, u = random_samples(4, 50)
    xdot = continuous_dynamics(x, u, params)
    M = mass_matrix(x[:2], params)
    left = (
        np.einsum("tij,jt->it", M, xdot[2:])
        + coriolis_vector(x[:2], x[2:], params)
        + np.diag([params.f1, params.f2]) @ x[2:]
        + gravity_vector(x[:2], params)
    )
    np.testing.assert_allclose(left, np.vstack([u, np.zeros_like(u)]), atol=1e-12)
    np.testing.assert_array_equal(xdot[:2], x[2:])


def test_euler_is_one_explicit_step():
    x, u = random_samples(5, 5)
    dt = 1e-3
    np.testing.assert_allclose(
        discrete_dynamics(x, u, dt=dt), x + dt * continuous_dynamics(x, u), rtol=1e-15
    )


def test_rk4_converges_at_fourth_order():
    """Halving dt divides the RK4 error over a fixed horizon by about 16."""
    x0 = np.array([0.5, -0.2, 0.3, -0.4])
    errors = []
    reference = rollout(x0, np.full((1, 2001), 3.0), dt=5e-4, method="rk4")[:, -1]
    for steps in (100, 200):
        dt = 1.0 / steps
        errors.append(
            np.abs(
                rollout(x0, np.full((1, steps + 1), 3.0), dt=dt, method="rk4")[:, -1] - reference
            ).max()
        )
    assert 12.0 < errors[0] / errors[1] < 20.0


def test_rollout_is_the_discrete_map():
    x0 = np.array([1.0, -1.0, 0.0, 0.0])
    u = np.linspace(0.0, 10.0, 300)[None, :]
    x = rollout(x0, u)
    np.testing.assert_array_equal(x[:, 0], x0)
    np.testing.assert_allclose(
        x[:, 1:], discrete_dynamics(x[:, :-1], u[:, :-1]), rtol=0, atol=1e-15
    )


@pytest.mark.parametrize(
    "x, u, match",
    [
        (np.zeros(3), np.zeros(1), r"x must have shape \(4,\)"),
        (np.zeros((4, 3, 1)), np.zeros(1), "x must have shape"),
        (np.zeros(4), np.zeros(2), r"u must have shape \(1,\)"),
        (np.zeros((4, 5)), np.zeros((1, 4)), "same length"),
        (np.zeros((4, 5)), np.zeros(1), "same length"),
        (np.array([0.0, np.nan, 0.0, 0.0]), np.zeros(1), "x must be finite"),
        (np.zeros(4), np.array([np.inf]), "u must be finite"),
        (np.zeros((4, 0)), np.zeros((1, 0)), "at least one time step"),
        ("abc", np.zeros(1), "x must be a real array"),
    ],
)
def test_bad_states_and_inputs(x, u, match):
    for function in (discrete_dynamics, discrete_jacobians):
        with pytest.raises(ValueError, match=match):
            function(x, u)
    with pytest.raises(ValueError, match=match):
        continuous_dynamics(x, u)


@pytest.mark.parametrize("dt", [0.0, -1e-3, np.nan, np.inf, "0.001", None])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt must be"):
        discrete_dynamics(np.zeros(4), np.zeros(1), dt=dt)
    with pytest.raises(ValueError, match="dt must be"):
        discrete_jacobians(np.zeros(4), np.zeros(1), dt=dt)


@pytest.mark.parametrize("method", ["Euler", "rk45", None, ""])
def test_unknown_method(method):
    with pytest.raises(ValueError, match="method must be one of"):
        discrete_dynamics(np.zeros(4), np.zeros(1), method=method)
    with pytest.raises(ValueError, match="method must be one of"):
        discrete_jacobians(np.zeros(4), np.zeros(1), method=method)


def test_bad_params():
    with pytest.raises(ValueError, match="params must be an ArmParameters"):
        discrete_dynamics(np.zeros(4), np.zeros(1), params={"m1": 1.0})
