"""The recorded Meshcat HTML plays in a real browser: headless Chromium loads it from a
file URL, renders a non-blank canvas framed on the arm and reports no console errors.
The study's report lays out in the browser's width: nothing makes the page scroll
sideways.

Chromium is Debian's `chromium` package. When it is missing, the fixture installs it
with apt-get (as root, as on CI); where that is impossible the tests are skipped with
the reason. Set FLEXARM_NO_BROWSER_INSTALL=1 to never install.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import types

import numpy as np
import pytest

from flexarm_drake.diagrams.animation import record_animation
from flexarm_drake.model.dynamics import rollout
from flexarm_drake.systems.visualization import (
    SIDE_VIEW_FOV_DEG,
    side_view_distance,
    workspace_box,
)

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    # WebGL on SwiftShader, asked for by name: with --disable-gpu instead (Chromium's
    # deprecated automatic fallback to software WebGL), --screenshot of the Meshcat page
    # hung on about one run in four on this 2-core machine under load; with these
    # flags, none in 60.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--virtual-time-budget=5000",
]

# Injected first into <head>: collects uncaught errors, rejected promises and
# console.error calls, and after the page has run a while writes them into the DOM,
# where --dump-dom shows them.
ERROR_CAPTURE = """<script>
window.__flexarmErrors = [];
window.addEventListener("error", (e) => window.__flexarmErrors.push("error: " + e.message));
window.addEventListener("unhandledrejection",
  (e) => window.__flexarmErrors.push("unhandled rejection: " + e.reason));
const __flexarmConsoleError = console.error;
console.error = (...args) => {
  window.__flexarmErrors.push("console.error: " + args.join(" "));
  __flexarmConsoleError(...args);
};
setTimeout(() => {
  const report = document.createElement("pre");
  report.id = "flexarm-console-errors";
  report.textContent = JSON.stringify(window.__flexarmErrors);
  document.body.appendChild(report);
}, 3000);
</script>"""


def _install_chromium() -> str | None:
    """Install Debian's chromium with apt-get; return why not, or None on success."""
    if os.environ.get("FLEXARM_NO_BROWSER_INSTALL"):
        return "FLEXARM_NO_BROWSER_INSTALL is set"
    if shutil.which("apt-get") is None:
        return "apt-get is not available to install Debian's chromium"
    if os.geteuid() != 0:
        return "not root: install Debian's chromium (apt-get install chromium) to run it"
    environment = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for command in (
        ["apt-get", "install", "-y", "--no-install-recommends", "chromium"],
        ["apt-get", "update"],
        ["apt-get", "install", "-y", "--no-install-recommends", "chromium"],
    ):
        done = subprocess.run(command, env=environment, capture_output=True, timeout=1200)
        if done.returncode == 0 and command[1] == "install":
            return None
    tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
    return f"apt-get install chromium failed: {tail[0]}"


@pytest.fixture(scope="module")
def chromium():
    path = shutil.which("chromium")
    if path is None:
        reason = _install_chromium()
        path = shutil.which("chromium")
        if path is None:
            pytest.skip(f"Chromium unavailable: {reason}")
    return path


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    dt = 1e-3
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    u = (25.0 * np.sin(3.0 * t))[None, :]
    x = rollout(np.array([0.4, -0.2, 0.0, 0.0]), u)
    x_ref = rollout(np.array([0.2, -0.2, 0.0, 0.0]), u)
    directory = tmp_path_factory.mktemp("browser")
    summary = record_animation(t, x, x_ref, html_path=directory / "arm.html", fps=30.0)
    return types.SimpleNamespace(path=summary.path, directory=directory, x=x, x_ref=x_ref)


def run_chromium(chromium, directory, *arguments, window=(900, 700), attempts=4, timeout=20):
    """Run headless Chromium on a fresh profile; return the CompletedProcess.

    Should headless Chromium hang, a run that exceeds its time is killed with all its
    child processes and tried again, with twice the time: ``timeout`` seconds, then
    2, 4, 8 times that. A good run takes about 3 s here (5 s with both cores busy).
    """
    for attempt in range(attempts):
        profile = directory / f"profile-{len(list(directory.iterdir()))}"
        profile.mkdir()
        command = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--window-size={window[0]},{window[1]}",
            f"--user-data-dir={profile}",
            *arguments,
        ]
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
        )
        try:
            stdout, stderr = process.communicate(timeout=timeout * 2**attempt)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
            continue
        return subprocess.CompletedProcess(command, process.returncode, stdout, stderr)
    pytest.fail(
        f"headless Chromium did not finish in {attempts} attempts "
        f"({timeout} s, then twice as long each time)"
    )


@pytest.fixture(scope="module")
def page_run(chromium, page):
    """One Chromium run at 900 x 700 on the page with ERROR_CAPTURE injected (it only
    records errors, below the page's fold): its screenshot and its final DOM."""
    html = page.path.read_text()
    instrumented = page.directory / "instrumented.html"
    instrumented.write_text(html.replace("<head>", "<head>\n" + ERROR_CAPTURE, 1))
    screenshot = page.directory / "screenshot.png"
    done = run_chromium(
        chromium, page.directory, f"--screenshot={screenshot}", "--dump-dom", instrumented.as_uri()
    )
    return types.SimpleNamespace(done=done, screenshot=screenshot)


