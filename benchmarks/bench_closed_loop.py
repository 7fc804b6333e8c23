"""Time one 26 s closed loop, TVLQR and MPC, on this tree and on a baseline revision.

Targets (2-core machine): one 26 s TVLQR closed loop <= 0.2 s; one 26 s MPC run
(400-step horizon, bounds [-30, 60] N m, 0.4 initial perturbation) <= 2.6 s with a
median solve <= 0.07 ms and no fallback.

The measurement runs in a child process per tree (`code_tree`), the trees alternating
``--rounds`` times; without ``--baseline`` on this tree only. Reference: the Task 2
trajectory (26 s at 1 kHz, solved once per tree into a scratch folder). Each child
builds each diagram once and simulates it ``--repeats`` times after one warm-up run;
printed are the medians of the whole `simulate_tracking` call (run conditions,
Initialize, AdvanceTo, reading the log), the best round of each tree. The TVLQR runs
with the report's sensor noise 0.002 and with a perfect sensor, the MPC with a perfect
sensor (the diagram `mpc_tracking.run` builds for a run without sensor noise).

Run: .venv/bin/python benchmarks/bench_closed_loop.py [--baseline REV] [--repeats 3]
"""

from __future__ import annotations

import time

import code_tree  # this folder is on sys.path
import numpy as np

TVLQR_TARGET_S = 0.2
MPC_TARGET_S = 2.6
SOLVE_TARGET_MS = 0.07
HORIZON = 400
U_BOUNDS = (-30.0, 60.0)
LEVEL = 0.4
NOISE = 0.002


def _child(scratch, repeats: int) -> None:
    import tree_api

    from flexarm_drake.control.mpc_qp import condense_tracking_qp
    from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
    from flexarm_drake.diagrams.tracking import perturbed_initial_state, simulate_tracking

    reference = tree_api.task2_reference(scratch)
    x0 = perturbed_initial_state(reference, LEVEL)

    def timed(run):
        run()  # warm-up: numba caches, first allocations
        walls = []
        for _ in range(repeats):
            start = time.perf_counter()
            log = run()
            walls.append(time.perf_counter() - start)
        return float(np.median(walls)), log

    results = {}
    gains = lqr_tracking.compute_gains(reference)
    noisy = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    results["tvlqr_s"], log = timed(lambda: simulate_tracking(noisy, x0, measurement_noise=NOISE))
    results["tvlqr_final_error"] = float(log.metrics.final_error_norm)
    quiet = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains, sensor_noise=False)
    results["tvlqr_quiet_s"], _ = timed(lambda: simulate_tracking(quiet, x0))

    condensed = condense_tracking_qp(reference, horizon=HORIZON)
    mpc = tree_api.build_mpc(reference, condensed, u_bounds=U_BOUNDS, sensor_noise=False)
    results["mpc_s"], log = timed(lambda: mpc_tracking.simulate_mpc_tracking(mpc, x0))
    extras = log.extras
    qp = tree_api.qp_solves(extras)
    results["mpc_solve_ms"] = float(np.median(extras["solve_time_s"][extras["solved"]]) * 1e3)
    results["mpc_qp_solves"] = int(np.count_nonzero(qp))
    results["mpc_qp_solve_ms"] = float(np.median(extras["solve_time_s"][qp]) * 1e3)
    results["mpc_fallbacks"] = int(extras["summary"]["fallback_count"])
    results["mpc_final_error"] = float(log.metrics.final_error_norm)
    code_tree.report(results)


def main() -> None:
    compared = code_tree.compare(__doc__, __file__, _child, repeats=3, rounds=2)
    if compared is None:
        return
    args, runs = compared
    code_tree.print_table(
        f"26 s closed loops, {args.rounds} rounds x {args.repeats} runs (medians, best round)",
        runs,
        (
            ("TVLQR run, 0.4 + sensor noise [s]", "tvlqr_s", f"<= {TVLQR_TARGET_S}"),
            ("TVLQR run, 0.4, perfect sensor [s]", "tvlqr_quiet_s", f"<= {TVLQR_TARGET_S}"),
            ("MPC run, bounds, 0.4 [s]", "mpc_s", f"<= {MPC_TARGET_S}"),
            ("MPC median solve [ms]", "mpc_solve_ms", f"<= {SOLVE_TARGET_MS}"),
            ("MPC QP solves", "mpc_qp_solves", ""),
            ("MPC median QP solve [ms]", "mpc_qp_solve_ms", ""),
            ("MPC fallbacks", "mpc_fallbacks", "0"),
            ("TVLQR final error norm", "tvlqr_final_error", ""),
            ("MPC final error norm", "mpc_final_error", ""),
        ),
    )


if __name__ == "__main__":
    main()
