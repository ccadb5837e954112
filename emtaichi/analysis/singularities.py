"""Phase singularities, contour-intersection tips, classification and pairing (docs/model.md, section 7).

Arrays index ``[t, x, y]`` (2D) or ``[t, x, y, z]`` (3D, analysed per z-slice in the (x, y) plane),
``indexing="ij"``: x is the first spatial axis. Coordinates are 1D arrays (metres or lambda_s), strictly
increasing.

Line-integral singularities (:func:`find_singularities`)
--------------------------------------------------------
For every 2 x 2 plaquette with corners ``(i, j), (i+1, j), (i+1, j+1), (i, j+1)`` (counter-clockwise in
the (x, y) plane) the wrapped phase differences are summed; ``charge = round(sum / 2 pi)`` is +1, -1 or
0. Charge +1 means the phase increases counter-clockwise. A plaquette with any corner amplitude below
the noise floor, ``A < floor * max(A of that frame)`` or ``A <= abs_floor``, has an undefined phase and is
masked: never reported (:func:`plaquette_charges` returns the mask, :func:`masked_counts` counts the
masked plaquettes that would otherwise be singular); so is a plaquette with a non-finite corner. The
position inside the plaquette is :func:`plaquette_zeros`' (shared by the 2D scenes, the surfaces, the
filaments and ``analyse``): with the amplitude, the zero of the bilinear interpolant of the complex
signal ``A exp(i phi)``, exact to round-off for a linear field; with the phase alone, the circular
linear vortex fitted to the four phases, exact for a circular vortex (docs/analysis.md states its
measured error for elliptic ones). The unit phasors ``exp(i phi)`` alone pull the zero towards the
centre (up to 0.46 cells for an exact linear vortex).

Contour-intersection tips (:func:`find_tips`)
---------------------------------------------
The seed's second method: the intersection of the ``s = s_c`` contour (``s_c`` the mean of the frame's
minimum and maximum) with the ``ds/dt = 0`` contour. In each lattice cell where both ``F = s - s_c`` and
``G = -ds/dt`` change sign among the corners, the two bilinear interpolants are solved together (the
complex bilinear ``F + i G = 0``, up to two roots per cell). The tip charge is the sign of the Jacobian
of (F, G) in (x, y): for ``s = cos(phi)`` with phase ``phi`` it equals the Hilbert phase charge.

Classification (:func:`classify`)
---------------------------------
The amplitude is normalised to [0, 1] per frame (``A / max A``). The seed's score is the sum of the four
normalised corner amplitudes of the singular plaquette (paired when above ``threshold_seed``, default
0.15). Its value scales with the grid spacing (the corners sit ~dx/sqrt(2) from a zero of A that grows
linearly), so its threshold is tied to the grid. The resolution-independent score is the mean
normalised amplitude on a circle of fixed physical radius ``radius`` around the singularity (bilinear
interpolation, points outside the tissue dropped): it converges as dx -> 0.

Pairing (:func:`pair`)
----------------------
A mechanical singularity is paired (ground truth) when an electrical one lies in the same frame (and
z-slice) within ``distance`` (coordinate units). :func:`precision_recall` scores a classifier against it.

Tables
------
Singularities and tips are numpy structured arrays with fields ``frame`` (int32), ``x``, ``y``
(float64, coordinate units), ``z`` (3D only) and ``charge`` (int8); :func:`classify` adds ``paired``
(bool, ground truth, False without electrical data), ``score`` (the seed's score), ``score_r`` (circle
score), ``pred_seed`` and ``pred_r`` (bool: classified paired).

This module uses numpy only (no taichi).
"""
from __future__ import annotations

import logging
import warnings

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["plaquette_charges", "find_singularities", "plaquette_zeros", "circular_vortex_fit", "masked_counts", "find_tips", "normalise_amplitude",
           "seed_score", "circle_score", "classify", "pair", "precision_recall", "counts_per_frame",
           "sing_dtype", "DEFAULT_FLOOR", "DEFAULT_RADIUS", "DEFAULT_THRESHOLD_R", "SEED_THRESHOLD"]

#: Default relative amplitude noise floor (fraction of the frame's largest amplitude). The smallest
#: corner amplitude of a real (unpaired) singularity of the anisotropic 2D spiral is ~2e-4 at 160 cells
#: and ~1e-4 at 320 (it shrinks with dx), while float32 rounding of a strain signal puts noise near
#: 1e-7: 1e-5 lies between with a factor 10 to 100 on either side (docs/analysis.md). A floor of a few
#: per cent would mask every unpaired singularity and many paired ones.
DEFAULT_FLOOR = 1e-5

