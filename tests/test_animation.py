"""Task 5's animation: a self-contained Meshcat HTML whose recorded link poses are the
forward kinematics of the logged states, a preview, and a clean Meshcat lifecycle."""

import base64
import math
import re
import socket
import types

import msgpack
import numpy as np
import pytest
from PIL import Image

from flexarm_drake.control.tracking_problem import as_tracking_reference
from flexarm_drake.diagrams.animation import (
    RecordingSummary,
    expected_frame_count,
    record_animation,
)
from flexarm_drake.model.dynamics import rollout
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.animation_preview import (
    animate_log,
    gif_frame_delay_cs,
    gif_layout,
    preview_frame_times,
    write_preview,
)
from flexarm_drake.systems.visualization import (
    GHOST_NAME,
    MeshcatUnavailableError,
    open_meshcat,
    show_motion,
    tip_positions,
    workspace_box,
)

DT = 1e-3


def link_poses(x, params=None):
    """Forward kinematics of the two link frames for states x (4,) or (4, TT): the
    world positions of the joints, (2, 3) or (TT, 2, 3) [m], and the links' absolute
    rotations about -y, (2,) or (TT, 2) [rad]."""
    p = params or ArmParameters()
    x = np.asarray(x, dtype=float)
    states = x.reshape(4, -1)
    positions = np.zeros((states.shape[1], 2, 3))
    positions[:, 1, 0] = p.l1 * np.sin(states[0])
    positions[:, 1, 2] = -p.l1 * np.cos(states[0])
    angles = np.stack([states[0], states[0] + states[1]], axis=1)
    return (positions[0], angles[0]) if x.ndim == 1 else (positions, angles)


@pytest.fixture(scope="module")
def short_log():
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    u = (25.0 * np.sin(3.0 * t))[None, :]
    x = rollout(np.array([0.4, -0.2, 0.0, 0.0]), u)
    x_ref = rollout(np.array([0.2, -0.2, 0.0, 0.0]), u)
    return types.SimpleNamespace(t=t, x=x, x_ref=x_ref)


def meshcat_commands(html: str):
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(blob), strict_map_key=False) for blob in blobs]


def recorded_tracks(html: str):
    """{path: {"position": (frames, 3), "quaternion": (frames, 4) xyzw}} of the animation."""
    (animation,) = [c for c in meshcat_commands(html) if c.get("type") == "set_animation"]
    tracks = {}
    for entry in animation["animations"]:
        clip = entry["clip"]
        tracks[entry["path"]] = {"fps": clip["fps"]} | {
            track["name"].lstrip("."): (
                np.array([key["time"] for key in track["keys"]]),
                np.array([key["value"] for key in track["keys"]]),
            )
            for track in clip["tracks"]
        }
    return tracks


