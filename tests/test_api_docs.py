"""The API reference (`make docs`, docs/conf.py) builds offline, and checks references.

The whole site builds with warnings as errors and without opening a network connection;
each layer's page lists every module of its folder. The reference check is proven on a
small module of its own, built with the same configuration: a docstring that quotes a
name of the module, a parameter's name and a name of another project builds; one that
quotes a name nothing defines fails, naming it.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# Layer page -> the folder whose modules it documents (diagrams/ is flexarm_drake.diagrams).
LAYERS = {
    "model": ("flexarm_drake.model", ROOT / "flexarm_drake" / "model"),
    "control": ("flexarm_drake.control", ROOT / "flexarm_drake" / "control"),
    "systems": ("flexarm_drake.systems", ROOT / "flexarm_drake" / "systems"),
    "diagrams": ("flexarm_drake.diagrams", ROOT / "diagrams"),
    "study": ("flexarm_drake.study", ROOT / "flexarm_drake" / "study"),
}

# Sphinx in a process whose IPv4/IPv6 connections fail: a build that reaches for the
# network (a theme's fonts, an inventory) fails instead of passing on a connected machine.
OFFLINE_SPHINX = """
import socket, sys
from sphinx.cmd.build import main

connect = socket.socket.connect
def no_network(sock, address):
    if sock.family in (socket.AF_INET, socket.AF_INET6):
        raise OSError(f"the docs build tried to connect to {address}")
    return connect(sock, address)
socket.socket.connect = no_network
sys.exit(main(sys.argv[1:]))
"""


def sphinx_build(
    source: Path, out: Path, pythonpath: Path | None = None
) -> subprocess.CompletedProcess:
    """`make docs`'s build of ``source`` with docs/conf.py, into ``out``/html."""
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), env.get("PYTHONPATH", "")])
    command = [sys.executable, "-c", OFFLINE_SPHINX, "-b", "html", "-E", "-W", "--keep-going"]
    command += ["-q", "-c", str(DOCS), "-d", str(out / "doctrees"), str(source), str(out / "html")]
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)


def test_the_site_builds_offline_without_a_warning(tmp_path):
    result = sphinx_build(DOCS, tmp_path)
    assert result.returncode == 0 and not result.stderr.strip(), result.stderr
    html = tmp_path / "html"
    for page in LAYERS:
        assert (html / "reference" / f"{page}.html").is_file(), page
    index = (html / "index.html").read_text()
    assert 'href="api.html"' in index  # the README's docs/api.md, as a page of the site
    assert "_images/task5_lqr_tracking.gif" in index
    # A cross-reference by short name in a docstring became a link to its documented home.
    systems = (html / "reference" / "systems.html").read_text()
    assert 'href="#flexarm_drake.systems.mpc.MpcController"' in systems
    # Nothing the pages load comes from another host.
    for page in html.rglob("*.html"):
        remote = re.findall(
            r'<(?:link|script)[^>]*(?:href|src)="(?:https?:)?//[^"]*"', page.read_text()
        )
        assert not remote, (page.name, remote)


@pytest.mark.parametrize("page", LAYERS)
def test_each_layer_page_lists_every_module_of_its_folder(page):
    package, folder = LAYERS[page]
    listed = set(
        re.findall(
            r"^\.\. automodule:: (\S+)", (DOCS / "reference" / f"{page}.rst").read_text(), re.M
        )
    )
    modules = {package}
    for path in folder.rglob("*.py"):
        parts = path.relative_to(folder).with_suffix("").parts
        if not any(part.startswith("_") for part in parts[:-1]):
            if parts[-1] == "__init__":
                modules.add(".".join([package, *parts[:-1]]))
            elif not parts[-1].startswith("_"):
                modules.add(".".join([package, *parts]))
    missing = sorted(modules - listed)
    assert not missing, f"add `.. automodule:: NAME` to docs/reference/{page}.rst for {missing}"
    assert listed <= modules, sorted(listed - modules)


PROBE = '''
"""A module to probe the reference check: see `helper` and `Helper.scale`."""

from pydrake.systems.framework import DiagramBuilder


def helper(x: float) -> float:
    """Twice `x` (a parameter), as a `DiagramBuilder` or `numpy.linalg.norm` would not."""
    return 2 * x


class Helper:
    """Scales by `factor`, like `helper` (`helper(x)` for a factor of two)."""

    def __init__(self, factor: float) -> None:
        self.factor = factor

    def scale(self, x: float) -> float:
        """`x` times `factor`; {reference}."""
        return self.factor * x
'''


@pytest.mark.parametrize(
    ("reference", "dangling"),
    [
        ("see `helper`", None),
        ("see `helpr`", "helpr"),
        ("see `Helper.shift`", "Helper.shift"),
        ("see `flexarm_drake.systems.mpc.NoSuchController`", "NoSuchController"),
    ],
)
def test_a_dangling_reference_in_a_docstring_fails_the_build(tmp_path, reference, dangling):
    source = tmp_path / "source"
    source.mkdir()
    (source / "probe.py").write_text(PROBE.replace("{reference}", reference))
    (source / "index.rst").write_text("Probe\n=====\n\n.. automodule:: probe\n")
    result = sphinx_build(source, tmp_path, pythonpath=source)
    if dangling is None:
        assert result.returncode == 0 and not result.stderr.strip(), result.stderr
        assert 'href="#probe.helper"' in (tmp_path / "html" / "index.html").read_text()
    else:
        assert result.returncode != 0
        assert re.search(rf"reference target not found: \S*{re.escape(dangling)}", result.stderr)
        assert len(re.findall("WARNING", result.stderr)) == 1, result.stderr
