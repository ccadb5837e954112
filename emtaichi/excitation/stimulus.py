"""Stimuli for the excitation model: timed regional depolarisations, S1-S2, focal pacing.

A :class:`Stimulus` raises ``U`` to at least ``amplitude`` on the nodes of an axis-aligned box while it
is on (``U <- max(U, amplitude)``, applied before each step whose start time lies in an on-window).
Boxes are given in metres in the lattice's coordinates (node ``i`` at ``x = i dx``), half-open:
a node is inside when ``lo <= x < hi``; ``None`` bounds leave an axis unbounded. The application goes
through :meth:`emtaichi.excitation.karma.Excitation.stimulate_box`, one compiled kernel whose bounds are
arguments, so any number of stimuli costs no recompilation.

Protocols:

- :func:`s1s2`: the seed's two-stimulus spiral initiation: a plane wave from the ``y = 0`` edge at
  ``t_s1``, then the half ``x < L/2`` depolarised at ``t_s2`` (0.35 s in the seed);
- :func:`focal_pacing`: a small box around a point (e.g. :func:`top_centre`) every ``period``;
- :class:`StimulusSchedule`: any list of stimuli.
"""

import logging
import math
from dataclasses import dataclass
from typing import Iterable, Optional, Sequence, Tuple

from emtaichi.core import units
from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Stimulus", "StimulusSchedule", "s1s2", "focal_pacing", "top_centre", "plane_wave"]

Bound = Optional[float]


