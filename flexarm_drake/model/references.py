"""Desired curves for trajectory generation: segment shapes, interpolation, the study's
two references.

A curve passes through knot values v_i at knot times t_0 = 0 < ... < t_{p-1}; on
segment i it is v_i + (v_{i+1} - v_i) phi(s), s = (t - t_i) / (t_{i+1} - t_i), with phi
rising from 0 to 1 with zero slope at both ends: ``"sigmoid"`` (a logistic step of
steepness `SIGMOID_STEEPNESS`, rescaled to hit 0 and 1), ``"cubic"`` (3 s^2 - 2 s^3) or
``"exponential"`` (the report's spline, phi(s) = 1 / (1 + exp(alpha (1 - 2 s) /
(s (1 - s)))), alpha = `EXPONENTIAL_SHAPE`). `generate_curves` interpolates knot values;
`equilibrium_reference` builds curves through equilibria with the second link hanging.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_dt, check_finite
from flexarm_drake.model.dynamics import DEFAULT_DT
from flexarm_drake.model.equilibria import equilibrium
from flexarm_drake.model.params import ArmParameters

CURVE_TYPES = ("sigmoid", "cubic", "exponential")
VELOCITY_MODES = ("derivative", "zero")

SIGMOID_STEEPNESS = 12.0

# alpha minimizing Var(kappa) / mean(kappa)^2 of the unit exponential spline, kappa(s) =
# |phi''(s)| / (1 + phi'(s)^2)^(3/2) on [0, 1] (the report's rule; see test_references).
EXPONENTIAL_SHAPE = 1.3626

TASK1_THETA1_DEG = (60.0, 60.0, -60.0, -60.0)
TASK1_KNOT_TIMES = (0.0, 5.0, 11.0, 16.0)
TASK2_THETA1_DEG = (60.0, 60.0, -30.0, 45.0, 90.0, 60.0, 60.0)
TASK2_KNOT_TIMES = (0.0, 5.0, 9.0, 13.0, 17.0, 21.0, 26.0)


def _logistic(z):
    """1 / (1 + exp(z)) without overflow warnings for large |z|."""
    return 1.0 / (1.0 + np.exp(np.clip(z, -700.0, 700.0)))


def _exponential_shape(s: np.ndarray, alpha: float):
    """phi, phi' and phi'' of the exponential spline on s in [0, 1]."""
    inside = (s > 0.0) & (s < 1.0)
    si = np.where(inside, s, 0.5)
    D = si * (1.0 - si)
    N = 1.0 - 2.0 * si + 2.0 * si * si
    z = alpha * (1.0 - 2.0 * si) / D
    phi = _logistic(z)
    # phi = 1 / (1 + e^z): phi' = phi (1 - phi) w, w = -z' = alpha N / D^2.
    w = alpha * N / D**2
    dw = alpha * ((4.0 * si - 2.0) * D - 2.0 * N * (1.0 - 2.0 * si)) / D**3
    bell = phi * (1.0 - phi)
    d1 = bell * w
    d2 = d1 * (1.0 - 2.0 * phi) * w + bell * dw
    phi = np.where(inside, phi, np.where(s >= 1.0, 1.0, 0.0))
    return phi, np.where(inside, d1, 0.0), np.where(inside, d2, 0.0)


