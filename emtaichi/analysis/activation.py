"""Activation times, conduction velocity and action potential duration maps (numpy only), in 1D, 2D or
3D, for a simulated voltage movie or a user's optical-mapping one.

- :func:`activation_times`: the upward crossings of ``level`` at every point, linearly interpolated
  between frames (across a point's NaN samples, which are skipped), grouped into beats that are waves:
  an upward crossing whose own repolarisation (the next downward crossing of ``level_repol``) comes
  sooner than ``min_apd`` is not an activation (a sub-threshold bump, a few points at a wave's edge);
  the activations left are joined into one wave where neighbouring points (face neighbours of the grid)
  activate within ``link_time`` of each other, and each connected set in space and time is a wave. A
  wave that passes a point more than once (a rotor's spiral is one connected helicoid in space and time)
  gives one beat per passage, in time order at each point. Beats are ordered by their mean
  activation time; ``t_act[k]`` is the k-th beat's map, NaN where that wave did not pass, so a point that
  misses a beat keeps the later beats' indices. The default ``min_apd`` and ``link_time`` are half the
  median APD of all crossings (unit-free: the wave's own time scale): a front's neighbours activate
  ``dx / CV`` apart, far less, and two waves at one point are a cycle apart, more.
  A crossing within ``refractory`` of the point's previous one is noise and is not a beat.
- :func:`repolarisation_times`: the first downward crossing of ``level_repol`` after each activation;
  :func:`action_potential_duration` is their difference.
- :func:`conduction_velocity`: the local conduction velocity from the gradient of one beat's activation
  map. The gradient is the least-squares plane ``t = a + g . (x - x0)`` through the activation times
  within ``radius`` samples of each point (Bayly et al.'s local fit, here of first order), which averages
  the noise of single times instead of differencing it; the velocity is ``g / |g|^2`` (speed
  ``1 / |g|``, along the gradient). A point with fewer than ``min_points`` valid neighbours, or with a
  fitted slowness below ``min_slowness`` (a collision or a breakthrough, where the wave has no single
  direction), gets NaN.

Shapes follow the analysis package: movies are ``[t, x(, y(, z))]``; maps are the spatial shape; the
coordinates are one 1D array per spatial axis (strictly increasing, not necessarily uniform).
"""
from __future__ import annotations

import logging

import numpy as np

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Crossings", "activation_times", "repolarisation_times", "action_potential_duration",
           "conduction_velocity", "ActivationMaps", "activation_maps", "beat_shown"]