def port_is_open(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def recording(short_log, tmp_path_factory):
    path = tmp_path_factory.mktemp("animation") / "arm.html"
    summary = record_animation(short_log.t, short_log.x, short_log.x_ref, html_path=path, fps=50.0)
    return summary, path.read_text()


def test_html_is_self_contained(recording):
    summary, html = recording
    assert summary.bytes == len(html.encode())
    # No script or stylesheet loaded from elsewhere, and nothing fetched from the
    # network: the only fetches are of the embedded data: URLs holding the scene.
    assert not re.search(r"<script[^>]+src\s*=", html), "no external scripts"
    assert not re.search(r"<link[^>]+href\s*=", html), "no external stylesheets"
    assert not re.search(r"""(fetch|import)\(\s*["'`]https?:""", html)
    assert len(re.findall(r"fetch\(\s*\"data:", html)) >= 2
    assert "handle_command_bytearray" in html


def test_recording_has_the_expected_frames(recording):
    summary, html = recording
    assert summary.frames == expected_frame_count(2.0, 50.0) == 101
    tracks = recorded_tracks(html)
    arm_paths = [p for p in tracks if "/flexible_arm/" in p]
    ghost_paths = [p for p in tracks if f"/{GHOST_NAME}/" in p]
    assert len(arm_paths) == 2 and len(ghost_paths) == 2
    for track in tracks.values():
        assert track["fps"] == 50.0
        frames, _ = track["position"]
        np.testing.assert_array_equal(frames, np.arange(summary.frames))


@pytest.mark.parametrize("which", ["flexible_arm", GHOST_NAME])
def test_recorded_poses_are_the_forward_kinematics(recording, short_log, which):
    _, html = recording
    tracks = recorded_tracks(html)
    signal = short_log.x if which == "flexible_arm" else short_log.x_ref
    params = ArmParameters()
    for link in (0, 1):
        track = tracks[f"/drake/visualizer/{which}/link{link + 1}"]
        frames, positions = track["position"]
        _, quaternions = track["quaternion"]
        times = frames / track["fps"]
        states = np.array([np.interp(times, short_log.t, row) for row in signal])
        expected_positions, angles = link_poses(states, params)
        np.testing.assert_allclose(positions, expected_positions[:, link], atol=1e-9)
        # Rotation by angle about -y: quaternion (x, y, z, w) = (0, -sin(a/2), 0, cos(a/2)),
        # up to the sign of the whole quaternion.
        half = angles[:, link] / 2.0
        expected = np.stack([0 * half, -np.sin(half), 0 * half, np.cos(half)], axis=1)
        signs = np.sign(np.sum(quaternions * expected, axis=1))[:, None]
        np.testing.assert_allclose(quaternions * signs, expected, atol=1e-9)


def saved_camera(html: str):
    """The view a page opens with: camera position and target in Drake's world frame
    [m], vertical field of view [rad] and camera type, from the page's scene commands."""
    commands = meshcat_commands(html)

    def only(kind, path=None, prop=None):
        (command,) = [
            c
            for c in commands
            if c.get("type") == kind
            and path in (None, c.get("path"))
            and prop in (None, c.get("property"))
        ]
        return command

    camera = only("set_object", "/Cameras/default/rotated")["object"]["object"]
    frame = only("set_transform", "/Cameras/default")["matrix"]
    position = only("set_property", "/Cameras/default/rotated/<object>", "position")["value"]
    target = only("set_target")["value"]
    np.testing.assert_array_equal(frame, np.eye(4).reshape(-1))
    # Meshcat's "rotated" camera node is three.js's y-up frame: (x, z, -y) of Drake's.
    x, y, z = position
    eye = np.array([x, -z, y])
    x, y, z = target
    return eye, np.array([x, -z, y]), np.radians(camera.get("fov", 0.0)), camera["type"]


@pytest.mark.parametrize("window", [(1200, 800), (900, 700), (1400, 800)])
def test_html_opens_on_a_side_view_framing_the_arm(recording, short_log, window):
    """The camera looks along the joint axis with world +x to the right and sees the
    hanging arm's whole reach, centred, in a landscape window, without a wide empty
    border (the default camera looks down on the grid from above, off to one side)."""
    _, html = recording
    eye, target, fov, kind = saved_camera(html)
    assert kind == "PerspectiveCamera"
    # From -y towards +y: Drake's z up, +x to the right.
    direction = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(direction, [0.0, 1.0, 0.0], atol=1e-12)
    assert target[1] == 0.0
    params = ArmParameters()
    reach = params.l1 + params.l2
    half_height = np.linalg.norm(target - eye) * np.tan(fov / 2)
    half_width = half_height * window[0] / window[1]
    left, right = target[0] - half_width, target[0] + half_width
    bottom, top = target[2] - half_height, target[2] + half_height
    assert left < -reach and right > reach and bottom < -reach and top > 0.0
    tip = tip_positions(short_log.x, params)
    assert left < tip[0].min() and tip[0].max() < right and bottom < tip[2].min()
    assert abs(target[0]) < 0.05 * reach, "the pivot is centred left to right"
    # The height seen is fixed; a wider window sees more to the sides.
    assert 2 * half_height < 1.8 * reach
    if window == (1200, 800):
        assert 2 * half_width < 2.6 * reach


def test_workspace_box_frames_the_reach_and_any_motion_outside_it(short_log):
    params = ArmParameters()
    reach = params.l1 + params.l2
    box = workspace_box(params)
    assert box.xmin < -reach and box.xmax > reach and box.zmin < -reach and box.zmax > 0.0
    assert box.width < 2.4 * reach and box.height < 1.5 * reach
    assert workspace_box(params, short_log.x, None) == box
    # The first link above the horizontal, the second pointing up: the box grows.
    upright = np.array([2.5, -2.5, 0.0, 0.0])
    grown = workspace_box(params, short_log.x, upright)
    tip = tip_positions(upright, params)[:, 0]
    elbow = link_poses(upright, params)[0][1]
    assert grown.zmax > max(tip[2], elbow[2]) > box.zmax
    assert (grown.xmin, grown.xmax, grown.zmin) == (box.xmin, box.xmax, box.zmin)
    with pytest.raises(ValueError, match=r"states\[1\] must be a finite array"):
        workspace_box(params, short_log.x, short_log.x[:2])


def test_no_port_left_open(short_log, tmp_path):
    """The recording's Meshcat server shuts down once the page is saved. It is given a
    free port of its own, so that other Meshcat servers on the machine do not matter."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    summary = record_animation(
        short_log.t, short_log.x, short_log.x_ref, html_path=tmp_path / "a.html", port=port
    )
    assert summary.frames == expected_frame_count(2.0, 50.0)
    assert not port_is_open(port), f"Meshcat port {port} still open after the run"


def test_busy_port_gives_a_clear_error_and_preview_fallback(short_log, tmp_path):
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        port = blocker.getsockname()[1]
        with pytest.raises(MeshcatUnavailableError, match=f"port {port}"):
            open_meshcat(port)
        outputs = animate_log(short_log, tmp_path, "fallback", port=port)
    assert outputs.html is None and "preview only" in outputs.note
    assert outputs.gif.stat().st_size > 1000 and outputs.frames_png.stat().st_size > 1000
    assert not (tmp_path / "fallback.html").exists()


@pytest.mark.parametrize(("preview_fps", "speedup", "frames"), [(10.0, 2.0, 11), (25.0, 0.5, 101)])
def test_gif_has_one_image_per_preview_frame(short_log, tmp_path, preview_fps, speedup, frames):
    """A 2 s log: a frame every speedup / preview_fps s of it, each shown 1 / preview_fps s."""
    times = preview_frame_times(short_log.t, preview_fps, speedup)
    assert times.size == frames
    np.testing.assert_allclose(np.diff(times), speedup / preview_fps, rtol=1e-12)
    path, still = write_preview(
        short_log.t,
        short_log.x,
        short_log.x_ref,
        gif_path=tmp_path / "arm.gif",
        frames_png_path=tmp_path / "arm_frames.png",
        preview_fps=preview_fps,
        speedup=speedup,
        title="a title",
    )
    assert still.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as gif:
        size, _ = gif_layout(workspace_box(ArmParameters(), short_log.x, short_log.x_ref))
        assert gif.n_frames == frames and gif.size == size
        for index in range(frames):
            gif.seek(index)
            assert gif.info["duration"] == 1000.0 / preview_fps


def test_gif_frames_are_full_redraws(short_log, tmp_path):
    """Blitting draws only what moves onto a copy of the axes: a GIF frame must match a
    frame drawn from scratch with matplotlib (the arm, the ghost and the tip path at
    that time) everywhere but in the clock's corner, where the time is written."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from flexarm_drake.study.animation_preview import _render_gif_frames, _setup_preview_axis

    params = ArmParameters()
    times = preview_frame_times(short_log.t, 10.0, 2.0)
    blitted = _render_gif_frames(short_log.t, short_log.x, short_log.x_ref, times, params, "")
    index = len(times) // 2
    view = workspace_box(params, short_log.x, short_log.x_ref)
    (width, height), margins = gif_layout(view)
    figure = Figure(figsize=(width / 70, height / 70), dpi=70)
    canvas = FigureCanvasAgg(figure)
    axis = figure.subplots()
    _setup_preview_axis(axis, view)
    seen = short_log.t <= times[index]
    tip = tip_positions(short_log.x[:, seen], params)
    axis.plot(tip[0], tip[2], color="tab:green", lw=0.8)
    for signal, style in (
        (short_log.x_ref, dict(color="tab:orange", alpha=0.4, lw=6)),
        (short_log.x, dict(color="tab:blue", lw=4)),
    ):
        state = np.array([np.interp(times[index], short_log.t, row) for row in signal])
        positions, _ = link_poses(state, params)
        end = tip_positions(state, params)[:, 0]
        axis.plot([0.0, positions[1, 0], end[0]], [0.0, positions[1, 2], end[2]], "-o", **style)
    figure.subplots_adjust(**margins)
    canvas.draw()
    # Equal aspect needs no shrinking of the axes: the box fills them.
    axes_px = axis.get_window_extent()
    assert abs(axes_px.width / axes_px.height - view.width / view.height) < 0.01
    drawn = np.asarray(canvas.buffer_rgba())[..., :3].astype(int)
    frame = np.asarray(blitted[index]).astype(int)
    assert frame.shape == drawn.shape
    # The clock's corner: 20 px below the axes' top, 90 px left of their right edge.
    box = axis.get_window_extent()
    clock = np.zeros(drawn.shape[:2], dtype=bool)
    top, right = height - round(box.y1), round(box.x1)
    clock[top : top + 20, right - 90 : right] = True
    # The GIF draws the tip path through every few samples: allow a few edge pixels.
    differs = np.abs(frame - drawn).max(axis=2) > 24
    assert differs[~clock].mean() < 2e-3, f"{differs[~clock].sum()} pixels differ"
    assert (frame[clock] < 60).all(axis=1).sum() > 20, "dark text in the clock's corner"
    previous = np.asarray(blitted[index - 1]).astype(int)
    assert np.abs(frame[clock] - previous[clock]).max() > 100, "the clock runs"
    assert np.abs(frame - np.asarray(blitted[0]).astype(int)).max() > 100, "the arm moves"


def test_bad_preview_rates_are_rejected(short_log, tmp_path):
    paths = dict(gif_path=tmp_path / "a.gif", frames_png_path=tmp_path / "a.png")
    with pytest.raises(ValueError, match="preview_fps must be 100 / n"):
        write_preview(short_log.t, short_log.x, **paths, preview_fps=15.0)
    with pytest.raises(ValueError, match="speedup"):
        write_preview(short_log.t, short_log.x, **paths, speedup=0.0)
    assert gif_frame_delay_cs(12.5) == 8 and gif_frame_delay_cs(50.0) == 2
    with pytest.raises(ValueError, match="preview_fps"):
        gif_frame_delay_cs(100.0)  # 1 cs: browsers show it as 10 cs


def test_bad_logs_are_rejected(short_log, tmp_path):
    with pytest.raises(ValueError, match="x must have shape"):
        record_animation(short_log.t, short_log.x[:, :-1], html_path=tmp_path / "a.html")
    with pytest.raises(ValueError, match="fps"):
        record_animation(short_log.t, short_log.x, html_path=tmp_path / "a.html", fps=0.0)


def record_tracking_run(run, reference, *, html_path, fps=32.0, **run_arguments):
    """Simulate a tracking run with Meshcat in its diagram, recording; save the HTML.

    The arm is posed from the simulated plant's "state" output and the ghost from the
    diagram's reference source. ``fps`` must be a power of two: Meshcat files a publish
    at t under frame floor(t * fps), and only a binary period makes every publish time
    k / fps exact, so that no frame is lost.
    """
    if not (math.isfinite(fps) and fps > 0.0 and math.frexp(fps)[0] == 0.5):
        raise ValueError(f"fps must be a power of two (e.g. 32) for a live recording; got {fps!r}")
    reference = as_tracking_reference(reference)
    meshcat = open_meshcat()
    log = run(reference, meshcat=meshcat, visualization_period=1.0 / fps, **run_arguments)
    show_motion(meshcat, reference.params, log.x, log.x_ref)
    path = html_path
    path.write_text(meshcat.StaticHtml())
    duration = float(log.t[-1] - log.t[0])
    frames = expected_frame_count(duration, fps)
    return log, RecordingSummary(path, frames, float(fps), duration, path.stat().st_size)


@pytest.fixture(scope="module")
def live_recording(tmp_path_factory):
    from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
    from flexarm_drake.diagrams import lqr_tracking

    reference = equilibrium_transition_reference(duration=3.0, rest_before=0.5, rest_after=0.5)
    path = tmp_path_factory.mktemp("live") / "lqr.html"
    log, summary = record_tracking_run(
        lqr_tracking.run, reference, html_path=path, x0_perturbation_level=0.4
    )
    return log, summary, path.read_text()


def test_live_recording_poses_the_arm_from_the_simulated_plant(live_recording):
    """Recorded while the LQR diagram simulates: the arm's poses are the forward
    kinematics of the plant's state at each publish time k / 32 s (the discrete plant's
    state over (t_{n-1}, t_n] is x[n]), the ghost's those of the reference source (a
    hold centred on each sample)."""
    log, summary, html = live_recording
    assert summary.fps == 32.0 and summary.frames == expected_frame_count(2.999, 32.0) == 96
    tracks = recorded_tracks(html)
    samples = log.t.size
    for which, signal, index_of in (
        ("flexible_arm", log.x, lambda steps: np.ceil(steps - 1e-9)),
        (GHOST_NAME, log.x_ref, lambda steps: np.floor(steps + 0.5)),
    ):
        for link in (0, 1):
            frames, positions = tracks[f"/drake/visualizer/{which}/link{link + 1}"]["position"]
            np.testing.assert_array_equal(frames, np.arange(summary.frames))
            steps = frames / summary.fps / 1e-3
            index = np.minimum(index_of(steps).astype(int), samples - 1)
            expected, _ = link_poses(signal[:, index])
            np.testing.assert_allclose(positions, expected[:, link], atol=1e-9)


def test_live_recording_rejects_a_frame_rate_that_would_lose_frames(short_log, tmp_path):
    from flexarm_drake.diagrams import lqr_tracking

    with pytest.raises(ValueError, match="power of two"):
        record_tracking_run(lqr_tracking.run, short_log, html_path=tmp_path / "a.html", fps=50.0)
