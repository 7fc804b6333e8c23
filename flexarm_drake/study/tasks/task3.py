"""Task 3: tracking the Task 2 optimal trajectory with time-varying LQR, as a Drake diagram.

The Task 2 optimal trajectory (`flexarm_drake.study.trajectories.load_or_compute`, computed
once and cached) is the reference. TVLQR gains along it come from the Riccati difference
equation of the discrete model with the ``[tvlqr]`` design (the report's weights Q =
diag(16, 16, 6, 6), R = 0.001 and the DARE solution at the final point as terminal
weight). The closed-loop diagram (`flexarm_drake.diagrams.lqr_tracking`) is simulated by
Drake in the report's scenarios (no disturbance, the 0.2 and 0.4 initial-state
perturbations, measurement noise) and in two robustness
cases the report did not run (a plant whose link masses are 10 % heavier than the model's,
and the continuous-time plant integrated by Drake behind a zero-order hold); with
``saturated_case`` set, a last scenario applies the biggest perturbation under the
torque saturation ``u_bounds_nm``. Files under ``task3/``: one figure of states and
torque per scenario, the tracking error of all scenarios on a log scale, a metrics table
(``metrics.md``, ``metrics.json``), the logged runs (``runs.npz``), the diagram's
Graphviz graph (``lqr_diagram.dot``, the same text on every run, and ``.svg`` when the
Graphviz ``dot`` program is installed) and ``summary.json``.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.diagrams.tracking import simulate_tracking
from flexarm_drake.io import (
    save_npz_atomic,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.graphviz import diagram_graphviz
from flexarm_drake.study.plotting import (
    metrics_markdown,
    metrics_rows,
    plot_tracking,
    plot_tracking_errors,
)
from flexarm_drake.study.progress import Progress, silent
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.settings import Task3Settings
from flexarm_drake.study.tasks.common import (
    Scenario,
    TaskResult,
    diverged_runs,
    load_tracked_trajectory,
    tvlqr_weights,
)
from flexarm_drake.systems.plant import FlexibleArm

# What an undisturbed run of the discrete model may deviate from a reference that is an
# exact trajectory of that model (Newton's closed-loop rollout): rounding only.
EXACT_TRACKING_TOLERANCE = 1e-9


def _scenario_name(level: float) -> str:
    return "no_disturbance" if level == 0.0 else f"x0_perturbation_{level:g}"


def _scenario_title(name: str, spec: Scenario) -> str:
    parts = []
    if spec.x0_perturbation_level > 0.0:
        parts.append(f"initial perturbation level {spec.x0_perturbation_level:g}")
    if spec.measurement_noise > 0.0:
        parts.append(f"measurement noise {spec.measurement_noise:g} of max |x_ref|")
    if spec.plant_label is not None:
        parts.append(spec.plant_label)
    if spec.u_bounds is not None:
        parts.append(f"torque within [{spec.u_bounds[0]:g}, {spec.u_bounds[1]:g}] N m")
    return "TVLQR tracking of the Task 2 trajectory: " + (
        ", ".join(parts) if parts else "no disturbance"
    )


def _scenarios(config: Task3Settings, params: ArmParameters) -> dict[str, Scenario]:
    """Scenario name -> its run conditions (and label)."""
    scenarios = {}
    for level in config.x0_perturbation_levels:
        scenarios[_scenario_name(level)] = Scenario(x0_perturbation_level=level)
    noise = config.measurement_noise_fraction
    if noise > 0.0:
        scenarios["measurement_noise"] = Scenario(measurement_noise=noise)
    mass_error = config.mass_error_fraction
    if mass_error != 0.0:
        factor = 1.0 + mass_error
        percent = f"{100.0 * mass_error:+g}"
        scenarios[f"masses_{percent.replace('+', 'plus_').replace('-', 'minus_')}pct"] = Scenario(
            plant_params=params.replace(m1=factor * params.m1, m2=factor * params.m2),
            plant_label=f"plant masses {percent} % off the model",
        )
    if config.continuous_plant:
        scenarios["continuous_plant"] = Scenario(
            plant_time_step=0.0, plant_label="continuous-time plant (Drake integrator)"
        )
    if config.saturated_case:
        scenarios["saturated_perturbation"] = Scenario(
            x0_perturbation_level=max(config.x0_perturbation_levels),
            u_bounds=config.u_bounds_nm,
        )
    return scenarios


class _TrackingDiagrams:
    """The TVLQR tracking diagrams of the task, each built once and reused.

    One diagram with the discrete plant runs every scenario but the continuous-plant
    one (mass errors and bounds are Context data); that one gets its own diagram.
    """

    def __init__(self, reference, gains):
        self._reference = reference
        self._gains = gains
        self._built = {}

    def for_scenario(self, spec: Scenario):
        time_step = self._reference.dt if spec.plant_time_step is None else spec.plant_time_step
        if time_step not in self._built:
            plant = None  # the reference's own discrete model, in Drake's C++ blocks
            if time_step != self._reference.dt:
                plant = FlexibleArm(self._reference.params, time_step, self._reference.method)
            self._built[time_step] = lqr_tracking.build_lqr_tracking_diagram(
                self._reference, gains=self._gains, plant=plant
            )
        return self._built[time_step]


def _simulate(tracking, reference, spec: Scenario, config: Task3Settings, on_progress):
    """One scenario on a built diagram."""
    conditions = spec.run_conditions(reference, seed=config.seed, gain=config.x0_perturbation_gain)
    return simulate_tracking(tracking, on_progress=on_progress, **conditions)


def _write_diagram_graph(task_dir: Path, tracking) -> list[Path]:
    """The tracking diagram of the task (the same for every discrete-plant scenario), as
    Graphviz text that is the same on every run (`canonical_graphviz`)."""
    dot_text = diagram_graphviz(tracking.diagram, max_depth=2)
    files = [write_text_atomic(task_dir / "lqr_diagram.dot", dot_text)]
    dot = shutil.which("dot")
    if dot is not None:
        rendered = subprocess.run(
            [dot, "-Tsvg"], input=dot_text.encode(), capture_output=True, check=False
        )
        if rendered.returncode == 0:
            files.append(write_bytes_atomic(task_dir / "lqr_diagram.svg", rendered.stdout))
    return files


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    trajectory_settings: SettingsLike = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Track the Task 2 trajectory with TVLQR in every scenario and write ``task3/``."""
    import matplotlib

    matplotlib.use("Agg")

    config = Task3Settings.from_mapping(settings)
    out_dir = Path(out_dir)
    task_dir = out_dir / "task3"

    reporter = reporter or silent()
    _, reference = load_tracked_trajectory(
        out_dir, params=params, trajectory_settings=trajectory_settings, reporter=reporter
    )
    start = time.perf_counter()
    gains = lqr_tracking.compute_gains(reference, **tvlqr_weights(config.tvlqr))
    gains_time = time.perf_counter() - start

    scenarios = _scenarios(config, params)
    built = _TrackingDiagrams(reference, gains)
    logs, failures = _simulate_scenarios(built, reference, scenarios, config, reporter)

    files = _write_outputs(task_dir, reference, scenarios, logs, failures, built)

    ok, status, key_parts = _verdict(logs, failures, scenarios)
    summary = {
        "settings": config.as_dict(),
        "params": params.as_dict(),
        "reference": {
            "source": "task2",
            "method": reference.method,
            "dt_s": reference.dt,
            "num_steps": reference.num_steps,
            "duration_s": reference.duration,
        },
        "gains_time_s": gains_time,
        "terminal_weight": gains.P[-1].tolist(),
        "first_gain": gains.K[0, 0].tolist(),
        "last_gain": gains.K[-1, 0].tolist(),
        "scenarios": {
            name: {
                "metrics": log.metrics.as_dict(),
                "x0": log.x0.tolist(),
                "simulation_wall_time_s": log.wall_time_s,
            }
            for name, log in logs.items()
        },
        "failed": failures,
        "ok": ok,
        "status": status,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    return TaskResult(
        name="task3",
        ok=ok,
        status=status,
        key_metric="; ".join(key_parts),
        files=tuple(files),
    )


def _simulate_scenarios(built, reference, scenarios, config, reporter):
    """Every scenario on its (reused) diagram; returns (logs, failures)."""
    logs = {}
    failures = {}
    for name, spec in scenarios.items():
        bar = reporter.bar(f"LQR {name}", total=reference.duration, unit="s")
        try:
            with bar:
                tracking = built.for_scenario(spec)
                logs[name] = _simulate(tracking, reference, spec, config, bar.update)
        except FloatingPointError as error:  # a diverged closed loop is a result
            failures[name] = str(error)
    failures |= diverged_runs(logs)
    return logs, failures


def _write_outputs(task_dir, reference, scenarios, logs, failures, built) -> list[Path]:
    """The figures, the metrics table, the runs file and the diagram's graph."""
    files = []
    for name, log in logs.items():
        spec = scenarios[name]
        files.append(
            plot_tracking(
                log,
                task_dir / f"tracking_{name}.png",
                title=_scenario_title(name, spec),
                u_bounds=spec.u_bounds,
            )
        )
    if logs:
        files.append(
            plot_tracking_errors(
                logs,
                task_dir / "tracking_errors.png",
                title="TVLQR tracking error of the Task 2 trajectory per scenario",
            )
        )
    rows = metrics_rows(logs) if logs else []
    if logs:
        files.append(write_text_atomic(task_dir / "metrics.md", metrics_markdown(rows)))
    files.append(
        write_json_atomic(
            task_dir / "metrics.json",
            {"scenarios": rows, "failed": failures},
        )
    )
    runs = {"t": reference.t, "x_ref": reference.x_ref, "u_ref": reference.u_ref}
    for name, log in logs.items():
        runs[f"x_{name}"] = log.x
        runs[f"u_{name}"] = log.u
    files.append(save_npz_atomic(task_dir / "runs.npz", **runs))
    files.extend(_write_diagram_graph(task_dir, built.for_scenario(Scenario())))
    return files


def _verdict(logs, failures, scenarios):
    """(ok, status, key metric parts): every run finished and the exact run tracks exactly."""
    undisturbed = logs.get("no_disturbance")
    exact = undisturbed is not None and (
        undisturbed.metrics.max_error_norm < EXACT_TRACKING_TOLERANCE
    )
    ok = not failures and bool(logs) and (undisturbed is None or exact)
    if failures:
        status = f"closed loop diverged in {sorted(failures)}"
    elif undisturbed is not None and not exact:
        status = (
            "the undisturbed run does not track the reference exactly (max error norm "
            f"{undisturbed.metrics.max_error_norm:.3g}); is it a trajectory of the model?"
        )
    else:
        status = f"tracked in {len(logs)} scenarios"
    key_parts = []
    if undisturbed is not None:
        key_parts.append(f"undisturbed error {undisturbed.metrics.max_error_norm:.2g}")
    biggest = max((spec.x0_perturbation_level for spec in scenarios.values()), default=0.0)
    perturbed = logs.get(_scenario_name(biggest)) if biggest > 0.0 else None
    if perturbed is not None:
        key_parts.append(
            f"{biggest:g} perturbation error {perturbed.metrics.initial_error_norm:.3g} -> "
            f"{perturbed.metrics.final_error_norm:.3g}"
        )
    if "measurement_noise" in logs:
        key_parts.append(
            f"noisy final error {logs['measurement_noise'].metrics.final_error_norm:.3g}"
        )
    return ok, status, key_parts
