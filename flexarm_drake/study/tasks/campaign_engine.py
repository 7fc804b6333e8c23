"""Running a robustness campaign's draws on Dask distributed, resumably.

`run_campaign` runs every draw of a `CampaignSpec` not already recorded in its partial
file and returns all rows, sorted by draw and controller, so the table does not depend
on where or in which order the draws ran:

- ``engine.kind == "serial"``: in this process (no Dask), the reference of the tests;
- ``"local"``: a `distributed.LocalCluster` of ``workers`` processes with one thread
  each, started and closed here;
- ``"remote"``: an existing cluster, by its scheduler's address (``dask scheduler`` and
  ``dask worker ADDRESS`` on any machines that have flexarm-drake installed).

Each worker gets the spec once, through a `distributed.WorkerPlugin`, which builds a
`flexarm_drake.study.campaign_runner.DrawRunner` on the worker's first batch and keeps it for
every later batch (gains, QP data and diagrams are reused across draws). Draws are sent
in batches of ``batch_draws`` (the MPC draws, the long ones, first); results stream
back through ``as_completed``. A worker that dies has its batches rerun by the
scheduler on the others (and on its restarted self).

Nothing is lost: every draw is appended to the partial file (JSON lines, flushed and
fsynced) as its batch arrives, and a later call with the same spec resumes from it.
Rows are JSON-normalized (exact float round trip) whether fresh or resumed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, cast

from distributed import WorkerPlugin

from flexarm_drake.io import StrPath
from flexarm_drake.study.campaign import CONTROLLERS, CampaignSpec, EngineSettings

if TYPE_CHECKING:  # imported by the first batch: the drivers need no Drake
    from flexarm_drake.study.campaign_runner import DrawRunner


@dataclasses.dataclass(frozen=True)
class BatchReport:
    """What a worker reports with a batch (timing and memory, not in the table)."""

    indices: tuple[int, ...]
    busy_s: float
    worker: str
    pid: int
    rss_bytes: int
    finished: float


@dataclasses.dataclass(frozen=True)
class CampaignRun:
    """What `run_campaign` returns.

    Attributes
    ----------
    rows : list of dict
        Every run of the campaign, sorted by (draw, controller).
    resumed_draws : int
        Draws taken from the partial file.
    batches : tuple of BatchReport
        The batches run now, in order of arrival.
    workers : int
        Processes that ran draws (1 when serial).
    startup_s, compute_s : float
        Wall time to start (or reach) the cluster, and from the first submission to
        the last result [s].
    """

    rows: list
    resumed_draws: int
    batches: tuple
    workers: int
    startup_s: float
    compute_s: float

    @property
    def busy_s(self) -> float:
        """Time spent running draws, summed over the batches [s]."""
        return sum(batch.busy_s for batch in self.batches)

    @property
    def overhead_fraction(self) -> float | None:
        """1 - busy / (compute wall x workers): scheduling, transfer and idle tail."""
        capacity = self.compute_s * self.workers
        return 1.0 - self.busy_s / capacity if capacity > 0 and self.batches else None


class CampaignPlugin(WorkerPlugin):
    """Gives a worker the campaign's spec; builds its `DrawRunner` once, lazily.

    Registered under a name unique to the campaign; the scheduler hands it to every
    worker, including one that joins or restarts mid-campaign.
    """

    def __init__(self, spec: CampaignSpec):
        self.spec = spec
        self.name = f"flexarm-campaign-{spec.key}"
        self._runner: DrawRunner | None = None
        self._runner_lock = threading.Lock()

    def runner(self) -> DrawRunner:
        # Built on the first batch (in the task's thread, not the worker's event loop),
        # once, however many threads the worker runs batches in.
        with self._runner_lock:
            if self._runner is None:
                from flexarm_drake.study.campaign_runner import DrawRunner

                self._runner = DrawRunner(self.spec)
            return self._runner

    def __getstate__(self):
        # A runner never travels: each process builds its own.
        return {"spec": self.spec, "name": self.name}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._runner = None
        self._runner_lock = threading.Lock()


def _rss_bytes() -> int:
    import psutil

    return int(psutil.Process().memory_info().rss)


def _run_indices(plugin: CampaignPlugin, indices) -> tuple[list, float]:
    start = time.perf_counter()
    runner = plugin.runner()  # its first build counts as work
    records = [{"draw": index, "rows": runner.run_draw(index)} for index in indices]
    busy = time.perf_counter() - start
    return records, busy


def run_batch(plugin_name: str, indices: Sequence[int]) -> dict:
    """On a Dask worker: run the draws ``indices``; return their rows and the timing."""
    from distributed import get_worker

    worker = get_worker()
    records, busy = _run_indices(cast(CampaignPlugin, worker.plugins[plugin_name]), indices)
    return {
        "records": records,
        "report": BatchReport(
            tuple(indices), busy, worker.address, os.getpid(), _rss_bytes(), time.time()
        ),
    }


def _batches(spec: CampaignSpec, pending, batch_draws: int) -> list[tuple[int, ...]]:
    """Pending draws in batches, the MPC draws (paired runs, the long ones) first."""
    mpc = [index for index in pending if index < spec.mpc_draws]
    lqr = [index for index in pending if index >= spec.mpc_draws]
    batches = []
    for group in (mpc, lqr):
        batches += [tuple(group[i : i + batch_draws]) for i in range(0, len(group), batch_draws)]
    return batches


# ----------------------------------------------------------------------------------
# The partial file
# ----------------------------------------------------------------------------------


def partial_path(folder: StrPath, spec: CampaignSpec) -> Path:
    """The partial file of ``spec`` in ``folder``: named by the spec's key."""
    return Path(folder) / f"draws-{spec.key}.partial.jsonl"