@dataclass(frozen=True)
class Stimulus:
    """A timed regional stimulus.

    Parameters
    ----------
    t_start : float
        Start of the first on-window (s).
    lo, hi : tuple of (float or None)
        Box corners per axis (m); ``None`` for unbounded. Nodes with ``lo <= x < hi`` are stimulated.
    duration : float
        Length of each on-window (s).
    amplitude : float
        Voltage the nodes are raised to (dimensionless; the Karma threshold is about 0.65 at rest).
    period : float
        Repeat interval (s) when ``count > 1``.
    count : int
        Number of on-windows.
    label : str
        Name for logs and records.
    """

    t_start: float
    lo: Tuple[Bound, ...]
    hi: Tuple[Bound, ...]
    duration: float = 2.0 * units.MS
    amplitude: float = 3.0
    period: float = 0.0
    count: int = 1
    label: str = "stimulus"

    def __post_init__(self) -> None:
        for name in ("t_start", "duration", "amplitude", "period"):
            val = getattr(self, name)
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ConfigError(f"stimulus {name} must be a finite number, got {val!r}")
        if self.duration <= 0:
            raise ConfigError(f"stimulus duration must be a number > 0, got {self.duration!r}")
        if not isinstance(self.count, int) or self.count < 1:
            raise ConfigError(f"stimulus count must be an integer >= 1, got {self.count!r}")
        if self.count > 1 and self.period < self.duration:
            raise ConfigError(f"stimulus period must be >= duration ({self.duration:g} s) when count > 1, "
                              f"got {self.period!r}")
        if len(self.lo) != len(self.hi):
            raise ConfigError(f"stimulus lo and hi must have the same length, got {self.lo}, {self.hi}")

    def is_on(self, t: float, dt: float) -> bool:
        """Whether the step that starts at ``t`` lies in an on-window (half a step of tolerance)."""
        rel = t + 0.5 * dt - self.t_start
        if rel < 0:
            return False
        n = int(rel // self.period) if self.count > 1 else 0
        if n >= self.count:
            n = self.count - 1
        return rel - n * (self.period if self.count > 1 else 0.0) < self.duration

    @property
    def t_end(self) -> float:
        """End of the last on-window (s)."""
        return self.t_start + (self.count - 1) * self.period + self.duration

    def index_box(self, shape: Sequence[int], dx: float) -> tuple:
        """Node index bounds ``(lo_idx, hi_idx)`` (half-open) on a lattice of ``shape`` and spacing ``dx``."""
        lo_i, hi_i = [], []
        for d, n in enumerate(shape):
            lo = self.lo[d] if d < len(self.lo) else None
            hi = self.hi[d] if d < len(self.hi) else None
            a = 0 if lo is None else int(math.ceil(lo / dx - 1e-9))
            b = n if hi is None else int(math.ceil(hi / dx - 1e-9))
            lo_i.append(max(0, min(a, n)))
            hi_i.append(max(0, min(b, n)))
        return tuple(lo_i), tuple(hi_i)


class StimulusSchedule:
    """A list of stimuli applied to an :class:`~emtaichi.excitation.karma.Excitation` before each step.

    Parameters
    ----------
    stimuli : iterable of Stimulus
    """

    def __init__(self, stimuli: Iterable[Stimulus] = ()) -> None:
        self.stimuli = list(stimuli)
        self._boxes: dict = {}

    def __iter__(self):
        return iter(self.stimuli)

    def __len__(self) -> int:
        return len(self.stimuli)

    def add(self, stim: Stimulus) -> "StimulusSchedule":
        self.stimuli.append(stim)
        return self

    def extend(self, stims: Iterable[Stimulus]) -> "StimulusSchedule":
        self.stimuli.extend(stims)
        return self

    def apply(self, exc, t: float, dt: float) -> int:
        """Apply every stimulus that is on for the step starting at ``t``; returns how many were."""
        key = (id(exc), tuple(exc.shape), exc.dx)
        boxes = self._boxes.get(key)
        if boxes is None:
            boxes = [s.index_box(exc.shape, exc.dx) for s in self.stimuli]
            for s, (lo, hi) in zip(self.stimuli, boxes):
                if any(h <= l for l, h in zip(lo, hi)):
                    log.warning("stimulus %s covers no node of the lattice", s.label)
            self._boxes = {key: boxes}
        n = 0
        for s, (lo, hi) in zip(self.stimuli, boxes):
            if s.is_on(t, dt):
                exc.stimulate_box(lo, hi, s.amplitude)
                n += 1
        return n

    @property
    def t_end(self) -> float:
        return max((s.t_end for s in self.stimuli), default=0.0)


def _none(ndim: int) -> list:
    return [None] * ndim


def plane_wave(ndim: int, axis: int = 1, width: float = 0.9 * units.MM, t_start: float = 0.0,
               duration: float = 2.0 * units.MS, amplitude: float = 3.0) -> Stimulus:
    """A stimulus on the slab ``0 <= x_axis < width``: a plane wave travelling in +axis."""
    lo, hi = _none(ndim), _none(ndim)
    hi[axis] = width
    return Stimulus(t_start, tuple(lo), tuple(hi), duration, amplitude, label=f"plane wave axis {axis}")


def s1s2(shape: Sequence[int], dx: float, t_s1: float = 0.0, t_s2: float = 0.35,
         s1_width: float = 0.9 * units.MM, s2_fraction: float = 0.5, duration: float = 2.0 * units.MS,
         amplitude: float = 3.0) -> StimulusSchedule:
    """The seed's S1-S2 protocol on a 2D or 3D lattice.

    S1 excites ``y < s1_width`` at ``t_s1`` (a plane wave in +y); S2 depolarises ``x < s2_fraction L``
    at ``t_s2``, with ``L = nx dx`` the tissue length along x (cells tile ``[-dx/2, L - dx/2]``).
    """
    ndim = len(shape)
    if ndim < 2:
        raise ConfigError(f"S1-S2 needs a 2D or 3D lattice, got shape {tuple(shape)}")
    if not 0.0 < s2_fraction <= 1.0:
        raise ConfigError(f"s2_fraction must be a number in (0, 1], got {s2_fraction!r}")
    if t_s2 <= t_s1:
        raise ConfigError(f"t_s2 must be > t_s1 = {t_s1:g} s, got {t_s2!r}")
    s1 = plane_wave(ndim, 1, s1_width, t_s1, duration, amplitude)
    lo, hi = _none(ndim), _none(ndim)
    hi[0] = s2_fraction * shape[0] * dx - 0.5 * dx
    s2 = Stimulus(t_s2, tuple(lo), tuple(hi), duration, amplitude, label="S2 half")
    return StimulusSchedule([Stimulus(s1.t_start, s1.lo, s1.hi, s1.duration, s1.amplitude, label="S1"),
                             s2])


def top_centre(shape: Sequence[int], dx: float) -> tuple:
    """Coordinates (m) of the centre of the top surface (``z = (nz - 1) dx``; 2D: the centre)."""
    c = [0.5 * (n - 1) * dx for n in shape]
    if len(shape) == 3:
        c[2] = (shape[2] - 1) * dx
    return tuple(c)


def focal_pacing(point: Sequence[float], period: float, count: int, radius: float = 0.6 * units.MM,
                 t_start: float = 0.0, duration: float = 2.0 * units.MS,
                 amplitude: float = 3.0) -> Stimulus:
    """Periodic pacing of the box ``|x - point| <= radius`` per axis, ``count`` times every ``period``."""
    if period <= 0:
        raise ConfigError(f"period must be a number > 0, got {period!r}")
    eps = 1e-12
    lo = tuple(float(p) - radius - eps for p in point)
    hi = tuple(float(p) + radius + eps for p in point)
    return Stimulus(t_start, lo, hi, duration, amplitude, period=period, count=int(count),
                    label="focal pacing")
