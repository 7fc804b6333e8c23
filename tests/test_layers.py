"""The package's layering rule, checked on the source: model -> control -> systems ->
diagrams -> study, each importing only from the layers below it (or its own), nothing
imported by a name computed at runtime, and every public function fully annotated.

The layers are the subpackages of `flexarm_drake` (``diagrams`` is the repository's
top-level ``diagrams/`` folder, installed as ``flexarm_drake.diagrams``). The modules at
the package's root (``flexarm_drake/io.py``, atomic file writes, and
``flexarm_drake/checks.py``, the shared argument checks) are below every layer: they
import no other module of the package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("model", "control", "systems", "diagrams", "study")
FOLDERS = {
    "model": ROOT / "flexarm_drake" / "model",
    "control": ROOT / "flexarm_drake" / "control",
    "systems": ROOT / "flexarm_drake" / "systems",
    "diagrams": ROOT / "diagrams",
    "study": ROOT / "flexarm_drake" / "study",
}
# Below every layer, at the package's root.
BOTTOM = (ROOT / "flexarm_drake" / "io.py", ROOT / "flexarm_drake" / "checks.py")


def layer_of(module: str) -> int | None:
    """The rank of the layer of an absolute module name; -1 below all; None if not ours."""
    parts = module.split(".")
    if parts[0] != "flexarm_drake":
        return None
    if len(parts) == 1 or parts[1] not in LAYERS:
        return -1
    return LAYERS.index(parts[1])


def imported_modules(path: Path):
    """(line, absolute module name) of every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError(f"{path}:{node.lineno}: use absolute imports")
            yield node.lineno, node.module
            if node.module == "flexarm_drake":
                for alias in node.names:
                    yield node.lineno, f"flexarm_drake.{alias.name}"


def modules_of(layer: str):
    return sorted(FOLDERS[layer].rglob("*.py"))


@pytest.mark.parametrize("layer", LAYERS)
def test_no_layer_imports_from_a_layer_above_it(layer):
    rank = LAYERS.index(layer)
    files = modules_of(layer)
    assert files, f"no modules in the {layer} layer"
    upward = []
    for path in files:
        for line, module in imported_modules(path):
            other = layer_of(module)
            if other is not None and other > rank:
                upward.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not upward, "\n".join(upward)


def test_the_modules_below_the_layers_import_none_of_the_package():
    ours = [
        f"{path.relative_to(ROOT)}:{line} imports {module}"
        for path in BOTTOM
        for line, module in imported_modules(path)
        if layer_of(module) is not None
    ]
    assert not ours, "\n".join(ours)


def test_nothing_is_imported_by_a_computed_name():
    offenders = []
    for layer in LAYERS:
        for path in modules_of(layer):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Call):
                    function = node.func
                    name = getattr(function, "attr", getattr(function, "id", ""))
                    if name in ("import_module", "__import__"):
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_every_module_is_in_a_layer():
    loose = sorted(
        path.name
        for path in (ROOT / "flexarm_drake").glob("*.py")
        if path.name != "__init__.py" and path not in BOTTOM
    )
    assert loose == [], f"modules outside the layers: {loose}"


def test_the_checker_sees_an_upward_import(tmp_path):
    # The rule can fail: a model module importing a study module is reported.
    bad = tmp_path / "bad.py"
    bad.write_text("from flexarm_drake.study.cli import main\nimport numpy\n")
    found = [(line, module) for line, module in imported_modules(bad) if layer_of(module)]
    assert found == [(1, "flexarm_drake.study.cli")]
    assert layer_of("flexarm_drake.study.cli") > LAYERS.index("model")
    assert layer_of("flexarm_drake.io") == -1 and layer_of("numpy") is None


def unannotated_public_functions(path: Path):
    """``name`` of every public function or method of ``path`` missing an annotation."""
    tree = ast.parse(path.read_text(), filename=str(path))

    def visit(body, owner=""):
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                yield from visit(node.body, f"{node.name}.")
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.name.startswith("_") and node.name != "__init__":
                    continue
                arguments = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
                if owner and arguments and arguments[0].arg in ("self", "cls"):
                    arguments = arguments[1:]
                arguments += [a for a in (node.args.vararg, node.args.kwarg) if a]
                returns = node.returns is not None or node.name == "__init__"
                if not returns or any(a.annotation is None for a in arguments):
                    yield f"{path.relative_to(ROOT)}:{node.lineno}: {owner}{node.name}"

    yield from visit(tree.body)


def test_the_public_api_is_annotated():
    paths = [*BOTTOM, *(path for layer in LAYERS for path in modules_of(layer))]
    missing = [name for path in paths for name in unannotated_public_functions(path)]
    assert not missing, "public functions without full annotations:\n" + "\n".join(missing)
