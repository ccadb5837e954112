"""Progress of long runs: simulated time, wall time and an ETA, on stderr.

On a terminal the bar is drawn by ``rich`` (a dependency of emtaichi): it redraws one line in place,
log records printed meanwhile appear above it, and closing it leaves the final line with a newline. In
a log file or CI (no terminal) a line is logged at most every ``log_every`` seconds and once at the end.
"""

from __future__ import annotations

import logging
import sys
import time

log = logging.getLogger(__name__)

__all__ = ["Progress", "eta_text"]

#: No ETA before this fraction of the work and this many wall seconds: the first steps include
#: compilation and warm-up, so an extrapolation from them is far off.
ETA_MIN_FRACTION = 0.02
ETA_MIN_SECONDS = 2.0


def format_duration(s: float | None) -> str:
    """Seconds as ``m:ss`` or ``h:mm:ss``; ``"?"`` when unknown (None, NaN, infinite)."""
    if s is None or s != s or s in (float("inf"), float("-inf")):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{sec:02d}" if h else f"{m:d}:{sec:02d}"


def eta_text(fraction: float, since_first: float, fraction_first: float) -> str:
    """The ETA as text, extrapolated from the rate since the first update (not since the start, which
    includes set-up), or ``"?"`` while too little has been done since then to say."""
    done = fraction - fraction_first
    if fraction >= 1.0:
        return "0:00"
    if done < ETA_MIN_FRACTION or since_first < ETA_MIN_SECONDS or done <= 0:
        return "?"
    return format_duration(since_first * (1.0 - fraction) / done)


class Progress:
    """A progress bar over a simulated-time (or frame) interval.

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
    log_every : float
        Wall seconds between log lines when stderr is not a terminal.
    stream : file, optional
        Where the bar goes (stderr by default).
    work : callable, optional
        ``work(value)``: the cumulative cost of reaching ``value`` (monotone, any unit), for runs whose
        cost per unit of ``value`` changes (a phase with mechanics after one without): the bar and the
        ETA then count work, not ``value``. The ETA uses the rate of the last ``rate_window`` wall
        seconds, so a wrong cost model only misleads before the costlier phase has begun.
    rate_window : float
        Wall seconds over which the ETA's rate is measured.
    """

    def __init__(self, total: float, unit: str = "s", label: str = "", start: float = 0.0,
                 log_every: float = 10.0, stream=None, work=None, rate_window: float = 30.0) -> None:
        self.work = work
        self.rate_window = float(rate_window)
        self._samples: list = []              # (wall time, fraction) of recent updates
        self.total = float(total)
        self.start = float(start)
        self.unit = unit
        self.label = label
        self.log_every = log_every
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._first: tuple[float, float] | None = None   # (wall time, fraction) of the first update
        self._last = time.perf_counter()
        self.value = self.start
        self.closed = False
        self._note: str | None = None      # shown in place of the ETA until the next update
        self._remeasure = False            # the next update starts the ETA's measurement again
        self._rich = None
        if self.tty:
            self._start_rich()

    def _start_rich(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn

        console = Console(file=self.stream)
        self._rich = RichProgress(
            TextColumn("{task.description}"), BarColumn(),
            TextColumn("{task.percentage:>5.1f}%"),
            TextColumn("{task.fields[value]}"), TextColumn("elapsed"), TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"), console=console, transient=False,
            refresh_per_second=5)
        self._rich.start()
        self._task = self._rich.add_task(self.label, total=max(self.total - self.start, 1e-300),
                                         value=self._value_text(), eta="?")

    @property
    def fraction(self) -> float:
        if self.work is not None:
            w0, w1 = self.work(self.start), self.work(self.total)
            span, done = w1 - w0, self.work(self.value) - w0
        else:
            span, done = self.total - self.start, self.value - self.start
        return 1.0 if span <= 0 else min(1.0, max(0.0, done / span))

    def _value_text(self) -> str:
        return f"{self.value:.4g}/{self.total:.4g} {self.unit}"

    def note(self, text: str) -> None:
        """Show ``text`` in place of the ETA until the next :meth:`update` (what the run is doing while
        the bar cannot move, e.g. ``"compiling kernels"`` before a first step)."""
        if self.closed:
            return
        self._note = str(text)
        # what follows a note (a compile, a phase's start) is no rate of the run: the ETA measures anew
        # from the update that ends it, so it never extrapolates a compile
        self._remeasure = True
        if self._rich is not None:
            self._rich.update(self._task, eta=self._note)
        else:
            log.info("%s: %s", self.label, self._note)

    def eta(self) -> str:
        """The ETA as text (``"?"`` until enough is done to extrapolate; a :meth:`note` while one is
        shown)."""
        if self._note is not None:
            return self._note
        if self._first is None:
            return "?"
        now = time.perf_counter()
        if self.work is not None and self._samples and now - self._first[0] > self.rate_window:
            # the rate of the last rate_window seconds: the current phase's
            t_ref, f_ref = next((s for s in self._samples if now - s[0] <= self.rate_window), self._samples[-1])
            if self.fraction >= 1.0:
                return "0:00"
            done = self.fraction - f_ref
            return format_duration((now - t_ref) * (1.0 - self.fraction) / done) if done > 0 else "?"
        return eta_text(self.fraction, now - self._first[0], self._first[1])

    def line(self) -> str:
        f = self.fraction
        width = 24
        filled = int(round(f * width))
        bar = "#" * filled + "-" * (width - filled)
        elapsed = time.perf_counter() - self.t0
        return (f"{self.label} [{bar}] {100 * f:5.1f}%  {self._value_text()}"
                f"  elapsed {format_duration(elapsed)}  ETA {self.eta()}")

    def update(self, value: float) -> None:
        """Report that the run has reached ``value``."""
        if self.closed:
            return
        self.value = float(value)
        self._note = None
        now = time.perf_counter()
        if self._first is None or self._remeasure:
            self._first = (now, self.fraction)
            self._samples = []
            self._remeasure = False
        if self.work is not None and (not self._samples or now - self._samples[-1][0] >= 1.0):
            self._samples.append((now, self.fraction))
            while len(self._samples) > 2 and now - self._samples[1][0] > self.rate_window:
                self._samples.pop(0)
        if self._rich is not None:
            self._rich.update(self._task, completed=self.value - self.start, value=self._value_text(),
                              eta=self.eta())
        elif now - self._last >= self.log_every:
            log.info("%s", self.line())
            self._last = now

    def close(self) -> None:
        """Draw the final state and end the line (idempotent; the runner closes what a scene left open)."""
        if self.closed:
            return
        self.closed = True
        if self._rich is not None:
            self._rich.update(self._task, completed=self.value - self.start, value=self._value_text(),
                              eta=self.eta() if self.fraction < 1.0 else "0:00")
            self._rich.stop()
        else:
            log.info("%s", self.line())

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
