"""Figures and tables of the tracking studies (TVLQR of Task 3, MPC of Task 4).

`plot_tracking` draws one closed-loop run against its reference, `plot_tracking_errors`
compares scenarios by ||x - x_ref||, `metrics_rows` and `metrics_markdown` tabulate
their metrics. Figures are drawn on the Agg canvas (`new_figure`) without pyplot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flexarm_drake.control.tracking_problem import TrackingLog
from flexarm_drake.io import StrPath, save_figure_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure

STATE_LABELS = (
    (r"$\theta_1$", "deg"),
    (r"$\theta_2$", "deg"),
    (r"$\dot\theta_1$", "deg/s"),
    (r"$\dot\theta_2$", "deg/s"),
)

_LINE_STYLES = ("-", "--", "-.", ":")
_ERROR_DECADES = 8
# A line of more samples than 4 x this is drawn from its envelope over this many
# buckets (a few buckets per pixel at the figures' width and dpi).
ENVELOPE_BUCKETS = 1500


def envelope(
    t: np.ndarray, y: np.ndarray, buckets: int = ENVELOPE_BUCKETS
) -> tuple[np.ndarray, np.ndarray]:
    """The samples of the line (t, y) that a plot of it shows: over each of ``buckets``
    runs of samples, the first, the smallest, the largest and the last, in time order (a
    run all NaN stays a gap). Drawn, it looks the same at the figures' resolution and
    costs matplotlib far less. At most 4 x ``buckets`` samples are returned unchanged."""
    t = np.asarray(t)
    y = np.asarray(y, dtype=float)
    count = y.shape[-1]
    if count <= 4 * buckets:
        return t, y
    size = -(-count // buckets)
    pad = size * buckets - count
    missing = np.isnan(y)
    low = np.pad(np.where(missing, np.inf, y), (0, pad), constant_values=np.inf)
    high = np.pad(np.where(missing, -np.inf, y), (0, pad), constant_values=-np.inf)
    starts = np.arange(buckets) * size
    lowest = starts + low.reshape(buckets, size).argmin(axis=1)
    highest = starts + high.reshape(buckets, size).argmax(axis=1)
    picks = np.unique(np.minimum(np.r_[starts, lowest, highest, starts + size - 1], count - 1))
    return t[picks], y[picks]


def new_figure(width: float, height: float, **options: Any) -> Figure:
    """A `matplotlib.figure.Figure` of ``width`` x ``height`` inches (``options``: more
    `Figure` arguments) with the Agg canvas attached: no pyplot, no backend switch, no
    leak."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), **options)
    FigureCanvasAgg(figure)
    return figure


def _check_log(log, name: str = "log") -> TrackingLog:
    if not isinstance(log, TrackingLog):
        raise ValueError(f"{name} must be a TrackingLog; got {type(log).__name__}")
    return log


def _check_logs(logs) -> Mapping[str, TrackingLog]:
    if not isinstance(logs, Mapping) or not logs:
        raise ValueError("logs must be a non-empty mapping of scenario name -> TrackingLog")
    for name, log in logs.items():
        _check_log(log, f"logs[{name!r}]")
    return logs


