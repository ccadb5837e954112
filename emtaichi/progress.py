"""Progress of long runs: simulated time, wall time and an ETA, on stderr."""

from __future__ import annotations

import logging
import sys
import time

log = logging.getLogger(__name__)

__all__ = ["Progress"]


def _fmt_seconds(s: float) -> str:
    if s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{sec:02d}" if h else f"{m:d}:{sec:02d}"


class Progress:
    """A progress bar over a simulated-time (or frame) interval.

    On a terminal it redraws one line; otherwise (CI, logs) it logs at most every ``log_every``
    seconds of wall time. The ETA extrapolates the wall time per unit of progress so far.

    Parameters
    ----------
    total : float
        End value of the quantity passed to :meth:`update` (e.g. the simulated end time in s).
    unit : str
        Unit of that quantity, shown after the numbers.
    label : str
        Name shown in front of the bar (usually the scene name).
    start : float
        Start value of the quantity.
    """

    def __init__(self, total: float, unit: str = "s", label: str = "", start: float = 0.0,
                 log_every: float = 10.0, stream=None) -> None:
        self.total = float(total)
        self.start = float(start)
        self.unit = unit
        self.label = label
        self.log_every = log_every
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last = -float("inf")
        self.value = self.start

    @property
    def fraction(self) -> float:
        span = self.total - self.start
        return 1.0 if span <= 0 else min(1.0, max(0.0, (self.value - self.start) / span))

    def eta(self) -> float:
        f = self.fraction
        elapsed = time.perf_counter() - self.t0
        return float("inf") if f <= 0 else elapsed * (1.0 - f) / f

    def line(self) -> str:
        f = self.fraction
        width = 24
        filled = int(round(f * width))
        bar = "#" * filled + "-" * (width - filled)
        elapsed = time.perf_counter() - self.t0
        return (f"{self.label} [{bar}] {100 * f:5.1f}%  {self.value:.4g}/{self.total:.4g} {self.unit}"
                f"  elapsed {_fmt_seconds(elapsed)}  ETA {_fmt_seconds(self.eta())}")

    def update(self, value: float) -> None:
        """Report that the run has reached ``value``."""
        self.value = float(value)
        now = time.perf_counter()
        if self.tty:
            if now - self._last > 0.2 or self.fraction >= 1.0:
                self.stream.write("\r" + self.line())
                self.stream.flush()
                self._last = now
        elif now - self._last >= self.log_every:
            log.info("%s", self.line())
            self._last = now

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
        else:
            log.info("%s", self.line())

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