def read_partial(path: StrPath, spec: CampaignSpec) -> dict[int, list]:
    """{draw: rows} of the complete records in the partial file (none if missing).

    A record counts when its draw is in the campaign and it has a row for exactly
    the controllers that run that draw now; a torn last line is ignored.
    """
    path = Path(path)
    done: dict[int, list] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by an interruption
        if "draw" not in record:
            continue  # the header
        index = record["draw"]
        controllers = tuple(row["controller"] for row in record["rows"])
        if 0 <= index < spec.draws and controllers == spec.controllers_of(index):
            done[index] = record["rows"]
    return done


class _PartialWriter:
    """Appends records to the partial file, each flushed to disk before the next."""

    def __init__(self, path: Path, spec: CampaignSpec):
        path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not path.exists() or path.stat().st_size == 0
        self._stream = path.open("a", encoding="utf-8")
        if fresh:
            self._write({"campaign": spec.key, "format": 1})
        elif not path.read_bytes().endswith(b"\n"):
            self._stream.write("\n")  # end a torn line, so the next record parses

    def _write(self, record) -> None:
        self._stream.write(json.dumps(record, allow_nan=False) + "\n")
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def write(self, records) -> list:
        """Append ``records``; return them as read back from JSON (the table's form)."""
        lines = [json.dumps(record, allow_nan=False) for record in records]
        self._stream.write("".join(line + "\n" for line in lines))
        self._stream.flush()
        os.fsync(self._stream.fileno())
        return [json.loads(line) for line in lines]

    def close(self) -> None:
        self._stream.close()


# ----------------------------------------------------------------------------------
# Clusters
# ----------------------------------------------------------------------------------


@contextlib.contextmanager
def dask_client(engine: EngineSettings):
    """A `distributed.Client` of a new LocalCluster or of the remote scheduler.

    Raises
    ------
    OSError
        If the remote scheduler cannot be reached within ``engine.timeout_s``.
    """
    from distributed import Client, LocalCluster

    # pydrake routes Python logging to the terminal at INFO; the scheduler's and the
    # client's INFO lines (connections, plugins) would drown the progress lines.
    logging.getLogger("distributed").setLevel(logging.WARNING)
    if engine.kind == "remote":
        try:
            client = Client(engine.address, timeout=engine.timeout_s)
        except (OSError, TimeoutError):
            raise OSError(
                f"cannot reach the Dask scheduler at {engine.address} within "
                f"{engine.timeout_s:g} s (is `dask scheduler` running there?)"
            ) from None
        with client:
            yield client
        return
    cluster = LocalCluster(
        n_workers=engine.local_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=":0",  # any free port: None means the default, 8787
        silence_logs=logging.ERROR,
    )
    with cluster, Client(cluster) as client:
        yield client


