"""Task 4's price of move blocking: the exact, unblocked MPC beside the blocked one.

On the saturated transients of Task 4 (the first ``exact_comparison_window_s`` seconds
of the saturated initial-perturbation scenarios, with Task 4's input bounds), the
exact MPC (`flexarm_drake.systems.mpc_exact`: the sparse N-step QP with the input bounds at
every step, Clarabel) runs in closed loop beside the blocked MPC of Task 4 and, when
``exact_comparison_move_blocks`` asks for them, beside blocked MPCs with other numbers
of geometric move blocks. All of them plan along the whole reference; only the window
is simulated (`flexarm_drake.diagrams.mpc_tracking.simulate_mpc_window`).

What is compared, per scenario and blocking:

- the applied inputs: max_k |u_blocked[k] - u_exact[k]| over the window (two closed
  loops, so the states differ too);
- the tracking cost, `quadratic_tracking_cost` with the MPC's weights (the
  ``tracking_cost`` column of the Task 4 table, over the window) plus the TVLQR
  cost-to-go dx_K' P_K dx_K of the state the window ends in, so that a law cannot look
  cheaper by leaving its error for after the window; and its difference relative to
  the exact MPC's, in percent.

Measured (Task 2 reference, N = 400, bounds [-30, 60] N m, 2 s window): the 16-block
default changes the tracking cost by -3e-4 % (0.2) and +4e-4 % (0.4), the applied
torques by at most 0.10 and 0.13 N m, at the end of the saturated stretch; 24 blocks
change it by 1e-4 %, 8 blocks by 0.003 %, 4 blocks by 0.012 % (up to 3.5 N m), all
within 1 %; 2 blocks by -0.9 % and -1.5 % (up to 15 N m): a lower cost than the exact
MPC's (a receding-horizon law is not optimal in closed loop), the second outside the
tolerance. So blocking costs nothing measurable here and the
default need not change. ``exact_comparison_move_blocks`` is empty by default: each
blocking compared costs a condensing over the whole reference (~1.5 s) besides its run.

Why closed loop over the window is affordable: the exact controller first certifies
the unconstrained optimum (a Riccati sweep, ~0.1 ms) and calls Clarabel (~12-25 ms)
only while a bound would be active within the horizon, which in these transients is
the first 0.1-0.2 s. The added cost is therefore the Clarabel solves of the saturated
stretch (a few hundred) plus a cheap rest, a few seconds for two scenarios; a longer
window costs little more.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.diagrams import mpc_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state
from flexarm_drake.systems.mpc_exact import STATUS_UNCONSTRAINED, ExactTrackingQp

EXACT = "exact MPC"


def quadratic_tracking_cost(x, u, x_ref, u_ref, Q, R, P_end=None) -> float:
    """sum_k (dx_k' Q dx_k + du_k' R du_k) over the samples of x (4, K), u (1, K).

    dx = x - x_ref, du = u - u_ref. With ``P_end`` (4, 4) and one more state sample in
    x and x_ref (4, K + 1), the cost-to-go dx_K' P_end dx_K of the last state is added.

    Raises
    ------
    ValueError
        If the shapes disagree.
    """
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    x_ref, u_ref = np.asarray(x_ref, dtype=float), np.asarray(u_ref, dtype=float)
    steps = u.shape[-1]
    expected = steps + (0 if P_end is None else 1)
    if (
        u.shape != (1, steps)
        or u_ref.shape != u.shape
        or x.shape != (4, expected)
        or x_ref.shape != x.shape
    ):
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
    """The compared stretch: samples k = 0 .. K - 1 of ``reference``, costed with the
    MPC's ``weights`` (Q, R) and the TVLQR cost-to-go ``P_end`` of the state x[K]."""

    reference: object
    samples: int
    weights: tuple
    P_end: np.ndarray

    @property
    def duration(self) -> float:
        return self.samples * self.reference.dt

    def cost(self, x, u) -> float:
        """The tracking cost of a run over the window, its last state's cost-to-go added."""
        K = self.samples
        return quadratic_tracking_cost(
            x[:, : K + 1],
            u[:, :K],
            self.reference.x_ref[:, : K + 1],
            self.reference.u_ref[:, :K],
            *self.weights,
            self.P_end,
        )

    def row(self, scenario, controller, blocks, x, u, exact) -> dict:
        """One row of the comparison table (``exact`` None: the exact MPC's own row)."""
        cost = self.cost(x, u)
        row = {
            "scenario": scenario,
            "controller": controller,
            "move_blocks": blocks,
            "window_s": self.duration,
            "tracking_cost": cost,
        }
        if exact is None:
            row |= {"cost_increase_percent": 0.0, "max_abs_du_nm": 0.0, "rms_du_nm": 0.0}
            return row
        du = u[0, : self.samples] - exact["u"][0, : self.samples]
        worst = int(np.argmax(np.abs(du)))
        row |= {
            "cost_increase_percent": 100.0 * (cost - exact["cost"]) / exact["cost"],
            "max_abs_du_nm": float(abs(du[worst])),
            "time_of_max_du_s": worst * self.reference.dt,
            "rms_du_nm": float(np.sqrt(np.mean(du**2))),
        }
        return row


