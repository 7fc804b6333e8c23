"""Run a benchmark on the code of another commit, beside this tree's (imported by the
scripts of this folder, which is on their sys.path).

`worktree(revision)` checks the revision out into a scratch git worktree and removes it
afterwards. `environment(tree, scratch)` is the environment of a child process that
imports that tree's code: PYTHONPATH puts the tree first, and a ``sitecustomize`` written
into ``scratch`` maps ``flexarm_drake.diagrams`` to the tree's ``diagrams/`` folder, as
the editable install maps it for this repository (PYTHONPATH alone would leave the
installed mapping, this repository's ``diagrams/``, in place). Every Python process the
child starts inherits it: pytest's workers, the CLI processes and Dask workers of the
tests. In a tree from before that mapping (a top-level ``diagrams`` package), the name
``flexarm_drake.diagrams`` does not import. Both trees use this repository's ``.venv``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]

SITECUSTOMIZE = r'''
"""flexarm_drake.diagrams is what the tree on PYTHONPATH makes it, never another tree's."""
import importlib.abc
import importlib.util
import os
import sys

_TREE = os.environ["FLEXARM_BENCH_TREE"]
_NAME = "flexarm_drake.diagrams"
with open(os.path.join(_TREE, "pyproject.toml"), encoding="utf-8") as _file:
    _MAPPED = '"flexarm_drake.diagrams" = "diagrams"' in _file.read()


class _DiagramsFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != _NAME or os.path.isdir(os.path.join(_TREE, "flexarm_drake", "diagrams")):
            return None
        if not _MAPPED:  # a tree from before the mapping: no such package
            raise ModuleNotFoundError(f"No module named {name!r} in {_TREE}", name=name)
        folder = os.path.join(_TREE, "diagrams")
        return importlib.util.spec_from_file_location(
            name, os.path.join(folder, "__init__.py"), submodule_search_locations=[folder]
        )


sys.meta_path.insert(0, _DiagramsFinder())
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
