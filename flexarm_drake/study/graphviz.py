"""Graphviz text of a Drake diagram that is the same for every build of the diagram.

`Diagram.GetGraphvizString` names each system by its ``SystemId`` (``s14``), a
process-wide counter, and orders a diagram's edges by the addresses of systems, which
change from run to run. `canonical_graphviz` renumbers the systems in declaration order
and sorts each block of edges; `diagram_graphviz` applies it to a diagram.
"""

from __future__ import annotations

import itertools
import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # a diagram's text needs no Drake import here
    from pydrake.systems.framework import Diagram

# The lines of Drake's Graphviz output that name a system by its id; labels (system
# and port names) are on other lines and are never rewritten.
_DIGRAPH = re.compile(r"^digraph _(\d+) \{$")
_CLUSTER = re.compile(r"^subgraph (cluster|clusters)(\d+)(diagram|subsystems|in|out) \{$")
_NODE = re.compile(r"^s(\d+)(in|out)? \[")
_ENDPOINT = r"s(\d+)((?:in|out)?:[^\s:]+:[nsew])"
_EDGE = re.compile(rf"^{_ENDPOINT} -> {_ENDPOINT}(.*)$")


def _natural_key(line: str) -> list[int | str]:
    """Sort key comparing the numbers in ``line`` by value (s2 before s10)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", line)]


def canonical_graphviz(dot_text: str) -> str:
    """Drake's Graphviz text with systems renumbered in declaration order, edges sorted.

    ``dot_text`` is the output of `Diagram.GetGraphvizString`; in the text returned
    system ids are 0, 1, 2, ... in declaration order and each run of consecutive edge
    lines (one diagram's edges) is sorted. Raises ValueError if ``dot_text`` is not a
    digraph written by Drake, or an edge refers to a system that is never declared.
    """
    lines = dot_text.split("\n")
    if not lines or not _DIGRAPH.match(lines[0]):
        raise ValueError(
            "dot_text must be Drake's Graphviz output, starting 'digraph _<id> {'; "
            f"got {lines[0][:40]!r}"
        )
    # Each pattern with the groups that hold a system id; declarations first.
    patterns = ((_DIGRAPH, (1,)), (_CLUSTER, (2,)), (_NODE, (1,)), (_EDGE, (1, 3)))
    numbers: dict[str, int] = {}
    for text in lines:
        for pattern, groups in patterns[:3]:
            if match := pattern.match(text):
                numbers.setdefault(match.group(groups[0]), len(numbers))

    def renamed_line(line: str) -> str:
        for pattern, groups in patterns:
            if match := pattern.match(line):
                pieces, end = [], 0
                for group in groups:
                    system_id = match.group(group)
                    if system_id not in numbers:
                        raise ValueError(
                            f"an edge refers to system s{system_id}, which is not declared"
                        )
                    pieces += [line[end : match.start(group)], str(numbers[system_id])]
                    end = match.end(group)
                return "".join(pieces) + line[end:]
        return line

    output = []
    for is_edge, block in itertools.groupby(lines, key=lambda line: bool(_EDGE.match(line))):
        block_lines = [renamed_line(line) for line in block]
        output.extend(sorted(block_lines, key=_natural_key) if is_edge else block_lines)
    return "\n".join(output)


def diagram_graphviz(diagram: Diagram, max_depth: int = 2) -> str:
    """`canonical_graphviz` of ``diagram.GetGraphvizString(max_depth=max_depth)``."""
    return canonical_graphviz(diagram.GetGraphvizString(max_depth=max_depth))
