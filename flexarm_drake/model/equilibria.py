"""Equilibria of the arm and the stability of the discrete linearization there.

At rest (zero velocities) the dynamics reduce to G(theta) = [u, 0]: the second joint
is unactuated, so gravity must exert no torque on it, sin(theta1 + theta2) = 0. The
second link then hangs straight down (theta1 + theta2 = 0, the report's choice) or points
straight up (theta1 + theta2 = pi), and the input is the gravity torque on joint 1.

- `equilibrium(theta1)` gives the report's equilibrium in closed form.
- `solve_equilibrium` covers both branches: given theta1 *or* the torque u and a
  branch ("down" or "up"), it returns the solution of G(theta) = [u, 0], also in
  closed form, as an `EquilibriumResult` whose ``status`` says why there is none
  when there is none.
- `linearization_stability` gives the eigenvalues of the discrete linearization.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexarm_drake.checks import check_dt, check_positive_int, check_real
from flexarm_drake.model.dynamics import (
    DEFAULT_DT,
    check_method,
    discrete_jacobians,
    gravity_vector,
)
from flexarm_drake.model.params import ArmParameters

BRANCHES = ("down", "up")


def _largest_gravity_torque(p: ArmParameters) -> float:
    """g1 = g (m1 r1 + m2 l1) [N m], the holding torque at theta1 = pi/2 on both branches."""
    return p.g * (p.m1 * p.r1 + p.m2 * p.l1)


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
    theta1 = check_real(theta1, "theta1", "rad")
    x_eq = np.array([theta1, -theta1, 0.0, 0.0])
    u_eq = np.array([_largest_gravity_torque(p) * math.sin(theta1)])
    return x_eq, u_eq


@dataclasses.dataclass(frozen=True)
class EquilibriumResult:
    """Result of `solve_equilibrium`.

    Attributes
    ----------
    x : numpy.ndarray, shape (4,)
        The equilibrium state (velocities zero); NaN when no equilibrium exists.
    u : numpy.ndarray, shape (1,)
        The holding torque [N m].
    converged : bool
        True when an equilibrium exists and its residual is below the tolerance.
    status : str
        What happened, in words.
    iterations : int
        Always 0: the solution is in closed form (the field is kept from the former
        Newton solver).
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
    """The equilibrium on a branch with a given theta1 or a given torque, in closed form.

    At rest G(theta) = [u, 0] with G = [g1 sin t1 + g2 sin(t1 + t2), g2 sin(t1 + t2)],
    g1 = g (m1 r1 + m2 l1) and g2 = g m2 r2. The second row gives t1 + t2 = 0 ("down")
    or pi ("up"), so theta2 = -theta1 or pi - theta1, and the first row then leaves
    u = g1 sin(theta1). Exactly one of ``theta1`` (then u follows) and ``torque`` (then
    theta1 = arcsin(u / g1), the solution with |theta1| <= pi/2) is given.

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
        Residual tolerance [N m]: ``converged`` is True when the residual of the
        closed-form point, evaluated with `gravity_vector`, is below it.
    max_iterations : int
        Kept from the former Newton solver so that calls stay valid; it must still be
        a positive integer but no iteration runs (``iterations`` is always 0).

    Returns
    -------
    EquilibriumResult
        ``converged`` False with a ``status`` when no equilibrium exists (a torque
        beyond what gravity can balance, |torque| > g1; then ``x`` is NaN) or when
        the rounding residual is not below ``tolerance``.

    Raises
    ------
    ValueError
        If not exactly one of theta1, torque is given, or on an unknown branch,
        non-finite values or a max_iterations that is not a positive integer.
    """
    p = params or ArmParameters()
    if (theta1 is None) == (torque is None):
        raise ValueError("give exactly one of theta1 and torque")
    if branch not in BRANCHES:
        raise ValueError(f"branch must be one of {BRANCHES}; got {branch!r}")
    check_positive_int(max_iterations, "max_iterations")
    offset = 0.0 if branch == "down" else math.pi
    g1 = _largest_gravity_torque(p)

    if theta1 is not None:
        theta1 = check_real(theta1, "theta1", "rad")
        u = g1 * math.sin(theta1)
    else:
        u = check_real(torque, "torque", "N m")
        if abs(u) > g1:
            return EquilibriumResult(
                x=np.full(4, np.nan),
                u=np.array([u]),
                converged=False,
                status=(
                    f"no equilibrium: |torque| = {abs(u):.6g} N m exceeds the largest "
                    f"gravity torque g (m1 r1 + m2 l1) = {g1:.6g} N m"
                ),
                iterations=0,
                residual=math.inf,
                branch=branch,
            )
        theta1 = math.asin(u / g1)
    theta2 = offset - theta1

    residual = _residual(theta1, theta2, u, p)
    if residual < tolerance:
        converged = True
        status = f"closed form (residual {residual:.3g} N m)"
    else:
        converged = False
        status = (
            f"closed form residual {residual:.3g} N m is not below the tolerance "
            f"{tolerance:.3g} N m"
        )
    return EquilibriumResult(
        x=np.array([theta1, theta2, 0.0, 0.0]),
        u=np.array([u]),
        converged=converged,
        status=status,
        iterations=0,
        residual=residual,
        branch=branch,
    )


def _residual(theta1: float, theta2: float, u: float, p: ArmParameters) -> float:
    gravity = gravity_vector(np.array([theta1, theta2]), p)
    return float(max(abs(gravity[0] - u), abs(gravity[1])))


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
