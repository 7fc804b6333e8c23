"""Time Task 5 (the two Meshcat animations and their previews), part by part, on this
tree and on a baseline revision.

Target (2-core machine): Task 5 in at most 8 s wall. Task 5 runs in a child process per
tree (`code_tree`; without ``--baseline``, this tree only), the trees alternating,
``--rounds`` times each after one warm-up run each; medians are printed side by side.
The Task 2 trajectory is solved once into a shared cache folder first, so neither side
pays for it.

Parts (seconds summed over both runs, LQR and MPC), timed in the child by wrapping the
functions that do them (the first of the candidate names that the tree has):

- simulation: ``lqr_tracking.run`` and ``mpc_tracking.run`` (not Task 5's own work);
- recording: posing and publishing every frame into Meshcat (``record_animation``
  without the page and its writing);
- html: ``Meshcat.StaticHtml`` and writing the page;
- gif: encoding the preview GIF;
- still: the three-frame still PNG;
- task: ``task5.run`` as a whole (what ``flexarm run task5`` reports), and process:
  the child's wall time including imports.

Wall and CPU seconds are printed: with other work on the two cores, the CPU figures
are the steadier comparison.

Run: .venv/bin/python benchmarks/bench_task5.py [--baseline REV] [--rounds 3]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import code_tree  # this folder is on sys.path
import numpy as np

TARGET_S = 8.0
PARTS = ("simulation", "recording", "html", "gif", "still", "task", "process")

# Per part, candidate (module, attribute path) pairs: the first that exists is timed.
_ANIMATION = "flexarm_drake.diagrams.animation"
_PREVIEW = "flexarm_drake.study.animation_preview"
WRAPPED = (
    ("simulation", (("flexarm_drake.diagrams.lqr_tracking", "run"),)),
    ("simulation", (("flexarm_drake.diagrams.mpc_tracking", "run"),)),
    ("recording", ((_ANIMATION, "record_animation"),)),
    ("html", (("pydrake.geometry", "Meshcat.StaticHtml"),)),
    ("html", ((_ANIMATION, "write_text_atomic"),)),
    ("gif", ((_PREVIEW, "_write_gif"), (_ANIMATION, "write_preview_gif"))),
    ("still", ((_PREVIEW, "_write_still"), (_ANIMATION, "write_preview_still"))),
)


def _wrap(totals, part, owner, name):
    original = getattr(owner, name)

    def timed(*args, **kwargs):
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            return original(*args, **kwargs)
        finally:
            totals[part] += time.perf_counter() - wall
            totals[f"{part} cpu"] += time.process_time() - cpu

    setattr(owner, name, timed)


def _child(out_dir: Path) -> None:
    """Run Task 5 with the parts wrapped; report wall and CPU seconds per part."""
    totals = defaultdict(float)
    for part, candidates in WRAPPED:
        for module_name, attribute in candidates:
            try:
                owner = importlib.import_module(module_name)
            except ModuleNotFoundError:
                continue
            *path, name = attribute.split(".")
            for step in path:
                owner = getattr(owner, step)
            if hasattr(owner, name):
                _wrap(totals, part, owner, name)
                break
    from flexarm_drake.model.params import ArmParameters
    from flexarm_drake.study.tasks import task5

    _wrap(totals, "task", task5, "run")
    result = task5.run(out_dir, params=ArmParameters())
    if not result.ok:
        raise SystemExit(f"task5 failed: {result.status}")
    # record_animation contains StaticHtml and the page's writing: keep the rest.
    totals["recording"] -= totals["html"]
    totals["recording cpu"] -= totals["html cpu"]
    totals["process cpu"] = time.process_time()
    code_tree.report(dict(totals))


def _run_child(tree: Path, cache: Path, scratch: Path) -> dict:
    out_dir = Path(tempfile.mkdtemp(dir=scratch))
    shutil.copytree(cache / "trajectories", out_dir / "trajectories")
    start = time.perf_counter()
    figures = code_tree.run_child(__file__, tree, out_dir)
    figures["process"] = time.perf_counter() - start
    shutil.rmtree(out_dir, ignore_errors=True)
    return figures


def _prepare_trajectory(cache: Path) -> None:
    from flexarm_drake.model.params import ArmParameters
    from flexarm_drake.study.progress import silent
    from flexarm_drake.study.tasks.common import load_tracked_trajectory

    load_tracked_trajectory(
        cache, params=ArmParameters(), trajectory_settings=None, reporter=silent()
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    code_tree.add_arguments(parser, rounds=3)
    args = parser.parse_args()
    if args.child is not None:
        _child(args.child)
        return 0
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    with tempfile.TemporaryDirectory() as scratch, code_tree.trees(args.baseline) as trees:
        scratch = Path(scratch)
        cache = scratch / "cache"
        _prepare_trajectory(cache)
        for tree in trees.values():  # warm-up: numba compiles a fresh worktree's kernels
            _run_child(tree, cache, scratch)
        samples = {label: defaultdict(list) for label in trees}
        for repeat in range(args.rounds):
            for label, tree in trees.items():
                figures = _run_child(tree, cache, scratch)
                for key, value in figures.items():
                    samples[label][key].append(value)
                print(
                    f"  run {repeat + 1}/{args.rounds} {label}: task {figures['task']:.2f} s, "
                    f"process {figures['process']:.2f} s",
                    flush=True,
                )
    print(f"Task 5, medians of {args.rounds} runs (both animations together)")
    print(
        f"{'part':<12}" + "".join(f"{label + ' wall':>24}{label + ' cpu':>24}" for label in trees)
    )
    for part in PARTS:
        row = "".join(
            f"{np.median(samples[label][part]):24.2f}"
            + f"{np.median(samples[label].get(part + ' cpu', [np.nan])):24.2f}"
            for label in trees
        )
        print(f"{part:<12}{row}")
    task_now = float(np.median(samples[code_tree.THIS_TREE]["task"]))
    process_now = float(np.median(samples[code_tree.THIS_TREE]["process"]))
    verdict = "met" if task_now <= TARGET_S else "NOT met"
    print(
        f"target: task5.run (the wall time flexarm run reports) <= {TARGET_S:g} s: {verdict} "
        f"({task_now:.2f} s; the whole process, imports included, {process_now:.2f} s)"
    )
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
