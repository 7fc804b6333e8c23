"""Figures of an optimal trajectory solve (the report's Figures 2.1-2.10, 3.1-3.9):
Armijo line searches, states and input, intermediate iterates, cost and ||grad J||;
`write_figures` draws them all from a `StoredTrajectory`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flexarm_drake.io import StrPath, save_figure_atomic
from flexarm_drake.study.plotting import STATE_LABELS, new_figure
from flexarm_drake.study.trajectories import StoredTrajectory


def plot_line_search(stored: StoredTrajectory, row: int, path: StrPath) -> Path:
    """Plot the Armijo search ``row`` (its trials, J(gamma) - J(0) along the closed-loop
    update, the first-order and the Armijo lines) against gamma; save it to ``path``."""
    h = stored.history
    iteration = int(h["armijo_iteration"][row])
    base, slope, c = (float(h[key][row]) for key in ("armijo_cost", "armijo_slope", "armijo_c"))
    steps, changes = h["armijo_step_sizes"][row], h["armijo_changes"][row]
    tried = np.isfinite(steps)
    steps, changes = steps[tried], changes[tried]
    curve_steps, curve_costs = h["armijo_curve_step_sizes"][row], h["armijo_curve_costs"][row]
    shown = np.isfinite(curve_steps) & np.isfinite(curve_costs)
    top = max(1.0, float(np.max(steps)) if steps.size else 1.0)
    grid = np.linspace(0.0, top, 50)

    figure = new_figure(7.5, 4.5)
    axis = figure.subplots()
    curve_label = r"$J(\gamma) - J(0)$ along the closed-loop update"
    if np.any(shown):
        axis.plot(curve_steps[shown], curve_costs[shown] - base, color="C0", label=curve_label)
    axis.plot(grid, slope * grid, "--", color="C1", label=r"first order: $\gamma\,\nabla J^T d$")
    axis.plot(grid, c * slope * grid, ":", color="C2", label=f"Armijo line: c = {c:g}")
    if steps.size:
        accepted = bool(h["armijo_accepted"][row])
        rejected = slice(None, -1) if accepted else slice(None)
        axis.plot(steps[rejected], changes[rejected], "x", color="C3", label="rejected trials")
        if accepted:
            label = f"accepted step {steps[-1]:.3g} ({h['armijo_rule'][row]})"
            axis.plot(steps[-1:], changes[-1:], "o", color="C2", markersize=8, label=label)
    axis.axhline(0.0, color="gray", lw=0.6)
    axis.set(xlabel=r"step size $\gamma$ [-]", ylabel=r"cost change $J(\gamma) - J(0)$ [-]")
    axis.set_title(f"Armijo line search, iteration k = {iteration} (J(0) = {base:.6g})")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="best", fontsize=8)
    return save_figure_atomic(figure, path)


def _plot_against_desired(stored, directory, prefix, titles, desired, series, legend, u_height):
    """``<prefix>states.png`` and ``<prefix>input.png`` (``u_height`` inches tall): the
    states and input of ``series``, (x, u, (style, state label, input label)) per line,
    against the desired ones (``desired`` such a triple)."""
    # Every sample of a line of a few thousand points: it looks the same, drawn faster.
    every = slice(None, None, max(1, stored.t.size // 4000))
    t = stored.t[every]
    lines = [(stored.x_des, stored.u_des, desired)] + series
    figure = new_figure(9, 9)
    axes = figure.subplots(4, 1, sharex=True)
    for row, (axis, (symbol, unit)) in enumerate(zip(axes, STATE_LABELS)):
        for x, _, (style, label, _) in lines:
            axis.plot(t, np.degrees(x[row, every]), **style, label=label)
        axis.set_ylabel(f"{symbol} [{unit}]")
        axis.grid(True, alpha=0.3)
    axes[0].legend(**legend)
    axes[0].set_title(titles[0])
    axes[-1].set_xlabel("time [s]")
    paths = [save_figure_atomic(figure, directory / f"{prefix}states.png")]

    figure = new_figure(9, u_height)
    axis = figure.subplots()
    for _, u, (style, _, label) in lines:
        axis.plot(t, u[0, every], **style, label=label)
    axis.set(xlabel="time [s]", ylabel="torque u [N·m]", title=titles[1])
    axis.grid(True, alpha=0.3)
    axis.legend(**legend)
    paths.append(save_figure_atomic(figure, directory / f"{prefix}input.png"))
    return paths


def plot_states_and_input(stored: StoredTrajectory, directory: Path) -> list[Path]:
    """Desired and optimal states (one panel each) and input."""
    titles = ("Desired and optimal state trajectories", "Desired and optimal input")
    desired = (dict(ls="--", color="C1"), "desired", "desired (equilibrium torque)")
    optimal = [(stored.x, stored.u, (dict(color="C0"), "optimal", "optimal"))]
    return _plot_against_desired(
        stored, directory, "", titles, desired, optimal, dict(loc="best"), 3.8
    )


def plot_intermediate(stored: StoredTrajectory, directory: Path) -> list[Path]:
    """Every iterate of the states and of the input, coloured by iteration."""
    from matplotlib import colormaps

    index = stored.history["iterate_index"]
    colours = colormaps["viridis"](np.linspace(0.0, 0.9, max(len(index), 1)))
    series = [
        (x, u, (dict(color=colour, lw=0.9), f"iteration {k}", f"iteration {k}"))
        for k, x, u, colour in zip(
            index, stored.history["iterate_x"], stored.history["iterate_u"], colours
        )
    ]
    titles = [f"Intermediate iterates of the {part}" for part in ("state trajectory", "input")]
    desired = (dict(ls="--", color="C3", lw=1.2), "desired", "desired")
    legend = dict(loc="upper right", fontsize=7, ncol=2)
    return _plot_against_desired(
        stored, directory, "intermediate_", titles, desired, series, legend, 4
    )


def plot_convergence(stored: StoredTrajectory, directory: Path) -> list[Path]:
    """Cost, ||grad J|| and ||delta u|| per iteration, log scales."""
    k = np.arange(len(stored.costs))
    figure = new_figure(7, 4)
    axis = figure.subplots()
    axis.semilogy(k, stored.costs, "o-", label=r"$J(u^k)$")
    excess = stored.costs - stored.costs[-1]
    positive = excess > 0
    if np.any(positive):
        axis.semilogy(k[positive], excess[positive], "s--", label=r"$J(u^k) - J(u^{final})$")
    axis.set(xlabel="iteration k", ylabel="cost [-]", title="Cost per iteration")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="best")
    paths = [save_figure_atomic(figure, directory / "cost.png")]

    figure = new_figure(7, 4)
    axis = figure.subplots()
    axis.semilogy(k, stored.grad_norms, "o-", label=r"$\|\nabla J(u^k)\|_2$")
    axis.semilogy(k, stored.descent_norms, "s--", label=r"$\|\Delta u^k\|_2$ (descent direction)")
    tolerance = stored.settings.get("tolerance")
    if tolerance:
        axis.axhline(tolerance, color="gray", ls="--", label=f"tolerance {tolerance:g}")
    axis.set(xlabel="iteration k", ylabel=r"$\|\nabla J\|$ [-], $\|\Delta u\|$ [N m]")
    axis.set_title("Gradient and descent-direction norms per iteration")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="best")
    paths.append(save_figure_atomic(figure, directory / "grad_norm.png"))
    return paths


def write_figures(
    stored: StoredTrajectory, directory: StrPath, armijo_iterations: Sequence[int] = (0, 1, 2)
) -> list[Path]:
    """Write every figure of a solve under ``directory``; return the paths.

    ``armijo_iterations`` lists the iterations whose line search is plotted (as
    ``armijo_iteration_<k>.png``); those beyond the last search are replaced by the
    last ones, so the figures exist whatever the iteration count.
    """
    directory = Path(directory)
    available = [int(k) for k in stored.history["armijo_iteration"]]
    wanted = [int(k) for k in armijo_iterations if int(k) in available]
    missing = min(len(armijo_iterations), len(available)) - len(wanted)
    wanted += [k for k in reversed(available) if k not in wanted][: max(missing, 0)]
    paths = [
        plot_line_search(stored, available.index(k), directory / f"armijo_iteration_{k}.png")
        for k in sorted(wanted)
    ]
    for plot in (plot_states_and_input, plot_intermediate, plot_convergence):
        paths += plot(stored, directory)
    return paths
