"""Time discrete_dynamics + discrete_jacobians over one Task 2 horizon (26,000 steps).

Target: under 20 ms on the 2-core machine for both calls together.
Run: .venv/bin/python benchmarks/bench_dynamics.py
"""

from __future__ import annotations

import time

import numpy as np

from flexarm_drake.model.dynamics import discrete_dynamics, discrete_jacobians

STEPS = 26_000
REPEATS = 30


def main() -> None:
    rng = np.random.default_rng(0)
    x = np.vstack([rng.uniform(-np.pi, np.pi, (2, STEPS)), rng.uniform(-2, 2, (2, STEPS))])
    u = rng.uniform(-30.0, 30.0, (1, STEPS))
    print(f"discrete_dynamics + discrete_jacobians, {STEPS} steps at once, {REPEATS} repeats")
    for method in ("euler", "rk4"):
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            discrete_dynamics(x, u, method=method)
            discrete_jacobians(x, u, method=method)
            times.append(time.perf_counter() - start)
        times_ms = np.array(times) * 1e3
        print(
            f"  {method:<5}: median {np.median(times_ms):6.2f} ms, "
            f"min {times_ms.min():6.2f} ms  (target < 20 ms for the default, euler)"
        )


if __name__ == "__main__":
    main()
