"""Task 4: tracking the Task 2 optimal trajectory with MPC (OSQP through Drake).

The Task 2 optimal trajectory (`flexarm_drake.study.trajectories.load_or_compute`) is the
reference. The MPC of the ``[mpc]`` design (`flexarm_drake.systems.mpc`, diagram
`flexarm_drake.diagrams.mpc_tracking`) solves at every 1 ms control period the condensed,
move-blocked linear time-varying tracking QP over a 400-step horizon with the weights
Q = diag(16, 16, 6, 6), R = 1e-4 and the TVLQR cost-to-go as terminal weight; the QP
data of all start samples are computed once and shared by the scenarios. The report's
scenarios are run: no disturbance, the 0.2 and 0.4 initial-state perturbations, each
within the input bounds ``mpc.u_bounds_nm`` too (``saturated_*``), measurement noise,
and bounds with measurement noise. TVLQR with the MPC's weights, its input clipped to
the same bounds, runs every scenario for comparison. One diagram per controller serves
every scenario: bounds, initial state and noise are Context data.

Input bounds: the Task 2 reference input spans about [-20.7, 46.3] N m; the default
bounds [-30, 60] N m contain it with a margin of more than 9 N m, so the undisturbed run
never touches them, while the disturbed transients saturate. One more scenario,
``tight_bounds_x0_perturbation_<biggest level>``, uses ``tight_u_bounds_nm`` ([-15, 40]
N m), which cut into the reference torque: there the bounds bind for seconds, which is
where the MPC's knowledge of them matters.

Files under ``task4/``: ``tracking_<scenario>.png``, ``tracking_errors.png``,
``mpc_vs_lqr_errors.png`` and ``mpc_vs_lqr_input.png`` (the biggest saturated
perturbation), ``solve_times.png``, ``comparison.md`` / ``.json`` (LQR vs MPC in every
scenario: errors, tracking cost, input effort, time at the bound, solve times,
fallbacks), the exact against the blocked MPC (`flexarm_drake.study.tasks.
exact_comparison`: ``exact_vs_blocked.md`` / ``.json`` / ``_input.png``), ``runs.npz``
and ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from flexarm_drake.control.mpc_qp import CondensedTrackingQp, condense_tracking_qp
from flexarm_drake.control.tracking_problem import TrackingLog, TrackingReference
from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
from flexarm_drake.diagrams.tracking import simulate_tracking
from flexarm_drake.io import (
    save_figure_atomic,
    save_npz_atomic,
    write_json_atomic,
    write_text_atomic,
)
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.plotting import metrics_markdown, plot_tracking, plot_tracking_errors
from flexarm_drake.study.progress import Progress, silent
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.settings import Task4Settings
from flexarm_drake.study.tasks.common import (
    Scenario,
    TaskResult,
    load_tracked_trajectory,
    mpc_weights,
    tracked_part,
)
from flexarm_drake.study.tasks.exact_comparison import (
    EXACT,
    quadratic_tracking_cost,
    write_exact_comparison,
)

# A sample counts as "at the bound" within this distance of it [N m].
AT_BOUND_TOLERANCE = 1e-6
# Per-solve time targets [ms] of benchmarks/bench_mpc.py (README, Benchmarks), drawn
# on the histogram.
SOLVE_TIME_TARGETS_MS = {"median": 0.5, "p99": 2.0}
# Span of the torque plot of the saturated transient [s].
TRANSIENT_WINDOW_S = 0.5


def _scenarios(config: Task4Settings) -> dict[str, Scenario]:
    """Scenario name -> its run conditions (bounded ones with the task's or their own bounds)."""
    bounds = config.mpc.u_bounds_nm
    noise = config.measurement_noise_fraction
    scenarios = {}
    for prefix, levels, u_bounds in (
        ("", config.x0_perturbation_levels, None),
        ("saturated_", config.saturated_x0_perturbation_levels, bounds),
    ):
        for level in levels:
            name = "no_disturbance" if level == 0.0 else f"x0_perturbation_{level:g}"
            scenarios[prefix + name] = Scenario(x0_perturbation_level=level, u_bounds=u_bounds)
    if noise > 0.0:
        scenarios["measurement_noise"] = Scenario(measurement_noise=noise)
        scenarios["saturated_measurement_noise"] = Scenario(
            measurement_noise=noise, u_bounds=bounds
        )
    biggest = max(config.saturated_x0_perturbation_levels)
    scenarios[f"tight_bounds_x0_perturbation_{biggest:g}"] = Scenario(
        x0_perturbation_level=biggest, u_bounds=config.tight_u_bounds_nm
    )
    return scenarios


def _title(controller: str, spec: Scenario) -> str:
    parts = []
    if spec.x0_perturbation_level > 0.0:
        parts.append(f"initial perturbation {spec.x0_perturbation_level:g}")
    if spec.measurement_noise > 0.0:
        parts.append(f"measurement noise {spec.measurement_noise:g}")
    if spec.u_bounds is not None:
        parts.append(f"u in [{spec.u_bounds[0]:g}, {spec.u_bounds[1]:g}] N·m")
    return f"{controller} tracking of the Task 2 trajectory: " + (
        ", ".join(parts) if parts else "no disturbance"
    )


def bound_statistics(u: np.ndarray, dt: float, u_bounds: tuple[float, float] | None) -> dict:
    """How often and how long the input ``u`` (TT,) sat at a bound (within 1e-6 N m)."""
    if u_bounds is None:
        return {
            "time_at_bound_s": 0.0,
            "fraction_at_bound": 0.0,
            "intervals_at_bound": 0,
            "longest_interval_at_bound_s": 0.0,
            "last_time_at_bound_s": None,
        }
    at = (u <= u_bounds[0] + AT_BOUND_TOLERANCE) | (u >= u_bounds[1] - AT_BOUND_TOLERANCE)
    edges = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0]
    lengths = ends - starts
    return {
        "time_at_bound_s": float(np.count_nonzero(at) * dt),
        "fraction_at_bound": float(np.mean(at)),
        "intervals_at_bound": int(starts.size),
        "longest_interval_at_bound_s": float(lengths.max() * dt) if lengths.size else 0.0,
        "last_time_at_bound_s": float((ends[-1] - 1) * dt) if ends.size else None,
    }


