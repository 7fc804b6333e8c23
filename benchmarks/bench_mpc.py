"""Time the MPC tracking of the full 26 s task in Task 4's setting, on this tree and on a
baseline revision.

Setting: 1 kHz control, 400-step horizon (16 geometric move blocks), the report's MPC
weights, terminal weight the TVLQR cost-to-go; the Task 2 trajectory as reference
(solved once per tree into a scratch folder); from the 0.4 initial perturbation,
without and with the bounds [-30, 60] N m.

Targets (2-core machine): the 26 s run (26,000 solves) in at most 26 s wall; per-solve
median <= 0.5 ms, p99 <= 2 ms. Printed: the one-off precomputation (condensing), the
simulation wall time, the per-solve wall time (every sample: the coefficient update, the
unconstrained optimum and, where a bound binds, the QP), and over the samples that
called the QP solver: their number, the solver's own run time and its iterations. After
one warm-up run, medians of ``--repeats`` runs in a child process per tree
(`code_tree`), the best of ``--rounds`` alternations; without ``--baseline`` on this
tree only.

Run: .venv/bin/python benchmarks/bench_mpc.py [--baseline REV] [--repeats 3]
"""

from __future__ import annotations

import time

import code_tree  # this folder is on sys.path
import numpy as np

HORIZON = 400
U_BOUNDS = (-30.0, 60.0)
LEVEL = 0.4
CASES = {"unbounded": None, "bounds [-30, 60]": U_BOUNDS}


def _child(scratch, repeats: int) -> None:
    import tree_api

    from flexarm_drake.control.mpc_qp import condense_tracking_qp

    reference = tree_api.task2_reference(scratch)
    condense_tracking_qp(reference, horizon=5)  # numba's compile or cache load
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        condensed = condense_tracking_qp(reference, horizon=HORIZON)
        times.append(time.perf_counter() - start)
    results = {"condensing": float(np.median(times))}

    def median(values):
        return float(np.median(values)) if len(values) else float("nan")

    tree_api.run_mpc(reference, condensed, LEVEL, u_bounds=U_BOUNDS)  # warm-up
    for name, bounds in CASES.items():
        samples = {key: [] for key in ("wall", "median", "p99", "max", "qp", "run", "fallbacks")}
        iterations = []
        for _ in range(repeats):
            log = tree_api.run_mpc(reference, condensed, LEVEL, u_bounds=bounds)
            extras = log.extras
            times = extras["solve_time_s"][extras["solved"]] * 1e3
            qp = tree_api.qp_solves(extras)
            samples["wall"].append(log.wall_time_s)
            samples["median"].append(np.median(times))
            samples["p99"].append(np.percentile(times, 99))
            samples["max"].append(times.max())
            samples["qp"].append(np.count_nonzero(qp))
            samples["run"].append(median(tree_api.solver_run_time_s(extras)[qp] * 1e3))
            samples["fallbacks"].append(extras["summary"]["fallback_count"])
            iterations.append(extras["iterations"][qp])
        iterations = np.concatenate(iterations)
        results |= {f"{name} {key}": median(values) for key, values in samples.items()}
        results[f"{name} iterations"] = median(iterations)
        results[f"{name} iterations max"] = float(iterations.max()) if iterations.size else 0.0
    code_tree.report(results)


def main() -> None:
    compared = code_tree.compare(__doc__, __file__, _child, repeats=3, rounds=1)
    if compared is None:
        return
    args, runs = compared
    rows = [(f"condensing ({HORIZON} steps) [s]", "condensing", "")]
    for name in CASES:
        rows += [
            (f"{name}: simulation [s]", f"{name} wall", "<= 26"),
            (f"{name}: per solve, median [ms]", f"{name} median", "<= 0.5"),
            (f"{name}: per solve, p99 [ms]", f"{name} p99", "<= 2"),
            (f"{name}: per solve, max [ms]", f"{name} max", ""),
            (f"{name}: QP solves", f"{name} qp", ""),
            (f"{name}: QP solver run time, median [ms]", f"{name} run", ""),
            (f"{name}: QP iterations, median", f"{name} iterations", ""),
            (f"{name}: QP iterations, max", f"{name} iterations max", ""),
            (f"{name}: fallbacks", f"{name} fallbacks", "0"),
        ]
    code_tree.print_table(
        f"MPC, 26 s from the {LEVEL:g} perturbation, medians of {args.repeats} runs (best round)",
        runs,
        rows,
    )


if __name__ == "__main__":
    main()
