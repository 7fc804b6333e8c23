"""Publication of the output folder: killed (SIGKILL) or failing (OSError) at many
instants across publication, the folder is entirely the previous run or entirely the
new one; files flexarm did not write survive; SIGINT / SIGTERM exit 130 / 143 with
one line and leave nothing behind; damaged caches are recomputed."""

import itertools
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import snapshot

from flexarm_drake.study import publish
from flexarm_drake.study.cli import main

# A short free response: Task 0's files differ from the whole run's, and it runs fast.
SHORT_TASK0 = "[task0]\nduration_s = 0.2\n"


@pytest.fixture(scope="module")
def flexarm(tmp_path_factory):
    """Runs a ``flexarm`` command line in a new process; returns its CompletedProcess.

    Each process is forked from a warmed-up server (tests/cli_fork_server.py): it runs as
    ``python -m flexarm_drake.study.cli`` does, and can be killed the same way, in a
    quarter of the time a new interpreter takes.
    """
    folder = tmp_path_factory.mktemp("forked")
    config = folder / "short.toml"
    config.write_text(SHORT_TASK0)
    warm_up = ["run", "task0", "--quick", "--config", str(config), "--out", str(folder / "out")]
    server = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("cli_fork_server.py")), *warm_up],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert json.loads(server.stdout.readline()) == {"ready": True}
    runs = itertools.count()

    def run(*arguments, env=None):
        stderr = folder / f"stderr-{next(runs)}.txt"
        request = {"argv": list(arguments), "env": env or {}, "stderr": str(stderr)}
        server.stdin.write(json.dumps(request) + "\n")
        server.stdin.flush()
        reply = json.loads(server.stdout.readline())
        return subprocess.CompletedProcess(
            ["flexarm", *arguments], reply["returncode"], "", stderr.read_text()
        )

    yield run
    server.stdin.close()
    server.wait(timeout=60)


def leftovers(out):
    return sorted(path.name for path in out.parent.iterdir() if path.name.startswith("."))


