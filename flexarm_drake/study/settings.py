"""The study's settings: one frozen dataclass per table of the configuration.

`StudySettings` (``[study]``), `Task0Settings` ... `Task6Settings` (``[task0]`` ...) and
the controller designs that several tasks share, `TvlqrSettings` (``[tvlqr]``) and
`MpcSettings` (``[mpc]``), declare every setting of the study. A field's default is the
study's value, its type is its annotation (``float``, ``int``, ``bool``, ``str``, a
``Literal`` of words, ``tuple[float, ...]`` for a list, a union for a key that takes two
forms) and its `Limits`, given with `setting`, hold what the type does not say: range,
unit, length of a list. A field whose type is a design (``mpc: MpcSettings``) is the
task's copy of that table, which `flexarm_drake.study.config` resolves from ``[mpc]``
and the task's own overrides (``[task6.mpc]``).

An instance is always checked: making one (directly, with `dataclasses.replace` or with
`SettingsTable.from_mapping`) checks every field, then the table's rules across its keys
(``check``). Errors are ValueErrors that name the key as ``table.key``; a key of an
older configuration names its new place. This module imports neither pydrake nor a task
module: the command line checks a configuration before Drake loads.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import ClassVar, Literal

from flexarm_drake.model import references
from flexarm_drake.model.params import DEFAULT_PARAMETER_SET

# Documented upper limits (README, "Configuration"): what a run may ask for.
MAX_TIME_STEPS = 200_000  # per simulation or trajectory (26,000 by default)
MAX_DURATION_S = 120.0  # of a trajectory, a free response or a tracked stretch
MAX_HORIZON_STEPS = 2_000  # MPC horizon (400 by default)
MAX_DRAWS = 10_000_000  # of a robustness campaign (500 by default)
MAX_MPC_PRECOMPUTE_BYTES = 2 * 1024**3  # TT x blocks^2 doubles of condensed Hessians

# The report's initial perturbation and the study's random seed, shared by Tasks 3-6.
SEED = 2828
PERTURBATION_GAIN = 2.0

Method = Literal["euler", "rk4"]
CurveType = Literal["sigmoid", "cubic", "exponential"]
WholeOrSeconds = Literal["all"] | float


@dataclasses.dataclass(frozen=True)
class Limits:
    """What a key accepts besides its type: the range of its numbers (``low_open`` /
    ``high_open`` exclude the ends), their unit, and the length of a list (exactly
    ``length`` entries when given, else at least ``min_length``)."""

    low: float | None = None
    high: float | None = None
    _: dataclasses.KW_ONLY
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    length: int | None = None
    min_length: int = 0


_UNIONS = (typing.Union, types.UnionType)


def _format(number, integer: bool) -> str:
    return str(int(number)) if integer else f"{number:g}"


def describe(kind, limits: Limits) -> str:
    """The values of type ``kind`` within ``limits``, in words."""
    origin = typing.get_origin(kind)
    if origin in _UNIONS:
        return ", or ".join(describe(option, limits) for option in typing.get_args(kind))
    if origin is tuple:
        count = limits.length or f"at least {limits.min_length}"
        return f"a list of {count} entries, each {describe(typing.get_args(kind)[0], limits)}"
    if origin is Literal:
        return "one of " + ", ".join(f'"{word}"' for word in typing.get_args(kind))
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    integer = kind is int
    text = "an integer" if integer else "a number"
    unit = f" {limits.unit}" if limits.unit else ""
    low, high = limits.low, limits.high
    if low is not None and high is not None:
        left, right = "(" if limits.low_open else "[", ")" if limits.high_open else "]"
        text += f" in {left}{_format(low, integer)}, {_format(high, integer)}{right}{unit}"
    elif low is not None:
        text += f" {'>' if limits.low_open else '>='} {_format(low, integer)}{unit}"
    return text


def check(kind, limits: Limits, name: str, value):
    """``value`` as a JSON value if it is of type ``kind`` within ``limits`` (an integer
    for a float becomes a float, a tuple a list); else ValueError naming ``name``."""
    origin = typing.get_origin(kind)
    wrong = ValueError(f"{name} must be {describe(kind, limits)}; got {value!r}")
    if origin in _UNIONS:
        for option in typing.get_args(kind):
            try:
                return check(option, limits, name, value)
            except ValueError:
                pass
        raise wrong
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) < limits.min_length:
            raise wrong
        if limits.length is not None and len(value) != limits.length:
            raise wrong
        item = typing.get_args(kind)[0]
        return [check(item, limits, f"{name}[{i}]", entry) for i, entry in enumerate(value)]
    if origin is Literal:
        if not isinstance(value, str) or value not in typing.get_args(kind):
            raise wrong
        return value
    if kind in (bool, str):
        if not isinstance(value, kind):
            raise wrong
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise wrong
    if kind is int and not isinstance(value, int):
        raise wrong
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite; got {value!r}")
    low, high = limits.low, limits.high
    if low is not None and (value <= low if limits.low_open else value < low):
        raise wrong
    if high is not None and (value >= high if limits.high_open else value > high):
        raise wrong
    return kind(value)


def setting(default, limits: Limits = Limits(), doc: str = ""):
    """A dataclass field: its ``default`` (a tuple for a list), its `Limits` and a short
    description (``metadata["limits"]``, ``metadata["doc"]``)."""
    return dataclasses.field(default=default, metadata={"limits": limits, "doc": doc})


def with_default(table: type, name: str, default):
    """The field ``name`` of ``table`` with another default (a subclass's own value)."""
    field = next(field for field in dataclasses.fields(table) if field.name == name)
    return setting(default, field.metadata["limits"], field.metadata["doc"])


@dataclasses.dataclass(frozen=True)
class Setting:
    """What one key accepts: its type (the field's annotation) and its `Limits`."""

    kind: object
    limits: Limits
    doc: str = ""

    def describe(self) -> str:
        return describe(self.kind, self.limits)

    def check(self, name: str, value):
        return check(self.kind, self.limits, name, value)


# Keys of older configurations and where each went ([taskN.mpc] and [taskN.tvlqr]
# override a design's key for one task).
_QUICK = "moved to the --quick overlay, flexarm_drake/study/quick_study.toml"
RETIRED = {
    "task3": {
        "Q_diagonal": "use tvlqr.Q_diagonal",
        "R": "use tvlqr.R",
        "QT": "use tvlqr.QT",
        "x0_noise_levels": "renamed task3.x0_perturbation_levels",
        "x0_noise_gain": "renamed task3.x0_perturbation_gain",
    },
    "task4": {
        "Q_diagonal": "use mpc.Q_diagonal",
        "R": "use mpc.R",
        "horizon_steps": "use mpc.horizon_steps",
        "move_blocks": "use mpc.move_blocks",
        "terminal": "use mpc.terminal",
        "u_bounds_nm": "use mpc.u_bounds_nm",
        "x0_noise_levels": "renamed task4.x0_perturbation_levels",
        "x0_noise_gain": "renamed task4.x0_perturbation_gain",
        "quick_duration_s": _QUICK + " (task4.duration_s)",
        "quick_horizon_steps": _QUICK + " (mpc.horizon_steps)",
    },
    "task5": {
        "mpc_Q_diagonal": "use mpc.Q_diagonal",
        "mpc_R": "use mpc.R",
        "mpc_horizon_steps": "use mpc.horizon_steps",
        "mpc_move_blocks": "use mpc.move_blocks",
        "mpc_u_bounds_nm": "use mpc.u_bounds_nm",
        "x0_noise_level": "renamed task5.x0_perturbation_level",
        "x0_noise_gain": "renamed task5.x0_perturbation_gain",
        "quick_duration_s": _QUICK + " (task5.duration_s)",
        "quick_mpc_horizon_steps": _QUICK + " (mpc.horizon_steps)",
    },
    "task6": {
        "Q_diagonal": "use tvlqr.Q_diagonal",
        "R": "use tvlqr.R",
        "mpc_Q_diagonal": "use mpc.Q_diagonal",
        "mpc_R": "use mpc.R",
        "mpc_horizon_steps": "use mpc.horizon_steps",
        "mpc_move_blocks": "use mpc.move_blocks",
        "x0_noise_gain": "renamed task6.x0_perturbation_gain",
        "quick_draws": _QUICK + " (task6.draws)",
        "quick_mpc_draws": _QUICK + " (task6.mpc_draws)",
        "quick_duration_s": _QUICK + " (task6.duration_s)",
        "quick_mpc_horizon_steps": _QUICK + " (task6.mpc.horizon_steps)",
    },
}


def _is_table(kind) -> bool:
    return isinstance(kind, type) and issubclass(kind, SettingsTable)


@functools.cache
def _kinds(table: type) -> dict:
    """{key: annotation} of the dataclass ``table``, its annotations evaluated."""
    hints = typing.get_type_hints(table)
    return {field.name: hints[field.name] for field in dataclasses.fields(table)}


class SettingsTable:
    """What every table's dataclass offers; the subclasses declare the fields."""

    # The table's name in the configuration ("task4"): the ``table`` of ``table.key``.
    TABLE: ClassVar[str] = ""

    def __post_init__(self):
        self._validate(self.TABLE)

    def _validate(self, table: str) -> None:
        for field in dataclasses.fields(self):
            kind, value, name = (
                _kinds(type(self))[field.name],
                getattr(self, field.name),
                field.name,
            )
            if _is_table(kind):
                value = kind.from_mapping(value, table=f"{table}.{name}")
            else:
                value = check(kind, field.metadata["limits"], f"{table}.{name}", value)
                value = tuple(value) if isinstance(value, list) else value
            object.__setattr__(self, name, value)
        self.check(table)

    def check(self, table: str) -> None:
        """The table's rules across its keys (ValueError naming ``table.key``); none here."""

    @classmethod
    def schema(cls) -> dict[str, Setting]:
        """{key: Setting} of the table's own keys (designs aside), in the file's order."""
        return {
            field.name: Setting(
                _kinds(cls)[field.name], field.metadata["limits"], field.metadata["doc"]
            )
            for field in dataclasses.fields(cls)
            if not _is_table(_kinds(cls)[field.name])
        }

    @classmethod
    def designs(cls) -> tuple[str, ...]:
        """The shared designs the table holds its copy of ("tvlqr", "mpc")."""
        return tuple(name for name, kind in _kinds(cls).items() if _is_table(kind))

    @classmethod
    def from_mapping(cls, values=None, *, table: str | None = None):
        """The table's settings: the defaults overridden by ``values``.

        Parameters
        ----------
        values : mapping, instance of the class or None
            Overrides of any subset of the keys (a design's key by a nested mapping,
            ``{"mpc": {"R": 1e-3}}``); an instance is returned as it is; None: the
            defaults.
        table : str, optional
            The name errors give the table (default: ``TABLE``).

        Raises
        ------
        ValueError
            If ``values`` is not a mapping, names a key the table does not have
            (``unknown key task4.horizon; [task4] has [...]``, or where an older key
            went) or holds a value its key refuses (``mpc.R must be a number in (0,
            1e+09]; got -1``).
        """
        table = table or cls.TABLE
        if isinstance(values, cls):
            return values
        values = {} if values is None else values
        if not isinstance(values, Mapping):
            raise ValueError(f"{table} settings must be a mapping; got {type(values).__name__}")
        fields = {field.name: field for field in dataclasses.fields(cls)}
        for key in values:
            if key in RETIRED.get(table, {}):
                raise ValueError(f"{table}.{key} is no longer a key; {RETIRED[table][key]}")
            if key not in fields:
                raise ValueError(f"unknown key {table}.{key}; [{table}] has {sorted(fields)}")
        settings = cls.__new__(cls)
        for name, field in fields.items():
            object.__setattr__(settings, name, values.get(name, field.default))
        settings._validate(table)
        return settings

    def as_dict(self) -> dict:
        """{key: value} in the file's order, as JSON and TOML values (lists; a design as
        a nested dict)."""
        values = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, SettingsTable):
                value = value.as_dict()
            values[field.name] = list(value) if isinstance(value, tuple) else value
        return values


