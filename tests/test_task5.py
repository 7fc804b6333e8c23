"""Task 5 writes both Meshcat animations (LQR and saturated MPC) with their previews."""

import json
import math

import numpy as np
import pytest
from PIL import Image

from flexarm_drake.diagrams.animation import expected_frame_count
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.config import load_config, task_settings
from flexarm_drake.study.tasks import run_task, task5

QUICK = task_settings(load_config(quick=True), "task5")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The quick Task 5, with the MPC run's arguments and log kept for inspection."""
    from flexarm_drake.diagrams import mpc_tracking

    out = tmp_path_factory.mktemp("task5")
    mpc_runs = []
    simulate = mpc_tracking.run

    def kept(reference, **arguments):
        log = simulate(reference, **arguments)
        mpc_runs.append((arguments, log))
        return log

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(mpc_tracking, "run", kept)
        result = run_task("task5", out, quick=True)
    return result, out, mpc_runs


def test_quick_run_writes_both_animations_and_previews(quick_run):
    result, out, _ = quick_run
    assert result.ok, result.status
    for name in ("lqr_tracking", "mpc_tracking"):
        for suffix in (".html", ".gif", "_frames.png"):
            path = out / "task5" / f"{name}{suffix}"
            assert path.is_file() and path.stat().st_size > 10_000, path
            assert path in result.files
    summary = json.loads((out / "task5" / "summary.json").read_text())
    duration = QUICK.duration_s
    fps = QUICK.fps
    for entry in summary["animations"].values():
        assert entry["frames"] == expected_frame_count(duration - 1e-3, fps)
        assert entry["fps"] == fps


def test_html_holds_every_frame_and_gif_every_preview_frame(quick_run):
    """Read back from the files: the HTML's animation has a key per frame at fps over the
    whole run, and the GIF one image per preview frame, each shown 1 / preview_fps s."""
    from test_animation import recorded_tracks

    _, out, _ = quick_run
    summary = json.loads((out / "task5" / "summary.json").read_text())
    settings = summary["settings"]
    duration = settings["duration_s"] - 1e-3  # the last sample is at T - dt
    for name, entry in summary["animations"].items():
        tracks = recorded_tracks((out / "task5" / entry["html"]).read_text())
        assert len(tracks) == 4  # two links of the arm, two of the ghost
        for track in tracks.values():
            frames, _ = track["position"]
            assert track["fps"] == settings["fps"]
            np.testing.assert_array_equal(
                frames, np.arange(expected_frame_count(duration, settings["fps"]))
            )
        step = settings["preview_speedup"] / settings["preview_fps"]
        expected_gif_frames = math.floor(duration / step + 1e-9) + 1
        assert entry["gif_frames"] == expected_gif_frames
        with Image.open(out / "task5" / entry["gif"]) as gif:
            assert gif.n_frames == expected_gif_frames, name
            for index in range(gif.n_frames):
                gif.seek(index)
                assert gif.info["duration"] == 1000.0 / settings["preview_fps"]


def test_mpc_run_has_the_configured_bounds(quick_run):
    """The MPC run got the [mpc] design (Task 4's) and its torque stays inside its
    bounds, reaching them in the transient of the 0.4 disturbance."""
    _, _, mpc_runs = quick_run
    ((arguments, log),) = mpc_runs
    bounds = QUICK.mpc.u_bounds_nm
    assert tuple(arguments["u_bounds"]) == bounds
    assert arguments["horizon"] == QUICK.mpc.horizon_steps
    assert arguments["move_blocks"] == QUICK.mpc.move_blocks
    assert arguments["R"][0, 0] == QUICK.mpc.R
    assert np.all(log.u >= bounds[0] - 1e-9) and np.all(log.u <= bounds[1] + 1e-9)
    assert np.isclose(log.u.min(), bounds[0]) or np.isclose(log.u.max(), bounds[1])


def test_shipped_mpc_design_is_task4s():
    for config in (load_config(), load_config(quick=True)):
        assert task_settings(config, "task5").mpc == task_settings(config, "task4").mpc


@pytest.mark.parametrize("preview_fps", [15.0, 30.0])
def test_gif_frame_rate_must_be_whole_centiseconds(tmp_path, preview_fps):
    with pytest.raises(ValueError, match="task5.preview_fps must be 100 / n"):
        task5.run(tmp_path, params=ArmParameters(), settings={"preview_fps": preview_fps})
    config = tmp_path / "study.toml"
    config.write_text(f"[task5]\npreview_fps = {preview_fps}\n")
    with pytest.raises(ValueError, match="task5.preview_fps must be 100 / n"):
        load_config(config)


def test_unknown_setting_is_rejected(tmp_path):
    with pytest.raises(ValueError, match=r"unknown key task5\.fps_"):
        task5.run(tmp_path, params=ArmParameters(), settings={"fps_": 3})


def test_bad_frame_rate_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="fps"):
        task5.run(tmp_path, params=ArmParameters(), settings={"fps": 0.0})
