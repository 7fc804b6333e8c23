"""Disturbances of the tracking study, reproducible under a seed.

- `initial_state_perturbation` is the seed's perturbation of the initial state (seed
  report, Task 3, generateInitialStateNoise): for each state i,
  dx0_i = z_i * level * std_t(x_ref,i) * gain with z ~ N(0, 1) drawn from
  ``numpy.random.default_rng(seed)``; the seed's seed 2828, gain 2, levels 0, 0.2, 0.4.
- `measurement_noise_samples` draws the sensor noise of every step,
  n_t,i = N(0, 1) * fraction * max_t |x_ref,i(t)| (the seed's fraction 0.002), from an
  independent stream ``default_rng([seed, 1])``, so that the perturbation of a given
  seed does not depend on whether noise is drawn.
- `MeasurementNoise` is the Drake system that adds those samples to the state it
  receives: a Diagram of a `TrajectorySource` of the samples (held per step, see
  `flexarm_drake.signals`) and an `Adder`, both C++ blocks, so the sensor costs no Python
  per step and a run is bit-reproducible.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, TrajectorySource

from flexarm_drake.signals import centered_hold_trajectory

DEFAULT_SEED = 2828
DEFAULT_PERTURBATION_GAIN = 2.0
INITIAL_PERTURBATION_LEVELS = (0.0, 0.2, 0.4)
DEFAULT_MEASUREMENT_NOISE_FRACTION = 0.002

# The stream of the measurement noise: default_rng([seed, MEASUREMENT_STREAM]).
_MEASUREMENT_STREAM = 1


def check_noise_level(value, name: str) -> float:
    """Return ``value`` as a float, or raise ValueError unless it is finite and >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a non-negative number; got {value!r}")
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0; got {value!r}")
    return float(value)


def check_seed(seed) -> int:
    """Return ``seed`` as an int, or raise ValueError unless it is a non-negative integer."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
    return int(seed)


def _check_signal(x_ref) -> np.ndarray:
    x_ref = np.asarray(x_ref, dtype=float)
    if x_ref.ndim != 2 or x_ref.shape[1] < 1:
        raise ValueError(f"x_ref must have shape (n, TT); got shape {x_ref.shape}")
    return x_ref


def initial_state_perturbation(
    x_ref, level: float, *, seed: int = DEFAULT_SEED, gain: float = DEFAULT_PERTURBATION_GAIN
) -> np.ndarray:
    """The seed's random perturbation of the initial state.

    Parameters
    ----------
    x_ref : array_like, shape (n, TT)
        Reference states; their standard deviations over time scale the perturbation.
    level : float
        Fraction of the standard deviation (the seed's levels 0, 0.2, 0.4), >= 0.
    seed : int
        Seed of ``numpy.random.default_rng`` (the seed's 2828).
    gain : float
        Extra factor (the seed's 2), >= 0.

    Returns
    -------
    numpy.ndarray, shape (n,)
        z * level * std(x_ref, axis=1) * gain with z ~ N(0, I); zeros when level is 0.

    Raises
    ------
    ValueError
        On a negative or non-finite level or gain, or a bad seed.
    """
    level = check_noise_level(level, "x0_noise_level")
    gain = check_noise_level(gain, "gain")
    seed = check_seed(seed)
    x_ref = _check_signal(x_ref)
    z = np.random.default_rng(seed).standard_normal(x_ref.shape[0])
    return z * (level * gain) * np.std(x_ref, axis=1)


def measurement_noise_samples(x_ref, fraction: float, *, seed: int = DEFAULT_SEED) -> np.ndarray:
    """Sensor noise for every sample of a run.

    Parameters
    ----------
    x_ref : array_like, shape (n, TT)
        Reference states; max_t |x_ref,i| scales the noise of state i.
    fraction : float
        The noise standard deviation as a fraction of that maximum (the seed's 0.002).
    seed : int
        Seeds the stream ``numpy.random.default_rng([seed, 1])``.

    Returns
    -------
    numpy.ndarray, shape (n, TT)
        n[:, k] is added to the measurement at t_k; all zeros when fraction is 0.

    Raises
    ------
    ValueError
        On a negative or non-finite fraction or a bad seed.
    """
    fraction = check_noise_level(fraction, "measurement_noise")
    seed = check_seed(seed)
    x_ref = _check_signal(x_ref)
    if fraction == 0.0:
        return np.zeros(x_ref.shape)
    scale = fraction * np.max(np.abs(x_ref), axis=1)
    rng = np.random.default_rng([seed, _MEASUREMENT_STREAM])
    return rng.standard_normal(x_ref.shape) * scale[:, None]


class MeasurementNoise(Diagram):
    """A sensor: measured_state = state + n[:, k] at t_k (k = round(t / dt)).

    Input port "state" and output port "measured_state", both of size n. The noise
    is a precomputed sample sequence played by a `TrajectorySource` and added by an
    `Adder`; it has no state of its own and no Python in the simulation loop.

    Parameters
    ----------
    samples : array_like, shape (n, TT)
        Noise samples (see `measurement_noise_samples`).
    dt : float
        Sample period [s].
    """

    def __init__(self, samples, dt: float):
        Diagram.__init__(self)
        samples = np.asarray(samples, dtype=float)
        if samples.ndim != 2 or not np.all(np.isfinite(samples)):
            raise ValueError(f"samples must be a finite (n, TT) array; got shape {samples.shape}")
        size = samples.shape[0]
        builder = DiagramBuilder()
        source = builder.AddNamedSystem(
            "noise_samples", TrajectorySource(centered_hold_trajectory(samples, dt))
        )
        adder = builder.AddNamedSystem("add_noise", Adder(2, size))
        builder.Connect(source.get_output_port(), adder.get_input_port(1))
        builder.ExportInput(adder.get_input_port(0), "state")
        builder.ExportOutput(adder.get_output_port(), "measured_state")
        builder.ExportOutput(source.get_output_port(), "noise")
        builder.BuildInto(self)
        self.set_name("measurement_noise")
        self._samples = samples.copy()
        self._samples.setflags(write=False)

    @property
    def samples(self) -> np.ndarray:
        """The noise samples (n, TT), read-only."""
        return self._samples