#: Absolute amplitude floor of the 2D scenes, relative to the Ta amplitude (the strain and tension
#: scale): 1e-6 sits above the solver's residual (rtol 1e-8) and float32 rounding (6e-8), so an
#: identically vanishing signal (the fixed plane wave, ~1e-16) is masked, and far below the smallest
#: amplitude of a real singularity (~1e-5 of the largest, docs/analysis.md).
ABS_FLOOR_REL = 1e-6

#: Default radius (lambda_s, the 2D scenes' unit) and threshold of the circle score: the arm thickness
#: sigma_s; on the 2D scenes at 80, 160 and 320 cells paired singularities score >= 0.23 there and
#: unpaired ones <= 0.090 (docs/analysis.md); 0.14 is their geometric mean.
DEFAULT_RADIUS = 0.15
DEFAULT_THRESHOLD_R = 0.14
#: The seed's threshold on its 4-corner score.
SEED_THRESHOLD = 0.15

_TWO_PI = 2.0 * np.pi


def sing_dtype(three_d: bool = False, extra=()):
    fields = [("frame", np.int32), ("x", np.float64), ("y", np.float64)]
    if three_d:
        fields.append(("z", np.float64))
    fields.append(("charge", np.int8))
    fields.extend(extra)
    return np.dtype(fields)


def wrap_angle(d):
    return (d + np.pi) % _TWO_PI - np.pi


def _as_txy(arr, name):
    """View [t, x, y] or [t, x, y, z] as [t*, x, y] with t* = (t, z) flattened; returns (view, nz)."""
    a = np.asarray(arr)
    if a.ndim == 3:
        return a, None
    if a.ndim == 4:
        nt, nx, ny, nz = a.shape
        return np.moveaxis(a, 3, 1).reshape(nt * nz, nx, ny), nz
    raise ValueError(f"{name} must be indexed [t, x, y] or [t, x, y, z], got shape {a.shape}")


def _frame_floor(amp_txy, nz, floor, abs_floor):
    """Per-(t[, z]) threshold array of shape (t*, 1, 1): floor relative to the frame's (volume's) max."""
    # nanmax: a NaN sample (off a user's tissue, a dropped pixel) is masked itself, not its whole frame
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # an all-NaN frame: NaN, so all masked
        if nz is None:
            mx = np.nanmax(amp_txy.reshape(amp_txy.shape[0], -1), axis=1)
        else:
            mx = np.repeat(np.nanmax(amp_txy.reshape(-1, nz, amp_txy.shape[1] * amp_txy.shape[2]),
                                     axis=(1, 2)), nz)
    return np.maximum(floor * mx, abs_floor)[:, None, None]


def _corner_ok(amp_txy, thr):
    ok = (amp_txy >= thr) & (amp_txy > 0)
    return ok[:, :-1, :-1] & ok[:, 1:, :-1] & ok[:, 1:, 1:] & ok[:, :-1, 1:]


def _raw_and_mask(phase, amplitude, floor, abs_floor):
    """Winding of every plaquette (no mask) and the noise-floor mask, both [t*, x-1, y-1]."""
    if not (0.0 <= floor < 1.0):
        raise ValueError(f"floor must be in [0, 1), got {floor}")
    if abs_floor < 0:
        raise ValueError(f"abs_floor must be >= 0, got {abs_floor}")
    ph, nz = _as_txy(phase, "phase")
    if ph.dtype not in (np.float32, np.float64):
        ph = ph.astype(np.float64)
    two_pi = ph.dtype.type(_TWO_PI)
    total = np.zeros((ph.shape[0], ph.shape[1] - 1, ph.shape[2] - 1), dtype=ph.dtype)
    corners = (ph[:, :-1, :-1], ph[:, 1:, :-1], ph[:, 1:, 1:], ph[:, :-1, 1:], ph[:, :-1, :-1])
    for a, b in zip(corners[:-1], corners[1:]):
        d = b - a
        d -= two_pi * np.rint(d / two_pi)
        total += d
    # a non-finite corner (NaN in the signal) leaves the winding undefined: masked, never singular
    fin = np.isfinite(ph)
    bad = ~(fin[:, :-1, :-1] & fin[:, 1:, :-1] & fin[:, 1:, 1:] & fin[:, :-1, 1:])
    total[bad] = 0
    raw = np.rint(total / two_pi).astype(np.int8)
    if amplitude is not None:
        amp, _ = _as_txy(amplitude, "amplitude")
        if amp.shape != ph.shape:
            raise ValueError(f"amplitude shape {np.shape(amplitude)} differs from phase shape {np.shape(phase)}")
        masked = ~_corner_ok(amp, _frame_floor(amp, nz, floor, abs_floor)) | bad
    else:
        masked = bad
    return raw, masked, ph, nz


