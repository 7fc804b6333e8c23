"""Tests of the stored trajectories: npz round trip without pickle, cache reuse and
recomputation, the settings that key them, and their use as tracking references."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from flexarm_drake import __version__
from flexarm_drake.control.tracking_problem import as_tracking_reference
from flexarm_drake.model import references
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study import trajectories
from flexarm_drake.study.settings import Task1Settings, Task2Settings, TrajectorySettings

PARAMS = ArmParameters()
# A 4 s Task 1 transition: a cheap problem for the tests of a damaged or missing cache.
SHORT_TASK1 = {"knot_times_s": [0.0, 1.0, 3.0, 4.0]}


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
    stored = trajectories.load_or_compute(
        "task1", tmp_path, params=PARAMS, settings=SHORT_TASK1, log=messages.append
    )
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
    # The trajectory's settings are the fields of TrajectorySettings with the task's
    # defaults; the figure-only keys and track_unconverged are left out.
    problem = [field.name for field in dataclasses.fields(TrajectorySettings)]
    for settings in (Task1Settings(), Task2Settings()):
        chosen = trajectories.problem_settings(settings.TABLE, PARAMS)
        assert {key: chosen[key] for key in problem} == settings.problem()
        assert settings.problem() == {key: settings.as_dict()[key] for key in problem}
        assert "armijo_plot_iterations" not in chosen and "track_unconverged" not in chosen
    assert Task1Settings().state_weights == (12.0, 12.0, 12.0, 12.0)
    assert Task2Settings().state_weights == (16.0, 16.0, 6.0, 6.0)
    assert Task1Settings().theta1_knots_deg == references.TASK1_THETA1_DEG
    assert Task2Settings().knot_times_s == references.TASK2_KNOT_TIMES
    assert json.loads(json.dumps(Task2Settings().as_dict())) == Task2Settings().as_dict()


# The settings JSON of the default Task 2 trajectory, as archives store it (sorted keys);
# written by the code before the settings schema: the same bytes keep those archives
# valid. A change of a default or of a value's type (50 -> 50.0) shows here.
TASK2_SETTINGS_JSON = (
    '{"armijo_beta": 0.7, "armijo_c": 0.0001, "armijo_cost_noise_relative": 1e-13, '
    '"armijo_initial_step": 1.0, "armijo_max_trials": 20, "code_version": "VERSION", '
    '"curve_types": "exponential", "dt_s": 0.001, "exponential_shape": 1.3626, '
    '"fixed_step": 0.0, "format_version": 2, "hessian": "exact", "input_weight": 0.001, '
    '"knot_times_s": [0.0, 5.0, 9.0, 13.0, 17.0, 21.0, 26.0], '
    '"line_search_curve_samples": 41, "max_iterations": 50, "method": "euler", '
    '"params": {"I1": 2.0, "I2": 2.0, "f1": 0.1, "f2": 0.1, "g": 9.81, "l1": 2.0, '
    '"l2": 2.0, "m1": 1.5, "m2": 1.5, "r1": 1.0, "r2": 1.0}, "sigmoid_steepness": 12.0, '
    '"state_weights": [16.0, 16.0, 6.0, 6.0], '
    '"theta1_knots_deg": [60.0, 60.0, -30.0, 45.0, 90.0, 60.0, 60.0], "tolerance": 1e-06, '
    '"zero_desired_velocities": false}'
).replace("VERSION", __version__)


@pytest.mark.parametrize(
    "settings",
    [None, {}, Task2Settings(), Task2Settings().as_dict(), {"max_iterations": 50}],
    ids=["none", "empty", "instance", "table", "override"],
)
def test_settings_json_is_unchanged_by_any_route(settings):
    chosen = trajectories.problem_settings("task2", PARAMS, settings)
    assert json.dumps(chosen, sort_keys=True) == TASK2_SETTINGS_JSON


def test_integer_values_of_float_settings_key_like_floats():
    # TOML and Python may give 1 for 1.0: the checked value is the float, as archived.
    chosen = trajectories.problem_settings("task1", PARAMS, {"armijo_initial_step": 1})
    assert chosen == trajectories.problem_settings("task1", PARAMS)
    assert isinstance(chosen["armijo_initial_step"], float)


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


@pytest.fixture(scope="module")
def task1_archive(tmp_path_factory):
    """The bytes of a good stored Task 1 trajectory."""
    directory = tmp_path_factory.mktemp("task1")
    stored = trajectories.load_or_compute("task1", directory, params=PARAMS, settings=SHORT_TASK1)
    assert stored.converged
    return stored.path.read_bytes()


def _rewrite(raw: bytes, change, *, fix_checksum: bool) -> bytes:
    """The archive with ``change(arrays)`` applied, its checksum recomputed or kept."""
    import io

    with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    change(arrays)
    if fix_checksum:
        arrays["checksum"] = np.array(trajectories.arrays_checksum(arrays))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _other_version(arrays):
    settings = json.loads(str(arrays["settings_json"]))
    settings["code_version"] = "0.0.1"
    arrays["settings_json"] = np.array(json.dumps(settings, sort_keys=True))


def _set(key, value):
    def change(arrays):
        arrays[key] = value(arrays[key])

    return change


DAMAGES = {
    "truncated": (lambda raw: raw[: len(raw) // 2], "not a readable .npz"),
    "random bytes": (
        lambda raw: np.random.default_rng(1).bytes(len(raw)),
        "not a readable .npz",
    ),
    "empty": (lambda raw: b"", "not a readable .npz"),
    "wrong shapes": (
        lambda raw: _rewrite(raw, _set("K", lambda K: K[:, :, :3]), fix_checksum=True),
        "its K has shape",
    ),
    "NaN": (
        lambda raw: _rewrite(
            raw,
            _set("u", lambda u: np.where(np.arange(u.size) == 7, np.nan, u)),
            fix_checksum=True,
        ),
        "its u is not all finite",
    ),
    "changed numbers": (
        lambda raw: _rewrite(raw, _set("u", lambda u: u * 1.01), fix_checksum=False),
        "checksum does not match",
    ),
    "other code version": (
        lambda raw: _rewrite(raw, _other_version, fix_checksum=True),
        "code_version: '0.0.1'",
    ),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_cache_is_recomputed_saying_why(task1_archive, tmp_path, damage):
    make, reason = DAMAGES[damage]
    path = tmp_path / "trajectories" / "task1.npz"
    path.parent.mkdir()
    path.write_bytes(make(task1_archive))
    messages = []
    stored = trajectories.load_or_compute(
        "task1", tmp_path, params=PARAMS, settings=SHORT_TASK1, log=messages.append
    )
    assert not stored.reused and stored.converged
    assert messages[0].startswith("recomputing task1 because") and reason in messages[0]
    assert trajectories.load_trajectory(path).reused  # healed: the next call reuses it


def test_links_and_devices_are_not_followed(task1_archive, tmp_path):
    outside = tmp_path / "outside.npz"
    outside.write_bytes(task1_archive)
    out = tmp_path / "out"
    (out / "trajectories").mkdir(parents=True)
    path = out / "trajectories" / "task1.npz"
    path.symlink_to(outside)
    messages = []
    stored = trajectories.load_or_compute(
        "task1", out, params=PARAMS, settings=SHORT_TASK1, log=messages.append
    )
    assert not stored.reused and "cannot be opened" in messages[0]
    assert outside.read_bytes() == task1_archive and not path.is_symlink()
    path.unlink()
    os.mkfifo(path)  # reading it would block forever
    stored = trajectories.load_or_compute(
        "task1", out, params=PARAMS, settings=SHORT_TASK1, log=messages.append
    )
    assert not stored.reused and any("not a regular file" in line for line in messages)
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / "trajectories").symlink_to(out / "trajectories")
    with pytest.raises(ValueError, match="does not write through it"):
        trajectories.load_or_compute("task1", linked, params=PARAMS, settings=SHORT_TASK1)


def test_an_unconverged_solve_does_not_replace_a_converged_trajectory(task1_archive, tmp_path):
    path = tmp_path / "trajectories" / "task1.npz"
    path.parent.mkdir()
    path.write_bytes(task1_archive)
    stored = trajectories.load_or_compute(
        "task1", tmp_path, params=PARAMS, settings={**SHORT_TASK1, "max_iterations": 1}
    )
    assert not stored.converged and stored.path is None
    assert path.read_bytes() == task1_archive
