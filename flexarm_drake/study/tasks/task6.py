"""Task 6: a Monte Carlo robustness campaign of TVLQR against MPC, on Dask.

``draws`` random scenarios of the Task 2 tracking problem (`flexarm_drake.study.campaign`
documents the distributions: initial-state perturbation, sensor noise, plant parameters
each off by up to ``parameter_error_fraction``, input bounds from loose to tight around
the reference torque). TVLQR, clipped to the draw's bounds, runs every draw; the
bounded MPC runs the first ``mpc_draws`` of them, so those are paired comparisons on
the same draw (the ``[tvlqr]`` and ``[mpc]`` designs). A run succeeds when it ends
within ``success_final_error_norm`` of the reference and never strays more than
``success_max_error_norm`` from it; it diverged
when its state became non-finite or its error exceeded ``divergence_error_norm``; a
run that raised is recorded "failed" with its reason.

The draws run on Dask (`flexarm_drake.study.tasks.campaign_engine`): a LocalCluster of one
process per core by default, or an existing cluster (``scheduler``, or the CLI's
``--scheduler tcp://HOST:PORT``); ``engine = "serial"`` runs them in this process.
Completed draws are appended to ``.<out>.task6-partial/draws-<key>.partial.jsonl``
beside the output folder ``<out>`` (outside the published tree, so a failed or
interrupted run keeps it) as they arrive; a run with the same settings resumes from
them. A completed campaign removes that file (and the folder, when empty).

Files under ``task6/``: ``draws.parquet`` (one row per draw and controller, sorted),
``summary.json`` and ``summary.md`` (success rates with 95 % Wilson intervals, error
quantiles, the paired comparison, the engine's timing and memory), ``error_ecdfs.png``,
``success_vs_tightness.png``, ``success_vs_mismatch.png``, and the worst run of each
controller replayed: ``worst_<controller>.png`` and its animation
``worst_<controller>.html`` / ``.gif`` / ``_frames.png`` (as in Task 5).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: the campaign's libraries load with it
    import pandas as pd

    from flexarm_drake.control.tracking_problem import TrackingReference
    from flexarm_drake.study.campaign import CampaignSpec, EngineSettings
import dataclasses
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_drake.io import StrPath, write_bytes_atomic, write_json_atomic, write_text_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.progress import Progress, silent
from flexarm_drake.study.schema import SettingsLike
from flexarm_drake.study.settings import Task6Settings
from flexarm_drake.study.tasks.common import TaskResult, load_tracked_trajectory, tracked_part

BINS = 5


def engine_settings(config: Task6Settings) -> EngineSettings:
    """Where the campaign's draws run (`flexarm_drake.study.campaign.EngineSettings`): the
    cluster of ``scheduler`` when one is set, else ``engine`` ("local" or "serial")."""
    from flexarm_drake.study.campaign import EngineSettings

    return EngineSettings(
        kind="remote" if config.scheduler else config.engine,
        workers=config.workers,
        address=config.scheduler,
        timeout_s=config.scheduler_timeout_s,
    )


def campaign_spec(config: Task6Settings, reference: TrackingReference) -> CampaignSpec:
    """The CampaignSpec of the settings for ``reference`` (the tracked part)."""
    from flexarm_drake.study.campaign import CampaignSpec, SuccessCriterion

    return CampaignSpec(
        reference=reference,
        draws=config.draws,
        mpc_draws=config.mpc_draws,
        seed=config.seed,
        x0_level_max=config.x0_level_max,
        x0_gain=config.x0_perturbation_gain,
        noise_fraction_max=config.measurement_noise_fraction_max,
        parameter_error_fraction=config.parameter_error_fraction,
        u_margin_loose_nm=config.u_margin_loose_nm,
        u_margin_tight_nm=config.u_margin_tight_nm,
        lqr_Q_diagonal=config.tvlqr.Q_diagonal,
        lqr_R=config.tvlqr.R,
        lqr_QT=config.tvlqr.QT,
        mpc_Q_diagonal=config.mpc.Q_diagonal,
        mpc_R=config.mpc.R,
        mpc_horizon_steps=config.mpc.horizon_steps,
        mpc_move_blocks=config.mpc.move_blocks,
        mpc_terminal=config.mpc.terminal,
        success=SuccessCriterion(
            final_error_norm=config.success_final_error_norm,
            max_error_norm=config.success_max_error_norm,
            divergence_error_norm=config.divergence_error_norm,
        ),
    )


def table_frame(rows: list[dict]) -> pd.DataFrame:
    """The campaign table as a DataFrame with fixed column types (nullable where a
    failed run has no value), so every route to it gives identical frames."""
    import pandas as pd

    frame = pd.DataFrame.from_records(rows)
    integers = ("draw", "noise_seed")
    for column in frame.columns:
        if column in integers:
            frame[column] = frame[column].astype("int64")
        elif column == "fallback_count":
            frame[column] = frame[column].astype("Int64")
        elif column in ("success", "diverged"):
            frame[column] = frame[column].astype(bool)
        elif column in ("controller", "status", "reason"):
            frame[column] = frame[column].astype(str)
        else:
            frame[column] = frame[column].astype("float64")
    return frame


def write_table(frame: pd.DataFrame, path: StrPath) -> Path:
    """``frame`` as Parquet (pyarrow), written atomically."""
    buffer = io.BytesIO()
    frame.to_parquet(buffer, engine="pyarrow", index=False)
    return write_bytes_atomic(path, buffer.getvalue())


def summarize(frame: pd.DataFrame, spec: CampaignSpec) -> dict:
    """Success rates (Wilson 95 %), error quantiles and the paired comparison."""
    from flexarm_drake.study.campaign import error_quantiles, success_rate

    controllers = {}
    for controller in ("lqr", "mpc"):
        rows = frame[frame["controller"] == controller]
        if len(rows):
            controllers[controller] = {
                **success_rate(rows),
                "error_quantiles": error_quantiles(rows),
                "fallback_count": int(rows["fallback_count"].fillna(0).sum()),
                "time_at_bounds_s_median": _median(rows["time_at_bounds_s"]),
            }
    mpc = frame[frame["controller"] == "mpc"].set_index("draw")
    paired = {}
    if len(mpc):
        lqr = frame[frame["controller"] == "lqr"].set_index("draw").loc[mpc.index]
        paired = {
            "draws": int(len(mpc)),
            "lqr": success_rate(lqr.reset_index()),
            "mpc": success_rate(mpc.reset_index()),
            "both_succeed": int((lqr["success"] & mpc["success"]).sum()),
            "only_lqr_succeeds": int((lqr["success"] & ~mpc["success"]).sum()),
            "only_mpc_succeeds": int((~lqr["success"] & mpc["success"]).sum()),
            "neither": int((~lqr["success"] & ~mpc["success"]).sum()),
            "mpc_lower_max_error": int(
                (mpc["max_error_norm"] < lqr["max_error_norm"]).fillna(False).sum()
            ),
        }
    return {"controllers": controllers, "paired": paired}


def _median(series):
    values = series.dropna()
    return float(values.median()) if len(values) else None


def _summary_markdown(summary: dict) -> str:
    lines = [
        "| series | runs | successes | success rate | 95 % CI | diverged | failed | "
        "max error p50 | max error p95 | final error p50 | final error p95 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    series = [(name.upper(), entry) for name, entry in summary["controllers"].items()]
    if summary["paired"]:
        series += [
            (f"paired {name.upper()} (first {summary['paired']['draws']} draws)", entry)
            for name, entry in (
                ("lqr", summary["paired"]["lqr"]),
                ("mpc", summary["paired"]["mpc"]),
            )
        ]
    for name, entry in series:
        quantiles = summary["controllers"].get(name.lower(), {}).get("error_quantiles")
        cells = ["", "", "", ""]
        if quantiles:
            cells = [
                _cell(quantiles["max_error_norm"]["q50"]),
                _cell(quantiles["max_error_norm"]["q95"]),
                _cell(quantiles["final_error_norm"]["q50"]),
                _cell(quantiles["final_error_norm"]["q95"]),
            ]
        low, high = entry["ci95"]
        rate = entry["success_rate"]
        lines.append(
            f"| {name} | {entry['runs']} | {entry['successes']} | "
            f"{'' if rate is None else f'{rate:.3f}'} | [{low:.3f}, {high:.3f}] | "
            f"{entry['diverged']} | {entry['failed']} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def _cell(value) -> str:
    return "" if value is None else f"{value:.4g}"


def _replay_worst(spec, frame, task_dir: Path, config: Task6Settings, reporter):
    """Replay and plot the worst completed run of each controller (largest max error)."""
    from flexarm_drake.study.animation_preview import animate_log
    from flexarm_drake.study.campaign import draw_scenario
    from flexarm_drake.study.campaign_runner import DrawRunner
    from flexarm_drake.study.plotting import plot_tracking

    files, worst = [], {}
    runner = None
    for controller, label in (("lqr", "TVLQR (clipped)"), ("mpc", "MPC")):
        rows = frame[(frame["controller"] == controller) & frame["max_error_norm"].notna()]
        if not len(rows):
            continue
        row = rows.loc[rows["max_error_norm"].idxmax()]
        index = int(row["draw"])
        reporter.detail(f"replaying the worst {label} run: draw {index}")
        runner = runner or DrawRunner(spec)
        draw = draw_scenario(spec, index)
        outcome, log = runner.outcome(controller, draw)
        entry: dict[str, Any] = {"draw": index, "max_error_norm": float(row["max_error_norm"])}
        entry["replay_equals_table"] = bool(outcome["max_error_norm"] == row["max_error_norm"])
        if log is not None:
            title = (
                f"Worst {label} run: draw {index}, mismatch {draw.mismatch:.0%}, "
                f"u in [{draw.u_bounds[0]:.1f}, {draw.u_bounds[1]:.1f}] N·m, "
                f"x0 level {draw.x0_level:.2f}"
            )
            files.append(
                plot_tracking(
                    log,
                    task_dir / f"worst_{controller}.png",
                    title=title,
                    u_bounds=draw.u_bounds,
                    label=label,
                )
            )
            if config.animate_worst:
                outputs = animate_log(
                    log,
                    task_dir,
                    f"worst_{controller}",
                    fps=config.fps,
                    title=title,
                    params=draw.plant_parameters(spec.reference.params),
                    preview=config.animation_previews,
                )
                files += [p for p in (outputs.gif, outputs.frames_png) if p is not None]
                if outputs.html is not None:
                    files.append(outputs.html.path)
                entry["animation_note"] = outputs.note
        worst[controller] = entry
    return files, worst


def run(
    out_dir: Path,
    *,
    params: ArmParameters,
    settings: SettingsLike = None,
    trajectory_settings: SettingsLike = None,
    resume_dir: StrPath | None = None,
    reporter: Progress | None = None,
) -> TaskResult:
    """Run the campaign and write ``task6/``.

    ``resume_dir`` holds the partial file of completed draws (the study passes a folder
    beside the output folder; None: ``out_dir/task6``).
    """
    import matplotlib

    matplotlib.use("Agg")
    from flexarm_drake.study.tasks.campaign_engine import dask_client, partial_path

    config = Task6Settings.from_mapping(settings)
    engine = engine_settings(config)
    reporter = reporter or silent()
    out_dir = Path(out_dir)
    task_dir = out_dir / "task6"
    if engine.kind == "remote":
        # Reach the scheduler first: a wrong address fails in seconds, before any work.
        with dask_client(engine) as client:
            reporter.detail(
                f"scheduler {engine.address}: {len(client.scheduler_info()['workers'])} workers"
            )
    _, reference = load_tracked_trajectory(
        out_dir, params=params, trajectory_settings=trajectory_settings, reporter=reporter
    )
    reference = tracked_part(reference, config.duration_s)
    spec = campaign_spec(config, reference)
    partial = partial_path(Path(resume_dir) if resume_dir else task_dir, spec)

    campaign = _run_with_progress(spec, engine, partial, config, reporter)
    frame = table_frame(campaign.rows)
    files = [write_table(frame, task_dir / "draws.parquet")]
    summary = summarize(frame, spec)
    criterion = spec.success
    files += _write_figures(frame, spec, task_dir)
    replay_files, worst = _replay_worst(spec, frame, task_dir, config, reporter)
    files += replay_files
    engine_summary = _engine_summary(campaign, engine)
    summary = {
        "settings": config.as_dict(),
        "campaign_key": spec.key,
        "draws": spec.draws,
        "mpc_draws": spec.mpc_draws,
        "reference": {
            "duration_s": reference.duration,
            "u_ref_range_nm": [float(reference.u_ref.min()), float(reference.u_ref.max())],
        },
        "success_criterion": dataclasses.asdict(criterion),
        **summary,
        "worst": worst,
        "engine": engine_summary,
    }
    files.append(write_json_atomic(task_dir / "summary.json", summary))
    files.append(write_text_atomic(task_dir / "summary.md", _summary_markdown(summary)))

    _retire_partial(partial)
    ok, status, key_metric = _outcome(frame, summary, spec, campaign, engine, engine_summary)
    return TaskResult(
        name="task6", ok=ok, status=status, key_metric=key_metric, files=tuple(files)
    )


def _retire_partial(partial: Path) -> None:
    """Remove the finished campaign's partial file, and its folder if nothing else is
    in it (flexarm deletes only what it wrote)."""
    partial.unlink(missing_ok=True)
    try:
        partial.parent.rmdir()
    except OSError:  # not empty (other campaigns' files, a user's), or already gone
        pass


def _engine_summary(campaign, engine) -> dict:
    """Timing and per-worker memory of the campaign (not part of the table)."""
    per_worker: dict[str, list[list[int]]] = {}
    for report in campaign.batches:
        entry = per_worker.setdefault(f"{report.worker} (pid {report.pid})", [])
        entry.append([len(report.indices), report.rss_bytes])
    memory = {}
    for name, entries in per_worker.items():
        rss = [value for _, value in entries]
        memory[name] = {
            "batches": len(entries),
            "draws": sum(count for count, _ in entries),
            "rss_first_batch_mb": rss[0] / 2**20,
            "rss_last_batch_mb": rss[-1] / 2**20,
            "rss_peak_mb": max(rss) / 2**20,
        }
    return {
        "kind": engine.kind,
        "address": engine.address,
        "workers": campaign.workers,
        "startup_s": campaign.startup_s,
        "compute_s": campaign.compute_s,
        "busy_s": campaign.busy_s,
        "overhead_fraction": campaign.overhead_fraction,
        "resumed_draws": campaign.resumed_draws,
        "batches_run": len(campaign.batches),
        "memory": memory,
    }


def _run_with_progress(spec, engine, partial, config: Task6Settings, reporter):
    """Run the campaign on ``engine`` with a progress bar; returns the engine's run."""
    from flexarm_drake.study.tasks.campaign_engine import run_campaign

    bar_holder = {}

    def on_start(total, resumed):
        if resumed:
            reporter.detail(f"resuming: {resumed} of {total} runs found in {partial.name}")
        where = engine.address if engine.kind == "remote" else engine.kind
        bar = reporter.bar(f"campaign ({where})", total=total, unit="runs")
        bar.__enter__()
        bar.update(resumed)
        bar_holder["bar"] = bar
        bar_holder["next_log"] = 0.1

    def on_batch(done, total, report, client):
        bar = bar_holder["bar"]
        bar.update(done)
        if not reporter.interactive and done / total >= bar_holder["next_log"]:
            reporter.detail(f"{done}/{total} runs ({bar.elapsed_s:.0f} s)")
            bar_holder["next_log"] = math.floor(done / total * 10 + 1) / 10

    try:
        campaign = run_campaign(
            spec,
            engine=engine,
            partial_file=partial,
            resume=config.resume,
            batch_draws=config.batch_draws,
            on_batch=on_batch,
            on_start=on_start,
        )
    finally:
        if "bar" in bar_holder:
            bar_holder["bar"].__exit__(None, None, None)
    return campaign