def _back(a, nz):
    if nz is None:
        return a
    nt = a.shape[0] // nz
    return np.moveaxis(a.reshape(nt, nz, *a.shape[1:]), 1, 3)


def plaquette_charges(phase, amplitude=None, floor=DEFAULT_FLOOR, abs_floor=0.0):
    """Charge of every plaquette and its noise-floor mask.

    Parameters
    ----------
    phase : ndarray [t, x, y] or [t, x, y, z], radians
    amplitude : ndarray of the same shape, optional (None: nothing masked)
    floor : float
        Relative noise floor (fraction of the frame's largest amplitude), in [0, 1).
    abs_floor : float
        Absolute noise floor (units of the amplitude): corners with ``A <= abs_floor`` are masked.

    Returns
    -------
    charge : int8 ndarray [t, x-1, y-1] (or [t, x-1, y-1, z]), 0 where masked
    masked : bool ndarray of the same shape: the plaquette has a corner below the floor
    """
    raw, masked, _, nz = _raw_and_mask(phase, amplitude, floor, abs_floor)
    raw[masked] = 0
    return _back(raw, nz), _back(masked, nz)


def _masked_per_frame(raw, masked, nz):
    m = ((raw != 0) & masked).reshape(raw.shape[0], -1).sum(axis=1)
    return m if nz is None else m.reshape(-1, nz).sum(axis=1)


def masked_counts(phase, amplitude, floor=DEFAULT_FLOOR, abs_floor=0.0):
    """Number of masked plaquettes per frame whose phase winds (reported as masked, never as singular)."""
    raw, masked, _, nz = _raw_and_mask(phase, amplitude, floor, abs_floor)
    return _masked_per_frame(raw, masked, nz)


# ------------------------------------------------------------------------------------ bilinear roots
def bilinear_roots(z00, z10, z01, z11):
    """Roots (u, v) in [0, 1]^2 of the complex bilinear interpolant of four corner values.

    ``z(u, v) = a + b u + c v + d u v``. Returns ``(u, v, ok)`` with shape (N, 2): up to two roots per
    cell, ``ok`` marking the valid ones.
    """
    a = z00
    b = z10 - z00
    c = z01 - z00
    d = z11 - z10 - z01 + z00
    A2 = np.imag(c * np.conj(d))
    A1 = np.imag(a * np.conj(d) + c * np.conj(b))
    A0 = np.imag(a * np.conj(b))
    scale = np.maximum.reduce([np.abs(z00), np.abs(z10), np.abs(z01), np.abs(z11)])
    scale = np.where(scale > 0, scale, 1.0)
    n = a.shape[0]
    vs = np.full((n, 2), np.nan)
    quad = np.abs(A2) > 1e-12 * scale ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = A1 ** 2 - 4 * A2 * A0
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        # numerically stable quadratic roots
        qq = -0.5 * (A1 + np.copysign(sq, A1))
        r1 = qq / A2
        r2 = A0 / qq
        lin = -A0 / A1
        vs[:, 0] = np.where(quad, r1, lin)
        vs[:, 1] = np.where(quad, r2, np.nan)
        bb = b[:, None] + d[:, None] * vs
        aa = a[:, None] + c[:, None] * vs
        us = -np.real(aa * np.conj(bb)) / np.abs(bb) ** 2
        eps = 1e-9
        ok = np.isfinite(us) & np.isfinite(vs) & (us >= -eps) & (us <= 1 + eps) & (vs >= -eps) & (vs <= 1 + eps)
        zres = a[:, None] + b[:, None] * us + c[:, None] * vs + d[:, None] * us * vs
        ok &= np.abs(zres) <= 1e-6 * scale[:, None]
    # drop a duplicate second root
    dup = ok[:, 0] & ok[:, 1] & (np.abs(us[:, 0] - us[:, 1]) < 1e-9) & (np.abs(vs[:, 0] - vs[:, 1]) < 1e-9)
    ok[dup, 1] = False
    return np.clip(us, 0, 1), np.clip(vs, 0, 1), ok


