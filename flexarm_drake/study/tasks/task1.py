"""Task 1: the optimal transition between two equilibria (report, Task 1).

The desired curve holds theta1 at +60 deg for 5 s, moves to -60 deg along an
exponential spline from 5 s to 11 s and holds it to 16 s, with the second link
hanging down and the desired input the equilibrium input of theta1(t)
(`flexarm_drake.model.references.task1_reference`); positions and velocities weigh the same,
Q = 12 I, R = 1e-3. The Newton's-like method (`flexarm_drake.control.newton.solve_trajectory`)
computes the optimal feasible trajectory, stored as ``trajectories/task1.npz``
(`flexarm_drake.study.trajectories`). Figures under ``task1/``: Armijo line searches of
selected iterations, desired and optimal states and input, intermediate iterates,
and the cost and ||grad J|| per iteration; ``task1/summary.json`` gives the
convergence history (with the ratios of successive gradient norms) and timing.
"""

from __future__ import annotations

from pathlib import Path

from flexarm_drake.io import write_json_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.tasks.common import TaskResult
from flexarm_drake.study.trajectories import SETTINGS, load_or_compute, ratios


def run_trajectory_task(
    name: str,
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike,
    reporter: Progress | None = None,
) -> TaskResult:
    """Shared body of Tasks 1 and 2: solve or reuse, plot, summarize.

    ``settings``: the task's `Task1Settings` / `Task2Settings`, or a mapping of
    overrides of their defaults (None: the defaults).
    """
    import matplotlib

    matplotlib.use("Agg")
    from flexarm_drake.study import newton_plots

    config = SETTINGS[name].from_mapping(settings)
    messages = []

    def log(message):
        messages.append(message)
        if reporter is not None:
            reporter.detail(message)

    # The quick study changes nothing in the problem (it solves in well under a second),
    # so the stored trajectory is shared with the full run and with Tasks 3-6.
    stored = load_or_compute(name, out_dir, params=params, settings=config, log=log)
    task_dir = Path(out_dir) / name
    files = list(newton_plots.write_figures(stored, task_dir, config.armijo_plot_iterations))
    grad_norms = [float(g) for g in stored.grad_norms]
    summary = {
        "status": stored.status,
        "converged": stored.converged,
        "iterations": stored.iterations,
        "cost": float(stored.costs[-1]),
        "costs": [float(c) for c in stored.costs],
        "grad_norms": grad_norms,
        "grad_norm_ratios": ratios(grad_norms),
        "descent_norms": [float(d) for d in stored.descent_norms],
        "step_sizes": [float(s) for s in stored.step_sizes],
        "hessians": list(stored.hessians),
        "armijo_rules": [str(r) for r in stored.history["armijo_rule"]],
        "solve_wall_time_s": stored.wall_time_s,
        "reused_stored_trajectory": stored.reused,
        "trajectory_file": (
            stored.path.relative_to(out_dir).as_posix() if stored.path is not None else None
        ),
        "log": messages,
        "settings": stored.settings,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    return TaskResult(
        name=name,
        ok=stored.converged,
        status=stored.status,
        key_metric=(
            f"||∇J|| {stored.grad_norm:.2g} in {stored.iterations} it, {stored.wall_time_s:.2f} s"
        ),
        files=tuple(files),
    )


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Solve (or reuse) the Task 1 trajectory and write its figures and summary."""
    return run_trajectory_task(
        "task1", out_dir, params=params, settings=settings, reporter=reporter
    )
