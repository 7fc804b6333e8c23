"""The optimal trajectories of Tasks 1 and 2, solved once and stored for later tasks.

`load_or_compute` returns ``<out_dir>/trajectories/<name>.npz`` when the settings saved
in it (everything that determines the solve, the package's version included) equal the
requested ones, and otherwise solves again and overwrites it. The archive holds plain
arrays only (no pickle), the settings as JSON and a SHA-256 checksum; a stored file
that cannot be read or checked is recomputed (the log says why), and an unconverged
solve is not written over a converged trajectory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import stat
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import DTypeLike

from flexarm_drake import __version__
from flexarm_drake.control import newton
from flexarm_drake.io import StrPath, save_npz_atomic
from flexarm_drake.model import references
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.settings import Task1Settings, Task2Settings, TrajectorySettings

FORMAT_VERSION = 2
# A stored trajectory bigger than this is not read (the default Task 2 file is ~20 MB).
MAX_STORED_BYTES = 1 << 30

# J(gamma) sampled on this many step sizes per iteration for the Armijo figures.
LINE_SEARCH_CURVE_SAMPLES = 41

# The settings of each trajectory: `TrajectorySettings` holds what determines it.
SETTINGS: dict[str, type[TrajectorySettings]] = {"task1": Task1Settings, "task2": Task2Settings}


@dataclasses.dataclass(frozen=True)
class StoredTrajectory:
    """An optimal trajectory with the settings that produced it and its history."""

    x: np.ndarray  # (4, TT) optimal states [rad, rad/s]
    u: np.ndarray  # (1, TT) inputs [N m]; the last is the terminal equilibrium input
    t: np.ndarray  # (TT,) sample times [s]
    x_des: np.ndarray  # (4, TT) the desired curve
    u_des: np.ndarray  # (1, TT)
    K: np.ndarray  # (TT, 1, 4) LQ gains at the optimum: u = u_opt + K (x - x_opt)
    settings: dict  # everything that determined the result (JSON values)
    reused: bool  # loaded from disk rather than solved now
    path: Path | None  # the archive (None: an unconverged solve kept in memory only)
    converged: bool
    status: str
    iterations: int
    params: ArmParameters
    method: str  # "euler" or "rk4"
    dt: float  # [s]
    costs: np.ndarray  # per iteration, the initial guess included (as the two norms)
    grad_norms: np.ndarray
    descent_norms: np.ndarray
    step_sizes: np.ndarray  # per step
    hessians: tuple[str, ...]  # the LQ Hessian of each step
    wall_time_s: float  # of the solve that produced it
    # Armijo trials (armijo_*, a NaN-padded row per search) and the iterates
    # (iterate_x (k, 4, TT), iterate_u (k, 1, TT)).
    history: dict

    @property
    def grad_norm(self) -> float:
        """||grad J|| at the returned trajectory."""
        return float(self.grad_norms[-1])


def problem_settings(name: str, params: ArmParameters, settings: SettingsLike = None) -> dict:
    """The settings that determine trajectory ``name`` (figure-only keys left out), as
    JSON values; ``settings`` as for `load_or_compute`."""
    if name not in SETTINGS:
        raise ValueError(f"name must be one of {sorted(SETTINGS)}; got {name!r}")
    if not isinstance(params, ArmParameters):
        raise ValueError(f"params must be an ArmParameters; got {type(params).__name__}")
    chosen = SETTINGS[name].from_mapping(settings).problem()
    chosen["params"] = params.as_dict()
    chosen["line_search_curve_samples"] = LINE_SEARCH_CURVE_SAMPLES
    chosen["exponential_shape"] = references.EXPONENTIAL_SHAPE
    chosen["sigmoid_steepness"] = references.SIGMOID_STEEPNESS
    chosen["format_version"] = FORMAT_VERSION
    chosen["code_version"] = __version__
    # A JSON round trip: the archive's settings are compared after one.
    return json.loads(json.dumps(chosen))


def build_problem(settings: dict) -> tuple[references.Reference, dict]:
    """The reference and the `flexarm_drake.control.newton.solve_trajectory` keyword
    arguments (all but x_des, u_des) of settings from `problem_settings`."""
    params = ArmParameters(**settings["params"])
    reference = references.equilibrium_reference(
        settings["theta1_knots_deg"],
        settings["knot_times_s"],
        settings["curve_types"],
        params=params,
        dt=settings["dt_s"],
        velocities="zero" if settings["zero_desired_velocities"] else "derivative",
    )
    line_search: newton.FixedStep | newton.ArmijoSettings
    if settings["fixed_step"]:
        line_search = newton.FixedStep(settings["fixed_step"])
    else:
        names = ("c", "beta", "max_trials", "initial_step", "cost_noise_relative")
        line_search = newton.ArmijoSettings(**{n: settings[f"armijo_{n}"] for n in names})
    return reference, dict(
        Q=np.diag(np.asarray(settings["state_weights"], dtype=float)),
        R=np.array([[float(settings["input_weight"])]]),
        params=params,
        dt=settings["dt_s"],
        method=settings["method"],
        max_iterations=settings["max_iterations"],
        tolerance=settings["tolerance"],
        line_search=line_search,
        hessian=settings["hessian"],
        line_search_curve_samples=settings["line_search_curve_samples"],
    )


def solve_problem(
    settings: dict, log: Callable[[str], object]
) -> tuple[newton.NewtonResult, references.Reference]:
    """Solve the problem of ``settings`` (from `problem_settings`), telling ``log`` each
    Newton iteration."""
    reference, arguments = build_problem(settings)
    # A few steps first, so that the recorded wall time is the solve's, not the
    # one-time loading (or compiling) of the numba kernels and python-control.
    newton.solve_trajectory(reference.x[:, :20], reference.u[:, :20], **arguments)

    def iteration_done(iteration: int, cost: float, grad_norm: float) -> None:
        log(f"Newton iteration {iteration}: J = {cost:.10g}, ||grad J|| = {grad_norm:.3g}")

    result = newton.solve_trajectory(
        reference.x, reference.u, **arguments, callback=iteration_done
    )
    return result, reference


def _line_search_arrays(result: newton.NewtonResult) -> dict:
    searches = result.line_searches
    scalars: dict[str, DTypeLike] = {"iteration": np.int64, "cost": float, "slope": float,
                                     "c": float, "accepted": bool, "rule": "U16"}  # fmt: skip
    arrays = {
        f"armijo_{name}": np.array([getattr(s, name) for s in searches], dtype=dtype)
        for name, dtype in scalars.items()
    }
    # One row per search, NaN padded to the most trials (or curve samples) of any.
    for group in (("step_sizes", "costs", "changes"), ("curve_step_sizes", "curve_costs")):
        width = max((len(getattr(s, group[0])) for s in searches), default=0)
        for attribute in group:
            table = np.full((len(searches), width), np.nan)
            for row, search in enumerate(searches):
                values = getattr(search, attribute)
                table[row, : len(values)] = values
            arrays[f"armijo_{attribute}"] = table
    return arrays


def _trajectory_arrays(
    result: newton.NewtonResult, reference: references.Reference, settings: dict
) -> dict:
    """The archive's arrays, their checksum included."""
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
        settings_json=np.array(json.dumps(settings, sort_keys=True)),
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
    arrays["checksum"] = np.array(arrays_checksum(arrays))
    return arrays


