"""The blocks keep everything that changes in the Context: one built tracking diagram
runs any number of times, from several Contexts, with any initial state, noise, plant
parameters and input bounds, and gives what a freshly built diagram gives."""

from __future__ import annotations

import math
import sys
import threading

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import (
    FiniteHorizonLinearQuadraticRegulator,
    FiniteHorizonLinearQuadraticRegulatorOptions,
)
from pydrake.systems.primitives import Linearize
from pydrake.trajectories import PiecewisePolynomial

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
from flexarm_drake.diagrams.tracking import (
    NO_BOUNDS,
    perturbed_initial_state,
    read_tracking_log,
    set_run_conditions,
    simulate_tracking,
    validate_run_conditions,
)
from flexarm_drake.model.dynamics import ModelCoefficients, discrete_jacobians
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.mpc_records import RECORD_FIELDS, records_from_log
from flexarm_drake.systems.plant import FlexibleArm

HORIZON = 20
OSQP_PRIMAL_INFEASIBLE = 3


@pytest.fixture(scope="module")
def reference():
    return equilibrium_transition_reference(
        math.radians(-60.0), math.radians(60.0), duration=1.2, rest_before=0.2, rest_after=0.2
    )


@pytest.fixture(scope="module")
def bounds(reference):
    # Tight enough that the 0.4 perturbation saturates the input at first.
    return (float(reference.u_ref.min()) - 5.0, float(reference.u_ref.max()) + 5.0)


@pytest.fixture(scope="module")
def gains(reference):
    return lqr_tracking.compute_gains(reference)


def build(kind, reference, gains, *, control_period=None, plant=None):
    if kind == "lqr":
        return lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains, plant=plant)
    return mpc_tracking.build_mpc_tracking_diagram(
        reference, horizon=HORIZON, control_period=control_period, plant=plant
    )


def conditions(reference, level, bounded, bounds, seed=3):
    return {
        "x0": perturbed_initial_state(reference, level, seed=seed),
        "measurement_noise": 0.002,
        "noise_seed": seed,
        "u_bounds": bounds if bounded else NO_BOUNDS,
    }


def assert_same_run(a, b):
    for name in ("x", "x_meas", "u"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-12)


CASES = [
    ("lqr", None, False),
    ("lqr", None, True),
    ("mpc", None, False),
    ("mpc", None, True),
    ("mpc", 5e-3, False),
    ("mpc", 5e-3, True),
]


@pytest.mark.parametrize(("kind", "control_period", "bounded"), CASES)
def test_a_diagram_simulated_again_equals_a_fresh_one(
    reference, gains, bounds, kind, control_period, bounded
):
    reused = build(kind, reference, gains, control_period=control_period)
    first = simulate_tracking(reused, **conditions(reference, 0.2, bounded, bounds, seed=5))
    again = {
        "x0": perturbed_initial_state(reference, 0.4),
        "measurement_noise": 0.002,
        "noise_seed": 7,
        "u_bounds": bounds if bounded else NO_BOUNDS,
    }
    second = simulate_tracking(reused, **again)
    fresh_first = simulate_tracking(
        build(kind, reference, gains, control_period=control_period),
        **conditions(reference, 0.2, bounded, bounds, seed=5),
    )
    fresh_second = simulate_tracking(
        build(kind, reference, gains, control_period=control_period), **again
    )
    assert_same_run(first, fresh_first)
    assert_same_run(second, fresh_second)
    assert not np.allclose(first.x, second.x)  # the runs differ, so the check can fail
    if bounded:
        assert np.min(second.u) >= bounds[0] and np.max(second.u) <= bounds[1]
        assert np.any(np.isclose(second.u, bounds[0]) | np.isclose(second.u, bounds[1]))


@pytest.mark.parametrize(("kind", "control_period", "bounded"), CASES)
def test_two_simulators_on_one_diagram_advanced_in_turns(
    reference, gains, bounds, kind, control_period, bounded
):
    tracking = build(kind, reference, gains, control_period=control_period)
    runs = [
        conditions(reference, 0.4, bounded, bounds, seed=1),
        conditions(reference, 0.2, bounded, bounds, seed=2),
    ]
    simulators = []
    for run in runs:
        simulator = Simulator(tracking.diagram)
        set_run_conditions(tracking, simulator.get_mutable_context(), **run)
        simulator.Initialize()
        simulators.append(simulator)
    # Interleaved, to different times, then both to the end.
    end = reference.duration
    for first_time, second_time in ((0.1234, 0.3), (0.5, 0.611), (end, end)):
        simulators[0].AdvanceTo(first_time)
        simulators[1].AdvanceTo(second_time)
    for simulator, run in zip(simulators, runs):
        interleaved = read_tracking_log(tracking, simulator.get_context())
        alone = simulate_tracking(
            build(kind, reference, gains, control_period=control_period), **run
        )
        assert_same_run(interleaved, alone)