def comparison_row(
    scenario: str,
    controller: str,
    log: TrackingLog,
    dt: float,
    u_bounds: tuple[float, float] | None,
    *,
    weights: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """One row of the LQR vs MPC table.

    ``weights`` (Q, R) adds ``tracking_cost``, `quadratic_tracking_cost` of the run:
    sum over the samples of dx' Q dx + du' R du.
    """
    m = log.metrics
    error_deg = np.degrees(m.state_max_error)
    rms_deg = np.degrees(m.state_rms_error)
    row = {
        "scenario": scenario,
        "controller": controller,
        "initial_error_norm": m.initial_error_norm,
        "max_error_norm": m.max_error_norm,
        "final_error_norm": m.final_error_norm,
        "rms_error_theta1_deg": float(rms_deg[0]),
        "rms_error_theta2_deg": float(rms_deg[1]),
        "max_error_theta2_deg": float(error_deg[1]),
        "input_rms_nm": float(np.sqrt(np.mean(log.u**2))),
        "input_rms_error_nm": m.input_rms_error,
        "input_max_abs_nm": m.input_max_abs,
        **bound_statistics(log.u[0], dt, u_bounds),
        "simulation_wall_time_s": float(log.wall_time_s),
    }
    if weights is not None:
        row["tracking_cost"] = quadratic_tracking_cost(
            log.x, log.u, log.x_ref, log.u_ref, *weights
        )
    summary = log.extras.get("summary")
    if summary is not None:
        row |= {
            "solve_time_median_ms": summary.get("solve_time_median_ms"),
            "solve_time_p99_ms": summary.get("solve_time_p99_ms"),
            "solve_time_max_ms": summary.get("solve_time_max_ms"),
            "iterations_median": summary.get("iterations_median"),
            "fallback_count": summary.get("fallback_count"),
        }
    return row


def _markdown(rows: list[dict]) -> str:
    columns = (
        "scenario", "controller", "max_error_norm", "final_error_norm",
        "rms_error_theta1_deg", "rms_error_theta2_deg", "tracking_cost", "input_rms_nm",
        "input_max_abs_nm",
        "time_at_bound_s", "intervals_at_bound", "solve_time_median_ms", "solve_time_p99_ms",
        "fallback_count", "simulation_wall_time_s",
    )  # fmt: skip
    compact = [{key: row.get(key, "") for key in columns} for row in rows]
    return metrics_markdown(compact)


def _plot_solve_times(logs: dict, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(9.0, 5.0))
    FigureCanvasAgg(figure)
    axis = figure.add_subplot(1, 1, 1)
    everything = np.concatenate(
        [log.extras["solve_time_s"][log.extras["solved"]] for log in logs.values()]
    )
    bins = np.logspace(
        np.log10(max(everything.min(), 1e-6) * 1e3), np.log10(everything.max() * 1e3), 60
    )
    for name, log in logs.items():
        times_ms = log.extras["solve_time_s"][log.extras["solved"]] * 1e3
        axis.hist(times_ms, bins=bins.tolist(), histtype="step", lw=1.1, label=name)
    for label, value in SOLVE_TIME_TARGETS_MS.items():
        axis.axvline(value, color="C3", ls="--" if label == "median" else ":", lw=1.0,
                     label=f"target {label} {value:g} ms")  # fmt: skip
    median = np.median(everything) * 1e3
    p99 = np.percentile(everything, 99) * 1e3
    axis.set_xscale("log")
    axis.set_yscale("log")
    axis.set_xlabel("wall time per solve (coefficient update + OsqpSolver.Solve) [ms]")
    axis.set_ylabel("solves per bin")
    axis.set_title(
        f"MPC solve times, all scenarios: median {median:.3f} ms, p99 {p99:.3f} ms "
        f"({everything.size} solves)"
    )
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="upper right", fontsize="x-small")
    return save_figure_atomic(figure, path)


