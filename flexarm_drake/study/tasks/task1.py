"""Task 1: the optimal transition between two equilibria (report, Task 1).

The desired curve (`flexarm_drake.model.references.task1_reference`) holds theta1 at
+60 deg for 5 s, moves to -60 deg along an exponential spline by 11 s and holds it to
16 s; Q = 12 I, R = 1e-3. `run_trajectory_task`, which Task 2 shares, solves (or
reuses) the optimal trajectory and writes its figures (`newton_plots`) and
``summary.json`` (the convergence history and timing).
"""

from __future__ import annotations

from pathlib import Path

from flexarm_drake.io import write_json_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study import newton_plots
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.settings import Task1Settings, Task2Settings
from flexarm_drake.study.tasks.common import TaskResult, relative_path, study_task
from flexarm_drake.study.trajectories import load_or_compute, ratios


def run_trajectory_task(
    config: Task1Settings | Task2Settings,
    task_dir: Path,
    params: ArmParameters,
    reporter: Progress,
) -> TaskResult:
    """Solve (or reuse) the trajectory of Task 1 or 2 and write its figures and summary."""
    name, out_dir = task_dir.name, task_dir.parent
    messages = []

    def log(message: str) -> None:
        messages.append(message)
        reporter.detail(message)

    # The quick study changes nothing in the problem (it solves in well under a second),
    # so the stored trajectory is shared with the full run and with Tasks 3-6.
    stored = load_or_compute(name, out_dir, params=params, settings=config, log=log)
    files = newton_plots.write_figures(stored, task_dir, config.armijo_plot_iterations)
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
        "trajectory_file": relative_path(stored.path, out_dir),
        "log": messages,
        "settings": stored.settings,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    metric = f"||∇J|| {stored.grad_norm:.2g} in {stored.iterations} it, {stored.wall_time_s:.2f} s"
    return TaskResult(name, stored.converged, stored.status, metric, tuple(files))


run = study_task("task1", Task1Settings)(run_trajectory_task)