def run_campaign(
    spec: CampaignSpec,
    *,
    engine: EngineSettings,
    partial_file,
    resume: bool = True,
    batch_draws: int = 5,
    on_batch=None,
    on_start=None,
) -> CampaignRun:
    """Run the draws of ``spec`` not yet in ``partial_file``; return every row.

    Parameters
    ----------
    spec : CampaignSpec
    engine : EngineSettings
    partial_file : path
        The append-only record of completed draws (see `partial_path`).
    resume : bool
        Reuse the draws recorded there; False starts over (the file is rewritten).
    batch_draws : int
        Draws per Dask task.
    on_batch : callable(done_runs, total_runs, BatchReport, client), optional
        Called after every batch is recorded (progress; the tests interrupt from it).
    on_start : callable(total_runs, resumed_runs), optional
        Called once the pending work is known.

    Returns
    -------
    CampaignRun

    Raises
    ------
    OSError
        If a remote scheduler cannot be reached.
    RuntimeError
        If Dask gave up on a batch (its draws stay pending for a resumed run).
    """
    partial_file = Path(partial_file)
    if not resume and partial_file.exists():
        partial_file.unlink()  # ours: named by the spec's key in the task's folder
    done = read_partial(partial_file, spec) if resume else {}
    resumed = len(done)
    pending = [index for index in range(spec.draws) if index not in done]
    total_runs = sum(len(spec.controllers_of(index)) for index in range(spec.draws))
    done_runs = sum(len(rows) for rows in done.values())
    if on_start is not None:
        on_start(total_runs, done_runs)
    batches = _batches(spec, pending, batch_draws)
    writer = _PartialWriter(partial_file, spec)
    reports = []

    def record(records, report, client=None):
        nonlocal done_runs
        for entry in writer.write(records):
            done[entry["draw"]] = entry["rows"]
            done_runs += len(entry["rows"])
        reports.append(report)
        if on_batch is not None:
            on_batch(done_runs, total_runs, report, client)

    start = time.perf_counter()
    try:
        if engine.kind == "serial" or not batches:
            startup = 0.0
            workers = 1 if batches else 0
            plugin = CampaignPlugin(spec)
            compute_start = time.perf_counter()
            for batch in batches:
                records, busy = _run_indices(plugin, batch)
                report = BatchReport(batch, busy, "serial", os.getpid(), _rss_bytes(), time.time())
                record(records, report)
        else:
            with dask_client(engine) as client:
                plugin = CampaignPlugin(spec)
                client.register_plugin(plugin, name=plugin.name)
                workers = len(client.scheduler_info()["workers"])
                startup = time.perf_counter() - start
                compute_start = time.perf_counter()
                _stream_batches(client, plugin.name, spec, batches, record)
        compute = time.perf_counter() - compute_start
    finally:
        writer.close()
    rows = _sorted_rows(done)
    return CampaignRun(rows, resumed, tuple(reports), workers, startup, compute)


def _stream_batches(client, plugin_name: str, spec: CampaignSpec, batches, record) -> None:
    from distributed import as_completed

    futures = [
        client.submit(
            run_batch,
            plugin_name,
            batch,
            key=f"task6-{spec.key}-draws-{batch[0]}-{batch[-1]}",
            pure=False,
            retries=1,
        )
        for batch in batches
    ]
    try:
        for future in as_completed(futures):
            try:
                result = future.result()
            except Exception as error:
                raise RuntimeError(
                    f"Dask gave up on {future.key} ({type(error).__name__}: {error}); the "
                    "completed draws are kept, run again to resume"
                ) from None
            record(result["records"], result["report"], client)
    finally:
        client.cancel(futures)


def _sorted_rows(done: dict) -> list:
    order = {name: rank for rank, name in enumerate(CONTROLLERS)}
    rows = [row for index in sorted(done) for row in done[index]]
    return sorted(rows, key=lambda row: (row["draw"], order[row["controller"]]))