def arrays_checksum(arrays: dict) -> str:
    """SHA-256 (hex) of the named arrays (names, dtypes, shapes and bytes), ``checksum`` aside."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if name == "checksum":
            continue
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


# The archive's arrays that are fields of StoredTrajectory as they are.
_ARRAY_FIELDS = (
    "x", "u", "t", "x_des", "u_des", "K", "costs", "grad_norms", "descent_norms", "step_sizes"
)  # fmt: skip
_MAIN_KEYS = (
    *_ARRAY_FIELDS, "settings_json", "converged", "status", "iterations", "hessians",
    "wall_time_s", "checksum",
)  # fmt: skip


def load_trajectory(path: StrPath, *, reused: bool = True) -> StoredTrajectory:
    """Load a stored trajectory (no pickle, links not followed).

    Raises
    ------
    ValueError
        If the file is not a regular file or is bigger than MAX_STORED_BYTES, cannot
        be decoded, misses keys, has the wrong shapes or non-finite values, or its
        checksum does not match; the message says which.
    """
    path = Path(path)
    try:
        descriptor = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(descriptor, "rb") as stream:
            info = os.fstat(stream.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise ValueError("it is not a regular file")
            if info.st_size > MAX_STORED_BYTES:
                raise ValueError(f"it is bigger than {MAX_STORED_BYTES} bytes")
            raw = stream.read()
    except OSError as error:
        raise ValueError(f"it cannot be opened ({error.strerror or error})") from None
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
            data = {key: archive[key] for key in archive.files}
    except Exception as error:  # BadZipFile, EOFError, zlib.error, ValueError, ...
        raise ValueError(f"it is not a readable .npz ({type(error).__name__})") from None
    missing = [key for key in _MAIN_KEYS if key not in data]
    if missing:
        raise ValueError(f"it is not a saved trajectory; missing {missing}")
    if str(data["checksum"]) != arrays_checksum(data):
        raise ValueError("its checksum does not match its arrays")
    _check_shapes(data)
    return _stored(data, path, reused)


def _stored(data: dict, path: Path | None, reused: bool) -> StoredTrajectory:
    try:
        settings = json.loads(str(data["settings_json"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"its settings are not valid JSON ({error})") from None
    if not isinstance(settings, dict):
        raise ValueError("its settings are not a JSON object")
    try:
        params = ArmParameters(**settings["params"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"its parameters are not valid ({error})") from None
    history = {
        key: value
        for key, value in data.items()
        if key.startswith(("armijo_", "iterate_")) or key in ("QT", "gradient")
    }
    return StoredTrajectory(
        **{key: data[key] for key in _ARRAY_FIELDS},
        settings=settings,
        reused=reused,
        path=path,
        converged=bool(data["converged"]),
        status=str(data["status"]),
        iterations=int(data["iterations"]),
        params=params,
        method=str(settings.get("method", "euler")),
        dt=float(settings.get("dt_s", data["t"][1] - data["t"][0])),
        hessians=tuple(str(h) for h in data["hessians"]),
        wall_time_s=float(data["wall_time_s"]),
        history=history,
    )


def _check_shapes(data: dict) -> None:
    x = data["x"]
    if x.ndim != 2 or x.shape[0] != 4 or x.shape[1] < 2:
        raise ValueError(f"its x has shape {x.shape}, not (4, TT)")
    steps = x.shape[1]
    expected = {"x": x.shape, "u": (1, steps), "t": (steps,), "x_des": (4, steps),
                "u_des": (1, steps), "K": (steps, 1, 4)}  # fmt: skip
    for key, shape in expected.items():
        if data[key].shape != shape:
            raise ValueError(f"its {key} has shape {data[key].shape}, not {shape}")
        if data[key].dtype.kind != "f" or not np.all(np.isfinite(data[key])):
            raise ValueError(f"its {key} is not all finite numbers")
    if not np.all(np.diff(data["t"]) > 0.0):
        raise ValueError("its times do not increase")


def _difference(stored: dict, requested: dict) -> str:
    keys = sorted(set(stored) | set(requested))
    changed = [key for key in keys if stored.get(key, "<missing>") != requested.get(key)]
    shown = ", ".join(
        f"{key}: {stored.get(key, '<missing>')!r} -> {requested.get(key, '<missing>')!r}"
        for key in changed[:4]
    )
    more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
    return shown + more


def load_or_compute(
    name: str,
    out_dir: StrPath,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    log: Callable[[str], object] | None = None,
) -> StoredTrajectory:
    """The stored trajectory ``name`` ("task1" or "task2"), solved again when stale.

    ``settings`` are the task's (`Task1Settings` or `Task2Settings`) or a mapping
    overriding their defaults (None: the defaults). ``log`` (None: silent) is told
    "reusing ..." or "recomputing ... because ...", then each Newton iteration of a solve.
    A solve that did not converge is returned too; check ``converged`` and ``status``.

    Raises
    ------
    ValueError
        On an unknown name, bad ``params``, unknown setting keys or settings out of
        range (naming ``table.key``), or a ``trajectories`` entry that is not a folder.
    """
    requested = problem_settings(name, params, settings)
    say = log or (lambda message: None)
    path = Path(out_dir) / "trajectories" / f"{name}.npz"
    folder = path.parent
    if folder.is_symlink() or (os.path.lexists(folder) and not folder.is_dir()):
        raise ValueError(
            f"{folder} is not a folder (a link or a file); flexarm does not write through it"
        )
    stored = None
    if not os.path.lexists(path):
        reason = f"there is no stored trajectories/{path.name}"
    else:
        try:
            stored = load_trajectory(path)
        except ValueError as error:
            reason = f"trajectories/{path.name} could not be read ({error})"
        else:
            if stored.settings == requested:
                say(f"reusing trajectories/{path.name} (settings match; {stored.status})")
                return stored
            reason = f"its settings differ ({_difference(stored.settings, requested)})"
    say(f"recomputing {name} because {reason}")
    arrays = _trajectory_arrays(*solve_problem(requested, say), requested)
    if not arrays["converged"] and stored is not None and stored.converged:
        # Keep the good trajectory on disk; this one lives in memory only.
        say(f"not storing the unconverged {name} over the converged trajectories/{path.name}")
        return _stored(arrays, None, reused=False)
    save_npz_atomic(path, **arrays)
    return dataclasses.replace(load_trajectory(path), reused=False)


def ratios(values: Sequence[float]) -> list[float]:
    """Ratios of successive entries (for convergence rates); NaN where undefined."""
    values = [float(v) for v in values]
    return [
        b / a if a != 0.0 and math.isfinite(a) and math.isfinite(b) else math.nan
        for a, b in zip(values[:-1], values[1:])
    ]
