"""Benchmark of the Newton's-like trajectory solver on Tasks 1 and 2.

Runs the measurements in a fresh Python subprocess, so that the one-time cost (numba
cache load or compile, python-control import) and the peak memory (ru_maxrss of that
process) are those of a real run. Prints, per task and Hessian mode: median wall time
of repeated solves after warm-up, iterations, final ||grad J|| and the ratios of
successive gradient norms; plus the report's line search (c = 0.5) for comparison.

Targets: Task 2 <= 1.0 s and <= 6 iterations, Task 1 <= 1.0 s and <= 10 iterations,
peak memory < 500 MB, faster than linear convergence near the optimum.

Usage: ``python benchmarks/bench_newton.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time


def _child(repeats: int) -> None:
    start = time.perf_counter()
    from flexarm_drake.control import newton
    from flexarm_drake.model.params import ArmParameters
    from flexarm_drake.study.trajectories import build_problem, problem_settings

    import_time = time.perf_counter() - start
    report = {"import_s": import_time, "tasks": {}}
    params = ArmParameters()
    first = True
    for name in ("task2", "task1"):
        for hessian in ("exact", "regularized", "report line search"):
            overrides = {"hessian": "regularized" if hessian != "exact" else "exact"}
            settings = problem_settings(name, params, overrides)
            settings["line_search_curve_samples"] = 0
            reference, arguments = build_problem(settings)
            if hessian == "report line search":
                arguments["line_search"] = newton.ArmijoSettings.report()
            if first:
                t0 = time.perf_counter()
                newton.solve_trajectory(reference.x, reference.u, **arguments)
                report["first_solve_s"] = time.perf_counter() - t0
                first = False
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                result = newton.solve_trajectory(reference.x, reference.u, **arguments)
                times.append(time.perf_counter() - t0)
            norms = [float(g) for g in result.grad_norms]
            report["tasks"][f"{name} / {hessian}"] = {
                "steps": int(reference.x.shape[1]),
                "median_s": statistics.median(times),
                "min_s": min(times),
                "iterations": result.iterations,
                "converged": result.converged,
                "status": result.status,
                "grad_norms": norms,
                "ratios": [b / a for a, b in zip(norms[:-1], norms[1:])],
                "hessians": list(result.hessians),
            }
    print(json.dumps(report))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.child:
        _child(arguments.repeats)
        return
    start = time.perf_counter()
    completed = subprocess.run(
        [sys.executable, __file__, "--child", "--repeats", str(arguments.repeats)],
        capture_output=True,
        text=True,
        check=True,
    )
    total = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0  # kB on Linux
    report = json.loads(completed.stdout.strip().splitlines()[-1])
    print(f"subprocess total {total:.2f} s, peak memory (ru_maxrss) {peak_mb:.0f} MB")
    print(
        f"import {report['import_s']:.2f} s; first Task 2 solve (kernel cache load or "
        f"compile, python-control import) {report['first_solve_s']:.2f} s"
    )
    print(f"{'problem':36s} {'steps':>6s} {'median':>8s} {'min':>8s} {'it':>3s}  final ||grad J||")
    for label, row in report["tasks"].items():
        print(
            f"{label:36s} {row['steps']:6d} {row['median_s']:7.3f}s {row['min_s']:7.3f}s "
            f"{row['iterations']:3d}  {row['grad_norms'][-1]:.2e}  {row['status']}"
        )
        print("    ||grad J||: " + " ".join(f"{g:.2e}" for g in row["grad_norms"]))
        print("    ratios:     " + " ".join(f"{r:.1e}" for r in row["ratios"]))
        print("    Hessians:   " + " ".join(h[0] for h in row["hessians"]))


if __name__ == "__main__":
    main()
