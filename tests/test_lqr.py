"""TVLQR gains against Drake's FiniteHorizonLinearQuadraticRegulator, python-control and
scipy, the LQ cost-to-go property of P, and the argument checks."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.controllers import (
    FiniteHorizonLinearQuadraticRegulator,
    FiniteHorizonLinearQuadraticRegulatorOptions,
)
from pydrake.trajectories import PiecewisePolynomial

from flexarm_drake.control.lqr import (
    check_input_weight,
    check_state_weight,
    riccati_recursion,
    terminal_weight_from_dare,
    tvlqr_gains,
)
from flexarm_drake.control.tracking_problem import (
    default_weights,
    equilibrium_transition_reference,
)
from flexarm_drake.model.dynamics import discrete_jacobians
from flexarm_drake.systems.plant import FlexibleArm

QT_EXPLICIT = np.diag([120.0, 80.0, 9.0, 4.0])


@pytest.fixture(scope="module")
def short_reference():
    # A 1.2 s swing keeps Drake's AutoDiff linearization of the Python plant fast.
    return equilibrium_transition_reference(duration=1.2, rest_before=0.1, rest_after=0.1)


def _relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _drake_tvlqr(reference, Q, R, QT, method="euler"):
    plant = FlexibleArm(reference.params, reference.dt, method)
    options = FiniteHorizonLinearQuadraticRegulatorOptions()
    options.Qf = QT
    options.x0 = PiecewisePolynomial.ZeroOrderHold(reference.t, reference.x_ref)
    options.u0 = PiecewisePolynomial.ZeroOrderHold(reference.t, reference.u_ref)
    options.input_port_index = plant.get_torque_input_port().get_index()
    result = FiniteHorizonLinearQuadraticRegulator(
        plant, plant.CreateDefaultContext(), reference.t[0], reference.t[-1], Q, R, options
    )
    steps = reference.num_steps
    # Drake's K is defined at t_0 .. t_{TT-2}, its S at t_0 .. t_{TT-1}.
    K = np.array([result.K.value(reference.t[k]) for k in range(steps - 1)])
    S = np.array([result.S.value(reference.t[k]) for k in range(steps)])
    return K, S


@pytest.mark.parametrize(
    ("method", "QT"), [("euler", QT_EXPLICIT), ("euler", None), ("rk4", QT_EXPLICIT)]
)
def test_gains_match_drake_finite_horizon_lqr(short_reference, method, QT):
    reference = short_reference
    Q, R = default_weights("tvlqr")
    K, P = tvlqr_gains(
        reference.x_ref, reference.u_ref, Q, R, QT, params=reference.params, method=method
    )
    QT_used = P[-1]
    K_drake, S_drake = _drake_tvlqr(reference, Q, R, QT_used, method)
    # Drake's law is u = u0 - K (x - x0); ours u = u_ref + K (x - x_ref).
    assert _relative(K[:-1], -K_drake) < 1e-6
    assert _relative(P, S_drake) < 1e-6


def test_terminal_weight_and_last_gain_are_the_infinite_horizon_lqr(short_reference):
    reference = short_reference
    Q, R = default_weights("tvlqr")
    K, P = tvlqr_gains(reference.x_ref, reference.u_ref, params=reference.params)
    A, B = discrete_jacobians(reference.x_ref[:, -1:], reference.u_ref[:, -1:], reference.params)
    P_scipy = scipy.linalg.solve_discrete_are(A[0], B[0], Q, R)
    assert _relative(P[-1], P_scipy) < 1e-8
    K_control, _, _ = control.dlqr(A[0], B[0], Q, R)
    assert _relative(K[-1], -np.asarray(K_control)) < 1e-8


def test_riccati_recursion_on_a_constant_system_tends_to_dlqr(short_reference):
    reference = short_reference
    A, B = discrete_jacobians(reference.x_ref[:, :1], reference.u_ref[:, :1], reference.params)
    Q, R = default_weights("tvlqr")
    K_control, P_control, _ = control.dlqr(A[0], B[0], Q, R)
    K_control = -np.asarray(K_control)
    # The DARE solution is a fixed point of the recursion ...
    A_seq = np.broadcast_to(A, (50, 4, 4))
    B_seq = np.broadcast_to(B, (50, 4, 1))
    K, P = riccati_recursion(A_seq, B_seq, Q, R, np.asarray(P_control))
    assert _relative(P[0], np.asarray(P_control)) < 1e-9
    assert _relative(K[0], K_control) < 1e-9
    # ... and the recursion from QT = 0 approaches it (slowly: a lightly damped mode).
    A_seq = np.broadcast_to(A, (30_000, 4, 4))
    B_seq = np.broadcast_to(B, (30_000, 4, 1))
    K, P = riccati_recursion(A_seq, B_seq, Q, R, np.zeros((4, 4)))
    assert _relative(K[0], K_control) < 1e-3
    assert _relative(P[0], np.asarray(P_control)) < 1e-3
    assert _relative(K[-1000], K_control) > 1e-2


def test_cost_to_go_equals_the_closed_loop_lq_cost(short_reference):
    reference = short_reference
    Q, R = default_weights("tvlqr")
    K, P = tvlqr_gains(reference.x_ref, reference.u_ref, Q, R, QT_EXPLICIT)
    A, B = discrete_jacobians(reference.x_ref, reference.u_ref, reference.params)
    dx = np.array([0.05, -0.1, 0.2, 0.3])
    dx0 = dx.copy()
    cost = 0.0
    for t in range(reference.num_steps - 1):
        du = K[t] @ dx
        cost += dx @ Q @ dx + du @ R @ du
        dx = A[t] @ dx + B[t] @ du
    cost += dx @ QT_EXPLICIT @ dx
    assert cost == pytest.approx(dx0 @ P[0] @ dx0, rel=1e-10)
    # Any other gain at the first step costs more.
    for delta in (np.array([[1.0, 0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 0.0, -2.0]])):
        dx = dx0.copy()
        du = (K[0] + delta) @ dx
        worse = dx @ Q @ dx + du @ R @ du
        dx = A[0] @ dx + B[0] @ du
        worse += dx @ P[1] @ dx
        assert worse > dx0 @ P[0] @ dx0


def test_shapes_and_symmetry(short_reference):
    reference = short_reference
    K, P = tvlqr_gains(reference.x_ref, reference.u_ref[0])
    steps = reference.num_steps
    assert K.shape == (steps, 1, 4)
    assert P.shape == (steps, 4, 4)
    assert np.array_equal(P, np.transpose(P, (0, 2, 1)))
    assert np.min(np.linalg.eigvalsh(P)) > 0.0


def test_dare_failure_is_a_value_error():
    A = np.diag([2.0, 1.0, 1.0, 1.0])  # an unstable mode the input cannot reach
    B = np.array([[0.0], [1.0], [0.0], [0.0]])
    with pytest.raises(ValueError, match="DARE"):
        terminal_weight_from_dare(A, B, np.eye(4), np.eye(1))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"u_ref": np.zeros((1, 99))}, "same number of time steps"),
        ({"x_ref": np.zeros((3, 100))}, "x_ref must have shape"),
        ({"u_ref": np.zeros((2, 100))}, "u_ref must have shape"),
        ({"x_ref": np.full((4, 100), np.nan)}, "finite"),
        ({"Q": np.eye(3)}, "Q must be a 4x4"),
        ({"Q": np.diag([1.0, 1.0, 1.0, -1.0])}, "Q must be symmetric positive semidefinite"),
        ({"Q": np.triu(np.ones((4, 4)))}, "Q must be symmetric"),
        ({"Q": "big"}, "Q must be a real"),
        ({"R": 0.0}, "R must be symmetric positive definite"),
        ({"R": -1.0}, "R must be symmetric positive definite"),
        ({"R": np.eye(2)}, "R must be a 1x1"),
        ({"QT": -np.eye(4)}, "QT must be symmetric positive semidefinite"),
        ({"QT": np.eye(2)}, "QT must be a 4x4"),
        ({"dt": -1e-3}, "dt"),
        ({"method": "midpoint"}, "method"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    arguments = {"x_ref": np.zeros((4, 100)), "u_ref": np.zeros((1, 100))}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=match):
        tvlqr_gains(**arguments)


def test_weight_checks_accept_scalars_and_symmetrize():
    assert check_input_weight(0.5).shape == (1, 1)
    Q = check_state_weight(np.diag([1.0, 2.0, 3.0, 0.0]))
    assert np.array_equal(Q, np.diag([1.0, 2.0, 3.0, 0.0]))


def test_recursion_holds_the_dare_solution_and_its_gain():
    """Started from the DARE solution of a constant system, the recursion stays there:
    every P_t is the DARE's P and every K_t python-control's -K."""
    rng = np.random.default_rng(4)
    A = np.eye(4) + 0.01 * rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 1))
    Q = np.diag([1.0, 2.0, 3.0, 4.0])
    R = np.array([[0.5]])
    P_dare, _, K_dare = control.dare(A, B, Q, R)
    K, P = riccati_recursion(
        np.broadcast_to(A, (20, 4, 4)), np.broadcast_to(B, (20, 4, 1)), Q, R, P_dare
    )
    assert K.shape == (20, 1, 4)
    assert _relative(P, np.broadcast_to(P_dare, P.shape)) < 1e-9
    assert _relative(K, np.broadcast_to(-np.asarray(K_dare), K.shape)) < 1e-9


def test_a_reference_gives_the_gains_of_its_arrays(short_reference):
    """tvlqr_gains of a TrackingReference (its cached linearization) equals that of its
    arrays, bit for bit; model arguments do not come with a reference."""
    reference = short_reference
    K, P = tvlqr_gains(reference, Q=np.eye(4), R=0.5)
    assert reference.jacobians is reference.jacobians  # computed once
    K_arrays, P_arrays = tvlqr_gains(
        reference.x_ref, reference.u_ref, np.eye(4), 0.5, params=reference.params
    )
    assert np.array_equal(K, K_arrays) and np.array_equal(P, P_arrays)
    with pytest.raises(ValueError, match="come from the TrackingReference"):
        tvlqr_gains(reference, reference.u_ref)
