"""Task 2: the optimal trajectory along a smooth multi-point reference (seed, Task 2).

The desired curve holds theta1 at 60 deg for 5 s, passes through -30, 45 and 90 deg
and back to 60 deg with exponential-spline segments at t = 5, 9, 13, 17, 21 s and
holds to 26 s, the second link hanging down and the desired input the equilibrium
input of theta1(t) (`flexarm_drake.model.references.task2_reference`). Positions weigh more
than velocities, Q = diag(16, 16, 6, 6), R = 1e-3. The Newton's-like method
(`flexarm_drake.control.newton.solve_trajectory`) computes the optimal feasible trajectory,
stored as ``trajectories/task2.npz`` for Tasks 3-5 (`flexarm_drake.study.trajectories`).
Figures under ``task2/``: Armijo line searches of selected iterations, desired and
optimal states and input, intermediate iterates, and the cost and ||grad J|| per
iteration; ``task2/summary.json`` gives the convergence history and timing.
"""

from __future__ import annotations

from pathlib import Path

from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.tasks.common import TaskResult
from flexarm_drake.study.tasks.task1 import run_trajectory_task


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Solve (or reuse) the Task 2 trajectory and write its figures and summary."""
    return run_trajectory_task(
        "task2", out_dir, params=params, settings=settings, reporter=reporter
    )
