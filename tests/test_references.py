"""Tests of the reference curves: shapes, knots, derivatives, the study's references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm_drake.model import references
from flexarm_drake.model.equilibria import equilibrium
from flexarm_drake.model.params import ArmParameters


@pytest.mark.parametrize("kind", references.CURVE_TYPES)
def test_segment_shapes_rise_from_zero_to_one_and_derivatives_match(kind):
    s = np.linspace(0.0, 1.0, 2001)
    phi, d1, d2 = references.segment_shape(s, kind)
    assert phi[0] == pytest.approx(0.0, abs=1e-15)
    assert phi[-1] == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.diff(phi) >= 0.0)
    h = s[1] - s[0]
    np.testing.assert_allclose(np.gradient(phi, h)[1:-1], d1[1:-1], atol=5e-5 * max(1, d1.max()))
    np.testing.assert_allclose(
        np.gradient(d1, h)[2:-2], d2[2:-2], atol=2e-4 * max(1, np.abs(d2).max())
    )
    # Zero (or, for the sigmoid, tiny) end slopes: holds join smoothly.
    assert abs(d1[0]) < 0.03 and abs(d1[-1]) < 0.03


def test_exponential_shape_is_the_documented_formula():
    alpha = references.EXPONENTIAL_SHAPE
    s = np.array([0.1, 0.3, 0.5, 0.8])
    expected = 1.0 / (1.0 + np.exp(alpha * (1.0 - 2.0 * s) / (s * (1.0 - s))))
    np.testing.assert_allclose(references.segment_shape(s, "exponential")[0], expected, rtol=1e-14)


def normalized_curvature_variance(alpha: float, samples: int = 20001) -> float:
    """Var(kappa) / mean(kappa)^2 of the unit exponential spline, kappa(s) = |phi''(s)| /
    (1 + phi'(s)^2)^(3/2) on a uniform grid of [0, 1]: the report's tuning criterion."""
    s = np.linspace(0.0, 1.0, samples)
    _, d1, d2 = references.segment_shape(s, "exponential", alpha)
    kappa = np.abs(d2) / (1.0 + d1**2) ** 1.5
    return float(np.var(kappa) / np.mean(kappa) ** 2)


def test_exponential_shape_parameter_minimizes_normalized_curvature_variance():
    from scipy.optimize import minimize_scalar

    tuned = minimize_scalar(
        normalized_curvature_variance,
        bounds=(0.05, 10.0),
        method="bounded",
        options={"xatol": 1e-6},
    ).x
    assert tuned == pytest.approx(references.EXPONENTIAL_SHAPE, abs=1e-3)
    best = normalized_curvature_variance(references.EXPONENTIAL_SHAPE)
    for other in (0.8 * tuned, 1.2 * tuned):
        assert normalized_curvature_variance(other) > best


def test_generate_curves_shapes_knots_and_per_segment_types():
    knots = np.array([[0.0, 1.0, -2.0, -2.0], [3.0, 3.0, 0.0, 1.0]])
    times = [0.0, 0.5, 1.2, 2.0]
    x, u, t = references.generate_curves(
        knots, times, ["cubic", "sigmoid", "exponential"], dt=1e-3, u_knots=knots[:1]
    )
    assert x.shape == (2, 2000) and u.shape == (1, 2000) and t.shape == (2000,)
    np.testing.assert_allclose(t, np.arange(2000) * 1e-3)
    for k, time in enumerate(times[:-1]):
        np.testing.assert_allclose(x[:, round(time / 1e-3)], knots[:, k], atol=1e-12)
    np.testing.assert_allclose(x[:, -1], knots[:, -1], atol=1e-5)  # approached at t_last - dt
    np.testing.assert_array_equal(u[0], x[0])
    single, none, _ = references.generate_curves([1.0, 2.0], [0.0, 0.01], "cubic")
    assert single.shape == (1, 10) and none is None


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        (([0.0, 1.0], [0.0, 1.0], "spline"), "curve type"),
        (([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], ["cubic"]), "curve_types"),
        (([0.0, 1.0], [0.5, 1.0], "cubic"), "t_knots"),
        (([0.0, 1.0], [0.0, 0.0], "cubic"), "t_knots"),
        (([0.0, 1.0, 2.0], [0.0, 1.0], "cubic"), "x_knots"),
        (([0.0, np.nan], [0.0, 1.0], "cubic"), "x_knots"),
    ],
)
def test_generate_curves_rejects_bad_arguments(arguments, match):
    with pytest.raises(ValueError, match=match):
        references.generate_curves(*arguments)


@pytest.mark.parametrize("builder", [references.task1_reference, references.task2_reference])
def test_study_references_go_through_equilibria(builder):
    params = ArmParameters()
    reference = builder(params=params)
    knots = reference.settings["theta1_knots_deg"]
    times = reference.settings["t_knots"]
    assert reference.x.shape == (4, round(times[-1] / 1e-3))
    assert reference.u.shape == (1, reference.x.shape[1])
    for angle, time in zip(knots[:-1], times[:-1]):
        assert reference.x[0, round(time / 1e-3)] == pytest.approx(math.radians(angle), abs=1e-12)
    np.testing.assert_array_equal(reference.x[1], -reference.x[0])
    # The desired input is the equilibrium input of theta1(t), the ends are equilibria.
    for index in (0, 1234, reference.x.shape[1] - 1):
        _, u_eq = equilibrium(float(reference.x[0, index]), params)
        assert reference.u[0, index] == pytest.approx(u_eq[0], rel=1e-14)
    x_end, _ = equilibrium(math.radians(knots[-1]), params)
    np.testing.assert_allclose(reference.x[:, -1], x_end, atol=1e-12)
    # Velocities are the time derivatives of the angles (central differences, O(dt^2)).
    rate = np.gradient(reference.x[0], 1e-3)
    np.testing.assert_allclose(reference.x[2, 1:-1], rate[1:-1], atol=1e-4)
    np.testing.assert_array_equal(reference.x[3], -reference.x[2])
    assert np.max(np.abs(reference.x[2])) > 0.5


def test_zero_velocity_option_reproduces_the_seed():
    default = references.task2_reference()
    seed = references.task2_reference(velocities="zero")
    np.testing.assert_array_equal(seed.x[:2], default.x[:2])
    np.testing.assert_array_equal(seed.u, default.u)
    assert np.all(seed.x[2:] == 0.0)
    with pytest.raises(ValueError, match="velocities"):
        references.task2_reference(velocities="none")


def test_task_knots_are_the_issue_s():
    assert references.TASK1_KNOT_TIMES == (0.0, 5.0, 11.0, 16.0)
    assert references.TASK1_THETA1_DEG == (60.0, 60.0, -60.0, -60.0)
    assert references.TASK2_KNOT_TIMES == (0.0, 5.0, 9.0, 13.0, 17.0, 21.0, 26.0)
    assert references.TASK2_THETA1_DEG == (60.0, 60.0, -30.0, 45.0, 90.0, 60.0, 60.0)