def _time_steps(duration_s: float, dt_s: float) -> int:
    return round(duration_s / dt_s)


def _check_bounds_order(name: str, bounds) -> None:
    if not bounds[0] < bounds[1]:
        raise ValueError(f"{name} must be [u_min, u_max] with u_min < u_max; got {list(bounds)}")


ANGLE = Limits(-180.0, 180.0, unit="deg")
DT = Limits(1e-6, 0.1, unit="s")
SEEDS = Limits(0, 2**32 - 1)
WEIGHTS = Limits(0.0, 1e9, length=4)
POSITIVE_WEIGHT = Limits(0.0, 1e9, low_open=True)
BOUNDS = Limits(-1e6, 1e6, unit="N m", length=2)
MARGIN = Limits(0.0, 1e6, unit="N m")
LEVEL = Limits(0.0, 10.0)
LEVELS = Limits(0.0, 10.0, min_length=1)
GAIN = Limits(0.0, 100.0)
NOISE_FRACTION = Limits(0.0, 1.0)
FRACTION = Limits(0.0, 1.0, high_open=True)
HORIZON = Limits(1, MAX_HORIZON_STEPS, unit="steps")
BLOCKS = Limits(1, MAX_HORIZON_STEPS, unit="blocks")
DURATION = Limits(0.0, MAX_DURATION_S, low_open=True, unit="s")
FRAME_RATE = Limits(1.0, 256.0, unit="frames per second")
DRAWS = Limits(1, MAX_DRAWS, unit="draws")
ERROR_NORM = Limits(0.0, 1e3, low_open=True)
UNIT_INTERVAL_OPEN = Limits(0.0, 1.0, low_open=True, high_open=True)
TRACKED = "Tracked: the first duration_s of the Task 2 reference, or all of it."


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudySettings(SettingsTable):
    """``[study]``: what every task shares."""

    TABLE = "study"

    params_set: int = setting(
        DEFAULT_PARAMETER_SET, Limits(1, 3), "Parameter set of the report's table (1-3)."
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task0Settings(SettingsTable):
    """``[task0]``: the free response from the equilibrium at theta1, second joint
    perturbed, discrete and continuous plants side by side."""

    TABLE = "task0"

    theta1_deg: float = setting(30.0, ANGLE, "The equilibrium's first joint angle.")
    theta2_perturbation_deg: float = setting(10.0, ANGLE, "Added to the second joint.")
    duration_s: float = setting(10.0, DURATION, "Simulated time.")
    dt_s: float = setting(1e-3, DT, "The discrete plant's time step.")
    method: Method = setting("euler", doc="The discrete plant's integration.")

    def check(self, table: str) -> None:
        steps = _time_steps(self.duration_s, self.dt_s)
        if steps > MAX_TIME_STEPS:
            raise ValueError(
                f"{table}.duration_s / {table}.dt_s is {steps} time steps; at most "
                f"{MAX_TIME_STEPS}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrajectorySettings(SettingsTable):
    """What determines an optimal trajectory of Tasks 1 and 2: the desired curve, the
    cost's weights and the Newton's-like method's settings. These fields, and only
    these, are the stored trajectory's settings (`flexarm_drake.study.trajectories`).
    The report's values, except the Armijo constant c = 1e-4 instead of 0.5 (see
    `flexarm_drake.control.newton.ArmijoSettings`) and the exact Hessian near the optimum.
    """

    theta1_knots_deg: tuple[float, ...] = setting(
        dataclasses.MISSING,
        Limits(-180.0, 180.0, unit="deg", min_length=2),
        "The desired first joint angle at the knots (the second link hanging down).",
    )
    knot_times_s: tuple[float, ...] = setting(
        dataclasses.MISSING,
        Limits(0.0, MAX_DURATION_S, unit="s", min_length=2),
        "The knots' times: from 0, increasing.",
    )
    state_weights: tuple[float, ...] = setting(
        dataclasses.MISSING, WEIGHTS, "The diagonal of the cost's Q."
    )
    input_weight: float = setting(1e-3, POSITIVE_WEIGHT, "The cost's scalar R.")
    curve_types: CurveType | tuple[CurveType, ...] = setting(
        "exponential",
        Limits(min_length=1),
        'Segment shape ("exponential": the report\'s spline), or one per segment.',
    )
    zero_desired_velocities: bool = setting(
        False, doc="True: the report's zero desired velocities; False: the derivatives."
    )
    dt_s: float = setting(1e-3, DT, "Time step.")
    method: Method = setting("euler", doc="Discretization.")
    hessian: Literal["exact", "regularized"] = setting(
        "exact",
        doc='"exact": Newton\'s step where the LQ problem is convex; "regularized": the '
        "report's Hessian without the dynamics' second derivatives.",
    )
    max_iterations: int = setting(50, Limits(1, 1000, unit="iterations"), "Newton iterations.")
    tolerance: float = setting(1e-6, Limits(0.0, 1e3, low_open=True), "On ||grad J||.")
    armijo_c: float = setting(1e-4, UNIT_INTERVAL_OPEN, "Armijo's sufficient-decrease constant.")
    armijo_beta: float = setting(0.7, UNIT_INTERVAL_OPEN, "Armijo's step reduction.")
    armijo_max_trials: int = setting(20, Limits(1, 100, unit="trials"), "Steps tried per search.")
    armijo_initial_step: float = setting(1.0, Limits(0.0, 1.0, low_open=True), "First step.")
    armijo_cost_noise_relative: float = setting(
        1e-13,
        Limits(0.0, 1e-3),
        "Below this relative predicted decrease round-off decides: the full step is "
        "taken when it lowers ||grad J||.",
    )
    fixed_step: float = setting(
        0.0,
        Limits(0.0, 1.0),
        "0: Armijo's rule; a step in (0, 1]: that step every iteration, no decrease test.",
    )

    def check(self, table: str) -> None:
        angles, times = self.theta1_knots_deg, self.knot_times_s
        if len(times) != len(angles):
            raise ValueError(
                f"{table}.knot_times_s must have one time per angle of {table}.theta1_knots_deg "
                f"({len(angles)}); got {len(times)}"
            )
        if times[0] != 0.0 or any(b <= a for a, b in zip(times[:-1], times[1:])):
            raise ValueError(
                f"{table}.knot_times_s must start at 0 and increase; got {list(times)}"
            )
        steps = _time_steps(times[-1], self.dt_s)
        if steps > MAX_TIME_STEPS:
            raise ValueError(
                f"{table}.knot_times_s and {table}.dt_s give {steps} time steps; at most "
                f"{MAX_TIME_STEPS} are allowed"
            )
        if isinstance(self.curve_types, tuple) and len(self.curve_types) != len(times) - 1:
            raise ValueError(
                f"{table}.curve_types must be one word or {len(times) - 1} (one per segment); "
                f"got {len(self.curve_types)}"
            )

    def problem(self) -> dict:
        """{key: value} of the fields that determine the trajectory (JSON values)."""
        values = self.as_dict()
        return {field.name: values[field.name] for field in dataclasses.fields(TrajectorySettings)}


PLOT_ITERATIONS = Limits(0, 1000)
_PLOT_DOC = "Iterations whose Armijo line search is plotted (figures only)."


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task1Settings(TrajectorySettings):
    """``[task1]``: the optimal transition from +60 to -60 deg (16 s); positions and
    velocities weigh the same."""

    TABLE = "task1"

    theta1_knots_deg: tuple[float, ...] = with_default(
        TrajectorySettings, "theta1_knots_deg", references.TASK1_THETA1_DEG
    )
    knot_times_s: tuple[float, ...] = with_default(
        TrajectorySettings, "knot_times_s", references.TASK1_KNOT_TIMES
    )
    state_weights: tuple[float, ...] = with_default(
        TrajectorySettings, "state_weights", (12.0, 12.0, 12.0, 12.0)
    )
    armijo_plot_iterations: tuple[int, ...] = setting((0, 2, 4), PLOT_ITERATIONS, _PLOT_DOC)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task2Settings(TrajectorySettings):
    """``[task2]``: the optimal trajectory through 60, -30, 45, 90 and back to 60 deg
    (26 s), the one Tasks 3-6 track; positions weigh more than velocities."""

    TABLE = "task2"

    theta1_knots_deg: tuple[float, ...] = with_default(
        TrajectorySettings, "theta1_knots_deg", references.TASK2_THETA1_DEG
    )
    knot_times_s: tuple[float, ...] = with_default(
        TrajectorySettings, "knot_times_s", references.TASK2_KNOT_TIMES
    )
    state_weights: tuple[float, ...] = with_default(
        TrajectorySettings, "state_weights", (16.0, 16.0, 6.0, 6.0)
    )
    armijo_plot_iterations: tuple[int, ...] = setting((1, 2, 3), PLOT_ITERATIONS, _PLOT_DOC)
    track_unconverged: bool = setting(
        False, doc="Tasks 3-6 refuse to track a trajectory that did not converge, unless True."
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class TvlqrSettings(SettingsTable):
    """``[tvlqr]``: the TVLQR design of Tasks 3, 5 and 6 (the report's weights)."""

    TABLE = "tvlqr"

    Q_diagonal: tuple[float, ...] = setting((16.0, 16.0, 6.0, 6.0), WEIGHTS, "Diagonal of Q.")
    R: float = setting(0.001, POSITIVE_WEIGHT, "The scalar R.")
    QT: Literal["dare"] | tuple[float, ...] = setting(
        "dare", WEIGHTS, '"dare": the DARE solution at the reference\'s end; or a diagonal.'
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class MpcSettings(SettingsTable):
    """``[mpc]``: the MPC design of Tasks 4, 5 and 6 (OSQP through Drake's
    MathematicalProgram, the condensed, move-blocked tracking QP)."""

    TABLE = "mpc"

    Q_diagonal: tuple[float, ...] = setting((16.0, 16.0, 6.0, 6.0), WEIGHTS, "Diagonal of Q.")
    R: float = setting(1e-4, POSITIVE_WEIGHT, "The scalar R.")
    horizon_steps: int = setting(400, HORIZON, "The horizon.")
    move_blocks: int = setting(
        16, BLOCKS, "Geometric move blocks over the horizon (horizon_steps or more: none)."
    )
    terminal: Literal["lqr", "Q"] = setting(
        "lqr", doc='"lqr": the TVLQR cost-to-go at the horizon\'s end; "Q": the stage weight.'
    )
    u_bounds_nm: tuple[float, ...] = setting(
        (-30.0, 60.0),
        BOUNDS,
        "Contain the reference torque (-20.7 to 46.3 N m) with margin; bind in transients.",
    )

    def check(self, table: str) -> None:
        _check_bounds_order(f"{table}.u_bounds_nm", self.u_bounds_nm)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task3Settings(SettingsTable):
    """``[task3]``: TVLQR tracking of the Task 2 trajectory in the report's scenarios and
    two robustness cases."""

    TABLE = "task3"

    x0_perturbation_levels: tuple[float, ...] = setting(
        (0.0, 0.2, 0.4),
        LEVELS,
        "Initial perturbations z_i * level * std(x_ref,i) * gain, z ~ N(0, 1) seeded; one "
        "scenario each.",
    )
    x0_perturbation_gain: float = setting(PERTURBATION_GAIN, GAIN, "The perturbation's gain.")
    seed: int = setting(SEED, SEEDS, "Of the perturbations and the sensor noise.")
    measurement_noise_fraction: float = setting(
        0.002, NOISE_FRACTION, "Sensor noise N(0, 1) * fraction * max |x_ref,i| (0: none)."
    )
    mass_error_fraction: float = setting(
        0.1, Limits(-0.9, 10.0), "A scenario whose plant's masses are off by this (0: none)."
    )
    continuous_plant: bool = setting(True, doc="A scenario with the continuous-time plant.")
    saturated_case: bool = setting(
        False, doc="A scenario with the biggest perturbation under the bounds u_bounds_nm."
    )
    u_bounds_nm: tuple[float, ...] = setting((-60.0, 60.0), BOUNDS, "[u_min, u_max].")
    tvlqr: TvlqrSettings = setting(TvlqrSettings())

    def check(self, table: str) -> None:
        _check_bounds_order(f"{table}.u_bounds_nm", self.u_bounds_nm)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task4Settings(SettingsTable):
    """``[task4]``: MPC tracking of the Task 2 trajectory, with and without input bounds,
    TVLQR of the MPC's weights compared; the exact (unblocked) MPC beside the blocked one
    on the saturated transients."""

    TABLE = "task4"

    duration_s: WholeOrSeconds = setting("all", DURATION, TRACKED)
    x0_perturbation_levels: tuple[float, ...] = setting(
        (0.0, 0.2, 0.4), LEVELS, "Initial perturbations, as in Task 3, unbounded."
    )
    saturated_x0_perturbation_levels: tuple[float, ...] = setting(
        (0.0, 0.2, 0.4), LEVELS, "The same within mpc.u_bounds_nm (the biggest: tight too)."
    )
    x0_perturbation_gain: float = setting(PERTURBATION_GAIN, GAIN, "The perturbation's gain.")
    seed: int = setting(SEED, SEEDS, "Of the perturbations and the sensor noise.")
    measurement_noise_fraction: float = setting(
        0.002, NOISE_FRACTION, "Sensor noise, as in Task 3 (0: none)."
    )
    tight_u_bounds_nm: tuple[float, ...] = setting(
        (-15.0, 40.0),
        BOUNDS,
        "Bounds that cut into the reference torque, for a scenario where they bind for seconds.",
    )
    exact_comparison_levels: tuple[float, ...] = setting(
        (0.2, 0.4),
        Limits(0.0, 10.0),
        "The saturated levels where the exact MPC runs beside the blocked one ([]: none).",
    )
    exact_comparison_window_s: float = setting(2.0, DURATION, "Over their first seconds.")
    exact_comparison_move_blocks: tuple[int, ...] = setting(
        (), BLOCKS, "Other numbers of geometric move blocks compared with the exact MPC there."
    )
    blocking_cost_tolerance_percent: float = setting(
        1.0,
        Limits(0.0, 100.0, unit="%"),
        "Blocking costs too much above this change of the tracking cost.",
    )
    mpc: MpcSettings = setting(MpcSettings())

    def check(self, table: str) -> None:
        _check_bounds_order(f"{table}.tight_u_bounds_nm", self.tight_u_bounds_nm)


def check_gif_frame_rate(name: str, fps: float) -> None:
    """ValueError naming ``name`` unless ``fps`` is 100 / n frames per second."""
    # GIF89a stores frame delays in whole centiseconds (diagrams.animation.gif_frame_delay_cs).
    delay = 100.0 / fps
    if abs(delay - round(delay)) > 1e-9 * delay:
        raise ValueError(
            f"{name} must be 100 / n frames per second for a whole n (GIF delays are whole "
            f"centiseconds: 50, 25, 20, 12.5, 10, ...); got {fps:g}"
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task5Settings(SettingsTable):
    """``[task5]``: Meshcat animations of TVLQR and of the MPC within its bounds, from the
    biggest initial perturbation."""

    TABLE = "task5"

    duration_s: WholeOrSeconds = setting(
        "all", DURATION, "Animated: the first duration_s of the Task 2 reference, or all of it."
    )
    fps: float = setting(50.0, FRAME_RATE, "Frames of the HTML recordings.")
    x0_perturbation_level: float = setting(0.4, LEVEL, "The initial perturbation's level.")
    x0_perturbation_gain: float = setting(PERTURBATION_GAIN, GAIN, "The perturbation's gain.")
    seed: int = setting(SEED, SEEDS, "Of the perturbation.")
    preview_fps: float = setting(
        10.0,
        Limits(1.0, 50.0, unit="frames per second"),
        "The GIF previews' frame rate: 100 / n (GIF delays are whole centiseconds).",
    )
    preview_speedup: float = setting(
        2.0, Limits(0.1, 100.0), "The GIF previews' playback speed relative to simulated time."
    )
    tvlqr: TvlqrSettings = setting(TvlqrSettings())
    mpc: MpcSettings = setting(MpcSettings())

    def check(self, table: str) -> None:
        check_gif_frame_rate(f"{table}.preview_fps", self.preview_fps)


def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it reads "tcp://HOST:PORT", else raise ValueError."""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    if not (address.startswith("tcp://") and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"scheduler must be an address tcp://HOST:PORT; got {address!r}")
    return address


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task6Settings(SettingsTable):
    """``[task6]``: the Monte Carlo robustness campaign, TVLQR (clipped) against bounded
    MPC, on Dask. Draw i depends on (seed, i) only; `flexarm_drake.study.campaign`
    documents the distributions."""

    TABLE = "task6"

    duration_s: WholeOrSeconds = setting("all", DURATION, TRACKED)
    draws: int = setting(500, DRAWS, "Random draws; TVLQR runs each.")
    mpc_draws: int = setting(
        100, Limits(0, MAX_DRAWS, unit="draws"), "MPC runs the first ones (paired)."
    )
    seed: int = setting(SEED, SEEDS, "With the draw's index, all of a draw's randomness.")
    x0_level_max: float = setting(
        0.6, LEVEL, "Initial perturbation level ~ U(0, max) (the report's: 0.2, 0.4)."
    )
    x0_perturbation_gain: float = setting(PERTURBATION_GAIN, GAIN, "The perturbation's gain.")
    measurement_noise_fraction_max: float = setting(
        0.005, FRACTION, "Sensor noise: a fraction ~ U(0, max) of max |x_ref,i|."
    )
    parameter_error_fraction: float = setting(
        0.2,
        FRACTION,
        "Each plant parameter (masses, lengths, centres of mass, inertias, frictions) off "
        "by up to this fraction; the controllers keep the nominal model.",
    )
    u_margin_loose_nm: float = setting(
        30.0,
        MARGIN,
        "Input bounds: the reference torque's range widened by a margin from loose to "
        "tight (>= 0: the bounds contain the reference torque).",
    )
    u_margin_tight_nm: float = setting(0.5, MARGIN, "At most u_margin_loose_nm.")
    success_final_error_norm: float = setting(
        0.05, ERROR_NORM, "Success: the final error norm within this ..."
    )
    success_max_error_norm: float = setting(3.0, ERROR_NORM, "... and the max within this.")
    divergence_error_norm: float = setting(
        10.0, Limits(0.0, 1e6, low_open=True), "Diverged: an error norm beyond this."
    )
    engine: Literal["local", "serial"] = setting(
        "local", doc='"local": a Dask LocalCluster; "serial": this process.'
    )
    scheduler: str = setting(
        "", doc='An existing cluster\'s scheduler, "tcp://HOST:PORT" ("": none); wins.'
    )
    scheduler_timeout_s: float = setting(
        5.0, Limits(0.0, 600.0, low_open=True, unit="s"), "How long to try reaching it."
    )
    workers: int = setting(0, Limits(0, 1024), "Of the local cluster (0: one per core).")
    batch_draws: int = setting(5, DRAWS, "Draws per Dask task.")
    resume: bool = setting(True, doc="Resume the completed draws of an interrupted run.")
    animate_worst: bool = setting(True, doc="Replay the worst run of each controller in Meshcat.")
    animation_previews: bool = setting(True, doc="And its GIF preview and still.")
    fps: float = setting(25.0, FRAME_RATE, "Of those animations.")
    tvlqr: TvlqrSettings = setting(TvlqrSettings())
    mpc: MpcSettings = setting(MpcSettings())

    def check(self, table: str) -> None:
        if not self.mpc_draws <= self.draws:
            raise ValueError(
                f"{table}.mpc_draws must be in [0, draws = {self.draws}]; got {self.mpc_draws!r}"
            )
        if self.u_margin_tight_nm > self.u_margin_loose_nm:
            raise ValueError(
                f"{table}.u_margin_tight_nm ({self.u_margin_tight_nm:g}) must not exceed "
                f"{table}.u_margin_loose_nm ({self.u_margin_loose_nm:g})"
            )
        if self.scheduler:
            try:
                check_scheduler_address(self.scheduler)
            except ValueError as error:
                raise ValueError(f"{table}.scheduler: {error}") from None


# The configuration's tables, in the order of the file.
TABLES = {
    table.TABLE: table
    for table in (
        StudySettings,
        Task0Settings,
        Task1Settings,
        Task2Settings,
        TvlqrSettings,
        MpcSettings,
        Task3Settings,
        Task4Settings,
        Task5Settings,
        Task6Settings,
    )
}