def plot_tracking(
    log: TrackingLog,
    path: StrPath,
    *,
    title: str,
    u_bounds: Sequence[float] | None = None,
    label: str = "LQR",
) -> Path:
    """Plot a run's states and torque against the reference and save it to ``path``.

    Angles in degrees, rates in deg/s; ``u_bounds`` (torque limits [N m]) are drawn as
    dashed lines, ``label`` names the controlled run ("LQR", "MPC") in the legend.
    Raises ValueError if ``log`` is not a TrackingLog.
    """
    log = _check_log(log)
    figure = new_figure(11.0, 8.5)
    grid = figure.add_gridspec(3, 2, height_ratios=(1.0, 1.0, 1.0))
    t = log.t
    noisy = not np.array_equal(log.x_meas, log.x)
    for index, (symbol, unit) in enumerate(STATE_LABELS):
        axis = figure.add_subplot(grid[index // 2, index % 2])
        if noisy:
            measured = envelope(t, np.degrees(log.x_meas[index]))
            axis.plot(*measured, color="0.6", lw=0.5, alpha=0.7, label="measured")
        axis.plot(*envelope(t, np.degrees(log.x[index])), color="C0", lw=1.3, label=label)
        reference = envelope(t, np.degrees(log.x_ref[index]))
        axis.plot(*reference, "--", color="C1", lw=1.1, label="reference")
        axis.set_ylabel(f"{symbol} [{unit}]")
        axis.grid(True, alpha=0.3)
        if index == 0:
            axis.legend(loc="best", fontsize="small")
    axis = figure.add_subplot(grid[2, :])
    axis.plot(*envelope(t, log.u[0]), color="C0", lw=1.3, label=f"{label} torque")
    axis.plot(*envelope(t, log.u_ref[0]), "--", color="C1", lw=1.1, label="reference torque")
    finite = [float(value) for value in u_bounds or () if math.isfinite(value)]
    for number, value in enumerate(finite):
        label_bound = None if number else "input bounds"
        axis.axhline(value, ls=(0, (4, 3)), color="C3", lw=1.0, label=label_bound)
    axis.set(xlabel="time [s]", ylabel="u [N m]")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="best", fontsize="small")
    figure.suptitle(title)
    return save_figure_atomic(figure, path)


def error_norm(log: TrackingLog) -> np.ndarray:
    """||x - x_ref|| at every logged sample, shape (TT,) (rad and rad/s mixed, as Q is)."""
    return np.linalg.norm(log.error, axis=0)


def plot_tracking_errors(logs: Mapping[str, TrackingLog], path: StrPath, *, title: str) -> Path:
    """Plot ||x - x_ref|| of every scenario on a log scale and save it to ``path``.

    ``logs`` holds the runs by scenario name (legend entries, in order); a run that
    tracks exactly throughout is noted in its legend entry. The axis spans at most 8
    decades below the largest error. Raises ValueError if ``logs`` is empty or holds
    something that is not a TrackingLog.
    """
    logs = _check_logs(logs)
    figure = new_figure(10.0, 5.0)
    axis = figure.add_subplot(1, 1, 1)
    smallest, largest = math.inf, 0.0
    for index, (name, log) in enumerate(logs.items()):
        norm = error_norm(log)
        positive = norm > 0.0
        legend = name if np.any(positive) else f"{name} (error exactly 0)"
        if np.any(positive):
            smallest = min(smallest, float(np.min(norm[positive])))
            largest = max(largest, float(np.max(norm)))
        axis.semilogy(
            *envelope(log.t, np.where(positive, norm, np.nan)),
            color=f"C{index % 10}",
            ls=_LINE_STYLES[index % len(_LINE_STYLES)],
            lw=1.1,
            label=legend,
        )
    if largest > 0.0:
        # Rounding-level errors (a run that leaves the reference only later) would
        # stretch the axis over many empty decades; show at most _ERROR_DECADES.
        axis.set_ylim(bottom=max(smallest, largest * 10.0**-_ERROR_DECADES) / 2.0)
    axis.set(xlabel="time [s]", ylabel=r"$\|x - x_{ref}\|$ [rad, rad/s]", title=title)
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="best", fontsize="small")
    return save_figure_atomic(figure, path)


def metrics_rows(logs: Mapping[str, TrackingLog]) -> list[dict]:
    """One table row per run: its scenario name and its tracking metrics (angles and
    rates in degrees; norms in rad and rad/s mixed). Raises ValueError as
    `plot_tracking_errors`."""
    logs = _check_logs(logs)
    rows = []
    for name, log in logs.items():
        m = log.metrics
        row = {"scenario": str(name), "initial_error_norm": m.initial_error_norm}
        row |= {"final_error_norm": m.final_error_norm, "max_error_norm": m.max_error_norm}
        for kind in ("max", "rms", "final"):
            degrees = np.degrees(getattr(m, f"state_{kind}_error"))
            row |= {f"{kind}_error_theta{i + 1}_deg": float(degrees[i]) for i in (0, 1)}
        max_deg = np.degrees(m.state_max_error)
        row |= {f"max_error_theta{i - 1}_dot_deg_s": float(max_deg[i]) for i in (2, 3)}
        row |= {"input_rms_error_nm": m.input_rms_error, "input_max_abs_nm": m.input_max_abs}
        rows.append(row | {"wall_time_s": float(log.wall_time_s)})
    return rows


def _format_cell(value) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return str(value).replace("|", "\\|")
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    return "0" if value == 0.0 else f"{value:.3g}"


def metrics_markdown(rows: Sequence[Mapping], columns: Sequence[str] | None = None) -> str:
    """Render table rows (from `metrics_rows`, possibly with extra keys) as markdown.

    ``columns`` defaults to the rows' keys in order of first appearance; a row without
    a column shows an empty cell. Numbers with 3 significant digits. Raises ValueError
    if ``rows`` is empty or a row is not a mapping.
    """
    if not rows or any(not isinstance(row, Mapping) for row in rows):
        raise ValueError("rows must be a non-empty sequence of mappings")
    if columns is None:
        columns = list(dict.fromkeys(key for row in rows for key in row))
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = [_format_cell(row[key]) if key in row else "" for key in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
