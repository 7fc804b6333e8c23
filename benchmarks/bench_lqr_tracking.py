"""Time the TVLQR tracking study on one Task 2 horizon (26 s, 26,000 steps at 1 kHz).

Target (issue 4): one 26 s closed-loop simulation in at most 1.0 s wall on the 2-core
machine (the report's numpy loop takes 1.6 s). Printed: the gains (Riccati recursion
along the reference, including the Jacobians and the DARE), the diagram build, and the
simulation alone (Simulator.AdvanceTo) for the undisturbed run, the 0.4 perturbation
with measurement noise, and the continuous-time plant; medians of a few runs.

Run: .venv/bin/python benchmarks/bench_lqr_tracking.py
"""

from __future__ import annotations

import time

import numpy as np
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.diagrams.tracking import simulate_tracking

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.systems.noise import initial_state_perturbation
from flexarm_drake.systems.plant import FlexibleArm

REPEATS = 5
TARGET_S = 1.0


def _median_ms(times) -> str:
    times = np.array(times) * 1e3
    return f"median {np.median(times):7.1f} ms, min {times.min():7.1f} ms"


def main() -> None:
    reference = equilibrium_transition_reference()  # 26 s, the Task 2 horizon
    print(f"TVLQR tracking, {reference.num_steps} steps of {reference.dt:g} s, {REPEATS} repeats")

    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        gains = lqr_tracking.compute_gains(reference)
        times.append(time.perf_counter() - start)
    print(f"  gains (Jacobians + DARE + Riccati): {_median_ms(times)}")

    cases = {
        "undisturbed": dict(level=0.0, noise=0.0, plant=None),
        "0.4 perturbation + noise": dict(level=0.4, noise=0.002, plant=None),
        "continuous plant": dict(level=0.0, noise=0.0, plant=0.0),
    }
    for name, case in cases.items():
        build_times, simulation_times, total_times = [], [], []
        for _ in range(REPEATS):
            start = time.perf_counter()
            plant = None
            if case["plant"] is not None:
                plant = FlexibleArm(reference.params, time_step=case["plant"])
            tracking = lqr_tracking.build_lqr_tracking_diagram(
                reference,
                gains=gains,
                plant=plant,
            )
            built = time.perf_counter()
            x0 = reference.x_ref[:, 0] + initial_state_perturbation(reference.x_ref, case["level"])
            log = simulate_tracking(tracking, x0, measurement_noise=case["noise"])
            total_times.append(time.perf_counter() - start)
            build_times.append(built - start)
            simulation_times.append(log.wall_time_s)
        target = f"  (target <= {TARGET_S:g} s)" if case["plant"] is None else ""
        print(f"  {name}:")
        print(f"    build      {_median_ms(build_times)}")
        print(f"    simulation {_median_ms(simulation_times)}{target}")
        print(f"    total      {_median_ms(total_times)}")
        per_step_us = np.median(simulation_times) / reference.num_steps * 1e6
        print(
            f"    {per_step_us:.1f} us per step, final error norm "
            f"{log.metrics.final_error_norm:.3g}"
        )


if __name__ == "__main__":
    main()