def _solve_statistics(records, dt: float) -> dict:
    """Counts and times of the exact controller's Clarabel solves in a window."""
    qp = records.solved & (records.status != STATUS_UNCONSTRAINED)
    times = records.solve_time_s[qp]
    stats = {
        "qp_solves": int(np.count_nonzero(qp)),
        "unconstrained_certified": int(
            np.count_nonzero(records.solved & (records.status == STATUS_UNCONSTRAINED))
        ),
        "fallback_count": records.fallback_count,
        "last_qp_solve_s": None,
    }
    if times.size:
        stats |= {
            "solve_time_median_ms": float(np.median(times) * 1e3),
            "solve_time_p99_ms": float(np.percentile(times, 99) * 1e3),
            "iterations_median": float(np.median(records.iterations[qp])),
            "iterations_max": int(np.max(records.iterations[qp])),
            "last_qp_solve_s": float(np.nonzero(qp)[0].max() * dt),
        }
    return stats


def compare_exact_and_blocked(
    reference, config, weights, scenarios: dict, mpc_logs: dict, P, horizon: int, reporter
) -> dict:
    """Run the comparison (see the module docstring).

    Parameters
    ----------
    reference : TrackingReference
        Task 4's reference (the quick one in a quick run).
    config : flexarm_drake.study.settings.Task4Settings
        Task 4's settings (terminal, bounds, seed, gain, move blocks, the
        ``exact_comparison_*`` and ``blocking_cost_tolerance_percent`` entries).
    weights : (numpy.ndarray, numpy.ndarray)
        The MPC's Q (4, 4) and R (1, 1).
    scenarios, mpc_logs : dict
        Task 4's scenarios and the blocked MPC's logs, by scenario name.
    P : numpy.ndarray, shape (TT, 4, 4)
        The TVLQR cost-to-go of the MPC's weights (the tail of the cost).
    horizon : int
        The MPC's horizon N.
    reporter : Progress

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
    samples = min(round(config.exact_comparison_window_s / reference.dt), reference.num_steps - 1)
    window = _Window(reference, samples, weights, P[samples])
    result = {
        "window_s": window.duration,
        "horizon_steps": horizon,
        "tolerance_percent": config.blocking_cost_tolerance_percent,
        "scenarios": names,
        "rows": [],
        "exact": {},
    }
    if not names or samples < 1:
        result["verdict"] = {"text": "no saturated perturbation scenario to compare"}
        return result, {}
    Q, R = weights
    qp = ExactTrackingQp(reference, horizon=horizon, Q=Q, R=R, terminal=config.terminal)
    result["exact_memory_bytes"] = qp.memory_bytes()
    exact_diagram = mpc_tracking.build_mpc_tracking_diagram(reference, exact=True, precomputed=qp)
    # The task's own blocking first (its logs are Task 4's), then the others asked for.
    blockings = list(dict.fromkeys([config.move_blocks, *config.exact_comparison_move_blocks]))
    diagrams = {
        blocks: _blocked_diagram(reference, config, weights, horizon, blocks)
        for blocks in blockings[1:]
    }
    inputs = {}
    for name in names:
        x0 = perturbed_initial_state(
            reference, scenarios[name].x0_perturbation_level, seed=config.seed, gain=config.x0_perturbation_gain
        )
        bar = reporter.bar(f"exact MPC {name}", total=window.duration, unit="s")
        with bar:
            run = mpc_tracking.simulate_mpc_window(
                exact_diagram, x0, samples + 1, u_bounds=config.u_bounds_nm
            )
            bar.update(window.duration)
        exact = {"u": run.u, "cost": window.cost(run.x, run.u)}
        low, high = config.u_bounds_nm
        result["exact"][name] = _solve_statistics(run.records, reference.dt) | {
            "simulation_wall_time_s": run.wall_time_s,
            "bounds_held": bool(np.all(run.u >= low) and np.all(run.u <= high)),
        }
        result["rows"].append(window.row(name, EXACT, "none", run.x, run.u, None))
        inputs[name] = {EXACT: run.u[0, :samples]}
        for blocks in blockings:
            if blocks in diagrams:
                blocked = mpc_tracking.simulate_mpc_window(
                    diagrams[blocks], x0, samples + 1, u_bounds=config.u_bounds_nm
                )
                x, u = blocked.x, blocked.u
            else:
                x, u = mpc_logs[name].x, mpc_logs[name].u
            own = " (Task 4)" if blocks == config.move_blocks else ""
            controller = f"MPC {blocks} blocks{own}"
            result["rows"].append(window.row(name, controller, blocks, x, u, exact))
            inputs[name][controller] = u[0, :samples]
    result["verdict"] = _verdict(
        result["rows"], config.move_blocks, config.blocking_cost_tolerance_percent
    )
    return result, inputs


def _blocked_diagram(reference, config, weights, horizon: int, blocks: int):
    """The MPC tracking diagram of another number of geometric move blocks."""
    Q, R = weights
    condensed = condense_tracking_qp(
        reference, horizon=horizon, Q=Q, R=R, terminal=config.terminal, move_blocks=blocks
    )
    return mpc_tracking.build_mpc_tracking_diagram(reference, precomputed=condensed)


def _verdict(rows: list[dict], task_blocks: int, tolerance: float) -> dict:
    """Whether the task's blocking is within ``tolerance`` percent of the exact cost in
    every scenario, and the coarsest compared blocking that is."""
    worst = {}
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
