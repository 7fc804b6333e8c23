"""The study's configuration: every number of Tasks 0-6 in one TOML file, checked up front.

The configuration is a ``[study]`` table (the parameter set) and one table per task;
`flexarm_drake.study.settings` declares each table as a frozen dataclass, the single
source of every default and of what each key accepts (`SCHEMA`, derived from them, gives
every key's `Setting`: type, unit, range or words, list length; nothing is guessed from
a key's name). The shipped `default_study.toml` holds the same defaults, commented (a
test keeps the two equal). A user's file (``flexarm run --config FILE``) overrides any
subset, and `load_config` checks the whole configuration before any task runs:

- a table or key the study does not have is rejected;
- every value must match its `Setting` (a float setting takes an integer too), and each
  table its own rules across keys (knots and times, the number of time steps, bounds in
  order, draw counts, ...: the tables' ``check``);
- `check_study` then checks what involves several tables or the model: input bounds
  that must contain the reference torque, the memory of the MPC's precomputed QP data.

Every error is a ValueError that names the offending key as ``table.key``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

from flexarm_drake.study.settings import MAX_MPC_PRECOMPUTE_BYTES, TABLES

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, packaged as tomli
    import tomli as tomllib

DEFAULT_STUDY_FILE = "default_study.toml"

# Table -> key -> Setting: every key of every table of the configuration.
SCHEMA = {table: settings.schema() for table, settings in TABLES.items()}


def task_defaults() -> dict:
    """{"study": {...}, "task0": {...}, ...}: every table's defaults (`TABLES`), as JSON values."""
    return {table: settings().as_dict() for table, settings in TABLES.items()}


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
    """The study configuration: the defaults (`task_defaults`) overridden by the file at
    ``path``.

    Parameters
    ----------
    path : path, optional
        A user's TOML file; None means the defaults alone.
    params_set : int, optional
        Overrides ``study.params_set`` (the command line's ``--params-set``).

    Returns
    -------
    dict
        {"study": {...}, "task0": {...}, ..., "task6": {...}}, every key present and
        checked (`check_config`), its values JSON values.

    Raises
    ------
    ValueError
        Naming the file or the ``table.key`` that is unknown, of the wrong type, out
        of range or inconsistent with other keys.
    """
    config = task_defaults()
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
    """A checked copy of ``config``: every table checked by its settings class (`TABLES`:
    each key's `Setting`, then the table's own rules), then `check_study`."""
    checked = {}
    for table, settings in TABLES.items():
        values = config.get(table, {})
        keys = settings.schema()
        missing = sorted(set(keys) - set(values))
        if missing:
            raise ValueError(f"[{table}] misses {missing}")
        checked[table] = settings.from_mapping(values).as_dict()
    unknown = sorted(set(config) - set(TABLES))
    if unknown:
        raise ValueError(f"unknown table [{unknown[0]}]; expected some of {sorted(TABLES)}")
    check_study(checked)
    return checked


def check_value(name: str, value):
    """``value`` checked against the `Setting` of ``name`` ("table.key")."""
    table, _, key = name.partition(".")
    if key not in SCHEMA.get(table, {}):
        raise ValueError(f"unknown key {name}")
    return SCHEMA[table][key].check(name, value)


# ----------------------------------------------------------------------------------
# Checks across tables
# ----------------------------------------------------------------------------------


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


def _check_contains(name: str, bounds, torque_range) -> None:
    """Bounds (in order: their table checked that) that contain ``torque_range``."""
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
        steps = round(duration / dt_s)
        blocks = min(values[blocks_key], horizon)
        size = steps * blocks**2 * 8
        if size > MAX_MPC_PRECOMPUTE_BYTES:
            raise ValueError(
                f"{table}.{blocks_key} ({blocks} blocks of {table}.{horizon_key}) "
                f"over {steps} steps needs {size / 1024**3:.1f} GB of QP data; at most "
                f"{MAX_MPC_PRECOMPUTE_BYTES / 1024**3:g} GB are allowed"
            )


def check_study(config: Mapping) -> None:
    """The checks that involve several tables or the model (see the module docstring) of
    a configuration whose tables are checked; ValueError naming a key."""
    torque_range = reference_torque_range(config)
    # Task 3 uses its bounds only in the saturated case; Task 4's tight bounds cut into
    # the reference torque on purpose.
    if config["task3"]["saturated_case"]:
        _check_contains("task3.u_bounds_nm", config["task3"]["u_bounds_nm"], torque_range)
    _check_contains("task4.u_bounds_nm", config["task4"]["u_bounds_nm"], torque_range)
    _check_contains("task5.mpc_u_bounds_nm", config["task5"]["mpc_u_bounds_nm"], torque_range)
    # The MPCs of Tasks 4-6 condense their QP over the whole Task 2 reference.
    duration = config["task2"]["knot_times_s"][-1]
    dt = config["task2"]["dt_s"]
    _check_mpc("task4", "", config["task4"], duration, dt)
    # Each blocking compared with the exact MPC is condensed over the whole reference too.
    for blocks in config["task4"]["exact_comparison_move_blocks"]:
        values = {**config["task4"], "exact_comparison_move_blocks": blocks}
        _check_mpc("task4", "", values, duration, dt, "exact_comparison_move_blocks")
    _check_mpc("task5", "mpc_", config["task5"], duration, dt)
    _check_mpc("task6", "mpc_", config["task6"], duration, dt)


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
