"""The study's settings: one frozen dataclass per table of the configuration.

Every setting of the study is a field of one of these classes, `StudySettings`
(``[study]``) and `Task0Settings` ... `Task6Settings` (``[task0]`` ... ``[task6]``), in
the order of the configuration file. A field's default is the study's value (the report
report's) and its `Setting`, declared with `setting` and kept in the field's
``metadata``, says what it accepts: type, unit, range or allowed words, length of a
list. Nothing is inferred from a key's name. An instance is always checked: making one
(directly, with `dataclasses.replace`, or with `SettingsTable.from_mapping` from a
configuration's table) checks every field against its Setting and then the table's
rules across its keys (`SettingsTable.check`: knots against their times, MPC draws
against draws, ...). Errors are ValueErrors that name the key as ``table.key``.

Lists are tuples here (an instance is frozen) and lists again in
`SettingsTable.as_dict`, which gives the table as JSON and TOML values.
`flexarm_drake.study.config` builds the study's configuration from these classes and
adds the checks that involve several tables or the model; the shipped
``default_study.toml`` is tested to hold exactly their defaults.

This module imports neither pydrake nor a task module: the command line checks a
configuration before Drake loads.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import ClassVar

from flexarm_drake.model import references
from flexarm_drake.model.params import DEFAULT_PARAMETER_SET

# Documented upper limits (README, "Configuration"): what a run may ask for.
MAX_TIME_STEPS = 200_000  # per simulation or trajectory (26,000 by default)
MAX_DURATION_S = 120.0  # of a trajectory, a free response or a quick run
MAX_HORIZON_STEPS = 2_000  # MPC horizon (400 by default)
MAX_DRAWS = 10_000_000  # of a robustness campaign (500 by default)
MAX_MPC_PRECOMPUTE_BYTES = 2 * 1024**3  # TT x blocks^2 doubles of condensed Hessians


# ----------------------------------------------------------------------------------
# What one key accepts
# ----------------------------------------------------------------------------------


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
        A list (or tuple) of ``kind`` values, of exactly ``length`` entries when given,
        else of at least ``min_length``.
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
        """``value`` if it is acceptable, as a JSON value (a float setting's integers
        become floats, a tuple a list); else ValueError naming ``name``."""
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
        if not isinstance(value, (list, tuple)):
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
MARGIN = _number(0.0, 1e6, "N m")
NOISE_LEVEL = _number(0.0, 10.0)
NOISE_LEVELS = _numbers(0.0, 10.0, min_length=1)
GAIN = _number(0.0, 100.0)
NOISE_FRACTION = _number(0.0, 1.0)
FRACTION = _number(0.0, 1.0, high_open=True)
HORIZON = _integer(1, MAX_HORIZON_STEPS, "steps")
MOVE_BLOCKS = _integer(1, MAX_HORIZON_STEPS, "blocks")
DURATION = _number(0.0, MAX_DURATION_S, "s", low_open=True)
FRAME_RATE = _number(1.0, 256.0, "frames per second")
DRAWS = _integer(1, MAX_DRAWS, "draws")
MPC_DRAWS = _integer(0, MAX_DRAWS, "draws")
ERROR_NORM = _number(0.0, 1e3, low_open=True)
UNIT_INTERVAL_OPEN = _number(0.0, 1.0, low_open=True, high_open=True)
CURVE_TYPES = ("sigmoid", "cubic", "exponential")


def setting(default, check: Setting, doc: str = ""):
    """A dataclass field: its ``default`` (a tuple for a list setting), the `Setting` that
    checks it and a short description (``metadata["setting"]``, ``metadata["doc"]``).

    ``default`` may be ``dataclasses.MISSING``: a field without a default, which a
    subclass gives one (`with_default`).
    """
    return dataclasses.field(default=default, metadata={"setting": check, "doc": doc})


def _field(table: type, name: str) -> dataclasses.Field:
    return next(field for field in dataclasses.fields(table) if field.name == name)


def with_default(table: type, name: str, default):
    """The field ``name`` of the dataclass ``table`` (its Setting and description) with
    another default: a subclass's own value of a shared field."""
    field = _field(table, name)
    return setting(default, field.metadata["setting"], field.metadata["doc"])


