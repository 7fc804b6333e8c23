"""Running the study: tasks in order into a staging folder, published only on success.

`run_study` runs the chosen tasks with their sections of the configuration. Every
task writes into a fresh staging folder beside the output folder; the Task 2
trajectory cache (``trajectories/``) of the previous run is copied in first, so later
tasks reuse it when its settings match. Only when every task succeeded are the staged
entries moved into the output folder, each replacing its previous version (a whole
run also writes ``report.html`` and ``metrics.json`` there, last; a partial run removes
those of an earlier whole run, which no longer describe the folder). A failed run
removes its staging folder and leaves the previous outputs untouched.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
import traceback
from pathlib import Path

from flexarm_drake import progress
from flexarm_drake.params import ArmParameters
from flexarm_drake.report import write_report
from flexarm_drake.tasks import TASKS, TaskResult, run_task

CACHE_FOLDERS = ("trajectories",)
REPORT_FILES = ("report.html", "metrics.json")


@dataclasses.dataclass(frozen=True)
class StudyOutcome:
    """What `run_study` did.

    Attributes
    ----------
    ok : bool
        Every task succeeded and the outputs were published.
    results : tuple of TaskResult
        One per task run (a task that raised has ok False and the error as status).
    report : Path or None
        ``report.html`` when a whole study was published.
    wall_time_s : float
    """

    ok: bool
    results: tuple[TaskResult, ...]
    report: Path | None
    wall_time_s: float

    @property
    def failure(self) -> TaskResult | None:
        return next((result for result in self.results if not result.ok), None)


def run_study(
    names,
    out_dir,
    config,
    *,
    quick: bool = False,
    whole: bool | None = None,
    reporter: progress.Progress | None = None,
):
    """Run the tasks ``names`` (in study order) and publish their outputs on success.

    Parameters
    ----------
    names : sequence of str
        Task names, each a key of `TASKS`.
    out_dir : path
        The output folder (created if missing).
    config : dict
        A configuration from `flexarm_drake.config.load_config`.
    quick : bool
        The reduced configuration of each task.
    whole : bool, optional
        Write the report; None means "when every task of the study runs".
    reporter : Progress, optional
        Receives progress (None: silent).

    Returns
    -------
    StudyOutcome
    """
    unknown = [name for name in names if name not in TASKS]
    if unknown:
        raise ValueError(f"task must be one of {list(TASKS)}; got {unknown[0]!r}")
    names = [name for name in TASKS if name in names]
    whole = set(names) == set(TASKS) if whole is None else whole
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = ArmParameters.from_set(config["study"]["params_set"])
    reporter = reporter or progress.silent()
    start = time.perf_counter()
    staging = out_dir.parent / f".{out_dir.name}.staging-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        for folder in CACHE_FOLDERS:
            if (out_dir / folder).is_dir():
                shutil.copytree(out_dir / folder, staging / folder)
        results = []
        for name in names:
            reporter.log(f"[{name}] running")
            result = _run_one(name, staging, out_dir, params, quick, config, reporter)
            results.append(result)
            reporter.log(f"[{name}] {result.status} ({result.wall_time_s:.2f} s)")
            if not result.ok:
                return StudyOutcome(False, tuple(results), None, time.perf_counter() - start)
        report = None
        wall_time = time.perf_counter() - start
        if whole:
            report, _ = write_report(staging, results, config, wall_time_s=wall_time, quick=quick)
            report = out_dir / report.name
        _publish(staging, out_dir)
        if not whole:
            _retire_stale_report(out_dir, reporter)
        return StudyOutcome(True, tuple(results), report, time.perf_counter() - start)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _run_one(name, staging, out_dir, params, quick, config, reporter) -> TaskResult:
    started = time.perf_counter()
    try:
        return run_task(
            name,
            staging,
            params=params,
            quick=quick,
            settings=config.get(name),
            trajectory_settings=config.get("task2"),
            # Work in progress survives a failed or interrupted run: it is kept in the
            # output folder itself, and replaced with the task's folder on success.
            resume_dir=out_dir / name,
            reporter=reporter,
        )
    except ValueError as error:
        status = f"invalid configuration: {error}"
    except Exception as error:  # A task's crash is a failed task, reported with its reason.
        last = traceback.extract_tb(error.__traceback__)[-1]
        status = f"{type(error).__name__}: {error} (at {Path(last.filename).name}:{last.lineno})"
    return TaskResult(name, False, status, wall_time_s=time.perf_counter() - started)


def _retire_stale_report(out_dir: Path, reporter) -> None:
    """Remove a report of an earlier whole run: some of its tasks were just replaced,
    so it no longer describes the folder."""
    stale = [out_dir / name for name in REPORT_FILES if (out_dir / name).exists()]
    for path in stale:
        path.unlink()
    if stale:
        reporter.log(
            "removed report.html and metrics.json of the previous whole run (they no "
            "longer match the outputs); `flexarm run all` writes new ones"
        )


def _publish(staging: Path, out_dir: Path) -> None:
    """Move every entry of ``staging`` into ``out_dir``, replacing what was there.

    The report goes last, so a report is never newer than the results it shows.
    """
    entries = sorted(staging.iterdir(), key=lambda p: p.name in REPORT_FILES)
    for entry in entries:
        target = out_dir / entry.name
        retired = out_dir / f".{entry.name}.retired-{os.getpid()}"
        if target.exists():
            os.replace(target, retired)
        os.replace(entry, target)
        if retired.is_dir():
            shutil.rmtree(retired)
        elif retired.exists():
            retired.unlink()