def _nearest_root(us, vs, ok, u_ref, v_ref):
    """The valid root nearest ``(u_ref, v_ref)`` of each row of :func:`bilinear_roots`' output, and
    whether there is one."""
    d = np.where(ok, (us - np.reshape(u_ref, (-1, 1))) ** 2 + (vs - np.reshape(v_ref, (-1, 1))) ** 2,
                 np.inf)
    rows = np.arange(us.shape[0])
    k = np.argmin(d, axis=1) if d.size else np.zeros(0, dtype=int)
    has = np.isfinite(d[rows, k]) if d.size else np.zeros(0, dtype=bool)
    return np.where(has, us[rows, k], np.nan), np.where(has, vs[rows, k], np.nan), has


def circular_vortex_fit(phases, charge, u0, v0, aspect=1.0, max_iter=100, tol=1e-13):
    """Position of the circular linear vortex that best fits four corner phases (phase-only input).

    The model is ``phi = theta0 + charge * atan2(y - y0, x - x0)`` in physical units, the corners at
    ``(0, 0), (1, 0), (0, aspect), (1, aspect)`` (one cell along u; ``aspect`` = the v spacing over the u
    spacing); ``(theta0, x0, y0)`` minimise the wrapped phase residuals (Gauss-Newton from ``(u0, v0)``,
    the position kept inside the plaquette). Four phases fix three unknowns: the fit is exact to
    round-off for a circular vortex. An elliptic one has five unknowns, more than four phases can fix:
    its error is measured (docs/analysis.md).

    Parameters
    ----------
    phases : ndarray (N, 4)
        Corner phases in the order (0, 0), (1, 0), (0, 1), (1, 1).
    charge : ndarray (N,)
        The plaquette's winding, +1 or -1 (u -> v counter-clockwise).
    u0, v0 : ndarray (N,)
        Starting position (fractions of the plaquette), e.g. the zero of the unit phasors.
    aspect : float or ndarray (N,)

    Returns
    -------
    u, v : ndarray (N,), fractions of the plaquette in [0, 1]; NaN where the fit failed.
    """
    ph = np.asarray(phases, dtype=np.float64)
    n = ph.shape[0]
    q = np.asarray(charge, dtype=np.float64).reshape(n, 1)
    asp = np.broadcast_to(np.asarray(aspect, dtype=np.float64), (n,)).reshape(n, 1)
    cx = np.broadcast_to(np.array([0.0, 1.0, 0.0, 1.0]), (n, 4))
    cy = np.array([0.0, 0.0, 1.0, 1.0]) * asp
    lo = 1e-9
    px = np.clip(np.asarray(u0, dtype=np.float64), lo, 1 - lo)
    py = np.clip(np.asarray(v0, dtype=np.float64), lo, 1 - lo) * asp[:, 0]
    th = np.angle(np.exp(1j * (ph - q * np.arctan2(cy - py[:, None], cx - px[:, None]))).sum(axis=1))
    eye = np.eye(3)
    for _ in range(max_iter):
        dx = cx - px[:, None]
        dy = cy - py[:, None]
        r2 = dx * dx + dy * dy
        res = wrap_angle(ph - th[:, None] - q * np.arctan2(dy, dx))
        jac = np.stack([np.ones_like(dx), q * dy / r2, -q * dx / r2], axis=-1)   # d model / d(th, x0, y0)
        jtj = np.einsum("nki,nkj->nij", jac, jac)
        jtj += 1e-12 * np.trace(jtj, axis1=1, axis2=2)[:, None, None] * eye   # a corner on the core
        step = np.linalg.solve(jtj, np.einsum("nki,nk->ni", jac, res)[..., None])[..., 0]
        th = th + step[:, 0]
        px_new = np.clip(px + step[:, 1], lo, 1 - lo)
        py_new = np.clip(py + step[:, 2], lo * asp[:, 0], (1 - lo) * asp[:, 0])
        moved = np.maximum(np.abs(px_new - px), np.abs(py_new - py))
        px, py = px_new, py_new
        if not np.any(moved > tol):
            break
    u, v = px, py / asp[:, 0]
    bad = ~(np.isfinite(u) & np.isfinite(v))
    return np.where(bad, np.nan, u), np.where(bad, np.nan, v)


