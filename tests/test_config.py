"""The study configuration: the shipped TOML holds the tasks' defaults, and a user's
file is checked key by key."""

import math

import pytest

from flexarm_drake.config import check_value, load_config, shipped_defaults, task_defaults, to_toml

DEFAULTS = {
    "study": {"params_set": 3},
    "task9": {
        "duration_s": 10.0,
        "seed": 2828,
        "noise_levels": [0.0, 0.2, 0.4],
        "u_bounds_nm": [-25.0, 25.0],
        "Q_diag": [16.0, 16.0, 6.0, 6.0],
        "method": "euler",
        "enabled": True,
        "horizon_steps": 400,
    },
}


def write(tmp_path, text):
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def test_shipped_file_equals_the_task_modules_defaults():
    assert shipped_defaults() == task_defaults()


def test_shipped_file_round_trips_through_to_toml():
    from flexarm_drake.config import tomllib

    assert tomllib.loads(to_toml(shipped_defaults())) == shipped_defaults()


def test_no_file_gives_the_defaults():
    assert load_config(None) == shipped_defaults()
    assert load_config(None, defaults=DEFAULTS) == DEFAULTS


def test_a_file_overrides_a_subset(tmp_path):
    path = write(tmp_path, "[task9]\nduration_s = 3\nnoise_levels = [0.1]\n")
    config = load_config(path, defaults=DEFAULTS)
    duration = config["task9"]["duration_s"]
    assert duration == 3.0 and isinstance(duration, float)
    assert config["task9"]["noise_levels"] == [0.1]
    assert config["task9"]["seed"] == 2828
    assert config["study"] == {"params_set": 3}
    assert DEFAULTS["task9"]["noise_levels"] == [0.0, 0.2, 0.4], "defaults not modified"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[task7]\nx = 1\n", r"unknown table \[task7\]"),
        ("[task9]\nhorizon = 1\n", r"unknown key task9\.horizon"),
        ("[task9]\nseed = 1.5\n", r"task9\.seed must be an integer"),
        ("[task9]\nseed = true\n", r"task9\.seed must be an integer"),
        ("[task9]\nseed = -1\n", r"task9\.seed must be a seed"),
        ("[task9]\nduration_s = '3'\n", r"task9\.duration_s must be a number"),
        ("[task9]\nduration_s = 0.0\n", r"task9\.duration_s must be positive"),
        ("[task9]\nduration_s = nan\n", r"task9\.duration_s must be finite"),
        ("[task9]\nnoise_levels = [0.2, -0.1]\n", r"task9\.noise_levels must not be negative"),
        ("[task9]\nnoise_levels = 0.2\n", r"task9\.noise_levels must be a list"),
        ("[task9]\nu_bounds_nm = [5.0]\n", r"task9\.u_bounds_nm must have 2 entries"),
        ("[task9]\nu_bounds_nm = [5.0, -5.0]\n", r"u_min < u_max"),
        ("[task9]\nQ_diag = [1.0, 2.0, 'a']\n", r"task9\.Q_diag\[2\] must be a number"),
        ("[task9]\nmethod = 4\n", r"task9\.method must be a string"),
        ("[task9]\nenabled = 1\n", r"task9\.enabled must be true or false"),
        ("[task9]\nhorizon_steps = 0\n", r"task9\.horizon_steps must be at least 1 step"),
        ("[study]\nparams_set = 4\n", r"study\.params_set must be a parameter set"),
        ("task9 = 3\n", r"task9 .* must be a table"),
        ("[task9\n", r"not valid TOML"),
    ],
)
def test_bad_files_are_rejected_naming_the_key(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        load_config(write(tmp_path, text), defaults=DEFAULTS)


def test_word_settings_that_take_lists(tmp_path):
    path = write(tmp_path, "[task3]\nQT = [100, 100, 10, 10]\n[task2]\ncurve_types = ['cubic']\n")
    config = load_config(path)
    assert config["task3"]["QT"] == [100.0, 100.0, 10.0, 10.0]
    assert config["task2"]["curve_types"] == ["cubic"]
    with pytest.raises(ValueError, match=r"task3\.QT\[1\] must be a number"):
        load_config(write(tmp_path, "[task3]\nQT = [1.0, 'a']\n"))
    with pytest.raises(ValueError, match=r"task3\.QT must be non-negative"):
        load_config(write(tmp_path, "[task3]\nQT = [1.0, -1.0, 1.0, 1.0]\n"))


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_check_value_keeps_good_values():
    assert check_value("t.fps", 30, 50.0) == 30.0
    assert check_value("t.armijo_c", 1e-4, 0.5) == 1e-4
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        check_value("t.armijo_c", 1.0, 0.5)
    with pytest.raises(ValueError, match="finite"):
        check_value("t.gain", math.inf, 2.0)
