"""Task 5: animations of a tracking run, as Meshcat HTML and a lightweight preview.

`record_animation` replays logged states through a small diagram

    TrajectorySource(x) ----------> add_arm_visualization -> SceneGraph -> MeshcatVisualizer
    TrajectorySource(x_ref) -(ghost)-^

records Meshcat's animation at a chosen frame rate of simulation time (not one frame
per 1 ms step) and saves `Meshcat.StaticHtml()`: one self-contained page that plays
offline with Meshcat's animation controls. Replaying the log, rather than re-running
the controller, keeps the animation exactly the motion that was logged and costs only
one visualizer publish per frame.

`record_tracking_run` records instead while a tracking diagram simulates: the arm in
Meshcat is posed from the simulated FlexibleArm's "state" output, the ghost from the
diagram's reference source (`flexarm_drake.diagrams.tracking.build_tracking_diagram` with a
Meshcat);
`animate_tracking_run` adds the preview. (Task 5 uses `animate_log`: see the caveat in
`record_tracking_run`.)

`write_preview` draws the same motion with matplotlib: a short GIF and a still PNG of
three frames (the report's figures 6.1-6.3). The GIF plays at a preview frame
rate (10 fps by default, twice as fast as the simulation: `preview_frame_times`), well
below the HTML's; its frames are blitted (only the moving lines are drawn per frame,
on a copy of the axes) and share one palette, so that a 26 s run takes well under a
second to encode. `animate_log` records and previews a
TrackingLog-like object (anything with arrays ``t``, ``x`` and ``x_ref``), falling back
to the preview alone, and saying so, when Meshcat cannot start.
"""

from __future__ import annotations

import dataclasses
import gc
import io
import math
import weakref
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from flexarm_drake.checks import check_positive
from flexarm_drake.control.tracking_problem import as_tracking_reference
from flexarm_drake.io import save_figure_atomic, write_bytes_atomic, write_text_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.visualization import (
    MeshcatUnavailableError,
    ViewBox,
    add_arm_visualization,
    draw_tip_path,
    open_meshcat,
    set_side_view,
    tip_positions,
    workspace_box,
)

DEFAULT_FPS = 50.0
# The GIF preview: frames per second (100 / n: GIF delays are whole centiseconds), its
# playback speed relative to simulated time, its width and its margins around the axes
# (left, right, bottom, top); its height follows from the framed box at equal aspect.
DEFAULT_PREVIEW_FPS = 10.0
DEFAULT_PREVIEW_SPEEDUP = 2.0
GIF_WIDTH_PX = 360
GIF_MARGINS_PX = (48, 10, 36, 22)
GIF_DPI = 70
# The stills: figure width, margins around the axes (left, right, bottom, top, top
# with a title) and the gap between the panels, in inches.
STILLS_WIDTH_IN = 12.0
STILLS_MARGINS_IN = (0.6, 0.12, 0.5, 0.35, 0.7)
STILLS_GAP_IN = 0.6
PREVIEW_PATH_POINTS = 2000
CLOCK_POINTS = 10.0
CLOCK_INSET_PX = 4
# Frame rate of a recording made while a diagram simulates: a power of two (see
# `record_tracking_run`).
LIVE_FPS = 32.0
GHOST_PATH_RGBA = (0.95, 0.55, 0.1, 0.8)


@dataclasses.dataclass(frozen=True)
class RecordingSummary:
    """What `record_animation` wrote.

    Attributes
    ----------
    path : Path
        The HTML file.
    frames : int
        Number of recorded animation frames.
    fps : float
        Frames per second of simulation time.
    duration_s : float
        Simulated time covered [s].
    bytes : int
        Size of the HTML file.
    """

    path: Path
    frames: int
    fps: float
    duration_s: float
    bytes: int


@dataclasses.dataclass(frozen=True)
class AnimationOutputs:
    """Files written by `animate_log`; ``html`` is None when Meshcat was unavailable,
    and ``note`` then says why."""

    html: RecordingSummary | None
    gif: Path
    frames_png: Path
    note: str


