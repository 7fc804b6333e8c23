"""Tracking data: references and their checks, the exact equilibrium-transition
reference, the metrics, and the shared figures and tables of flexarm_drake.study.plotting."""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest

from flexarm_drake.control.tracking_problem import (
    TrackingLog,
    TrackingReference,
    as_tracking_reference,
    equilibrium_transition_reference,
    tracking_metrics,
)
from flexarm_drake.io import save_npz_atomic
from flexarm_drake.model.dynamics import discrete_dynamics
from flexarm_drake.model.equilibria import equilibrium
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.plotting import (
    envelope,
    error_norm,
    metrics_markdown,
    metrics_rows,
    plot_tracking,
    plot_tracking_errors,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def reference():
    return equilibrium_transition_reference(duration=3.0, rest_before=0.5, rest_after=0.5)


def _log(reference, offset=0.0, noise=0.0) -> TrackingLog:
    steps = reference.num_steps
    decay = np.exp(-np.arange(steps) * reference.dt)
    x = reference.x_ref + offset * np.array([1.0, -1.0, 0.5, 0.0])[:, None] * decay
    u = reference.u_ref + offset * decay
    x_meas = x + noise * np.random.default_rng(0).standard_normal(x.shape)
    return TrackingLog(
        t=reference.t.copy(),
        x=x,
        x_meas=x_meas,
        u=u,
        x_ref=reference.x_ref.copy(),
        u_ref=reference.u_ref.copy(),
        metrics=tracking_metrics(x, u, reference.x_ref, reference.u_ref),
        x0=x[:, 0].copy(),
        wall_time_s=0.25,
    )


def test_equilibrium_transition_is_an_exact_discrete_trajectory(reference):
    x, u = reference.x_ref, reference.u_ref
    p = reference.params
    for k in range(0, reference.num_steps - 1, 97):
        step = discrete_dynamics(x[:, k], u[:, k], p, reference.dt)
        assert np.allclose(step, x[:, k + 1], rtol=0.0, atol=1e-13)
    x_start, u_start = equilibrium(math.radians(-60.0), p)
    assert np.array_equal(x[:, 0], x_start)
    assert u[0, 0] == pytest.approx(u_start[0], abs=1e-12)
    x_end, u_end = equilibrium(math.radians(60.0), p)
    assert u[0, -1] == pytest.approx(u_end[0], abs=1e-12)
    assert reference.num_steps == 3000
    assert np.array_equal(reference.t, np.arange(3000) * 1e-3)
    assert reference.duration == pytest.approx(2.999)


def test_reference_arrays_are_read_only(reference):
    with pytest.raises(ValueError):
        reference.x_ref[0, 0] = 1.0


def test_from_arrays_checks_the_time_grid(reference):
    x, u, t = reference.x_ref, reference.u_ref, reference.t
    assert TrackingReference.from_arrays(x, u[0], t[None, :]).dt == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="t must have shape"):
        TrackingReference.from_arrays(x, u, t[:-1])
    with pytest.raises(ValueError, match="uniformly spaced"):
        TrackingReference.from_arrays(x, u, t + 0.5)
    uneven = t.copy()
    uneven[10] += 3e-4
    with pytest.raises(ValueError, match="uniformly spaced"):
        TrackingReference.from_arrays(x, u, uneven)
    with pytest.raises(ValueError, match="same number of time steps"):
        TrackingReference.from_arrays(x, u[:, :-1], t)
    with pytest.raises(ValueError, match="params"):
        TrackingReference.from_arrays(x, u, t, params={"m1": 1.0})
    with pytest.raises(ValueError, match="method"):
        TrackingReference.from_arrays(x, u, t, method="midpoint")


def test_npz_round_trip_and_as_tracking_reference(reference, tmp_path):
    path = save_npz_atomic(
        tmp_path / "ref.npz", x=reference.x_ref, u=reference.u_ref, t=reference.t
    )
    loaded = TrackingReference.from_npz(path)
    assert np.array_equal(loaded.x_ref, reference.x_ref)
    with np.load(path) as archive:
        assert np.array_equal(as_tracking_reference(archive).u_ref, reference.u_ref)
    mapping = {"x": reference.x_ref, "u": reference.u_ref, "t": reference.t}
    assert np.array_equal(as_tracking_reference(mapping).t, reference.t)
    params = ArmParameters.from_set(1)
    stored = types.SimpleNamespace(
        x=reference.x_ref, u=reference.u_ref, t=reference.t, params=params, method="rk4"
    )
    converted = as_tracking_reference(stored)
    assert converted.params == params and converted.method == "rk4"
    assert as_tracking_reference(reference) is reference
    save_npz_atomic(tmp_path / "bad.npz", x=reference.x_ref, t=reference.t)
    with pytest.raises(ValueError, match="missing"):
        TrackingReference.from_npz(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="keys x, u and t"):
        as_tracking_reference({"x": reference.x_ref})
    with pytest.raises(ValueError, match="reference must be"):
        as_tracking_reference(42)


