"""Shared fixtures: one `flexarm run all --quick` for every test that needs a full tree."""

import hashlib

import pytest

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
