"""The study's tasks (the seed report's Tasks 0-5 and the robustness campaign, Task 6),
each a module with a ``run`` function.

Every task module exposes ``run(out_dir, *, params, quick=False, settings=None) ->
TaskResult`` and writes its files under ``out_dir/<task name>/``. ``settings`` is the
task's section of the study configuration (a mapping overriding the module's
``DEFAULT_SETTINGS``, the seed's values); None means the defaults. `TASKS` lists them
in study order; the CLI (`flexarm run ...`) and the benchmarks call them through
`run_task`.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

from flexarm_drake.params import ArmParameters
from flexarm_drake.progress import Progress
from flexarm_drake.tasks.common import TaskResult

# Task name -> module implementing it, in the order `flexarm run all` runs them.
TASKS = {
    "task0": "flexarm_drake.tasks.task0",
    "task1": "flexarm_drake.tasks.task1",
    "task2": "flexarm_drake.tasks.task2",
    "task3": "flexarm_drake.tasks.task3",
    "task4": "flexarm_drake.tasks.task4",
    "task5": "flexarm_drake.tasks.task5",
    "task6": "flexarm_drake.tasks.task6",
}


# Tasks that track the Task 2 trajectory: they take the Task 2 settings too, so a
# configured [task2] problem is the one they load (or solve) and track.
TRACKING_TASKS = ("task3", "task4", "task5", "task6")
# Tasks that keep work in progress outside the staging folder (``resume_dir``), so an
# interrupted run resumes from it.
RESUMABLE_TASKS = ("task6",)


def run_task(
    name: str,
    out_dir,
    *,
    params: ArmParameters | None = None,
    quick: bool = False,
    settings=None,
    trajectory_settings=None,
    resume_dir=None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Run the task called ``name`` and return its result (wall time filled in).

    ``settings`` overrides the task's defaults; ``trajectory_settings`` (Tasks 3-6 only)
    the Task 2 problem they track; ``resume_dir`` (Task 6 only) where its work in
    progress is kept (None: inside ``out_dir``); ``reporter`` receives progress (None:
    silent).
    """
    if name not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}; got {name!r}")
    module = importlib.import_module(TASKS[name])
    arguments = {"params": params or ArmParameters(), "quick": quick, "settings": settings}
    if name in TRACKING_TASKS:
        arguments["trajectory_settings"] = trajectory_settings
    if name in RESUMABLE_TASKS:
        arguments["resume_dir"] = resume_dir
    start = time.perf_counter()
    result = module.run(Path(out_dir), reporter=reporter, **arguments)
    return result.with_wall_time(time.perf_counter() - start)


__all__ = [
    "RESUMABLE_TASKS",
    "TASKS",
    "TRACKING_TASKS",
    "TaskResult",
    "run_task",
]
