"""Task 5's animation files: the Meshcat page and a lightweight matplotlib preview.

`animate_log` writes, for a logged run, the Meshcat recording (`record_animation`) and
its preview (`write_preview`): a looping GIF with blitted frames and a still PNG of
three frames (the report's figures 6.1-6.3); the preview alone when Meshcat cannot start.
"""

from __future__ import annotations

import dataclasses
import io
import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_positive
from flexarm_drake.control.tracking_problem import TrackingLog
from flexarm_drake.diagrams.animation import (
    DEFAULT_FPS,
    RecordingSummary,
    check_log_arrays,
    interpolate_states,
    record_animation,
)
from flexarm_drake.io import StrPath, save_figure_atomic, write_bytes_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.plotting import new_figure
from flexarm_drake.study.settings import gif_frame_delay_cs
from flexarm_drake.systems.visualization import (
    MeshcatUnavailableError,
    ViewBox,
    arm_points,
    tip_positions,
    workspace_box,
)

DEFAULT_PREVIEW_FPS = 10.0
DEFAULT_PREVIEW_SPEEDUP = 2.0
# The GIF: width, margins around the axes (left, right, bottom, top) and dpi; its
# height follows from the framed box at equal aspect.
GIF_WIDTH_PX = 360
GIF_MARGINS_PX = (48, 10, 36, 22)
GIF_DPI = 70
# The stills: figure width, margins around the axes (left, right, bottom, top, top
# with a title) and the gap between the panels, in inches.
STILLS_WIDTH_IN = 12.0
STILLS_MARGINS_IN = (0.6, 0.12, 0.5, 0.35, 0.7)
STILLS_GAP_IN = 0.6
# The GIF's tip path: at most this many samples (a 360 px image shows no more).
PREVIEW_PATH_POINTS = 2000
# The GIF's clock: font size [pt] and inset from the axes' top right corner [px].
CLOCK_POINTS = 10.0
CLOCK_INSET_PX = 4


@dataclasses.dataclass(frozen=True)
class AnimationOutputs:
    """Files written by `animate_log`; ``html`` is None when Meshcat was unavailable,
    and ``note`` then says why."""

    html: RecordingSummary | None
    gif: Path | None
    frames_png: Path | None
    note: str


