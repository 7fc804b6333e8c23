"""FlexibleArm as a Drake system: simulation equals the discrete model, equilibria stay
put, scalar conversion works, and Drake's own linearization equals ours."""

import math

import numpy as np
import pytest
from pydrake.symbolic import Expression, Variable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    FirstOrderTaylorApproximation,
    Linearize,
    TrajectorySource,
    VectorLogSink,
)
from pydrake.trajectories import PiecewisePolynomial

from flexarm_drake.diagrams.open_loop import simulate_open_loop
from flexarm_drake.model.dynamics import discrete_jacobians, discrete_step_generic, rollout
from flexarm_drake.model.equilibria import equilibrium
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.plant import FlexibleArm


def test_ports():
    arm = FlexibleArm()
    assert arm.num_input_ports() == 1 and arm.num_output_ports() == 1
    assert arm.get_input_port(0).get_name() == "torque" and arm.get_input_port(0).size() == 1
    assert arm.get_output_port(0).get_name() == "state" and arm.get_output_port(0).size() == 4
    assert arm.params == ArmParameters.from_set(3)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_simulation_reproduces_the_discrete_model(method):
    """A varying input through a TrajectorySource (zero-order hold at the samples)."""
    dt, steps = 1e-3, 3000
    t = np.arange(steps) * dt
    u = (20.0 * np.sin(2.0 * t) + 5.0)[None, :]
    x0 = np.array([0.4, -0.1, 0.0, 0.2])
    expected = rollout(x0, u, dt=dt, method=method)

    builder = DiagramBuilder()
    arm = builder.AddSystem(FlexibleArm(time_step=dt, method=method))
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, u)))
    logger = builder.AddSystem(VectorLogSink(4, dt))
    builder.Connect(source.get_output_port(), arm.get_input_port(0))
    builder.Connect(arm.get_output_port(0), logger.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    arm.set_state(arm.GetMyContextFromRoot(simulator.get_mutable_context()), x0)
    simulator.AdvanceTo(t[-1])
    log = logger.FindLog(simulator.get_context())
    np.testing.assert_allclose(log.sample_times(), t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.data(), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("degrees", [60.0, -30.0, 90.0])
def test_equilibrium_stays_fixed_in_the_discrete_plant(degrees):
    x_eq, u_eq = equilibrium(math.radians(degrees))
    log = simulate_open_loop(x_eq, u_eq, 10.0, time_step=1e-3)
    assert log.x.shape == (4, 10001)
    assert np.max(np.abs(log.x - x_eq[:, None])) < 1e-9


@pytest.mark.parametrize("degrees", [60.0, -30.0, 90.0])
def test_equilibrium_stays_fixed_in_the_continuous_plant(degrees):
    x_eq, u_eq = equilibrium(math.radians(degrees))
    # Start a hair off the equilibrium so the integrator really works.
    log = simulate_open_loop(
        x_eq + np.array([0, 0, 1e-12, 0]), u_eq, 10.0, time_step=0.0, sample_period=0.01
    )
    assert np.max(np.abs(log.x - x_eq[:, None])) < 1e-9


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_drake_linearize_equals_discrete_jacobians(method):
    x_eq, u_eq = equilibrium(math.radians(45.0))
    arm = FlexibleArm(time_step=1e-3, method=method)
    context = arm.CreateDefaultContext()
    arm.set_state(context, x_eq)
    arm.get_input_port(0).FixValue(context, u_eq)
    linear = Linearize(arm, context)
    A, B = discrete_jacobians(x_eq, u_eq, dt=1e-3, method=method)
    np.testing.assert_allclose(linear.A(), A, rtol=0, atol=1e-14)
    np.testing.assert_allclose(linear.B(), B, rtol=0, atol=1e-14)
    assert linear.time_period() == 1e-3


def test_taylor_approximation_away_from_equilibrium():
    x = np.array([0.3, -1.1, 0.7, -2.0])
    u = np.array([12.0])
    arm = FlexibleArm()
    context = arm.CreateDefaultContext()
    arm.set_state(context, x)
    arm.get_input_port(0).FixValue(context, u)
    affine = FirstOrderTaylorApproximation(arm, context)
    A, B = discrete_jacobians(x, u)
    np.testing.assert_allclose(affine.A(), A, rtol=0, atol=1e-13)
    np.testing.assert_allclose(affine.B(), B, rtol=0, atol=1e-13)


def test_continuous_linearization():
    x_eq, u_eq = equilibrium(0.5)
    arm = FlexibleArm(time_step=0.0)
    context = arm.CreateDefaultContext()
    arm.set_state(context, x_eq)
    arm.get_input_port(0).FixValue(context, u_eq)
    linear = Linearize(arm, context)
    h = 1.0
    A, B = discrete_jacobians(x_eq, u_eq, dt=h, method="euler")
    np.testing.assert_allclose(linear.A(), A - np.eye(4), atol=1e-13)
    np.testing.assert_allclose(linear.B(), B, atol=1e-13)


def test_symbolic_conversion_gives_the_model_equations():
    arm = FlexibleArm(method="rk4").ToSymbolic()
    context = arm.CreateDefaultContext()
    variables = [Variable(name) for name in ("a", "b", "c", "d")]
    torque = Variable("u")
    context.SetDiscreteState(np.array([Expression(v) for v in variables]))
    arm.get_input_port(0).FixValue(context, np.array([Expression(torque)]))
    update = arm.EvalUniquePeriodicDiscreteUpdate(context).value()
    x, u = np.array([0.2, -0.4, 1.0, 0.5]), 3.0
    values = dict(zip(variables, x)) | {torque: u}
    numeric = np.array([expression.Evaluate(values) for expression in update])
    expected = discrete_step_generic(list(x), u, arm.params, 1e-3, "rk4", math.sin, math.cos)
    np.testing.assert_allclose(numeric, expected, rtol=1e-14)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"time_step": -1e-3}, "time_step"),
        ({"time_step": math.nan}, "time_step"),
        ({"method": "midpoint"}, "method"),
        ({"params": "set3"}, "params"),
    ],
)
def test_bad_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlexibleArm(**kwargs)


def test_set_state_checks_shape():
    arm = FlexibleArm()
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        arm.set_state(arm.CreateDefaultContext(), [0.0, 1.0])
