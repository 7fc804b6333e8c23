"""Benchmark: the whole study, `flexarm run all`, with the default configuration.

Runs the CLI in a child process into a temporary folder and prints its wall time, the
sum of the task times of Tasks 0-5 (from `metrics.json`) and the peak resident memory
(the largest maximum RSS among the child and its descendants, the Dask workers
included). Targets on the 2-core machine: Tasks 0-5 together <= 45 s and <= 1 GB;
the whole run, Task 6's campaign included, <= 4.5 min.

    .venv/bin/python benchmarks/bench_study.py [--quick] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TASKS_0_TO_5_TARGET_S = 45.0
WHOLE_RUN_TARGET_S = 270.0
MEMORY_TARGET_MB = 1024.0


def task_times(out: Path) -> dict[str, float]:
    """Each task's wall time [s] as the run's metrics.json records it."""
    metrics = json.loads((out / "metrics.json").read_text())
    return {name: float(entry["wall_time_s"]) for name, entry in metrics["tasks"].items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the reduced configuration")
    parser.add_argument("--keep", type=Path, default=None, help="write the outputs here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        out = args.keep or Path(scratch) / "outputs"
        command = [
            sys.executable,
            "-m",
            "flexarm_drake.study.cli",
            "run",
            "all",
            "--out",
            str(out),
        ]
        if args.quick:
            command.append("--quick")
        start = time.perf_counter()
        done = subprocess.run(command)
        wall = time.perf_counter() - start
        times = task_times(out) if done.returncode == 0 else {}
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(
        f"flexarm run all{' --quick' if args.quick else ''}: exit {done.returncode}, "
        f"wall {wall:.1f} s (target <= {WHOLE_RUN_TARGET_S:.0f} s), peak RSS {peak_mb:.0f} MB "
        f"(target <= {MEMORY_TARGET_MB:.0f} MB)"
    )
    if times:
        first_six = sum(seconds for name, seconds in times.items() if name != "task6")
        listed = ", ".join(f"{name} {seconds:.1f}" for name, seconds in times.items())
        print(
            f"  Tasks 0-5: {first_six:.1f} s (target <= {TASKS_0_TO_5_TARGET_S:.0f} s); "
            f"per task [s]: {listed}"
        )
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
