"""Task 5: animations of the arm tracking the Task 2 trajectory, recorded in Meshcat.

TVLQR (the ``[tvlqr]`` design, ``task5/lqr_tracking.*``) and the bounded MPC (``[mpc]``,
``task5/mpc_tracking.*``) from the initial perturbation ``x0_perturbation_level``, each as
a self-contained Meshcat HTML page (the arm, a ghost of the reference, the tip paths) and
a matplotlib preview (`flexarm_drake.study.animation_preview`). When Meshcat cannot
start, the task writes the previews only and says so in its status.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from flexarm_drake.io import write_json_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.settings import Task5Settings
from flexarm_drake.study.tasks.common import (
    TaskResult,
    mpc_design,
    relative_path,
    study_task,
    tracked_part,
    tvlqr_design,
)

if TYPE_CHECKING:
    from flexarm_drake.control.tracking_problem import TrackingReference
    from flexarm_drake.study.trajectories import StoredTrajectory


@study_task("task5", Task5Settings, tracking=True)
def run(
    config: Task5Settings,
    task_dir: Path,
    params: ArmParameters,
    reporter: Progress,
    stored: StoredTrajectory,
    reference: TrackingReference,
) -> TaskResult:
    """Record both animations under ``out_dir/task5/`` and write ``summary.json``."""
    runs = _simulate_runs(tracked_part(reference, config.duration_s), config, reporter)
    files, notes, animations = _animate_runs(runs, task_dir, params, config, reporter)
    summary = {
        "settings": config.as_dict(),
        "trajectory": {
            "reused": stored.reused,
            "path": relative_path(stored.path, task_dir.parent),
        },
        "animations": animations,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    recorded = [entry for entry in animations.values() if "html" in entry]
    status = f"recorded {len(recorded)} Meshcat animations at {config.fps:g} fps"
    if notes:
        status = "previews only: " + "; ".join(notes)
    frames = sum(entry["frames"] for entry in recorded)
    key_metric = f"{frames} frames in {len(recorded)} HTML files"
    return TaskResult("task5", not notes, status, key_metric=key_metric, files=tuple(files))


def _simulate_runs(reference, config: Task5Settings, reporter) -> dict:
    """The TVLQR and the bounded MPC runs: {name: (TrackingLog, title)}."""
    from flexarm_drake.diagrams import lqr_tracking, mpc_tracking

    u_bounds, horizon = config.mpc.u_bounds_nm, config.mpc.horizon_steps
    level = config.x0_perturbation_level
    conditions = {
        "x0_perturbation_level": level,
        "x0_perturbation_gain": config.x0_perturbation_gain,
        "seed": config.seed,
    }
    with reporter.bar(f"LQR, initial disturbance {level:g}", reference.duration, "s") as bar:
        lqr_log = lqr_tracking.run(
            reference, **tvlqr_design(config.tvlqr), **conditions, on_progress=bar.update
        )
    mpc_label = f"MPC ({horizon} steps, u in {list(u_bounds)} N m)"
    design = mpc_design(config.mpc) | {"u_bounds": u_bounds}
    with reporter.bar(mpc_label, reference.duration, "s") as bar:
        mpc_log = mpc_tracking.run(reference, **design, **conditions, on_progress=bar.update)
    mpc_title = (
        f"MPC ({horizon} steps), |u| in [{u_bounds[0]:g}, {u_bounds[1]:g}] N·m, "
        f"initial disturbance {level:g}"
    )
    return {
        "lqr_tracking": (lqr_log, f"TVLQR, initial disturbance {level:g}"),
        "mpc_tracking": (mpc_log, mpc_title),
    }


def _animate_runs(runs, task_dir, params, config: Task5Settings, reporter):
    """Record every run's Meshcat page and previews; returns (files, notes, animations)."""
    from flexarm_drake.study.animation_preview import animate_log, preview_frame_times

    preview: dict[str, Any] = {
        "preview_fps": config.preview_fps,
        "preview_speedup": config.preview_speedup,
    }
    files, notes, animations = [], [], {}
    for name, (log, title) in runs.items():
        reporter.detail(f"recording {name}.html at {config.fps:g} fps and its preview")
        outputs = animate_log(
            log, task_dir, name, params=params, fps=config.fps, title=title, **preview
        )
        assert outputs.gif is not None and outputs.frames_png is not None  # preview on
        files += [outputs.gif, outputs.frames_png]
        entry = {
            "title": title,
            "gif": outputs.gif.name,
            "gif_frames": int(preview_frame_times(log.t, *preview.values()).size),
            "gif_fps": config.preview_fps,
            "frames_png": outputs.frames_png.name,
        }
        html = outputs.html
        if html is not None:
            files.append(html.path)
            entry |= {"html": html.path.name, "frames": html.frames, "fps": html.fps}
            entry |= {"duration_s": html.duration_s, "html_bytes": html.bytes}
        else:
            notes.append(outputs.note)
            entry["note"] = outputs.note
        animations[name] = entry
    return files, notes, animations
