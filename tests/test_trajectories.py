"""Tests of the stored trajectories: npz round trip without pickle, cache reuse and
recomputation, the settings that key them, and their use as tracking references."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexarm_drake import trajectories
from flexarm_drake.params import ArmParameters
from flexarm_drake.tasks import task1, task2
from flexarm_drake.tracking import as_tracking_reference

PARAMS = ArmParameters()


@pytest.fixture(scope="module")
def stored_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("outputs")
    messages = []
    first = trajectories.load_or_compute("task2", directory, params=PARAMS, log=messages.append)
    return directory, first, messages


def test_first_call_solves_and_saves(stored_dir):
    directory, first, messages = stored_dir
    assert not first.reused
    assert messages and messages[0].startswith("recomputing task2 because")
    assert first.path == directory / "trajectories" / "task2.npz"
    assert first.path.exists()
    assert first.converged and first.iterations <= 6
    assert first.x.shape == (4, 26000) and first.u.shape == (1, 26000)
    assert first.t.shape == (26000,) and first.K.shape == (26000, 1, 4)
    assert first.x_des.shape == (4, 26000) and first.u_des.shape == (1, 26000)
    assert first.method == "euler" and first.params == PARAMS and first.dt == 1e-3


def test_second_call_reuses_and_round_trips_exactly(stored_dir):
    directory, first, _ = stored_dir
    messages = []
    again = trajectories.load_or_compute("task2", directory, params=PARAMS, log=messages.append)
    assert again.reused
    assert messages[0].startswith("reusing")
    for name in ("x", "u", "t", "x_des", "u_des", "K", "costs", "grad_norms", "step_sizes"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    assert again.settings == first.settings
    assert again.status == first.status and again.hessians == first.hessians
    # Plain arrays only: the archive opens without pickle, settings are JSON.
    with np.load(again.path, allow_pickle=False) as archive:
        assert all(archive[key].dtype != object for key in archive.files)
        settings = json.loads(str(archive["settings_json"]))
    assert settings["state_weights"] == [16.0, 16.0, 6.0, 6.0]
    assert settings["params"] == PARAMS.as_dict()


def test_settings_cover_what_determines_the_result(stored_dir):
    _, first, _ = stored_dir
    for key in (
        "theta1_knots_deg", "knot_times_s", "curve_types", "zero_desired_velocities",
        "state_weights", "input_weight", "dt_s", "method", "hessian", "max_iterations",
        "tolerance", "armijo_c", "armijo_beta", "armijo_max_trials", "params",
        "exponential_shape",
    ):  # fmt: skip
        assert key in first.settings
    assert first.settings["input_weight"] == 1e-3
    assert first.settings["armijo_c"] == 1e-4 and first.settings["armijo_beta"] == 0.7
    # Figure-only settings do not key the trajectory.
    assert "armijo_plot_iterations" not in first.settings
    same = trajectories.problem_settings("task2", PARAMS, {"armijo_plot_iterations": [0]})
    assert same == first.settings


def test_changed_settings_or_parameters_recompute(stored_dir, tmp_path):
    directory, first, _ = stored_dir
    path = directory / "trajectories" / "task2.npz"
    copy = tmp_path / "trajectories" / "task2.npz"
    copy.parent.mkdir()
    copy.write_bytes(path.read_bytes())
    messages = []
    changed = trajectories.load_or_compute(
        "task2", tmp_path, params=PARAMS, settings={"tolerance": 1e-8}, log=messages.append
    )
    assert not changed.reused
    assert "tolerance" in messages[0] and messages[0].startswith("recomputing")
    assert changed.settings["tolerance"] == 1e-8 and changed.grad_norm < 1e-8
    # ... and the stored file now holds the new settings, so the default recomputes.
    messages.clear()
    heavier = PARAMS.replace(m2=1.6)
    other = trajectories.load_or_compute("task2", tmp_path, params=heavier, log=messages.append)
    assert not other.reused and "params" in messages[0]
    assert other.params == heavier
    assert not np.array_equal(other.u, first.u)


def test_unreadable_file_is_recomputed(tmp_path):
    path = tmp_path / "trajectories" / "task1.npz"
    path.parent.mkdir()
    path.write_bytes(b"not an archive")
    messages = []
    stored = trajectories.load_or_compute("task1", tmp_path, params=PARAMS, log=messages.append)
    assert not stored.reused and "could not be read" in messages[0]
    assert stored.converged and stored.iterations <= 10
    assert trajectories.load_trajectory(path).reused


def test_bad_requests_raise(tmp_path):
    with pytest.raises(ValueError, match="name"):
        trajectories.load_or_compute("task3", tmp_path, params=PARAMS)
    with pytest.raises(ValueError, match="horizon"):
        trajectories.load_or_compute("task2", tmp_path, params=PARAMS, settings={"horizon": 3})
    with pytest.raises(ValueError, match="params"):
        trajectories.load_or_compute("task2", tmp_path, params=None)
    with pytest.raises(ValueError, match="input_weight"):
        trajectories.load_or_compute(
            "task1", tmp_path, params=PARAMS, settings={"input_weight": 0}
        )
    with pytest.raises(ValueError, match="hessian"):
        trajectories.load_or_compute("task1", tmp_path, params=PARAMS, settings={"hessian": "no"})
    assert not (tmp_path / "trajectories" / "task1.npz").exists()


def test_task_defaults_hold_the_problem_settings():
    for module, name in ((task1, "task1"), (task2, "task2")):
        for key, value in trajectories.PROBLEM_DEFAULTS[name].items():
            assert module.DEFAULT_SETTINGS[key] == value
    assert task1.DEFAULT_SETTINGS["state_weights"] == [12.0, 12.0, 12.0, 12.0]
    assert task2.DEFAULT_SETTINGS["state_weights"] == [16.0, 16.0, 6.0, 6.0]
    assert json.loads(json.dumps(task2.DEFAULT_SETTINGS)) == task2.DEFAULT_SETTINGS


def test_stored_trajectory_is_a_tracking_reference(stored_dir):
    _, first, _ = stored_dir
    reference = as_tracking_reference(first)
    np.testing.assert_array_equal(reference.x_ref, first.x)
    np.testing.assert_array_equal(reference.u_ref, first.u)
    assert reference.dt == pytest.approx(1e-3) and reference.method == "euler"
    assert reference.params == PARAMS


def test_fixed_step_setting_solves_with_that_step(tmp_path):
    stored = trajectories.load_or_compute(
        "task2", tmp_path, params=ArmParameters(), settings={"fixed_step": 1.0}
    )
    assert stored.settings["fixed_step"] == 1.0
    assert stored.converged, stored.status
    assert np.all(stored.step_sizes == 1.0)
