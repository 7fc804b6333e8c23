import math

import numpy as np
import pytest

from flexarm_drake.dynamics import continuous_dynamics, gravity_vector
from flexarm_drake.equilibria import (
    equilibrium,
    linearization_stability,
    solve_equilibrium,
)
from flexarm_drake.params import ArmParameters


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
    np.testing.assert_allclose(continuous_dynamics(result.x, result.u, params), 0.0, atol=1e-10)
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


def test_solver_reports_infeasible_torque():
    result = solve_equilibrium(torque=50.0)
    assert not result.converged
    assert "exceeds the largest gravity torque" in result.status


def test_solver_arguments():
    with pytest.raises(ValueError, match="exactly one"):
        solve_equilibrium()
    with pytest.raises(ValueError, match="exactly one"):
        solve_equilibrium(theta1=0.1, torque=1.0)
    with pytest.raises(ValueError, match="branch"):
        solve_equilibrium(theta1=0.1, branch="sideways")
    with pytest.raises(ValueError, match="theta1 must be finite"):
        equilibrium(math.nan)


def test_stability_of_the_two_branches():
    down = linearization_stability(*equilibrium(math.radians(60)))
    assert down.stable and down.spectral_radius < 1.0
    up = solve_equilibrium(theta1=math.radians(60), branch="up")
    report = linearization_stability(up.x, up.u)
    assert not report.stable and report.spectral_radius > 1.0
