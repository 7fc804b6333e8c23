"""Task 5 writes both Meshcat animations (LQR and saturated MPC) with their previews."""

import json

import pytest

from diagrams.animation import expected_frame_count
from flexarm_drake.params import ArmParameters
from flexarm_drake.tasks import task5


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("task5")
    result = task5.run(out, params=ArmParameters(), quick=True)
    return result, out


def test_quick_run_writes_both_animations_and_previews(quick_run):
    result, out = quick_run
    assert result.ok, result.status
    for name in ("lqr_tracking", "mpc_tracking"):
        for suffix in (".html", ".gif", "_frames.png"):
            path = out / "task5" / f"{name}{suffix}"
            assert path.is_file() and path.stat().st_size > 10_000, path
            assert path in result.files
    summary = json.loads((out / "task5" / "summary.json").read_text())
    duration = task5.DEFAULT_SETTINGS["quick_duration_s"]
    fps = task5.DEFAULT_SETTINGS["fps"]
    for entry in summary["animations"].values():
        assert entry["frames"] == expected_frame_count(duration - 1e-3, fps)
        assert entry["fps"] == fps


def test_mpc_animation_uses_task4_bounds_by_default():
    from flexarm_drake.tasks import task4

    assert task5.DEFAULT_SETTINGS["mpc_u_bounds_nm"] == task4.DEFAULT_SETTINGS["u_bounds_nm"]


def test_unknown_setting_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown task5 setting"):
        task5.run(tmp_path, params=ArmParameters(), quick=True, settings={"fps_": 3})


def test_bad_frame_rate_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="fps"):
        task5.run(tmp_path, params=ArmParameters(), quick=True, settings={"fps": 0.0})