def _check_log_arrays(t, x, x_ref):
    t = np.asarray(t, dtype=float).reshape(-1)
    x = np.asarray(x, dtype=float)
    if t.size < 2 or np.any(np.diff(t) <= 0.0):
        raise ValueError("t must hold at least two strictly increasing times")
    if x.shape != (4, t.size):
        raise ValueError(f"x must have shape (4, {t.size}) to match t; got {x.shape}")
    if x_ref is not None:
        x_ref = np.asarray(x_ref, dtype=float)
        if x_ref.shape != x.shape:
            raise ValueError(f"x_ref must have the shape of x, {x.shape}; got {x_ref.shape}")
    if not np.all(np.isfinite(x)) or (x_ref is not None and not np.all(np.isfinite(x_ref))):
        raise ValueError("x and x_ref must be finite")
    return t, x, x_ref


def expected_frame_count(duration_s: float, fps: float) -> int:
    """Frames Meshcat records for ``duration_s`` at ``fps``: one at t = 0 and one per period."""
    return int(math.floor(duration_s * fps + 1e-9)) + 1


def frame_time(frame: int, fps: float) -> float:
    """The smallest time t >= frame / fps that Meshcat files under ``frame``."""
    time = frame / fps
    while math.floor(time * fps) < frame:
        time = math.nextafter(time, math.inf)
    return time


def record_animation(
    t,
    x,
    x_ref=None,
    *,
    html_path,
    params: ArmParameters | None = None,
    fps: float = DEFAULT_FPS,
    show_tip_path: bool = True,
    port: int | None = None,
) -> RecordingSummary:
    """Record the logged motion in Meshcat and save it as self-contained HTML.

    Parameters
    ----------
    t : array_like, shape (TT,)
        Sample times of the log [s], increasing.
    x : array_like, shape (4, TT)
        Logged states of the arm.
    x_ref : array_like, shape (4, TT), optional
        Reference states, drawn as the translucent ghost arm.
    html_path : path
        Where the HTML goes (written atomically).
    params : ArmParameters, optional
        Geometry; None means set 3.
    fps : float
        Frames per second of simulation time.
    show_tip_path : bool
        Draw the path of the arm's tip (and of the reference's) as lines.
    port : int, optional
        Meshcat port; None takes the first free one from 7000.

    Returns
    -------
    RecordingSummary

    Raises
    ------
    MeshcatUnavailableError
        If Meshcat's server cannot start.
    ValueError
        On arrays of the wrong shape or non-increasing times.
    """
    t, x, x_ref = _check_log_arrays(t, x, x_ref)
    check_positive(fps, "fps", "a positive frame rate")
    html, frames, server = _record_html(t, x, x_ref, params, fps, show_tip_path, port)
    # Nothing outside refers to the Meshcat server now, but the diagram's systems and
    # ports hold reference cycles (pydrake's keep-alive links): collecting them shuts
    # the server down, so that no port stays open after the run. They are young, and a
    # collection of the youngest generation takes milliseconds where a full one takes
    # 0.15 s in a study's process; the full one is the fallback.
    gc.collect(0)
    if server() is not None:
        gc.collect()
    path = write_text_atomic(html_path, html)
    return RecordingSummary(
        path=path,
        frames=frames,
        fps=float(fps),
        duration_s=float(t[-1] - t[0]),
        bytes=path.stat().st_size,
    )