def default_of(table: type, name: str):
    """The default of the field ``name`` of ``table``: one table's default that is, by
    design, another's (Task 5 animates Task 4's MPC)."""
    return _field(table, name).default


def _frozen(value):
    return tuple(value) if isinstance(value, list) else value


def _thawed(value):
    return list(value) if isinstance(value, tuple) else value


# ----------------------------------------------------------------------------------
# The tables
# ----------------------------------------------------------------------------------


class SettingsTable:
    """What every table's dataclass offers; the subclasses declare the fields.

    Making an instance checks it: each field against its `Setting` (the value stored
    converted: a float setting's integers as floats, lists as tuples), then `check`.
    """

    # The table's name in the configuration ("task4"): the ``table`` of ``table.key``.
    TABLE: ClassVar[str] = ""

    def __post_init__(self):
        for field in dataclasses.fields(self):
            name = f"{self.TABLE}.{field.name}"
            value = field.metadata["setting"].check(name, getattr(self, field.name))
            object.__setattr__(self, field.name, _frozen(value))
        self.check()

    def check(self) -> None:
        """The table's rules across its keys (ValueError naming a key); none here."""

    @classmethod
    def schema(cls) -> dict[str, Setting]:
        """{key: Setting} of every key of the table, in the configuration's order."""
        return {field.name: field.metadata["setting"] for field in dataclasses.fields(cls)}

    @classmethod
    def from_mapping(cls, values=None):
        """The table's settings: the defaults overridden by ``values``.

        Parameters
        ----------
        values : mapping, instance of the class or None
            Overrides of any subset of the keys (a configuration's table); an instance
            is returned as it is; None means the defaults.

        Raises
        ------
        ValueError
            If ``values`` is not a mapping, names a key the table does not have
            (``unknown key task4.horizon; [task4] has [...]``) or holds a value its
            key refuses (``task4.R must be a number in (0, 1e+09]; got -1``).
        """
        if values is None:
            return cls()
        if isinstance(values, cls):
            return values
        if not isinstance(values, Mapping):
            raise ValueError(
                f"{cls.TABLE} settings must be a mapping; got {type(values).__name__}"
            )
        keys = cls.schema()
        for key in values:
            if key not in keys:
                raise ValueError(
                    f"unknown key {cls.TABLE}.{key}; [{cls.TABLE}] has {sorted(keys)}"
                )
        return cls(**values)

    def as_dict(self) -> dict:
        """{key: value} in the configuration's order, as JSON and TOML values (lists)."""
        return {
            field.name: _thawed(getattr(self, field.name)) for field in dataclasses.fields(self)
        }


def _time_steps(duration_s: float, dt_s: float) -> int:
    return round(duration_s / dt_s)


