"""Time the MPC tracking of the full 26 s task in the report's setting (issue 5).

Setting: 1 kHz control, 400-step horizon (16 geometric move blocks), Q = diag(16, 16,
6, 6), R = 1e-4, terminal weight the TVLQR cost-to-go; the Task 2 trajectory as
reference (computed or reused under the given output folder), or the exact
equilibrium transition of `flexarm_drake.control.tracking_problem` when that fails. Runs: the
bigger
initial disturbance (0.4) without and with the Task 4 bounds [-30, 60] N m.

Targets: the 26 s run (26,000 solves) in at most 26 s wall; per-solve median <= 0.5 ms,
p99 <= 2 ms. Printed: the one-off precomputation (condensing), the simulation wall
time, the per-solve wall time (coefficient update + OsqpSolver.Solve) median / p99 /
max, OSQP's own run time and its iterations. Medians over ``--repeats`` runs.

Run: .venv/bin/python benchmarks/bench_mpc.py [--repeats 3] [--out outputs]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from flexarm_drake.diagrams import mpc_tracking
from mpc_setting import HORIZON, LEVEL, U_BOUNDS, load_reference

from flexarm_drake.control.mpc_qp import condense_tracking_qp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("outputs"))
    args = parser.parse_args()

    reference, name = load_reference(args.out)
    print(f"reference: {name}, {reference.num_steps} samples, dt {reference.dt:g} s")
    # Compile (or load from numba's cache) the kernels outside the timings.
    condense_tracking_qp(reference, horizon=5)
    condense_times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        condensed = condense_tracking_qp(reference, horizon=HORIZON)
        condense_times.append(time.perf_counter() - start)
    print(
        f"condensing ({HORIZON} steps, {condensed.num_blocks} blocks "
        f"{list(condensed.block_lengths)}): median {np.median(condense_times):.2f} s"
    )
    for label, bounds in (("unbounded", None), (f"bounds {list(U_BOUNDS)} N m", U_BOUNDS)):
        walls, medians, p99s, maxima, osqp, iterations, fallbacks = [], [], [], [], [], [], []
        for _ in range(args.repeats):
            log = mpc_tracking.run(
                reference, condensed=condensed, u_bounds=bounds, x0_perturbation_level=LEVEL
            )
            times = log.extras["solve_time_s"][log.extras["solved"]] * 1e3
            walls.append(log.wall_time_s)
            medians.append(np.median(times))
            p99s.append(np.percentile(times, 99))
            maxima.append(times.max())
            osqp.append(np.median(log.extras["osqp_run_time_s"][log.extras["solved"]]) * 1e3)
            iterations.append(log.extras["iterations"][log.extras["solved"]])
            fallbacks.append(log.extras["summary"]["fallback_count"])
        iters = np.concatenate(iterations)
        print(
            f"{label}, x0 perturbation {LEVEL:g}: {times.size} solves\n"
            f"  simulation wall  median {np.median(walls):6.2f} s  (target <= "
            f"{reference.duration:.0f} s; real time {reference.duration:.0f} s)\n"
            f"  per solve        median {np.median(medians):.3f} ms (target <= 0.5), "
            f"p99 {np.median(p99s):.3f} ms (target <= 2), max {np.median(maxima):.2f} ms\n"
            f"  OSQP run time    median {np.median(osqp):.3f} ms; iterations median "
            f"{np.median(iters):.0f}, p99 {np.percentile(iters, 99):.0f}, max {iters.max()}\n"
            f"  fallbacks        {fallbacks}"
        )


if __name__ == "__main__":
    main()