def plaquette_zeros(phases, charge, amplitudes=None, aspect=1.0):
    """The singularity's position inside each singular plaquette: the estimator of the whole package
    (2D scenes, surfaces, filaments, ``analyse``).

    With ``amplitudes``, the zero of the bilinear interpolant of the complex signal
    ``A exp(i phi)`` at the four corners: exact to round-off for a linear field (a winding of +-1
    forces exactly one zero inside, every edge being a chord between values less than pi apart). With
    phases only, the circular linear vortex fitted to the four phases (:func:`circular_vortex_fit`,
    started from the zero of the unit phasors, which is biased towards the centre by up to 0.46 cells).
    Where neither gives a position, the unit phasors' zero, else the plaquette centre.

    Parameters
    ----------
    phases : ndarray (N, 4), corners (0, 0), (1, 0), (0, 1), (1, 1)
    charge : ndarray (N,) of +-1 (u -> v counter-clockwise)
    amplitudes : ndarray (N, 4) or None
    aspect : float or ndarray (N,): v spacing over u spacing (phase-only fit only)

    Returns
    -------
    u, v : ndarray (N,): fractions of the plaquette along its first and second axis.
    """
    ph = np.asarray(phases, dtype=np.float64)
    n = ph.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0)
    e = np.exp(1j * ph)

    def unit_phasors_zero(rows):
        us, vs, ok = bilinear_roots(e[rows, 0], e[rows, 1], e[rows, 2], e[rows, 3])
        u0, v0, has0 = _nearest_root(us, vs, ok, 0.5, 0.5)
        return np.where(has0, u0, 0.5), np.where(has0, v0, 0.5)

    if amplitudes is not None:
        z = np.asarray(amplitudes, dtype=np.float64) * e
        us, vs, ok = bilinear_roots(z[:, 0], z[:, 1], z[:, 2], z[:, 3])
        u, v, has = _nearest_root(us, vs, ok, 0.5, 0.5)
    else:
        u_ph, v_ph = unit_phasors_zero(np.arange(n))
        u, v = circular_vortex_fit(ph, charge, u_ph, v_ph, aspect)
        has = np.isfinite(u)
    if np.any(~has):
        log.debug("%d singular plaquettes without a zero of the interpolant: the unit phasors' zero (or "
                  "the centre) used", int((~has).sum()))
        rows = np.nonzero(~has)[0]
        u, v = u.copy(), v.copy()
        u[rows], v[rows] = unit_phasors_zero(rows)
    return u, v


def _coords(coords, nx, ny):
    if coords is None:
        return np.arange(nx, dtype=np.float64), np.arange(ny, dtype=np.float64)
    if len(coords) < 2:
        raise ValueError("coords must be (x, y) or (x, y, z) 1D arrays")
    xs = np.asarray(coords[0], dtype=np.float64)
    ys = np.asarray(coords[1], dtype=np.float64)
    if xs.shape != (nx,) or ys.shape != (ny,):
        raise ValueError(f"coords lengths ({xs.size}, {ys.size}) do not match the grid ({nx}, {ny})")
    if np.any(np.diff(xs) <= 0) or np.any(np.diff(ys) <= 0):
        raise ValueError("coords must be strictly increasing")
    return xs, ys


def _zcoords(coords, nz):
    if nz is None:
        return None
    if coords is not None and len(coords) >= 3 and coords[2] is not None:
        zs = np.asarray(coords[2], dtype=np.float64)
        if zs.shape != (nz,):
            raise ValueError(f"z coordinates length {zs.size} does not match nz={nz}")
        return zs
    return np.arange(nz, dtype=np.float64)


def _table(tstar, i, j, u, v, charge, xs, ys, nz, zs):
    three_d = nz is not None
    out = np.zeros(tstar.size, dtype=sing_dtype(three_d))
    if three_d:
        out["frame"] = tstar // nz
        out["z"] = zs[tstar % nz]
    else:
        out["frame"] = tstar
    out["x"] = xs[i] + u * (xs[i + 1] - xs[i])
    out["y"] = ys[j] + v * (ys[j + 1] - ys[j])
    out["charge"] = charge
    if three_d:
        out = out[np.lexsort((out["x"], out["y"], out["z"], out["frame"]))]
    return out


