"""Time the TVLQR tracking study on one Task 2 horizon (26 s, 26,000 steps at 1 kHz),
on this tree and on a baseline revision.

Target (2-core machine): one 26 s closed-loop simulation in at most 1.0 s wall (the
report's numpy loop takes 1.6 s). Printed: the gains (Riccati recursion along the
equilibrium transition of the Task 2 horizon, Jacobians and DARE included), then for the
undisturbed run, the 0.4 perturbation with sensor noise and the continuous-time plant:
the diagram build, the simulation alone (the log's wall time: Initialize and AdvanceTo)
and both with the initial state. After one warm-up, medians of ``--repeats`` runs in a
child process per tree (`code_tree`), the best of ``--rounds`` alternations; without
``--baseline`` on this tree only.

Run: .venv/bin/python benchmarks/bench_lqr_tracking.py [--baseline REV] [--repeats 5]
"""

from __future__ import annotations

import time

import code_tree  # this folder is on sys.path
import numpy as np

TARGET_S = 1.0
CASES = {  # name: (initial perturbation level, sensor noise, plant time step or None)
    "undisturbed": (0.0, 0.0, None),
    "0.4 + noise": (0.4, 0.002, None),
    "continuous plant": (0.0, 0.0, 0.0),
}


def _child(scratch, repeats: int) -> None:
    from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
    from flexarm_drake.diagrams import lqr_tracking
    from flexarm_drake.diagrams.tracking import perturbed_initial_state, simulate_tracking
    from flexarm_drake.systems.plant import FlexibleArm

    reference = equilibrium_transition_reference()
    results = {}
    lqr_tracking.compute_gains(reference)  # warm-up: numba's compile or cache load
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        gains = lqr_tracking.compute_gains(reference)
        times.append(time.perf_counter() - start)
    results["gains"] = float(np.median(times))
    for name, (level, noise, time_step) in CASES.items():
        build, simulation, total = [], [], []
        for _ in range(repeats):
            start = time.perf_counter()
            plant = (
                None if time_step is None else FlexibleArm(reference.params, time_step=time_step)
            )
            tracking = lqr_tracking.build_lqr_tracking_diagram(
                reference, gains=gains, plant=plant, sensor_noise=noise > 0.0
            )
            built = time.perf_counter()
            x0 = perturbed_initial_state(reference, level)
            log = simulate_tracking(tracking, x0, measurement_noise=noise)
            total.append(time.perf_counter() - start)
            build.append(built - start)
            simulation.append(log.wall_time_s)
        results[f"{name} build"] = float(np.median(build))
        results[f"{name} simulation"] = float(np.median(simulation))
        results[f"{name} total"] = float(np.median(total))
        results[f"{name} final error"] = float(log.metrics.final_error_norm)
    code_tree.report(results)


def main() -> None:
    compared = code_tree.compare(__doc__, __file__, _child, repeats=5, rounds=1)
    if compared is None:
        return
    args, runs = compared
    rows = [("gains (Jacobians + DARE + Riccati) [s]", "gains", "")]
    for name, (_, _, time_step) in CASES.items():
        target = f"<= {TARGET_S:g}" if time_step is None else ""
        rows += [
            (f"{name}: build [s]", f"{name} build", ""),
            (f"{name}: simulation [s]", f"{name} simulation", target),
            (f"{name}: total [s]", f"{name} total", ""),
            (f"{name}: final error norm", f"{name} final error", ""),
        ]
    code_tree.print_table(
        f"TVLQR tracking, 26 s at 1 kHz, medians of {args.repeats} runs (best round)", runs, rows
    )


if __name__ == "__main__":
    main()
