"""The python-control view of the arm and its TVLQR loop (flexarm_drake.control.iosys)
against the package's own computations: the analytic Jacobians, the rollout, and the
Drake tracking diagram's run."""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest

from flexarm_drake.control import iosys
from flexarm_drake.control.lqr import tvlqr_gains
from flexarm_drake.control.newton import solve_trajectory
from flexarm_drake.control.tracking_problem import STATE_NAMES, TrackingReference
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state
from flexarm_drake.model.dynamics import discrete_jacobians, rollout
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.model.references import task2_reference

# An upper limit below the first 2 s's peak torque (54 N m from the 0.4 perturbation)
# and above the reference's (46 N m): the clip acts without cutting the reference.
U_BOUNDS = (-30.0, 50.0)


@pytest.fixture(scope="module")
def task2_trajectory() -> TrackingReference:
    """The Task 2 optimum (Newton's method, the study's weights)."""
    desired = task2_reference()
    optimum = solve_trajectory(
        desired.x, desired.u, Q=np.diag([16.0, 16.0, 6.0, 6.0]), R=[[1e-3]], hessian="exact"
    )
    assert optimum.converged
    return TrackingReference.from_arrays(optimum.x, optimum.u, desired.t)


@pytest.fixture(scope="module")
def window(task2_trajectory) -> TrackingReference:
    return task2_trajectory.truncated(2.0)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_linearize_is_the_analytic_jacobians_along_task2(task2_trajectory, method):
    arm = iosys.arm_iosystem(method=method)
    for k in np.linspace(0, task2_trajectory.num_steps - 1, 10).astype(int):
        x, u = task2_trajectory.x_ref[:, k], task2_trajectory.u_ref[:, k]
        linearized = control.linearize(arm, x, u)
        A, B = discrete_jacobians(x, u, method=method)
        np.testing.assert_allclose(linearized.A, A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(linearized.B, B, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(linearized.C, np.eye(4))
        np.testing.assert_array_equal(linearized.D, np.zeros((4, 1)))
        # python-control's own forward difference of the update, to its truncation error.
        numeric = control.NonlinearIOSystem.linearize(arm, x, u)
        np.testing.assert_allclose(numeric.A, A, rtol=0, atol=1e-7)
        np.testing.assert_allclose(numeric.B, B, rtol=0, atol=1e-7)


def test_linearize_takes_params_and_copies_names(task2_trajectory):
    arm = iosys.arm_iosystem()
    x, u = task2_trajectory.x_ref[:, 5000], task2_trajectory.u_ref[:, 5000]
    heavier = ArmParameters(m1=1.65, m2=1.65)
    linearized = control.linearize(arm, x, u, params={"m1": 1.65, "m2": 1.65}, copy_names=True)
    A, B = discrete_jacobians(x, u, heavier)
    np.testing.assert_array_equal(linearized.A, A)
    np.testing.assert_array_equal(linearized.B, B)
    assert linearized.state_labels == list(STATE_NAMES)
    assert linearized.input_labels == ["torque"] and linearized.dt == arm.dt
    # The system's own parameters are unchanged.
    np.testing.assert_array_equal(control.linearize(arm, x, u).A, discrete_jacobians(x, u)[0])


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_arm_response_is_the_rollout_with_the_params_given(window, method):
    arm = iosys.arm_iosystem(method=method)
    x0 = window.x_ref[:, 0]
    response = control.input_output_response(
        arm, window.t, window.u_ref, X0=x0, params={"f1": 0.3}
    )
    expected = rollout(x0, window.u_ref, ArmParameters(f1=0.3), method=method)
    np.testing.assert_allclose(response.states, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(response.outputs, response.states)
    assert not np.allclose(expected, rollout(x0, window.u_ref, method=method))


def test_reference_source_holds_the_last_sample(short_reference):
    source = iosys.reference_iosystem(short_reference)
    t = np.arange(short_reference.num_steps + 5) * short_reference.dt
    outputs = control.input_output_response(source, t).outputs
    expected = np.vstack([short_reference.x_ref, short_reference.u_ref])
    np.testing.assert_array_equal(outputs[:, : short_reference.num_steps], expected)
    np.testing.assert_array_equal(outputs[:, -1], expected[:, -1])


@pytest.mark.parametrize("mismatch", [{}, {"m1": 1.65, "m2": 1.65}])
def test_closed_loop_is_the_drake_diagrams_run(window, mismatch):
    x0 = perturbed_initial_state(window, 0.4)
    loop = iosys.tvlqr_closed_loop(window, u_bounds=U_BOUNDS)
    response = control.input_output_response(loop, window.t, X0=x0, params=mismatch)
    plant = window.params.replace(**mismatch)
    log = lqr_tracking.run(
        window, x0_perturbation_level=0.4, u_bounds=U_BOUNDS, plant_params=plant
    )
    outputs = response.outputs
    assert outputs.shape == (10, window.num_steps)
    np.testing.assert_allclose(outputs[:4], log.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(outputs[4], log.u[0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(outputs[5:9], log.x_ref)
    np.testing.assert_array_equal(outputs[9], log.u_ref[0])
    assert np.sum(outputs[4] == U_BOUNDS[1]) > 10  # the bounds acted
    assert np.all((outputs[4] >= U_BOUNDS[0]) & (outputs[4] <= U_BOUNDS[1]))


def test_tvlqr_law_with_given_gains(short_reference, short_gains):
    law = iosys.tvlqr_iosystem(short_reference, short_gains.K)
    k = 1234
    x = short_reference.x_ref[:, k] + np.array([0.01, -0.02, 0.03, 0.0])
    torque = law.output(k * short_reference.dt, [], x)
    expected = short_reference.u_ref[:, k] + short_gains.K[k] @ (x - short_reference.x_ref[:, k])
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    # Without K, the gains of tvlqr_gains with the weights given.
    R = np.array([[1e-2]])
    K, _ = tvlqr_gains(short_reference, R=R)
    by_weights = iosys.tvlqr_iosystem(short_reference, R=R).output(k * short_reference.dt, [], x)
    np.testing.assert_allclose(
        by_weights, short_reference.u_ref[:, k] + K[k] @ (x - short_reference.x_ref[:, k])
    )
    assert not np.allclose(by_weights, torque)


def test_bad_dt(short_reference):
    for dt in (0.0, -1e-3, float("nan")):
        with pytest.raises(ValueError, match="dt"):
            iosys.arm_iosystem(dt=dt)
    for build in (iosys.reference_iosystem, iosys.tvlqr_iosystem, iosys.tvlqr_closed_loop):
        with pytest.raises(ValueError, match="dt must be the reference's"):
            build(short_reference, dt=2e-3)
        with pytest.raises(ValueError, match="dt"):
            build(short_reference, dt=0.0)


def test_bad_parameters(window):
    with pytest.raises(ValueError, match=r"params has unknown parameter names \['mass'\]"):
        iosys.arm_iosystem(params={"mass": 2.0})
    with pytest.raises(ValueError, match="params must be an ArmParameters"):
        iosys.arm_iosystem(params=[1.5])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="ArmParameters.m1"):
        iosys.arm_iosystem(params={"m1": -1.0})
    with pytest.raises(ValueError, match="method"):
        iosys.arm_iosystem(method="midpoint")
    arm = iosys.arm_iosystem(params=ArmParameters.from_set(1))
    assert arm.params["m1"] == 1.0
    with pytest.raises(ValueError, match=r"params has unknown parameter names \['m3'\]"):
        control.input_output_response(arm, window.t[:3], 0.0, X0=np.zeros(4), params={"m3": 1})
    with pytest.raises(ValueError, match="params has unknown"):
        control.linearize(arm, np.zeros(4), [0.0], params={"l3": 1.0})
    loop = iosys.tvlqr_closed_loop(window)
    with pytest.raises(ValueError, match="params has unknown"):
        control.input_output_response(loop, window.t[:3], X0=window.x_ref[:, 0], params={"Q": 1})


def test_bad_sizes(short_reference, short_gains):
    arm = iosys.arm_iosystem()
    with pytest.raises(ValueError, match="x0"):
        control.linearize(arm, np.zeros(3), [0.0])
    with pytest.raises(ValueError, match="u0"):
        control.linearize(arm, np.zeros(4), [0.0, 1.0])
    steps = short_reference.num_steps
    for K in (np.zeros((steps, 1, 3)), short_gains.K[:-1], np.full((steps, 1, 4), np.nan)):
        with pytest.raises(ValueError, match=rf"K must be finite with shape \({steps}, 1, 4\)"):
            iosys.tvlqr_iosystem(short_reference, K)
    with pytest.raises(ValueError, match="either the gains K or the weights"):
        iosys.tvlqr_iosystem(short_reference, short_gains.K, Q=np.eye(4))
    three_states = {"x": np.zeros((3, 10)), "u": np.zeros((1, 10)), "t": np.arange(10) * 1e-3}
    with pytest.raises(ValueError, match="x_ref"):
        iosys.tvlqr_closed_loop(three_states)
    with pytest.raises(ValueError, match="u_bounds"):
        iosys.tvlqr_closed_loop(short_reference, short_gains.K, u_bounds=(50.0, -30.0))


def test_no_warning_on_a_plain_run(short_reference):
    loop = iosys.tvlqr_closed_loop(short_reference.truncated(0.1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        control.input_output_response(loop, np.arange(100) * 1e-3, X0=short_reference.x_ref[:, 0])