@pytest.mark.parametrize("kind", ["lqr", "mpc", "exact_mpc"])
def test_two_threads_simulating_one_diagram_get_their_own_runs(reference, gains, bounds, kind):
    """Two Contexts of one diagram in two threads at once (a Dask worker with several
    threads runs draws so), the interpreter switching threads as often as it can."""
    if kind == "exact_mpc":
        tracking = mpc_tracking.build_mpc_tracking_diagram(
            reference, exact=True, horizon=HORIZON, u_bounds=bounds
        )
    else:
        tracking = build(kind, reference, gains)

    def simulate(run):
        if kind == "exact_mpc":  # Clarabel's solves cost milliseconds: the transient only
            log = mpc_tracking.simulate_mpc_tracking(tracking, num_samples=300, **run)
        else:
            log = simulate_tracking(tracking, **run)
        return log.x, log.u

    # Both bounded and saturating at first: both solve the bounded QP, one program.
    runs = [
        conditions(reference, 0.4, True, bounds, seed=1),
        conditions(reference, 0.4, True, bounds, seed=2),
    ]
    alone = [simulate(run) for run in runs]
    together = [None, None]

    def simulate_in_thread(index):
        together[index] = simulate(runs[index])

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=simulate_in_thread, args=(i,)) for i in (0, 1)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    for run, expected in zip(together, alone):
        assert run is not None
        np.testing.assert_array_equal(run[0], expected[0])  # x
        np.testing.assert_array_equal(run[1], expected[1])  # u
    assert not np.allclose(alone[0][0], alone[1][0])  # two different runs


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_a_simulator_reinitialized_at_time_zero_repeats_its_run(reference, gains, bounds, kind):
    tracking = build(kind, reference, gains)
    run = conditions(reference, 0.4, True, bounds)
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    logs = []
    for _ in range(2):
        set_run_conditions(tracking, context, **run)
        simulator.Initialize()
        simulator.AdvanceTo(reference.duration)
        logs.append(read_tracking_log(tracking, context))
    assert_same_run(logs[0], logs[1])


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_model_mismatch_in_the_context_equals_a_plant_built_with_it(reference, gains, kind):
    heavier = reference.params.replace(m1=1.1 * reference.params.m1, m2=1.1 * reference.params.m2)
    run = {"x0": perturbed_initial_state(reference, 0.2), "measurement_noise": 0.0}
    by_context = simulate_tracking(build(kind, reference, gains), plant_params=heavier, **run)
    plant = FlexibleArm(heavier, reference.dt, reference.method)
    by_construction = simulate_tracking(build(kind, reference, gains, plant=plant), **run)
    nominal = simulate_tracking(build(kind, reference, gains), **run)
    assert_same_run(by_context, by_construction)
    assert np.max(np.abs(by_context.x - nominal.x)) > 1e-3  # the mismatch matters


def test_logged_solve_records_equal_what_the_solver_returned(reference):
    # theta1 <= -0.9 rad on the predictions: feasible at rest at -60 deg, infeasible once
    # the swing starts, so OSQP reports primal infeasibility and the fallback is used.
    x_bounds = ([-np.inf] * 4, [-0.9, np.inf, np.inf, np.inf])
    tracking = mpc_tracking.build_mpc_tracking_diagram(
        reference, horizon=HORIZON, u_bounds=(-60.0, 60.0), x_bounds=x_bounds
    )
    returned = []
    solver = tracking.controller.law._solver

    class RecordingSolver:  # the real OsqpSolver, its answers noted
        def Solve(self, *args):
            result = solver.Solve(*args)
            details = result.get_solver_details()
            returned.append((details.iter, details.status_val, result.is_success()))
            return result

    tracking.controller.law._solver = RecordingSolver()
    try:
        log = simulate_tracking(tracking, reference.x_ref[:, 0])
    finally:
        tracking.controller.law._solver = solver
    records = records_from_log(log.extras["solve_record"])
    assert records.num_solves == reference.num_steps == len(returned)
    iterations, status, success = (np.array(column) for column in zip(*returned))
    np.testing.assert_array_equal(records.iterations, iterations)
    np.testing.assert_array_equal(records.status, status)
    np.testing.assert_array_equal(records.fallback, ~success)
    assert np.any(status == OSQP_PRIMAL_INFEASIBLE) and np.any(success)
    assert records.fallback_count == int(np.count_nonzero(~success))
    np.testing.assert_array_equal(records.u_command, log.u[0])
    assert np.all(np.isfinite(log.u))


