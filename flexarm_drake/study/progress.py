"""Progress of long work: bars on a terminal, plain log lines elsewhere (CI, files).

The reporter is passed from the CLI down to the tasks; the numerical code only takes
callbacks (``on_progress=bar.update``). On a terminal a bar redraws in place (at most
10 times a second); elsewhere it logs a line when it starts and one when it ends.
"""

from __future__ import annotations

import time
from typing import TextIO


class Bar:
    """One unit of long work with a known total; use as a context manager."""

    def __init__(self, reporter: Progress, label: str, total: float, unit: str) -> None:
        self._reporter, self.label, self.total, self.unit = reporter, label, float(total), unit
        self.done = self._start = self._last_draw = 0.0

    def __enter__(self) -> Bar:
        self._start = time.perf_counter()
        self._reporter._bar_started(self)
        return self

    def __exit__(self, kind, error, traceback) -> None:
        self._reporter._bar_finished(self, failed=kind is not None)

    @property
    def elapsed_s(self) -> float:
        """Wall time [s] since the bar started."""
        return time.perf_counter() - self._start

    def update(self, done: float) -> None:
        """Set the amount done so far (in the bar's unit)."""
        self.done = min(float(done), self.total)
        now = time.perf_counter()
        if now - self._last_draw >= 0.1 or self.done >= self.total:
            self._last_draw = now
            self._reporter._bar_updated(self)


class Progress:
    """A reporter writing to ``stream``.

    Parameters
    ----------
    stream : text stream or None
        Where to write; None is silent.
    interactive : bool, optional
        Draw bars in place; None means "if ``stream`` is a terminal".
    """

    WIDTH = 28

    def __init__(self, stream: TextIO | None = None, interactive: bool | None = None) -> None:
        self.stream = stream
        if interactive is None:
            interactive = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.interactive = interactive

    def log(self, message: str) -> None:
        """One line of log."""
        if self.stream is not None:
            self.stream.write(f"{message}\n")
            self.stream.flush()

    def detail(self, message: str) -> None:
        """One indented line of log: a step inside a task."""
        self.log(f"  {message}")

    def bar(self, label: str, total: float, unit: str = "") -> Bar:
        """A bar for ``total`` units of work (e.g. seconds of simulated time)."""
        return Bar(self, label, total, unit)

    def _bar_started(self, bar: Bar) -> None:
        if not self.interactive:
            self.detail(f"{bar.label} ...")

    def _bar_updated(self, bar: Bar) -> None:
        if self.stream is None or not self.interactive:
            return
        fraction = bar.done / bar.total if bar.total > 0 else 1.0
        filled = int(round(fraction * self.WIDTH))
        line = (
            f"\r  {bar.label:<40.40} [{'#' * filled}{'.' * (self.WIDTH - filled)}] "
            f"{bar.done:8.2f}/{bar.total:g} {bar.unit} {bar.elapsed_s:6.1f} s"
        )
        self.stream.write(line)
        self.stream.flush()

    def _bar_finished(self, bar: Bar, failed: bool) -> None:
        if self.stream is not None and self.interactive:
            self.stream.write("\r\x1b[2K")
        self.detail(f"{bar.label}: {'failed' if failed else 'done'} in {bar.elapsed_s:.2f} s")


def silent() -> Progress:
    """A reporter that writes nothing."""
    return Progress(None)