def _record_html(t, x, x_ref, params, fps, show_tip_path, port):
    duration = float(t[-1] - t[0])
    frames = expected_frame_count(duration, fps)
    # The log interpolated linearly at the frame times k / fps (and at its end), held
    # to first order between them: Meshcat's poses are those of the log at k / fps, and
    # the trajectories have a knot per frame rather than per 1 ms sample.
    knots = np.arange(frames) / fps
    if knots[-1] < duration:
        knots = np.append(knots, duration)

    def source(signal):
        values = _states_at(signal, t - t[0], knots)
        return TrajectorySource(PiecewisePolynomial.FirstOrderHold(knots, values))

    meshcat = open_meshcat(port)
    builder = DiagramBuilder()
    arm_source = builder.AddNamedSystem("logged_state", source(x))
    reference_port = None
    if x_ref is not None:
        reference_source = builder.AddNamedSystem("reference_state", source(x_ref))
        reference_port = reference_source.get_output_port()
    visualization = add_arm_visualization(
        builder,
        meshcat,
        arm_source.get_output_port(),
        reference_port,
        params=params,
        publish_period=1.0 / fps,
    )
    diagram = builder.Build()
    set_side_view(meshcat, params, workspace_box(params, x, x_ref))
    if show_tip_path:
        draw_tip_path(meshcat, x, params, path="tip_path/arm")
        if x_ref is not None:
            draw_tip_path(meshcat, x_ref, params, path="tip_path/reference", rgba=GHOST_PATH_RGBA)
    # One forced publish per frame, at a time whose frame index Meshcat computes as k:
    # Meshcat files a pose under frame floor(t * fps), and k / fps in floating point can
    # fall just below k / fps exactly (periodic publishing then drops frames). Nudging
    # the time up by ulps keeps the recorded pose equal to the state at k / fps to ~1e-16.
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = simulator.get_mutable_context()
    visualization.visualizer.StartRecording(set_transforms_while_recording=False)
    for frame in range(frames):
        context.SetTime(frame_time(frame, fps))
        diagram.ForcedPublish(context)
    visualization.visualizer.StopRecording()
    visualization.visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    return html, frames, weakref.ref(meshcat)


def preview_frame_times(t, preview_fps: float, speedup: float) -> np.ndarray:
    """Simulated times [s] of the GIF preview's frames for sample times ``t``.

    One frame every ``speedup / preview_fps`` seconds of simulated time from ``t[0]``,
    up to ``t[-1]``, so that the GIF, played at ``preview_fps``, runs ``speedup``
    times faster than the simulation.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    step = speedup / preview_fps
    count = int(math.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    return t[0] + step * np.arange(count)


def gif_frame_delay_cs(preview_fps: float) -> int:
    """The GIF frame delay [1/100 s] that plays at ``preview_fps`` frames per second.

    GIF89a stores frame delays in whole centiseconds, so only 100 / n frames per second
    (n = 2, 3, 4, ...: 50, 33.3, 25, 20, 12.5, 10, ...) play at the rate asked for;
    browsers show delays under 2 cs as 10 cs.

    Raises
    ------
    ValueError
        If 100 / ``preview_fps`` is not a whole number of at least 2.
    """
    delay = 100.0 / preview_fps if math.isfinite(preview_fps) and preview_fps > 0.0 else 0.0
    if round(delay) < 2 or abs(delay - round(delay)) > 1e-9 * delay:
        raise ValueError(
            "preview_fps must be 100 / n frames per second for a whole n >= 2 (GIF delays "
            f"are whole centiseconds: 50, 25, 20, 12.5, 10, ...); got {preview_fps!r}"
        )
    return round(delay)


def _check_preview_rate(preview_fps: float, speedup: float) -> int:
    delay = gif_frame_delay_cs(preview_fps)
    check_positive(speedup, "speedup", "a positive playback speed")
    return delay


def _arm_points(states, p: ArmParameters):
    """x and z [m] of the shoulder, elbow and tip for states (4,) or (4, N): (2, 3[, N])."""
    theta1, absolute2 = states[0], states[0] + states[1]
    elbow_x, elbow_z = p.l1 * np.sin(theta1), -p.l1 * np.cos(theta1)
    tip_x, tip_z = elbow_x + p.l2 * np.sin(absolute2), elbow_z - p.l2 * np.cos(absolute2)
    zero = np.zeros_like(elbow_x)
    return np.array([[zero, elbow_x, tip_x], [zero, elbow_z, tip_z]])


def _states_at(signal, t, times) -> np.ndarray:
    """Linear interpolation of ``signal`` (4, TT) at ``times``: (4, len(times))."""
    return np.array([np.interp(times, t, row) for row in signal])


def gif_layout(box: ViewBox) -> tuple[tuple[int, int], dict]:
    """Size (width, height) [px] of the GIF preview framing ``box``, and the figure
    margins (`Figure.subplots_adjust` arguments) that give its axes ``box``'s aspect."""
    left, right, bottom, top = GIF_MARGINS_PX
    axes_width = GIF_WIDTH_PX - left - right
    height = bottom + top + round(axes_width * box.height / box.width)
    margins = dict(
        left=left / GIF_WIDTH_PX,
        right=1.0 - right / GIF_WIDTH_PX,
        bottom=bottom / height,
        top=1.0 - top / height,
    )
    return (GIF_WIDTH_PX, height), margins


