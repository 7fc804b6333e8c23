"""The study's configuration: every number of Tasks 0-5 in one TOML file.

The shipped `default_study.toml` holds the seed's values: a ``[study]`` table (the
parameter set) and one table per task whose keys are that task module's
``DEFAULT_SETTINGS``. A user's file (``flexarm run --config FILE``) overrides any
subset; it is checked key by key against the defaults:

- a table or key the study does not have is rejected;
- a value must have the type of the default (a float setting takes an integer too;
  a list of numbers or words takes any number of them; `LIST_ALTERNATIVES` names the
  word settings that also take a list);
- numbers must be finite and within the key's range (`RANGES`).

Every error is a ValueError that names the offending key as ``table.key``.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

from flexarm_drake.tasks import TASKS

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, packaged as tomli
    import tomli as tomllib

DEFAULT_STUDY_FILE = "default_study.toml"
STUDY_DEFAULTS = {"params_set": 3}


@dataclasses.dataclass(frozen=True)
class Interval:
    """Allowed values of a number: low <= x <= high (or < where the end is open)."""

    low: float | None
    high: float | None
    what: str
    low_open: bool = False
    high_open: bool = False

    def contains(self, number: float) -> bool:
        if self.low is not None and (number <= self.low if self.low_open else number < self.low):
            return False
        return self.high is None or (number < self.high if self.high_open else number <= self.high)


# Key name -> the interval its value (or every number in it) must lie in. Keys of every
# table share one meaning.
RANGES = {
    "params_set": Interval(1, 3, "a parameter set of the seed's table, 1 to 3"),
    "seed": Interval(0, 2**32 - 1, "a seed, 0 to 2**32 - 1"),
    "dt_s": Interval(1e-6, 0.1, "a time step of 1e-6 to 0.1 s"),
    "fps": Interval(1.0, 256.0, "a frame rate of 1 to 256 frames per second"),
    "tolerance": Interval(0.0, None, "a positive tolerance", low_open=True),
    "max_iterations": Interval(1, 10_000, "1 to 10000 iterations"),
    "armijo_max_trials": Interval(1, 100, "1 to 100 line-search trials"),
    "armijo_c": Interval(0.0, 1.0, "strictly between 0 and 1", True, True),
    "armijo_beta": Interval(0.0, 1.0, "strictly between 0 and 1", True, True),
    "armijo_initial_step": Interval(0.0, 1.0, "in (0, 1]", low_open=True),
    "fixed_step": Interval(0.0, 1.0, "0 (Armijo's rule) or a fixed step in (0, 1]"),
    "input_weight": Interval(0.0, None, "positive (R positive definite)", low_open=True),
    "horizon_steps": Interval(1, 100_000, "at least 1 step"),
    "mpc_horizon_steps": Interval(1, 100_000, "at least 1 step"),
    "quick_mpc_horizon_steps": Interval(1, 100_000, "at least 1 step"),
    "quick_horizon_steps": Interval(1, 100_000, "at least 1 step"),
    "move_blocks": Interval(1, 100_000, "at least 1 block"),
    "mpc_move_blocks": Interval(1, 100_000, "at least 1 block"),
    "R": Interval(0.0, None, "positive (R positive definite)", low_open=True),
    "mpc_R": Interval(0.0, None, "positive (R positive definite)", low_open=True),
    "Q_diagonal": Interval(0.0, None, "non-negative (Q positive semidefinite)"),
    "mpc_Q_diagonal": Interval(0.0, None, "non-negative (Q positive semidefinite)"),
    "QT": Interval(0.0, None, "non-negative (QT positive semidefinite)"),
    "mass_error_fraction": Interval(-0.9, 10.0, "a relative mass error of -0.9 to 10"),
}
# Keys whose default is a word but that also take a list (like this one).
LIST_ALTERNATIVES = {
    "QT": [0.0, 0.0, 0.0, 0.0],  # the diagonal of the terminal weight instead of "dare"
    "curve_types": ["exponential"],  # one segment shape per segment
}
# Other keys: a name containing one of these words must not be negative; a name with
# one of these suffixes must be positive.
NON_NEGATIVE_WORDS = ("noise", "level", "fraction", "gain", "weight", "relative")
POSITIVE_SUFFIXES = ("_s", "_hz")


def task_defaults() -> dict:
    """{"study": STUDY_DEFAULTS, "task0": task0.DEFAULT_SETTINGS, ...} (deep copies)."""
    defaults = {"study": dict(STUDY_DEFAULTS)}
    for name, module_name in TASKS.items():
        module = importlib.import_module(module_name)
        defaults[name] = copy.deepcopy(module.DEFAULT_SETTINGS)
    return defaults


def read_toml(path) -> dict:
    """Parse a TOML file; a syntax error becomes a ValueError naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as stream:
            return tomllib.load(stream)
    except FileNotFoundError:
        raise ValueError(f"config file {path} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"config file {path} is not valid TOML: {error}") from None


def shipped_defaults() -> dict:
    """The shipped `default_study.toml`, parsed."""
    text = resources.files("flexarm_drake").joinpath(DEFAULT_STUDY_FILE).read_text()
    return tomllib.loads(text)


def load_config(path=None, *, defaults: Mapping | None = None) -> dict:
    """The study configuration: the shipped defaults overridden by the file at ``path``.

    Parameters
    ----------
    path : path, optional
        A user's TOML file; None means the defaults alone.
    defaults : mapping, optional
        The defaults to check against (None: the shipped file).

    Returns
    -------
    dict
        {"study": {...}, "task0": {...}, ..., "task5": {...}}, every key present.

    Raises
    ------
    ValueError
        Naming the file or the ``table.key`` that is unknown, of the wrong type or out
        of range.
    """
    config = copy.deepcopy(dict(defaults)) if defaults is not None else shipped_defaults()
    if path is None:
        return config
    overrides = read_toml(path)
    for table, values in overrides.items():
        if table not in config:
            raise ValueError(
                f"unknown table [{table}] in {path}; expected some of {sorted(config)}"
            )
        if not isinstance(values, Mapping):
            raise ValueError(f"{table} in {path} must be a table [{table}]; got a value")
        for key, value in values.items():
            if key not in config[table]:
                raise ValueError(
                    f"unknown key {table}.{key} in {path}; [{table}] has {sorted(config[table])}"
                )
            name = f"{table}.{key}"
            config[table][key] = check_value(name, value, config[table][key])
    return config


def check_value(name: str, value, default):
    """``value`` checked against the type of ``default`` and the range of its key."""
    key = name.rsplit(".", 1)[-1]
    if isinstance(value, list) and key in LIST_ALTERNATIVES:
        default = LIST_ALTERNATIVES[key]
    value = _check_type(name, value, default)
    for number in _numbers(value):
        if not math.isfinite(number):
            raise ValueError(f"{name} must be finite; got {value!r}")
        _check_range(name, key, number)
    if key.endswith("bounds_nm") and isinstance(value, list):
        if isinstance(default, list) and len(value) != len(default):
            raise ValueError(f"{name} must have {len(default)} entries; got {value!r}")
        if len(value) == 2 and not value[0] < value[1]:
            raise ValueError(f"{name} must be [u_min, u_max] with u_min < u_max; got {value!r}")
    return value


def _check_type(name: str, value, default):
    if default is None:
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false; got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an integer; got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} must be a number; got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string; got {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ValueError(f"{name} must be a list like {default!r}; got {value!r}")
        if default and len(set(map(type, default))) == 1 and not isinstance(default[0], list):
            # A list of like scalars (levels, angles): any length, each like the first.
            return [_check_type(f"{name}[{i}]", item, default[0]) for i, item in enumerate(value)]
        if len(value) != len(default):
            raise ValueError(f"{name} must have {len(default)} entries; got {value!r}")
        return [
            _check_type(f"{name}[{i}]", item, like)
            for i, (item, like) in enumerate(zip(value, default))
        ]
    return value


def _numbers(value):
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        yield float(value)
    elif isinstance(value, list):
        for item in value:
            yield from _numbers(item)


def _check_range(name: str, key: str, number: float) -> None:
    interval = RANGES.get(key)
    if interval is not None:
        if not interval.contains(number):
            raise ValueError(f"{name} must be {interval.what}; got {number!r}")
    elif any(word in key for word in NON_NEGATIVE_WORDS) and number < 0.0:
        raise ValueError(f"{name} must not be negative; got {number!r}")
    elif key.endswith(POSITIVE_SUFFIXES) and number <= 0.0:
        raise ValueError(f"{name} must be positive; got {number!r}")


def to_toml(config: Mapping) -> str:
    """TOML text of a configuration (tables of scalars, strings and lists)."""
    lines = []
    for table, values in config.items():
        lines.append(f"[{table}]")
        for key, value in values.items():
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise ValueError(f"cannot write {value!r} to TOML")
