"""Tests of the exact (unblocked) MPC: agreement with the blocked MPC at one step per
block, the unconstrained certificate against the TVLQR law and against Clarabel, the
bounds at every step, state bounds, context reuse in a diagram, and argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm_drake.control.exact_qp import STATUS_CODES, STATUS_UNCONSTRAINED, ExactTrackingQp
from flexarm_drake.control.lqr import tvlqr_gains
from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import mpc_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state
from flexarm_drake.model.dynamics import discrete_jacobians
from flexarm_drake.study.progress import silent
from flexarm_drake.study.settings import MpcSettings, Task4Settings
from flexarm_drake.study.tasks.common import Scenario
from flexarm_drake.study.tasks.exact_comparison import (
    compare_exact_and_blocked,
    quadratic_tracking_cost,
)
from flexarm_drake.systems.mpc import MpcController
from flexarm_drake.systems.mpc_exact import ExactMpcController
from flexarm_drake.systems.mpc_records import records_from_log

HORIZON = 24
U_BOUNDS = (-45.0, 45.0)


@pytest.fixture(scope="module")
def reference():
    # A short swing, an exact trajectory of the discrete model.
    return equilibrium_transition_reference(
        math.radians(-60.0), math.radians(60.0), duration=1.5, rest_before=0.3, rest_after=0.3
    )


@pytest.fixture(scope="module")
def qp(reference):
    return ExactTrackingQp(reference, horizon=HORIZON, unconstrained_first=False)


def torque_and_record(controller, k, x, u_bounds=None):
    """The controller's torque and solve record at sample k for the measurement x."""
    context = controller.CreateDefaultContext()
    if u_bounds is not None:
        controller.GetInputPort("u_bounds").FixValue(context, np.asarray(u_bounds, dtype=float))
    context.SetTime(k * controller.dt)
    controller.get_measured_state_input_port().FixValue(context, np.asarray(x, dtype=float))
    u = float(controller.get_torque_output_port().Eval(context)[0])
    record = records_from_log(controller.get_solve_record_output_port().Eval(context)[:, None])
    return u, record


def test_agrees_with_the_blocked_mpc_at_one_step_per_block(reference, qp):
    blocked = MpcController(reference, horizon=HORIZON, move_blocks=HORIZON)
    exact = ExactMpcController(qp=qp)
    certified = ExactMpcController(reference, horizon=HORIZON)
    rng = np.random.default_rng(3)
    active = 0
    # k near the end exercises the hold of the final sample.
    for k in (0, 500, 900, reference.num_steps - 5):
        for scale in (0.2, 1.0):
            dx0 = scale * rng.normal(size=4) * [0.05, 0.2, 0.3, 0.3]
            x = reference.x_ref[:, k] + dx0
            u_blocked, _ = torque_and_record(blocked, k, x, U_BOUNDS)
            u_exact, record = torque_and_record(exact, k, x, U_BOUNDS)
            u_certified, _ = torque_and_record(certified, k, x, U_BOUNDS)
            assert u_exact == pytest.approx(u_blocked, abs=2e-3)
            assert u_certified == pytest.approx(u_exact, abs=2e-3)
            assert record.status[0] == STATUS_CODES["Solved"] and record.iterations[0] > 0
            assert U_BOUNDS[0] <= u_exact <= U_BOUNDS[1]
            active += min(abs(u_exact - U_BOUNDS[0]), abs(u_exact - U_BOUNDS[1])) < 1e-6
    assert active >= 1  # a bound binds on the first input in at least one case


