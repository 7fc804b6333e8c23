"""The shared argument checks: what each accepts and returns, and the message naming the
argument when it refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm_drake import checks


@pytest.mark.parametrize("value", [True, "1", None, [1.0], math.nan, math.inf])
def test_numbers_refuse_what_is_not_a_finite_real(value):
    with pytest.raises(ValueError, match=r"^theta1 must be a finite real number \(rad\); got"):
        checks.check_real(value, "theta1", "rad")
    with pytest.raises(ValueError, match="^dt must be a finite positive number of seconds"):
        checks.check_dt(value)
    with pytest.raises(ValueError, match="^gain must be a finite number >= 0; got"):
        checks.check_non_negative(value, "gain")
    with pytest.raises(ValueError, match="^c must be in \\(0, 1\\); got"):
        checks.check_number(value, "c", above=0, below=1, expected="in (0, 1)")
    with pytest.raises(ValueError, match=r"^fps must be a positive frame rate; got "):
        checks.check_positive(value, "fps", "a positive frame rate")


def test_numbers_come_back_as_floats_and_ints():
    assert checks.check_real(np.int64(3), "torque", "N m") == 3.0
    assert type(checks.check_dt(np.float32(0.5))) is float
    assert checks.check_time_step(0) == 0.0  # 0: continuous time
    assert checks.check_non_negative(0, "level") == 0.0
    assert checks.check_positive(2, "duration") == 2.0
    assert type(checks.check_int(np.int64(4), "max_iterations", 1)) is int
    assert checks.check_int(0, "line_search_curve_samples") == 0
    assert checks.check_seed(np.uint32(2828)) == 2828


def test_signs_and_integers_are_checked():
    with pytest.raises(ValueError, match="^dt must be a finite positive number of seconds"):
        checks.check_dt(0.0)
    with pytest.raises(ValueError, match=r"^time_step must be finite and >= 0 \(0 means"):
        checks.check_time_step(-1e-3)
    with pytest.raises(ValueError, match="^level must be a finite number >= 0; got -0.1"):
        checks.check_non_negative(-0.1, "level")
    with pytest.raises(ValueError, match="^step must be a finite number > 0 and < 1; got 1"):
        checks.check_number(1, "step", above=0, below=1)
    with pytest.raises(ValueError, match="^horizon must be an integer >= 2; got 1"):
        checks.check_int(1, "horizon", 2)
    with pytest.raises(ValueError, match="^publish_period must be positive; got 0"):
        checks.check_positive(0, "publish_period", "positive")
    for value in (0, True, 1.0):
        with pytest.raises(ValueError, match="^max_iterations must be a positive integer"):
            checks.check_int(value, "max_iterations", 1)
    with pytest.raises(ValueError, match="^seed must be a non-negative integer; got -1"):
        checks.check_seed(-1)


def test_a_signal_has_its_rows_and_length():
    x = np.zeros((4, 10))
    assert checks.check_signal(x, "x", 4) is x  # a float array is not copied
    assert checks.check_signal(x, "x_ref").shape == (4, 10)  # any number of rows
    assert checks.check_signal(0.5, "u", 1, single=True).shape == (1,)
    with pytest.raises(ValueError, match=r"^x must have shape \(4,\) or \(4, TT\); got shape"):
        checks.check_signal(np.zeros((3, 10)), "x", 4, single=True)
    with pytest.raises(ValueError, match=r"^u must have shape \(1, 10\); got shape \(1, 9\)"):
        checks.check_signal(np.zeros((1, 9)), "u", 1, length=10)
    with pytest.raises(ValueError, match="^x must have at least one time step"):
        checks.check_signal(np.zeros((4, 0)), "x", 4)
    with pytest.raises(ValueError, match="^x_des must have at least 2 time steps"):
        checks.check_signal(np.zeros((4, 1)), "x_des", 4, min_length=2)
    with pytest.raises(ValueError, match=r"^x must be a real array of shape \(4, TT\)"):
        checks.check_signal("abc", "x", 4)
    with pytest.raises(ValueError, match="^x must be finite; it contains NaN or inf"):
        checks.check_signal(np.full((4, 2), np.nan), "x", 4)
    assert np.isnan(checks.check_signal(np.full((4, 2), np.nan), "x", 4, finite=False)).all()
    copied = checks.check_signal(x, "x", 4, copy=True)
    copied[0, 0] = 5.0
    assert x[0, 0] == 0.0


def test_a_weight_is_symmetric_and_semidefinite_or_definite():
    Q = np.diag([1.0, 2.0, 3.0, 0.0])
    Q[0, 1] = 1e-14  # symmetric to round-off: symmetrized
    checked = checks.check_weight(Q, "Q", 4)
    assert np.array_equal(checked, checked.T) and checked is not Q
    assert checks.check_weight(0.5, "R", 1, definite=True).shape == (1, 1)
    with pytest.raises(ValueError, match="^R must be symmetric positive definite; its smallest"):
        checks.check_weight(0.0, "R", 1, definite=True)
    with pytest.raises(ValueError, match="^Q must be symmetric positive semidefinite; its"):
        checks.check_weight(np.diag([1.0, -1.0, 1.0, 1.0]), "Q", 4)
    with pytest.raises(ValueError, match=r"^Q must be symmetric; got \[\["):
        checks.check_weight(np.triu(np.ones((4, 4))), "Q", 4)
    with pytest.raises(ValueError, match=r"^QT must be a 4x4 matrix; got shape \(3, 3\)"):
        checks.check_weight(np.eye(3), "QT", 4)


def test_a_weight_stack_has_one_matrix_per_step():
    stack = checks.check_weight(np.eye(4), "Q", 4, length=5)
    assert stack.shape == (5, 4, 4) and stack.flags.c_contiguous
    steps = np.stack([np.eye(1) * (k + 1) for k in range(5)])
    assert np.array_equal(checks.check_weight(steps, "R", 1, definite=True, length=5), steps)
    with pytest.raises(ValueError, match=r"^R must be symmetric positive definite; its smallest"):
        checks.check_weight(steps * 0.0, "R", 1, definite=True, length=5)
    with pytest.raises(ValueError, match=r"^Q must be a 4x4 matrix or a \(5, 4, 4\) stack; got"):
        checks.check_weight(np.eye(4)[None].repeat(3, axis=0), "Q", 4, length=5)
    with pytest.raises(ValueError, match=r"^Q must be symmetric; got \[\["):
        checks.check_weight(np.triu(np.ones((4, 4))), "Q", 4, length=5)


def test_bounds_are_ordered_pairs():
    assert checks.check_input_bounds(None) is None
    assert checks.check_input_bounds((-math.inf, 5)) == (-math.inf, 5.0)
    with pytest.raises(ValueError, match=r"^u_bounds must satisfy lower < upper elementwise"):
        checks.check_input_bounds((5.0, -5.0))
    with pytest.raises(ValueError, match=r"^u_bounds must be None or a pair \(lower, upper\)"):
        checks.check_input_bounds((1.0,))
    lower, upper = checks.check_bounds_pair((-1.0, [1.0, 2.0, 3.0, 4.0]), "x_bounds", 4)
    assert lower.shape == upper.shape == (4,) and lower[3] == -1.0
    with pytest.raises(ValueError, match="^x_bounds must satisfy lower < upper elementwise"):
        checks.check_bounds_pair((np.zeros(4), np.zeros(4)), "x_bounds", 4)
    with pytest.raises(ValueError, match=r"^x_bounds must be None or a pair \(lower, upper\)"):
        checks.check_bounds_pair((np.zeros(3), np.ones(3)), "x_bounds", 4)


def test_a_control_period_is_a_whole_number_of_samples():
    assert checks.check_control_period(None, 1e-3) == 1
    assert checks.check_control_period(0.01, 1e-3) == 10
    for period in (0.0105, 5e-4, -1e-3, math.nan, "x"):
        with pytest.raises(ValueError, match="^control_period must be a positive whole multiple"):
            checks.check_control_period(period, 1e-3)
