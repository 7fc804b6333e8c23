"""Disturbances of the tracking study, reproducible under a seed.

`initial_state_perturbation` is the report's perturbation of the initial state; the
sensor noise of each step, ``N(0, 1) * fraction * max_t |x_ref,i(t)|``, is added by
`GaussianMeasurementNoise` in Drake's C++ blocks, seeded through the Context: one built
diagram runs any noise level and seed, bit-reproducibly, with no Python per step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LinearTransformDensity,
    RandomSource,
    ZeroOrderHold,
)

from flexarm_drake.checks import check_dt, check_int, check_seed, check_signal
from flexarm_drake.checks import check_non_negative as check_noise_level

DEFAULT_SEED = 2828
DEFAULT_PERTURBATION_GAIN = 2.0


def initial_state_perturbation(
    x_ref: ArrayLike,
    level: float,
    *,
    seed: int = DEFAULT_SEED,
    gain: float = DEFAULT_PERTURBATION_GAIN,
) -> np.ndarray:
    """The report's perturbation of the initial state, z * level * std_t(x_ref) * gain
    with z ~ N(0, I) from ``numpy.random.default_rng(seed)``, shape (n,).

    ``x_ref`` (n, TT) are the reference states; ``level`` >= 0 the fraction of their
    standard deviations (the report's 0, 0.2, 0.4); ``gain`` >= 0 an extra factor.

    Raises
    ------
    ValueError
        On a negative or non-finite level or gain, a bad seed, or a level > 0 on a
        constant reference (every std is 0, so it would perturb nothing).
    """
    level = check_noise_level(level, "x0_perturbation_level")
    gain = check_noise_level(gain, "gain")
    seed = check_seed(seed)
    x_ref = check_signal(x_ref, "x_ref", finite=False)
    if level > 0.0 and gain > 0.0 and not np.any(np.ptp(x_ref, axis=1) > 0.0):
        raise ValueError(
            f"x0_perturbation_level {level:g} perturbs nothing: the perturbation scales "
            "with the reference's standard deviation over time, which is 0 for a constant "
            "reference; give the initial state x0 itself"
        )
    z = np.random.default_rng(seed).standard_normal(x_ref.shape[0])
    return z * (level * gain) * np.std(x_ref, axis=1)


def measurement_noise_scale(x_ref: ArrayLike, fraction: float) -> np.ndarray:
    """The standard deviation (n,) of each state's sensor noise, ``fraction *
    max_t |x_ref,i|``; ValueError on a negative or non-finite fraction."""
    fraction = check_noise_level(fraction, "measurement_noise")
    return fraction * np.max(np.abs(check_signal(x_ref, "x_ref", finite=False)), axis=1)


class GaussianMeasurementNoise(Diagram):
    """A sensor in Drake's C++ blocks: "measured_state" = "state" + diag(sigma) w[k].

    w[k] ~ N(0, I) comes from a `RandomSource` (seeded by `set_noise`), held for one
    sample by a `ZeroOrderHold` (Drake applies the source's update at t_k before the
    other discrete updates, so the plant and the loggers at t_k see the same sample),
    scaled by a `LinearTransformDensity` whose matrix is Context data (zero by default).
    ``size`` is n, the size of the state; ``dt`` the sample period [s].
    """

    def __init__(self, size: int, dt: float):
        Diagram.__init__(self)
        self._size = check_int(size, "size", 1)
        dt = check_dt(dt)
        builder = DiagramBuilder()
        self._source = builder.AddNamedSystem(
            "standard_normal", RandomSource(RandomDistribution.kGaussian, self._size, dt)
        )
        self._hold = builder.AddNamedSystem("hold", ZeroOrderHold(dt, self._size))
        self._scale = builder.AddNamedSystem(
            "scale", ConstantVectorSource(np.zeros(self._size * self._size))
        )
        add = builder.AddNamedSystem(
            "add_noise",
            LinearTransformDensity(RandomDistribution.kGaussian, self._size, self._size),
        )
        builder.Connect(self._source.get_output_port(), self._hold.get_input_port())
        builder.Connect(self._hold.get_output_port(), add.get_input_port_w_in())
        builder.Connect(self._scale.get_output_port(), add.get_input_port_A())
        builder.ExportInput(add.get_input_port_b(), "state")
        builder.ExportOutput(add.get_output_port_w_out(), "measured_state")
        builder.BuildInto(self)
        self.set_name("measurement_noise")

    def set_noise(self, context: Context, sigma: ArrayLike, seed: int) -> None:
        """Give ``context`` (this system's) the noise standard deviations ``sigma`` (n,),
        finite and >= 0, and the stream's ``seed`` in [0, 2**32); ValueError otherwise."""
        sigma = np.asarray(sigma, dtype=float).reshape(-1)
        if sigma.shape != (self._size,) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise ValueError(f"sigma must be {self._size} finite values >= 0; got {sigma!r}")
        seed = check_seed(seed)
        if seed >= 2**32:
            raise ValueError(f"seed must be < 2**32 for Drake's RandomGenerator; got {seed}")
        scale = self.GetMutableSubsystemContext(self._scale, context)
        self._scale.get_mutable_source_value(scale).SetFromVector(np.diag(sigma).reshape(-1))
        source = self.GetMutableSubsystemContext(self._source, context)
        self._source.SetRandomContext(source, RandomGenerator(seed))
        # The first sample is applied at t_0: the hold starts with it.
        first = self._source.get_output_port().Eval(source)
        self.GetMutableSubsystemContext(self._hold, context).SetDiscreteState(first)

    def sigma(self, context: Context) -> np.ndarray:
        """The noise standard deviations (n,) in ``context`` (this system's)."""
        scale = self.GetSubsystemContext(self._scale, context)
        matrix = self._scale.get_source_value(scale).value().reshape(self._size, self._size)
        return np.diag(matrix).copy()