def find_singularities(phase, amplitude=None, coords=None, floor=DEFAULT_FLOOR, abs_floor=0.0,
                       return_masked=False):
    """Line-integral phase singularities with charge and sub-plaquette position.

    Parameters
    ----------
    phase : ndarray [t, x, y] or [t, x, y, z], radians
    amplitude : ndarray of the same shape, optional
        The Hilbert amplitude: plaquettes with a corner below the floor are masked, and the position is
        the zero of ``amplitude * exp(i phase)`` (exact for a linear field); without it, the circular
        vortex fitted to the phases (:func:`plaquette_zeros`).
    coords : (x, y) or (x, y, z) 1D coordinate arrays (default: indices)
    floor : float
        Relative amplitude noise floor (fraction of the frame's largest amplitude); default
        :data:`DEFAULT_FLOOR`.
    abs_floor : float
        Absolute amplitude floor (amplitude units).

    return_masked : bool
        Also return the number of masked winding plaquettes per frame.

    Returns
    -------
    structured ndarray with fields frame, x, y, (z), charge; sorted by frame
    (and, with ``return_masked``, an int array of masked counts per frame).
    """
    ch, masked, ph, nz = _raw_and_mask(phase, amplitude, floor, abs_floor)
    nmask = _masked_per_frame(ch, masked, nz) if return_masked else None
    ch[masked] = 0
    xs, ys = _coords(coords, ph.shape[1], ph.shape[2])
    zs = _zcoords(coords, nz)
    tstar, i, j = np.nonzero(ch)
    di, dj = np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1])
    corners = (tstar[:, None], i[:, None] + di, j[:, None] + dj)
    amp = None if amplitude is None else _as_txy(amplitude, "amplitude")[0][corners]
    u, v = plaquette_zeros(ph[corners], ch[tstar, i, j], amp, (ys[j + 1] - ys[j]) / (xs[i + 1] - xs[i]))
    table = _table(tstar, i, j, u, v, ch[tstar, i, j], xs, ys, nz, zs)
    return (table, nmask) if return_masked else table


