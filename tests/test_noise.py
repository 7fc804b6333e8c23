"""The report's disturbances: initial-state perturbation, the sensor noise (the
GaussianMeasurementNoise Drake system), and the centred sample-and-hold trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource

from flexarm_drake.systems.noise import (
    DEFAULT_SEED,
    GaussianMeasurementNoise,
    check_noise_level,
    initial_state_perturbation,
    measurement_noise_scale,
)
from flexarm_drake.systems.signals import centered_hold_trajectory, sample_index


@pytest.fixture(scope="module")
def x_ref():
    t = np.arange(5000) * 1e-3
    return np.vstack([np.sin(t), 2.0 * np.cos(3.0 * t), 0.5 * t, -np.ones_like(t)])


def test_initial_perturbation_follows_the_seed_formula(x_ref):
    z = np.random.default_rng(2828).standard_normal(4)
    expected = z * 0.4 * np.std(x_ref, axis=1) * 2.0
    assert np.array_equal(initial_state_perturbation(x_ref, 0.4), expected)
    assert DEFAULT_SEED == 2828
    # Linear in the level, zero at level 0 (the constant state has zero spread).
    half = initial_state_perturbation(x_ref, 0.2)
    assert np.allclose(half, 0.5 * expected, rtol=1e-15, atol=0.0)
    assert np.array_equal(initial_state_perturbation(x_ref, 0.0), np.zeros(4))
    assert expected[3] == 0.0
    assert np.array_equal(initial_state_perturbation(x_ref, 0.4, gain=1.0), 0.5 * expected)


def test_perturbation_is_reproducible_and_depends_on_the_seed(x_ref):
    a = initial_state_perturbation(x_ref, 0.4, seed=7)
    b = initial_state_perturbation(x_ref, 0.4, seed=7)
    c = initial_state_perturbation(x_ref, 0.4, seed=8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_measurement_noise_scale_is_the_seed_formula(x_ref):
    expected = 0.002 * np.max(np.abs(x_ref), axis=1)
    np.testing.assert_array_equal(measurement_noise_scale(x_ref, 0.002), expected)
    np.testing.assert_array_equal(measurement_noise_scale(x_ref, 0.0), np.zeros(4))


def noise_runs(sigma, seeds, steps=5000, dt=1e-3):
    """measured_state - state of one noise diagram, simulated once per seed."""
    state = np.array([1.0, -2.0, 0.5, 0.25])
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(state))
    noise = builder.AddSystem(GaussianMeasurementNoise(4, dt))
    builder.Connect(source.get_output_port(), noise.GetInputPort("state"))
    logger = LogVectorOutput(noise.GetOutputPort("measured_state"), builder, dt)
    diagram = builder.Build()
    # Two Simulators of one diagram at a time: the stream is Context data.
    simulators = []
    for seed in seeds:
        simulator = Simulator(diagram)
        context = noise.GetMyMutableContextFromRoot(simulator.get_mutable_context())
        noise.set_noise(context, sigma, seed)
        simulators.append(simulator)
    for simulator in simulators:
        simulator.AdvanceTo((steps - 1) * dt)
    return [logger.FindLog(sim.get_context()).data() - state[:, None] for sim in simulators]


def test_measurement_noise_system_adds_gaussian_samples_of_each_step():
    sigma = np.array([0.01, 0.02, 0.0, 0.5])
    first, same, other = noise_runs(sigma, [4, 4, 5])
    assert first.shape == (4, 5000)
    assert np.array_equal(first, same)
    assert not np.array_equal(first[[0, 1, 3]], other[[0, 1, 3]])
    assert np.array_equal(first[2], np.zeros(5000))  # sigma 0: no noise
    active = [0, 1, 3]
    # 5000 normal samples per state: the sample std is within 5% of sigma.
    np.testing.assert_allclose(first[active].std(axis=1), sigma[active], rtol=0.05)
    assert np.all(np.abs(first[active].mean(axis=1)) < 0.05 * sigma[active])
    # A new sample every step, independent of the previous one.
    assert np.all(first[active, 1:] != first[active, :-1])
    assert abs(np.corrcoef(first[0, 1:], first[0, :-1])[0, 1]) < 0.05
    # Independent between components.
    assert abs(np.corrcoef(first[0], first[1])[0, 1]) < 0.05


def test_centered_hold_reads_each_sample_at_floating_point_times():
    dt = 1e-3
    samples = np.arange(3000, dtype=float)[None, :] * 2.0
    trajectory = centered_hold_trajectory(samples, dt)
    accumulated = 0.0
    for k in range(3000):
        for time in (k * dt, accumulated, k / 1000.0):
            assert trajectory.value(time)[0, 0] == samples[0, k]
            assert sample_index(time, dt, 3000) == k
        accumulated += dt  # drifts from k dt by rounding
    assert trajectory.value(10.0)[0, 0] == samples[0, -1]
    assert trajectory.value(-1.0)[0, 0] == samples[0, 0]
    assert sample_index(10.0, dt, 3000) == 2999
    assert sample_index(-1.0, dt, 3000) == 0


def test_trajectory_source_of_a_centered_hold_in_a_simulation():
    dt = 1e-3
    samples = np.random.default_rng(5).standard_normal((2, 1000))
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(centered_hold_trajectory(samples, dt)))
    logger = LogVectorOutput(source.get_output_port(), builder, dt)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(999 * dt)
    assert np.array_equal(logger.FindLog(simulator.get_context()).data(), samples)


@pytest.mark.parametrize("level", [-0.1, float("nan"), float("inf"), True, "0.2", None])
def test_bad_noise_levels_raise(x_ref, level):
    with pytest.raises(ValueError, match="x0_perturbation_level"):
        initial_state_perturbation(x_ref, level)
    with pytest.raises(ValueError, match="measurement_noise"):
        measurement_noise_scale(x_ref, level)
    with pytest.raises(ValueError, match="level"):
        check_noise_level(level, "level")


@pytest.mark.parametrize("seed", [-1, 1.5, "2828", True])
def test_bad_seeds_raise(x_ref, seed):
    with pytest.raises(ValueError, match="seed"):
        initial_state_perturbation(x_ref, 0.2, seed=seed)
    noise = GaussianMeasurementNoise(4, 1e-3)
    with pytest.raises(ValueError, match="seed"):
        noise.set_noise(noise.CreateDefaultContext(), np.zeros(4), seed)


def test_bad_signals_raise(x_ref):
    with pytest.raises(ValueError, match="x_ref"):
        initial_state_perturbation(np.zeros(4), 0.2)
    with pytest.raises(ValueError, match="gain"):
        initial_state_perturbation(x_ref, 0.2, gain=-2.0)
    with pytest.raises(ValueError, match="samples"):
        centered_hold_trajectory(np.zeros(5), 1e-3)
    with pytest.raises(ValueError, match="dt"):
        centered_hold_trajectory(np.zeros((1, 5)), 0.0)
    noise = GaussianMeasurementNoise(4, 1e-3)
    with pytest.raises(ValueError, match="sigma"):
        noise.set_noise(noise.CreateDefaultContext(), np.full(4, np.nan), 1)
    with pytest.raises(ValueError, match="x_ref"):
        measurement_noise_scale(np.zeros(4), 0.002)
