"""Graphviz text of a Drake diagram that is the same for every build of the diagram.

`Diagram.GetGraphvizString` names each system by its `SystemId` (``s14``,
``cluster15diagram``), a process-wide counter, and writes a diagram's edges in the order
of a ``std::map`` keyed by the address of the input port's system, which changes from
run to run. `canonical_graphviz` renames the systems in the order they are declared
(the order they were added to their builders) and sorts each block of edges: the same
graph, the same text. `diagram_graphviz` applies it to a diagram.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # a diagram's text needs no Drake import here
    from pydrake.systems.framework import Diagram
import re

# The lines of Drake's Graphviz output that name a system by its id; labels (system
# and port names) are on other lines and are never rewritten.
_DIGRAPH = re.compile(r"^digraph _(\d+) \{$")
_CLUSTER = re.compile(r"^subgraph (cluster|clusters)(\d+)(diagram|subsystems|in|out) \{$")
_NODE = re.compile(r"^s(\d+)(in|out)? \[")
_ENDPOINT = r"s(\d+)((?:in|out)?:[^\s:]+:[nsew])"
_EDGE = re.compile(rf"^{_ENDPOINT} -> {_ENDPOINT}(.*)$")


def _natural_key(line: str):
    """Sort key comparing the numbers in ``line`` by value (s2 before s10)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", line)]


def canonical_graphviz(dot_text: str) -> str:
    """Drake's Graphviz text with systems renumbered in declaration order, edges sorted.

    Parameters
    ----------
    dot_text : str
        Output of `Diagram.GetGraphvizString`.

    Returns
    -------
    str
        The same graph, system ids replaced by 0, 1, 2, ... in declaration order and
        each run of consecutive edge lines (one diagram's edges) sorted.

    Raises
    ------
    ValueError
        If ``dot_text`` is not a digraph written by Drake, or an edge refers to a
        system that is never declared.
    """
    lines = dot_text.split("\n")
    if not lines or not _DIGRAPH.match(lines[0]):
        raise ValueError(
            "dot_text must be Drake's Graphviz output, starting 'digraph _<id> {'; "
            f"got {lines[0][:40]!r}"
        )
    numbers: dict[str, int] = {}

    def number(system_id: str) -> int:
        return numbers.setdefault(system_id, len(numbers))

    for text in lines:
        for pattern, group in ((_DIGRAPH, 1), (_CLUSTER, 2), (_NODE, 1)):
            match = pattern.match(text)
            if match:
                number(match.group(group))

    def renamed(system_id: str) -> int:
        if system_id not in numbers:
            raise ValueError(f"an edge refers to system s{system_id}, which is not declared")
        return numbers[system_id]

    output, edges = [], []
    for line in lines + [None]:
        edge = _EDGE.match(line) if line is not None else None
        if edge:
            source, source_port, target, target_port, attributes = edge.groups()
            edges.append(
                f"s{renamed(source)}{source_port} -> s{renamed(target)}{target_port}{attributes}"
            )
            continue
        output.extend(sorted(edges, key=_natural_key))
        edges = []
        if line is None:
            break
        if match := _DIGRAPH.match(line):
            line = f"digraph _{renamed(match.group(1))} {{"
        elif match := _CLUSTER.match(line):
            kind, system_id, part = match.groups()
            line = f"subgraph {kind}{renamed(system_id)}{part} {{"
        elif match := _NODE.match(line):
            line = f"s{renamed(match.group(1))}{match.group(2) or ''} [" + line[match.end() :]
        output.append(line)
    return "\n".join(output)


def diagram_graphviz(diagram: Diagram, max_depth: int = 2) -> str:
    """`canonical_graphviz` of ``diagram.GetGraphvizString(max_depth=max_depth)``."""
    return canonical_graphviz(diagram.GetGraphvizString(max_depth=max_depth))