def _stills_layout(box: ViewBox, title: bool) -> tuple[tuple[float, float], dict]:
    """Figure size [in] and margins of the three stills, each axes of ``box``'s aspect."""
    left, right, bottom, top, top_with_title = STILLS_MARGINS_IN
    top = top_with_title if title else top
    axes_width = (STILLS_WIDTH_IN - left - right - 2 * STILLS_GAP_IN) / 3
    height = bottom + top + axes_width * box.height / box.width
    margins = dict(
        left=left / STILLS_WIDTH_IN,
        right=1.0 - right / STILLS_WIDTH_IN,
        bottom=bottom / height,
        top=1.0 - top / height,
        wspace=STILLS_GAP_IN / axes_width,
    )
    return (STILLS_WIDTH_IN, height), margins


def _setup_preview_axis(axis, box: ViewBox) -> None:
    axis.set_xlim(box.xmin, box.xmax)
    axis.set_ylim(box.zmin, box.zmax)
    axis.set_aspect("equal")
    axis.set_xlabel("x [m]")
    axis.set_ylabel("z [m]")
    axis.grid(True, alpha=0.3)


def write_preview(
    t,
    x,
    x_ref=None,
    *,
    gif_path,
    frames_png_path,
    params: ArmParameters | None = None,
    preview_fps: float = DEFAULT_PREVIEW_FPS,
    speedup: float = DEFAULT_PREVIEW_SPEEDUP,
    still_times=None,
    title: str = "",
) -> tuple[Path, Path]:
    """Draw the motion with matplotlib: a GIF and a still PNG of three frames.

    Parameters
    ----------
    t, x, x_ref
        As for `record_animation`.
    gif_path, frames_png_path : path
        Output files (written atomically).
    params : ArmParameters, optional
    preview_fps : float
        Frames per second of the GIF: 100 / n for a whole n >= 2 (see
        `gif_frame_delay_cs`).
    speedup : float
        Playback speed of the GIF relative to simulated time.
    still_times : sequence of 3 floats, optional
        Times [s] of the three stills; default: early, middle and late in the run.
    title : str
        Title drawn above the stills and the GIF.

    Returns
    -------
    gif, frames_png : Path

    Raises
    ------
    ValueError
        On bad arrays (as `record_animation`), frame rate or speedup.
    """
    frames_png = write_preview_still(
        t, x, x_ref, path=frames_png_path, params=params, still_times=still_times, title=title
    )
    gif = write_preview_gif(
        t,
        x,
        x_ref,
        path=gif_path,
        params=params,
        preview_fps=preview_fps,
        speedup=speedup,
        title=title,
    )
    return gif, frames_png