def test_metrics_by_hand():
    x_ref = np.zeros((4, 4))
    u_ref = np.zeros((1, 4))
    x = np.array([[0.0, 3.0, -4.0, 1.0], [0.0, 4.0, 0.0, 0.0], [0, 0, 0, 0], [0, 0, 0, 0]])
    u = np.array([[1.0, -1.0, 1.0, -3.0]])
    m = tracking_metrics(x, u, x_ref, u_ref)
    assert np.array_equal(m.state_max_error, [4.0, 4.0, 0.0, 0.0])
    assert m.state_rms_error[0] == pytest.approx(math.sqrt(26.0 / 4.0))
    assert np.array_equal(m.state_final_error, [1.0, 0.0, 0.0, 0.0])
    assert m.input_rms_error == pytest.approx(math.sqrt(12.0 / 4.0))
    assert m.input_max_abs == 3.0
    assert (m.initial_error_norm, m.final_error_norm, m.max_error_norm) == (0.0, 1.0, 5.0)
    as_dict = m.as_dict()
    assert as_dict["state_max_error"]["theta1"] == 4.0
    json.dumps(as_dict)
    with pytest.raises(ValueError, match="shapes"):
        tracking_metrics(x[:, :3], u, x_ref, u_ref)


def test_plot_tracking_writes_a_png(reference, tmp_path):
    log = _log(reference, offset=0.1, noise=1e-3)
    path = plot_tracking(log, tmp_path / "fig" / "run.png", title="test", u_bounds=(-50, 50))
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    path = plot_tracking(log, tmp_path / "run_inf.png", title="t", u_bounds=(-math.inf, 50.0))
    assert path.stat().st_size > 10_000
    with pytest.raises(ValueError, match="TrackingLog"):
        plot_tracking({"x": 1}, tmp_path / "x.png", title="t")


def test_plot_tracking_errors_handles_exact_runs(reference, tmp_path):
    exact = _log(reference)
    assert np.array_equal(error_norm(exact), np.zeros(reference.num_steps))
    logs = {"exact": exact, "perturbed": _log(reference, offset=0.2)}
    path = plot_tracking_errors(logs, tmp_path / "errors.png", title="errors")
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    with pytest.raises(ValueError, match="non-empty mapping"):
        plot_tracking_errors({}, tmp_path / "e.png", title="t")
    with pytest.raises(ValueError, match="TrackingLog"):
        plot_tracking_errors({"a": 1}, tmp_path / "e.png", title="t")


def test_metrics_rows_and_markdown(reference):
    logs = {"exact": _log(reference), "perturbed": _log(reference, offset=0.2)}
    rows = metrics_rows(logs)
    assert [row["scenario"] for row in rows] == ["exact", "perturbed"]
    perturbed = logs["perturbed"].metrics
    assert rows[1]["max_error_theta1_deg"] == pytest.approx(math.degrees(0.2))
    assert rows[1]["final_error_norm"] == perturbed.final_error_norm
    assert rows[0]["max_error_norm"] == 0.0
    json.dumps(rows)
    rows[1]["solve_time_ms"] = 3.25  # extra columns (the MPC's) are kept
    text = metrics_markdown(rows)
    lines = text.strip().splitlines()
    assert len(lines) == 4
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    assert header[0] == "scenario" and header[-1] == "solve_time_ms"
    assert lines[1].count("---") == len(header)
    assert lines[2].startswith("| exact |") and lines[2].endswith("|  |")
    assert "3.25" in lines[3]
    with pytest.raises(ValueError, match="rows"):
        metrics_markdown([])


def test_envelope_keeps_what_a_plot_of_the_whole_signal_shows():
    rng = np.random.default_rng(1)
    t = np.arange(26_000) * 1e-3
    y = np.cumsum(rng.normal(size=t.size))
    y[5000:5003] = np.nan
    y[12_345] = 1e3  # a one-sample spike
    t_kept, y_kept = envelope(t, y, buckets=500)
    assert t_kept.size <= 4 * 500 and np.all(np.diff(t_kept) > 0)
    assert t_kept[0] == t[0] and t_kept[-1] == t[-1]
    assert np.nanmax(y_kept) == 1e3 and np.nanmin(y_kept) == np.nanmin(y)
    # Every bucket's extremes are kept, at their own times.
    size = 52  # ceil(26000 / 500)
    for start in range(0, t.size, size):
        chunk = y[start : start + size]
        for value in (np.nanmin(chunk), np.nanmax(chunk)):
            time = t[start + int(np.flatnonzero(chunk == value)[0])]
            assert time in t_kept and y_kept[np.searchsorted(t_kept, time)] == value
    short_t, short_y = envelope(t[:2000], y[:2000], buckets=500)
    assert np.array_equal(short_t, t[:2000])
    assert np.array_equal(short_y, y[:2000], equal_nan=True)