def _check_bounds_order(name: str, bounds) -> None:
    if not bounds[0] < bounds[1]:
        raise ValueError(f"{name} must be [u_min, u_max] with u_min < u_max; got {list(bounds)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudySettings(SettingsTable):
    """``[study]``: what every task shares."""

    TABLE = "study"

    params_set: int = setting(
        DEFAULT_PARAMETER_SET, _integer(1, 3), "Parameter set of the report's table (1-3)."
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
    method: str = setting(
        "euler", METHOD, 'The discrete plant\'s integration ("euler", the report\'s, or "rk4").'
    )

    def check(self) -> None:
        steps = _time_steps(self.duration_s, self.dt_s)
        if steps > MAX_TIME_STEPS:
            raise ValueError(
                f"task0.duration_s / task0.dt_s is {steps} time steps; at most {MAX_TIME_STEPS}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrajectorySettings(SettingsTable):
    """What determines an optimal trajectory of Tasks 1 and 2: the desired curve, the
    cost's weights and the Newton's-like method's settings. These fields, and only
    these, are the stored trajectory's settings (`flexarm_drake.study.trajectories`).

    The report's values, except the Armijo constant c = 1e-4 instead of 0.5 (see
    `flexarm_drake.control.newton.ArmijoSettings`) and the exact Hessian near the
    optimum (README, Design choices). Each task gives the curve and the state weights.
    """

    theta1_knots_deg: tuple[float, ...] = setting(
        dataclasses.MISSING,
        _numbers(-180.0, 180.0, "deg", min_length=2),
        "The desired first joint angle at the knots (the second link hanging down).",
    )
    knot_times_s: tuple[float, ...] = setting(
        dataclasses.MISSING,
        _numbers(0.0, MAX_DURATION_S, "s", min_length=2),
        "The knots' times: from 0, increasing.",
    )
    state_weights: tuple[float, ...] = setting(
        dataclasses.MISSING, WEIGHTS, "The diagonal of the cost's Q."
    )
    input_weight: float = setting(1e-3, POSITIVE_WEIGHT, "The cost's scalar R.")
    curve_types: str | tuple[str, ...] = setting(
        "exponential",
        Setting(
            "word",
            words=CURVE_TYPES,
            alternative=Setting("word", words=CURVE_TYPES, list=True, min_length=1),
        ),
        'Segment shape: "exponential" (the report\'s spline), "cubic" or "sigmoid"; or one '
        "per segment.",
    )
    zero_desired_velocities: bool = setting(
        False, FLAG, "True: the report's zero desired velocities; False: the angles' derivatives."
    )
    dt_s: float = setting(1e-3, DT, "Time step.")
    method: str = setting("euler", METHOD, "Discretization.")
    hessian: str = setting(
        "exact",
        Setting("word", words=("exact", "regularized")),
        '"exact": Newton\'s step where the LQ problem is convex; "regularized": the '
        "report's Hessian without the dynamics' second derivatives.",
    )
    max_iterations: int = setting(50, _integer(1, 1000, "iterations"), "Newton iterations.")
    tolerance: float = setting(1e-6, _number(0.0, 1e3, low_open=True), "On ||grad J||.")
    armijo_c: float = setting(1e-4, UNIT_INTERVAL_OPEN, "Armijo's sufficient-decrease constant.")
    armijo_beta: float = setting(0.7, UNIT_INTERVAL_OPEN, "Armijo's step reduction.")
    armijo_max_trials: int = setting(20, _integer(1, 100, "trials"), "Steps tried per search.")
    armijo_initial_step: float = setting(1.0, _number(0.0, 1.0, low_open=True), "First step.")
    armijo_cost_noise_relative: float = setting(
        1e-13,
        _number(0.0, 1e-3),
        "Below this relative predicted decrease round-off decides: the full step is "
        "taken when it lowers ||grad J||.",
    )
    fixed_step: float = setting(
        0.0,
        _number(0.0, 1.0),
        "0: Armijo's rule; a step in (0, 1]: that step every iteration (the report's "
        "fixedStepsize), with no decrease test.",
    )

    def check(self) -> None:
        table = self.TABLE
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
        return {
            field.name: _thawed(getattr(self, field.name))
            for field in dataclasses.fields(TrajectorySettings)
        }


PLOT_ITERATIONS = Setting("int", 0, 1000, list=True)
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
    # The seed shows k = 2, 3, 4.
    armijo_plot_iterations: tuple[int, ...] = setting((1, 2, 3), PLOT_ITERATIONS, _PLOT_DOC)
    track_unconverged: bool = setting(
        False, FLAG, "Tasks 3-6 refuse to track a trajectory that did not converge, unless True."
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task3Settings(SettingsTable):
    """``[task3]``: TVLQR tracking of the Task 2 trajectory in the report's scenarios and
    two robustness cases."""

    TABLE = "task3"

    Q_diagonal: tuple[float, ...] = setting((16.0, 16.0, 6.0, 6.0), WEIGHTS, "Diagonal of Q.")
    R: float = setting(0.001, POSITIVE_WEIGHT, "The scalar R.")
    QT: str | tuple[float, ...] = setting(
        "dare",
        Setting("word", words=("dare",), alternative=WEIGHTS),
        '"dare": the DARE solution at the final reference point; or a diagonal of 4 numbers.',
    )
    x0_perturbation_levels: tuple[float, ...] = setting(
        (0.0, 0.2, 0.4),
        NOISE_LEVELS,
        "Initial perturbations z_i * level * std(x_ref,i) * gain, z ~ N(0, 1) seeded; one "
        "scenario each.",
    )
    x0_perturbation_gain: float = setting(2.0, GAIN, "The perturbation's gain.")
    seed: int = setting(2828, SEED, "Of the perturbations and the sensor noise.")
    measurement_noise_fraction: float = setting(
        0.002, NOISE_FRACTION, "Sensor noise N(0, 1) * fraction * max |x_ref,i|, every step."
    )
    mass_error_fraction: float = setting(
        0.1, _number(-0.9, 10.0), "A scenario whose plant's masses are off by this fraction."
    )
    continuous_plant: bool = setting(True, FLAG, "A scenario with the continuous-time plant.")
    saturated_case: bool = setting(
        False,
        FLAG,
        "A scenario with the biggest perturbation under the torque bounds u_bounds_nm (the "
        "controller's output clipped; they bind only while the perturbation is large).",
    )
    u_bounds_nm: tuple[float, ...] = setting((-60.0, 60.0), BOUNDS, "[u_min, u_max].")

    def check(self) -> None:
        _check_bounds_order("task3.u_bounds_nm", self.u_bounds_nm)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task4Settings(SettingsTable):
    """``[task4]``: MPC (OSQP through Drake's MathematicalProgram) tracking of the Task 2
    trajectory, with and without input bounds, TVLQR compared; the exact (unblocked)
    MPC beside the blocked one on the saturated transients."""

    TABLE = "task4"

    Q_diagonal: tuple[float, ...] = setting((16.0, 16.0, 6.0, 6.0), WEIGHTS, "Diagonal of Q.")
    R: float = setting(1e-4, POSITIVE_WEIGHT, "The scalar R.")
    horizon_steps: int = setting(400, HORIZON, "The MPC's horizon.")
    move_blocks: int = setting(
        16, MOVE_BLOCKS, "Geometric move blocks over the horizon (horizon_steps or more: none)."
    )
    terminal: str = setting(
        "lqr",
        Setting("word", words=("lqr", "Q")),
        '"lqr": the TVLQR cost-to-go at the horizon\'s end; "Q": the stage weight.',
    )
    u_bounds_nm: tuple[float, ...] = setting(
        (-30.0, 60.0),
        BOUNDS,
        "Contain the reference torque (-20.7 to 46.3 N m) with margin; bind in transients.",
    )
    tight_u_bounds_nm: tuple[float, ...] = setting(
        (-15.0, 40.0),
        BOUNDS,
        "Bounds that cut into the reference torque, for a scenario where they bind for seconds.",
    )
    x0_perturbation_levels: tuple[float, ...] = setting(
        (0.0, 0.2, 0.4), NOISE_LEVELS, "Initial perturbations, as in Task 3."
    )
    x0_perturbation_gain: float = setting(2.0, GAIN, "The perturbation's gain.")
    seed: int = setting(2828, SEED, "Of the perturbations and the sensor noise.")
    measurement_noise_fraction: float = setting(
        0.002, NOISE_FRACTION, "Sensor noise, as in Task 3."
    )
    quick_duration_s: float = setting(6.0, DURATION, "Tracked in a quick run.")
    quick_horizon_steps: int = setting(50, HORIZON, "The MPC's horizon in a quick run.")
    exact_comparison_levels: tuple[float, ...] = setting(
        (0.2, 0.4),
        _numbers(0.0, 10.0),
        "The saturated scenarios of these levels where the exact MPC runs beside the "
        "blocked one ([] for none).",
    )
    exact_comparison_window_s: float = setting(2.0, DURATION, "Over their first seconds.")
    exact_comparison_move_blocks: tuple[int, ...] = setting(
        (),
        Setting("int", 1, MAX_HORIZON_STEPS, unit="blocks", list=True),
        "Other numbers of geometric move blocks compared with the exact MPC there.",
    )
    blocking_cost_tolerance_percent: float = setting(
        1.0,
        _number(0.0, 100.0, "%"),
        "Blocking costs too much above this change of the tracking cost.",
    )

    def check(self) -> None:
        _check_bounds_order("task4.u_bounds_nm", self.u_bounds_nm)
        _check_bounds_order("task4.tight_u_bounds_nm", self.tight_u_bounds_nm)


def check_gif_frame_rate(name: str, fps: float) -> None:
    """ValueError naming ``name`` unless ``fps`` is 100 / n frames per second."""
    # GIF89a stores frame delays in whole centiseconds (diagrams.animation.gif_frame_delay_cs,
    # not imported here: it needs pydrake); the schema bounds fps to [1, 50].
    delay = 100.0 / fps
    if abs(delay - round(delay)) > 1e-9 * delay:
        raise ValueError(
            f"{name} must be 100 / n frames per second for a whole n (GIF delays are whole "
            f"centiseconds: 50, 25, 20, 12.5, 10, ...); got {fps:g}"
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task5Settings(SettingsTable):
    """``[task5]``: Meshcat animations of TVLQR and of saturated MPC (Task 4's weights,
    horizon, blocking, bounds and seed) from the 0.4 disturbance."""

    TABLE = "task5"

    fps: float = setting(50.0, FRAME_RATE, "Frames of the HTML recordings.")
    x0_perturbation_level: float = setting(0.4, NOISE_LEVEL, "The initial perturbation's level.")
    # The disturbance's gain and seed and the MPC's design: Task 4's.
    x0_perturbation_gain: float = setting(default_of(Task4Settings, "x0_perturbation_gain"), GAIN)
    seed: int = setting(default_of(Task4Settings, "seed"), SEED)
    mpc_Q_diagonal: tuple[float, ...] = setting(default_of(Task4Settings, "Q_diagonal"), WEIGHTS)
    mpc_R: float = setting(default_of(Task4Settings, "R"), POSITIVE_WEIGHT)
    mpc_horizon_steps: int = setting(default_of(Task4Settings, "horizon_steps"), HORIZON)
    mpc_move_blocks: int = setting(default_of(Task4Settings, "move_blocks"), MOVE_BLOCKS)
    mpc_u_bounds_nm: tuple[float, ...] = setting(default_of(Task4Settings, "u_bounds_nm"), BOUNDS)
    quick_duration_s: float = setting(3.0, DURATION, "Animated in a quick run.")
    quick_mpc_horizon_steps: int = setting(
        default_of(Task4Settings, "quick_horizon_steps"), HORIZON, "In a quick run."
    )
    preview_fps: float = setting(
        10.0,
        _number(1.0, 50.0, "frames per second"),
        "The GIF previews' frame rate: 100 / n (GIF delays are whole centiseconds).",
    )
    preview_speedup: float = setting(
        2.0, _number(0.1, 100.0), "The GIF previews' playback speed relative to simulated time."
    )

    def check(self) -> None:
        _check_bounds_order("task5.mpc_u_bounds_nm", self.mpc_u_bounds_nm)
        check_gif_frame_rate("task5.preview_fps", self.preview_fps)


def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it reads "tcp://HOST:PORT", else raise ValueError."""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    if not (address.startswith("tcp://") and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"scheduler must be an address tcp://HOST:PORT; got {address!r}")
    return address


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task6Settings(SettingsTable):
    """``[task6]``: the Monte Carlo robustness campaign, TVLQR (clipped; Task 3's
    weights) against bounded MPC (Task 4's), on Dask. Draw i depends on (seed, i) only;
    `flexarm_drake.study.campaign` documents the distributions."""

    TABLE = "task6"

    draws: int = setting(500, DRAWS, "Random draws; TVLQR runs each.")
    mpc_draws: int = setting(100, MPC_DRAWS, "MPC runs the first ones (paired with TVLQR).")
    seed: int = setting(2828, SEED, "With the draw's index, all of a draw's randomness.")
    x0_level_max: float = setting(
        0.6, NOISE_LEVEL, "Initial perturbation level ~ U(0, max) (the report's: 0.2, 0.4)."
    )
    x0_perturbation_gain: float = setting(2.0, GAIN, "The perturbation's gain.")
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
    # The controllers' designs: Task 3's TVLQR and Task 4's MPC.
    Q_diagonal: tuple[float, ...] = setting(default_of(Task3Settings, "Q_diagonal"), WEIGHTS)
    R: float = setting(default_of(Task3Settings, "R"), POSITIVE_WEIGHT)
    mpc_Q_diagonal: tuple[float, ...] = setting(default_of(Task4Settings, "Q_diagonal"), WEIGHTS)
    mpc_R: float = setting(default_of(Task4Settings, "R"), POSITIVE_WEIGHT)
    mpc_horizon_steps: int = setting(default_of(Task4Settings, "horizon_steps"), HORIZON)
    mpc_move_blocks: int = setting(default_of(Task4Settings, "move_blocks"), MOVE_BLOCKS)
    success_final_error_norm: float = setting(
        0.05, ERROR_NORM, "Success: the final error norm within this ..."
    )
    success_max_error_norm: float = setting(3.0, ERROR_NORM, "... and the max within this.")
    divergence_error_norm: float = setting(
        10.0, _number(0.0, 1e6, low_open=True), "Diverged: an error norm beyond this."
    )
    engine: str = setting(
        "local",
        Setting("word", words=("local", "serial")),
        '"local": a Dask LocalCluster; "serial": this process (a scheduler wins over both).',
    )
    scheduler: str = setting(
        "", Setting("text"), 'An existing cluster\'s scheduler, "tcp://HOST:PORT" ("": none).'
    )
    scheduler_timeout_s: float = setting(
        5.0, _number(0.0, 600.0, "s", low_open=True), "How long to try reaching it."
    )
    workers: int = setting(0, _integer(0, 1024, "workers"), "Of the local cluster (0: per core).")
    batch_draws: int = setting(5, DRAWS, "Draws per Dask task.")
    resume: bool = setting(
        True, FLAG, "Resume from the completed draws of an interrupted run of the same settings."
    )
    animate_worst: bool = setting(
        True, FLAG, "Replay the worst run of each controller as a Meshcat animation."
    )
    fps: float = setting(25.0, FRAME_RATE, "Of those animations.")
    quick_draws: int = setting(4, DRAWS, "draws in a quick run.")
    quick_mpc_draws: int = setting(2, MPC_DRAWS, "mpc_draws in a quick run.")
    quick_duration_s: float = setting(2.0, DURATION, "Tracked in a quick run.")
    quick_mpc_horizon_steps: int = setting(20, HORIZON, "In a quick run.")

    def check(self) -> None:
        for draws_key, mpc_key in (("draws", "mpc_draws"), ("quick_draws", "quick_mpc_draws")):
            draws, mpc_draws = getattr(self, draws_key), getattr(self, mpc_key)
            if not mpc_draws <= draws:
                raise ValueError(
                    f"task6.{mpc_key} must be in [0, {draws_key} = {draws}]; got {mpc_draws!r}"
                )
        if self.u_margin_tight_nm > self.u_margin_loose_nm:
            raise ValueError(
                f"task6.u_margin_tight_nm ({self.u_margin_tight_nm:g}) must not exceed "
                f"task6.u_margin_loose_nm ({self.u_margin_loose_nm:g})"
            )
        if self.scheduler:
            try:
                check_scheduler_address(self.scheduler)
            except ValueError as error:
                raise ValueError(f"task6.scheduler: {error}") from None


# The configuration's tables, in the order of the file.
TABLES = {
    table.TABLE: table
    for table in (
        StudySettings,
        Task0Settings,
        Task1Settings,
        Task2Settings,
        Task3Settings,
        Task4Settings,
        Task5Settings,
        Task6Settings,
    )
}
