"""Sampled signals as Drake trajectories that are robust to floating-point time.

A signal sampled every dt, s[:, k] at t_k = k dt, is turned into a zero-order hold
whose k-th segment spans [(k - 1/2) dt, (k + 1/2) dt). A Drake
system evaluating it at a sample time, which the simulator computes as k dt up to
rounding, therefore reads s[:, k] exactly, never its neighbour: the same rule as the
index k = round(t / dt) of the Python controllers. Before the first sample the first
one is held, after the last sample the last one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from pydrake.math import BsplineBasis
from pydrake.trajectories import BsplineTrajectory


def sample_index(t: float, dt: float, num_samples: int) -> int:
    """The sample k = round(t / dt) that is current at time t, clamped to [0, TT - 1]."""
    k = int(t / dt + 0.5)
    if k < 0:
        return 0
    return k if k < num_samples else num_samples - 1


def centered_hold_trajectory(samples: ArrayLike, dt: float) -> BsplineTrajectory:
    """A zero-order hold of ``samples`` (n, TT) with segments centred on the samples.

    It is an order-1 (piecewise-constant) B-spline: the same values as
    `PiecewisePolynomial.ZeroOrderHold` on the same breaks, in a fraction of the memory
    (a 4 x 26,000 hold takes about 13 MB as a PiecewisePolynomial, under 1 MB as a
    B-spline), which matters because pydrake keeps every tracking diagram alive (see
    the README's known limitations).

    Parameters
    ----------
    samples : array_like, shape (n, TT)
        Values at t_k = k dt.
    dt : float
        Sample period [s], > 0.

    Returns
    -------
    pydrake.trajectories.BsplineTrajectory
        Equal to samples[:, k] on [(k - 1/2) dt, (k + 1/2) dt), clamped beyond both ends.
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 2 or samples.shape[1] < 1:
        raise ValueError(f"samples must have shape (n, TT) with TT >= 1; got {samples.shape}")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive number of seconds; got {dt!r}")
    steps = samples.shape[1]
    breaks = (np.arange(steps + 1) - 0.5) * dt
    control_points = [samples[:, k : k + 1] for k in range(steps)]
    return BsplineTrajectory(BsplineBasis(1, breaks), control_points)
