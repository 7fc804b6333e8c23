"""The settings classes: each table's defaults, units and ranges in one place, checked on
construction (directly, by `from_mapping` or by a task run from Python) with errors that
name ``table.key``, and importable without Drake."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest

from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.settings import (
    TABLES,
    Task1Settings,
    Task2Settings,
    Task3Settings,
    Task4Settings,
    Task5Settings,
    Task6Settings,
)

CLASSES = list(TABLES.values())


@pytest.mark.parametrize("settings", CLASSES, ids=list(TABLES))
def test_defaults_pass_their_own_checks_and_round_trip(settings):
    defaults = settings()
    assert settings.from_mapping(defaults.as_dict()) == defaults
    assert settings.from_mapping(None) == defaults
    assert settings.from_mapping(defaults) is defaults
    values = defaults.as_dict()
    assert list(values) == list(settings.schema())
    assert json.loads(json.dumps(values)) == values  # JSON values: lists, not tuples
    for key, value in values.items():
        assert not isinstance(getattr(defaults, key), list), key  # frozen: tuples
        assert settings.schema()[key].check(f"{settings.TABLE}.{key}", value) == value


def test_instances_are_frozen_and_checked_however_made():
    defaults = Task4Settings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        defaults.R = 1.0
    for make in (
        lambda: Task4Settings(R=-1.0),
        lambda: dataclasses.replace(defaults, R=-1.0),
        lambda: Task4Settings.from_mapping({"R": -1.0}),
    ):
        with pytest.raises(ValueError, match=r"^task4\.R must be a number in \(0, 1e\+09\]"):
            make()


def test_values_are_converted_once():
    config = Task4Settings.from_mapping({"R": 1, "u_bounds_nm": [-40, 60]})
    assert config.R == 1.0 and isinstance(config.R, float)
    assert config.u_bounds_nm == (-40.0, 60.0)
    assert all(isinstance(bound, float) for bound in config.u_bounds_nm)
    assert config.as_dict()["u_bounds_nm"] == [-40.0, 60.0]
    assert Task3Settings(QT=[1, 2, 3, 4]).QT == (1.0, 2.0, 3.0, 4.0)
    assert Task3Settings().QT == "dare"


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"horizon": 3}, r"^unknown key task4\.horizon; \[task4\] has \["),
        ([("R", 1.0)], r"^task4 settings must be a mapping; got list"),
        ({"horizon_steps": 0}, r"^task4\.horizon_steps must be an integer in \[1, 2000\] steps"),
        ({"u_bounds_nm": [5.0, -5.0]}, r"^task4\.u_bounds_nm must be \[u_min, u_max\] with"),
        ({"tight_u_bounds_nm": [5.0]}, r"^task4\.tight_u_bounds_nm must be a list of 2"),
    ],
)
def test_from_mapping_names_the_key(values, message):
    with pytest.raises(ValueError, match=message):
        Task4Settings.from_mapping(values)


@pytest.mark.parametrize(
    ("settings", "values", "message"),
    [
        (Task1Settings, {"knot_times_s": [0.0, 16.0]}, r"task1\.knot_times_s must have one"),
        (Task2Settings, {"curve_types": ["cubic"]}, r"task2\.curve_types must be one word or 6"),
        (Task2Settings, {"dt_s": 1e-6}, r"task2\.knot_times_s and task2\.dt_s give 26000000"),
        (Task5Settings, {"preview_fps": 30.0}, r"task5\.preview_fps must be 100 / n"),
        (Task6Settings, {"mpc_draws": 600}, r"task6\.mpc_draws must be in \[0, draws = 500\]"),
        (Task6Settings, {"quick_mpc_draws": 5}, r"task6\.quick_mpc_draws must be in \[0, quick"),
        (Task6Settings, {"u_margin_tight_nm": 40.0}, r"task6\.u_margin_tight_nm \(40\) must"),
        (Task6Settings, {"scheduler": "localhost"}, r"task6\.scheduler: scheduler must be an"),
    ],
)
def test_rules_across_keys_of_a_table(settings, values, message):
    with pytest.raises(ValueError, match=message):
        settings.from_mapping(values)


def test_a_task_run_from_python_checks_its_settings_before_any_work(tmp_path):
    from flexarm_drake.study.tasks import task4, task6

    with pytest.raises(ValueError, match=r"^task4\.R must be a number in \(0, 1e\+09\]; got -1$"):
        task4.run(tmp_path, params=ArmParameters(), settings={"R": -1})
    with pytest.raises(ValueError, match=r"^unknown key task6\.draw; \[task6\] has"):
        task6.run(tmp_path, params=ArmParameters(), settings={"draw": 3})
    # The tracked trajectory's settings too, before it is solved.
    with pytest.raises(ValueError, match=r"^task2\.tolerance must be a number"):
        task4.run(tmp_path, params=ArmParameters(), trajectory_settings={"tolerance": 0.0})
    assert list(tmp_path.iterdir()) == []


def test_shared_defaults_are_one_value():
    task3, task4, task5, task6 = Task3Settings(), Task4Settings(), Task5Settings(), Task6Settings()
    # Task 5 animates Task 4's MPC from Task 4's disturbance.
    assert (task5.mpc_Q_diagonal, task5.mpc_R) == (task4.Q_diagonal, task4.R)
    assert (task5.mpc_horizon_steps, task5.mpc_move_blocks) == (
        task4.horizon_steps,
        task4.move_blocks,
    )
    assert task5.mpc_u_bounds_nm == task4.u_bounds_nm
    assert (task5.seed, task5.x0_perturbation_gain) == (task4.seed, task4.x0_perturbation_gain)
    # Task 6 compares Task 3's TVLQR with Task 4's MPC.
    assert (task6.Q_diagonal, task6.R) == (task3.Q_diagonal, task3.R)
    assert (task6.mpc_Q_diagonal, task6.mpc_R) == (task4.Q_diagonal, task4.R)


# A key's name ends with its unit where it has one: the declared unit must agree.
SUFFIX_UNITS = {"_deg": "deg", "_s": "s", "_nm": "N m", "_percent": "%", "_steps": "steps"}


@pytest.mark.parametrize("settings", CLASSES, ids=list(TABLES))
def test_every_dimensioned_setting_declares_its_unit(settings):
    for key, setting in settings.schema().items():
        for suffix, unit in SUFFIX_UNITS.items():
            if key.endswith(suffix):
                assert setting.unit == unit, f"{settings.TABLE}.{key}: {setting.unit!r}"
                assert unit in setting.describe(), key
        if key.endswith("fps"):
            assert setting.unit == "frames per second", key
        if key.endswith(("move_blocks", "draws")):
            assert setting.unit in ("blocks", "draws"), key
        if setting.kind not in ("float", "int"):
            assert setting.unit == "", key


def test_the_settings_and_the_configuration_load_without_drake():
    code = (
        "import sys\n"
        "from flexarm_drake.study import config\n"
        "config.load_config()\n"
        "loaded = [m for m in sys.modules if m.startswith(('pydrake', 'numba', "
        "'flexarm_drake.study.tasks', 'flexarm_drake.control'))]\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
