"""The diagram's Graphviz text is the same for every build, and is the same graph as
Drake's: same systems, labels and wiring."""

import random
import re

import pytest

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.study.graphviz import canonical_graphviz, diagram_graphviz

EDGE = re.compile(r"^s(\d+)((?:in|out)?:\S+) -> s(\d+)((?:in|out)?:\S+)(.*)$")


@pytest.fixture(scope="module")
def reference_and_gains():
    reference = equilibrium_transition_reference(duration=1.0, rest_before=0.2, rest_after=0.2)
    return reference, lqr_tracking.compute_gains(reference)


def build(reference_and_gains):
    reference, gains = reference_and_gains
    return lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains).diagram


def wiring(dot: str):
    """What the graph says, free of system ids: every line that is not an edge or a
    declaration, in order, and the edges as sorted (source system name, its port,
    target system name, its port, attributes)."""
    names, pending, lines = {}, None, []
    for line in dot.splitlines():
        declared = re.match(r"^(?:s|subgraph cluster)(\d+)(?: \[|diagram \{)", line)
        if declared:
            pending = declared.group(1)
        elif line.startswith("name=") and pending is not None:
            names[pending], pending = line, None
        if not EDGE.match(line):
            lines.append(re.sub(r"^(digraph _|subgraph clusters?|s)\d+", r"\1#", line))
    matches = (EDGE.match(line) for line in dot.splitlines())
    edges = sorted(
        (names[a], port_a, names[b], port_b, rest)
        for a, port_a, b, port_b, rest in (match.groups() for match in matches if match)
    )
    return lines, edges


def test_two_builds_give_the_same_text(reference_and_gains):
    first = build(reference_and_gains)
    second = build(reference_and_gains)
    # Drake names systems by a process-wide id: the raw texts differ in their names.
    assert first.GetGraphvizString(max_depth=2) != second.GetGraphvizString(max_depth=2)
    text = diagram_graphviz(first)
    assert diagram_graphviz(second) == text
    assert text.startswith("digraph _0 {\n") and re.search(r"\ns[1-9]\d* \[", text)


def test_canonical_text_is_drakes_graph(reference_and_gains):
    raw = build(reference_and_gains).GetGraphvizString(max_depth=2)
    canonical = canonical_graphviz(raw)
    assert canonical.count("\n") == raw.count("\n")
    lines, edges = wiring(canonical)
    assert (lines, edges) == wiring(raw)
    assert len(edges) > 10 and any("name=tvlqr_controller" in edge for edge in edges)


def test_edge_order_and_system_ids_do_not_matter(reference_and_gains):
    """Shuffling the edges of every block and shifting every system id, as another run
    or another build may, leaves the canonical text as it was."""
    raw = build(reference_and_gains).GetGraphvizString(max_depth=2)
    shifted = re.sub(
        r"(?m)(^digraph _|^subgraph clusters?|^s|-> s)(\d+)",
        lambda match: f"{match.group(1)}{int(match.group(2)) + 1000}",
        raw,
    )
    lines, block, generator = [], [], random.Random(3)
    for line in shifted.split("\n") + [None]:
        if line is not None and EDGE.match(line):
            block.append(line)
            continue
        generator.shuffle(block)
        lines.extend(block)
        block = []
        if line is not None:
            lines.append(line)
    shuffled = "\n".join(lines)
    assert shuffled != shifted
    assert canonical_graphviz(shuffled) == canonical_graphviz(raw)


def test_text_that_is_not_drakes_is_rejected():
    with pytest.raises(ValueError, match="must be Drake's Graphviz output"):
        canonical_graphviz("graph G { a -- b }")
    with pytest.raises(ValueError, match="refers to system s7, which is not declared"):
        canonical_graphviz("digraph _1 {\ns7:y0:e -> s8:u0:w\n}")