def _check(signal, times):
    s = np.asarray(signal, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if s.ndim < 2 or s.ndim > 4:
        raise ConfigError(f"activation maps need a movie [t, x(, y(, z))], got shape {s.shape}")
    if t.ndim != 1 or t.size != s.shape[0]:
        raise ConfigError(f"times must have one value per frame ({s.shape[0]}), got shape {t.shape}")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ConfigError("times must increase strictly")
    return s, t


def _crossings(s, t, level, upward: bool):
    """(frame index i of the crossing between frames i and i+1, flat point index, interpolated time)."""
    a, b = s[:-1], s[1:]
    hit = (a < level) & (b >= level) if upward else (a >= level) & (b < level)
    i, p = np.nonzero(hit.reshape(hit.shape[0], -1))
    a = a.reshape(a.shape[0], -1)[i, p]
    b = b.reshape(b.shape[0], -1)[i, p]
    frac = (level - a) / (b - a)
    return i, p, t[i] + frac * (t[i + 1] - t[i])


class Crossings:
    """Upward crossings of ``level`` and downward crossings of ``level_repol``, collected frame by frame,
    so a record's movie is never held whole (a slab's voltage: one frame at a time).

    ``add(t, frame)`` for each frame in time order; then :meth:`activation_times` and
    :meth:`repolarisation_times`. :func:`activation_times` on a whole movie gives the same numbers.
    """

    def __init__(self, level: float, level_repol: float | None = None) -> None:
        self.level = float(level)
        self.level_repol = self.level if level_repol is None else float(level_repol)
        self._prev = None           # each point's last finite sample and its time (NaN samples skipped)
        self._t_prev_pt = None
        self._t_prev = None
        self._up: list[tuple[np.ndarray, np.ndarray]] = []
        self._down: list[tuple[np.ndarray, np.ndarray]] = []
        self.shape: tuple[int, ...] | None = None
        self.t_first = self.t_last = None

    def add(self, t: float, frame) -> None:
        frame = np.asarray(frame, dtype=np.float64)
        t = float(t)
        if self.shape is None:
            self.shape, self.t_first = frame.shape, t
        elif frame.shape != self.shape:
            raise ConfigError(f"frame of shape {frame.shape} after frames of shape {self.shape}")
        elif not t > self._t_prev:
            raise ConfigError("times must increase strictly")
        flat = frame.ravel()
        fin = np.isfinite(flat)
        if self._prev is not None:
            # a crossing between each point's last finite sample and this one: a NaN sample (a dropped
            # frame of one pixel) is skipped, not read as the absence of a crossing
            a, ta = self._prev, self._t_prev_pt
            for level, up, out in ((self.level, True, self._up), (self.level_repol, False, self._down)):
                hit = fin & np.isfinite(a) & (((a < level) & (flat >= level)) if up
                                              else ((a >= level) & (flat < level)))
                p = np.nonzero(hit)[0]
                frac = (level - a[p]) / (flat[p] - a[p])
                out.append((p, ta[p] + frac * (t - ta[p])))
        if self._prev is None:
            self._prev = np.where(fin, flat, np.nan)
            self._t_prev_pt = np.full(flat.size, t)
        else:
            self._prev = np.where(fin, flat, self._prev)
            self._t_prev_pt = np.where(fin, t, self._t_prev_pt)
        self._t_prev, self.t_last = t, t

    @staticmethod
    def _sorted(parts):
        if not parts:
            return np.zeros(0, np.int64), np.zeros(0)
        p = np.concatenate([q for q, _ in parts])
        tc = np.concatenate([c for _, c in parts])
        order = np.lexsort((tc, p))
        return p[order], tc[order]

    def _apd_of(self, p, ta, refractory):
        """Each up-crossing's time to the point's repolarisation (NaN: none in the movie): its next
        downward crossing of ``level_repol`` that no upward crossing follows within ``refractory`` (a
        noisy plateau's dips below the level and back are not a repolarisation)."""
        q, tr = self._sorted(self._down)
        out = np.full(p.size, np.nan)
        if not q.size or not p.size:
            return out
        band = 2.0 * (self.t_last - self.t_first) + 1.0
        if refractory > 0:
            pu, tu = self._sorted(self._up)
            up_keys = pu * band + (tu - self.t_first)
            j = np.searchsorted(up_keys, q * band + (tr - self.t_first), side="right")
            jj = np.minimum(j, max(tu.size - 1, 0))
            back_up = (j < tu.size) & (pu[jj] == q) & (tu[jj] - tr < refractory) if tu.size else \
                np.zeros(q.size, dtype=bool)
            q, tr = q[~back_up], tr[~back_up]
            if not q.size:
                return out
        keys = q * band + (tr - self.t_first)
        j = np.searchsorted(keys, p * band + (ta - self.t_first), side="right")
        jj = np.minimum(j, tr.size - 1)
        ok = (j < tr.size) & (q[jj] == p)
        out[ok] = tr[jj[ok]] - ta[ok]
        return out

    def activation_times(self, refractory: float = 0.0, min_apd: float | str | None = "auto",
                         link_time: float | str = "auto") -> np.ndarray:
        """``[n_beats, *shape]``: the beats as waves (module docstring), NaN where a beat did not pass.

        Parameters
        ----------
        refractory : float
            A crossing within this of the point's previous activation is not a beat.
        min_apd : float, "auto" or None
            An upward crossing repolarising sooner than this is not an activation; "auto": half the
            median APD of all crossings; None: no minimum.
        link_time : float or "auto"
            Neighbouring points' activations within this of each other belong to one wave; "auto":
            half the median APD of all crossings (the movie's span without a repolarisation).
        """
        p, ta = self._sorted(self._up)
        while refractory > 0 and p.size > 1:
            # a beat starts a refractory interval: drop a crossing too close to a predecessor that is
            # itself a beat (one whose own predecessor is far, or another point's), and repeat
            close = np.concatenate([[False], (p[1:] == p[:-1]) & (ta[1:] - ta[:-1] < refractory)])
            drop = close & ~np.concatenate([[False], close[:-1]])
            if not drop.any():
                break
            p, ta = p[~drop], ta[~drop]
        apd = self._apd_of(p, ta, refractory)
        half_median = (0.5 * float(np.median(apd[np.isfinite(apd)])) if np.isfinite(apd).any()
                       else None)
        if isinstance(min_apd, str):
            if min_apd != "auto":
                raise ConfigError(f"min_apd must be a time, None or 'auto', got {min_apd!r}")
            min_apd = half_median
        if min_apd is not None:
            short = apd < min_apd                        # NaN (no repolarisation in the movie): kept
            if short.any():
                log.info("activation: %d upward crossings repolarise within %.4g (min_apd): not beats",
                         int(short.sum()), min_apd)
            p, ta = p[~short], ta[~short]
        if isinstance(link_time, str):
            if link_time != "auto":
                raise ConfigError(f"link_time must be a time or 'auto', got {link_time!r}")
            link_time = half_median if half_median is not None else self.t_last - self.t_first
        if not link_time > 0 and p.size:
            raise ConfigError(f"link_time must be > 0, got {link_time}")
        shape = tuple(self.shape or (0,))
        beat = _waves(p, ta, shape, link_time)
        n_pts = int(np.prod(shape))
        n_beats = int(beat.max()) + 1 if beat.size else 0
        out = np.full((n_beats, n_pts), np.nan)
        out[beat, p] = ta
        return out.reshape((n_beats,) + shape)

    def repolarisation_times(self, t_act) -> np.ndarray:
        """The first downward crossing of ``level_repol`` after each activation of ``t_act`` (NaN where
        the movie ends first, or the point activates again before)."""
        t_act = np.asarray(t_act, dtype=np.float64)
        n_pts = int(np.prod(self.shape or (0,)))
        acts = t_act.reshape(t_act.shape[0], n_pts)
        out = np.full_like(acts, np.nan)
        p, tr = self._sorted(self._down)
        if not p.size:
            return out.reshape(t_act.shape)
        ends = np.searchsorted(p, np.arange(n_pts), side="right")
        # one sorted key per (point, time), each point's times in a band of their own, so one
        # searchsorted finds every point's first crossing after its activation
        band = 2.0 * (self.t_last - self.t_first) + 1.0
        keys = p * band + (tr - self.t_first)
        for k in range(acts.shape[0]):
            a = acts[k]
            q = np.nonzero(np.isfinite(a))[0]
            if not q.size:
                continue
            j = np.searchsorted(keys, q * band + (a[q] - self.t_first), side="right")
            inside = j < ends[q]                          # a crossing of the same point
            cand = np.where(inside, tr[np.minimum(j, tr.size - 1)], np.nan)
            nxt = acts[k + 1, q] if k + 1 < acts.shape[0] else np.full(q.size, np.inf)
            ok = inside & ~(cand > np.where(np.isfinite(nxt), nxt, np.inf))
            out[k, q[ok]] = cand[ok]
        return out.reshape(t_act.shape)


def _waves(p, ta, shape, link_time) -> np.ndarray:
    """The beat of every activation ``(p, ta)`` (sorted by point, then time): waves are the connected
    sets of activations whose grid neighbours activate within ``link_time``; a wave passing a point
    more than once is one beat per passage (time order at each point); beats ordered by mean time."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = p.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    span = float(ta.max() - ta.min())
    band = 2.0 * span + 4.0 * link_time + 1.0
    keys = p * band + (ta - ta.min())             # sorted: p, then time
    idx = np.unravel_index(p, shape)
    rows, cols = [], []
    stride = 1
    for axis in range(len(shape) - 1, -1, -1):    # face neighbours along each axis (C order strides)
        has = idx[axis] + 1 < shape[axis]
        e = np.nonzero(has)[0]
        q = p[e] + stride
        target = q * band + (ta[e] - ta.min())
        j = np.searchsorted(keys, target)
        for jj in (j - 1, j):                      # the neighbour's activations just before and after
            ok = (jj >= 0) & (jj < n)
            jj = np.clip(jj, 0, n - 1)
            ok &= (p[jj] == q) & (np.abs(ta[jj] - ta[e]) <= link_time)
            rows.append(e[ok])
            cols.append(jj[ok])
        stride *= shape[axis]
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    # passages: the rank of each activation among its point's activations in the same wave
    order = np.lexsort((ta, p, comp))
    cs, ps = comp[order], p[order]
    new_run = np.concatenate([[True], (cs[1:] != cs[:-1]) | (ps[1:] != ps[:-1])])
    run_start = np.maximum.accumulate(np.where(new_run, np.arange(n), 0))
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n) - run_start
    key = comp.astype(np.int64) * (int(rank.max()) + 1) + rank
    uniq, inv = np.unique(key, return_inverse=True)
    # ordered by mean time: two waves already under way at the movie's start (a rotor's earlier arm and
    # its next) both begin at the first frame, and the mean puts the older first
    mean = np.bincount(inv, weights=ta) / np.bincount(inv)
    beat_of_key = np.empty(uniq.size, dtype=np.int64)
    beat_of_key[np.argsort(mean, kind="stable")] = np.arange(uniq.size)
    return beat_of_key[inv]


def _crossings_of(signal, times, level, level_repol=None) -> Crossings:
    s, t = _check(signal, times)
    c = Crossings(level, level_repol)
    for k in range(t.size):
        c.add(t[k], s[k])
    return c


def activation_times(signal, times, level: float, refractory: float = 0.0, level_repol: float | None = None,
                     min_apd: float | str | None = "auto", link_time: float | str = "auto") -> np.ndarray:
    """Every point's activations (upward crossings of ``level``), grouped into beats that are waves.

    Parameters
    ----------
    signal : ndarray [t, x(, y(, z))]
        The voltage movie (NaN samples are skipped; a point NaN throughout never activates).
    times : ndarray [t]
        Frame times.
    level : float
        The activation level (for the Karma model emtaichi simulates, the gate's switch voltage U_v = 1).
    refractory : float
        Crossings closer than this to the point's previous activation are not beats (noise).
    level_repol : float, optional
        The repolarisation level of the minimum APD (default ``level``).
    min_apd : float, "auto" or None
        An upward crossing that repolarises sooner than this is not an activation ("auto": half the
        median APD of all crossings; None: every crossing counts).
    link_time : float or "auto"
        Neighbouring points activating within this of each other are one wave ("auto": half the median
        APD).

    Returns
    -------
    ndarray [n_beats, x(, y(, z))]
        Activation times, NaN where a beat did not pass (0 beats: shape ``(0, ...)``).
    """
    return _crossings_of(signal, times, level, level_repol).activation_times(refractory, min_apd, link_time)


def repolarisation_times(signal, times, t_act, level_repol: float) -> np.ndarray:
    """The first downward crossing of ``level_repol`` after each activation of ``t_act`` (NaN where the
    movie ends first, or before the point's next activation)."""
    return _crossings_of(signal, times, level_repol, level_repol).repolarisation_times(t_act)


def action_potential_duration(t_act, t_repol) -> np.ndarray:
    """APD per beat: repolarisation minus activation time (NaN where either is missing)."""
    return np.asarray(t_repol, dtype=np.float64) - np.asarray(t_act, dtype=np.float64)


def conduction_velocity(t_act, coords, radius: int = 2, min_points: int | None = None,
                        min_slowness: float = 0.0, max_jump: float | None = None):
    """Local conduction velocity of one activation map.

    Parameters
    ----------
    t_act : ndarray [x(, y(, z))]
        One beat's activation times (NaN: not activated, off the tissue).
    coords : sequence of 1D arrays
        Sample coordinates per spatial axis, strictly increasing (the fit uses each neighbour's own
        offset, so the spacing need not be uniform).
    radius : int
        Half width (samples) of the neighbourhood of the local fit (a (2 radius + 1)^d block).
    min_points : int, optional
        Fewest valid neighbours for a fit (default: half the block, and at least d + 2).
    min_slowness : float
        Fitted |grad t| below this (s per length unit) gives NaN: the wave has no single direction there.
    max_jump : float, optional
        A block whose activation times span more than this gives NaN: it straddles two beats (the seam
        of a rotating wave's beat-by-beat map, where one point's k-th activation meets its neighbour's
        (k+1)-th). Half the period is a natural choice.

    Returns
    -------
    speed : ndarray [x(, y(, z))]
        ``1 / |grad t|`` (length units per time unit), NaN where no fit.
    velocity : ndarray [d, x(, y(, z))]
        ``grad t / |grad t|^2``, the velocity vector.
    """
    ta = np.asarray(t_act, dtype=np.float64)
    d = ta.ndim
    coords = [np.asarray(c, dtype=np.float64) for c in coords]
    if len(coords) != d or any(c.size != n for c, n in zip(coords, ta.shape)):
        raise ConfigError(f"coords must give one array per axis of the map {ta.shape}")
    if radius < 1:
        raise ConfigError(f"radius must be an integer >= 1, got {radius}")
    for c in coords:
        if c.size > 1 and not np.all(np.diff(c) > 0):
            raise ConfigError("coords must increase strictly along every axis")
    block = (2 * radius + 1) ** d
    min_points = max(d + 2, block // 2) if min_points is None else int(min_points)
    valid = np.isfinite(ta)
    # normal equations of t = a + g . r over the block, r the neighbour's offset from the point in
    # coordinates (non-uniform spacing allowed): the sums of w r_i r_j and w t r_i, w = 1 at valid
    # neighbours. The block is separable, so each sum is a pass along each axis of the offsets' powers
    w = valid.astype(np.float64)
    wt = np.where(valid, ta, 0.0)

    def pass_along(img, axis, pw):
        c = coords[axis]
        n = c.size
        out = np.zeros_like(img)
        for o in range(-radius, radius + 1):
            lo, hi = max(0, -o), min(n, n - o)        # points whose neighbour i + o is inside
            if lo >= hi:
                continue
            dst = [slice(None)] * img.ndim
            src = [slice(None)] * img.ndim
            dst[axis], src[axis] = slice(lo, hi), slice(lo + o, hi + o)
            off = (c[lo + o:hi + o] - c[lo:hi]) ** pw
            shape = [1] * img.ndim
            shape[axis] = hi - lo
            out[tuple(dst)] += img[tuple(src)] * off.reshape(shape)
        return out

    def moment(img, powers):
        out = img
        for axis, pw in enumerate(powers):
            out = pass_along(out, axis, pw)
        return out

    def e(i):   # the unit power vector of axis i (0: the constant)
        return tuple(1 if k == i - 1 else 0 for k in range(d))

    A = np.zeros(ta.shape + (d + 1, d + 1))
    bvec = np.zeros(ta.shape + (d + 1,))
    for i in range(d + 1):
        for j in range(i, d + 1):
            powers = tuple(a + b for a, b in zip(e(i), e(j)))
            A[..., i, j] = A[..., j, i] = moment(w, powers)
        bvec[..., i] = moment(wt, e(i))
    n = A[..., 0, 0]
    ok = valid & (n >= min_points)
    g = np.full(ta.shape + (d,), np.nan)
    if ok.any():
        Aok = A[ok]
        good = np.abs(np.linalg.det(Aok)) > 1e-300
        sol = np.full((Aok.shape[0], d + 1), np.nan)
        sol[good] = np.linalg.solve(Aok[good], bvec[ok][good][..., None])[..., 0]
        g[ok] = sol[:, 1:]
    if max_jump is not None:
        from scipy.ndimage import maximum_filter, minimum_filter

        size = 2 * radius + 1
        span = (maximum_filter(np.where(valid, ta, -np.inf), size=size, mode="constant", cval=-np.inf)
                - minimum_filter(np.where(valid, ta, np.inf), size=size, mode="constant", cval=np.inf))
        g[span > max_jump] = np.nan
    g2 = np.sum(g * g, axis=-1)
    slow = np.sqrt(g2)
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = ~(slow > max(min_slowness, 0.0)) | ~np.isfinite(slow)
        speed = np.where(bad, np.nan, 1.0 / slow)
        vel = np.where(bad[..., None], np.nan, g / g2[..., None])
    return speed, np.moveaxis(vel, -1, 0)


class ActivationMaps:
    """Activation, repolarisation, APD and conduction-velocity maps of a movie, beat by beat.

    Attributes
    ----------
    t_act, t_repol, apd, speed : ndarray [n_beats, x(, y(, z))]
        Times in the movie's time units; speed in length units per time unit.
    velocity : ndarray [n_beats, d, x(, y(, z))]
    level, level_repol, radius : the parameters used
    """

    def __init__(self, t_act, t_repol, speed, velocity, level, level_repol, radius):
        self.t_act, self.t_repol = t_act, t_repol
        self.apd = action_potential_duration(t_act, t_repol)
        self.speed, self.velocity = speed, velocity
        self.level, self.level_repol, self.radius = level, level_repol, radius

    @property
    def n_beats(self) -> int:
        return int(self.t_act.shape[0])

    def summary(self, length_units: str = "m", time_units: str = "s") -> dict:
        """Per beat: how many points activated, the median and 10-90 % range of the speed and APD."""
        beats = []
        for k in range(self.n_beats):
            sp = self.speed[k][np.isfinite(self.speed[k])]
            ap = self.apd[k][np.isfinite(self.apd[k])]
            beats.append({
                "activated_points": int(np.isfinite(self.t_act[k]).sum()),
                "first_activation": float(np.nanmin(self.t_act[k])),
                "last_activation": float(np.nanmax(self.t_act[k])),
                "cv_median": float(np.median(sp)) if sp.size else None,
                "cv_p10_p90": [float(np.percentile(sp, 10)), float(np.percentile(sp, 90))] if sp.size else None,
                "apd_median": float(np.median(ap)) if ap.size else None,
            })
        return {"level": self.level, "level_repol": self.level_repol, "cv_fit_radius_samples": self.radius,
                "cv_max_jump": getattr(self, "max_jump", None),
                "cv_units": f"{length_units}/{time_units}", "apd_units": time_units,
                "beats": beats}


def activation_maps(signal, times, coords, level: float, level_repol: float | None = None,
                    refractory: float = 0.0, radius: int = 2, min_slowness: float = 0.0,
                    max_jump: float | str | None = None, min_apd: float | str | None = "auto",
                    link_time: float | str = "auto") -> ActivationMaps:
    """:func:`activation_times`, :func:`repolarisation_times` (at ``level_repol``, default ``level``) and
    :func:`conduction_velocity` of every beat of a movie ``[t, x(, y(, z))]``, or of a :class:`Crossings`
    already fed frame by frame (``signal``; ``times`` and ``level`` are then its own and ignored).

    ``max_jump="auto"``: half the median interval between a point's consecutive activations (half the
    cycle length; none with fewer than two beats). ``min_apd`` and ``link_time`` group the crossings
    into beats as in :func:`activation_times`."""
    c = signal if isinstance(signal, Crossings) else _crossings_of(signal, times, level, level_repol)
    level, level_repol = c.level, c.level_repol
    t_act = c.activation_times(refractory, min_apd, link_time)
    t_rep = c.repolarisation_times(t_act)
    if isinstance(max_jump, str):
        if max_jump != "auto":
            raise ConfigError(f"max_jump must be a time, None or 'auto', got {max_jump!r}")
        gaps = np.diff(t_act, axis=0)
        max_jump = (0.5 * float(np.nanmedian(gaps)) if t_act.shape[0] > 1 and np.isfinite(gaps).any()
                    else None)
    speed = np.full(t_act.shape, np.nan)
    vel = np.full((t_act.shape[0], len(coords)) + t_act.shape[1:], np.nan)
    for k in range(t_act.shape[0]):
        speed[k], vel[k] = conduction_velocity(t_act[k], coords, radius=radius, min_slowness=min_slowness,
                                               max_jump=max_jump)
    log.info("activation maps: %d beats at level %g (%d points activated in the first)", t_act.shape[0],
             level, int(np.isfinite(t_act[0]).sum()) if t_act.shape[0] else 0)
    maps = ActivationMaps(t_act, t_rep, speed, vel, level, level_repol, radius)
    maps.max_jump = max_jump
    return maps


def beat_shown(t_act) -> int | None:
    """The beat a figure shows: the last that reached at least 90 % of the points the best-covered
    beat reached (None without beats). ``t_act`` is ``[n_beats, ...]`` (an array or an HDF5 dataset)."""
    if t_act.shape[0] == 0:
        return None
    n = np.array([np.isfinite(t_act[k]).sum() for k in range(t_act.shape[0])])
    return int(np.nonzero(n >= 0.9 * n.max())[0][-1])
