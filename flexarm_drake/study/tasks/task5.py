"""Task 5: animations of the arm tracking the Task 2 trajectory, recorded in Meshcat.

Two runs are animated, each as a self-contained Meshcat HTML page (the arm, a
translucent ghost of the reference and the tip paths, recorded at ``fps`` frames per
second of simulated time, every frame of the run) and a matplotlib preview (a GIF at
``preview_fps`` frames per second, playing ``preview_speedup`` times faster than the
simulation, and a still of three frames):

- ``task5/lqr_tracking.*``: TVLQR (the ``[tvlqr]`` design) from the bigger initial
  disturbance (level 0.4);
- ``task5/mpc_tracking.*``: MPC (the ``[mpc]`` design) within its input bounds from the
  same disturbance.

When Meshcat cannot start, the task writes the previews only and says so in its status.
"""

from __future__ import annotations

from pathlib import Path

from flexarm_drake.io import write_json_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.progress import Progress, silent
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.settings import Task5Settings
from flexarm_drake.study.tasks.common import (
    TaskResult,
    load_tracked_trajectory,
    mpc_weights,
    tracked_part,
    tvlqr_weights,
)


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    trajectory_settings: SettingsLike = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Record both animations under ``out_dir/task5/`` and write ``summary.json``."""
    config = Task5Settings.from_mapping(settings)
    task_dir = Path(out_dir) / "task5"
    reporter = reporter or silent()
    stored, reference = load_tracked_trajectory(
        out_dir, params=params, trajectory_settings=trajectory_settings, reporter=reporter
    )
    reference = tracked_part(reference, config.duration_s)
    runs = _simulate_runs(reference, config, reporter)
    files, notes, animations = _animate_runs(runs, task_dir, params, config, reporter)
    summary = {
        "settings": config.as_dict(),
        "trajectory": {
            "reused": stored.reused,
            "path": (
                stored.path.relative_to(out_dir).as_posix() if stored.path is not None else None
            ),
        },
        "animations": animations,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    recorded = [entry for entry in animations.values() if "html" in entry]
    if notes:
        status = "previews only: " + "; ".join(notes)
    else:
        status = f"recorded {len(recorded)} Meshcat animations at {config.fps:g} fps"
    frames = sum(entry["frames"] for entry in recorded)
    return TaskResult(
        name="task5",
        ok=not notes,
        status=status,
        key_metric=f"{frames} frames in {len(recorded)} HTML files",
        files=tuple(files),
    )


def _simulate_runs(reference, config: Task5Settings, reporter) -> dict:
    """The TVLQR and the bounded MPC runs: {name: (TrackingLog, title)}."""
    from flexarm_drake.diagrams import lqr_tracking, mpc_tracking

    u_bounds, horizon = config.mpc.u_bounds_nm, config.mpc.horizon_steps
    Q, R = mpc_weights(config.mpc)
    level, seed, gain = config.x0_perturbation_level, config.seed, config.x0_perturbation_gain
    with reporter.bar(f"LQR, initial disturbance {level:g}", reference.duration, "s") as bar:
        lqr_log = lqr_tracking.run(
            reference,
            **tvlqr_weights(config.tvlqr),
            x0_perturbation_level=level,
            x0_perturbation_gain=gain,
            seed=seed,
            on_progress=bar.update,
        )
    mpc_label = f"MPC ({horizon} steps, u in {list(u_bounds)} N m)"
    with reporter.bar(mpc_label, reference.duration, "s") as bar:
        mpc_log = mpc_tracking.run(
            reference,
            horizon=horizon,
            move_blocks=config.mpc.move_blocks,
            Q=Q,
            R=R,
            terminal=config.mpc.terminal,
            u_bounds=u_bounds,
            x0_perturbation_level=level,
            x0_perturbation_gain=gain,
            seed=seed,
            on_progress=bar.update,
        )
    runs = {
        "lqr_tracking": (lqr_log, f"TVLQR, initial disturbance {level:g}"),
        "mpc_tracking": (
            mpc_log,
            f"MPC ({horizon} steps), |u| in [{u_bounds[0]:g}, {u_bounds[1]:g}] N·m, "
            f"initial disturbance {level:g}",
        ),
    }
    return runs


def _animate_runs(runs, task_dir, params, config: Task5Settings, reporter):
    """Record every run's Meshcat page and previews; returns (files, notes, animations)."""
    from flexarm_drake.study.animation_preview import animate_log, preview_frame_times

    fps, preview_fps, preview_speedup = config.fps, config.preview_fps, config.preview_speedup

    files = []
    notes = []
    animations = {}
    for name, (log, title) in runs.items():
        reporter.detail(f"recording {name}.html at {fps:g} fps and its preview")
        outputs = animate_log(
            log,
            task_dir,
            name,
            params=params,
            fps=fps,
            title=title,
            preview_fps=preview_fps,
            preview_speedup=preview_speedup,
        )
        gif, frames_png = outputs.gif, outputs.frames_png
        assert gif is not None and frames_png is not None  # written with preview=True
        files += [gif, frames_png]
        entry = {
            "title": title,
            "gif": gif.name,
            "gif_frames": int(preview_frame_times(log.t, preview_fps, preview_speedup).size),
            "gif_fps": preview_fps,
            "frames_png": frames_png.name,
        }
        if outputs.html is not None:
            files.append(outputs.html.path)
            entry |= {
                "html": outputs.html.path.name,
                "frames": outputs.html.frames,
                "fps": outputs.html.fps,
                "duration_s": outputs.html.duration_s,
                "html_bytes": outputs.html.bytes,
            }
        else:
            notes.append(outputs.note)
            entry["note"] = outputs.note
        animations[name] = entry
    return files, notes, animations
