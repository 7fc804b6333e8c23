"""Task 4's price of move blocking: the exact, unblocked MPC beside the blocked one.

Over the first ``exact_comparison_window_s`` seconds of Task 4's saturated
initial-perturbation scenarios, the exact MPC (`flexarm_drake.systems.mpc_exact`, Clarabel)
runs in closed loop beside Task 4's blocked MPC and the ``exact_comparison_move_blocks``
blockings; all plan along the whole reference. Compared per scenario and blocking: the
largest difference of the applied inputs, and the tracking cost over the window plus the
TVLQR cost-to-go of its last state (so that no law looks cheaper by leaving its error for
after the window), in percent of the exact MPC's.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_drake.control.exact_qp import STATUS_UNCONSTRAINED, ExactTrackingQp
from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.diagrams import mpc_tracking
from flexarm_drake.io import save_figure_atomic, write_json_atomic, write_text_atomic
from flexarm_drake.study.plotting import metrics_markdown, new_figure
from flexarm_drake.study.tasks.common import mpc_design

if TYPE_CHECKING:
    from flexarm_drake.control.tracking_problem import TrackingLog, TrackingReference
    from flexarm_drake.study.progress import Progress
    from flexarm_drake.study.settings import Task4Settings
    from flexarm_drake.study.tasks.common import Scenario
    from flexarm_drake.study.tasks.task4 import _Logs, _Setup

EXACT = "exact MPC"


def quadratic_tracking_cost(
    x: ArrayLike,
    u: ArrayLike,
    x_ref: ArrayLike,
    u_ref: ArrayLike,
    Q: NDArray[np.float64],
    R: NDArray[np.float64],
    P_end: NDArray[np.float64] | None = None,
) -> float:
    """sum_k (dx_k' Q dx_k + du_k' R du_k) over the samples of x (4, K), u (1, K), with
    dx = x - x_ref, du = u - u_ref; with ``P_end`` (4, 4) and x, x_ref (4, K + 1), plus
    the cost-to-go dx_K' P_end dx_K of the last state.

    Raises
    ------
    ValueError
        If the shapes disagree.
    """
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    x_ref, u_ref = np.asarray(x_ref, dtype=float), np.asarray(u_ref, dtype=float)
    steps = u.shape[-1]
    expected = steps + (0 if P_end is None else 1)
    if (u.shape, u_ref.shape, x.shape, x_ref.shape) != ((1, steps),) * 2 + ((4, expected),) * 2:
        raise ValueError(
            f"x {x.shape}, x_ref {x_ref.shape} must be (4, {expected}) and u {u.shape}, "
            f"u_ref {u_ref.shape} (1, {steps})"
        )
    dx = x - x_ref
    du = (u - u_ref)[0]
    stage = dx[:, :steps]
    cost = float(np.einsum("ik,ij,jk->", stage, Q, stage) + float(R[0, 0]) * float(du @ du))
    if P_end is not None:
        cost += float(dx[:, steps] @ P_end @ dx[:, steps])
    return cost


@dataclasses.dataclass(frozen=True)
class _Window:
    """Samples k = 0 .. K - 1 of ``reference``, costed with the MPC's ``weights`` (Q, R)
    and the TVLQR cost-to-go ``P_end`` of the state x[K]."""

    reference: Any
    samples: int
    weights: tuple[Any, Any]
    P_end: np.ndarray

    @property
    def duration(self) -> float:
        return self.samples * self.reference.dt

    def cost(self, x, u) -> float:
        """A run's tracking cost over the window, its last state's cost-to-go added."""
        K, reference = self.samples, self.reference
        x_ref, u_ref = reference.x_ref[:, : K + 1], reference.u_ref[:, :K]
        return quadratic_tracking_cost(
            x[:, : K + 1], u[:, :K], x_ref, u_ref, *self.weights, self.P_end
        )

    def row(self, scenario, controller, blocks, x, u, exact) -> dict:
        """A row of the comparison table (``exact`` None: the exact MPC's own row)."""
        cost = self.cost(x, u)
        row = {
            "scenario": scenario,
            "controller": controller,
            "move_blocks": blocks,
            "window_s": self.duration,
            "tracking_cost": cost,
        }
        if exact is None:
            return row | {"cost_increase_percent": 0.0, "max_abs_du_nm": 0.0, "rms_du_nm": 0.0}
        du = u[0, : self.samples] - exact["u"][0, : self.samples]
        worst = int(np.argmax(np.abs(du)))
        return row | {
            "cost_increase_percent": 100.0 * (cost - exact["cost"]) / exact["cost"],
            "max_abs_du_nm": float(abs(du[worst])),
            "time_of_max_du_s": worst * self.reference.dt,
            "rms_du_nm": float(np.sqrt(np.mean(du**2))),
        }


def _solve_statistics(records: Mapping, dt: float) -> dict:
    """Counts and times of the exact controller's Clarabel solves in a window, from its
    records (`MpcSolveRecords.as_mapping`)."""
    qp = records["solved"] & (records["status"] != STATUS_UNCONSTRAINED)
    times = records["solve_time_s"][qp]
    stats = {
        "qp_solves": int(np.count_nonzero(qp)),
        "unconstrained_certified": int(np.count_nonzero(records["solved"]) - times.size),
        "fallback_count": records["summary"]["fallback_count"],
        "last_qp_solve_s": None,
    }
    if times.size:
        stats |= {
            "solve_time_median_ms": float(np.median(times) * 1e3),
            "solve_time_p99_ms": float(np.percentile(times, 99) * 1e3),
            "iterations_median": float(np.median(records["iterations"][qp])),
            "iterations_max": int(np.max(records["iterations"][qp])),
            "last_qp_solve_s": float(np.nonzero(qp)[0].max() * dt),
        }
    return stats


def compare_exact_and_blocked(
    reference: TrackingReference,
    config: Task4Settings,
    scenarios: dict[str, Scenario],
    mpc_logs: dict[str, TrackingLog],
    P: NDArray[np.float64],
    reporter: Progress,
) -> tuple[dict, dict]:
    """Run the comparison (see the module docstring).

    Parameters
    ----------
    reference, config, scenarios, mpc_logs
        Task 4's reference, settings, scenarios and blocked MPC runs by scenario name.
    P : numpy.ndarray, shape (TT, 4, 4)
        The TVLQR cost-to-go of the MPC's weights (the tail of the cost).

    Returns
    -------
    summary : dict
        ``rows`` (table rows, one per scenario and controller), ``exact`` (solve
        statistics per scenario), ``verdict`` and the settings used; ``rows`` is empty
        when no scenario applies.
    inputs : dict
        Scenario -> controller -> applied torque over the window, shape (K,) [N m].
    """
    names = [
        name
        for name, spec in scenarios.items()
        if name.startswith("saturated_x0_perturbation_")
        and spec.x0_perturbation_level in config.exact_comparison_levels
        and name in mpc_logs
    ]
    design = mpc_design(config.mpc)
    samples = min(round(config.exact_comparison_window_s / reference.dt), reference.num_steps - 1)
    window = _Window(reference, samples, (design["Q"], design["R"]), P[samples])
    result = {
        "window_s": window.duration,
        "horizon_steps": design["horizon"],
        "tolerance_percent": config.blocking_cost_tolerance_percent,
        "scenarios": names,
        "rows": [],
        "exact": {},
    }
    if not names or samples < 1:
        result["verdict"] = {"text": "no saturated perturbation scenario to compare"}
        return result, {}
    qp = ExactTrackingQp(reference, **{k: v for k, v in design.items() if k != "move_blocks"})
    result["exact_memory_bytes"] = qp.memory_bytes()
    exact_diagram = mpc_tracking.build_mpc_tracking_diagram(reference, exact=True, precomputed=qp)
    # The task's own blocking first (its logs are Task 4's), then the others asked for.
    blockings = list(dict.fromkeys([config.mpc.move_blocks, *config.exact_comparison_move_blocks]))
    diagrams = {
        blocks: mpc_tracking.build_mpc_tracking_diagram(
            reference,
            precomputed=condense_tracking_qp(reference, **design | {"move_blocks": blocks}),
        )
        for blocks in blockings[1:]
    }
    low, high = bounds = config.mpc.u_bounds_nm

    def closed_loop(diagram, x0):
        return mpc_tracking.simulate_mpc_tracking(
            diagram, x0, num_samples=samples + 1, u_bounds=bounds
        )

    inputs = {}
    for name in names:
        x0 = mpc_logs[name].x0  # the blocked MPC's run starts there too
        with reporter.bar(f"exact MPC {name}", total=window.duration, unit="s") as bar:
            run = closed_loop(exact_diagram, x0)
            bar.update(window.duration)
        exact = {"u": run.u, "cost": window.cost(run.x, run.u)}
        result["exact"][name] = _solve_statistics(run.extras, reference.dt) | {
            "simulation_wall_time_s": run.wall_time_s,
            "bounds_held": bool(np.all(run.u >= low) and np.all(run.u <= high)),
        }
        result["rows"].append(window.row(name, EXACT, "none", run.x, run.u, None))
        inputs[name] = {EXACT: run.u[0, :samples]}
        for blocks in blockings:
            blocked = closed_loop(diagrams[blocks], x0) if blocks in diagrams else mpc_logs[name]
            x, u = blocked.x, blocked.u
            own = " (Task 4)" if blocks == config.mpc.move_blocks else ""
            controller = f"MPC {blocks} blocks{own}"
            result["rows"].append(window.row(name, controller, blocks, x, u, exact))
            inputs[name][controller] = u[0, :samples]
    result["verdict"] = _verdict(
        result["rows"], config.mpc.move_blocks, config.blocking_cost_tolerance_percent
    )
    return result, inputs


def _verdict(rows: list[dict], task_blocks: int, tolerance: float) -> dict:
    """Whether the task's blocking is within ``tolerance`` percent of the exact cost in
    every scenario, and the coarsest compared blocking that is."""
    worst: dict[int, float] = {}
    for row in rows:
        if row["controller"] != EXACT:
            blocks = row["move_blocks"]
            worst[blocks] = max(worst.get(blocks, 0.0), abs(row["cost_increase_percent"]))
    within = sorted(blocks for blocks, value in worst.items() if value <= tolerance)
    task_ok = worst.get(task_blocks, math.inf) <= tolerance
    if task_ok:
        advice = "the default blocking can stay"
    elif within:
        advice = (
            f"the default blocking should change: {within[0]} blocks, the coarsest compared "
            "blocking within it"
        )
    else:
        advice = (
            "the default blocking should change, and no compared blocking is within it "
            "(add finer ones to task4.exact_comparison_move_blocks)"
        )
    return {
        "task_blocks": task_blocks,
        "task_blocking_within_tolerance": task_ok,
        "worst_abs_cost_difference_percent": worst,
        "coarsest_blocking_within_tolerance": within[0] if within else None,
        "default_should_change": not task_ok,
        "text": (
            f"{task_blocks} move blocks change the exact MPC's tracking cost by at most "
            f"{worst.get(task_blocks, math.nan):.2g} % (tolerance {tolerance:g} %): {advice}"
        ),
    }


def _exact_markdown(comparison: dict) -> str:
    """The exact-vs-blocked table, with a paragraph on what it shows."""
    columns = (
        "scenario", "controller", "tracking_cost", "cost_increase_percent", "max_abs_du_nm",
        "time_of_max_du_s", "rms_du_nm", "qp_solves", "solve_time_median_ms",
        "solve_time_p99_ms", "iterations_median", "simulation_wall_time_s",
    )  # fmt: skip
    exact = comparison["exact"]
    rows = [
        row | (exact.get(row["scenario"], {}) if row["controller"] == EXACT else {})
        for row in comparison["rows"]
    ]
    lead = (
        f"Exact (unblocked, {comparison['horizon_steps']}-step, Clarabel) MPC against move "
        f"blocking, closed loop over the first {comparison['window_s']:g} s of the saturated "
        "transients. tracking_cost: sum of dx' Q dx + du' R du over the window plus the "
        "TVLQR cost-to-go of the final state; cost_increase_percent: against the exact MPC; "
        "max_abs_du_nm: largest difference of the applied torques. "
        + comparison["verdict"]["text"]
        + "."
    )
    return lead + "\n\n" + metrics_markdown(rows, columns)


def _plot_exact_inputs(inputs: dict, dt: float, u_bounds, path: Path) -> Path:
    """Torques of the exact and blocked MPCs over the window, and their differences."""
    figure = new_figure(10.0, 3.2 * len(inputs) + 0.6, layout="constrained")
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
        left.set(title=f"{name}: applied torque", ylabel="u [N m]", xlabel="time [s]")
        right.set(title="blocked minus exact", ylabel="Δu [N m]", xlabel="time [s]")
        for axis in (left, right):
            axis.grid(True, alpha=0.3)
            axis.legend(loc="best", fontsize="x-small")
    figure.suptitle("The price of move blocking: exact (unblocked) vs blocked MPC")
    return save_figure_atomic(figure, path)


def write_exact_comparison(
    task_dir: Path, setup: _Setup, logs: _Logs, reporter: Progress
) -> tuple[dict, dict, list[Path]]:
    """Run the comparison of Task 4's run and write its files; returns (comparison, exact
    inputs, files)."""
    files = []
    start = time.perf_counter()
    exact: dict[str, Any]
    exact_inputs: dict = {}
    try:
        exact, exact_inputs = compare_exact_and_blocked(
            setup.reference, setup.config, setup.scenarios, logs.mpc, setup.gains.P, reporter
        )
    except FloatingPointError as error:
        logs.failures["exact MPC comparison"] = str(error)
        exact = {"rows": [], "exact": {}, "verdict": {"text": f"failed: {error}"}}
    exact["wall_time_s"] = time.perf_counter() - start
    if exact["rows"]:
        files.append(write_text_atomic(task_dir / "exact_vs_blocked.md", _exact_markdown(exact)))
        path = task_dir / "exact_vs_blocked_input.png"
        files.append(_plot_exact_inputs(exact_inputs, setup.reference.dt, setup.u_bounds, path))
    files.append(write_json_atomic(task_dir / "exact_vs_blocked.json", exact))
    return exact, exact_inputs, files
