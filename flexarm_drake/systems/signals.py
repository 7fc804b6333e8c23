"""Sampled signals s[:, k] at t_k = k dt read robustly at floating-point times.

The hold's k-th segment spans [(k - 1/2) dt, (k + 1/2) dt), so a Drake system reading
it at a simulator's t_k (k dt up to rounding) gets s[:, k], never its neighbour: the
rule k = round(t / dt) of `sample_index`. Both ends are held.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from pydrake.math import BsplineBasis
from pydrake.trajectories import BsplineTrajectory

from flexarm_drake.checks import check_dt, check_signal


def sample_index(t: float, dt: float, num_samples: int) -> int:
    """The sample k = round(t / dt) that is current at time t, clamped to [0, TT - 1]."""
    return min(max(int(t / dt + 0.5), 0), num_samples - 1)


def centered_hold_trajectory(samples: ArrayLike, dt: float) -> BsplineTrajectory:
    """A zero-order hold of ``samples`` (n, TT), values at t_k = k dt (dt > 0 [s]), with
    segments centred on the samples, clamped beyond both ends.

    An order-1 B-spline: `PiecewisePolynomial.ZeroOrderHold`'s values on the same breaks
    in under a tenth of its memory, which matters: pydrake keeps every tracking diagram alive.
    """
    samples = check_signal(samples, "samples", finite=False)
    breaks = (np.arange(samples.shape[1] + 1) - 0.5) * check_dt(dt)
    control_points = [samples[:, k : k + 1] for k in range(samples.shape[1])]
    return BsplineTrajectory(BsplineBasis(1, breaks), control_points)