def _plot_input_comparison(mpc_log, lqr_log, u_bounds, path: Path, title: str) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10.0, 6.5), layout="constrained")
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1)
    t = mpc_log.t
    window = t <= min(t[-1], TRANSIENT_WINDOW_S)  # the saturated transient
    top.plot(t[window], lqr_log.u[0, window], color="C2", lw=1.2, label="LQR (clipped)")
    top.plot(t[window], mpc_log.u[0, window], color="C0", lw=1.2, label="MPC")
    top.plot(t[window], mpc_log.u_ref[0, window], "--", color="C1", lw=1.0, label="reference")
    for number, value in enumerate(u_bounds):
        top.axhline(value, ls=(0, (4, 3)), color="C3", lw=1.0,
                    label="input bounds" if number == 0 else None)  # fmt: skip
    top.set_ylabel("u [N m]")
    top.set_xlabel("time [s]")
    top.set_title(f"torque over the first {TRANSIENT_WINDOW_S:g} s")
    top.grid(True, alpha=0.3)
    top.legend(loc="best", fontsize="small")
    for name, log, color in (("LQR (clipped)", lqr_log, "C2"), ("MPC", mpc_log, "C0")):
        bottom.semilogy(t, np.maximum(np.linalg.norm(log.error, axis=0), 1e-12), color=color,
                        lw=1.2, label=name)  # fmt: skip
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("||x - x_ref||")
    bottom.set_title("tracking error norm over the run")
    bottom.grid(True, which="both", alpha=0.3)
    bottom.legend(loc="best", fontsize="small")
    figure.suptitle(title)
    return save_figure_atomic(figure, path)