@pytest.fixture(scope="module")
def trees(quick_outputs, flexarm, tmp_path_factory):
    """The previous tree (a whole quick run plus user files), the new tree a short
    ``run task0`` makes of it, the number of publication steps and the swap's index."""
    root = tmp_path_factory.mktemp("publish")
    config = root / "short.toml"
    config.write_text(SHORT_TASK0)
    old = root / "old"
    shutil.copytree(quick_outputs, old, symlinks=True)
    (old / "notes.txt").write_text("mine\n")
    (old / "task0" / "mine.txt").write_text("mine too\n")
    new = root / "new" / "outputs"
    shutil.copytree(old, new, symlinks=True)
    count = root / "count.json"
    done = flexarm(
        "run", "task0", "--quick", "--config", str(config), "--out", str(new),
        env={publish.FAULT_VARIABLE: f"count:{count}"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    steps = json.loads(count.read_text())
    return {
        "old": old,
        "old_snapshot": snapshot(old),
        "new_snapshot": snapshot(new),
        "config": config,
        "steps": steps["steps"],
        "swap": steps["swap"],
    }


def test_a_partial_run_keeps_user_files_and_carries_the_other_tasks(trees):
    old, new = trees["old_snapshot"], trees["new_snapshot"]
    assert new["notes.txt"] == old["notes.txt"] and new["task0/mine.txt"] == old["task0/mine.txt"]
    assert new["task0/free_response.png"] != old["task0/free_response.png"]
    for name in ("task3/metrics.json", "task5/lqr_tracking.html", "trajectories/task2.npz"):
        assert new[name] == old[name]
    # The whole run's report no longer describes the folder: flexarm wrote it, so it goes.
    assert "report.html" in old and "report.html" not in new and "metrics.json" not in new
    assert publish.MANIFEST in new


def _instants(trees):
    steps, swap = trees["steps"], trees["swap"]
    chosen = {1, 2, steps // 3, swap - 2, swap - 1, swap, swap + 1, swap + 2, steps}
    chosen.add((swap + steps) // 2)
    return sorted(k for k in chosen if 1 <= k <= steps)


def _fresh_copy(trees, tmp_path):
    out = tmp_path / "run" / "outputs"
    shutil.copytree(trees["old"], out, symlinks=True)
    return out


@pytest.mark.parametrize("fault", ["kill", "oserror"])
def test_interrupted_publication_leaves_the_old_or_the_new_tree(trees, flexarm, tmp_path, fault):
    seen = set()
    for step in _instants(trees):
        out = _fresh_copy(trees, tmp_path / str(step))
        done = flexarm(
            "run", "task0", "--quick", "--config", str(trees["config"]), "--out", str(out),
            env={publish.FAULT_VARIABLE: f"{fault}:{step}"},
        )  # fmt: skip
        if fault == "kill":
            assert done.returncode == -signal.SIGKILL, (step, done.stderr)
        else:
            assert done.returncode in (0, 1), (step, done.stderr)
            if done.returncode == 1:
                assert done.stderr.strip().splitlines()[-1].startswith("flexarm: ")
        state = snapshot(out)
        if state == trees["old_snapshot"]:
            seen.add("old")
            assert step <= trees["swap"], step
        else:
            assert state == trees["new_snapshot"], f"mixed tree after {fault} at step {step}"
            seen.add("new")
            assert step > trees["swap"], step
        # The next run's clean-up removes what the dead run left and changes nothing else.
        publish.clean_stale(out, publish.FaultInjector(enabled=False), lambda message: None)
        assert leftovers(out) == [], (step, leftovers(out))
        assert snapshot(out) == state
    assert seen == {"old", "new"}


def test_user_files_in_the_way_are_kept(tmp_path, capsys):
    out = tmp_path / "d"
    (out / "task0").mkdir(parents=True)
    (out / "metrics.json").write_text("{}\n")
    (out / "task0" / "summary.json").write_text("mine\n")
    config = tmp_path / "short.toml"
    config.write_text(SHORT_TASK0)
    assert main(["run", "task0", "--quick", "--config", str(config), "--out", str(out)]) == 0
    assert (out / "metrics.json").read_text() == "{}\n"
    assert (out / "task0" / "summary.json.not-flexarm").read_text() == "mine\n"
    assert json.loads((out / "task0" / "summary.json").read_text())["duration_s"] == 0.2
    assert "kept task0/summary.json (not written by flexarm)" in capsys.readouterr().err
    assert leftovers(out) == []


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_exits_with_one_line_and_leaves_the_folder_untouched(
    quick_outputs, tmp_path, signum, code
):
    out = tmp_path / "outputs"
    shutil.copytree(quick_outputs, out, symlinks=True)
    before = snapshot(out)
    # Task 4's quick run takes seconds: the signal lands while it runs (Task 0's can end
    # before a signal sent on its first line arrives).
    command = [sys.executable, "-m", "flexarm_drake.study.cli", "run", "task4", "--quick"]
    command += ["--out", str(out)]
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A test run started in the background inherits SIGINT ignored, and Python keeps
        # an ignored SIGINT: give the child the default, as a terminal's foreground has.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    for line in process.stderr:
        if "[task4] running" in line:
            break
    process.send_signal(signum)
    _, rest = process.communicate(timeout=300)
    assert process.returncode == code
    assert "Traceback" not in rest
    last = rest.strip().splitlines()
    assert last[-1].startswith("flexarm: ") and "left unchanged" in last[-1]
    assert snapshot(out) == before
    assert leftovers(out) == []


def test_a_signal_during_an_extension_import_is_an_interruption(tmp_path, monkeypatch, capsys):
    """A signal that lands while pydrake initializes comes back as ImportError caused by
    the KeyboardInterrupt (pybind11): the run was interrupted (130), it did not fail."""
    from flexarm_drake.study import runner

    def interrupted_import(*arguments, **options):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interruption:
            raise ImportError("initialization failed") from interruption

    monkeypatch.setattr(runner, "run_task", interrupted_import)
    out = tmp_path / "outputs"
    assert main(["run", "task0", "--quick", "--out", str(out)]) == 130
    assert "flexarm: interrupted (SIGINT)" in capsys.readouterr().err
    assert not out.exists() and leftovers(out) == []


def test_only_signals_are_interruptions_behind_a_task_error():
    """KeyboardInterrupt and SIGTERM behind an error interrupt the run; asyncio's
    CancelledError behind a Dask connection timeout is the task's failure."""
    import asyncio

    from flexarm_drake.study import runner

    def chained(error, behind):
        try:
            try:
                raise behind
            except BaseException as inner:
                raise error from inner
        except Exception as outer:
            return outer

    interrupt = chained(ImportError("initialization failed"), KeyboardInterrupt())
    assert isinstance(runner._interruption_behind(interrupt), KeyboardInterrupt)
    terminated = chained(RuntimeError("stopped"), runner.Terminated())
    assert isinstance(runner._interruption_behind(terminated), runner.Terminated)
    timeout = chained(OSError("Timed out trying to connect"), asyncio.CancelledError())
    assert runner._interruption_behind(timeout) is None
    assert runner._interruption_behind(ValueError("plain")) is None


def test_a_damaged_cache_in_the_output_folder_is_recomputed(quick_outputs, tmp_path, capsys):
    out = tmp_path / "outputs"
    shutil.copytree(quick_outputs, out, symlinks=True)
    cache = out / "trajectories" / "task2.npz"
    damaged = cache.read_bytes()[:3_000_000]
    cache.write_bytes(damaged)
    assert main(["run", "task3", "--quick", "--out", str(out)]) == 0
    log = capsys.readouterr().err
    assert "recomputing task2 because trajectories/task2.npz could not be read" in log
    assert (out / "trajectories" / "task2.npz.not-flexarm").read_bytes() == damaged
    with np.load(cache, allow_pickle=False) as archive:
        assert "checksum" in archive.files
