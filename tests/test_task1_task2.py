"""Tasks 1 and 2 in quick mode: they converge and write every file (read from the
session's quick study), and a second run reuses the stored trajectory."""

from __future__ import annotations

import json

import pytest
from conftest import copy_stored_trajectory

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
def test_task_quick_run_writes_all_files(quick_outputs, name, limit):
    outcome = json.loads((quick_outputs / "metrics.json").read_text())["tasks"][name]
    assert outcome["ok"], outcome["status"]
    assert "||∇J||" in outcome["key_metric"]
    task_dir = quick_outputs / name
    for figure in FIGURES:
        assert (task_dir / figure).stat().st_size > 10_000
    armijo = sorted(task_dir.glob("armijo_iteration_*.png"))
    assert len(armijo) == 3
    assert (quick_outputs / "trajectories" / f"{name}.npz").exists()
    summary = json.loads((task_dir / "summary.json").read_text())
    assert summary["converged"] and summary["iterations"] <= limit
    assert not summary["reused_stored_trajectory"]
    assert summary["grad_norms"][-1] < 1e-6
    assert len(summary["grad_norm_ratios"]) == summary["iterations"]
    assert summary["solve_wall_time_s"] > 0


def test_second_run_reuses_the_stored_trajectory_and_lists_its_files(quick_outputs, tmp_path):
    stored = copy_stored_trajectory(quick_outputs, "task1", tmp_path)
    result = run_task("task1", tmp_path, params=ArmParameters(), quick=True)
    assert result.ok, result.status
    assert result.name == "task1" and "||∇J||" in result.key_metric
    summary = json.loads((tmp_path / "task1" / "summary.json").read_text())
    assert summary["reused_stored_trajectory"]
    assert stored.read_bytes() == (quick_outputs / "trajectories" / "task1.npz").read_bytes()
    written = set((tmp_path / "task1").iterdir())
    assert set(result.files) >= written
    assert {path.name for path in written} >= set(FIGURES)


def test_task_rejects_unknown_settings(tmp_path):
    with pytest.raises(ValueError, match="horizon_steps"):
        run_task("task2", tmp_path, params=ArmParameters(), settings={"horizon_steps": 5})
