"""Measurements on excitation fields (numpy only): tips, rotation period, wavelength.

- :func:`state_phase_charges` / :func:`state_phase_tips`: phase singularities of the state-space phase
  ``atan2(v - <v>, U - <U>)`` (the (U, v) loop of an action potential encircles the domain means),
  computed per frame without a time window; the Hilbert-phase singularities of the analysis package
  (:mod:`emtaichi.analysis`) are the record's reference, this is the cheap on-line check.
- :func:`rotation_period`: median interval between upward crossings of a level in probe series.
- :func:`wavelength_along`: the spiral wavelength along a direction, from the activation-time map:
  the phase ``2 pi t_act / T`` unwrapped along a ray from the tip, ``lambda = 2 pi / |d phase / d r|``.
"""

import logging

import numpy as np

from emtaichi.analysis.singularities import plaquette_charges

log = logging.getLogger(__name__)

__all__ = ["state_phase_charges", "state_phase_tips", "rotation_period", "wavelength_along"]


def state_phase_charges(U: np.ndarray, v: np.ndarray, tissue: np.ndarray | None = None) -> np.ndarray:
    """Charges of the 2 x 2 plaquettes (shape ``(nx - 1, ny - 1)``) of ``atan2(v - <v>, U - <U>)``.

    Charge +1: the phase increases counter-clockwise in (x, y) (docs/model.md, section 7). With a
    ``tissue`` mask the means are over the tissue, and a plaquette with a corner off it has charge 0
    (the edge of the tissue is no singularity).
    """
    sel = np.ones(U.shape, bool) if tissue is None else np.asarray(tissue, bool)
    ph = np.arctan2(v - v[sel].mean(), U - U[sel].mean())
    charge, _ = plaquette_charges(ph[None])   # the analysis package's line integral, one frame
    q = charge[0]
    if tissue is not None:
        q = np.where(sel[:-1, :-1] & sel[1:, :-1] & sel[:-1, 1:] & sel[1:, 1:], q, 0)
    return q


def state_phase_tips(U: np.ndarray, v: np.ndarray, dx: float, tissue: np.ndarray | None = None):
    """Tips of one 2D frame: ``(positions (n, 2) in m at plaquette centres, charges (n,))``; with a
    ``tissue`` mask, only where the plaquette lies in the tissue."""
    q = state_phase_charges(U, v, tissue)
    idx = np.argwhere(q != 0)
    return (idx + 0.5) * dx, q[q != 0]


def rotation_period(times: np.ndarray, series: np.ndarray, level: float = 1.0,
                    t_min: float = 0.0) -> float:
    """Median interval (s) between upward crossings of ``level`` after ``t_min``.

    ``series`` is ``(T,)`` or ``(T, n_probes)``; intervals of all probes are pooled. NaN if fewer than
    two crossings.
    """
    s = np.asarray(series, dtype=np.float64)
    if s.ndim == 1:
        s = s[:, None]
    t = np.asarray(times, dtype=np.float64)
    iv = []
    for k in range(s.shape[1]):
        a, b = s[:-1, k], s[1:, k]
        idx = np.nonzero((a < level) & (b >= level))[0]
        tc = t[idx] + (t[idx + 1] - t[idx]) * (level - a[idx]) / (b[idx] - a[idx])
        tc = tc[tc >= t_min]
        iv.extend(np.diff(tc))
    return float(np.median(iv)) if len(iv) else float("nan")


def wavelength_along(t_act: np.ndarray, dx: float, tip, direction, period: float,
                     r_min: float, r_max: float) -> float:
    """Wavelength (m) along ``direction`` from ``tip`` (m), from the latest activation times.

    Samples ``t_act`` (nearest node) on the ray ``tip + r direction`` for ``r_min <= r <= r_max`` (points
    outside the lattice or never activated are dropped), unwraps the phase ``2 pi t_act / period`` along
    it and fits a line; NaN when fewer than 4 points remain.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    r = np.arange(r_min, r_max + 0.5 * dx, dx)
    pts = np.asarray(tip, dtype=np.float64)[None, :] + r[:, None] * d[None, :]
    ij = np.rint(pts / dx).astype(int)
    ok = np.all((ij >= 0) & (ij < np.array(t_act.shape)[None, :]), axis=1)
    ij, r = ij[ok], r[ok]
    if len(r) < 4:
        return float("nan")
    ta = t_act[ij[:, 0], ij[:, 1]]
    good = ta > 0
    if good.sum() < 4:
        return float("nan")
    ph = np.unwrap(2 * np.pi * ta[good] / period)
    slope = np.polyfit(r[good], ph, 1)[0]
    return float(2 * np.pi / abs(slope)) if slope != 0 else float("inf")
