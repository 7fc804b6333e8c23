"""Task 6, the robustness campaign: draws depend on (seed, i) only, so the table is the
same serially, on a LocalCluster, on a cluster of separate processes, after a worker
is killed and after an interruption; bad settings are rejected before anything runs."""

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.study.campaign import (
    PERTURBED_PARAMETERS,
    CampaignSpec,
    EngineSettings,
    draw_scenario,
    success_rate,
    wilson_interval,
)
from flexarm_drake.study.cli import main
from flexarm_drake.study.config import load_config, task_settings
from flexarm_drake.study.settings import MpcSettings
from flexarm_drake.study.tasks import task6
from flexarm_drake.study.tasks.campaign_engine import (
    dask_client,
    partial_path,
    read_partial,
    run_campaign,
)

DRAWS = 8
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def spec():
    # A short, gentle swing (1.5 s) keeps every run a fraction of a second.
    reference = equilibrium_transition_reference(
        math.radians(20.0), math.radians(40.0), duration=1.5, rest_before=0.3, rest_after=0.3
    )
    return CampaignSpec(
        reference=reference,
        draws=DRAWS,
        mpc_draws=2,
        seed=11,
        x0_level_max=0.6,
        x0_gain=2.0,
        noise_fraction_max=0.005,
        parameter_error_fraction=0.2,
        u_margin_loose_nm=30.0,
        u_margin_tight_nm=0.5,
        mpc=MpcSettings(horizon_steps=20),  # and the default [tvlqr]
    )


def campaign(spec, folder, engine, **options):
    run = run_campaign(spec, engine=engine, partial_file=partial_path(folder, spec), **options)
    return run, task6.table_frame(run.rows)


@pytest.fixture(scope="module")
def serial_table(spec, tmp_path_factory):
    _, frame = campaign(spec, tmp_path_factory.mktemp("serial"), EngineSettings("serial"))
    return frame


def assert_identical(frame, expected):
    pd.testing.assert_frame_equal(frame, expected, check_exact=True)
    assert (pd.util.hash_pandas_object(frame) == pd.util.hash_pandas_object(expected)).all()


def test_serial_table_has_every_run_in_order(serial_table, spec):
    frame = serial_table
    assert list(frame["draw"]) == [0, 0, 1, 1, *range(2, DRAWS)]
    assert list(frame["controller"][:4]) == ["lqr", "mpc", "lqr", "mpc"]
    completed = frame[frame["status"] != "failed"]
    assert len(completed) == len(frame)
    # Bounds hold, and both runs of a paired draw share the draw's columns.
    assert (
        frame["max_abs_u_nm"] <= frame[["u_min_nm", "u_max_nm"]].abs().max(axis=1) + 1e-9
    ).all()
    paired = frame[frame["draw"] < 2].groupby("draw")
    assert (paired["tightness"].nunique() == 1).all() and (paired["x0_level"].nunique() == 1).all()
    assert frame["success"].dtype == bool and frame["fallback_count"].dtype == "Int64"


def test_draw_depends_only_on_seed_and_index(spec):
    grown = dataclasses.replace(spec, draws=50, mpc_draws=5)
    for index in (0, 3, 7):
        one, other = draw_scenario(spec, index), draw_scenario(grown, index)
        assert np.array_equal(one.x0, other.x0) and one.columns() == other.columns()
    reseeded = dataclasses.replace(spec, seed=12)
    assert draw_scenario(reseeded, 0).columns() != draw_scenario(spec, 0).columns()
    assert spec.key == grown.key != reseeded.key


def test_draws_respect_their_distributions(spec):
    u_ref = spec.reference.u_ref
    for index in range(DRAWS):
        draw = draw_scenario(spec, index)
        assert draw.u_bounds[0] < u_ref.min() and draw.u_bounds[1] > u_ref.max()
        margin = u_ref.min() - draw.u_bounds[0]
        assert spec.u_margin_tight_nm <= margin <= spec.u_margin_loose_nm
        assert set(draw.parameter_errors) == set(PERTURBED_PARAMETERS)
        assert draw.mismatch < spec.parameter_error_fraction
        plant = draw.plant_parameters(spec.reference.params)
        assert plant.g == spec.reference.params.g
        assert 0.0 <= draw.x0_level <= spec.x0_level_max
        assert 0.0 <= draw.noise_fraction <= spec.noise_fraction_max


