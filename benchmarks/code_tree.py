"""Run a benchmark on the code of another commit, beside this tree's (imported by the
scripts of this folder, which is on their sys.path).

`worktree(revision)` checks the revision out into a scratch git worktree and removes it
afterwards. `environment(tree, scratch)` is the environment of a child process that
imports that tree's code and no other: PYTHONPATH puts the tree first, and a
``sitecustomize`` written into ``scratch`` finds every ``flexarm_drake`` module in the
tree (``flexarm_drake.diagrams`` in its ``diagrams/`` folder where its pyproject maps it
so), or refuses it. PYTHONPATH alone is not enough: the editable install's finder
supplies what the tree lacks from this repository (``flexarm_drake.diagrams``, or a
subpackage a baseline does not have), so a baseline ran with today's modules mixed in.
Every Python process the child starts inherits it: pytest's workers, the CLI processes
and Dask workers of the tests. Both trees use this repository's ``.venv``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]

SITECUSTOMIZE = r'''
"""Every flexarm_drake module comes from the tree on PYTHONPATH, or does not import."""
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys

_TREE = os.environ["FLEXARM_BENCH_TREE"]
_DIAGRAMS = "flexarm_drake.diagrams"
with open(os.path.join(_TREE, "pyproject.toml"), encoding="utf-8") as _file:
    _MAPPED = '"flexarm_drake.diagrams" = "diagrams"' in _file.read()


class _TreeFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "flexarm_drake" and not name.startswith("flexarm_drake."):
            return None
        if name == _DIAGRAMS and _MAPPED:
            folder = os.path.join(_TREE, "diagrams")
            return importlib.util.spec_from_file_location(
                name, os.path.join(folder, "__init__.py"), submodule_search_locations=[folder]
            )
        parent = name.rpartition(".")[0]
        search = list(sys.modules[parent].__path__) if parent else [_TREE]
        spec = importlib.machinery.PathFinder.find_spec(name, search)
        if spec is None:  # not in this tree: never another tree's module
            raise ModuleNotFoundError(f"No module named {name!r} in {_TREE}", name=name)
        return spec


sys.meta_path.insert(0, _TreeFinder())
'''


@contextlib.contextmanager
def worktree(revision: str):
    """A scratch git worktree of ``revision`` (its path), removed on exit."""
    with tempfile.TemporaryDirectory(prefix="flexarm-tree-") as scratch:
        tree = Path(scratch) / "tree"
        subprocess.run(
            ["git", "-C", str(REPOSITORY), "worktree", "add", "--detach", str(tree), revision],
            check=True,
            capture_output=True,
        )
        try:
            yield tree
        finally:
            subprocess.run(
                ["git", "-C", str(REPOSITORY), "worktree", "remove", "--force", str(tree)],
                check=False,
                capture_output=True,
            )


def environment(tree: Path, scratch: Path) -> dict:
    """The environment of a child process that imports ``tree``'s code (see above)."""
    scratch.mkdir(parents=True, exist_ok=True)
    (scratch / "sitecustomize.py").write_text(SITECUSTOMIZE)
    return dict(
        os.environ,
        PYTHONPATH=f"{scratch}{os.pathsep}{tree}",
        FLEXARM_BENCH_TREE=str(tree),
    )