@dataclasses.dataclass(frozen=True)
class _Setup:
    """What every scenario of a run shares: the tracked reference and both controllers' data.

    ``reference`` is the tracked part (the first ``duration_s``); ``full_range`` is the
    torque range of the whole Task 2 reference [N m].
    """

    config: Task4Settings
    reference: TrackingReference
    scenarios: dict
    horizon: int
    Q: np.ndarray
    R: np.ndarray
    condensed: CondensedTrackingQp
    condense_time_s: float
    gains: lqr_tracking.LqrGains
    full_range: tuple

    @property
    def u_bounds(self) -> tuple:
        return self.config.mpc.u_bounds_nm

    @property
    def margins(self) -> tuple:
        """How far the bounds lie outside the reference torque, below and above [N m]."""
        return (self.full_range[0] - self.u_bounds[0], self.u_bounds[1] - self.full_range[1])


@dataclasses.dataclass(frozen=True)
class _Logs:
    """The runs of both controllers by scenario name, and the failed runs' reasons."""

    mpc: dict
    lqr: dict
    failures: dict


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    trajectory_settings: SettingsLike = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Track the Task 2 trajectory with MPC and LQR in every scenario; write ``task4/``."""
    import matplotlib

    matplotlib.use("Agg")

    config = Task4Settings.from_mapping(settings)
    out_dir = Path(out_dir)
    task_dir = out_dir / "task4"
    reporter = reporter or silent()
    _, reference = load_tracked_trajectory(
        out_dir, params=params, trajectory_settings=trajectory_settings, reporter=reporter
    )
    setup = _set_up(config, reference)
    logs = _simulate_scenarios(setup, reporter)

    files, saturated = _write_tracking_figures(task_dir, setup, logs)
    files += _write_comparison_table(task_dir, setup, logs)
    exact, exact_inputs, exact_files = write_exact_comparison(task_dir, setup, logs, reporter)
    files += exact_files
    files.append(_save_runs(task_dir, setup.reference, logs, exact_inputs))

    problems = _problems(setup, logs, exact)
    ok = not problems and bool(logs.mpc)
    median_ms, p99_ms, key_metric = _key_metric(setup, logs.mpc, saturated, exact)
    status = "; ".join(problems) if problems else f"tracked in {len(logs.mpc)} scenarios"
    summary = {
        "settings": config.as_dict(),
        "params": params.as_dict(),
        "reference": _reference_summary(setup),
        "mpc": {
            "horizon_steps": setup.horizon,
            "block_lengths": list(setup.condensed.block_lengths),
            "terminal": config.mpc.terminal,
            "condense_time_s": setup.condense_time_s,
            "solve_time_median_ms": median_ms,
            "solve_time_p99_ms": p99_ms,
            "solve_time_targets_ms": SOLVE_TIME_TARGETS_MS,
            "scenarios": {name: log.extras["summary"] for name, log in logs.mpc.items()},
        },
        "exact_mpc": exact,
        "failed": logs.failures,
        "ok": ok,
        "status": status,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    return TaskResult(
        name="task4", ok=ok, status=status, key_metric=key_metric, files=tuple(files)
    )


def _set_up(config: Task4Settings, reference) -> _Setup:
    """The scenarios, the condensed QP data and the TVLQR gains of a run."""
    full_range = (float(reference.u_ref.min()), float(reference.u_ref.max()))
    reference = tracked_part(reference, config.duration_s)
    horizon = config.mpc.horizon_steps
    Q, R = mpc_weights(config.mpc)
    start = time.perf_counter()
    condensed = condense_tracking_qp(
        reference,
        horizon=horizon,
        Q=Q,
        R=R,
        terminal=config.mpc.terminal,
        move_blocks=config.mpc.move_blocks,
    )
    condense_time = time.perf_counter() - start
    return _Setup(
        config=config,
        reference=reference,
        scenarios=_scenarios(config),
        horizon=horizon,
        Q=Q,
        R=R,
        condensed=condensed,
        condense_time_s=condense_time,
        gains=lqr_tracking.compute_gains(reference, Q=Q, R=R),
        full_range=full_range,
    )


def _reference_summary(setup: _Setup) -> dict:
    reference = setup.reference
    return {
        "source": "task2",
        "dt_s": reference.dt,
        "num_steps": reference.num_steps,
        "duration_s": reference.duration,
        "u_ref_range_nm": list(setup.full_range),
        "u_bounds_nm": list(setup.u_bounds),
        "u_bounds_margins_nm": list(setup.margins),
        "final_state": reference.x_ref[:, -1].tolist(),
    }


def _simulate_scenarios(setup: _Setup, reporter) -> _Logs:
    """Run every scenario with both controllers."""
    reference, config = setup.reference, setup.config
    # One diagram per controller, reused by every scenario (bounds, initial state and
    # noise are Context data).
    mpc_diagram = mpc_tracking.build_mpc_tracking_diagram(reference, precomputed=setup.condensed)
    lqr_diagram = lqr_tracking.build_lqr_tracking_diagram(reference, gains=setup.gains)
    logs = _Logs(mpc={}, lqr={}, failures={})
    for name, spec in setup.scenarios.items():
        common = spec.run_conditions(reference, seed=config.seed, gain=config.x0_perturbation_gain)
        x0 = common.pop("x0")
        bar = reporter.bar(f"MPC {name}", total=reference.duration, unit="s")
        try:
            with bar:
                logs.mpc[name] = mpc_tracking.simulate_mpc_tracking(
                    mpc_diagram, x0, on_progress=bar.update, **common
                )
        except FloatingPointError as error:
            logs.failures[f"MPC {name}"] = str(error)
        try:
            logs.lqr[name] = simulate_tracking(lqr_diagram, x0, **common)
        except FloatingPointError as error:
            logs.failures[f"LQR {name}"] = str(error)
    return logs


def _write_tracking_figures(task_dir, setup: _Setup, logs: _Logs):
    """The tracking, error, solve-time and MPC-vs-LQR figures; returns (files, saturated)."""
    files = []
    scenarios, horizon = setup.scenarios, setup.horizon
    for name, log in logs.mpc.items():
        spec = scenarios[name]
        files.append(
            plot_tracking(
                log,
                task_dir / f"tracking_{name}.png",
                title=_title(f"MPC ({horizon} steps)", spec),
                u_bounds=spec.u_bounds,
                label="MPC",
            )
        )
    if logs.mpc:
        files.append(
            plot_tracking_errors(
                logs.mpc,
                task_dir / "tracking_errors.png",
                title=f"MPC ({horizon}-step horizon) tracking error per scenario",
            )
        )
        files.append(_plot_solve_times(logs.mpc, task_dir / "solve_times.png"))
    saturated = [name for name in logs.mpc if name.startswith("saturated_x0") and name in logs.lqr]
    if saturated:
        name = saturated[-1]  # the biggest saturated disturbance
        files.append(
            _plot_input_comparison(
                logs.mpc[name],
                logs.lqr[name],
                setup.u_bounds,
                task_dir / "mpc_vs_lqr_input.png",
                title=f"MPC vs LQR, {_title('', scenarios[name]).split(': ')[1]}",
            )
        )
        files.append(
            plot_tracking_errors(
                {f"MPC {n}": logs.mpc[n] for n in saturated}
                | {f"LQR {n}": logs.lqr[n] for n in saturated},
                task_dir / "mpc_vs_lqr_errors.png",
                title="Tracking error under input saturation: MPC vs LQR (clipped)",
            )
        )
    return files, saturated


def _write_comparison_table(task_dir, setup: _Setup, logs: _Logs) -> list[Path]:
    """comparison.md and comparison.json: one row per scenario and controller."""
    files = []
    rows = []
    for name, spec in setup.scenarios.items():
        for controller, runs in (("LQR", logs.lqr), ("MPC", logs.mpc)):
            if name in runs:
                rows.append(
                    comparison_row(
                        name,
                        controller,
                        runs[name],
                        setup.reference.dt,
                        spec.u_bounds,
                        weights=(setup.Q, setup.R),
                    )
                )
    if rows:
        files.append(write_text_atomic(task_dir / "comparison.md", _markdown(rows)))
    files.append(
        write_json_atomic(task_dir / "comparison.json", {"rows": rows, "failed": logs.failures})
    )
    return files


def _save_runs(task_dir, reference, logs: _Logs, exact_inputs) -> Path:
    """runs.npz: the reference and every run's states, torques and solve times."""
    runs = {"t": reference.t, "x_ref": reference.x_ref, "u_ref": reference.u_ref}
    for name, log in logs.mpc.items():
        runs[f"mpc_x_{name}"] = log.x
        runs[f"mpc_u_{name}"] = log.u
        runs[f"mpc_solve_time_s_{name}"] = log.extras["solve_time_s"]
    for name, log in logs.lqr.items():
        runs[f"lqr_x_{name}"] = log.x
        runs[f"lqr_u_{name}"] = log.u
    for name, torques in exact_inputs.items():
        runs[f"exact_mpc_u_{name}"] = torques[EXACT]
    return save_npz_atomic(task_dir / "runs.npz", **runs)


