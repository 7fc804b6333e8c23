"""Equilibria of the arm and the stability of the discrete linearization there.

At rest G(theta) = [u, 0]: the unactuated second joint needs sin(theta1 + theta2) = 0.
`equilibrium` gives the report's choice, the second link hanging straight down, in
closed form; `linearization_stability` the eigenvalues of the linearization at a point.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_real
from flexarm_drake.model.dynamics import DEFAULT_DT, discrete_jacobians, model_coefficients
from flexarm_drake.model.params import ArmParameters, check_params


def equilibrium(
    theta1: float, params: ArmParameters | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Equilibrium with the second link hanging down at the first link's angle
    ``theta1`` [rad] from the downward vertical (``params`` None: set 3).

    Returns x_eq = [theta1, -theta1, 0, 0] (4,) and the torque holding it, u_eq =
    [g (m1 r1 + m2 l1) sin(theta1)] (1,) [N m]. Raises ValueError if theta1 is not a
    finite number or params not an `ArmParameters`.
    """
    gravity1 = model_coefficients(check_params(params)).gravity1
    theta1 = check_real(theta1, "theta1", "rad")
    return np.array([theta1, -theta1, 0.0, 0.0]), np.array([gravity1 * math.sin(theta1)])


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """Eigenvalues (4,) of the discrete linearization A = dx_next/dx at a point, their
    largest modulus, and whether all lie strictly inside the unit circle."""

    eigenvalues: np.ndarray
    spectral_radius: float
    stable: bool


def linearization_stability(
    x_eq: ArrayLike,
    u_eq: ArrayLike,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> StabilityReport:
    """Eigenvalues and stability of the discrete linearization at (x_eq, u_eq); the
    arguments as for `flexarm_drake.model.dynamics.discrete_jacobians`."""
    A, _ = discrete_jacobians(x_eq, u_eq, params, dt, method)
    eigenvalues = np.linalg.eigvals(A)
    radius = float(np.max(np.abs(eigenvalues)))
    return StabilityReport(eigenvalues=eigenvalues, spectral_radius=radius, stable=radius < 1.0)
