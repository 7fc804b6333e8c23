"""Tasks 1 and 2 run in quick mode: they converge and write every file."""

from __future__ import annotations

import json

import pytest

from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.tasks import run_task

FIGURES = (
    "states.png",
    "input.png",
    "intermediate_states.png",
    "intermediate_input.png",
    "cost.png",
    "grad_norm.png",
)


@pytest.mark.parametrize(("name", "limit"), [("task1", 10), ("task2", 6)])
def test_task_quick_run_writes_all_files(tmp_path, name, limit):
    result = run_task(name, tmp_path, params=ArmParameters(), quick=True)
    assert result.ok, result.status
    assert result.name == name and "||∇J||" in result.key_metric
    task_dir = tmp_path / name
    for figure in FIGURES:
        assert (task_dir / figure).stat().st_size > 10_000
    armijo = sorted(task_dir.glob("armijo_iteration_*.png"))
    assert len(armijo) == 3
    assert (tmp_path / "trajectories" / f"{name}.npz").exists()
    summary = json.loads((task_dir / "summary.json").read_text())
    assert summary["converged"] and summary["iterations"] <= limit
    assert summary["grad_norms"][-1] < 1e-6
    assert len(summary["grad_norm_ratios"]) == summary["iterations"]
    assert summary["solve_wall_time_s"] > 0
    assert set(map(str, result.files)) >= {str(task_dir / f) for f in FIGURES}
    # A second run reuses the stored trajectory.
    again = run_task(name, tmp_path, params=ArmParameters(), quick=True)
    assert json.loads((task_dir / "summary.json").read_text())["reused_stored_trajectory"]
    assert again.ok


def test_task_rejects_unknown_settings(tmp_path):
    with pytest.raises(ValueError, match="horizon_steps"):
        run_task("task2", tmp_path, params=ArmParameters(), settings={"horizon_steps": 5})