def _write_figures(frame, spec, task_dir) -> list:
    """The ECDFs of the errors and the success rates against tightness and mismatch."""
    from flexarm_drake.study.tasks.campaign_plots import plot_error_ecdfs, plot_success_against

    criterion = spec.success
    files = []
    files.append(
        plot_error_ecdfs(
            frame,
            task_dir / "error_ecdfs.png",
            criterion=criterion,
            title=(
                f"Tracking errors over {spec.draws} random draws "
                f"(MPC on the first {spec.mpc_draws})"
            ),
        )
    )
    files.append(
        plot_success_against(
            frame,
            "tightness",
            np.linspace(0.0, 1.0, BINS + 1),
            task_dir / "success_vs_tightness.png",
            xlabel=(
                f"bound tightness (0: margin {spec.u_margin_loose_nm:g} N·m around the "
                f"reference torque, 1: {spec.u_margin_tight_nm:g} N·m)"
            ),
            title="Success rate against the input bounds' tightness",
        )
    )
    files.append(
        plot_success_against(
            frame,
            "mismatch",
            np.linspace(0.0, max(spec.parameter_error_fraction, 1e-9), BINS + 1),
            task_dir / "success_vs_mismatch.png",
            xlabel="mismatch size: largest relative error of a plant parameter",
            title="Success rate against the model mismatch",
        )
    )
    return files


def _outcome(frame, summary, spec, campaign, engine, engine_summary):
    """(ok, status, key metric) of the task: ok unless every run failed."""
    failed = int((frame["status"] == "failed").sum())
    ok = failed < len(frame)
    lqr = summary["controllers"]["lqr"]
    key_metric = (
        f"TVLQR success {lqr['success_rate']:.1%} [{lqr['ci95'][0]:.1%}, {lqr['ci95'][1]:.1%}]"
    )
    if "mpc" in summary["controllers"]:
        mpc = summary["controllers"]["mpc"]
        key_metric += (
            f", MPC {mpc['success_rate']:.1%} [{mpc['ci95'][0]:.1%}, {mpc['ci95'][1]:.1%}]"
        )
    status = (
        f"{len(frame)} runs of {spec.draws} draws ({campaign.resumed_draws} resumed) on "
        f"{engine_summary['workers']} {engine.kind} workers"
    )
    if failed:
        status += f"; {failed} runs failed (reasons in draws.parquet)"
    if not ok:
        status = f"every run failed; first reason: {frame['reason'].iloc[0]}"
    return ok, status, key_metric
