"""Sphinx configuration of the API reference (`make docs`; tests/test_api_docs.py).

Sphinx rather than mkdocstrings because the docstrings follow numpydoc, whose single
backticks are the reST default role: with ``default_role = "py:obj"`` and ``nitpicky``,
every `name` is a cross-reference that Sphinx resolves, and one that resolves to nothing
is a warning (an error under ``-W``). mkdocstrings would render the same backticks as
plain code and check nothing. numpydoc's other convention, a parameter's name in single
backticks, is kept: `literal_parameter_names` makes those literals before Sphinx reads
them. The pages of docs/ are Markdown (MyST), readable on GitHub as they are.

The package is documented as installed (``pip install -e``), so ``diagrams/`` is imported
as ``flexarm_drake.diagrams``. Nothing is fetched at build time: no intersphinx, so a
reference into another project (numpy, pydrake, ...) is left unresolved on purpose
(`resolve_by_import`), and the theme (furo) ships its own assets.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import inspect
import re
import sys
import unicodedata

import flexarm_drake

project = "flexarm-drake"
release = version = flexarm_drake.__version__
extensions = ["sphinx.ext.autodoc", "numpydoc", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"

default_role = "py:obj"
nitpicky = True
# A module's own members, not what its __all__ re-exports (documented at home).
autodoc_default_options = {"members": True, "member-order": "bysource", "ignore-module-all": True}
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()

myst_heading_anchors = 3
html_theme = "furo"
html_title = f"flexarm-drake {release}"
html_static_path: list[str] = []
html_copy_source = False
html_show_sourcelink = False

# Other projects' namespaces whose names a docstring may quote unqualified
# (`MultibodyPlant`, `Figure`), and the aliases it may quote them by (`pd.DataFrame`).
EXTERNAL_NAMESPACES = ("pydrake.all", "matplotlib.figure", "dask.distributed")
ALIASES = {"np": "numpy", "pd": "pandas", "plt": "matplotlib.pyplot"}

# A dotted Python name, then optionally a call: `name`, `Class.method`, `f(x, y)`.
DOTTED_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
CALL = re.compile(r"([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)\(.*\)")
# `name`, not preceded by a backtick or a role's colon, not followed by a backtick or `_`.
SINGLE_BACKTICKS = re.compile(r"(?<![`:\w])`([^`\n]+)`(?![`_])")


def own_names(obj: object) -> set[str]:
    """The names a docstring of ``obj`` may quote as literals: its parameters and fields.

    A method's docstring may quote those of its class too (`factor` of ``Helper(factor)``).
    """
    function = obj.fget if isinstance(obj, property) else obj
    names: set[str] = set()
    targets = [function]
    if inspect.isclass(obj):
        targets.append(obj.__init__)  # type: ignore[misc]
        if dataclasses.is_dataclass(obj):
            names.update(field.name for field in dataclasses.fields(obj))
    for target in targets:
        try:
            names.update(inspect.signature(target).parameters)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            pass
    qualname = getattr(function, "__qualname__", "")
    module = sys.modules.get(getattr(function, "__module__", None) or "")
    if not inspect.isclass(obj) and "." in qualname and module is not None:
        owner = walk(module, qualname.split(".")[:-1])
        if inspect.isclass(owner):
            names |= own_names(owner)
    return names


def literal_parameter_names(app, what, name, obj, options, lines) -> None:
    """Make `param` (a name of ``obj``'s own parameters or fields) the literal ``param``.

    numpydoc quotes a parameter's name in single backticks; every other single-backtick
    text stays a cross-reference, which must resolve.
    """
    names = own_names(obj)

    def replace(match: re.Match[str]) -> str:
        text = match.group(1)
        if text in names:
            return f"``{text}``"
        if DOTTED_NAME.fullmatch(text):
            return match.group(0)
        call = CALL.fullmatch(text)
        if call:  # `f(x, y)`: shown as written, a reference to f
            return f":py:obj:`{text} <{call.group(1)}>`"
        return f"``{text}``"  # code, not a name: `x[0] = 1`

    lines[:] = [SINGLE_BACKTICKS.sub(replace, line) for line in lines]


MISSING = object()


@functools.cache
def lookup(target: str, module_name: str | None, class_name: str | None) -> object:
    """What ``target`` names in Python, seen from the module (and class) that quotes it.

    The first part is looked up in the class, the module's globals, as a module of its
    own, then in `EXTERNAL_NAMESPACES`; the rest by attribute (a dataclass's fields
    count). `MISSING` when it names nothing.
    """
    parts = target.split(".")
    if parts[0] in ALIASES:
        parts = ALIASES[parts[0]].split(".") + parts[1:]
    module = importlib.import_module(module_name) if module_name else None
    owner = walk(module, class_name.split(".")) if class_name else MISSING
    scopes = [owner, module]
    for split in range(len(parts), 0, -1):  # `pydrake.systems.framework.Diagram`
        try:
            scopes.append({parts[0]: importlib.import_module(".".join(parts[:split]))})
        except ImportError:
            continue
        parts = [parts[0], *parts[split:]]
        break
    scopes += [importlib.import_module(name) for name in EXTERNAL_NAMESPACES]
    for scope in scopes:
        obj = walk(scope, parts)
        if obj is not MISSING:
            return obj
    return MISSING


def walk(obj: object, parts: list[str]) -> object:
    """``obj.a.b`` for parts ``["a", "b"]``, or `MISSING`."""
    for name in parts:
        if obj is MISSING or obj is None:
            return MISSING
        obj = member(obj, name)
    return obj


def member(obj: object, name: str) -> object:
    if isinstance(obj, dict):
        return obj.get(name, MISSING)
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        fields = {field.name: field for field in dataclasses.fields(obj)}
        if name in fields:
            return fields[name]
    found = getattr(obj, name, MISSING)
    if found is MISSING:  # pydrake's templates: System_[AutoDiffXd] is System_𝓣AutoDiffXd𝓤
        for candidate in dir(obj):
            if unicodedata.normalize("NFKC", candidate) == name:
                return getattr(obj, candidate)
    return found


def nearest(candidates: dict[str, object], module_name: str | None) -> str | None:
    """The candidate (name: object) in the quoting module's package, else the only one.

    Candidates that are one object (a class and the modules that import it) are one.
    """
    package = (module_name or "").rpartition(".")[0]
    inside = {name: obj for name, obj in candidates.items() if name.startswith(package + ".")}
    for pool in (inside, candidates):
        if pool and len({id(obj) for obj in pool.values()}) == 1:
            return min(pool, key=len)
    return None


def resolve_by_import(app, env, node, contnode):
    """Resolve a Python reference Sphinx did not find by what the name is in Python.

    A name the quoting module imports (`as_tracking_reference` where it is imported)
    or one that a single module of ours defines (`MpcController` anywhere, the nearest
    if several packages do) links to its documented home; a name of another project
    (pydrake, numpy, ...) or of ours that the reference does not show (a private
    class, a constant) is shown as code. A name that names nothing is left
    unresolved: under ``nitpicky`` and ``-W``, the dangling reference fails the build.
    """
    if node.get("refdomain") != "py":
        return None
    target, module_name = node["reftarget"], node.get("py:module")
    domain = env.get_domain("py")
    obj = lookup(target, module_name, node.get("py:class"))
    if obj is MISSING:  # a name of another of our modules: `MpcController`, `lqr_tracking.run`
        documented = {name: name for name in domain.objects if name.endswith("." + target)}
        canonical = nearest(documented, module_name)
        if canonical is not None:
            return domain.resolve_xref(
                env, node["refdoc"], app.builder, "obj", canonical, node, contnode
            )
        defined = {name: lookup(target, name, None) for name in domain.modules}
        home = nearest({k: v for k, v in defined.items() if v is not MISSING}, module_name)
        obj = MISSING if home is None else defined[home]
    if obj is MISSING:
        return None
    home = getattr(obj, "__module__", None)
    qualname = getattr(obj, "__qualname__", None)
    if inspect.ismodule(obj):
        home, qualname = obj.__name__, None
    if isinstance(home, str) and home.startswith("flexarm_drake"):
        canonical = f"{home}.{qualname}" if qualname else home
        if canonical in domain.objects:
            return domain.resolve_xref(
                env, node["refdoc"], app.builder, "obj", canonical, node, contnode
            )
    return contnode


@functools.cache
def foreign_packages() -> frozenset[str]:
    """Top-level names of the standard library and of installed packages but ours."""
    installed = importlib.metadata.packages_distributions()
    return frozenset(sys.stdlib_module_names | set(installed)) - {"flexarm_drake"}


def skip_foreign_member(app, what, name, obj, skip, options) -> bool | None:
    """Skip a class another project defines (pydrake's, imported by a module of ours)."""
    home = getattr(obj, "__module__", None)
    if inspect.isclass(obj) and isinstance(home, str):
        if home.split(".")[0] in foreign_packages():
            return True
    return None


def setup(app) -> dict:
    # Before numpydoc (priority 500) turns the sections into reST.
    app.connect("autodoc-process-docstring", literal_parameter_names, priority=400)
    app.connect("autodoc-skip-member", skip_foreign_member)
    app.connect("missing-reference", resolve_by_import)
    return {"parallel_read_safe": True}
