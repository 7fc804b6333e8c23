"""Task 0: the model set up and running, shown by a free response in Drake.

From the equilibrium at theta1 = 30 deg, the second joint perturbed by +10 deg and the
equilibrium torque held, the discrete plant (the report's forward Euler model) and the
continuous one (Drake's integrator) run side by side. The summary gives the
equilibrium, the eigenvalues of the discrete linearization there and the largest gap
between the two responses (the discretization error).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flexarm_drake.diagrams.open_loop import simulate_open_loop
from flexarm_drake.io import save_figure_atomic, write_json_atomic
from flexarm_drake.model.equilibria import equilibrium, linearization_stability
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.plotting import new_figure
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.settings import Task0Settings
from flexarm_drake.study.tasks.common import TaskResult, study_task


@study_task("task0", Task0Settings)
def run(
    config: Task0Settings, task_dir: Path, params: ArmParameters, reporter: Progress
) -> TaskResult:
    """Simulate the perturbed equilibrium and write ``task0/free_response.png``."""
    theta1_deg, perturbation_deg = config.theta1_deg, config.theta2_perturbation_deg
    duration, dt, method = config.duration_s, config.dt_s, config.method
    x_eq, u_eq = equilibrium(math.radians(theta1_deg), params)
    x0 = x_eq + np.array([0.0, math.radians(perturbation_deg), 0.0, 0.0])
    discrete = simulate_open_loop(x0, u_eq, duration, params=params, time_step=dt, method=method)
    continuous = simulate_open_loop(
        x0, u_eq, duration, params=params, time_step=0.0, sample_period=dt
    )
    # The discrete plant simulated above: its own time step and integration method.
    stability = linearization_stability(x_eq, u_eq, params, dt=dt, method=method)

    figure = new_figure(9, 6)
    axes = figure.subplots(2, 1, sharex=True)
    for index, (axis, label) in enumerate(zip(axes, [r"$\theta_1$", r"$\theta_2$"])):
        axis.plot(discrete.t, np.degrees(discrete.x[index]), label=f"discrete ({method})")
        continuous_angle = np.degrees(continuous.x[index])
        axis.plot(continuous.t, continuous_angle, "--", label="continuous (Drake integrator)")
        axis.axhline(np.degrees(x_eq[index]), color="gray", lw=0.8, label="equilibrium")
        axis.set_ylabel(f"{label} [deg]")
        axis.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(
        f"Free response from the equilibrium at θ1 = {theta1_deg:g}° with θ2 perturbed by "
        f"{perturbation_deg:g}°, u = {u_eq[0]:.2f} N·m held"
    )
    figure_path = save_figure_atomic(figure, task_dir / "free_response.png")

    common = min(discrete.x.shape[1], continuous.x.shape[1])
    gap = float(np.max(np.abs(discrete.x[:, :common] - continuous.x[:, :common])))
    summary = {
        "params": params.as_dict(),
        "x_eq": x_eq.tolist(),
        "u_eq": u_eq.tolist(),
        "x0": x0.tolist(),
        "duration_s": duration,
        "eigenvalues_real": stability.eigenvalues.real.tolist(),
        "eigenvalues_imag": stability.eigenvalues.imag.tolist(),
        "spectral_radius": stability.spectral_radius,
        "linearization_stable": stability.stable,
        "linearization_dt_s": dt,
        "linearization_method": method,
        "max_discrete_continuous_gap": gap,
    }
    summary_path = write_json_atomic(task_dir / "summary.json", summary)
    finite = bool(np.all(np.isfinite(discrete.x)) and np.all(np.isfinite(continuous.x)))
    if not finite:
        status = "simulation produced non-finite states"
    elif not stability.stable:
        # The task shows a free response about the equilibrium; at this dt it diverges.
        status = (
            f"the discrete plant ({method}, dt {dt:g} s) is unstable at the equilibrium: "
            f"spectral radius {stability.spectral_radius:.7f} >= 1"
        )
    else:
        status = "simulated"
    metric = (
        f"spectral radius {stability.spectral_radius:.7f}, "
        f"Euler vs continuous gap {math.degrees(gap):.3f} deg"
    )
    files = (figure_path, summary_path)
    return TaskResult("task0", finite and stability.stable, status, metric, files)