def find_tips(signal, coords=None, times=None, amplitude=None, floor=DEFAULT_FLOOR, abs_floor=0.0,
              level="frame"):
    """Contour-intersection tips: ``s = s_c`` meets ``ds/dt = 0``, solved inside each cell.

    Parameters
    ----------
    signal : ndarray [t, x, y] or [t, x, y, z] (raw, no mean subtraction needed)
    coords : (x, y) or (x, y, z) coordinate arrays
    times : (T,) sample times for ds/dt (default: frame index); a central difference inside,
        one-sided second order at the ends (numpy.gradient)
    amplitude : optional Hilbert amplitude of the same shape: cells with a corner below the floor are
        masked, as for :func:`find_singularities`
    floor, abs_floor : noise floors as in :func:`find_singularities`
    level : {"frame", "mean"}
        ``"frame"`` (the seed's): ``s_c`` is the mean of the frame's minimum and maximum;
        ``"mean"``: ``s_c`` is each point's temporal mean over the record, the reference the Hilbert
        phase uses, so that tips and line-integral singularities describe the same level set.

    Returns
    -------
    structured ndarray (frame, x, y, (z), charge); ``s_c`` is per frame (and per z-slice in 3D).
    """
    s = np.asarray(signal, dtype=np.float64)
    if s.shape[0] < 3:
        raise ValueError(f"find_tips needs at least 3 frames, got {s.shape[0]}")
    t = np.arange(s.shape[0], dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    dsdt = np.gradient(s, t, axis=0)
    st, nz = _as_txy(s, "signal")
    gt, _ = _as_txy(dsdt, "signal")
    xs, ys = _coords(coords, st.shape[1], st.shape[2])
    zs = _zcoords(coords, nz)
    if level == "frame":
        flat = st.reshape(st.shape[0], -1)
        sc = 0.5 * (flat.min(axis=1) + flat.max(axis=1))
        F = st - sc[:, None, None]
    elif level == "mean":
        F = st - _as_txy(s.mean(axis=0, keepdims=True) * np.ones((s.shape[0],) + (1,) * (s.ndim - 1)),
                         "signal")[0]
    else:
        raise ValueError(f"level must be 'frame' or 'mean', got {level!r}")
    G = -gt
    # normalise G so the two interpolants have comparable magnitude (roots are scale invariant per
    # component, but the residual test is not)
    gs = np.abs(G).reshape(G.shape[0], -1).max(axis=1)
    fs = np.abs(F).reshape(F.shape[0], -1).max(axis=1)
    G = G * np.where(gs > 0, fs / np.where(gs > 0, gs, 1), 1.0)[:, None, None]

    def sign_change(a):
        c = np.stack([a[:, :-1, :-1], a[:, 1:, :-1], a[:, :-1, 1:], a[:, 1:, 1:]])
        return (c.min(axis=0) <= 0) & (c.max(axis=0) >= 0) & (c.min(axis=0) < c.max(axis=0))

    cand = sign_change(F) & sign_change(G)
    if amplitude is not None:
        amp, _ = _as_txy(amplitude, "amplitude")
        cand &= _corner_ok(amp, _frame_floor(amp, nz, floor, abs_floor))
    tstar, i, j = np.nonzero(cand)
    z = F + 1j * G
    z00, z10 = z[tstar, i, j], z[tstar, i + 1, j]
    z01, z11 = z[tstar, i, j + 1], z[tstar, i + 1, j + 1]
    us, vs, ok = bilinear_roots(z00, z10, z01, z11)
    # Jacobian sign at each root: Im(conj(dz/du) dz/dv)
    b = z10 - z00
    c = z01 - z00
    d = z11 - z10 - z01 + z00
    zu = b[:, None] + d[:, None] * vs
    zv = c[:, None] + d[:, None] * us
    jac = np.imag(np.conj(zu) * zv)
    ok &= jac != 0
    rr, kk = np.nonzero(ok)
    return _table(tstar[rr], i[rr], j[rr], us[rr, kk], vs[rr, kk], np.sign(jac[rr, kk]).astype(np.int8),
                  xs, ys, nz, zs)


# ------------------------------------------------------------------------------------ classification
def normalise_amplitude(amplitude):
    """Amplitude divided by its largest value in each frame (whole volume in 3D): values in [0, 1]."""
    a = np.asarray(amplitude, dtype=np.float64)
    mx = a.reshape(a.shape[0], -1).max(axis=1)
    mx = np.where(mx > 0, mx, 1.0)
    return a / mx.reshape((-1,) + (1,) * (a.ndim - 1))


def _locate(vals, grid):
    """Cell index and fraction of positions in a strictly increasing 1D grid (clipped to the grid)."""
    i = np.clip(np.searchsorted(grid, vals, side="right") - 1, 0, grid.size - 2)
    f = (vals - grid[i]) / (grid[i + 1] - grid[i])
    return i, f


def _zindex(sing, zs):
    return np.clip(np.searchsorted(zs, sing["z"] - 1e-9 * (abs(zs[-1]) + 1)), 0, zs.size - 1)


def seed_score(sing, amp_norm, coords):
    """The seed's score: sum of the four normalised corner amplitudes of each singularity's plaquette."""
    a = np.asarray(amp_norm)
    xs, ys = _coords(coords, a.shape[1], a.shape[2])
    i, _ = _locate(sing["x"], xs)
    j, _ = _locate(sing["y"], ys)
    f = sing["frame"]
    if a.ndim == 4:
        k = _zindex(sing, _zcoords(coords, a.shape[3]))
        return a[f, i, j, k] + a[f, i + 1, j, k] + a[f, i + 1, j + 1, k] + a[f, i, j + 1, k]
    return a[f, i, j] + a[f, i + 1, j] + a[f, i + 1, j + 1] + a[f, i, j + 1]


def _interp(a, f, x, y, xs, ys, k=None):
    i, fx = _locate(x, xs)
    j, fy = _locate(y, ys)
    if k is None:
        g = lambda ii, jj: a[f, ii, jj]  # noqa: E731
    else:
        g = lambda ii, jj: a[f, ii, jj, k]  # noqa: E731
    return ((1 - fx) * (1 - fy) * g(i, j) + fx * (1 - fy) * g(i + 1, j)
            + (1 - fx) * fy * g(i, j + 1) + fx * fy * g(i + 1, j + 1))


def circle_score(sing, amp_norm, coords, radius, n_points=32):
    """Mean normalised amplitude on a circle of physical radius ``radius`` around each singularity.

    Points of the circle outside the tissue are dropped; NaN when none is inside.
    """
    if not radius > 0:
        raise ValueError(f"radius must be > 0 (coordinate units), got {radius}")
    a = np.asarray(amp_norm)
    xs, ys = _coords(coords, a.shape[1], a.shape[2])
    ang = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    px = sing["x"][:, None] + radius * np.cos(ang)[None, :]
    py = sing["y"][:, None] + radius * np.sin(ang)[None, :]
    inside = (px >= xs[0]) & (px <= xs[-1]) & (py >= ys[0]) & (py <= ys[-1])
    f = np.broadcast_to(sing["frame"][:, None], px.shape)
    k = None
    if a.ndim == 4:
        k = np.broadcast_to(_zindex(sing, _zcoords(coords, a.shape[3]))[:, None], px.shape)
    vals = _interp(a, f, px, py, xs, ys, k)
    vals = np.where(inside, vals, 0.0)
    cnt = inside.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, vals.sum(axis=1) / cnt, np.nan)


