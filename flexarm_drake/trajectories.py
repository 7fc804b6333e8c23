"""The study's optimal trajectories, solved once and stored for the later tasks.

Tasks 1 and 2 solve their trajectory problems (a reference from
`flexarm_drake.references`, the cost weights and the Newton solver settings of
`flexarm_drake.newton`) and save the result as ``<out_dir>/trajectories/<name>.npz``;
Tasks 3-5 track the Task 2 trajectory. `load_or_compute` returns the stored result
when the settings saved with it equal the ones requested (everything that determines
the result: parameters, time step, discretization, knots, weights, tolerances, line
search constants, reference options) and otherwise solves again and overwrites it.

The archive holds plain numeric and string arrays only (loaded with
``allow_pickle=False``); the settings travel as one JSON string.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
from pathlib import Path

import numpy as np

from flexarm_drake import newton, references
from flexarm_drake.io import save_npz_atomic
from flexarm_drake.params import ArmParameters

FORMAT_VERSION = 1

# J(gamma) sampled on this many step sizes per iteration for the Armijo figures.
LINE_SEARCH_CURVE_SAMPLES = 41

_COMMON_PROBLEM = {
    "curve_types": "exponential",
    "zero_desired_velocities": False,
    "input_weight": 1e-3,
    "dt_s": 1e-3,
    "method": "euler",
    "hessian": "exact",
    "max_iterations": 50,
    "tolerance": 1e-6,
    "armijo_c": 1e-4,
    "armijo_beta": 0.7,
    "armijo_max_trials": 20,
    "armijo_initial_step": 1.0,
    "armijo_cost_noise_relative": 1e-13,
    # 0: Armijo's rule; a step in (0, 1]: that fixed step (the seed's fixedStepsize).
    "fixed_step": 0.0,
}

# What determines each trajectory (the seed's values, except the Armijo constant
# c = 1e-4 instead of 0.5 and the exact Hessian near the optimum; see issue 3).
PROBLEM_DEFAULTS = {
    "task1": {
        "theta1_knots_deg": list(references.TASK1_THETA1_DEG),
        "knot_times_s": list(references.TASK1_KNOT_TIMES),
        "state_weights": [12.0, 12.0, 12.0, 12.0],
        **_COMMON_PROBLEM,
    },
    "task2": {
        "theta1_knots_deg": list(references.TASK2_THETA1_DEG),
        "knot_times_s": list(references.TASK2_KNOT_TIMES),
        "state_weights": [16.0, 16.0, 6.0, 6.0],
        **_COMMON_PROBLEM,
    },
}


@dataclasses.dataclass(frozen=True)
class StoredTrajectory:
    """An optimal trajectory with the settings that produced it and its history.

    Attributes
    ----------
    x : numpy.ndarray, shape (4, TT)
        Optimal states (rad, rad/s), dynamically feasible.
    u : numpy.ndarray, shape (1, TT)
        Optimal inputs [N m]; the last sample is the terminal equilibrium input.
    t : numpy.ndarray, shape (TT,)
        Sample times [s].
    x_des, u_des : numpy.ndarray, shapes (4, TT), (1, TT)
        The desired curve.
    K : numpy.ndarray, shape (TT, 1, 4)
        LQ feedback gains at the optimum (u = u_opt + K (x - x_opt)).
    settings : dict
        Everything that determined the result (JSON values).
    reused : bool
        True when loaded from disk rather than solved now.
    path : Path or None
        The archive.
    converged : bool
    status : str
    iterations : int
    params : ArmParameters
    method : str
        Discretization ("euler" or "rk4").
    dt : float
        Time step [s].
    costs, grad_norms, descent_norms, step_sizes : numpy.ndarray
        Per iteration (all but step_sizes include the initial guess).
    hessians : tuple of str
        The LQ Hessian each step used.
    wall_time_s : float
        Wall time of the solve that produced it [s].
    history : dict of numpy.ndarray
        Armijo trials (``armijo_*``, one row per search, NaN padded) and the
        intermediate iterates (``iterate_x`` (k, 4, TT), ``iterate_u`` (k, 1, TT)).
    """

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    x_des: np.ndarray
    u_des: np.ndarray
    K: np.ndarray
    settings: dict
    reused: bool
    path: Path | None
    converged: bool
    status: str
    iterations: int
    params: ArmParameters
    method: str
    dt: float
    costs: np.ndarray
    grad_norms: np.ndarray
    descent_norms: np.ndarray
    step_sizes: np.ndarray
    hessians: tuple[str, ...]
    wall_time_s: float
    history: dict

    @property
    def grad_norm(self) -> float:
        """||grad J|| at the returned trajectory."""
        return float(self.grad_norms[-1])


# ----------------------------------------------------------------------------------
# Settings
# ----------------------------------------------------------------------------------


def _check_name(name) -> str:
    if name not in PROBLEM_DEFAULTS:
        raise ValueError(f"name must be one of {sorted(PROBLEM_DEFAULTS)}; got {name!r}")
    return name


def problem_settings(name: str, params: ArmParameters, settings=None) -> dict:
    """The settings that determine trajectory ``name``, as JSON values.

    ``settings`` overrides the task's settings (any key of the task module's
    ``DEFAULT_SETTINGS``; keys that only affect figures are accepted and ignored
    here). Unknown keys raise ValueError naming the key.
    """
    name = _check_name(name)
    if not isinstance(params, ArmParameters):
        raise ValueError(f"params must be an ArmParameters; got {type(params).__name__}")
    overrides = dict(settings or {})
    task_defaults = importlib.import_module(f"flexarm_drake.tasks.{name}").DEFAULT_SETTINGS
    for key in overrides:
        if key not in task_defaults:
            raise ValueError(
                f"unknown {name} setting {key!r}; expected one of {sorted(task_defaults)}"
            )
    defaults = PROBLEM_DEFAULTS[name]
    chosen = {key: overrides.get(key, value) for key, value in defaults.items()}
    chosen["params"] = params.as_dict()
    chosen["line_search_curve_samples"] = LINE_SEARCH_CURVE_SAMPLES
    chosen["exponential_shape"] = references.EXPONENTIAL_SHAPE
    chosen["sigmoid_steepness"] = references.SIGMOID_STEEPNESS
    chosen["format_version"] = FORMAT_VERSION
    try:
        # A JSON round trip normalizes tuples to lists and numpy scalars to floats.
        return json.loads(json.dumps(chosen))
    except TypeError as error:
        raise ValueError(f"{name} settings must be plain JSON values: {error}") from None


def build_problem(settings: dict):
    """The reference and the `solve_trajectory` keyword arguments of some settings.

    Returns
    -------
    reference : flexarm_drake.references.Reference
    arguments : dict
        Keyword arguments of `flexarm_drake.newton.solve_trajectory` after x_des,
        u_des (Q, R, params, dt, method, max_iterations, tolerance, line_search,
        hessian, line_search_curve_samples).

    Raises
    ------
    ValueError
        On settings out of range (the message names the setting).
    """
    params = ArmParameters(**settings["params"])
    weights = np.asarray(settings["state_weights"], dtype=float)
    if weights.shape != (4,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError(
            f"state_weights must be 4 non-negative numbers; got {settings['state_weights']!r}"
        )
    input_weight = settings["input_weight"]
    if not (isinstance(input_weight, (int, float)) and input_weight > 0):
        raise ValueError(f"input_weight must be a positive number; got {input_weight!r}")
    zero = settings["zero_desired_velocities"]
    if not isinstance(zero, bool):
        raise ValueError(f"zero_desired_velocities must be true or false; got {zero!r}")
    reference = references.equilibrium_reference(
        settings["theta1_knots_deg"],
        settings["knot_times_s"],
        settings["curve_types"],
        params=params,
        dt=settings["dt_s"],
        velocities="zero" if zero else "derivative",
    )
    if settings["fixed_step"]:
        line_search = newton.FixedStep(settings["fixed_step"])
    else:
        line_search = newton.ArmijoSettings(
            c=settings["armijo_c"],
            beta=settings["armijo_beta"],
            max_trials=settings["armijo_max_trials"],
            initial_step=settings["armijo_initial_step"],
            cost_noise_relative=settings["armijo_cost_noise_relative"],
        )
    arguments = dict(
        Q=np.diag(weights),
        R=np.array([[float(input_weight)]]),
        params=params,
        dt=settings["dt_s"],
        method=settings["method"],
        max_iterations=settings["max_iterations"],
        tolerance=settings["tolerance"],
        line_search=line_search,
        hessian=settings["hessian"],
        line_search_curve_samples=settings["line_search_curve_samples"],
    )
    return reference, arguments


def solve_problem(settings: dict, log=None) -> tuple[newton.NewtonResult, references.Reference]:
    """Build and solve the problem described by ``settings`` (see `problem_settings`);
    ``log`` (a callable(str), optional) is told each Newton iteration."""
    reference, arguments = build_problem(settings)
    # A few steps first, so that the recorded wall time is the solve's, not the
    # one-time loading (or compiling) of the numba kernels and python-control.
    newton.solve_trajectory(reference.x[:, :20], reference.u[:, :20], **arguments)

    def iteration_done(iteration, cost, grad_norm):
        if log is not None:
            log(f"Newton iteration {iteration}: J = {cost:.10g}, ||grad J|| = {grad_norm:.3g}")

    result = newton.solve_trajectory(
        reference.x, reference.u, **arguments, callback=iteration_done
    )
    return result, reference


# ----------------------------------------------------------------------------------
# Saving and loading
# ----------------------------------------------------------------------------------


def _line_search_arrays(result: newton.NewtonResult) -> dict:
    searches = result.line_searches
    count = len(searches)
    trials = max((len(s.step_sizes) for s in searches), default=0)
    samples = max((len(s.curve_step_sizes) for s in searches), default=0)
    arrays = {
        "armijo_iteration": np.array([s.iteration for s in searches], dtype=np.int64),
        "armijo_cost": np.array([s.cost for s in searches], dtype=float),
        "armijo_slope": np.array([s.slope for s in searches], dtype=float),
        "armijo_c": np.array([s.c for s in searches], dtype=float),
        "armijo_accepted": np.array([s.accepted for s in searches], dtype=bool),
        "armijo_rule": np.array([s.rule for s in searches], dtype="U16"),
    }
    for key, attribute, width in (
        ("armijo_step_sizes", "step_sizes", trials),
        ("armijo_costs", "costs", trials),
        ("armijo_changes", "changes", trials),
        ("armijo_curve_step_sizes", "curve_step_sizes", samples),
        ("armijo_curve_costs", "curve_costs", samples),
    ):
        table = np.full((count, width), np.nan)
        for row, search in enumerate(searches):
            values = getattr(search, attribute)
            table[row, : len(values)] = values
        arrays[key] = table
    return arrays


def save_trajectory(path, result: newton.NewtonResult, reference, settings: dict) -> Path:
    """Save a solved trajectory, its reference, settings and history to ``path`` (.npz).

    Parameters
    ----------
    path : path-like
        Target file; written atomically.
    result : NewtonResult
    reference : flexarm_drake.references.Reference (anything with x, u, t)
    settings : dict
        JSON-serializable settings that produced it.
    """
    try:
        settings_json = json.dumps(settings, sort_keys=True)
    except TypeError as error:
        raise ValueError(f"settings must be plain JSON values: {error}") from None
    iterates = result.iterates
    arrays = dict(
        x=result.x,
        u=result.u,
        t=np.asarray(reference.t, dtype=float),
        x_des=np.asarray(reference.x, dtype=float),
        u_des=np.asarray(reference.u, dtype=float),
        K=result.K,
        QT=result.QT,
        gradient=result.gradient,
        settings_json=np.array(settings_json),
        converged=np.array(result.converged),
        status=np.array(result.status),
        iterations=np.array(result.iterations, dtype=np.int64),
        costs=result.costs,
        grad_norms=result.grad_norms,
        descent_norms=result.descent_norms,
        step_sizes=result.step_sizes,
        hessians=np.array(result.hessians, dtype="U16"),
        wall_time_s=np.array(result.wall_time_s),
        iterate_index=np.array([it.iteration for it in iterates], dtype=np.int64),
        iterate_x=np.array([it.x for it in iterates]).reshape(-1, *result.x.shape),
        iterate_u=np.array([it.u for it in iterates]).reshape(-1, *result.u.shape),
        **_line_search_arrays(result),
    )
    return save_npz_atomic(path, **arrays)


_MAIN_KEYS = (
    "x", "u", "t", "x_des", "u_des", "K", "settings_json", "converged", "status",
    "iterations", "costs", "grad_norms", "descent_norms", "step_sizes", "hessians",
    "wall_time_s",
)  # fmt: skip


def load_trajectory(path, *, reused: bool = True) -> StoredTrajectory:
    """Load a trajectory saved by `save_trajectory` (no pickle).

    Raises
    ------
    ValueError
        If the file is missing keys or its settings are not valid JSON.
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as archive:
        data = {key: archive[key] for key in archive.files}
    missing = [key for key in _MAIN_KEYS if key not in data]
    if missing:
        raise ValueError(f"{path} is not a saved trajectory; missing {missing}")
    try:
        settings = json.loads(str(data["settings_json"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: settings are not valid JSON ({error})") from None
    params = ArmParameters(**settings["params"]) if "params" in settings else ArmParameters()
    history = {
        key: value
        for key, value in data.items()
        if key.startswith(("armijo_", "iterate_")) or key in ("QT", "gradient")
    }
    return StoredTrajectory(
        x=data["x"],
        u=data["u"],
        t=data["t"],
        x_des=data["x_des"],
        u_des=data["u_des"],
        K=data["K"],
        settings=settings,
        reused=reused,
        path=path,
        converged=bool(data["converged"]),
        status=str(data["status"]),
        iterations=int(data["iterations"]),
        params=params,
        method=str(settings.get("method", "euler")),
        dt=float(settings.get("dt_s", data["t"][1] - data["t"][0])),
        costs=data["costs"],
        grad_norms=data["grad_norms"],
        descent_norms=data["descent_norms"],
        step_sizes=data["step_sizes"],
        hessians=tuple(str(h) for h in data["hessians"]),
        wall_time_s=float(data["wall_time_s"]),
        history=history,
    )


def _difference(stored: dict, requested: dict) -> str:
    keys = sorted(set(stored) | set(requested))
    changed = [key for key in keys if stored.get(key, "<missing>") != requested.get(key)]
    shown = ", ".join(
        f"{key}: {stored.get(key, '<missing>')!r} -> {requested.get(key, '<missing>')!r}"
        for key in changed[:4]
    )
    more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
    return shown + more


def load_or_compute(name: str, out_dir, *, params: ArmParameters, settings=None, log=None):
    """The stored trajectory ``name`` ("task1" or "task2"), solved again when stale.

    Parameters
    ----------
    name : {"task1", "task2"}
    out_dir : path-like
        Output root; the archive is ``out_dir/trajectories/<name>.npz``.
    params : ArmParameters
    settings : mapping, optional
        Overrides of the task's ``DEFAULT_SETTINGS`` (figure-only keys are ignored);
        None means the defaults, which is what Tasks 3-5 use.
    log : callable(str), optional
        Told "reusing ..." or "recomputing ... because ...", then each Newton
        iteration of a solve; None is silent.

    Returns
    -------
    StoredTrajectory
        ``reused`` True when it came from disk. A solve that did not converge is
        saved and returned too; check ``converged`` and ``status``.

    Raises
    ------
    ValueError
        On an unknown name, unknown setting keys or settings out of range.
    """
    requested = problem_settings(name, params, settings)
    path = Path(out_dir) / "trajectories" / f"{name}.npz"

    def say(message):
        if log is not None:
            log(message)

    reason = None
    if not path.exists():
        reason = f"there is no stored trajectories/{path.name}"
    else:
        try:
            stored = load_trajectory(path)
        except (ValueError, OSError, KeyError) as error:
            reason = f"trajectories/{path.name} could not be read ({error})"
        else:
            if stored.settings == requested:
                say(f"reusing trajectories/{path.name} (settings match; {stored.status})")
                return stored
            reason = f"its settings differ ({_difference(stored.settings, requested)})"
    say(f"recomputing {name} because {reason}")
    result, reference = solve_problem(requested, log=log)
    save_trajectory(path, result, reference, requested)
    return dataclasses.replace(load_trajectory(path), reused=False)


def ratios(values) -> list[float]:
    """Ratios of successive entries (for convergence rates); NaN where undefined."""
    values = [float(v) for v in values]
    return [
        b / a if a != 0.0 and math.isfinite(a) and math.isfinite(b) else math.nan
        for a, b in zip(values[:-1], values[1:])
    ]