def segment_shape(
    s: ArrayLike, curve_type: str, alpha: float = EXPONENTIAL_SHAPE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi(s), phi'(s) and phi''(s), shaped like ``s`` (normalized time in [0, 1]), for
    one of `CURVE_TYPES`; ``alpha`` shapes the exponential spline only."""
    s = np.asarray(s, dtype=float)
    if curve_type == "cubic":
        return 3.0 * s**2 - 2.0 * s**3, 6.0 * s - 6.0 * s**2, 6.0 - 12.0 * s
    if curve_type == "sigmoid":
        k = SIGMOID_STEEPNESS
        low = 1.0 / (1.0 + math.exp(0.5 * k))
        span = 1.0 - 2.0 * low
        raw = _logistic(-k * (s - 0.5))
        phi = (raw - low) / span
        d1 = k * raw * (1.0 - raw) / span
        d2 = k * k * raw * (1.0 - raw) * (1.0 - 2.0 * raw) / span
        return phi, d1, d2
    if curve_type == "exponential":
        return _exponential_shape(s, alpha)
    raise ValueError(f"curve type must be one of {CURVE_TYPES}; got {curve_type!r}")


def _check_knots(knots, t_knots, curve_types, name: str):
    values = np.atleast_2d(np.array(knots, dtype=float))
    times = np.array(t_knots, dtype=float)
    if times.ndim != 1 or times.size < 2:
        raise ValueError(f"t_knots must be a 1-D sequence of at least 2 times; got {t_knots!r}")
    if not np.all(np.isfinite(times)) or times[0] != 0.0 or np.any(np.diff(times) <= 0.0):
        raise ValueError(f"t_knots must start at 0 and increase strictly; got {t_knots!r}")
    if values.ndim != 2 or values.shape[1] != times.size:
        raise ValueError(
            f"{name} must have shape (n, {times.size}) to match t_knots; got {values.shape}"
        )
    check_finite(values, name)
    segments = times.size - 1
    types = (curve_types,) * segments if isinstance(curve_types, str) else tuple(curve_types)
    if len(types) != segments:
        raise ValueError(
            f"curve_types must be one name or {segments} names (one per segment); got {len(types)}"
        )
    return values, times, types  # `segment_shape` rejects an unknown type in `_interpolate`


def _interpolate(values, times, types, t):
    """Values and time derivatives of the piecewise curve at the sample times t."""
    out = np.empty((values.shape[0], t.size))
    rate = np.empty_like(out)
    segment = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
    for i, kind in enumerate(types):
        mask = segment == i
        duration = times[i + 1] - times[i]
        s = (t[mask] - times[i]) / duration
        phi, dphi, _ = segment_shape(s, kind)
        change = (values[:, i + 1] - values[:, i])[:, None]
        out[:, mask] = values[:, i : i + 1] + change * phi
        rate[:, mask] = change * dphi / duration
    return out, rate


def _sample_times(t_final: float, dt: float) -> np.ndarray:
    count = round(t_final / dt)
    if count < 2:
        raise ValueError(f"t_knots[-1] / dt must give at least 2 samples; got {count}")
    return np.arange(count) * dt


def generate_curves(
    x_knots: ArrayLike,
    t_knots: ArrayLike,
    curve_types: str | Sequence[str],
    dt: float = DEFAULT_DT,
    u_knots: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Interpolate knot values into sampled curves (the report's ``generateCurves``).

    Parameters
    ----------
    x_knots : array_like, shape (ns, p) (or (p,) for one signal)
        Values at the knots.
    t_knots : array_like, shape (p,)
        Knot times [s], starting at 0 and strictly increasing.
    curve_types : str or sequence of str
        One of `CURVE_TYPES` for all p - 1 segments, or one per segment.
    dt : float
        Sample period [s].
    u_knots : array_like, shape (ni, p), optional
        Input values at the knots, interpolated the same way.

    Returns x (ns, TT), u (ni, TT) (None without u_knots) and t (TT,): TT =
    round(t_knots[-1] / dt) samples at t = k dt [s]. ValueError on inconsistent shapes,
    unordered knot times or an unknown curve type.
    """
    dt = check_dt(dt)
    values, times, types = _check_knots(x_knots, t_knots, curve_types, "x_knots")
    t = _sample_times(times[-1], dt)
    x, _ = _interpolate(values, times, types, t)
    u = None
    if u_knots is not None:
        input_values, _, _ = _check_knots(u_knots, t_knots, curve_types, "u_knots")
        u, _ = _interpolate(input_values, times, types, t)
    return x, u, t


@dataclasses.dataclass(frozen=True)
class Reference:
    """A desired state-input curve: states ``x`` (4, TT) [rad, rad/s], the equilibrium
    input ``u`` (1, TT) of theta1(t) [N m], sample times ``t`` (TT,) [s], and the JSON
    ``settings`` that produced it (knots in degrees, knot times, curve types, dt...)."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    settings: dict


def equilibrium_reference(
    theta1_knots_deg: Sequence[float] | np.ndarray,
    t_knots: Sequence[float] | np.ndarray,
    curve_types: str | Sequence[str] = "exponential",
    *,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    velocities: str = "derivative",
) -> Reference:
    """Desired curve through equilibria with the second link hanging down.

    theta1(t) interpolates the knots, theta2(t) = -theta1(t), and the desired input is
    the equilibrium input of theta1(t) (`flexarm_drake.model.equilibria.equilibrium`), so
    every hold is an equilibrium and the last sample is the terminal equilibrium.

    Parameters
    ----------
    theta1_knots_deg, t_knots, curve_types, dt
        First-link angle at the knots [deg], otherwise as for `generate_curves`.
    params : ArmParameters, optional
        None means set 3.
    velocities : {"derivative", "zero"}
        Desired velocities as the time derivatives of the desired angles (consistent
        with the positions), or zero (the report's choice).

    ValueError on bad knots, an unknown curve type or velocity mode.
    """
    if velocities not in VELOCITY_MODES:
        raise ValueError(f"velocities must be one of {VELOCITY_MODES}; got {velocities!r}")
    params = params or ArmParameters()
    knots_rad = np.radians(np.asarray(theta1_knots_deg, dtype=float))
    values, times, types = _check_knots(knots_rad, t_knots, curve_types, "theta1_knots_deg")
    t = _sample_times(times[-1], check_dt(dt))
    (theta1,), (rate,) = _interpolate(values, times, types, t)
    if velocities == "zero":
        rate = np.zeros_like(theta1)
    x = np.array([theta1, -theta1, rate, -rate])
    # Holds repeat the same angles: evaluate each distinct angle once.
    distinct, index = np.unique(theta1, return_inverse=True)
    holding = np.array([equilibrium(float(angle), params)[1][0] for angle in distinct])
    u = holding[index][None, :]
    settings = {
        "theta1_knots_deg": [float(v) for v in theta1_knots_deg],
        "t_knots": [float(v) for v in t_knots],
        "curve_types": curve_types if isinstance(curve_types, str) else list(curve_types),
        "exponential_shape": EXPONENTIAL_SHAPE,
        "sigmoid_steepness": SIGMOID_STEEPNESS,
        "velocities": velocities,
        "dt": float(dt),
    }
    return Reference(x=x, u=u, t=t, settings=settings)


def task1_reference(**options: typing.Any) -> Reference:
    """Task 1: theta1 from +60 to -60 deg (`TASK1_THETA1_DEG`, `TASK1_KNOT_TIMES`);
    ``options`` as for `equilibrium_reference`."""
    return equilibrium_reference(TASK1_THETA1_DEG, TASK1_KNOT_TIMES, **options)


def task2_reference(**options: typing.Any) -> Reference:
    """Task 2: theta1 through `TASK2_THETA1_DEG` at `TASK2_KNOT_TIMES`; ``options`` as
    for `equilibrium_reference`."""
    return equilibrium_reference(TASK2_THETA1_DEG, TASK2_KNOT_TIMES, **options)
