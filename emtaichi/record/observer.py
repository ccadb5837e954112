"""Observers of a running scene, and the streamed (window-by-window) analysis the runner does for them.

This module sits below both the runner (:mod:`emtaichi.run.context`) and the observers it drives (the rerun
recorder, :mod:`emtaichi.record.rerun_log`), so neither imports the other. It needs numpy and the
analysis package only.
"""

from __future__ import annotations

import logging
from typing import Any, Callable, Mapping

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Observer", "StreamedAnalysis"]


class Observer:
    """Something that watches a running scene on the record's cadence (e.g. the rerun recorder).

    Subclasses override what they need. Observers never change the state they are shown.
    """

    def on_frame(self, t: float, fields: Mapping[str, np.ndarray]) -> None:
        """A frame was appended to the record at time ``t``."""

    def on_analysis(self, kind: str, times: np.ndarray, data: Mapping[str, Any]) -> None:
        """An analysis window is complete (``kind`` e.g. ``"mech"`` or ``"elec"``).

        ``data`` may hold ``phase`` and ``amplitude`` (``[t, x, y(, z)]``), ``singularities`` and
        ``tips`` tables (``frame`` counted from ``times[0]``) and ``first_frame``, the run's index of
        ``times[0]``.
        """

    def on_results(self, t: float | None, values: Mapping[str, float], step: int | None = None) -> None:
        """Scalar results of the scene (``ctx.result``): at simulated time ``t``, at run ``step`` of a
        scene made of separate runs, or (both None) at the end."""

    def close(self, ok: bool) -> None:
        """The run ended (``ok`` False after an exception or a signal)."""


class StreamedAnalysis:
    """Hilbert phase, amplitude and singularities of one field, window by window as frames arrive.

    Each completed window is handed to ``emit(kind, times, data)`` (the runner writes it into the record
    under ``/analysis/KIND/`` and shows it to every observer), so the record of truth holds exactly
    what a recording shows while the run goes on.

    Parameters
    ----------
    kind : str
        Name of the analysis (``analysis/KIND/...``), e.g. ``"elec_live"``.
    field : str
        The field analysed.
    window, hop : int
        Frames per window and between window starts (see :class:`emtaichi.analysis.phase.StreamingHilbert`).
    floor : float, optional
        Relative amplitude noise floor (default: the analysis package's).
    coords : callable
        Returns the record's grid ``{"x": ..., "y": ...[, "z": ...]}`` or None.
    emit : callable
        ``emit(kind, times, data)``.
    """

    def __init__(self, kind: str, field: str, window: int, hop: int | None, floor: float | None,
                 coords: Callable[[], Mapping[str, np.ndarray] | None],
                 emit: Callable[[str, np.ndarray, dict], None]) -> None:
        from emtaichi.analysis.phase import StreamingHilbert
        from emtaichi.analysis.singularities import DEFAULT_FLOOR

        self.kind = kind
        self.field = field
        self.hilbert = StreamingHilbert(window, hop)
        self.floor = DEFAULT_FLOOR if floor is None else float(floor)
        self._coords = coords
        self._emit = emit
        self._times: list[float] = []
        self.frames_emitted = 0

    def push(self, t: float, fields: Mapping[str, np.ndarray]) -> None:
        if self.field not in fields:
            return
        self._times.append(float(t))
        for res in self.hilbert.push(np.asarray(fields[self.field])):
            self._result(res)

    def finish(self) -> None:
        """Analyse the frames left after the last full window (at the end of a clean run)."""
        for res in self.hilbert.finish():
            self._result(res)

    def _result(self, res) -> None:
        from emtaichi.analysis.singularities import find_singularities

        ph = res.phase
        g = self._coords()
        coords = None
        if g is not None and "x" in g and "y" in g and g["x"].size == ph.shape[1] \
                and g["y"].size == ph.shape[2]:
            coords = (g["x"], g["y"])
            if ph.ndim == 4:
                coords += (g["z"] if "z" in g and g["z"].size == ph.shape[3]
                           else np.arange(ph.shape[3], dtype=float),)
        sing = find_singularities(ph, res.amplitude, coords=coords, floor=self.floor)
        times = np.asarray(self._times[res.lo:res.hi])
        self.frames_emitted += times.size
        self._emit(self.kind, times, {"phase": ph, "amplitude": res.amplitude, "singularities": sing,
                                      "first_frame": res.lo})
