"""Independent computations the tests compare the package with: the report's terms of
the equation of motion written separately, the equilibria of both branches in closed
form, a MultibodyPlant of the arm, and the cost J(u) of a trajectory with its adjoint
gradient."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from flexarm_drake.control import newton
from flexarm_drake.model.multibody import add_arm
from flexarm_drake.model.params import ArmParameters

DEFAULT = ArmParameters()

# ----------------------------------------------------------------------------------
# The report's terms M, C, F and G (tests/test_dynamics.py, tests/test_multibody.py)
# ----------------------------------------------------------------------------------


def mass_matrix(theta, p: ArmParameters = DEFAULT) -> np.ndarray:
    """Mass matrix M(theta) [kg m^2]: (2, 2) for theta (2,), (TT, 2, 2) for (2, TT)."""
    a = p.I1 + p.I2 + p.m1 * p.r1**2 + p.m2 * (p.l1**2 + p.r2**2)
    b = p.m2 * p.l1 * p.r2
    d = p.I2 + p.m2 * p.r2**2
    c2 = np.cos(np.asarray(theta, dtype=float)[1])
    m = np.empty(c2.shape + (2, 2))
    m[..., 0, 0] = a + 2.0 * b * c2
    m[..., 0, 1] = m[..., 1, 0] = d + b * c2
    m[..., 1, 1] = d
    return m


def coriolis_vector(theta, theta_dot, p: ArmParameters = DEFAULT) -> np.ndarray:
    """Coriolis/centrifugal vector C(theta, theta_dot) [N m], shaped like theta."""
    b = p.m2 * p.l1 * p.r2
    s2 = np.sin(np.asarray(theta, dtype=float)[1])
    w1, w2 = theta_dot
    return np.array([-b * w2 * s2 * (w2 + 2.0 * w1), b * s2 * w1**2])


def gravity_vector(theta, p: ArmParameters = DEFAULT) -> np.ndarray:
    """Gravity torques G(theta) [N m], shaped like theta."""
    theta = np.asarray(theta, dtype=float)
    s12 = np.sin(theta[0] + theta[1])
    g1 = p.g * (p.m1 * p.r1 + p.m2 * p.l1)
    g2 = p.g * p.m2 * p.r2
    return np.array([g1 * np.sin(theta[0]) + g2 * s12, g2 * s12])


def friction_matrix(p: ArmParameters = DEFAULT) -> np.ndarray:
    """Viscous friction matrix F = diag(f1, f2) [N m s/rad]."""
    return np.diag([p.f1, p.f2])


def build_multibody_plant(params: ArmParameters | None = None) -> MultibodyPlant:
    """A finalized continuous-time MultibodyPlant holding just the arm."""
    plant = MultibodyPlant(0.0)
    add_arm(plant, params)
    plant.Finalize()
    return plant


# ----------------------------------------------------------------------------------
# Equilibria of both branches (tests/test_equilibria.py)
# ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EquilibriumResult:
    """x (4,), u (1,), whether it exists (``converged``), why not, its residual
    max |G(theta) - [u, 0]| [N m] and the branch."""

    x: np.ndarray
    u: np.ndarray
    converged: bool
    status: str
    residual: float
    branch: str


def solve_equilibrium(*, theta1=None, torque=None, branch="down", params=None, tolerance=1e-12):
    """The rest point G(theta) = [u, 0] given theta1 or the torque, in closed form.

    G = [g1 sin t1 + g2 sin(t1 + t2), g2 sin(t1 + t2)]: the second row gives t1 + t2 = 0
    ("down") or pi ("up"), the first then u = g1 sin(theta1), or theta1 = arcsin(u / g1)
    for a given torque (none when |u| > g1).
    """
    p = params or ArmParameters()
    if (theta1 is None) == (torque is None):
        raise ValueError("give exactly one of theta1 and torque")
    if branch not in ("down", "up"):
        raise ValueError(f"branch must be 'down' or 'up'; got {branch!r}")
    g1 = p.g * (p.m1 * p.r1 + p.m2 * p.l1)
    if theta1 is not None:
        u = g1 * math.sin(theta1)
    else:
        u = float(torque)
        if abs(u) > g1:
            status = f"no equilibrium: |torque| exceeds the largest gravity torque {g1:.6g} N m"
            return EquilibriumResult(
                np.full(4, np.nan), np.array([u]), False, status, math.inf, branch
            )
        theta1 = math.asin(u / g1)
    theta2 = (0.0 if branch == "down" else math.pi) - theta1
    gravity = gravity_vector(np.array([theta1, theta2]), p)
    residual = float(max(abs(gravity[0] - u), abs(gravity[1])))
    converged = residual < tolerance
    status = f"closed form (residual {residual:.3g} N m)"
    return EquilibriumResult(
        np.array([theta1, theta2, 0.0, 0.0]), np.array([u]), converged, status, residual, branch
    )


# ----------------------------------------------------------------------------------
# The cost of a trajectory and its gradient (tests/test_newton.py)
# ----------------------------------------------------------------------------------


def trajectory_cost(x, u, x_des, u_des, Q, R, QT) -> float:
    """J of a trajectory with plain numpy: the stage costs of t = 0 .. TT-2 plus the
    terminal cost at TT-1 (Q (4, 4), R (1, 1), QT (4, 4))."""
    ex = (np.asarray(x) - x_des).T
    eu = (np.asarray(u) - u_des).T
    stage = np.einsum("ti,ij,tj->", ex[:-1], Q, ex[:-1]) + np.einsum(
        "ti,ij,tj->", eu[:-1], R, eu[:-1]
    )
    return float(0.5 * (stage + ex[-1] @ QT @ ex[-1]))


def cost_and_gradient(u, x_des, u_des, Q, R, QT):
    """(J(u), dJ/du (1, TT), x) by the rollout and the adjoint pass of
    `flexarm_drake.control.newton.solve_trajectory` at the inputs u (1, TT)."""
    problem = newton.check_problem(x_des, u_des, Q, R, QT, None, 1e-3, "euler", None, u)
    kernels = newton.Kernels(problem)
    cost, x = kernels.rollout(problem.x0, problem.u_init)
    if not math.isfinite(cost):
        raise ValueError("the rollout of u is not finite")
    gradient = kernels.linearize(x, problem.u_init, False).gradient
    return float(cost), gradient[None, :], x
