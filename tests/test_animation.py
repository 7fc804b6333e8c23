"""Task 5's animation: a self-contained Meshcat HTML whose recorded link poses are the
forward kinematics of the logged states, a preview, and a clean Meshcat lifecycle."""

import base64
import re
import socket
import types

import msgpack
import numpy as np
import pytest

from diagrams.animation import animate_log, expected_frame_count, record_animation
from flexarm_drake.dynamics import rollout
from flexarm_drake.params import ArmParameters
from flexarm_drake.visualization import (
    GHOST_NAME,
    MeshcatUnavailableError,
    link_poses,
    open_meshcat,
)

DT = 1e-3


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


def test_no_port_left_open(recording):
    for port in range(7000, 7010):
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


def test_bad_logs_are_rejected(short_log, tmp_path):
    with pytest.raises(ValueError, match="x must have shape"):
        record_animation(short_log.t, short_log.x[:, :-1], html_path=tmp_path / "a.html")
    with pytest.raises(ValueError, match="fps"):
        record_animation(short_log.t, short_log.x, html_path=tmp_path / "a.html", fps=0.0)


@pytest.fixture(scope="module")
def live_recording(tmp_path_factory):
    from diagrams import lqr_tracking
    from diagrams.animation import record_tracking_run
    from flexarm_drake.tracking import equilibrium_transition_reference

    reference = equilibrium_transition_reference(duration=3.0, rest_before=0.5, rest_after=0.5)
    path = tmp_path_factory.mktemp("live") / "lqr.html"
    log, summary = record_tracking_run(
        lqr_tracking.run, reference, html_path=path, x0_noise_level=0.4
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
    from diagrams import lqr_tracking
    from diagrams.animation import record_tracking_run

    with pytest.raises(ValueError, match="power of two"):
        record_tracking_run(lqr_tracking.run, short_log, html_path=tmp_path / "a.html", fps=50.0)
