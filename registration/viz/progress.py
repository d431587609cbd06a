"""The command line's progress display for long registrations: one line on stderr, rewritten in place.

A registration of a few hundred milliseconds shows nothing; one that runs longer than
``delay`` seconds (a full-resolution cloud, a thorough verification's restarts, the numpy loop on a
large level) shows its level, iteration, cost and inlier count, at most ``rate`` times a second,
and the line is erased when the registration ends, so the result prints as without it. It is
``RunContext.progress``, called by our loop after every iteration (both the compiled core and
the numpy loop), and writes only to a terminal.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["ProgressLine"]


class ProgressLine:
    """``(level, iteration, cost, n_inliers) -> None``, drawing one status line on a terminal.

    Parameters
    ----------
    stream : text stream, optional
        Where to draw (default ``sys.stderr``); nothing is drawn unless it is a terminal, or
        ``force`` is set.
    delay : float
        Seconds after the first call before anything is drawn.
    rate : float
        Most redraws per second.
    force : bool
        Draw even when ``stream`` is not a terminal (tests).
    """

    def __init__(self, stream: TextIO | None = None, delay: float = 0.5, rate: float = 10.0,
                 force: bool = False) -> None:
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = force or bool(isatty is not None and isatty())
        self.delay = delay
        self.period = 1.0 / rate
        self._start: float | None = None
        self._last = -1e300
        self._width = 0
        self.calls = 0

    def __call__(self, level: int, iteration: int, cost: float, n_inliers: int) -> None:
        self.calls += 1
        if not self.enabled:
            return
        now = time.monotonic()
        if self._start is None:
            self._start = now
        if now - self._start < self.delay or now - self._last < self.period:
            return
        self._last = now
        text = (f"registering: level {level + 1}, iteration {iteration + 1}, cost {cost:.3g}, "
                f"{n_inliers} pairs, {now - self._start:.1f} s")
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)

    def close(self) -> None:
        """Erase the line (if one was drawn)."""
        if self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0
