"""Progress reports: log lines when not on a terminal, bars redrawn in place on one, and
simulations that report their simulated time to a bar."""

import io

import pytest

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.study import progress


def test_plain_stream_gets_one_line_per_start_and_end():
    stream = io.StringIO()
    reporter = progress.Progress(stream)
    assert not reporter.interactive
    with reporter.bar("scenario A", total=10.0, unit="s") as bar:
        bar.update(5.0)
        bar.update(10.0)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "  scenario A ..."
    assert lines[1].startswith("  scenario A: done in ")
    assert len(lines) == 2 and "\r" not in stream.getvalue()


def test_terminal_redraws_the_bar_in_place():
    stream = io.StringIO()
    reporter = progress.Progress(stream, interactive=True)
    with reporter.bar("scenario B", total=4.0, unit="s") as bar:
        bar.update(4.0)
    text = stream.getvalue()
    assert "\r  scenario B" in text and "#" * progress.Progress.WIDTH in text
    assert text.rstrip().endswith("s") and "scenario B: done" in text


def test_failed_work_is_reported_as_failed():
    stream = io.StringIO()
    reporter = progress.Progress(stream)
    with pytest.raises(RuntimeError), reporter.bar("scenario C", total=1.0):
        raise RuntimeError("boom")
    assert "scenario C: failed" in stream.getvalue()


def test_silent_reporter_writes_nothing():
    reporter = progress.silent()
    assert reporter.stream is None and not reporter.interactive
    with reporter.bar("quiet", total=1.0) as bar:
        bar.update(1.0)
    reporter.log("nothing")


def test_a_simulation_reports_its_progress_to_the_bar():
    reference = equilibrium_transition_reference(duration=3.0, rest_before=1.0, rest_after=1.0)
    stream = io.StringIO()
    reporter = progress.Progress(stream, interactive=True)
    seen = []
    with reporter.bar("LQR", total=reference.duration, unit="s") as bar:

        def record(done):
            seen.append(done)
            bar.update(done)

        lqr_tracking.run(reference, on_progress=record)
    assert seen == pytest.approx([1.0, 2.0, reference.duration])
    assert f"{reference.duration:8.2f}/{reference.duration:g} s" in stream.getvalue()