def _problems(setup: _Setup, logs: _Logs, exact) -> list[str]:
    """What makes the task fail: failed runs, fallbacks, bounds left."""
    scenarios = setup.scenarios
    problems = [f"{name}: {reason}" for name, reason in logs.failures.items()]
    for name, log in logs.mpc.items():
        summary = log.extras["summary"]
        if summary["fallback_count"]:
            problems.append(f"MPC {name}: {summary['fallback_count']} fallback inputs")
        bounds = scenarios[name].u_bounds
        if bounds is not None and (log.u.min() < bounds[0] or log.u.max() > bounds[1]):
            problems.append(f"MPC {name} left the input bounds")
    for name, stats in exact["exact"].items():
        if stats["fallback_count"]:
            problems.append(f"exact MPC {name}: {stats['fallback_count']} fallback inputs")
        if not stats["bounds_held"]:
            problems.append(f"exact MPC {name} left the input bounds")
    return problems


def _key_metric(setup: _Setup, mpc_logs, saturated, exact):
    """(median solve ms, p99 solve ms, the task's key metric line)."""
    scenarios, config = setup.scenarios, setup.config
    all_times = (
        np.concatenate(
            [log.extras["solve_time_s"][log.extras["solved"]] for log in mpc_logs.values()]
        )
        if mpc_logs
        else np.array([np.nan])
    )
    median_ms = float(np.median(all_times) * 1e3)
    p99_ms = float(np.percentile(all_times, 99) * 1e3)
    key_metric = f"solve median {median_ms:.3f} ms, p99 {p99_ms:.3f} ms"
    biggest_saturated = saturated[-1] if saturated else None
    if biggest_saturated is not None:
        m = mpc_logs[biggest_saturated].metrics
        level = scenarios[biggest_saturated].x0_perturbation_level
        key_metric += (
            f"; saturated {level:g} perturbation error "
            f"{m.initial_error_norm:.3g} -> {m.final_error_norm:.3g}"
        )
    if exact["rows"]:
        task_rows = [row for row in exact["rows"] if row["controller"].endswith("(Task 4)")]
        key_metric += (
            f"; {config.mpc.move_blocks} blocks vs exact: cost "
            f"{max((row['cost_increase_percent'] for row in task_rows), key=abs):+.2g} %, "
            "max |Δu| "
            f"{max(row['max_abs_du_nm'] for row in task_rows):.2g} N m"
        )
    return median_ms, p99_ms, key_metric
