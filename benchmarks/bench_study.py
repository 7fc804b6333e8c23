"""Benchmark: the whole study, `flexarm run all`, with the default configuration.

Runs the CLI in a child process into a temporary folder and prints its wall time and
peak resident memory (the child's maximum RSS). Target (issue 7): at most 3 minutes
wall on the 2-core machine and under 1.5 GB.

    .venv/bin/python benchmarks/bench_study.py [--quick] [--keep DIR]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the reduced configuration")
    parser.add_argument("--keep", type=Path, default=None, help="write the outputs here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        out = args.keep or Path(scratch) / "outputs"
        command = [sys.executable, "-m", "flexarm_drake.cli", "run", "all", "--out", str(out)]
        if args.quick:
            command.append("--quick")
        start = time.perf_counter()
        done = subprocess.run(command)
        wall = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(
        f"flexarm run all{' --quick' if args.quick else ''}: exit {done.returncode}, "
        f"wall {wall:.1f} s (target <= 180 s), peak RSS {peak_mb:.0f} MB (target < 1536 MB)"
    )
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
