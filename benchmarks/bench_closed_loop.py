"""Time one 26 s closed loop, TVLQR and MPC, beside a baseline commit's code (issue 13).

Targets (issue 13, 2-core machine): one 26 s TVLQR closed loop <= 0.2 s; one 26 s MPC
run (400-step horizon, bounds [-30, 60] N m, 0.4 initial disturbance) <= 2.6 s with a
median solve <= 0.07 ms and no fallback.

The same measurement runs in a child process on this tree and on a git worktree of
the baseline (default aa62cbd, main before issue 13), the two alternating, so both
see the same machine. Reference: the Task 2 trajectory (26 s at 1 kHz, computed once
per tree into a scratch folder; its torque stays within the bounds). Each child
builds a diagram once and simulates it ``--repeats`` times after one warm-up run;
printed are the medians of the whole `simulate_tracking` call (run conditions,
Initialize, AdvanceTo, reading the log).

Run: .venv/bin/python benchmarks/bench_closed_loop.py [--baseline REV] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import code_tree  # this folder is on sys.path

TVLQR_TARGET_S = 0.2
MPC_TARGET_S = 2.6
SOLVE_TARGET_MS = 0.07

# Runs in the child, on either tree: only API that both have.
CHILD = r"""
import json, sys, time
import numpy as np
import flexarm_drake
try:  # the layered package
    from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
    from flexarm_drake.diagrams.tracking import perturbed_initial_state, simulate_tracking
    from flexarm_drake.control.mpc_qp import condense_tracking_qp
    from flexarm_drake.model.params import ArmParameters
    from flexarm_drake.control.tracking_problem import as_tracking_reference
    from flexarm_drake.study.trajectories import load_or_compute
except ImportError:  # a baseline from before it (a flat package beside diagrams/)
    from diagrams import lqr_tracking, mpc_tracking
    from diagrams.tracking import perturbed_initial_state, simulate_tracking
    from flexarm_drake.mpc import condense_tracking_qp
    from flexarm_drake.params import ArmParameters
    from flexarm_drake.tracking import as_tracking_reference
    from flexarm_drake.trajectories import load_or_compute

repeats, scratch = int(sys.argv[1]), sys.argv[2]
reference = as_tracking_reference(load_or_compute("task2", scratch, params=ArmParameters()))
x0 = perturbed_initial_state(reference, 0.4)
results = {"package": flexarm_drake.__file__, "diagrams": lqr_tracking.__file__}

def timed(run):
    run()  # warm-up: numba caches, first allocations
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        log = run()
        walls.append(time.perf_counter() - start)
    return float(np.median(walls)), log

gains = lqr_tracking.compute_gains(reference)
tvlqr = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
wall, log = timed(lambda: simulate_tracking(tvlqr, x0, measurement_noise=0.002))
results["tvlqr_s"] = wall
results["tvlqr_final_error"] = float(log.metrics.final_error_norm)
# The same run without sensor noise, on the diagram the tree gives such a run.
try:
    quiet = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains, sensor_noise=False)
except TypeError:  # a tree without the perfect sensor: its noise blocks run at sigma 0
    quiet = tvlqr
wall, log = timed(lambda: simulate_tracking(quiet, x0))
results["tvlqr_quiet_s"] = wall

condensed = condense_tracking_qp(reference, horizon=400)
mpc = mpc_tracking.build_mpc_tracking_diagram(
    reference, condensed=condensed, u_bounds=(-30.0, 60.0)
)
wall, log = timed(lambda: mpc_tracking.simulate_mpc_tracking(mpc, x0))
solved = log.extras["solved"]
results["mpc_s"] = wall
results["mpc_solve_ms"] = float(np.median(log.extras["solve_time_s"][solved]) * 1e3)
# The baseline calls OSQP at every sample; this tree only where a bound binds.
osqp = solved & (log.extras["iterations"] > 0)
results["mpc_osqp_solves"] = int(np.count_nonzero(osqp))
results["mpc_osqp_solve_ms"] = float(np.median(log.extras["solve_time_s"][osqp]) * 1e3)
results["mpc_fallbacks"] = int(log.extras["summary"]["fallback_count"])
results["mpc_final_error"] = float(log.metrics.final_error_norm)
print(json.dumps(results))
"""


def measure(tree: Path, repeats: int, scratch: Path) -> dict:
    """Run the measurement on ``tree`` in a child process; return its figures."""
    environment = code_tree.environment(tree, scratch / "python")
    scratch.mkdir(parents=True, exist_ok=True)
    completed = subprocess.run(
        [sys.executable, "-c", CHILD, str(repeats), str(scratch)],
        cwd=tree,
        env=environment,
        capture_output=True,
        text=True,
        check=False,
    )
    if completed.returncode != 0:
        raise RuntimeError(f"the measurement failed on {tree}:\n{completed.stderr[-2000:]}")
    results = json.loads(completed.stdout.strip().splitlines()[-1])
    for module in ("package", "diagrams"):
        if not Path(results[module]).is_relative_to(tree):
            raise RuntimeError(f"the child imported {results[module]}, not the code of {tree}")
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="aa62cbd", help="git revision to compare with")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the two trees")
    args = parser.parse_args()
    if args.repeats < 1 or args.rounds < 1:
        parser.error("--repeats and --rounds must be >= 1")

    runs = {"baseline": [], "this tree": []}
    with tempfile.TemporaryDirectory() as scratch, code_tree.worktree(args.baseline) as baseline:
        for _ in range(args.rounds):
            runs["baseline"].append(measure(baseline, args.repeats, Path(scratch) / "baseline"))
            runs["this tree"].append(
                measure(code_tree.REPOSITORY, args.repeats, Path(scratch) / "this-tree")
            )

    def best(name: str, key: str) -> float:
        return min(run[key] for run in runs[name])

    print(f"26 s closed loops, {args.rounds} rounds x {args.repeats} runs (medians, best round)")
    print(f"{'':34s}{'baseline ' + args.baseline:>20s}{'this tree':>14s}{'target':>10s}")
    rows = (
        ("TVLQR run, 0.4 + noise [s]", "tvlqr_s", f"<= {TVLQR_TARGET_S}"),
        ("TVLQR run, 0.4, no noise [s]", "tvlqr_quiet_s", f"<= {TVLQR_TARGET_S}"),
        ("MPC run, bounds, 0.4 [s]", "mpc_s", f"<= {MPC_TARGET_S}"),
        ("MPC median solve [ms]", "mpc_solve_ms", f"<= {SOLVE_TARGET_MS}"),
        ("MPC OSQP solves", "mpc_osqp_solves", ""),
        ("MPC median OSQP solve [ms]", "mpc_osqp_solve_ms", ""),
        ("MPC fallbacks", "mpc_fallbacks", "0"),
        ("TVLQR final error norm", "tvlqr_final_error", ""),
        ("MPC final error norm", "mpc_final_error", ""),
    )
    for label, key, target in rows:
        print(
            f"{label:34s}{best('baseline', key):20.4g}{best('this tree', key):14.4g}{target:>10s}"
        )


if __name__ == "__main__":
    main()