def test_unconstrained_certificate_is_the_tvlqr_law_and_the_qp_optimum(reference, qp):
    certified = ExactTrackingQp(reference, horizon=HORIZON)
    gains, _ = tvlqr_gains(reference.x_ref, reference.u_ref, qp.Q, qp.R)
    rng = np.random.default_rng(5)
    for k in (0, 400, reference.num_steps - 10, reference.num_steps - 1):
        dx0 = rng.normal(size=4) * [0.05, 0.1, 0.2, 0.2]
        x = reference.x_ref[:, k] + dx0
        fast = certified.solve(k, x)
        slow = qp.solve(k, x)
        assert fast.status == STATUS_UNCONSTRAINED and fast.iterations == 0
        assert slow.status == STATUS_CODES["Solved"]
        assert fast.du[0] == pytest.approx(gains[k, 0] @ dx0, rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(fast.du, slow.du, rtol=1e-6, atol=1e-6)
        assert fast.objective == pytest.approx(slow.objective, rel=1e-9)


def test_input_bounds_hold_at_every_step_and_the_plan_obeys_the_dynamics(reference, qp):
    A, B = discrete_jacobians(reference.x_ref, reference.u_ref, reference.params, reference.dt)
    k = 200
    x = reference.x_ref[:, k] + np.array([0.3, -0.4, 2.0, -2.0])
    solution = qp.solve(k, x, U_BOUNDS)
    assert solution.success, solution.reason
    u = reference.u_ref[0, k : k + HORIZON] + solution.du
    assert np.all(u >= U_BOUNDS[0] - 1e-7) and np.all(u <= U_BOUNDS[1] + 1e-7)
    at_bound = np.isclose(u, U_BOUNDS[0], atol=1e-6) | np.isclose(u, U_BOUNDS[1], atol=1e-6)
    assert np.count_nonzero(at_bound) >= 2
    unconstrained = ExactTrackingQp(reference, horizon=HORIZON).solve(k, x)
    u_free = reference.u_ref[0, k : k + HORIZON] + unconstrained.du
    assert np.min(u_free) < U_BOUNDS[0] - 1.0 or np.max(u_free) > U_BOUNDS[1] + 1.0
    dx = solution.dx
    np.testing.assert_allclose(dx[0], x - reference.x_ref[:, k], atol=1e-9)
    for j in range(HORIZON):
        predicted = A[k + j] @ dx[j] + B[k + j, :, 0] * solution.du[j]
        np.testing.assert_allclose(dx[j + 1], predicted, atol=1e-8)
    assert solution.objective > unconstrained.objective


def test_state_bounds_are_honoured_at_every_step(reference):
    k = 300
    # A theta2 rate error: theta2 drifts off over the horizon in the free plan, which
    # the input can stop from the second step on (forward Euler), so half of the drift
    # is a feasible bound.
    x = reference.x_ref[:, k] + np.array([0.0, 0.0, 0.0, 2.0])
    free = ExactTrackingQp(reference, horizon=HORIZON).solve(k, x)
    offset = free.dx[1:, 1]  # theta2 - theta2_ref along the free plan
    limit = 0.5 * float(offset.max())
    theta2_ref = reference.x_ref[1, k : k + HORIZON + 1]
    x_max = float(theta2_ref.max()) + limit
    x_bounds = ([-np.inf] * 4, [np.inf, x_max, np.inf, np.inf])
    bounded = ExactTrackingQp(reference, horizon=HORIZON, x_bounds=x_bounds)
    solution = bounded.solve(k, x)
    assert solution.success and solution.status == STATUS_CODES["Solved"], solution.reason
    theta2 = theta2_ref[1:] + solution.dx[1:, 1]
    assert np.all(theta2 <= x_max + 1e-7)
    assert np.any(theta2_ref[1:] + offset > x_max + 1e-3)  # the free plan breaks it
    assert np.any(np.isclose(theta2, x_max, atol=1e-6))  # and the bound binds


def test_infeasible_state_bounds_are_a_status_and_the_controller_falls_back(reference):
    # theta1 <= -0.9 rad: infeasible for a measurement at theta1 = -0.5 rad, since the
    # next theta1 does not depend on the input (forward Euler).
    x_bounds = ([-np.inf] * 4, [-0.9, np.inf, np.inf, np.inf])
    controller = ExactMpcController(reference, horizon=HORIZON, x_bounds=x_bounds)
    solution = controller.qp.solve(1, [-0.5, 1.0, 0.0, 0.0], U_BOUNDS)
    assert not solution.success and solution.status < 0 and "Infeasible" in solution.reason
    assert np.all(np.isnan(solution.du))
    u, record = torque_and_record(controller, 1, [-0.5, 1.0, 0.0, 0.0], U_BOUNDS)
    assert record.fallback[0] and np.isfinite(u)
    assert u == pytest.approx(np.clip(reference.u_ref[0, 1], *U_BOUNDS))


def test_program_size_does_not_grow_with_the_reference(reference):
    longer = equilibrium_transition_reference(duration=6.0, rest_before=1.0, rest_after=1.0)
    short = ExactTrackingQp(reference, horizon=HORIZON)
    long = ExactTrackingQp(longer, horizon=HORIZON)
    assert short.memory_bytes()["program"] == long.memory_bytes()["program"]
    assert short.program.num_vars() == long.program.num_vars() == 5 * HORIZON + 4
    assert long.memory_bytes()["reference_data"] > short.memory_bytes()["reference_data"]


def test_one_diagram_two_simulations_are_equal(reference, qp):
    tracking = mpc_tracking.build_mpc_tracking_diagram(
        reference, exact=True, precomputed=qp, u_bounds=U_BOUNDS
    )
    x0 = reference.x_ref[:, 0] + np.array([0.2, -0.3, 1.0, 0.0])
    first = mpc_tracking.simulate_mpc_tracking(tracking, x0, num_samples=120)
    other = mpc_tracking.simulate_mpc_tracking(
        tracking, reference.x_ref[:, 0], num_samples=50, u_bounds=(-100.0, 100.0)
    )
    second = mpc_tracking.simulate_mpc_tracking(tracking, x0, num_samples=120)
    assert np.array_equal(first.u, second.u) and np.array_equal(first.x, second.x)
    assert not np.array_equal(first.u[:, :50], other.u)
    assert np.all(first.u >= U_BOUNDS[0]) and np.all(first.u <= U_BOUNDS[1])
    assert np.any(first.u >= U_BOUNDS[1] - 1e-6) or np.any(first.u <= U_BOUNDS[0] + 1e-6)
    assert first.extras["summary"]["num_solves"] == 120
    assert first.extras["summary"]["fallback_count"] == 0


def test_quadratic_tracking_cost_by_hand():
    x = np.zeros((4, 3))
    x[0] = [1.0, 2.0, 3.0]
    u = np.array([[1.0, -1.0]])
    Q, R = np.diag([2.0, 0.0, 0.0, 0.0]), np.array([[0.5]])
    zeros_x, zeros_u = np.zeros((4, 3)), np.zeros((1, 2))
    # stages: 2 (1 + 4) + 0.5 (1 + 1); terminal: 3 * 3 * 10
    cost = quadratic_tracking_cost(x, u, zeros_x, zeros_u, Q, R, 10.0 * np.eye(4))
    assert cost == pytest.approx(11.0 + 90.0)
    with pytest.raises(ValueError, match="x"):
        quadratic_tracking_cost(x, u, zeros_x, zeros_u, Q, R)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"Q": np.eye(3)}, "Q"),
        ({"R": 0.0}, "R"),
        ({"R": np.eye(2)}, "R"),
        ({"terminal": "dare"}, "terminal"),
        ({"terminal": -np.eye(4)}, "terminal"),
        ({"x_bounds": ([0.0] * 4, [0.0] * 4)}, "x_bounds"),
        ({"control_period": 1.5e-3}, "control_period"),
        ({"control_period": "fast"}, "control_period"),
        ({"unconstrained_first": 1}, "unconstrained_first"),
        ({"qp": "program"}, "qp"),
    ],
)
def test_bad_configuration_raises(reference, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ExactMpcController(reference, **{"horizon": 10, **kwargs})


@pytest.mark.parametrize(
    "k, x, u_bounds, match",
    [
        (-1, None, None, "k"),
        (1.5, None, None, "k"),
        (10**6, None, None, "k"),
        (0, [np.nan, 0.0, 0.0, 0.0], None, "x"),
        (0, [0.0, 0.0], None, "x"),
        (0, None, (5.0, -5.0), "u_bounds"),
    ],
)
def test_bad_solve_arguments_raise(reference, qp, k, x, u_bounds, match):
    x = reference.x_ref[:, 0] if x is None else x
    with pytest.raises(ValueError, match=match):
        qp.solve(k, x, u_bounds)


def test_bad_window_raises(reference, qp):
    tracking = mpc_tracking.build_mpc_tracking_diagram(reference, exact=True, precomputed=qp)
    for samples in (0, reference.num_steps + 1, 2.0):
        with pytest.raises(ValueError, match="num_samples"):
            mpc_tracking.simulate_mpc_tracking(
                tracking, reference.x_ref[:, 0], num_samples=samples
            )


def test_comparison_finds_the_unblocked_condensed_mpc_equal_to_the_exact_one(reference):
    # Task 4's comparison on a short horizon: the task's blocking (3 blocks) and, as
    # blockings to compare, one block per step, the condensed form of the very problem
    # the exact MPC solves, which must agree with it in closed loop too.
    config = Task4Settings(
        mpc=MpcSettings(
            R=1e-4, terminal="lqr", u_bounds_nm=U_BOUNDS, move_blocks=3, horizon_steps=HORIZON
        ),
        seed=2828,
        x0_perturbation_gain=2.0,
        exact_comparison_levels=(0.4,),
        exact_comparison_window_s=0.4,
        exact_comparison_move_blocks=(HORIZON,),
        blocking_cost_tolerance_percent=1.0,
    )
    Q, R = np.diag(config.mpc.Q_diagonal), np.array([[config.mpc.R]])
    name = "saturated_x0_perturbation_0.4"
    scenarios = {name: Scenario(x0_perturbation_level=0.4, u_bounds=U_BOUNDS)}
    condensed = condense_tracking_qp(reference, horizon=HORIZON, move_blocks=3)
    tracking = mpc_tracking.build_mpc_tracking_diagram(reference, precomputed=condensed)
    x0 = perturbed_initial_state(reference, 0.4, seed=2828, gain=2.0)
    logs = {name: mpc_tracking.simulate_mpc_tracking(tracking, x0, u_bounds=U_BOUNDS)}
    _, P = tvlqr_gains(reference.x_ref, reference.u_ref, Q, R)
    summary, inputs = compare_exact_and_blocked(reference, config, scenarios, logs, P, silent())
    rows = {row["controller"]: row for row in summary["rows"]}
    assert set(rows) == {"exact MPC", "MPC 3 blocks (Task 4)", f"MPC {HORIZON} blocks"}
    assert summary["exact"][name]["qp_solves"] > 0  # the bounds bind
    unblocked = rows[f"MPC {HORIZON} blocks"]
    assert unblocked["max_abs_du_nm"] < 5e-3
    assert abs(unblocked["cost_increase_percent"]) < 1e-4
    blocked = rows["MPC 3 blocks (Task 4)"]
    assert blocked["max_abs_du_nm"] > 10.0 * unblocked["max_abs_du_nm"]
    np.testing.assert_array_equal(
        inputs[name]["MPC 3 blocks (Task 4)"], logs[name].u[0, : inputs[name]["exact MPC"].size]
    )
    verdict = summary["verdict"]
    assert verdict["coarsest_blocking_within_tolerance"] == (
        3 if abs(blocked["cost_increase_percent"]) <= 1.0 else HORIZON
    )
