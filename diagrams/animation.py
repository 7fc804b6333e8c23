"""Meshcat recordings of a logged run, saved as one self-contained HTML page.

`record_animation` replays logged states through a small diagram of C++ systems

    TrajectorySource(x) ----------> add_arm_visualization -> SceneGraph -> MeshcatVisualizer
    TrajectorySource(x_ref) -(ghost)-^

records Meshcat's animation at a frame rate of simulated time and saves
`Meshcat.StaticHtml()`, a page that plays offline: exactly the logged motion, one publish
per frame. Unlike a diagram holding Python systems (never freed: drake#22515), this one
is freed with its Meshcat server once the page is saved, so no port stays open.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import weakref
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from flexarm_drake.checks import check_positive, check_signal
from flexarm_drake.io import write_text_atomic
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.visualization import (
    add_arm_visualization,
    open_meshcat,
    show_motion,
)

DEFAULT_FPS = 50.0


@dataclasses.dataclass(frozen=True)
class RecordingSummary:
    """What `record_animation` wrote."""

    path: Path  # the HTML file
    frames: int  # recorded animation frames
    fps: float  # frames per second of simulated time
    duration_s: float  # simulated time covered [s]
    bytes: int  # size of the HTML file


def check_log_arrays(
    t: ArrayLike, x: ArrayLike, x_ref: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``t`` (TT,), ``x`` (4, TT) and ``x_ref`` (4, TT) or None as finite float arrays;
    ValueError unless ``t`` holds at least two strictly increasing times and the shapes
    match."""
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size < 2 or np.any(np.diff(t) <= 0.0):
        raise ValueError("t must hold at least two strictly increasing times")
    x = check_signal(x, "x", 4, length=t.size)
    return t, x, None if x_ref is None else check_signal(x_ref, "x_ref", 4, length=t.size)


def interpolate_states(signal: np.ndarray, t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``signal`` (4, TT), sampled at ``t``, at ``times``."""
    return np.array([np.interp(times, t, row) for row in signal])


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
    t: ArrayLike,
    x: ArrayLike,
    x_ref: ArrayLike | None = None,
    *,
    html_path: str | os.PathLike[str],
    params: ArmParameters | None = None,
    fps: float = DEFAULT_FPS,
    show_tip_path: bool = True,
    port: int | None = None,
) -> RecordingSummary:
    """Record the logged motion in Meshcat and save it as self-contained HTML.

    Parameters
    ----------
    t, x, x_ref
        The log: times (TT,) [s], states (4, TT) and (optional) the reference states
        drawn as the translucent ghost arm.
    html_path : path
        Where the HTML goes (written atomically).
    params : ArmParameters, optional
        Geometry; None means set 3.
    fps : float
        Frames per second of simulated time.
    show_tip_path : bool
        Draw the path of the arm's tip (and of the reference's) as lines.
    port : int, optional
        Meshcat port; None takes the first free one from 7000.

    Raises MeshcatUnavailableError if Meshcat's server cannot start, ValueError as
    `check_log_arrays` or if ``fps`` is not positive.
    """
    t, x, x_ref = check_log_arrays(t, x, x_ref)
    check_positive(fps, "fps", "a positive frame rate")
    html, frames, server = _record_html(t, x, x_ref, params, fps, show_tip_path, port)
    # pydrake's keep-alive links make reference cycles: collecting them (the youngest
    # generation usually suffices) shuts the Meshcat server down.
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
    # The log interpolated at the frame times k / fps (and its end): a knot per frame.
    knots = np.arange(frames) / fps
    if knots[-1] < duration:
        knots = np.append(knots, duration)

    def source(signal):
        values = interpolate_states(signal, t - t[0], knots)
        return TrajectorySource(PiecewisePolynomial.FirstOrderHold(knots, values))

    meshcat = open_meshcat(port)
    builder = DiagramBuilder()
    arm_source = builder.AddNamedSystem("logged_state", source(x))
    reference_port = None
    if x_ref is not None:
        reference_port = builder.AddNamedSystem("reference_state", source(x_ref)).get_output_port()
    visualization = add_arm_visualization(
        builder,
        meshcat,
        arm_source.get_output_port(),
        reference_port,
        params=params,
        publish_period=1.0 / fps,
    )
    diagram = builder.Build()
    show_motion(meshcat, params, x, x_ref, tip_paths=show_tip_path)
    # One forced publish per frame at `frame_time` (periodic publishing drops frames:
    # Meshcat files a pose under floor(t * fps), and k / fps may round below k).
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = simulator.get_mutable_context()
    visualization.visualizer.StartRecording(set_transforms_while_recording=False)
    for frame in range(frames):
        context.SetTime(frame_time(frame, fps))
        diagram.ForcedPublish(context)
    visualization.visualizer.StopRecording()
    visualization.visualizer.PublishRecording()
    return meshcat.StaticHtml(), frames, weakref.ref(meshcat)