def write_preview_still(
    t, x, x_ref=None, *, path, params=None, still_times=None, title: str = ""
) -> Path:
    """Three stills of the arm, its tip path so far and the reference ghost, in one PNG.

    Parameters are those of `write_preview` (``path`` is the PNG); returns the path.
    """
    # A Figure of its own canvas, not pyplot's: no global backend or figure state.
    from matplotlib.figure import Figure

    t, x, x_ref = _check_log_arrays(t, x, x_ref)
    p = params or ArmParameters()
    if still_times is None:
        still_times = [t[0] + fraction * (t[-1] - t[0]) for fraction in (0.05, 0.45, 0.85)]
    still_times = np.asarray(still_times, dtype=float)
    tip = tip_positions(x, p)
    arms = _arm_points(_states_at(x, t, still_times), p)
    ghosts = _arm_points(_states_at(x_ref, t, still_times), p) if x_ref is not None else None
    box = workspace_box(p, x, x_ref)
    size, margins = _stills_layout(box, bool(title))
    figure = Figure(figsize=size)
    axes = figure.subplots(1, 3)
    for index, (axis, time) in enumerate(zip(axes, still_times)):
        _setup_preview_axis(axis, box)
        seen = int(np.searchsorted(t, time, side="right"))
        axis.plot(tip[0, :seen], tip[2, :seen], color="tab:green", lw=0.8, label="tip path")
        if ghosts is not None:
            axis.plot(
                *ghosts[..., index],
                "-o",
                color="tab:orange",
                alpha=0.4,
                lw=6,
                label="reference",
            )
        axis.plot(*arms[..., index], "-o", color="tab:blue", lw=4, label="arm")
        axis.set_title(f"t = {time - t[0]:.2f} s")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        figure.suptitle(title)
    # Fixed margins and one draw: a tight layout or bbox_inches="tight" costs a draw more.
    figure.subplots_adjust(**margins)
    return save_figure_atomic(figure, path, bbox_inches=None)


def write_preview_gif(
    t,
    x,
    x_ref=None,
    *,
    path,
    params: ArmParameters | None = None,
    preview_fps: float = DEFAULT_PREVIEW_FPS,
    speedup: float = DEFAULT_PREVIEW_SPEEDUP,
    title: str = "",
) -> Path:
    """A looping GIF of the arm, its tip path and the reference ghost.

    One frame per `preview_frame_times` (``speedup / preview_fps`` s of simulated time
    apart), each showing the clock; ``GIF_WIDTH_PX`` (360) pixels wide, as high as
    `gif_layout` makes it for the framed `workspace_box`. Only what
    moves is drawn per frame: the axes, grid and title are rendered once and restored
    from a copy (matplotlib's blitting), the clock is written by Pillow, and every frame
    maps to one palette taken from a sample of the frames.

    Parameters are those of `write_preview` (``path`` is the GIF); returns the path.
    """
    t, x, x_ref = _check_log_arrays(t, x, x_ref)
    delay_cs = _check_preview_rate(preview_fps, speedup)
    p = params or ArmParameters()
    frame_times = preview_frame_times(t, preview_fps, speedup)
    frames = _render_gif_frames(t, x, x_ref, frame_times, p, title)
    return write_bytes_atomic(path, _encode_gif(frames, delay_cs))


def _render_gif_frames(t, x, x_ref, frame_times, p: ArmParameters, title: str):
    """The GIF's frames as RGB PIL images, drawn by blitting on an Agg canvas."""
    from matplotlib import font_manager
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image, ImageDraw, ImageFont

    box = workspace_box(p, x, x_ref)
    (width_px, height_px), margins = gif_layout(box)
    figure = Figure(figsize=(width_px / GIF_DPI, height_px / GIF_DPI), dpi=GIF_DPI)
    canvas = FigureCanvasAgg(figure)
    axis = figure.subplots()
    _setup_preview_axis(axis, box)
    if title:
        figure.text(0.02, 0.985, title, ha="left", va="top", fontsize=8)
    # Animated artists are left out of canvas.draw(): that draw is the background.
    (path_line,) = axis.plot([], [], color="tab:green", lw=0.8, animated=True)
    moving = []
    if x_ref is not None:
        (ghost,) = axis.plot([], [], "-o", color="tab:orange", alpha=0.4, lw=6, animated=True)
        moving.append((ghost, _arm_points(_states_at(x_ref, t, frame_times), p)))
    (arm,) = axis.plot([], [], "-o", color="tab:blue", lw=4, animated=True)
    moving.append((arm, _arm_points(_states_at(x, t, frame_times), p)))
    figure.subplots_adjust(**margins)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)
    width, height = canvas.get_width_height()
    # The clock is written by Pillow in matplotlib's font, in the axes' top right corner:
    # matplotlib's text layout would take half of each frame's time.
    font = ImageFont.truetype(
        font_manager.findfont(font_manager.FontProperties()), round(CLOCK_POINTS * GIF_DPI / 72)
    )
    box = axis.get_window_extent()
    clock_anchor = (box.x1 - CLOCK_INSET_PX, height - box.y1 + CLOCK_INSET_PX)
    # The tip path at most PREVIEW_PATH_POINTS samples (a 360 px image shows no more),
    # up to each frame's time.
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
            clock_anchor, clock_label(time - t[0]), fill=(0, 0, 0), font=font, anchor="ra"
        )
        frames.append(frame)
    return frames