def test_page_renders_a_non_blank_canvas(page_run):
    import matplotlib.image

    done = page_run.done
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-2000:]
    pixels = matplotlib.image.imread(page_run.screenshot)[..., :3]
    assert pixels.shape[:2] == (700, 900)
    colours = np.unique(pixels.reshape(-1, 3), axis=0)
    # A blank page is one colour; the arm, its ghost, the tip paths and the control
    # panel give many (shading and anti-aliasing).
    assert len(colours) > 50
    # The arm is dark blue on a white background: some pixels are strongly blue.
    blue = (pixels[..., 2] > 0.35) & (pixels[..., 0] < 0.25) & (pixels[..., 1] < 0.35)
    assert blue.sum() > 500


def test_page_is_framed_on_the_arm(chromium, page):
    """At 1200 x 800 the pivot (the arm's highest point here: both links hang below
    the horizontal) is drawn centred left to right, at the height the side view puts
    it, and the arm stays inside the window's middle part."""
    import matplotlib.image

    width, height = 1200, 800
    screenshot = page.directory / "framed.png"
    done = run_chromium(
        chromium,
        page.directory,
        f"--screenshot={screenshot}",
        page.path.as_uri(),
        window=(width, height),
    )
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-2000:]
    pixels = matplotlib.image.imread(screenshot)[..., :3]
    assert pixels.shape[:2] == (height, width)
    blue = (pixels[..., 2] > 0.35) & (pixels[..., 0] < 0.25) & (pixels[..., 1] < 0.35)
    rows, columns = np.nonzero(blue)
    assert rows.size > 500
    top = rows.min()
    pivot_column = columns[rows <= top + 5].mean()
    # Where the page's camera puts the pivot (the world origin): see set_side_view.
    box = workspace_box(None, page.x, page.x_ref)
    half_height = side_view_distance(box) * np.tan(np.radians(SIDE_VIEW_FOV_DEG / 2))
    pixels_per_metre = height / (2 * half_height)
    pivot_row = height / 2 + box.center[1] * pixels_per_metre
    assert abs(pivot_column - (width / 2 - box.center[0] * pixels_per_metre)) < 15
    assert abs(top - pivot_row) < 20
    assert columns.min() > 0.1 * width and columns.max() < 0.9 * width
    assert rows.max() < 0.95 * height


# Injected into <head>: once the page has loaded, writes the page's widths and those of
# its images into the DOM for --dump-dom.
WIDTH_REPORT = """<script>
window.addEventListener("load", () => setTimeout(() => {
  const report = document.createElement("pre");
  report.id = "flexarm-widths";
  report.textContent = JSON.stringify({
    scroll: document.documentElement.scrollWidth,
    client: document.documentElement.clientWidth,
    images: Array.from(document.images, (image) => image.naturalWidth),
    boxes: Array.from(document.querySelectorAll(".table-scroll"), (box) => box.scrollWidth),
  });
  document.body.appendChild(report);
}, 0));
</script>"""


@pytest.fixture(scope="module")
def wide_report(tmp_path_factory):
    """A report holding what widened the study's page: a table of many long-named
    columns, a figure wider than any screen, long unbroken words and configuration."""
    from matplotlib.figure import Figure

    from flexarm_drake.study.report import write_report
    from flexarm_drake.study.tasks.common import TaskResult

    out = tmp_path_factory.mktemp("report")
    task = out / "task3"
    task.mkdir()
    names = [f"max_error_theta{index}_dot_deg_per_s" for index in range(16)]
    rows = ["| scenario | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    rows += [
        f"| saturated_x0_perturbation_{k} | " + " | ".join(["1.234e-15"] * 16) + " |"
        for k in range(3)
    ]
    (task / "metrics.md").write_text("\n".join(rows) + "\n")
    figure = Figure(figsize=(40, 1), dpi=100)
    figure.subplots().plot([0, 1], [0, 1])
    figure.savefig(task / "wide_figure.png")
    (task / ("a_long_data_file_name_" * 8 + ".json")).write_text("{}")
    result = TaskResult(
        name="task3", ok=True, status="tracked" + "_without_a_space" * 20, key_metric="x" * 300
    )
    config = {"task3": {"scenario_" * 20: "value_" * 60}}
    report, _ = write_report(out, [result], config, wall_time_s=1.0, quick=True)
    return report


@pytest.mark.parametrize("width", [1400, 800])
def test_report_does_not_scroll_sideways(chromium, wide_report, width):
    """The page is no wider than the window; the wide table scrolls inside its box."""
    instrumented = wide_report.with_name(f"measured-{width}.html")
    html = wide_report.read_text()
    instrumented.write_text(html.replace("<head>", "<head>\n" + WIDTH_REPORT, 1))
    done = run_chromium(
        chromium, wide_report.parent, "--dump-dom", instrumented.as_uri(), window=(width, 900)
    )
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-2000:]
    dom = done.stdout.decode(errors="replace")
    match = re.search(r'<pre id="flexarm-widths">(.*?)</pre>', dom, re.S)
    assert match, "the page did not run its scripts to the end"
    widths = json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert widths["images"] == [4000], "the wide figure was loaded"
    assert 0.9 * width < widths["client"] <= width
    assert widths["scroll"] <= widths["client"], widths
    assert widths["boxes"] and max(widths["boxes"]) > widths["client"], "the table is wide"


def test_page_has_no_console_errors(page_run):
    done = page_run.done
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-2000:]
    dom = done.stdout.decode(errors="replace")
    match = re.search(r'<pre id="flexarm-console-errors">(.*?)</pre>', dom, re.S)
    assert match, "the page did not run its scripts to the end"
    errors = json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert errors == []
