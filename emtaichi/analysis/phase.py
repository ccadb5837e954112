"""Phase and amplitude of a signal by the Hilbert transform (docs/model.md, section 7).

The signal is an array indexed ``[t, ...]`` (``[t, x, y]`` in 2D, ``[t, x, y, z]`` in 3D, or any other
trailing shape). For every spatial point the temporal mean over the analysis window is subtracted and
the analytic signal ``z = s + i H[s]`` is computed by FFT along time; ``phase = angle(z)`` (radians in
(-pi, pi]) and ``amplitude = |z|`` (units of the signal). A pure ``cos(w t + c)`` sampled over an integer
number of periods has ``phase = w t + c`` exactly: the phase increases with time.

Analysis windows
----------------
``window=None`` analyses the whole record at once. With ``window=W`` frames and ``hop=H`` (default
``H = W``) the record is cut into windows ``[k H, k H + W)`` (those that fit), plus one final window
``[T - W, T)`` when the regular ones do not reach the end. Each frame takes its phase from exactly one
window: window ``k`` supplies frames ``[e_{k-1}, e_k)`` with ``e_k = k H + (W + H) // 2`` (the central
part of the window, away from its edges where the FFT Hilbert transform is least accurate); the first
window starts at frame 0 and the last one reaches frame ``T - 1``. :func:`window_plan` returns this plan;
:class:`StreamingHilbert` applies the same plan to frames that arrive one at a time, so a long run can be
analysed (and reviewed) while it runs and the streamed result equals the batch result of
:func:`hilbert_phase` frame for frame.

Public API
----------
``hilbert_phase(signal, window=None, hop=None) -> (phase, amplitude)``
``analytic_signal(signal) -> complex ndarray``
``window_plan(n_frames, window=None, hop=None) -> list[Window]``
``StreamingHilbert(window, hop=None)``: ``push(frame) -> list[WindowResult]``, ``finish() -> list``.

This module uses numpy and scipy only (no taichi).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np
import scipy.fft

log = logging.getLogger(__name__)

__all__ = ["edge_trimmed_window", "analytic_signal", "hilbert_phase", "window_plan", "Window", "WindowResult",
           "StreamingHilbert"]

_WORKERS = max(1, os.cpu_count() or 1)


def edge_trimmed_window(t_start: float, t_analysis: float, t_end: float) -> tuple[float, float]:
    """The analysed window of a record from ``t_start`` to ``t_end`` whose Hilbert transform runs over
    all of it: its first ``t_analysis - t_start`` and its last as much are dropped (the transform's edge
    artefacts fall there), so ``(t_analysis, t_end - (t_analysis - t_start))`` (s)."""
    return float(t_analysis), float(t_end) - (float(t_analysis) - float(t_start))


def analytic_signal(signal: np.ndarray, subtract_mean: bool = True) -> np.ndarray:
    """Analytic signal ``s + i H[s]`` along axis 0 (time) by FFT.

    Parameters
    ----------
    signal : ndarray, shape (T, ...)
        Real samples; time is the first axis. float32 input gives complex64 output, anything else
        complex128.
    subtract_mean : bool
        Subtract each point's temporal mean first (docs/model.md, section 7). Default True.

    Returns
    -------
    ndarray, complex, same shape as ``signal``.
    """
    s = np.asarray(signal)
    if s.ndim < 1 or s.shape[0] < 2:
        raise ValueError(f"signal must have at least 2 samples along axis 0 (time), got shape {s.shape}")
    if not np.isrealobj(s):
        raise ValueError("signal must be real")
    dtype = np.float32 if s.dtype == np.float32 else np.float64
    s = s.astype(dtype, copy=False)
    if subtract_mean:
        s = s - s.mean(axis=0, keepdims=True, dtype=np.float64).astype(dtype)
    n = s.shape[0]
    spec = scipy.fft.fft(s, axis=0, workers=_WORKERS)
    h = np.zeros(n, dtype=dtype)
    h[0] = 1.0
    if n % 2 == 0:
        h[n // 2] = 1.0
        h[1:n // 2] = 2.0
    else:
        h[1:(n + 1) // 2] = 2.0
    spec *= h.reshape((n,) + (1,) * (s.ndim - 1))
    return scipy.fft.ifft(spec, axis=0, workers=_WORKERS, overwrite_x=True)


@dataclass(frozen=True)
class Window:
    """One analysis window: frames ``[start, stop)`` are transformed; ``[emit_lo, emit_hi)`` are kept."""

    start: int
    stop: int
    emit_lo: int
    emit_hi: int


@dataclass
class WindowResult:
    """Phase and amplitude of frames ``[lo, hi)`` (arrays shaped ``(hi - lo, ...)``)."""

    lo: int
    hi: int
    phase: np.ndarray
    amplitude: np.ndarray


def _check_window(window, hop):
    if window is None:
        if hop is not None:
            raise ValueError(f"hop={hop} needs a window; got window=None")
        return None, None
    if int(window) != window or window < 4:
        raise ValueError(f"window must be an integer >= 4 frames or None, got {window}")
    window = int(window)
    hop = window if hop is None else hop
    if int(hop) != hop or not (1 <= hop <= window):
        raise ValueError(f"hop must be an integer in [1, window={window}], got {hop}")
    return window, int(hop)


def _emit_end(k: int, window: int, hop: int) -> int:
    return k * hop + (window + hop) // 2


def window_plan(n_frames: int, window: int | None = None, hop: int | None = None) -> list[Window]:
    """The windows that :func:`hilbert_phase` uses for a record of ``n_frames`` frames.

    The ``emit`` ranges partition ``[0, n_frames)``. See the module docstring for the rule.
    """
    window, hop = _check_window(window, hop)
    if window is None or n_frames <= window:
        if window is not None and n_frames < window:
            log.warning("record has %d frames, fewer than the analysis window %d: analysing it whole",
                        n_frames, window)
        return [Window(0, n_frames, 0, n_frames)]
    plan = []
    lo = 0
    k = 0
    while k * hop + window <= n_frames:
        hi = min(_emit_end(k, window, hop), n_frames)
        if k * hop + window == n_frames:
            hi = n_frames
        if hi > lo:
            plan.append(Window(k * hop, k * hop + window, lo, hi))
        lo = hi
        k += 1
    if lo < n_frames:
        plan.append(Window(n_frames - window, n_frames, lo, n_frames))
    return plan


def hilbert_phase(signal: np.ndarray, window: int | None = None, hop: int | None = None):
    """Phase and amplitude of ``signal[t, ...]`` by the Hilbert transform along time.

    Parameters
    ----------
    signal : ndarray, shape (T, ...)
        Real signal, time first (``[t, x, y]`` or ``[t, x, y, z]``).
    window : int or None
        Analysis window in frames (None: the whole record).
    hop : int or None
        Hop between window starts in frames (default ``window``; 1 <= hop <= window).

    Returns
    -------
    phase : ndarray, same shape, radians in (-pi, pi], float32 for float32 input else float64
    amplitude : ndarray, same shape and dtype, units of the signal
    """
    s = np.asarray(signal)
    plan = window_plan(s.shape[0], window, hop)
    dtype = np.float32 if s.dtype == np.float32 else np.float64
    phase = np.empty(s.shape, dtype=dtype)
    amp = np.empty(s.shape, dtype=dtype)
    for w in plan:
        z = analytic_signal(s[w.start:w.stop])
        sl = slice(w.emit_lo - w.start, w.emit_hi - w.start)
        phase[w.emit_lo:w.emit_hi] = np.angle(z[sl])
        amp[w.emit_lo:w.emit_hi] = np.abs(z[sl])
    return phase, amp


class StreamingHilbert:
    """Windowed Hilbert analysis of frames that arrive one at a time.

    ``push(frame)`` appends one frame (shape ``(...)``) and returns the list of :class:`WindowResult`
    that became final (empty most of the time); ``finish()`` returns the rest once the record ends.
    The concatenated results equal ``hilbert_phase(all_frames, window, hop)``. Only the last ``window``
    frames are kept in memory.
    """

    def __init__(self, window: int, hop: int | None = None):
        window, hop = _check_window(window, hop)
        if window is None:
            raise ValueError("StreamingHilbert needs a window (an integer >= 4 frames)")
        self.window, self.hop = window, hop
        self._buf: list[np.ndarray] = []   # frames [self._buf_start, self._n)
        self._buf_start = 0
        self._n = 0
        self._emitted = 0      # frames [0, _emitted) have been returned
        self._k = 0            # next regular window index

    @property
    def n_frames(self) -> int:
        return self._n

    def _result(self, start: int, stop: int, lo: int, hi: int) -> WindowResult:
        block = np.stack(self._buf[start - self._buf_start:stop - self._buf_start])
        z = analytic_signal(block)
        sl = slice(lo - start, hi - start)
        dtype = np.float32 if block.dtype == np.float32 else np.float64
        return WindowResult(lo, hi, np.angle(z[sl]).astype(dtype, copy=False),
                            np.abs(z[sl]).astype(dtype, copy=False))

    def push(self, frame: np.ndarray) -> list[WindowResult]:
        self._buf.append(np.asarray(frame))
        self._n += 1
        out = []
        while self._k * self.hop + self.window <= self._n:
            start = self._k * self.hop
            hi = _emit_end(self._k, self.window, self.hop)
            if hi > self._emitted:
                out.append(self._result(start, start + self.window, self._emitted, hi))
                self._emitted = hi
            self._k += 1
        # keep frames from the next regular window's start (and at least the last `window` frames)
        keep_from = min(self._k * self.hop, self._n - self.window) if self._n >= self.window else 0
        keep_from = max(keep_from, 0)
        if keep_from > self._buf_start:
            del self._buf[:keep_from - self._buf_start]
            self._buf_start = keep_from
        return out

    def finish(self) -> list[WindowResult]:
        """Results for the frames not yet returned (the record's tail)."""
        n = self._n
        if self._emitted >= n:
            return []
        if n <= self.window:
            if self._buf_start != 0:  # pragma: no cover - cannot happen (buffer kept whole)
                raise RuntimeError("streaming buffer lost frames")
            res = [self._result(0, n, self._emitted, n)]
        else:
            # batch plan: the regular window that ends exactly at n emits to n; otherwise [n-W, n)
            res = [self._result(n - self.window, n, self._emitted, n)]
        self._emitted = n
        return res