def clock_label(time: float) -> str:
    """The clock shown on a GIF frame at ``time`` [s] from the start of the run."""
    return f"t = {time:5.2f} s"


def _encode_gif(frames, delay_cs: int) -> bytes:
    """GIF bytes of RGB PIL images, one shared palette, ``delay_cs`` per frame, looping."""
    from PIL import Image

    # One palette for all frames, from a sample across the run: the background and the
    # colours of the arm, the ghost and the path are in every frame.
    sample = frames[:: max(1, len(frames) // 8)]
    strip = Image.new("RGB", (sample[0].width, sample[0].height * len(sample)))
    for row, frame in enumerate(sample):
        strip.paste(frame, (0, row * frame.height))
    palette = strip.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    indexed = [frame.quantize(palette=palette, dither=Image.Dither.NONE) for frame in frames]
    buffer = io.BytesIO()
    # Pillow merges a frame equal to the one before into it; the clock differs in every
    # frame, so the GIF keeps one image per frame time.
    indexed[0].save(
        buffer,
        format="GIF",
        save_all=True,
        append_images=indexed[1:],
        duration=10 * delay_cs,
        loop=0,
        # Pillow's per-frame palette optimisation saves a quarter of the file, at twice the time.
        optimize=False,
    )
    return buffer.getvalue()


def animate_log(
    log,
    out_dir,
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

    Parameters
    ----------
    log
        A TrackingLog, or any object with arrays ``t`` (TT,), ``x`` (4, TT) and
        ``x_ref`` (4, TT).
    out_dir : path
        Folder for the files.
    name : str
        Base name of the files.
    params, fps, port
        As for `record_animation`.
    title : str
        Title of the preview.
    preview : bool
        Also write the matplotlib preview.
    preview_fps, preview_speedup : float
        Frame rate and playback speed of the GIF (see `write_preview`).

    Returns
    -------
    AnimationOutputs
        When Meshcat cannot start, ``html`` is None and ``note`` says why; the preview
        is still written.
    """
    out_dir = Path(out_dir)
    if preview:
        _check_preview_rate(preview_fps, preview_speedup)
    note = ""
    try:
        html = record_animation(
            log.t,
            log.x,
            log.x_ref,
            html_path=out_dir / f"{name}.html",
            params=params,
            fps=fps,
            port=port,
        )
    except MeshcatUnavailableError as error:
        html = None
        note = f"{error}; wrote the matplotlib preview only"
    gif = frames_png = None
    if preview or html is None:
        gif, frames_png = write_preview(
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
    return AnimationOutputs(html=html, gif=gif, frames_png=frames_png, note=note)


def record_tracking_run(
    run,
    reference,
    *,
    html_path,
    fps: float = LIVE_FPS,
    show_tip_path: bool = True,
    port: int | None = None,
    **run_arguments,
):
    """Simulate a tracking diagram with Meshcat in it, recording, and save the HTML.

    The arm in Meshcat is posed from the simulated FlexibleArm's "state" output and the
    ghost from the reference source of the same diagram (see
    `flexarm_drake.diagrams.tracking.build_tracking_diagram`); Meshcat records every publish.

    Caveat: pydrake never frees a Diagram that holds Python-implemented systems (the
    plant and the controllers here; drake#22515, still seen with Drake 1.51), so the
    Meshcat server inside it, and its port, live until the process exits. Task 5 and
    `animate_log` therefore replay the logged run in a diagram of C++ systems only, whose
    server closes as soon as the recording is saved.

    Parameters
    ----------
    run : callable
        `flexarm_drake.diagrams.lqr_tracking.run` or `flexarm_drake.diagrams.mpc_tracking.run`.
    reference
        The reference to track (anything `as_tracking_reference` accepts).
    html_path : path
        Where the HTML goes (written atomically).
    fps : float
        Frames per second of simulated time; a power of two (16, 32, 64): Meshcat files
        a publish at t under frame floor(t * fps), and only a binary period makes every
        publish time k / fps exact, so that no frame is lost.
    show_tip_path : bool
        Draw the paths of the arm's and the reference's tips.
    port : int, optional
        Meshcat port; None takes the first free one from 7000.
    **run_arguments
        Passed to ``run`` (x0_perturbation_level, u_bounds, horizon, ...).

    Returns
    -------
    log : TrackingLog
    summary : RecordingSummary

    Raises
    ------
    MeshcatUnavailableError
        If Meshcat's server cannot start.
    ValueError
        If ``fps`` is not a power of two, or on bad run arguments.
    """
    if not (math.isfinite(fps) and fps > 0.0 and math.frexp(fps)[0] == 0.5):
        raise ValueError(f"fps must be a power of two (e.g. 32) for a live recording; got {fps!r}")
    reference = as_tracking_reference(reference)
    meshcat = open_meshcat(port)
    set_side_view(meshcat, reference.params)
    log = run(reference, meshcat=meshcat, visualization_period=1.0 / fps, **run_arguments)
    # Framed again on what was run, for the saved page (the run may leave the workspace).
    set_side_view(meshcat, reference.params, workspace_box(reference.params, log.x, log.x_ref))
    if show_tip_path:
        draw_tip_path(meshcat, log.x, reference.params, path="tip_path/arm")
        draw_tip_path(
            meshcat, log.x_ref, reference.params, path="tip_path/reference", rgba=GHOST_PATH_RGBA
        )
    html = meshcat.StaticHtml()
    path = write_text_atomic(html_path, html)
    duration = float(log.t[-1] - log.t[0])
    summary = RecordingSummary(
        path=path,
        frames=expected_frame_count(duration, fps),
        fps=float(fps),
        duration_s=duration,
        bytes=path.stat().st_size,
    )
    return log, summary


def animate_tracking_run(
    run,
    reference,
    out_dir,
    name: str,
    *,
    fps: float = LIVE_FPS,
    title: str = "",
    port: int | None = None,
    **run_arguments,
):
    """Run a tracking diagram recorded in Meshcat; write ``{name}.html`` and the preview.

    Like `animate_log`, but the recording is made while the diagram simulates (see
    `record_tracking_run`). When Meshcat cannot start, the run is simulated without it
    and only the preview is written; ``note`` says so.

    Returns
    -------
    log : TrackingLog
    outputs : AnimationOutputs
    """
    out_dir = Path(out_dir)
    reference = as_tracking_reference(reference)
    note = ""
    try:
        log, html = record_tracking_run(
            run,
            reference,
            html_path=out_dir / f"{name}.html",
            fps=fps,
            port=port,
            **run_arguments,
        )
    except MeshcatUnavailableError as error:
        html = None
        note = f"{error}; wrote the matplotlib preview only"
        log = run(reference, **run_arguments)
    gif, frames_png = write_preview(
        log.t,
        log.x,
        log.x_ref,
        gif_path=out_dir / f"{name}.gif",
        frames_png_path=out_dir / f"{name}_frames.png",
        params=reference.params,
        title=title,
    )
    return log, AnimationOutputs(html=html, gif=gif, frames_png=frames_png, note=note)