def pair(mech, elec, distance, one_to_one=False):
    """Ground truth: which mechanical singularities are paired with an electrical one.

    A mechanical singularity is paired when an electrical singularity lies within ``distance`` in the
    same frame (and the same z-slice in 3D): co-localisation, the seed's criterion. With ``one_to_one``
    each electrical singularity pairs with at most one mechanical singularity, the nearest (greedy by
    distance): a pair of mechanical singularities created next to an electrical core then counts one
    paired and one unpaired.
    """
    if not distance > 0:
        raise ValueError(f"pairing distance must be > 0 (coordinate units), got {distance}")
    out = np.zeros(mech.size, dtype=bool)
    if elec is None or elec.size == 0 or mech.size == 0:
        return out
    three_d = "z" in mech.dtype.names
    for f in np.unique(mech["frame"]):
        mi = np.nonzero(mech["frame"] == f)[0]
        ei = np.nonzero(elec["frame"] == f)[0]
        if ei.size == 0:
            continue
        dx = mech["x"][mi, None] - elec["x"][None, ei]
        dy = mech["y"][mi, None] - elec["y"][None, ei]
        d2 = dx * dx + dy * dy
        if three_d:
            d2 = np.where(np.isclose(mech["z"][mi, None], elec["z"][None, ei]), d2, np.inf)
        d2 = np.where(d2 <= distance * distance, d2, np.inf)
        if not one_to_one:
            out[mi] = np.isfinite(d2).any(axis=1)
            continue
        while np.isfinite(d2).any():
            a, b = np.unravel_index(np.argmin(d2), d2.shape)
            out[mi[a]] = True
            d2[a, :] = np.inf
            d2[:, b] = np.inf
    return out


def classify(mech, amplitude, coords, radius=DEFAULT_RADIUS, elec=None, distance=None,
             threshold_seed=SEED_THRESHOLD, threshold_r=DEFAULT_THRESHOLD_R):
    """Scores, predicted classes and (with ``elec``) ground-truth pairing of mechanical singularities.

    Parameters
    ----------
    mech : singularity table from :func:`find_singularities`
    amplitude : the Hilbert amplitude the singularities came from ([t, x, y] or [t, x, y, z])
    coords : coordinate arrays
    radius : circle radius of the resolution-independent score (coordinate units)
    elec : electrical singularity table (or None)
    distance : pairing distance (coordinate units); required with ``elec``
    threshold_seed : threshold on the seed's 4-corner score (default 0.15, the seed's)
    threshold_r : threshold on the circle score (default :data:`DEFAULT_THRESHOLD_R`)

    Returns
    -------
    structured ndarray: the columns of ``mech`` plus paired, score, score_r, pred_seed, pred_r.
    """
    an = normalise_amplitude(amplitude)
    extra = [("paired", np.bool_), ("score", np.float64), ("score_r", np.float64),
             ("pred_seed", np.bool_), ("pred_r", np.bool_)]
    out = np.zeros(mech.size, dtype=np.dtype(mech.dtype.descr + extra))
    for name in mech.dtype.names:
        out[name] = mech[name]
    if mech.size:
        out["score"] = seed_score(mech, an, coords)
        out["score_r"] = circle_score(mech, an, coords, radius)
        out["pred_seed"] = out["score"] > threshold_seed
        out["pred_r"] = out["score_r"] > threshold_r
    if elec is not None:
        if distance is None:
            raise ValueError("classify: a pairing distance is needed with electrical singularities")
        out["paired"] = pair(mech, elec, distance)
    return out


def precision_recall(predicted, truth):
    """Precision and recall of ``predicted`` (paired) against ``truth`` (paired); NaN when undefined."""
    p = np.asarray(predicted, dtype=bool)
    t = np.asarray(truth, dtype=bool)
    tp = int((p & t).sum())
    fp = int((p & ~t).sum())
    fn = int((~p & t).sum())
    prec = tp / (tp + fp) if tp + fp else float("nan")
    rec = tp / (tp + fn) if tp + fn else float("nan")
    return {"precision": prec, "recall": rec, "tp": tp, "fp": fp, "fn": fn,
            "tn": int((~p & ~t).sum())}


def counts_per_frame(table, n_frames):
    """Number of rows per frame, shape (n_frames,)."""
    return np.bincount(np.asarray(table["frame"], dtype=np.int64), minlength=n_frames)[:n_frames]
