"""Rerunning one built tracking diagram: memory per run and speed against a fresh build.

pydrake never frees a Python LeafSystem (drake#22515), so a diagram built per run
stays in memory; with every run-to-run change in the Context, one diagram serves
every run. Measured on the Task 2 trajectory (or the exact equilibrium transition
when it cannot be had), from the 0.4 initial perturbation with measurement noise:

- the resident memory after 1 and after ``--reruns`` (50) reruns of one TVLQR diagram,
  beside ``--fresh`` (10) runs that each build a new diagram;
- one 26 s TVLQR run and one 26 s MPC run (400 steps, bounds [-30, 60] N m) on a
  reused diagram beside the same run on a freshly built one (medians of ``--repeats``).

Targets: < 1 MB of resident memory per rerun; TVLQR <= 0.7 s and MPC
<= 4.2 s, neither slower on the reused diagram.

Run: .venv/bin/python benchmarks/bench_rerun.py [--reruns 50] [--fresh 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from mpc_setting import HORIZON, LEVEL, U_BOUNDS, load_reference  # this folder is on sys.path

from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state, simulate_tracking

NOISE = 0.002


def resident_mb() -> float:
    """This process's resident set size [MB] (Linux /proc)."""
    with open("/proc/self/statm") as statm:
        pages = int(statm.read().split()[1])
    return pages * 4096 / 1e6


def timed(run) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reruns", type=int, default=50)
    parser.add_argument("--fresh", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("outputs"))
    args = parser.parse_args()

    reference, name = load_reference(args.out)
    print(f"reference: {name}, {reference.num_steps} samples ({reference.duration:g} s)")
    gains = lqr_tracking.compute_gains(reference)
    x0 = perturbed_initial_state(reference, LEVEL)
    conditions = {"measurement_noise": NOISE}

    tracking = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    simulate_tracking(tracking, x0, **conditions)
    after_one = resident_mb()
    for seed in range(args.reruns - 1):
        simulate_tracking(tracking, x0, noise_seed=seed, **conditions)
    after_many = resident_mb()
    per_rerun = (after_many - after_one) / max(args.reruns - 1, 1)
    before_fresh = resident_mb()
    for seed in range(args.fresh):
        lqr_tracking.run(
            reference, gains=gains, x0_perturbation_level=LEVEL, measurement_noise=NOISE, seed=seed
        )
    per_fresh = (resident_mb() - before_fresh) / max(args.fresh, 1)
    print(
        f"TVLQR memory: {after_one:.0f} MB after 1 run, {after_many:.0f} MB after "
        f"{args.reruns} reruns of one diagram: {per_rerun:+.2f} MB a rerun (target < 1); "
        f"a freshly built diagram per run: {per_fresh:+.2f} MB a run"
    )

    reused = [timed(lambda: simulate_tracking(tracking, x0, **conditions))]
    fresh = []
    for _ in range(args.repeats):
        reused.append(timed(lambda: simulate_tracking(tracking, x0, **conditions)))
        fresh.append(
            timed(
                lambda: lqr_tracking.run(
                    reference, gains=gains, x0_perturbation_level=LEVEL, measurement_noise=NOISE
                )
            )
        )
    print(
        f"TVLQR {reference.duration:g} s run: reused diagram {np.median(reused):.2f} s, "
        f"fresh build {np.median(fresh):.2f} s (target <= 0.7 s)"
    )

    condensed = condense_tracking_qp(reference, horizon=HORIZON)
    mpc = mpc_tracking.build_mpc_tracking_diagram(
        reference, precomputed=condensed, u_bounds=U_BOUNDS, sensor_noise=False
    )
    reused, fresh, fallbacks = [], [], []
    for _ in range(args.repeats):
        log = mpc_tracking.simulate_mpc_tracking(mpc, x0)
        reused.append(log.wall_time_s)
        fallbacks.append(log.extras["summary"]["fallback_count"])
        start = time.perf_counter()
        mpc_tracking.run(
            reference, precomputed=condensed, u_bounds=U_BOUNDS, x0_perturbation_level=LEVEL
        )
        fresh.append(time.perf_counter() - start)
    print(
        f"MPC {reference.duration:g} s run ({HORIZON} steps, bounds {list(U_BOUNDS)} N m): "
        f"reused diagram {np.median(reused):.2f} s, fresh build {np.median(fresh):.2f} s "
        f"(target <= 4.2 s); fallbacks {fallbacks}"
    )


if __name__ == "__main__":
    main()
