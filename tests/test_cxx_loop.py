"""The closed loop in Drake's C++ blocks gives the run of the Python blocks.

`SymbolicFlexibleArm` against `FlexibleArm`, `TimeVaryingLqrController` against the law
evaluated in Python, the MPC beside either plant, and the C++ sensor noise
(`GaussianMeasurementNoise`): same runs to 1e-12 (rounding), parameters and bounds in
the Context, and Contexts with unusable values refused before a run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
from flexarm_drake.diagrams.tracking import (
    build_tracking_diagram,
    perturbed_initial_state,
    set_run_conditions,
    simulate_tracking,
    validate_run_conditions,
)
from flexarm_drake.model.dynamics import discrete_dynamics, model_coefficients
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.controllers import TimeVaryingLqrController, torque_limiter
from flexarm_drake.systems.noise import GaussianMeasurementNoise
from flexarm_drake.systems.plant import FlexibleArm, SymbolicFlexibleArm


@pytest.fixture(scope="module")
def reference(short_reference):
    return short_reference  # conftest's 6 s swing


@pytest.fixture(scope="module")
def gains(short_gains):
    return short_gains


@pytest.fixture(scope="module")
def bounds(reference):
    # Tight enough that the perturbations below saturate the input at first.
    return (float(reference.u_ref.min()) - 5.0, float(reference.u_ref.max()) + 5.0)


def open_loop(plant, torque, x0, steps, params=None):
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource([torque]))
    builder.Connect(source.get_output_port(), plant.get_torque_input_port())
    logger = LogVectorOutput(plant.get_state_output_port(), builder, plant.time_step)
    simulator = Simulator(builder.Build())
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.set_parameters(context, plant.params if params is None else params)
    plant.set_state(context, x0)
    simulator.AdvanceTo((steps - 0.5) * plant.time_step)
    return logger.FindLog(simulator.get_context()).data()


def test_symbolic_plant_steps_like_the_python_plant_and_the_model():
    x0 = np.array([0.3, -0.2, 0.5, -1.0])
    other = ArmParameters().replace(m2=2.5, f1=0.3, l1=1.7)
    for params in (None, other):
        fast = open_loop(SymbolicFlexibleArm(), 12.0, x0, 3000, params)
        python = open_loop(FlexibleArm(), 12.0, x0, 3000, params)
        assert fast.shape == (4, 3000)
        np.testing.assert_allclose(fast, python, rtol=0.0, atol=1e-12)
    x_next = discrete_dynamics(x0, np.array([12.0]), other)
    np.testing.assert_allclose(fast[:, 1], x_next, rtol=0.0, atol=1e-15)


def test_symbolic_plant_holds_the_model_coefficients_in_its_context():
    nominal = ArmParameters().replace(m1=1.2)
    plant = SymbolicFlexibleArm(nominal)
    context = plant.CreateDefaultContext()
    # The default Context holds the construction-time arm, not Drake's NaN.
    assert plant.get_coefficients(context) == model_coefficients(nominal)
    plant.validate_parameters(context)
    params = ArmParameters().replace(m1=2.0, r2=0.8)
    plant.set_parameters(context, params)
    plant.validate_parameters(context)
    assert plant.get_coefficients(context) == model_coefficients(params)
    source = plant.GetSubsystemByName("coefficients")
    source_context = plant.GetMutableSubsystemContext(source, context)
    source.get_mutable_source_value(source_context).SetAtIndex(0, math.nan)
    with pytest.raises(ValueError, match="finite"):
        plant.validate_parameters(context)
    with pytest.raises(ValueError, match="ArmParameters"):
        plant.set_parameters(context, {"m1": 1.0})
    with pytest.raises(ValueError, match="euler"):
        SymbolicFlexibleArm(method="rk4")
    with pytest.raises(ValueError, match="time_step"):
        SymbolicFlexibleArm(time_step=0.0)


class PythonTvlqrLaw(LeafSystem):
    """The TVLQR law evaluated in Python, sample k = round(t / dt): the comparison."""

    def __init__(self, K, reference):
        LeafSystem.__init__(self)
        self.K, self.reference = K, reference
        self.DeclareVectorInputPort("measured_state", 4)
        self.DeclareVectorOutputPort("torque", 1, self.calc)

    def calc(self, context, output):
        ref = self.reference
        k = min(int(round(context.get_time() / ref.dt)), ref.num_steps - 1)
        x = self.get_input_port().Eval(context)
        output.SetAtIndex(0, ref.u_ref[0, k] + self.K[k, 0] @ (x - ref.x_ref[:, k]))


@pytest.mark.parametrize("bounded", [False, True])
def test_cxx_tvlqr_loop_gives_the_python_loop_run(reference, gains, bounds, bounded):
    fast = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    assert isinstance(fast.plant, SymbolicFlexibleArm)
    assert isinstance(fast.controller, TimeVaryingLqrController)
    plant = FlexibleArm(reference.params, reference.dt, reference.method)
    python = build_tracking_diagram(reference, PythonTvlqrLaw(gains.K, reference), plant=plant)
    conditions = dict(
        measurement_noise=0.002,
        noise_seed=5,
        plant_params=reference.params.replace(m2=1.6),
        u_bounds=bounds if bounded else None,
    )
    x0 = perturbed_initial_state(reference, 0.4)
    a = simulate_tracking(fast, x0, **conditions)
    b = simulate_tracking(python, x0, **conditions)
    for name in ("x", "x_meas"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-12)
    # u = K x sums terms up to |K| |x| ~ 1e3: the two sum orders differ by ~1e-14 of it.
    np.testing.assert_allclose(a.u, b.u, rtol=0.0, atol=1e-11)
    if bounded:
        assert np.any(a.u[0] == bounds[0]) or np.any(a.u[0] == bounds[1])
        assert bounds[0] <= a.u.min() and a.u.max() <= bounds[1]


def test_mpc_beside_either_plant_gives_the_same_run(reference, bounds):
    runs = []
    for plant in (None, FlexibleArm(reference.params, reference.dt, reference.method)):
        tracking = mpc_tracking.build_mpc_tracking_diagram(
            reference, horizon=20, u_bounds=bounds, plant=plant
        )
        x0 = perturbed_initial_state(reference, 0.15)
        runs.append(mpc_tracking.simulate_mpc_tracking(tracking, x0, measurement_noise=0.002))
    fast, python = runs
    assert fast.extras["summary"]["fallback_count"] == 0
    np.testing.assert_allclose(fast.x, python.x, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(fast.u, python.u, rtol=0.0, atol=1e-7)


def test_tvlqr_law_and_the_torque_limiter(reference, gains, bounds):
    controller = TimeVaryingLqrController(gains.K, reference.x_ref, reference.u_ref, reference.dt)
    context = controller.CreateDefaultContext()
    k = 100
    x = reference.x_ref[:, k] + np.array([0.5, -0.5, 0.0, 0.0])
    context.SetTime(k * reference.dt)
    controller.GetInputPort("measured_state").FixValue(context, x)
    expected = reference.u_ref[0, k] + gains.K[k, 0] @ (x - reference.x_ref[:, k])
    u = controller.GetOutputPort("torque").Eval(context)[0]
    assert u == pytest.approx(expected, abs=1e-11)
    for continuous in (False, True):
        limiter = torque_limiter(continuous=continuous)
        limiter_context = limiter.CreateDefaultContext()
        for value, limits, clipped in (
            (u, bounds, min(max(u, bounds[0]), bounds[1])),
            (u, (-math.inf, math.inf), u),
            (-1e9, (-3.0, 4.0), -3.0),
        ):
            limiter.get_input_port().FixValue(limiter_context, [value, *limits])
            assert limiter.get_output_port().Eval(limiter_context)[0] == clipped


def test_a_context_with_unusable_values_is_refused(reference, gains):
    tracking = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    context = tracking.diagram.CreateDefaultContext()
    validate_run_conditions(tracking, context)  # the default Context is a valid run
    source = tracking.loop.u_bounds_source
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(context)).SetFromVector(
        [5.0, -5.0]
    )
    with pytest.raises(ValueError, match="u_bounds"):
        validate_run_conditions(tracking, context)
    set_run_conditions(tracking, context, reference.x_ref[:, 0])
    validate_run_conditions(tracking, context)
    plant_context = tracking.plant.GetMyMutableContextFromRoot(context)
    plant_context.SetDiscreteState([math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="state must be finite"):
        validate_run_conditions(tracking, context)


def test_gaussian_noise_is_reproducible_from_its_seed(reference, gains):
    tracking = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    x0 = reference.x_ref[:, 0]
    first = simulate_tracking(tracking, x0, measurement_noise=0.002, noise_seed=11)
    again = simulate_tracking(tracking, x0, measurement_noise=0.002, noise_seed=11)
    other = simulate_tracking(tracking, x0, measurement_noise=0.002, noise_seed=12)
    quiet = simulate_tracking(tracking, x0, measurement_noise=0.0, noise_seed=11)
    assert np.array_equal(first.x_meas, again.x_meas)
    assert not np.array_equal(first.x_meas, other.x_meas)
    assert np.array_equal(quiet.x_meas, quiet.x)
    # The first sample is applied at t_0 already.
    assert np.all(first.x_meas[:, 0] != first.x[:, 0])
    with pytest.raises(ValueError, match="noise_seed"):
        simulate_tracking(tracking, x0, noise_seed=2**32)


def test_gaussian_noise_block_checks_its_arguments():
    noise = GaussianMeasurementNoise(4, 1e-3)
    context = noise.CreateDefaultContext()
    noise.set_noise(context, [0.1, 0.2, 0.3, 0.4], 3)
    np.testing.assert_array_equal(noise.sigma(context), [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="sigma"):
        noise.set_noise(context, [0.1, -0.2, 0.3, 0.4], 3)
    with pytest.raises(ValueError, match="sigma"):
        noise.set_noise(context, [0.1, 0.2], 3)
    with pytest.raises(ValueError, match="seed"):
        noise.set_noise(context, [0.1] * 4, -1)
    with pytest.raises(ValueError, match="size"):
        GaussianMeasurementNoise(0, 1e-3)
    with pytest.raises(ValueError, match="dt"):
        GaussianMeasurementNoise(4, 0.0)
