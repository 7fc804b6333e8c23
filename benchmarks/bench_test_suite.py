"""Time the test suite (`make test`'s pytest run) on this tree and on a baseline revision.

Target (2-core machine): ``make test`` <= 75 s.

The suite runs as `make test` runs it (pyproject's addopts: two xdist workers) on this
tree and on a scratch worktree of ``--baseline`` (any git revision; without it, this
tree only), the trees alternating ``--rounds`` times so that both see the same machine
load. Each run imports its tree's own code (`code_tree.environment`). Printed: each
run's wall time and the pytest summary line, then the best of each tree.

Run: .venv/bin/python benchmarks/bench_test_suite.py [--baseline REV] [--rounds 1]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import code_tree  # this folder is on sys.path

TARGET_S = 75.0

# Printed by the child before the tests: where the two packages come from.
WHERE = (
    "import flexarm_drake, flexarm_drake.diagrams as d; "
    "print(flexarm_drake.__file__); print(d.__file__)"
)


def run_suite(tree: Path, scratch: Path) -> tuple[float, str]:
    """Run the tree's test suite once; return (wall seconds, pytest's last line)."""
    environment = code_tree.environment(tree, scratch)
    where = subprocess.run(
        [sys.executable, "-c", WHERE], cwd=tree, env=environment, capture_output=True, text=True
    )
    for line in where.stdout.split():
        if not Path(line).is_relative_to(tree):
            raise RuntimeError(f"the child imports {line}, not the code of {tree}")
    start = time.perf_counter()
    completed = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
        cwd=tree,
        env=environment,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    lines = completed.stdout.strip().splitlines()
    summary = lines[-1] if lines else completed.stderr.strip()[-300:]
    failed = [line for line in lines if line.startswith(("FAILED", "ERROR"))]
    if failed:
        summary += "\n  " + "\n  ".join(failed)
    if completed.returncode != 0:
        summary += f" (exit code {completed.returncode})"
    return wall, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    code_tree.add_arguments(parser, rounds=1)
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")

    with tempfile.TemporaryDirectory() as scratch, code_tree.trees(args.baseline) as trees:
        walls = {label: [] for label in trees}
        for round_number in range(1, args.rounds + 1):
            for index, (label, tree) in enumerate(trees.items()):
                wall, summary = run_suite(tree, Path(scratch) / f"tree{index}")
                walls[label].append(wall)
                print(f"round {round_number}, {label}: {wall:6.1f} s  {summary}", flush=True)
    best = ", ".join(f"{label} {min(values):.1f} s" for label, values in walls.items())
    print(f"best: {best} (target <= {TARGET_S:g} s)")


if __name__ == "__main__":
    main()
