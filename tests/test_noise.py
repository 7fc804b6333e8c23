"""The seed's disturbances: initial-state perturbation, measurement noise samples, the
MeasurementNoise Drake system, and the centred sample-and-hold trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource

from flexarm_drake.noise import (
    DEFAULT_SEED,
    MeasurementNoise,
    check_noise_level,
    initial_state_perturbation,
    measurement_noise_samples,
)
from flexarm_drake.signals import centered_hold_trajectory, sample_index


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


def test_measurement_noise_scale_and_reproducibility(x_ref):
    samples = measurement_noise_samples(x_ref, 0.002)
    assert samples.shape == x_ref.shape
    scale = 0.002 * np.max(np.abs(x_ref), axis=1)
    # 5000 normal samples per state: the sample std is within 5% of the target.
    assert np.allclose(np.std(samples, axis=1), scale, rtol=0.05)
    assert np.all(np.abs(np.mean(samples, axis=1)) < 0.1 * scale)
    assert np.array_equal(samples, measurement_noise_samples(x_ref, 0.002))
    assert not np.array_equal(samples, measurement_noise_samples(x_ref, 0.002, seed=1))
    assert np.array_equal(measurement_noise_samples(x_ref, 0.0), np.zeros(x_ref.shape))
    # An independent stream: the perturbation of a seed does not use the noise draws.
    assert not np.allclose(
        samples[:, 0] / scale, np.random.default_rng(DEFAULT_SEED).standard_normal(4)
    )


def test_measurement_noise_system_adds_the_sample_of_each_step():
    dt = 1e-3
    steps = 400
    samples = np.random.default_rng(3).standard_normal((4, steps))
    state = np.array([1.0, -2.0, 0.5, 0.25])
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(state))
    noise = builder.AddSystem(MeasurementNoise(4, steps, dt))
    builder.Connect(source.get_output_port(), noise.GetInputPort("state"))
    logger = LogVectorOutput(noise.GetOutputPort("measured_state"), builder, dt)
    diagram = builder.Build()
    # Two Simulators of one diagram: the samples are Context data, so each run has its own.
    runs = []
    for run_samples in (samples, 2.0 * samples[:, ::-1]):
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
        noise.set_samples(noise.GetMyMutableContextFromRoot(context), run_samples)
        runs.append((simulator, run_samples))
    for simulator, _ in runs:
        simulator.AdvanceTo((steps - 1) * dt)
    for simulator, run_samples in runs:
        log = logger.FindLog(simulator.get_context())
        assert log.data().shape == (4, steps)
        assert np.array_equal(log.data(), state[:, None] + run_samples)
        noise_context = noise.GetMyContextFromRoot(simulator.get_context())
        assert np.array_equal(noise.samples(noise_context), run_samples)
    # A new Context has no noise.
    fresh = noise.CreateDefaultContext()
    assert np.array_equal(noise.samples(fresh), np.zeros((4, steps)))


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
    with pytest.raises(ValueError, match="x0_noise_level"):
        initial_state_perturbation(x_ref, level)
    with pytest.raises(ValueError, match="measurement_noise"):
        measurement_noise_samples(x_ref, level)
    with pytest.raises(ValueError, match="level"):
        check_noise_level(level, "level")


@pytest.mark.parametrize("seed", [-1, 1.5, "2828", True])
def test_bad_seeds_raise(x_ref, seed):
    with pytest.raises(ValueError, match="seed"):
        initial_state_perturbation(x_ref, 0.2, seed=seed)
    with pytest.raises(ValueError, match="seed"):
        measurement_noise_samples(x_ref, 0.002, seed=seed)


def test_bad_signals_raise(x_ref):
    with pytest.raises(ValueError, match="x_ref"):
        initial_state_perturbation(np.zeros(4), 0.2)
    with pytest.raises(ValueError, match="gain"):
        initial_state_perturbation(x_ref, 0.2, gain=-2.0)
    with pytest.raises(ValueError, match="samples"):
        centered_hold_trajectory(np.zeros(5), 1e-3)
    with pytest.raises(ValueError, match="dt"):
        centered_hold_trajectory(np.zeros((1, 5)), 0.0)
    noise = MeasurementNoise(4, 3, 1e-3)
    with pytest.raises(ValueError, match="samples"):
        noise.set_samples(noise.CreateDefaultContext(), np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="samples"):
        noise.set_samples(noise.CreateDefaultContext(), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="num_samples"):
        MeasurementNoise(4, 0, 1e-3)
