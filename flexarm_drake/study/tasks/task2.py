"""Task 2: the optimal trajectory along a smooth multi-point reference (report, Task 2).

The desired curve (`flexarm_drake.model.references.task2_reference`) holds theta1 at
60 deg for 5 s, passes through -30, 45 and 90 deg and back to 60 deg along exponential
splines from t = 5, 9, 13, 17, 21 s and holds to 26 s; Q = diag(16, 16, 6, 6), R = 1e-3.
Solved, stored (the reference of Tasks 3-6) and plotted as Task 1 is.
"""

from flexarm_drake.study.settings import Task2Settings
from flexarm_drake.study.tasks.common import study_task
from flexarm_drake.study.tasks.task1 import run_trajectory_task

run = study_task("task2", Task2Settings)(run_trajectory_task)