def preview_frame_times(t: ArrayLike, preview_fps: float, speedup: float) -> np.ndarray:
    """Simulated times [s] of the GIF preview's frames for sample times ``t``: one every
    ``speedup / preview_fps`` seconds from ``t[0]`` to ``t[-1]``, so that the GIF,
    played at ``preview_fps``, runs ``speedup`` times faster than the simulation."""
    t = np.asarray(t, dtype=float).reshape(-1)
    step = speedup / preview_fps
    count = int(math.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    return t[0] + step * np.arange(count)


def _layout(box: ViewBox, width, margins, panels: int = 1, gap: float = 0.0, pixels=False):
    """Figure size (``width``, height) and `Figure.subplots_adjust` margins that give
    ``panels`` axes side by side ``box``'s aspect; ``margins`` (left, right, bottom, top)
    and ``gap`` are in the unit of ``width`` (``pixels``: a whole height)."""
    left, right, bottom, top = margins
    axes_width = (width - left - right - (panels - 1) * gap) / panels
    axes_height = axes_width * box.height / box.width
    height = bottom + top + (round(axes_height) if pixels else axes_height)
    adjust = dict(left=left / width, right=1.0 - right / width)
    adjust |= dict(bottom=bottom / height, top=1.0 - top / height)
    if panels > 1:
        adjust["wspace"] = gap / axes_width
    return (width, height), adjust


def gif_layout(box: ViewBox) -> tuple[tuple[int, int], dict]:
    """Size (width, height) [px] of the GIF preview framing ``box``, and the figure
    margins (`Figure.subplots_adjust` arguments) that give its axes ``box``'s aspect."""
    return _layout(box, GIF_WIDTH_PX, GIF_MARGINS_PX, pixels=True)


def _setup_preview_axis(axis, box: ViewBox) -> None:
    axis.set(xlim=(box.xmin, box.xmax), ylim=(box.zmin, box.zmax), aspect="equal")
    axis.set(xlabel="x [m]", ylabel="z [m]")
    axis.grid(True, alpha=0.3)


def write_preview(
    t: ArrayLike,
    x: ArrayLike,
    x_ref: ArrayLike | None = None,
    *,
    gif_path: StrPath,
    frames_png_path: StrPath,
    params: ArmParameters | None = None,
    preview_fps: float = DEFAULT_PREVIEW_FPS,
    speedup: float = DEFAULT_PREVIEW_SPEEDUP,
    title: str = "",
) -> tuple[Path, Path]:
    """Draw the motion with matplotlib: a looping GIF and a still PNG of three frames.

    ``t``, ``x``, ``x_ref`` are as for `record_animation`, ``params`` the geometry (None:
    set 3). The GIF, ``preview_fps`` frames per second (100 / n for a whole n >= 2),
    plays ``speedup`` times faster than simulated time (`preview_frame_times`), each
    frame with the clock; the stills show the arm, its tip path so far and the
    reference ghost at three times; ``title`` is drawn above both. Returns their paths.

    Raises
    ------
    ValueError
        On bad arrays (as `check_log_arrays`), frame rate or speedup.
    """
    t, x, x_ref = check_log_arrays(t, x, x_ref)
    delay_cs = gif_frame_delay_cs(preview_fps)
    check_positive(speedup, "speedup", "a positive playback speed")
    p = params or ArmParameters()
    frames_png = _write_still(t, x, x_ref, frames_png_path, p, title)
    frame_times = preview_frame_times(t, preview_fps, speedup)
    frames = _render_gif_frames(t, x, x_ref, frame_times, p, title)
    return write_bytes_atomic(gif_path, _encode_gif(frames, delay_cs)), frames_png


def _write_still(t, x, x_ref, path, p: ArmParameters, title: str) -> Path:
    """The stills: early, middle and late in the run."""
    still_times = np.array([t[0] + fraction * (t[-1] - t[0]) for fraction in (0.05, 0.45, 0.85)])
    tip = tip_positions(x, p)
    arms = arm_points(interpolate_states(x, t, still_times), p)
    ghosts = None if x_ref is None else arm_points(interpolate_states(x_ref, t, still_times), p)
    box = workspace_box(p, x, x_ref)
    left, right, bottom, top, top_with_title = STILLS_MARGINS_IN
    margins = (left, right, bottom, top_with_title if title else top)
    size, adjust = _layout(box, STILLS_WIDTH_IN, margins, panels=3, gap=STILLS_GAP_IN)
    figure = new_figure(*size)
    axes = figure.subplots(1, 3)
    for index, (axis, time) in enumerate(zip(axes, still_times)):
        _setup_preview_axis(axis, box)
        seen = int(np.searchsorted(t, time, side="right"))
        axis.plot(tip[0, :seen], tip[2, :seen], color="tab:green", lw=0.8, label="tip path")
        if ghosts is not None:
            axis.plot(
                *ghosts[..., index], "-o", color="tab:orange", alpha=0.4, lw=6, label="reference"
            )
        axis.plot(*arms[..., index], "-o", color="tab:blue", lw=4, label="arm")
        axis.set_title(f"t = {time - t[0]:.2f} s")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        figure.suptitle(title)
    # Fixed margins and one draw: a tight layout or bbox_inches="tight" costs a draw more.
    figure.subplots_adjust(**adjust)
    return save_figure_atomic(figure, path, bbox_inches=None)


def _render_gif_frames(t, x, x_ref, frame_times, p: ArmParameters, title: str):
    """The GIF's frames as RGB PIL images, drawn by blitting on an Agg canvas."""
    from matplotlib import font_manager
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image, ImageDraw, ImageFont

    box = workspace_box(p, x, x_ref)
    (width_px, height_px), margins = gif_layout(box)
    figure = new_figure(width_px / GIF_DPI, height_px / GIF_DPI, dpi=GIF_DPI)
    canvas = figure.canvas
    assert isinstance(canvas, FigureCanvasAgg)  # new_figure's
    axis = figure.subplots()
    _setup_preview_axis(axis, box)
    if title:
        figure.text(0.02, 0.985, title, ha="left", va="top", fontsize=8)
    # Animated artists are left out of canvas.draw(): that draw is the background.
    (path_line,) = axis.plot([], [], color="tab:green", lw=0.8, animated=True)
    moving = []
    if x_ref is not None:
        (ghost,) = axis.plot([], [], "-o", color="tab:orange", alpha=0.4, lw=6, animated=True)
        moving.append((ghost, arm_points(interpolate_states(x_ref, t, frame_times), p)))
    (arm,) = axis.plot([], [], "-o", color="tab:blue", lw=4, animated=True)
    moving.append((arm, arm_points(interpolate_states(x, t, frame_times), p)))
    figure.subplots_adjust(**margins)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)
    width, height = canvas.get_width_height()
    # The clock is written by Pillow in matplotlib's font, in the axes' top right
    # corner: matplotlib's text layout would take half of each frame's time.
    font = ImageFont.truetype(
        font_manager.findfont(font_manager.FontProperties()), round(CLOCK_POINTS * GIF_DPI / 72)
    )
    extent = axis.get_window_extent()
    clock_anchor = (extent.x1 - CLOCK_INSET_PX, height - extent.y1 + CLOCK_INSET_PX)
    stride = max(1, math.ceil(t.size / PREVIEW_PATH_POINTS))
    tip = tip_positions(x[:, ::stride], p)
    seen = np.searchsorted(t[::stride], frame_times, side="right")
    frames = []
    for index, time in enumerate(frame_times):
        canvas.restore_region(background)
        path_line.set_data(tip[0, : seen[index]], tip[2, : seen[index]])
        axis.draw_artist(path_line)
        for line, points in moving:
            line.set_data(points[0, :, index], points[1, :, index])
            axis.draw_artist(line)
        rgba = Image.frombuffer("RGBA", (width, height), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        frame = rgba.convert("RGB")
        ImageDraw.Draw(frame).text(
            clock_anchor, f"t = {time - t[0]:5.2f} s", fill=(0, 0, 0), font=font, anchor="ra"
        )
        frames.append(frame)
    return frames


def _encode_gif(frames, delay_cs: int) -> bytes:
    """GIF bytes of RGB PIL images, ``delay_cs`` per frame, looping."""
    from PIL import Image

    # Pillow's fast octree quantizer: a palette per frame, without dithering (flat
    # colours), in a fraction of the time of its default median cut.
    indexed = [
        frame.quantize(method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        for frame in frames
    ]
    buffer = io.BytesIO()
    options = {"save_all": True, "append_images": indexed[1:], "duration": 10 * delay_cs}
    indexed[0].save(buffer, format="GIF", loop=0, **options)
    return buffer.getvalue()


def animate_log(
    log: TrackingLog,
    out_dir: StrPath,
    name: str,
    *,
    params: ArmParameters | None = None,
    fps: float = DEFAULT_FPS,
    title: str = "",
    port: int | None = None,
    preview: bool = True,
    preview_fps: float = DEFAULT_PREVIEW_FPS,
    preview_speedup: float = DEFAULT_PREVIEW_SPEEDUP,
) -> AnimationOutputs:
    """Write ``{name}.html`` (Meshcat) and the preview ``{name}.gif``, ``{name}_frames.png``.

    ``log`` is a TrackingLog (or any object with arrays ``t`` (TT,), ``x`` and ``x_ref``
    (4, TT)); the files go to ``out_dir``. ``params``, ``fps`` and ``port`` are as for
    `record_animation`; ``title``, ``preview_fps`` and ``preview_speedup`` as for
    `write_preview`. The preview is written with ``preview`` or when Meshcat cannot
    start; then ``html`` is None and ``note`` says why.

    Raises
    ------
    ValueError
        On bad arrays, frame rates or speedup.
    """
    out_dir = Path(out_dir)

    def write_files() -> tuple[Path, Path]:
        return write_preview(
            log.t,
            log.x,
            log.x_ref,
            gif_path=out_dir / f"{name}.gif",
            frames_png_path=out_dir / f"{name}_frames.png",
            params=params,
            preview_fps=preview_fps,
            speedup=preview_speedup,
            title=title,
        )

    gif, frames_png = write_files() if preview else (None, None)
    note = ""
    try:
        html_path = out_dir / f"{name}.html"
        html = record_animation(
            log.t, log.x, log.x_ref, html_path=html_path, params=params, fps=fps, port=port
        )
    except MeshcatUnavailableError as error:
        html = None
        note = f"{error}; wrote the matplotlib preview only"
        if not preview:
            gif, frames_png = write_files()
    return AnimationOutputs(html=html, gif=gif, frames_png=frames_png, note=note)
