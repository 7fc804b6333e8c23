"""Time Task 5 (the two Meshcat animations and their previews), part by part.

Target (issue 13): Task 5 in at most 8 s wall on the 2-core machine. Task 5 is run in a
child process, once on this tree and once on a baseline commit (default ``aa62cbd``,
Task 5 before issue 13, extracted with ``git archive`` into a temporary folder, whose
code the child imports: `code_tree.environment`), alternating, ``--repeats`` times
each; medians are printed side by side. The Task 2 trajectory is solved once into a
shared cache folder first, so neither side pays for it.

Parts (seconds summed over both runs, LQR and MPC), timed in the child by wrapping
the functions that do them, so that the same names serve both trees:

- simulation: ``flexarm_drake.diagrams.lqr_tracking.run`` and
``flexarm_drake.diagrams.mpc_tracking.run``
  (not Task 5's own work; issue 13 speeds them up elsewhere);
- recording: posing and publishing every frame into Meshcat (the rest of
  ``record_animation`` once the page and its writing are taken out);
- html: ``Meshcat.StaticHtml`` and writing the page;
- gif: encoding the preview GIF (``FuncAnimation.save`` before, ``write_preview_gif``
  now);
- still: the three-frame still PNG (``write_preview_still`` now; before, its
  ``savefig`` alone, the plotting commands before it being a few milliseconds);
- task: ``task5.run`` as a whole (what ``flexarm run task5`` reports), and process:
  the child's wall time including imports.

Wall and CPU seconds are printed: with other work on the two cores, the CPU figures
are the steadier comparison.

Run: .venv/bin/python benchmarks/bench_task5.py [--repeats 3] [--baseline aa62cbd]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import code_tree  # this folder is on sys.path
import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
TARGET_S = 8.0
PARTS = ("simulation", "recording", "html", "gif", "still", "task", "process")

# Per part, candidate (module, attribute path) pairs: the first that exists is timed
# (the baseline lacks the new functions, which in turn use some of the old names).
WRAPPED = (
    (
        "simulation",
        (
            ("flexarm_drake.diagrams.lqr_tracking", "run"),
            ("diagrams.lqr_tracking", "run"),
        ),
    ),
    (
        "simulation",
        (
            ("flexarm_drake.diagrams.mpc_tracking", "run"),
            ("diagrams.mpc_tracking", "run"),
        ),
    ),
    (
        "recording",
        (
            ("flexarm_drake.study.animation_preview", "record_animation"),
            ("flexarm_drake.diagrams.animation", "record_animation"),
            ("diagrams.animation", "record_animation"),
        ),
    ),
    ("html", (("pydrake.geometry", "Meshcat.StaticHtml"),)),
    (
        "html",
        (
            ("flexarm_drake.diagrams.animation", "write_text_atomic"),
            ("diagrams.animation", "write_text_atomic"),
        ),
    ),
    (
        "gif",
        (
            ("flexarm_drake.study.animation_preview", "_write_gif"),
            ("flexarm_drake.diagrams.animation", "write_preview_gif"),
            ("diagrams.animation", "write_preview_gif"),
            ("matplotlib.animation", "FuncAnimation.save"),
        ),
    ),
    (
        "still",
        (
            ("flexarm_drake.study.animation_preview", "_write_still"),
            ("flexarm_drake.diagrams.animation", "write_preview_still"),
            ("diagrams.animation", "write_preview_still"),
            ("flexarm_drake.diagrams.animation", "save_figure_atomic"),
            ("diagrams.animation", "save_figure_atomic"),
        ),
    ),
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
    """Run Task 5 with the parts wrapped; print wall and CPU seconds per part as JSON."""
    totals = defaultdict(float)
    for part, candidates in WRAPPED:
        for module_name, attribute in candidates:
            try:  # the layered package's name first, then a flat baseline's
                owner = importlib.import_module(module_name)
            except ModuleNotFoundError:
                continue
            *path, name = attribute.split(".")
            for step in path:
                owner = getattr(owner, step)
            if hasattr(owner, name):
                _wrap(totals, part, owner, name)
                break
    try:
        from flexarm_drake.model.params import ArmParameters
        from flexarm_drake.study.tasks import task5
    except ImportError:  # a baseline from before the layered package
        from flexarm_drake.params import ArmParameters
        from flexarm_drake.tasks import task5

    _wrap(totals, "task", task5, "run")
    result = task5.run(out_dir, params=ArmParameters())
    if not result.ok:
        raise SystemExit(f"task5 failed: {result.status}")
    # record_animation contains StaticHtml and the page's writing: keep the rest.
    totals["recording"] -= totals["html"]
    totals["recording cpu"] -= totals["html cpu"]
    totals["process cpu"] = time.process_time()
    print("BENCH " + json.dumps(dict(totals) | {"status": result.status}))


def _run_child(tree: Path, cache: Path, scratch: Path) -> dict:
    out_dir = Path(tempfile.mkdtemp(dir=scratch))
    shutil.copytree(cache / "trajectories", out_dir / "trajectories")
    environment = code_tree.environment(tree, scratch / "python")
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", str(out_dir)],
        cwd=tree,
        env=environment,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    shutil.rmtree(out_dir, ignore_errors=True)
    lines = [line for line in done.stdout.splitlines() if line.startswith("BENCH ")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"Task 5 in {tree} failed:\n{done.stdout}\n{done.stderr}")
    figures = json.loads(lines[-1].removeprefix("BENCH "))
    figures["process"] = wall
    return figures


def _extract(commit: str, destination: Path) -> Path:
    archive = destination / "baseline.tar"
    with archive.open("wb") as stream:
        subprocess.run(
            ["git", "-C", str(REPOSITORY), "archive", commit], stdout=stream, check=True
        )
    tree = destination / "baseline"
    with tarfile.open(archive) as bundle:
        bundle.extractall(tree, filter="data")
    return tree


def _prepare_trajectory(cache: Path) -> None:
    from flexarm_drake.model.params import ArmParameters
    from flexarm_drake.study.progress import silent
    from flexarm_drake.study.tasks.common import load_tracked_trajectory

    load_tracked_trajectory(
        cache, params=ArmParameters(), trajectory_settings=None, reporter=silent()
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each tree (default 3)")
    parser.add_argument("--baseline", default="aa62cbd", help="commit to compare against")
    parser.add_argument("--no-baseline", action="store_true", help="time this tree only")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        _child(args.child)
        return 0
    if args.repeats < 1:
        raise ValueError(f"--repeats must be a positive count; got {args.repeats}")
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        cache = scratch / "cache"
        _prepare_trajectory(cache)
        trees = {"now": REPOSITORY}
        if not args.no_baseline:
            trees[args.baseline] = _extract(args.baseline, scratch)
        samples = {label: defaultdict(list) for label in trees}
        for repeat in range(args.repeats):
            for label, tree in trees.items():
                figures = _run_child(tree, cache, scratch)
                for key, value in figures.items():
                    if key != "status":
                        samples[label][key].append(value)
                print(
                    f"  run {repeat + 1}/{args.repeats} {label:>8}: task {figures['task']:.2f} s, "
                    f"process {figures['process']:.2f} s",
                    flush=True,
                )
    print(f"Task 5, medians of {args.repeats} runs (both animations together)")
    print(
        f"{'part':<12}" + "".join(f"{label + ' wall':>14}{label + ' cpu':>14}" for label in trees)
    )
    for part in PARTS:
        row = "".join(
            f"{np.median(samples[label][part]):14.2f}"
            + f"{np.median(samples[label].get(part + ' cpu', [np.nan])):14.2f}"
            for label in trees
        )
        print(f"{part:<12}{row}")
    task_now = float(np.median(samples["now"]["task"]))
    process_now = float(np.median(samples["now"]["process"]))
    verdict = "met" if task_now <= TARGET_S else "NOT met"
    print(
        f"target: task5.run (the wall time flexarm run reports) <= {TARGET_S:g} s: {verdict} "
        f"({task_now:.2f} s; the whole process, imports included, {process_now:.2f} s)"
    )
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
