"""What a task returns to the CLI: its status, one headline metric and its files."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """Outcome of one task of the study.

    Attributes
    ----------
    name : str
        Task name, e.g. "task2".
    ok : bool
        True when the task did what it set out to do (e.g. Newton converged).
    status : str
        A reason in words ("converged in 5 iterations", "iteration limit reached").
    key_metric : str
        One headline figure for the summary table.
    files : tuple of Path
        Files the task wrote.
    wall_time_s : float
        Wall time of the task [s] (filled in by `run_task`).
    """

    name: str
    ok: bool
    status: str
    key_metric: str = ""
    files: tuple[Path, ...] = ()
    wall_time_s: float = 0.0

    def with_wall_time(self, seconds: float) -> TaskResult:
        return dataclasses.replace(self, wall_time_s=float(seconds))


def merge_settings(defaults, settings, task: str) -> dict:
    """``defaults`` overridden by ``settings`` (a mapping or None).

    Raises
    ------
    ValueError
        If ``settings`` is not a mapping or names a key ``defaults`` does not have.
    """
    if settings is None:
        return dict(defaults)
    if not isinstance(settings, Mapping):
        raise ValueError(f"{task} settings must be a mapping; got {type(settings).__name__}")
    unknown = sorted(set(settings) - set(defaults))
    if unknown:
        raise ValueError(
            f"unknown {task} setting(s) {unknown}; expected some of {sorted(defaults)}"
        )
    return {**defaults, **settings}


# A closed loop that ends farther from the reference than it started, and farther than
# this (norm of the state error, rad and rad/s), did not track: it diverged.
DIVERGENCE_FLOOR = 1.0


def diverged_runs(logs: Mapping) -> dict[str, str]:
    """{scenario: reason} of the tracking runs whose final error grew past the floor.

    ``logs`` maps scenario names to logs with ``metrics.initial_error_norm`` and
    ``metrics.final_error_norm``.
    """
    diverged = {}
    for name, log in logs.items():
        start, end = log.metrics.initial_error_norm, log.metrics.final_error_norm
        if not end <= max(start, DIVERGENCE_FLOOR):  # NaN counts as diverged too
            diverged[name] = f"final error norm {end:.3g} > initial {start:.3g}"
    return diverged


def load_tracked_trajectory(out_dir, *, params, trajectory_settings, reporter):
    """The Task 2 trajectory that Tasks 3-5 track, stored or solved, and as a reference.

    Returns
    -------
    stored : flexarm_drake.study.trajectories.StoredTrajectory
    reference : flexarm_drake.control.tracking_problem.TrackingReference

    Raises
    ------
    UnconvergedTrajectoryError
        If the trajectory did not converge and ``trajectory_settings`` does not set
        ``track_unconverged``.
    """
    # Imported here: the trajectory solver's kernels are not needed to list the tasks.
    from flexarm_drake.control.tracking_problem import as_tracking_reference
    from flexarm_drake.study.trajectories import load_or_compute

    stored = load_or_compute(
        "task2", out_dir, params=params, settings=trajectory_settings, log=reporter.detail
    )
    if not stored.converged and not (trajectory_settings or {}).get("track_unconverged", False):
        raise UnconvergedTrajectoryError(
            f"the Task 2 trajectory did not converge ({stored.status}); set "
            "task2.track_unconverged = true to track it anyway"
        )
    return stored, as_tracking_reference(stored)


class UnconvergedTrajectoryError(RuntimeError):
    """A tracking task was given a Task 2 trajectory that did not converge."""
