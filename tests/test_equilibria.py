import math

import numpy as np
import pytest
import scipy.optimize
from helpers import gravity_vector, solve_equilibrium

from flexarm_drake.model.dynamics import continuous_dynamics
from flexarm_drake.model.equilibria import equilibrium, linearization_stability
from flexarm_drake.model.params import ArmParameters


@pytest.mark.parametrize("degrees", [-60.0, -30.0, 0.0, 45.0, 60.0, 90.0])
def test_equilibrium_is_a_rest_point(degrees):
    x_eq, u_eq = equilibrium(math.radians(degrees))
    assert x_eq[1] == -x_eq[0]
    np.testing.assert_allclose(continuous_dynamics(x_eq, u_eq), 0.0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("branch", ["down", "up"])
def test_solver_given_theta1(n, branch):
    params = ArmParameters.from_set(n)
    result = solve_equilibrium(theta1=0.7, branch=branch, params=params)
    assert result.converged, result.status
    np.testing.assert_allclose(continuous_dynamics(result.x, result.u, params), 0.0, atol=1e-12)
    total = math.remainder(result.x[0] + result.x[1], 2 * math.pi)
    assert abs(total - (0.0 if branch == "down" else math.pi)) < 1e-9 or (
        branch == "up" and abs(total + math.pi) < 1e-9
    )
    if branch == "down":
        np.testing.assert_allclose(result.u, equilibrium(0.7, params)[1], rtol=1e-12)


@pytest.mark.parametrize("branch", ["down", "up"])
def test_solver_given_torque(branch):
    result = solve_equilibrium(torque=-14.2, branch=branch)
    assert result.converged, result.status
    np.testing.assert_allclose(gravity_vector(result.x[:2]), [-14.2, 0.0], atol=1e-10)


def _rest_residual(unknowns, known, given, params):
    """G(theta) - [u, 0] with (theta2, u) unknown for a given theta1, or (theta1, theta2)
    for a given torque: the equations the closed form solves, for a generic root finder."""
    if given == "theta1":
        theta, u = [known, unknowns[0]], unknowns[1]
    else:
        u, theta = known, unknowns
    return gravity_vector(np.asarray(theta), params) - [u, 0.0]


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("branch", ["down", "up"])
@pytest.mark.parametrize("fraction", [-0.95, -0.4, 0.0, 0.3, 0.8])
def test_closed_form_agrees_with_a_root_finder(n, branch, fraction):
    """fsolve, started off the solution, lands on the closed-form point."""
    params = ArmParameters.from_set(n)
    g1 = params.g * (params.m1 * params.r1 + params.m2 * params.l1)
    offset = 0.0 if branch == "down" else math.pi
    # Given theta1: unknowns (theta2, u).
    theta1 = 1.4 * fraction
    result = solve_equilibrium(theta1=theta1, branch=branch, params=params)
    guess = [offset - theta1 + 0.2, 0.5 * g1]
    root, info, flag, message = scipy.optimize.fsolve(
        _rest_residual, guess, args=(theta1, "theta1", params), full_output=True
    )
    assert flag == 1, message
    np.testing.assert_allclose([result.x[1], result.u[0]], root, rtol=0, atol=1e-10)
    # Given the torque: unknowns (theta1, theta2).
    torque = fraction * g1
    result = solve_equilibrium(torque=torque, branch=branch, params=params)
    assert result.converged, result.status
    np.testing.assert_allclose(continuous_dynamics(result.x, result.u, params), 0.0, atol=1e-12)
    guess = [result.x[0] + 0.1, result.x[1] - 0.15]
    root, info, flag, message = scipy.optimize.fsolve(
        _rest_residual, guess, args=(torque, "torque", params), full_output=True
    )
    assert flag == 1, message
    np.testing.assert_allclose(result.x[:2], root, rtol=0, atol=1e-10)
    # The reported residual is the true one at the returned point, and at rounding level.
    actual = np.max(np.abs(_rest_residual(result.x[:2], torque, "torque", params)))
    assert result.residual == actual < 1e-13


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_largest_torque_holds_the_first_link_horizontal(sign):
    params = ArmParameters()
    g1 = params.g * (params.m1 * params.r1 + params.m2 * params.l1)
    result = solve_equilibrium(torque=sign * g1, params=params)
    assert result.converged, result.status
    # Newton's method converged slowly here (the Jacobian is singular at pi/2).
    assert result.x[0] == sign * math.pi / 2
    assert result.residual < 1e-13


def test_solver_reports_infeasible_torque():
    result = solve_equilibrium(torque=50.0)
    assert not result.converged
    assert "exceeds the largest gravity torque" in result.status


@pytest.mark.parametrize("theta1", [math.nan, math.inf, "0.1", None])
def test_equilibrium_arguments(theta1):
    with pytest.raises(ValueError, match="theta1 must be a finite real number"):
        equilibrium(theta1)
    with pytest.raises(ValueError, match="params must be an ArmParameters"):
        equilibrium(0.1, {"m1": 1.0})


def test_stability_of_the_two_branches():
    down = linearization_stability(*equilibrium(math.radians(60)))
    assert down.stable and down.spectral_radius < 1.0
    up = solve_equilibrium(theta1=math.radians(60), branch="up")
    report = linearization_stability(up.x, up.u)
    assert not report.stable and report.spectral_radius > 1.0
