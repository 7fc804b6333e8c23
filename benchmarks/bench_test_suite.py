"""Time the test suite (`make test`'s pytest run) beside a baseline commit's (issue 13).

Target (issue 13, 2-core machine): ``make test`` <= 75 s.

The suite runs as `make test` runs it (pyproject's addopts: two xdist workers) on this
tree and on a git worktree of the baseline (default 55fc93e, main before the tests read
the session's quick study), the two alternating ``--rounds`` times, so both see the same
machine. Printed: each run's wall time and the pytest summary line, then the best of
each tree.

Each run imports its tree's own code (`code_tree.environment`); both use this
repository's ``.venv``.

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
    parser.add_argument("--baseline", default="55fc93e", help="git revision to compare with")
    parser.add_argument("--rounds", type=int, default=1, help="alternations of the two trees")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")

    walls = {"baseline": [], "this tree": []}
    with tempfile.TemporaryDirectory() as scratch, code_tree.worktree(args.baseline) as baseline:
        for round_number in range(1, args.rounds + 1):
            for name, tree in (("baseline", baseline), ("this tree", code_tree.REPOSITORY)):
                wall, summary = run_suite(tree, Path(scratch) / name)
                walls[name].append(wall)
                print(f"round {round_number}, {name:9s}: {wall:6.1f} s  {summary}", flush=True)
    print(
        f"best: baseline {args.baseline} {min(walls['baseline']):.1f} s, this tree "
        f"{min(walls['this tree']):.1f} s (target <= {TARGET_S:g} s)"
    )


if __name__ == "__main__":
    main()
