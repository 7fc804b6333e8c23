"""Task 3 end to end on the real Task 2 trajectory: files, metrics, the diagram graph,
settings overrides (saturation) and their checks."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import copy_stored_trajectory

from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.config import load_config, task_settings
from flexarm_drake.study.tasks import task3

QUICK_FILES = (
    "tracking_no_disturbance.png",
    "tracking_x0_perturbation_0.4.png",
    "tracking_errors.png",
    "metrics.md",
    "metrics.json",
    "runs.npz",
    "lqr_diagram.dot",
    "summary.json",
)


def test_quick_run_writes_every_kind_of_file(quick_outputs):
    outcome = json.loads((quick_outputs / "metrics.json").read_text())["tasks"]["task3"]
    assert outcome["ok"], outcome["status"]
    assert "undisturbed error" in outcome["key_metric"]
    task_dir = quick_outputs / "task3"
    for name in QUICK_FILES:
        assert (task_dir / name).is_file(), name
    if shutil.which("dot") is not None:
        assert (task_dir / "lqr_diagram.svg").read_text().lstrip().startswith("<?xml")
    for path in task_dir.glob("*.png"):
        assert path.read_bytes()[:4] == b"\x89PNG"


def test_quick_metrics_show_exact_tracking_and_recovery(quick_outputs):
    task_dir = quick_outputs / "task3"
    metrics = json.loads((task_dir / "metrics.json").read_text())
    rows = {row["scenario"]: row for row in metrics["scenarios"]}
    assert set(rows) == {"no_disturbance", "x0_perturbation_0.4"}
    assert metrics["failed"] == {}
    # The Task 2 trajectory is a rollout of the discrete model: tracked exactly.
    assert rows["no_disturbance"]["max_error_norm"] < 1e-9
    perturbed = rows["x0_perturbation_0.4"]
    assert perturbed["final_error_norm"] * 50.0 <= perturbed["initial_error_norm"]
    table = (task_dir / "metrics.md").read_text()
    assert table.count("\n") == 4 and "x0_perturbation_0.4" in table
    summary = json.loads((task_dir / "summary.json").read_text())
    assert summary["ok"]
    assert summary["settings"] == task_settings(load_config(quick=True), "task3").as_dict()
    assert summary["reference"]["num_steps"] == 26_000
    assert np.allclose(np.linalg.eigvalsh(np.array(summary["terminal_weight"])) > 0, True)
    with np.load(task_dir / "runs.npz") as runs:
        assert runs["x_ref"].shape == (4, 26_000)
        assert runs["x_no_disturbance"].shape == (4, 26_000)
        assert runs["u_x0_perturbation_0.4"].shape == (1, 26_000)
        assert np.max(np.abs(runs["x_no_disturbance"] - runs["x_ref"])) < 1e-9


def test_diagram_graph_shows_the_wiring(quick_outputs):
    dot = (quick_outputs / "task3" / "lqr_diagram.dot").read_text()
    assert dot.startswith("digraph")
    for name in ("tvlqr_controller", "measurement_noise", "name=arm", "log_signals"):
        assert name in dot, name
    assert "measured_state" in dot and "torque" in dot


def test_saturated_scenario_respects_the_bounds(quick_outputs, tmp_path):
    copy_stored_trajectory(quick_outputs, "task2", tmp_path)
    settings = {
        "x0_perturbation_levels": [0.4],
        "measurement_noise_fraction": 0.0,
        "mass_error_fraction": 0.0,
        "continuous_plant": False,
        "saturated_case": True,
    }
    result = task3.run(tmp_path, params=ArmParameters(), settings=settings)
    assert result.ok, result.status
    assert result.name == "task3"
    assert set(result.files) >= set((tmp_path / "task3").iterdir())
    metrics = json.loads((tmp_path / "task3" / "metrics.json").read_text())
    rows = {row["scenario"]: row for row in metrics["scenarios"]}
    assert set(rows) == {"x0_perturbation_0.4", "saturated_perturbation"}
    assert rows["x0_perturbation_0.4"]["input_max_abs_nm"] > 60.0
    assert rows["saturated_perturbation"]["input_max_abs_nm"] <= 60.0
    assert (tmp_path / "task3" / "tracking_saturated_perturbation.png").is_file()


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"horizon": 3}, "horizon"),
        ({"tvlqr": {"Q_diagonal": [1.0, 2.0, 3.0]}}, r"task3\.tvlqr\.Q_diagonal"),
        ({"tvlqr": {"Q_diagonal": [1.0, 2.0, 3.0, -4.0]}}, r"task3\.tvlqr\.Q_diagonal"),
        ({"tvlqr": {"R": 0.0}}, r"task3\.tvlqr\.R"),
        ({"tvlqr": {"QT": "care"}}, r"task3\.tvlqr\.QT"),
        ({"QT": "care"}, r"task3\.QT is no longer a key; use tvlqr\.QT"),
        ({"x0_perturbation_levels": [0.2, -0.4]}, "x0_perturbation_levels"),
        ({"measurement_noise_fraction": -0.1}, "measurement_noise"),
        ({"mass_error_fraction": -1.5}, "mass_error_fraction"),
        ({"u_bounds_nm": [10.0, -10.0]}, "u_bounds"),
        ({"u_bounds_nm": None}, "u_bounds_nm"),
        ({"saturated_case": "yes"}, "saturated_case"),
    ],
)
def test_bad_settings_raise(tmp_path, settings, match):
    with pytest.raises(ValueError, match=match):
        task3.run(tmp_path, params=ArmParameters(), settings=settings)
