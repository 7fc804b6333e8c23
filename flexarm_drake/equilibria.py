"""Equilibria of the arm and the stability of the discrete linearization there.

At rest (zero velocities) the dynamics reduce to G(theta) = [u, 0]: the second joint
is unactuated, so gravity must exert no torque on it, sin(theta1 + theta2) = 0. The
second link then hangs straight down (theta1 + theta2 = 0, the seed's choice) or points
straight up (theta1 + theta2 = pi), and the input is the gravity torque on joint 1.

- `equilibrium(theta1)` gives the seed's equilibrium in closed form.
- `solve_equilibrium` is the general numerical solver: given theta1 *or* the torque u
  and a branch ("down" or "up"), it solves G(theta) = [u, 0] by Newton's method and
  returns an `EquilibriumResult` whose ``status`` says why it failed when it does.
- `linearization_stability` gives the eigenvalues of the discrete linearization.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexarm_drake.dynamics import (
    DEFAULT_DT,
    check_dt,
    check_method,
    discrete_jacobians,
    gravity_vector,
)
from flexarm_drake.params import ArmParameters

BRANCHES = ("down", "up")


def _check_angle(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a real number (rad); got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite; got {value!r}")
    return float(value)


def equilibrium(theta1: float, params: ArmParameters | None = None):
    """Equilibrium with the second link hanging down, theta2 = -theta1.

    Parameters
    ----------
    theta1 : float
        Angle of the first link from the downward vertical [rad].
    params : ArmParameters, optional
        None means set 3.

    Returns
    -------
    x_eq : numpy.ndarray, shape (4,)
        [theta1, -theta1, 0, 0].
    u_eq : numpy.ndarray, shape (1,)
        The torque holding it, g (m1 r1 + m2 l1) sin(theta1) [N m].
    """
    p = params or ArmParameters()
    theta1 = _check_angle(theta1, "theta1")
    x_eq = np.array([theta1, -theta1, 0.0, 0.0])
    u_eq = np.array([p.g * (p.m1 * p.r1 + p.m2 * p.l1) * math.sin(theta1)])
    return x_eq, u_eq


@dataclasses.dataclass(frozen=True)
class EquilibriumResult:
    """Result of `solve_equilibrium`.

    Attributes
    ----------
    x : numpy.ndarray, shape (4,)
        The equilibrium state (velocities zero); the last iterate when not converged.
    u : numpy.ndarray, shape (1,)
        The holding torque [N m].
    converged : bool
        True when the residual is below the tolerance on the requested branch.
    status : str
        What happened, in words.
    iterations : int
        Newton iterations used.
    residual : float
        max |G(theta) - [u, 0]| at the returned point [N m].
    branch : str
        "down" or "up".
    """

    x: np.ndarray
    u: np.ndarray
    converged: bool
    status: str
    iterations: int
    residual: float
    branch: str


def solve_equilibrium(
    *,
    theta1: float | None = None,
    torque: float | None = None,
    branch: str = "down",
    params: ArmParameters | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 50,
) -> EquilibriumResult:
    """Solve G(theta) = [u, 0] for an equilibrium on the given branch, numerically.

    Exactly one of ``theta1`` (then theta2 and u are unknown) and ``torque`` (then
    theta1 and theta2 are unknown) is given. Newton's method runs on the residual
    G(theta) - [u, 0] with its analytic Jacobian from an initial guess on the branch.

    Parameters
    ----------
    theta1 : float, optional
        Prescribed angle of the first link [rad].
    torque : float, optional
        Prescribed holding torque [N m].
    branch : {"down", "up"}
        Second link hanging down (theta1 + theta2 = 0) or pointing up (= pi).
    params : ArmParameters, optional
        None means set 3.
    tolerance : float
        Residual tolerance [N m].
    max_iterations : int
        Newton iteration limit.

    Returns
    -------
    EquilibriumResult
        ``converged`` False with a ``status`` when no equilibrium exists (a torque
        beyond what gravity can balance) or Newton did not converge.

    Raises
    ------
    ValueError
        If not exactly one of theta1, torque is given, or on an unknown branch or
        non-finite values.
    """
    p = params or ArmParameters()
    if (theta1 is None) == (torque is None):
        raise ValueError("give exactly one of theta1 and torque")
    if branch not in BRANCHES:
        raise ValueError(f"branch must be one of {BRANCHES}; got {branch!r}")
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations must be a positive integer; got {max_iterations!r}")
    offset = 0.0 if branch == "down" else math.pi
    g1 = p.g * (p.m1 * p.r1 + p.m2 * p.l1)
    g2 = p.g * p.m2 * p.r2

    if theta1 is not None:
        theta1 = _check_angle(theta1, "theta1")
        # Unknowns (theta2, u); initial guess from the branch geometry, perturbed so
        # that the solver, not the guess, does the work.
        theta2 = offset - theta1 + 0.3
        u = 0.0
        for iteration in range(1, max_iterations + 1):
            s12 = math.sin(theta1 + theta2)
            residual = (g1 * math.sin(theta1) + g2 * s12 - u, g2 * s12)
            # d residual / d (theta2, u) = [[g2 c12, -1], [g2 c12, 0]]
            c12 = math.cos(theta1 + theta2)
            if abs(g2 * c12) < 1e-14:
                return _failed(
                    theta1,
                    theta2,
                    u,
                    p,
                    branch,
                    iteration,
                    "singular Jacobian (second link horizontal)",
                )
            step_theta2 = residual[1] / (g2 * c12)
            step_u = g2 * c12 * step_theta2 - residual[0]
            theta2 -= step_theta2
            u -= step_u
            if (
                max(abs(step_theta2), abs(step_u)) < 1e-15
                or _residual(theta1, theta2, u, p) < tolerance
            ):
                break
    else:
        torque = _check_angle(torque, "torque")
        # On either branch sin(theta1 + theta2) = 0 at the solution, so the torque must
        # be balanced by the first term alone: |u| <= g (m1 r1 + m2 l1).
        if abs(torque) > g1:
            return EquilibriumResult(
                x=np.full(4, np.nan),
                u=np.array([torque]),
                converged=False,
                status=(
                    f"no equilibrium: |torque| = {abs(torque):.6g} N m exceeds the largest "
                    f"gravity torque g (m1 r1 + m2 l1) = {g1:.6g} N m"
                ),
                iterations=0,
                residual=math.inf,
                branch=branch,
            )
        u = torque
        theta1 = 0.5 * math.asin(torque / g1)  # a guess, refined below
        theta2 = offset - theta1
        for iteration in range(1, max_iterations + 1):
            s1, c1 = math.sin(theta1), math.cos(theta1)
            s12, c12 = math.sin(theta1 + theta2), math.cos(theta1 + theta2)
            r1 = g1 * s1 + g2 * s12 - u
            r2 = g2 * s12
            # Jacobian wrt (theta1, theta2): [[g1 c1 + g2 c12, g2 c12], [g2 c12, g2 c12]]
            j11, j12, j22 = g1 * c1 + g2 * c12, g2 * c12, g2 * c12
            det = j11 * j22 - j12 * j12
            if abs(det) < 1e-14:
                return _failed(
                    theta1,
                    theta2,
                    u,
                    p,
                    branch,
                    iteration,
                    "singular Jacobian (first link horizontal)",
                )
            d1 = (j22 * r1 - j12 * r2) / det
            d2 = (j11 * r2 - j12 * r1) / det
            theta1 -= d1
            theta2 -= d2
            if max(abs(d1), abs(d2)) < 1e-15 or _residual(theta1, theta2, u, p) < tolerance:
                break

    residual = _residual(theta1, theta2, u, p)
    # Wrap theta1 + theta2 to (-pi, pi] to tell the branch the solver landed on.
    relative = math.remainder(theta1 + theta2, 2.0 * math.pi)
    on_branch = abs(relative) < 1e-6 if branch == "down" else abs(abs(relative) - math.pi) < 1e-6
    x = np.array([theta1, theta2, 0.0, 0.0])
    if residual >= tolerance:
        status = f"did not converge in {iteration} iterations (residual {residual:.3g} N m)"
        converged = False
    elif not on_branch:
        status = f"converged to the other branch (theta1 + theta2 = {relative:.6g} rad)"
        converged = False
    else:
        status = f"converged in {iteration} iterations (residual {residual:.3g} N m)"
        converged = True
    return EquilibriumResult(
        x=x,
        u=np.array([u]),
        converged=converged,
        status=status,
        iterations=iteration,
        residual=residual,
        branch=branch,
    )


def _residual(theta1: float, theta2: float, u: float, p: ArmParameters) -> float:
    gravity = gravity_vector(np.array([theta1, theta2]), p)
    return float(max(abs(gravity[0] - u), abs(gravity[1])))


def _failed(theta1, theta2, u, p, branch, iteration, reason) -> EquilibriumResult:
    return EquilibriumResult(
        x=np.array([theta1, theta2, 0.0, 0.0]),
        u=np.array([u]),
        converged=False,
        status=reason,
        iterations=iteration,
        residual=_residual(theta1, theta2, u, p),
        branch=branch,
    )


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """Eigenvalues of the discrete linearization A = dx_next/dx at a point.

    Attributes
    ----------
    eigenvalues : numpy.ndarray, shape (4,), complex
    spectral_radius : float
        max |eigenvalue|.
    stable : bool
        True when every eigenvalue lies strictly inside the unit circle.
    """

    eigenvalues: np.ndarray
    spectral_radius: float
    stable: bool


def linearization_stability(
    x_eq,
    u_eq,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> StabilityReport:
    """Eigenvalues and stability of the discrete linearization at (x_eq, u_eq)."""
    dt = check_dt(dt)
    method = check_method(method)
    A, _ = discrete_jacobians(x_eq, u_eq, params, dt, method)
    eigenvalues = np.linalg.eigvals(A)
    radius = float(np.max(np.abs(eigenvalues)))
    return StabilityReport(eigenvalues=eigenvalues, spectral_radius=radius, stable=radius < 1.0)
