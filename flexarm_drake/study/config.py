"""The study's configuration: every number of Tasks 0-6 in one TOML file, checked up front.

The shipped `default_study.toml` holds the seed's values: a ``[study]`` table (the
parameter set) and one table per task whose keys are that task module's
``DEFAULT_SETTINGS`` (the single source of the defaults). `SCHEMA` gives every key of
every table an explicit `Setting`: its type, unit, allowed range or words and list
length; nothing is guessed from a key's name. A user's file (``flexarm run --config
FILE``) overrides any subset, and `load_config` checks the whole configuration before
any task runs:

- a table or key the study does not have is rejected;
- every value must match its `Setting` (a float setting takes an integer too);
- `check_study` then checks what involves several keys or the model: knots and
  times, the number of time steps (`MAX_TIME_STEPS`), input bounds that must contain
  the reference torque, the memory of the MPC's precomputed QP data.

Every error is a ValueError that names the offending key as ``table.key``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

from flexarm_drake.study.tasks import TASKS, task_module

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, packaged as tomli
    import tomli as tomllib

DEFAULT_STUDY_FILE = "default_study.toml"
STUDY_DEFAULTS = {"params_set": 3}

# Documented upper limits (README, "Configuration"): what a run may ask for.
MAX_TIME_STEPS = 200_000  # per simulation or trajectory (26,000 by default)
MAX_DURATION_S = 120.0  # of a trajectory, a free response or a quick run
MAX_HORIZON_STEPS = 2_000  # MPC horizon (400 by default)
MAX_MPC_PRECOMPUTE_BYTES = 2 * 1024**3  # TT x blocks^2 doubles of condensed Hessians
MAX_DRAWS = 10_000_000  # of a robustness campaign (500 by default)


def _format(number, integer: bool) -> str:
    """A limit as messages print it: ``1`` for an integer setting, ``1e-06`` for a float."""
    return str(int(number)) if integer else f"{number:g}"


@dataclasses.dataclass(frozen=True)
class Setting:
    """What one configuration key accepts.

    Attributes
    ----------
    kind : {"float", "int", "bool", "word", "text"}
        Type of the value, or of each entry when ``list`` is True ("text": any string).
    low, high : float, optional
        Range of the number(s); ``low_open`` / ``high_open`` exclude the ends.
    unit : str
        Shown in messages ("s", "deg", "N m").
    words : tuple of str
        The allowed words of a "word" setting.
    list : bool
        A list of ``kind`` values, of exactly ``length`` entries when given, else of
        at least ``min_length``.
    alternative : Setting, optional
        A second form the value may take (``QT``: "dare" or 4 numbers).
    """

    kind: str
    low: float | None = None
    high: float | None = None
    # The options by name only: a unit passed by position once landed in low_open.
    _: dataclasses.KW_ONLY
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    words: tuple[str, ...] = ()
    list: bool = False
    length: int | None = None
    min_length: int = 0
    alternative: Setting | None = None

    def describe(self) -> str:
        """The accepted values in words."""
        if self.kind == "bool":
            text = "true or false"
        elif self.kind == "word":
            text = "one of " + ", ".join(f'"{word}"' for word in self.words)
        elif self.kind == "text":
            text = "a string"
        else:
            integer = self.kind == "int"
            text = "an integer" if integer else "a number"
            unit = f" {self.unit}" if self.unit else ""
            if self.low is not None and self.high is not None:
                left = "(" if self.low_open else "["
                right = ")" if self.high_open else "]"
                text += (
                    f" in {left}{_format(self.low, integer)}, {_format(self.high, integer)}"
                    f"{right}{unit}"
                )
            elif self.low is not None:
                text += f" {'>' if self.low_open else '>='} {_format(self.low, integer)}{unit}"
        if self.list:
            count = f"{self.length}" if self.length else f"at least {self.min_length}"
            text = f"a list of {count} entries, each {text}"
        if self.alternative is not None:
            text += f", or {self.alternative.describe()}"
        return text

    def check(self, name: str, value):
        """``value`` if it is acceptable (a float setting's integers become floats)."""
        try:
            return self._check(name, value)
        except ValueError:
            if self.alternative is None:
                raise
            try:
                return self.alternative._check(name, value)
            except ValueError:
                raise ValueError(f"{name} must be {self.describe()}; got {value!r}") from None

    def _check(self, name: str, value):
        if not self.list:
            return self._check_scalar(name, value)
        if not isinstance(value, list):
            raise ValueError(f"{name} must be {self.describe()}; got {value!r}")
        if (self.length is not None and len(value) != self.length) or len(value) < self.min_length:
            raise ValueError(f"{name} must be {self.describe()}; got {value!r}")
        return [self._check_scalar(f"{name}[{i}]", item) for i, item in enumerate(value)]

    def _check_scalar(self, name: str, value):
        scalar = dataclasses.replace(self, list=False, alternative=None)
        wrong = ValueError(f"{name} must be {scalar.describe()}; got {value!r}")
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise wrong
            return value
        if self.kind == "word":
            if not isinstance(value, str) or value not in self.words:
                raise wrong
            return value
        if self.kind == "text":
            if not isinstance(value, str):
                raise wrong
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise wrong
        if self.kind == "int" and not isinstance(value, int):
            raise wrong
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite; got {value!r}")
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            raise wrong
        if self.high is not None and (value >= self.high if self.high_open else value > self.high):
            raise wrong
        return int(value) if self.kind == "int" else float(value)


def _number(low=None, high=None, unit="", **options) -> Setting:
    return Setting("float", low, high, unit=unit, **options)


def _integer(low, high, unit="") -> Setting:
    return Setting("int", low, high, unit=unit)


def _numbers(low=None, high=None, unit="", **options) -> Setting:
    return Setting("float", low, high, unit=unit, list=True, **options)


FLAG = Setting("bool")
METHOD = Setting("word", words=("euler", "rk4"))
DT = _number(1e-6, 0.1, "s")
SEED = _integer(0, 2**32 - 1)
ANGLE = _number(-180.0, 180.0, "deg")
WEIGHTS = _numbers(0.0, 1e9, length=4)
POSITIVE_WEIGHT = _number(0.0, 1e9, low_open=True)
BOUNDS = _numbers(-1e6, 1e6, "N m", length=2)
NOISE_LEVEL = _number(0.0, 10.0)
NOISE_LEVELS = _numbers(0.0, 10.0, min_length=1)
HORIZON = _integer(1, MAX_HORIZON_STEPS, "steps")
QUICK_DURATION = _number(0.0, MAX_DURATION_S, "s", low_open=True)
FRACTION = _number(0.0, 1.0, high_open=True)
_CURVE_TYPES = ("sigmoid", "cubic", "exponential")

_TRAJECTORY = {
    "theta1_knots_deg": Setting("float", -180.0, 180.0, unit="deg", list=True, min_length=2),
    "knot_times_s": _numbers(0.0, MAX_DURATION_S, "s", min_length=2),
    "state_weights": WEIGHTS,
    "input_weight": POSITIVE_WEIGHT,
    "curve_types": Setting(
        "word",
        words=_CURVE_TYPES,
        alternative=Setting("word", words=_CURVE_TYPES, list=True, min_length=1),
    ),
    "zero_desired_velocities": FLAG,
    "dt_s": DT,
    "method": METHOD,
    "hessian": Setting("word", words=("exact", "regularized")),
    "max_iterations": _integer(1, 1000, "iterations"),
    "tolerance": _number(0.0, 1e3, low_open=True),
    "armijo_c": _number(0.0, 1.0, low_open=True, high_open=True),
    "armijo_beta": _number(0.0, 1.0, low_open=True, high_open=True),
    "armijo_max_trials": _integer(1, 100, "trials"),
    "armijo_initial_step": _number(0.0, 1.0, low_open=True),
    "armijo_cost_noise_relative": _number(0.0, 1e-3),
    "fixed_step": _number(0.0, 1.0),
    "armijo_plot_iterations": Setting("int", 0, 1000, list=True),
}

# Table -> key -> Setting: every key of every table of the configuration.
SCHEMA = {
    "study": {"params_set": _integer(1, 3)},
    "task0": {
        "theta1_deg": ANGLE,
        "theta2_perturbation_deg": ANGLE,
        "duration_s": _number(0.0, MAX_DURATION_S, "s", low_open=True),
        "dt_s": DT,
        "method": METHOD,
    },
    "task1": dict(_TRAJECTORY),
    "task2": {**_TRAJECTORY, "track_unconverged": FLAG},
    "task3": {
        "Q_diagonal": WEIGHTS,
        "R": POSITIVE_WEIGHT,
        "QT": Setting("word", words=("dare",), alternative=WEIGHTS),
        "x0_noise_levels": NOISE_LEVELS,
        "x0_noise_gain": _number(0.0, 100.0),
        "seed": SEED,
        "measurement_noise_fraction": _number(0.0, 1.0),
        "mass_error_fraction": _number(-0.9, 10.0),
        "continuous_plant": FLAG,
        "saturated_case": FLAG,
        "u_bounds_nm": BOUNDS,
    },
    "task4": {
        "Q_diagonal": WEIGHTS,
        "R": POSITIVE_WEIGHT,
        "horizon_steps": HORIZON,
        "move_blocks": _integer(1, MAX_HORIZON_STEPS, "blocks"),
        "terminal": Setting("word", words=("lqr", "Q")),
        "u_bounds_nm": BOUNDS,
        "tight_u_bounds_nm": BOUNDS,
        "x0_noise_levels": NOISE_LEVELS,
        "x0_noise_gain": _number(0.0, 100.0),
        "seed": SEED,
        "measurement_noise_fraction": _number(0.0, 1.0),
        "quick_duration_s": QUICK_DURATION,
        "quick_horizon_steps": HORIZON,
        "exact_comparison_levels": _numbers(0.0, 10.0),
        "exact_comparison_window_s": _number(0.0, MAX_DURATION_S, "s", low_open=True),
        "exact_comparison_move_blocks": Setting(
            "int", 1, MAX_HORIZON_STEPS, unit="blocks", list=True
        ),
        "blocking_cost_tolerance_percent": _number(0.0, 100.0, "%"),
    },
    "task5": {
        "fps": _number(1.0, 256.0, "frames per second"),
        "x0_noise_level": NOISE_LEVEL,
        "x0_noise_gain": _number(0.0, 100.0),
        "seed": SEED,
        "mpc_Q_diagonal": WEIGHTS,
        "mpc_R": POSITIVE_WEIGHT,
        "mpc_horizon_steps": HORIZON,
        "mpc_move_blocks": _integer(1, MAX_HORIZON_STEPS, "blocks"),
        "mpc_u_bounds_nm": BOUNDS,
        "quick_duration_s": QUICK_DURATION,
        "quick_mpc_horizon_steps": HORIZON,
        # 100 / n frames per second: checked by `check_study`.
        "preview_fps": _number(1.0, 50.0, "frames per second"),
        "preview_speedup": _number(0.1, 100.0),
    },
    "task6": {
        "draws": _integer(1, MAX_DRAWS, "draws"),
        "mpc_draws": _integer(0, MAX_DRAWS, "draws"),
        "seed": SEED,
        "x0_level_max": NOISE_LEVEL,
        "x0_noise_gain": _number(0.0, 100.0),
        "measurement_noise_fraction_max": FRACTION,
        "parameter_error_fraction": FRACTION,
        # A margin >= 0 keeps the reference torque inside the bounds.
        "u_margin_loose_nm": _number(0.0, 1e6, "N m"),
        "u_margin_tight_nm": _number(0.0, 1e6, "N m"),
        "Q_diagonal": WEIGHTS,
        "R": POSITIVE_WEIGHT,
        "mpc_Q_diagonal": WEIGHTS,
        "mpc_R": POSITIVE_WEIGHT,
        "mpc_horizon_steps": HORIZON,
        "mpc_move_blocks": _integer(1, MAX_HORIZON_STEPS, "blocks"),
        "success_final_error_norm": _number(0.0, 1e3, low_open=True),
        "success_max_error_norm": _number(0.0, 1e3, low_open=True),
        "divergence_error_norm": _number(0.0, 1e6, low_open=True),
        "engine": Setting("word", words=("local", "serial")),
        "scheduler": Setting("text"),
        "scheduler_timeout_s": _number(0.0, 600.0, "s", low_open=True),
        "workers": _integer(0, 1024, "workers"),
        "batch_draws": _integer(1, MAX_DRAWS, "draws"),
        "resume": FLAG,
        "animate_worst": FLAG,
        "fps": _number(1.0, 256.0, "frames per second"),
        "quick_draws": _integer(1, MAX_DRAWS, "draws"),
        "quick_mpc_draws": _integer(0, MAX_DRAWS, "draws"),
        "quick_duration_s": QUICK_DURATION,
        "quick_mpc_horizon_steps": HORIZON,
    },
}


def task_defaults() -> dict:
    """{"study": STUDY_DEFAULTS, "task0": task0.DEFAULT_SETTINGS, ...} (deep copies)."""
    defaults = {"study": dict(STUDY_DEFAULTS)}
    for name in TASKS:
        defaults[name] = copy.deepcopy(task_module(name).DEFAULT_SETTINGS)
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
    text = resources.files("flexarm_drake.study").joinpath(DEFAULT_STUDY_FILE).read_text()
    return tomllib.loads(text)


def load_config(path=None, *, params_set: int | None = None) -> dict:
    """The study configuration: the shipped defaults overridden by the file at ``path``.

    Parameters
    ----------
    path : path, optional
        A user's TOML file; None means the defaults alone.
    params_set : int, optional
        Overrides ``study.params_set`` (the command line's ``--params-set``).

    Returns
    -------
    dict
        {"study": {...}, "task0": {...}, ..., "task5": {...}}, every key present and
        checked (`SCHEMA`, `check_study`).

    Raises
    ------
    ValueError
        Naming the file or the ``table.key`` that is unknown, of the wrong type, out
        of range or inconsistent with other keys.
    """
    config = shipped_defaults()
    overrides = read_toml(path) if path is not None else {}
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
            config[table][key] = value
    if params_set is not None:
        config["study"]["params_set"] = params_set
    return check_config(config)


def check_config(config: Mapping) -> dict:
    """Every key of ``config`` checked against `SCHEMA`, then `check_study`; a checked copy."""
    checked = {}
    for table, settings in SCHEMA.items():
        values = config.get(table, {})
        missing = sorted(set(settings) - set(values))
        if missing:
            raise ValueError(f"[{table}] misses {missing}")
        unknown = sorted(set(values) - set(settings))
        if unknown:
            raise ValueError(f"unknown key {table}.{unknown[0]}; [{table}] has {sorted(settings)}")
        checked[table] = {
            key: settings[key].check(f"{table}.{key}", copy.deepcopy(value))
            for key, value in values.items()
        }
    unknown = sorted(set(config) - set(SCHEMA))
    if unknown:
        raise ValueError(f"unknown table [{unknown[0]}]; expected some of {sorted(SCHEMA)}")
    check_study(checked)
    return checked


def check_value(name: str, value):
    """``value`` checked against the `Setting` of ``name`` ("table.key")."""
    table, _, key = name.partition(".")
    if key not in SCHEMA.get(table, {}):
        raise ValueError(f"unknown key {name}")
    return SCHEMA[table][key].check(name, value)


# ----------------------------------------------------------------------------------
# Checks across keys
# ----------------------------------------------------------------------------------


def _time_steps(duration_s: float, dt_s: float) -> int:
    return round(duration_s / dt_s)


def _check_trajectory(table: str, values: dict) -> None:
    angles, times = values["theta1_knots_deg"], values["knot_times_s"]
    if len(times) != len(angles):
        raise ValueError(
            f"{table}.knot_times_s must have one time per angle of {table}.theta1_knots_deg "
            f"({len(angles)}); got {len(times)}"
        )
    if times[0] != 0.0 or any(b <= a for a, b in zip(times[:-1], times[1:])):
        raise ValueError(f"{table}.knot_times_s must start at 0 and increase; got {times}")
    steps = _time_steps(times[-1], values["dt_s"])
    if steps > MAX_TIME_STEPS:
        raise ValueError(
            f"{table}.knot_times_s and {table}.dt_s give {steps} time steps; at most "
            f"{MAX_TIME_STEPS} are allowed"
        )
    curve_types = values["curve_types"]
    if isinstance(curve_types, list) and len(curve_types) != len(times) - 1:
        raise ValueError(
            f"{table}.curve_types must be one word or {len(times) - 1} (one per segment); "
            f"got {len(curve_types)}"
        )


def reference_torque_range(config: Mapping) -> tuple[float, float]:
    """The range [N m] of the Task 2 reference's desired torque (equilibria along theta1)."""
    from flexarm_drake.model.equilibria import equilibrium
    from flexarm_drake.model.params import ArmParameters

    params = ArmParameters.from_set(config["study"]["params_set"])
    torques = [
        float(equilibrium(math.radians(angle), params)[1][0])
        for angle in config["task2"]["theta1_knots_deg"]
    ]
    return min(torques), max(torques)


def _check_bounds(name: str, bounds, torque_range) -> None:
    """Bounds in order that contain ``torque_range`` (None: order only)."""
    if not bounds[0] < bounds[1]:
        raise ValueError(f"{name} must be [u_min, u_max] with u_min < u_max; got {bounds}")
    if torque_range is None:
        return
    if not bounds[0] < torque_range[0] or not torque_range[1] < bounds[1]:
        raise ValueError(
            f"{name} {bounds} must contain the reference torque of the Task 2 trajectory "
            f"({torque_range[0]:.1f} to {torque_range[1]:.1f} N m at its knots)"
        )


def _check_mpc(
    table: str, prefix: str, values: dict, duration_s: float, dt_s: float, blocks_key=None
):
    """The condensed QP data of ``values[blocks_key]`` move blocks (default: the
    table's ``move_blocks``) fit in `MAX_MPC_PRECOMPUTE_BYTES`."""
    blocks_key = blocks_key or f"{prefix}move_blocks"
    for horizon_key, duration in (
        (f"{prefix}horizon_steps", duration_s),
        (f"quick_{prefix}horizon_steps", min(duration_s, values["quick_duration_s"])),
    ):
        horizon = values[horizon_key]
        steps = _time_steps(duration, dt_s)
        blocks = min(values[blocks_key], horizon)
        size = steps * blocks**2 * 8
        if size > MAX_MPC_PRECOMPUTE_BYTES:
            raise ValueError(
                f"{table}.{blocks_key} ({blocks} blocks of {table}.{horizon_key}) "
                f"over {steps} steps needs {size / 1024**3:.1f} GB of QP data; at most "
                f"{MAX_MPC_PRECOMPUTE_BYTES / 1024**3:g} GB are allowed"
            )


def _check_gif_frame_rate(name: str, fps: float) -> None:
    # GIF89a stores frame delays in whole centiseconds (diagrams.animation.gif_frame_delay_cs,
    # not imported here: it needs pydrake); the schema bounds fps to [1, 50].
    delay = 100.0 / fps
    if abs(delay - round(delay)) > 1e-9 * delay:
        raise ValueError(
            f"{name} must be 100 / n frames per second for a whole n (GIF delays are whole "
            f"centiseconds: 50, 25, 20, 12.5, 10, ...); got {fps:g}"
        )


def check_study(config: Mapping) -> None:
    """Checks that involve several keys (see the module docstring); ValueError naming one."""
    task0 = config["task0"]
    steps = _time_steps(task0["duration_s"], task0["dt_s"])
    if steps > MAX_TIME_STEPS:
        raise ValueError(
            f"task0.duration_s / task0.dt_s is {steps} time steps; at most {MAX_TIME_STEPS}"
        )
    for table in ("task1", "task2"):
        _check_trajectory(table, config[table])
    torque_range = reference_torque_range(config)
    duration = config["task2"]["knot_times_s"][-1]
    dt = config["task2"]["dt_s"]
    task3 = config["task3"]
    # Task 3 uses its bounds only in the saturated case.
    _check_bounds(
        "task3.u_bounds_nm",
        task3["u_bounds_nm"],
        torque_range if task3["saturated_case"] else None,
    )
    _check_bounds("task4.u_bounds_nm", config["task4"]["u_bounds_nm"], torque_range)
    _check_bounds("task5.mpc_u_bounds_nm", config["task5"]["mpc_u_bounds_nm"], torque_range)
    # Task 4's tight bounds cut into the reference torque on purpose.
    _check_bounds("task4.tight_u_bounds_nm", config["task4"]["tight_u_bounds_nm"], None)
    _check_mpc("task4", "", config["task4"], duration, dt)
    # Each blocking compared with the exact MPC is condensed over the whole reference too.
    for blocks in config["task4"]["exact_comparison_move_blocks"]:
        values = {**config["task4"], "exact_comparison_move_blocks": blocks}
        _check_mpc("task4", "", values, duration, dt, "exact_comparison_move_blocks")
    _check_mpc("task5", "mpc_", config["task5"], duration, dt)
    _check_gif_frame_rate("task5.preview_fps", config["task5"]["preview_fps"])
    _check_mpc("task6", "mpc_", config["task6"], duration, dt)
    # The campaign's own cross-key checks (draw counts, margins, the scheduler address).
    from flexarm_drake.study.tasks.task6 import check_settings as check_task6

    check_task6(config["task6"])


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
