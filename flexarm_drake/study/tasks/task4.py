"""Task 4: tracking the Task 2 optimal trajectory with MPC (OSQP through Drake).

The Task 2 optimal trajectory (`flexarm_drake.study.trajectories.load_or_compute`) is the
reference. The MPC (`flexarm_drake.systems.mpc`, diagram `flexarm_drake.diagrams.mpc_tracking`)
solves at every
1 ms control period the condensed, move-blocked linear time-varying tracking QP over a
400-step horizon with the report's weights Q = diag(16, 16, 6, 6), R = 1e-4 and the TVLQR
cost-to-go as terminal weight; the QP data of all start samples are computed once and
shared by the scenarios. The report's scenarios are run: no disturbance, the 0.2 and 0.4
initial-state perturbations, each with input saturation, measurement noise, and
saturation with measurement noise. TVLQR with the same weights, its input clipped to
the same bounds, runs every scenario for comparison. One diagram per controller
serves every scenario: bounds, initial state and noise are Context data.

Input bounds: the Task 2 reference input spans about [-20.7, 46.3] N m (its maximum at
t = 0, where the arm starts held against gravity); the default bounds [-30, 60] N m
contain it everywhere with a margin of more than 9 N m, so the undisturbed run never
touches them, while the disturbed transients, which ask for several hundred N m at
first, saturate. `summary.json` reports the reference's range and margins, and the
comparison table how long each run sat at a bound. One more scenario,
``tight_bounds_x0_perturbation_<biggest level>``, uses ``tight_u_bounds_nm`` ([-15, 40]
N m by default), which cut into the reference torque (its 46.3 N m peak holds the arm
at 60 deg): there the bounds bind for seconds rather than tenths of a second, which is
where the MPC's knowledge of them matters.

Files under ``task4/``: ``tracking_<scenario>.png`` (MPC states and input against the
reference, bounds drawn), ``tracking_errors.png`` (MPC error norms), ``mpc_vs_lqr_
errors.png`` and ``mpc_vs_lqr_input.png`` (the saturated bigger disturbance),
``solve_times.png`` (distribution of the per-solve wall times), ``comparison.md`` and
``comparison.json`` (LQR vs MPC in every scenario: errors, tracking cost, input effort,
time at the bound, solve-time median and p99, fallbacks), ``runs.npz`` and
``summary.json``.

The price of move blocking (`flexarm_drake.study.tasks.exact_comparison`): on the first
``exact_comparison_window_s`` (2 s) of the saturated 0.2 and 0.4 scenarios the exact,
unblocked MPC (`flexarm_drake.systems.mpc_exact`, Clarabel) runs in closed loop beside the
blocked one (and beside ``exact_comparison_move_blocks`` other blockings):
``exact_vs_blocked.md`` / ``.json`` (max |Δu| of the applied torques, tracking costs and
their difference in percent, the exact solves' times, and whether the blocking stays
within ``blocking_cost_tolerance_percent``), ``exact_vs_blocked_input.png``;
``summary.json`` holds the same under "exact_mpc".

quick=True (the test suite's run) tracks the first ``quick_duration_s`` (6 s) of the
reference with a ``quick_horizon_steps`` (50) step horizon in two scenarios, no
disturbance and the saturated bigger disturbance, and writes every kind of file.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from flexarm_drake.control.mpc_qp import CondensedTrackingQp, condense_tracking_qp
from flexarm_drake.control.tracking_problem import TrackingReference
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
from flexarm_drake.study.settings import Task4Settings
from flexarm_drake.study.tasks.common import (
    Scenario,
    TaskResult,
    load_tracked_trajectory,
)
from flexarm_drake.study.tasks.exact_comparison import (
    EXACT,
    compare_exact_and_blocked,
    quadratic_tracking_cost,
)

# A sample counts as "at the bound" within this distance of it [N m].
AT_BOUND_TOLERANCE = 1e-6
# Per-solve time targets [ms] of benchmarks/bench_mpc.py (README, Benchmarks), drawn
# on the histogram.
SOLVE_TIME_TARGETS_MS = {"median": 0.5, "p99": 2.0}
# Span of the torque plot of the saturated transient [s].
TRANSIENT_WINDOW_S = 0.5


def _weights(config: Task4Settings):
    """(Q, R) of the settings as matrices."""
    return np.diag(config.Q_diagonal), np.array([[config.R]])


def _scenarios(config: Task4Settings) -> dict[str, Scenario]:
    """Scenario name -> its run conditions (bounded ones with the task's or their own bounds)."""
    bounds = config.u_bounds_nm
    noise = config.measurement_noise_fraction
    scenarios = {}
    for saturated in (False, True):
        for level in config.x0_perturbation_levels:
            name = "no_disturbance" if level == 0.0 else f"x0_perturbation_{level:g}"
            name = f"saturated_{name}" if saturated else name
            scenarios[name] = Scenario(
                x0_perturbation_level=level, u_bounds=bounds if saturated else None
            )
    if noise > 0.0:
        scenarios["measurement_noise"] = Scenario(measurement_noise=noise)
        scenarios["saturated_measurement_noise"] = Scenario(
            measurement_noise=noise, u_bounds=bounds
        )
    biggest = max(config.x0_perturbation_levels, default=0.0)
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
    if spec.saturated:
        parts.append(f"u in [{spec.u_bounds[0]:g}, {spec.u_bounds[1]:g}] N·m")
    return f"{controller} tracking of the Task 2 trajectory: " + (
        ", ".join(parts) if parts else "no disturbance"
    )


def bound_statistics(u: np.ndarray, dt: float, u_bounds) -> dict:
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
    scenario: str, controller: str, log, dt: float, u_bounds, *, weights=None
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


def _exact_markdown(comparison: dict) -> str:
    """The exact-vs-blocked table, with a paragraph on what it shows."""
    columns = (
        "scenario", "controller", "tracking_cost", "cost_increase_percent", "max_abs_du_nm",
        "time_of_max_du_s", "rms_du_nm", "qp_solves", "solve_time_median_ms",
        "solve_time_p99_ms", "iterations_median", "simulation_wall_time_s",
    )  # fmt: skip
    rows = []
    for row in comparison["rows"]:
        extra = comparison["exact"].get(row["scenario"], {}) if row["controller"] == EXACT else {}
        merged = row | extra
        rows.append({key: merged.get(key, "") for key in columns})
    lead = (
        f"Exact (unblocked, {comparison['horizon_steps']}-step, Clarabel) MPC against move "
        f"blocking, closed loop over the first {comparison['window_s']:g} s of the saturated "
        "transients. tracking_cost: sum of dx' Q dx + du' R du over the window plus the "
        "TVLQR cost-to-go of the final state; cost_increase_percent: against the exact MPC; "
        "max_abs_du_nm: largest difference of the applied torques. "
        + comparison["verdict"]["text"]
        + "."
    )
    return lead + "\n\n" + metrics_markdown(rows)


def _plot_exact_inputs(inputs: dict, dt: float, u_bounds, path: Path) -> Path:
    """Torques of the exact and blocked MPCs over the window, and their differences."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10.0, 3.2 * len(inputs) + 0.6), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(inputs), 2, squeeze=False)
    for (name, torques), (left, right) in zip(inputs.items(), axes):
        exact = torques[EXACT]
        t = np.arange(exact.size) * dt
        for number, (controller, u) in enumerate(torques.items()):
            left.plot(t, u, lw=1.2, color=f"C{number}", label=controller)
            if controller != EXACT:
                right.plot(t, u - exact, lw=1.0, color=f"C{number}", label=controller)
        for value in u_bounds:
            left.axhline(value, ls=(0, (4, 3)), color="C3", lw=0.8)
        left.set_title(f"{name}: applied torque")
        left.set_ylabel("u [N m]")
        right.set_title("blocked minus exact")
        right.set_ylabel("Δu [N m]")
        for axis in (left, right):
            axis.set_xlabel("time [s]")
            axis.grid(True, alpha=0.3)
            axis.legend(loc="best", fontsize="x-small")
    figure.suptitle("The price of move blocking: exact (unblocked) vs blocked MPC")
    return save_figure_atomic(figure, path)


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
        axis.hist(times_ms, bins=bins, histtype="step", lw=1.1, label=name)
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

    ``reference`` is the tracked part (the first ``quick_duration_s`` in a quick run);
    ``full_range`` is the torque range of the whole Task 2 reference [N m].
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
        return self.config.u_bounds_nm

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
    quick: bool = False,
    settings=None,
    trajectory_settings=None,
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
    setup = _set_up(config, reference, quick)
    logs = _simulate_scenarios(setup, reporter)

    files, saturated = _write_tracking_figures(task_dir, setup, logs)
    files += _write_comparison_table(task_dir, setup, logs)
    exact, exact_inputs, exact_files = _write_exact_comparison(task_dir, setup, logs, reporter)
    files += exact_files
    files.append(_save_runs(task_dir, setup.reference, logs, exact_inputs))

    problems = _problems(setup, logs, exact)
    ok = not problems and bool(logs.mpc)
    median_ms, p99_ms, key_metric = _key_metric(setup, logs.mpc, saturated, exact)
    status = "; ".join(problems) if problems else f"tracked in {len(logs.mpc)} scenarios"
    summary = {
        "settings": config.as_dict(),
        "quick": quick,
        "params": params.as_dict(),
        "reference": _reference_summary(setup),
        "mpc": {
            "horizon_steps": setup.horizon,
            "block_lengths": list(setup.condensed.block_lengths),
            "terminal": config.terminal,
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


def _set_up(config: Task4Settings, reference, quick: bool) -> _Setup:
    """The scenarios, the condensed QP data and the TVLQR gains of a run."""
    full_range = (float(reference.u_ref.min()), float(reference.u_ref.max()))
    horizon = config.horizon_steps
    scenarios = _scenarios(config)
    if quick:
        reference = reference.truncated(config.quick_duration_s)
        horizon = config.quick_horizon_steps
        biggest = max(config.x0_perturbation_levels, default=0.0)
        keep = {
            "no_disturbance",
            f"saturated_x0_perturbation_{biggest:g}",
            f"tight_bounds_x0_perturbation_{biggest:g}",
        }
        scenarios = {name: spec for name, spec in scenarios.items() if name in keep}
    Q, R = _weights(config)
    start = time.perf_counter()
    condensed = condense_tracking_qp(
        reference,
        horizon=horizon,
        Q=Q,
        R=R,
        terminal=config.terminal,
        move_blocks=config.move_blocks,
    )
    condense_time = time.perf_counter() - start
    return _Setup(
        config=config,
        reference=reference,
        scenarios=scenarios,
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


def _write_exact_comparison(task_dir, setup: _Setup, logs: _Logs, reporter):
    """The exact against the blocked MPC; returns (comparison, exact inputs, files)."""
    files = []
    start = time.perf_counter()
    exact_inputs = {}
    try:
        exact, exact_inputs = compare_exact_and_blocked(
            setup.reference,
            setup.config,
            (setup.Q, setup.R),
            setup.scenarios,
            logs.mpc,
            setup.gains.P,
            setup.horizon,
            reporter,
        )
    except FloatingPointError as error:
        logs.failures["exact MPC comparison"] = str(error)
        exact = {"rows": [], "exact": {}, "verdict": {"text": f"failed: {error}"}}
    exact["wall_time_s"] = time.perf_counter() - start
    if exact["rows"]:
        files.append(write_text_atomic(task_dir / "exact_vs_blocked.md", _exact_markdown(exact)))
        files.append(
            _plot_exact_inputs(
                exact_inputs,
                setup.reference.dt,
                setup.u_bounds,
                task_dir / "exact_vs_blocked_input.png",
            )
        )
    files.append(write_json_atomic(task_dir / "exact_vs_blocked.json", exact))
    return exact, exact_inputs, files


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
    """What makes the task fail: failed runs, fallbacks, bounds left or not containing u_ref."""
    # Verdict: every run finished, the saturated MPC runs kept the bounds, no fallbacks,
    # and the bounds contain the reference input.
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
    if min(setup.margins) <= 0.0:
        problems.append(
            f"u_bounds_nm {list(setup.u_bounds)} do not contain the reference input "
            f"{setup.full_range}"
        )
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
        key_metric += (
            f"; saturated {scenarios[biggest_saturated].x0_perturbation_level:g} perturbation error "
            f"{m.initial_error_norm:.3g} -> {m.final_error_norm:.3g}"
        )
    if exact["rows"]:
        task_rows = [row for row in exact["rows"] if row["controller"].endswith("(Task 4)")]
        key_metric += (
            f"; {config.move_blocks} blocks vs exact: cost "
            f"{max((row['cost_increase_percent'] for row in task_rows), key=abs):+.2g} %, "
            "max |Δu| "
            f"{max(row['max_abs_du_nm'] for row in task_rows):.2g} N m"
        )
    return median_ms, p99_ms, key_metric
