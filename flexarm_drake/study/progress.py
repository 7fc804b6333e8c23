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
        if not self._reporter.interactive:
            self._reporter.detail(f"{self.label} ...")
        return self

    def __exit__(self, kind, error, traceback) -> None:
        reporter = self._reporter
        if reporter.stream is not None and reporter.interactive:
            reporter.stream.write("\r\x1b[2K")
        reporter.detail(f"{self.label}: {'failed' if kind else 'done'} in {self.elapsed_s:.2f} s")

    @property
    def elapsed_s(self) -> float:
        """Wall time [s] since the bar started."""
        return time.perf_counter() - self._start

    def update(self, done: float) -> None:
        """Set the amount done so far (in the bar's unit)."""
        self.done = min(float(done), self.total)
        stream, width = self._reporter.stream, self._reporter.WIDTH
        if stream is None or not self._reporter.interactive:
            return
        now = time.perf_counter()
        if now - self._last_draw >= 0.1 or self.done >= self.total:
            self._last_draw = now
            filled = int(round((self.done / self.total if self.total > 0 else 1.0) * width))
            stream.write(
                f"\r  {self.label:<40.40} [{'#' * filled}{'.' * (width - filled)}] "
                f"{self.done:8.2f}/{self.total:g} {self.unit} {self.elapsed_s:6.1f} s"
            )
            stream.flush()


class Progress:
    """A reporter writing to ``stream`` (None: silent); bars drawn in place when
    ``interactive`` (None: when ``stream`` is a terminal)."""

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


def silent() -> Progress:
    """A reporter that writes nothing."""
    return Progress(None)