def test_solve_record_port_layout():
    assert RECORD_FIELDS[0] == "solved" and len(RECORD_FIELDS) == 8


@pytest.mark.parametrize(
    ("name", "value"), [("m1", -1.0), ("I2", 0.0), ("f1", float("nan")), ("g", float("inf"))]
)
def test_out_of_range_parameters_in_a_context_are_refused_before_simulating(
    reference, gains, name, value
):
    plant = FlexibleArm(reference.params, reference.dt, reference.method)
    tracking = build("lqr", reference, gains, plant=plant)
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    set_run_conditions(tracking, context, reference.x_ref[:, 0])
    plant_context = tracking.plant.GetMyMutableContextFromRoot(context)
    index = list(ArmParameters().as_dict()).index(name)
    plant_context.get_mutable_numeric_parameter(0).SetAtIndex(index, value)
    with pytest.raises(ValueError, match=f"ArmParameters.{name}"):
        validate_run_conditions(tracking, context)
    with pytest.raises(ValueError, match="plant_params"):
        simulate_tracking(tracking, reference.x_ref[:, 0], plant_params={"m1": 1.0})
    with pytest.raises(ValueError, match="ArmParameters.m1"):
        simulate_tracking(
            tracking, reference.x_ref[:, 0], plant_params=ArmParameters().replace(m1=-1.0)
        )


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("d", 0.0, "positive definite"),
        ("b", 10.0, "positive definite"),
        ("f2", -0.1, "frictions"),
        ("gravity1", float("nan"), "finite"),
    ],
)
def test_out_of_range_coefficients_of_the_symbolic_plant_are_refused(
    reference, gains, name, value, match
):
    tracking = build("lqr", reference, gains)  # the default plant: SymbolicFlexibleArm
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    set_run_conditions(tracking, context, reference.x_ref[:, 0])
    validate_run_conditions(tracking, context)
    plant_context = tracking.plant.GetMyMutableContextFromRoot(context)
    index = ModelCoefficients._fields.index(name)
    plant_context.get_mutable_numeric_parameter(0).SetAtIndex(index, value)
    with pytest.raises(ValueError, match=match):
        validate_run_conditions(tracking, context)


def test_drake_tools_see_the_parameters_in_the_context(reference):
    plant = FlexibleArm(reference.params, reference.dt, reference.method)
    other = reference.params.replace(m2=2.5, f1=0.3, l1=1.7)
    context = plant.CreateDefaultContext()
    plant.set_parameters(context, other)
    x = np.array([0.3, -0.2, 0.5, 0.1])
    context.SetDiscreteState(x)
    plant.get_torque_input_port().FixValue(context, [4.0])
    linear = Linearize(plant, context, equilibrium_check_tolerance=np.inf)
    A, B = discrete_jacobians(x[:, None], np.array([[4.0]]), other, reference.dt, "euler")
    np.testing.assert_allclose(linear.A(), A[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(linear.B(), B[0], rtol=1e-12, atol=1e-14)
    # Scalar conversion keeps the Context's parameter layout and values.
    for converted in (plant.ToAutoDiffXd(), plant.ToSymbolic()):
        converted_context = converted.CreateDefaultContext()
        converted_context.SetTimeStateAndParametersFrom(context)
        assert converted_context.get_numeric_parameter(0).size() == 11


def test_finite_horizon_lqr_uses_the_context_parameters(reference, gains):
    plant = FlexibleArm(reference.params, reference.dt, reference.method)
    context = plant.CreateDefaultContext()
    steps = 200
    x_ref, u_ref = reference.x_ref[:, :steps], reference.u_ref[:, :steps]
    times = reference.t[:steps]
    options = FiniteHorizonLinearQuadraticRegulatorOptions()
    options.x0 = PiecewisePolynomial.FirstOrderHold(times, x_ref)
    options.u0 = PiecewisePolynomial.FirstOrderHold(times, u_ref)
    options.Qf = gains.P[steps - 1]
    Q = np.diag([16.0, 16.0, 6.0, 6.0])
    R = np.array([[1e-3]])
    nominal = FiniteHorizonLinearQuadraticRegulator(
        plant, context, times[0], times[-1], Q, R, options
    )
    plant.set_parameters(context, reference.params.replace(m1=3.0))
    heavier = FiniteHorizonLinearQuadraticRegulator(
        plant, context, times[0], times[-1], Q, R, options
    )
    K_nominal = nominal.K.value(times[0])
    K_heavier = heavier.K.value(times[0])
    assert np.all(np.isfinite(K_heavier))
    assert not np.allclose(K_nominal, K_heavier, rtol=1e-3)
