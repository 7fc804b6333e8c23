"""Shared fixtures: one `flexarm run all --quick` for every test that needs a full tree,
and the short reference (a 6 s swing) with its TVLQR gains of the tracking tests.

`make test` runs the tests on two pytest-xdist workers (pyproject's addopts, ``--dist
loadgroup``). Each test is sent to a worker with its group, below: every test that reads
the session's quick study in one group, so that the study runs once; every other test
with the rest of its module, so that a module's fixtures are computed once. The groups
that take longest go first, so that neither worker is left with a long one at the end.
"""

import gc
import hashlib
import shutil

import pytest

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.study.cli import main

# Groups by decreasing cost (about 50, 35, 13, 10, 8 s, then 5-6 s); the others follow in
# file order. Only the order of work changes, never what a test does.
COSTLY_FIRST = (
    "quick_study",
    "tests/test_api_docs.py",
    "tests/test_task6.py",
    "tests/test_browser.py",
    "tests/test_trajectories.py",
    "tests/test_docs.py",
    "tests/test_notebook.py",
    "tests/test_mpc_tracking.py",
    "tests/test_newton.py",
    "tests/test_context_reuse.py",
    "tests/test_lqr_tracking.py",
    "tests/test_task5.py",
    "tests/test_cxx_loop.py",
    "tests/test_animation.py",
)


def xdist_group_of(item) -> str:
    if "quick_study" in item.fixturenames:
        return "quick_study"
    return item.nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    if not hasattr(config, "workerinput"):  # not an xdist worker: nothing to share
        return
    rank = {group: index for index, group in enumerate(COSTLY_FIRST)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(xdist_group_of(item)))
    items.sort(key=lambda item: rank.get(xdist_group_of(item), len(rank)))


def pytest_collection_finish(session):
    # What collection imported and built (modules, test items) lives to the end: keep
    # it out of every later garbage collection, which would traverse it again and
    # again (about 1 s of each worker's run).
    gc.freeze()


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


@pytest.fixture(scope="session")
def quick_outputs(quick_study):
    """The output folder of the session's quick study, which succeeded; do not modify it."""
    code, out = quick_study
    assert code == 0
    return out


def copy_stored_trajectory(outputs, name, folder):
    """Copy ``outputs``' stored trajectory ``name`` (task1, task2) into ``folder``."""
    (folder / "trajectories").mkdir(parents=True, exist_ok=True)
    target = folder / "trajectories" / f"{name}.npz"
    shutil.copyfile(outputs / "trajectories" / f"{name}.npz", target)
    return target


@pytest.fixture(scope="module")
def short_reference():
    """A 6 s equilibrium transition (1 s rests), an exact trajectory of the discrete model."""
    return equilibrium_transition_reference(duration=6.0, rest_before=1.0, rest_after=1.0)


@pytest.fixture(scope="module")
def short_gains(short_reference):
    """`lqr_tracking.compute_gains` of `short_reference`."""
    return lqr_tracking.compute_gains(short_reference)
