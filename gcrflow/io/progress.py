"""Progress of a long stage: a bar on a terminal, a log line every few seconds otherwise.

``datasets.md``: "Long runs show a progress bar on a terminal and a log line every few
seconds otherwise." A stage makes one :class:`Progress` and calls :meth:`Progress.update`
after each cycle with how far it is (``done`` of ``total``, in the stage's own measure:
porosity reduced so far against the reduction asked for, strain against the maximum strain,
penetration against the maximum penetration) and a short text of the current values::

    progress = Progress("prepare", total=1.0, interval_s=5.0)
    for cycle in ...:
        progress.update(fraction, f"porosity {p:.4f} (target {target:.4f})")
    progress.close("done")

On a terminal (standard error is a TTY) the bar is redrawn in place at most 5 times a
second: ``gcrflow: prepare [#########...........]  45% porosity 0.2310 (target 0.2000)``;
otherwise (a log file, Snakemake) a ``gcrflow: prepare: 45% porosity ...`` line is logged at
most every ``interval_s`` seconds. Nothing is shown when the ``gcrflow`` logger is above
INFO (``gcrflow -q``).
"""

from __future__ import annotations

import logging
import math
import sys
import time
from typing import IO

__all__ = ["Progress"]

log = logging.getLogger("gcrflow")

#: bar width in characters and the shortest time between two redraws (s)
BAR_WIDTH = 24
REDRAW_S = 0.2


class Progress:
    """A progress reporter for one stage run (see the module docstring)."""

    def __init__(self, label: str, total: float = 1.0, *, interval_s: float = 5.0,
                 stream: IO[str] | None = None, tty: bool | None = None):
        self.label = label
        self.total = float(total)
        self.interval_s = float(interval_s)
        self._stream = stream
        self._tty = tty
        self._last = -math.inf
        self._drawn = False
        self.started = time.perf_counter()

    @property
    def stream(self) -> IO[str]:
        return self._stream if self._stream is not None else sys.stderr

    @property
    def enabled(self) -> bool:
        return log.isEnabledFor(logging.INFO)

    @property
    def tty(self) -> bool:
        if self._tty is not None:
            return self._tty
        isatty = getattr(self.stream, "isatty", None)
        return bool(isatty and isatty())

    def fraction(self, done: float) -> float:
        """``done / total`` clipped to [0, 1] (0 for a NaN)."""
        if not (self.total > 0) or not math.isfinite(done):
            return 0.0
        return min(1.0, max(0.0, done / self.total))

    def line(self, done: float, text: str = "") -> str:
        """The text shown for ``done``: a bar on a terminal, a percentage otherwise."""
        f = self.fraction(done)
        if self.tty:
            filled = int(round(f * BAR_WIDTH))
            bar = "#" * filled + "." * (BAR_WIDTH - filled)
            return f"gcrflow: {self.label} [{bar}] {100 * f:3.0f}% {text}".rstrip()
        return f"{self.label}: {100 * f:.0f}% {text}".rstrip()

    def update(self, done: float, text: str = "", force: bool = False) -> None:
        """Report progress ``done`` (of ``total``) with ``text``; rate-limited unless
        ``force``."""
        if not self.enabled:
            return
        now = time.perf_counter()
        wait = REDRAW_S if self.tty else self.interval_s
        if not force and now - self._last < wait:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r\033[K" + self.line(done, text))
            self.stream.flush()
            self._drawn = True
        else:
            log.info("%s", self.line(done, text))

    def close(self, text: str = "") -> None:
        """End the bar (a newline on a terminal) and log ``text`` if given."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
        if text and self.enabled:
            log.info("%s: %s", self.label, text)