@pytest.fixture(scope="module")
def local_cluster():
    """A LocalCluster of 2 worker processes (1 thread each), shared by the tests that
    need one: starting one costs more than the campaigns run on it."""
    with dask_client(EngineSettings("local", workers=2)) as client:
        yield EngineSettings("remote", address=client.scheduler_info()["address"])


def test_local_cluster_gives_the_serial_table(spec, serial_table, tmp_path, local_cluster):
    run, frame = campaign(spec, tmp_path, local_cluster, batch_draws=3)
    assert run.workers == 2 and {batch.pid for batch in run.batches} - {os.getpid()}
    assert_identical(frame, serial_table)


def test_killed_worker_loses_no_draw(spec, serial_table, tmp_path, local_cluster):
    killed = []

    def kill_the_other_worker(done, total, report, client):
        if not killed:
            pids = client.run(os.getpid)
            victim = next(pid for pid in pids.values() if pid != report.pid)
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    run, frame = campaign(
        spec, tmp_path, local_cluster, batch_draws=1, on_batch=kill_the_other_worker
    )
    assert killed
    assert_identical(frame, serial_table)
    assert sorted(index for batch in run.batches for index in batch.indices) == list(range(DRAWS))


@pytest.fixture()
def process_cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes on localhost; stopped after."""
    scheduler_file = tmp_path / "scheduler.json"
    common = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    local = ["--host", "127.0.0.1", "--no-dashboard"]
    scheduler = [BIN / "dask", "scheduler", *local, "--port", "0"]
    processes = [subprocess.Popen([*scheduler, "--scheduler-file", scheduler_file], **common)]
    try:
        for _ in range(600):
            if scheduler_file.exists() and scheduler_file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        worker = [BIN / "dask", "worker", address, "--nthreads", "1", *local]
        processes += [subprocess.Popen(worker, **common) for _ in range(2)]
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        # The workers first, then the scheduler: workers whose scheduler stops at the same
        # time take about 8 s to exit on a busy machine (0.8 s this way).
        for group in (processes[1:], processes[:1]):
            for process in group:
                process.terminate()
            for process in group:
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    process.kill()


def test_cluster_of_separate_processes_gives_the_serial_table(
    spec, serial_table, tmp_path, process_cluster
):
    run, frame = campaign(spec, tmp_path, EngineSettings("remote", address=process_cluster))
    assert run.workers == 2
    assert_identical(frame, serial_table)


def test_interrupted_campaign_resumes_to_the_same_table(spec, serial_table, tmp_path):
    def interrupt_after_two(done, total, report, client):
        if len(seen) == 1:
            raise KeyboardInterrupt
        seen.append(report)

    seen = []
    with pytest.raises(KeyboardInterrupt):
        campaign(
            spec, tmp_path, EngineSettings("serial"), batch_draws=2, on_batch=interrupt_after_two
        )
    path = partial_path(tmp_path, spec)
    recorded = read_partial(path, spec)
    assert sorted(recorded) == [0, 1, 2, 3]
    with path.open("a") as stream:
        stream.write('{"draw": 4, "rows": [')  # a record torn by the interruption
    run, frame = campaign(spec, tmp_path, EngineSettings("serial"), batch_draws=2)
    assert run.resumed_draws == 4
    assert sorted(index for batch in run.batches for index in batch.indices) == [4, 5, 6, 7]
    assert_identical(frame, serial_table)


def test_a_draw_that_raises_is_recorded_failed(spec, tmp_path, monkeypatch):
    from flexarm_drake.study.campaign_runner import DrawRunner

    simulate = DrawRunner.simulate

    def failing(self, controller, draw):
        if draw.index == 1 and controller == "lqr":
            raise RuntimeError("solver exploded")
        return simulate(self, controller, draw)

    monkeypatch.setattr(DrawRunner, "simulate", failing)
    small = dataclasses.replace(spec, draws=3, mpc_draws=0)
    _, frame = campaign(small, tmp_path, EngineSettings("serial"))
    failed = frame[frame["status"] == "failed"]
    assert list(failed["draw"]) == [1] and "solver exploded" in failed["reason"].iloc[0]
    assert not failed["success"].any() and failed["max_error_norm"].isna().all()
    assert (frame[frame["draw"] != 1]["status"] != "failed").all()


def test_success_rate_interval_is_wilsons():
    frame = pd.DataFrame(
        {"success": [True] * 7 + [False] * 3, "diverged": [False] * 10, "status": ["ok"] * 10}
    )
    entry = success_rate(frame)
    assert entry["success_rate"] == 0.7
    # Wilson's score interval, written out: (p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n).
    z, n, p = 1.959963984540054, 10, 0.7
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    assert entry["ci95"] == pytest.approx([centre - half, centre + half], rel=1e-12)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_unreachable_scheduler_fails_with_one_line(tmp_path, capsys):
    out = tmp_path / "outputs"
    # Nothing listens on port 9: wait 0.5 s for it, not the default 5 s.
    config = tmp_path / "short_wait.toml"
    config.write_text("[task6]\nscheduler_timeout_s = 0.5\n")
    code = main(
        ["run", "task6", "--quick", "--scheduler", "tcp://127.0.0.1:9"]
        + ["--config", str(config), "--out", str(out)]
    )
    assert code == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("flexarm:")]
    assert len(errors) == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in errors[0]
    assert not (out / "task6").exists()


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("draws = 0", "task6.draws"),
        ("draws = -3", "task6.draws"),
        ("mpc_draws = 600", "task6.mpc_draws"),
        ("parameter_error_fraction = 1.0", "task6.parameter_error_fraction"),
        ("parameter_error_fraction = -0.1", "task6.parameter_error_fraction"),
        ("measurement_noise_fraction_max = 1.5", "task6.measurement_noise_fraction_max"),
        ("u_margin_tight_nm = -1.0", "task6.u_margin_tight_nm"),
        ("u_margin_tight_nm = 40.0", "task6.u_margin_tight_nm"),
        ("engine = 'cloud'", "task6.engine"),
    ],
)
def test_bad_settings_exit_2_before_anything_runs(tmp_path, capsys, text, key):
    config = tmp_path / "bad.toml"
    config.write_text(f"[task6]\n{text}\n")
    out = tmp_path / "outputs"
    assert main(["run", "all", "--quick", "--config", str(config), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and key in error[0], error
    assert not out.exists()


def test_malformed_scheduler_address_exits_2(tmp_path, capsys):
    out = tmp_path / "outputs"
    assert main(["run", "task6", "--scheduler", "localhost", "--out", str(out)]) == 2
    assert "task6.scheduler" in capsys.readouterr().err
    assert not out.exists()


def test_quick_study_writes_the_campaign_and_keeps_no_partial_file(quick_outputs):
    out = quick_outputs
    frame = pd.read_parquet(out / "task6" / "draws.parquet")
    settings = task_settings(load_config(quick=True), "task6")
    assert sorted(set(frame["draw"])) == list(range(settings.draws))
    assert (frame["controller"] == "mpc").sum() == settings.mpc_draws
    summary = json.loads((out / "task6" / "summary.json").read_text())
    for controller in ("lqr", "mpc"):
        entry = summary["controllers"][controller]
        low, high = entry["ci95"]
        assert low <= entry["success_rate"] <= high
        assert summary["worst"][controller]["replay_equals_table"]
    assert not (out.parent / f".{out.name}.task6-partial").exists()
    metrics = json.loads((out / "metrics.json").read_text())
    assert "success_rate" in metrics["metrics"]["task6"]["summary"]["controllers"]["lqr"]
