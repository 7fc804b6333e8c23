"""Shared fixtures: one `flexarm run all --quick` for every test that needs a full tree,
and the short reference (a 6 s swing) with its TVLQR gains of the tracking tests."""

import hashlib

import pytest
from flexarm_drake.diagrams import lqr_tracking

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.study.cli import main


def snapshot(folder):
    """{relative path: sha256 or link target} of every entry under ``folder``."""
    entries = {}
    for path in sorted(folder.rglob("*")):
        relative = str(path.relative_to(folder))
        if path.is_symlink():
            entries[relative] = "link:" + str(path.readlink())
        elif path.is_file():
            entries[relative] = hashlib.sha256(path.read_bytes()).hexdigest()
    return entries


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory):
    """(exit code, output folder) of one ``flexarm run all --quick``; do not modify it."""
    out = tmp_path_factory.mktemp("study") / "outputs"
    code = main(["run", "all", "--quick", "--out", str(out)])
    return code, out


@pytest.fixture(scope="module")
def short_reference():
    """A 6 s equilibrium transition (1 s rests), an exact trajectory of the discrete model."""
    return equilibrium_transition_reference(duration=6.0, rest_before=1.0, rest_after=1.0)


@pytest.fixture(scope="module")
def short_gains(short_reference):
    """`lqr_tracking.compute_gains` of `short_reference`."""
    return lqr_tracking.compute_gains(short_reference)
