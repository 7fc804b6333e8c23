"""The setting the MPC benchmarks share (`bench_mpc.py`, `bench_exact_mpc.py`,
`bench_rerun.py`): Task 4's.

A 400-step horizon, the bounds [-30, 60] N m, the bigger initial perturbation (0.4),
and the Task 2 trajectory as reference (computed or reused under an output folder), or
the exact equilibrium transition of `flexarm_drake.control.tracking_problem` when that
fails. Not a benchmark itself (``make bench`` runs the ``bench_*.py`` scripts).
"""

from __future__ import annotations

from pathlib import Path

from flexarm_drake.control.tracking_problem import (
    as_tracking_reference,
    equilibrium_transition_reference,
)
from flexarm_drake.model.params import ArmParameters

HORIZON = 400
U_BOUNDS = (-30.0, 60.0)
LEVEL = 0.4


def load_reference(out_dir: Path):
    """(reference, its name): the Task 2 trajectory under ``out_dir``, or the fallback."""
    try:
        from flexarm_drake.study.trajectories import load_or_compute

        stored = load_or_compute("task2", out_dir, params=ArmParameters())
        return as_tracking_reference(stored), "Task 2 trajectory"
    except Exception as error:  # noqa: BLE001 - the benchmark still runs on the fallback
        print(f"Task 2 trajectory unavailable ({error}); using the equilibrium transition")
        return equilibrium_transition_reference(), "equilibrium transition"
