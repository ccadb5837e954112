"""The analysis of any strain movie (``emtaichi analyse``): validation, masking, the wavelength and the
analysis itself, on arrays. Reading a movie from a file and writing the analysis's files are
:mod:`emtaichi.record.movie_files`'s.

Tissue mask
-----------
A tissue mask (``True``/non-zero where there is tissue, shaped like the movie's spatial axes in the
movie file's axis order; an array already in x, y(, z) order is accepted when its shape tells the two
apart) marks the points where the movie means something, e.g. the sector of an ultrasound scan.
Points outside the tissue, and within ``margin`` samples of one (Chebyshev distance, default 1), are
*not analysed*: their signal is replaced by a constant, so their Hilbert amplitude is exactly zero and
every plaquette (2D, per z-slice) and cube face (3D filaments) with a corner there is below the noise
floor, never singular. So no singularity is reported on or next to a masked point. The constant lies
within every frame's range of the tissue signal, so the seed's contour level ``s_c`` (mean of the
frame's minimum and maximum) of the tips is unchanged, and the amplitude normalisation (frame maximum)
sees only tissue. The circle score averages only circle points whose interpolation cell lies in the
analysed tissue (a circle reaching out of the tissue is not pulled down by the zero amplitude there).
Non-finite values outside the tissue are ignored.

Analysis
--------
:func:`analyse_movie` runs :func:`emtaichi.analysis.pipeline.analyse` (Hilbert phase and amplitude,
line-integral singularities, contour tips, both classifier scores, pairing with ``elec``, precision and
recall) and, for a 3D movie, :func:`emtaichi.analysis.filaments.find_filaments`. The circle radius and
the pairing distance default to 0.15 and 0.3 of the pattern's wavelength (the 2D scenes' ``sigma_s`` and
``pair_distance`` in units of ``lambda_s``), the wavelength estimated from the phase gradient as
``2 pi / median |grad phi|`` over points above a tenth of the frame's largest amplitude, unless given.
:func:`emtaichi.record.movie_files.write_movie_analysis` writes ``NAME_analysis.h5`` (the layout of a scene's ``/analysis``),
``NAME_analysis.json``, the figure ``NAME_analysis.png`` and the rerun recording ``NAME_analysis.rrd``.

This module uses numpy only (no files, no taichi).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from emtaichi.analysis.singularities import (DEFAULT_FLOOR, DEFAULT_THRESHOLD_R, SEED_THRESHOLD,
                                             normalise_amplitude, pair, precision_recall)
from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Movie", "MovieAnalysis", "fill_nonfinite", "check_finite", "check_same_grid", "check_window",
           "analyse_movie", "estimate_wavelength", "MIN_FRAMES", "RADIUS_PER_WAVELENGTH",
           "DISTANCE_PER_WAVELENGTH"]

#: Fewest frames an analysis accepts (the smallest Hilbert window, and the tips' time derivative).
MIN_FRAMES = 4
#: Default circle-score radius and pairing distance, in wavelengths (the 2D scenes' 0.15 and 0.3
#: lambda_s: the arm thickness sigma_s and twice it).
RADIUS_PER_WAVELENGTH = 0.15
DISTANCE_PER_WAVELENGTH = 0.3

@dataclass
class Movie:
    """A movie in the analysis layout.

    Attributes
    ----------
    signal : ndarray [t, x, y] or [t, x, y, z], float32 or float64 (as stored; other types float64)
    coords : tuple of 1D arrays (x, y[, z]), strictly increasing
    times : ndarray (T,)
    tissue : bool ndarray [x, y(, z)] or None (None: all tissue)
    source : str, ``FILE:DATASET``
    units, length_units, time_units : str
    file_axes : tuple of str, the axis order in the file (e.g. ``("x", "y", "t")``)
    """

    signal: np.ndarray
    coords: tuple
    times: np.ndarray
    tissue: np.ndarray | None = None
    source: str = ""
    units: str = "1"
    length_units: str = "samples"
    time_units: str = "frames"
    file_axes: tuple = ()
    filled: int = 0

    @property
    def ndim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return self.signal.ndim - 1

    @property
    def spatial_shape(self) -> tuple:
        return self.signal.shape[1:]


@dataclass
class MovieAnalysis:
    """Result of :func:`analyse_movie`: the pipeline's :class:`~emtaichi.analysis.pipeline.Analysis`,
    the filaments (3D), the parameters used and the summary (JSON-able)."""

    result: Any
    movie: Movie
    elec: Movie | None
    analysed: np.ndarray | None
    filaments: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    #: activation, APD and conduction-velocity maps (:class:`~emtaichi.analysis.activation.ActivationMaps`)
    #: of a voltage movie, when asked for
    activation: Any = None
    #: the mechanical singularities (2D: ``track_of``, ``tracks``) or filaments (3D: ``filament_tracks``)
    #: followed through the movie, and their ``summary``
    tracks: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------- parsing
# --------------------------------------------------------------------------------------- loading
# --------------------------------------------------------------------------------------- validation
def _where(bad: np.ndarray, names: str) -> str:
    idx = np.argwhere(bad)[0]
    return f"frame {idx[0]} at " + ", ".join(f"{n} index {i}" for n, i in zip(names, idx[1:]))


def check_finite(movie: Movie, what: str = "the movie") -> None:
    """Refuse non-finite values inside the tissue, with their count and where they are."""
    sig = movie.signal
    bad = ~np.isfinite(sig)
    if movie.tissue is not None:
        bad &= movie.tissue[None]
    n = int(bad.sum())
    if n == 0:
        return
    nan = int(np.isnan(sig)[bad].sum())
    points = int(bad.any(axis=0).sum())
    frames = int(bad.reshape(bad.shape[0], -1).any(axis=1).sum())
    allbad = int(bad.all(axis=0).sum())
    raise ConfigError(
        f"{movie.source} ({what}) has {n} non-finite values ({nan} NaN, {n - nan} inf) at {points} points "
        f"in {frames} of {sig.shape[0]} frames, first at {_where(bad, 'xyz')}"
        + (f"; {allbad} points are non-finite in every frame" if allbad else "")
        + "; --fill interpolate fills them in time (points with no finite frame become non-tissue), "
          "or give a --mask that excludes them")


def fill_nonfinite(movie: Movie) -> Movie:
    """Fill non-finite tissue values by linear interpolation in time between the point's finite frames
    (held constant before the first and after the last). A point finite in no frame leaves the tissue."""
    sig = movie.signal
    bad = ~np.isfinite(sig)
    tissue = np.ones(movie.spatial_shape, dtype=bool) if movie.tissue is None else movie.tissue.copy()
    bad &= tissue[None]
    n = int(bad.sum())
    if n == 0:
        return movie
    sig = sig.copy()
    flat = sig.reshape(sig.shape[0], -1)
    bflat = bad.reshape(bad.shape[0], -1)
    dead = bflat.all(axis=0)
    t = np.arange(sig.shape[0], dtype=np.float64)
    for col in np.nonzero(bflat.any(axis=0) & ~dead)[0]:
        ok = ~bflat[:, col]
        flat[~ok, col] = np.interp(t[~ok], t[ok], flat[ok, col])
    tissue.reshape(-1)[dead] = False
    if not tissue.any():
        raise ConfigError(f"{movie.source} has no point with a finite value in any frame")
    if dead.any():
        log.warning("%s: %d points are non-finite in every frame and are treated as outside the tissue",
                    movie.source, int(dead.sum()))
    log.info("%s: filled %d non-finite values by interpolation in time", movie.source, n)
    return replace(movie, signal=sig, tissue=tissue, filled=n)


def check_same_grid(movie: Movie, other: Movie, what: str = "--electrical") -> None:
    """Refuse an electrical movie on another grid or with another number of frames."""
    if other.signal.shape != movie.signal.shape:
        raise ConfigError(f"{what} {other.source} has shape {other.signal.shape} in (t, x, y[, z]) order; "
                          f"the movie {movie.source} has {movie.signal.shape}: they must share the grid")
    for k, (a, b) in enumerate(zip(movie.coords, other.coords)):
        if not np.allclose(a, b, rtol=1e-9, atol=1e-12 * (abs(a).max() + 1)):
            raise ConfigError(f"{what} {other.source}: its {'xyz'[k]} coordinates differ from the movie's "
                              f"({b[0]:g}..{b[-1]:g} vs {a[0]:g}..{a[-1]:g})")


def check_window(n_frames: int, window: int | None, hop: int | None) -> None:
    """Refuse a window longer than the movie, or an invalid window/hop."""
    if window is None:
        if hop is not None:
            raise ConfigError(f"--hop {hop} needs a --window")
        return
    if window < MIN_FRAMES:
        raise ConfigError(f"--window must be an integer >= {MIN_FRAMES} frames, got {window}")
    if n_frames < window:
        raise ConfigError(f"the movie has {n_frames} frames, too short for one analysis window of "
                          f"--window {window}; give a shorter window or omit it (whole movie)")
    if hop is not None and not (1 <= hop <= window):
        raise ConfigError(f"--hop must be an integer in [1, --window = {window}], got {hop}")


# --------------------------------------------------------------------------------------- analysis
def _dilate(mask: np.ndarray, margin: int) -> np.ndarray:
    """Chebyshev dilation of a boolean array by ``margin`` samples (a 3^d box, ``margin`` times)."""
    out = mask.copy()
    for _ in range(margin):
        for ax in range(out.ndim):
            g = out.copy()
            lo = [slice(None)] * out.ndim
            hi = [slice(None)] * out.ndim
            lo[ax], hi[ax] = slice(1, None), slice(None, -1)
            g[tuple(hi)] |= out[tuple(lo)]
            g[tuple(lo)] |= out[tuple(hi)]
            out = g
    return out


def _blank(signal: np.ndarray, analysed: np.ndarray) -> np.ndarray:
    """Signal with the points outside ``analysed`` set to one constant inside every frame's tissue range.

    A constant has zero Hilbert amplitude (its mean is subtracted); a value within each frame's
    [min, max] over the analysed points keeps the tips' level s_c = (min + max) / 2 unchanged.
    """
    out = signal.copy()
    inside = out[:, analysed]
    lo = float(np.max(inside.min(axis=1)))
    hi = float(np.min(inside.max(axis=1)))
    c = float(np.clip(np.mean(inside, dtype=np.float64), min(lo, hi), max(lo, hi)))
    if lo > hi:
        log.warning("the tissue signal drifts: no constant lies within every frame's range, so the "
                    "contour tips' level s_c may shift near the mask")
    out[:, ~analysed] = c
    return out


def estimate_wavelength(phase: np.ndarray, amplitude: np.ndarray, coords, analysed=None) -> float:
    """``2 pi / median |grad phase|`` over points whose amplitude exceeds a tenth of the frame maximum
    (wrapped forward differences; per z-slice in 3D, the in-plane gradient). NaN when undefined."""
    ph = np.asarray(phase, dtype=np.float64)
    an = normalise_amplitude(amplitude)
    xs, ys = coords[0], coords[1]
    dpx = (ph[:, 1:, :-1] - ph[:, :-1, :-1] + np.pi) % (2 * np.pi) - np.pi
    dpy = (ph[:, :-1, 1:] - ph[:, :-1, :-1] + np.pi) % (2 * np.pi) - np.pi
    hx = np.diff(xs).reshape((1, -1, 1) + (1,) * (ph.ndim - 3))
    hy = np.diff(ys).reshape((1, 1, -1) + (1,) * (ph.ndim - 3))
    g = np.hypot(dpx / hx, dpy / hy)
    ok = (an[:, :-1, :-1] > 0.1) & (an[:, 1:, :-1] > 0.1) & (an[:, :-1, 1:] > 0.1)
    if analysed is not None:
        a = analysed[:-1, :-1] & analysed[1:, :-1] & analysed[:-1, 1:]
        ok &= a[None]
    vals = g[ok & np.isfinite(g) & (g > 0)]
    if vals.size == 0:
        return float("nan")
    return float(2 * np.pi / np.median(vals))


def _tissue_circle_score(sing, amp_norm, coords, radius, analysed, n_points=32):
    """Circle score counting only circle points whose bilinear cell has 4 analysed corners."""
    a = np.asarray(amp_norm)
    xs, ys = coords[0], coords[1]
    ang = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    px = sing["x"][:, None] + radius * np.cos(ang)[None, :]
    py = sing["y"][:, None] + radius * np.sin(ang)[None, :]
    inside = (px >= xs[0]) & (px <= xs[-1]) & (py >= ys[0]) & (py <= ys[-1])
    i = np.clip(np.searchsorted(xs, px, side="right") - 1, 0, xs.size - 2)
    j = np.clip(np.searchsorted(ys, py, side="right") - 1, 0, ys.size - 2)
    fx = (px - xs[i]) / (xs[i + 1] - xs[i])
    fy = (py - ys[j]) / (ys[j + 1] - ys[j])
    f = np.broadcast_to(sing["frame"][:, None], px.shape)
    if a.ndim == 4:
        zs = coords[2]
        k = np.clip(np.searchsorted(zs, sing["z"] - 1e-9 * (abs(zs[-1]) + 1)), 0, zs.size - 1)
        k = np.broadcast_to(k[:, None], px.shape)
        g = lambda ii, jj: a[f, ii, jj, k]  # noqa: E731
        t = lambda ii, jj: analysed[ii, jj, k]  # noqa: E731
    else:
        g = lambda ii, jj: a[f, ii, jj]  # noqa: E731
        t = lambda ii, jj: analysed[ii, jj]  # noqa: E731
    inside &= t(i, j) & t(i + 1, j) & t(i, j + 1) & t(i + 1, j + 1)
    vals = ((1 - fx) * (1 - fy) * g(i, j) + fx * (1 - fy) * g(i + 1, j)
            + (1 - fx) * fy * g(i, j + 1) + fx * fy * g(i + 1, j + 1))
    vals = np.where(inside, vals, 0.0)
    cnt = inside.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, vals.sum(axis=1) / cnt, np.nan)


def _range(a):
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return [float(a.min()), float(a.max())] if a.size else None


def analyse_movie(movie: Movie, elec: Movie | None = None, window: int | None = None,
                  hop: int | None = None, floor: float = DEFAULT_FLOOR, abs_floor: float = 0.0,
                  elec_abs_floor: float = 0.0, radius: float | None = None,
                  distance: float | None = None, wavelength: float | None = None, margin: int = 1,
                  threshold_seed: float = SEED_THRESHOLD, threshold_r: float = DEFAULT_THRESHOLD_R,
                  tips: bool = True, filaments: bool = True) -> MovieAnalysis:
    """The analysis a scene writes, for any movie (see the module docstring).

    Parameters
    ----------
    movie : Movie
        From :func:`load_movie` (``tissue`` set by the caller, non-finite values checked or filled).
    elec : Movie, optional
        Electrical movie (voltage, activation, Ta) on the same grid: pairing, precision and recall.
    window, hop : int, optional
        Hilbert analysis window and hop in frames (None: the whole movie).
    floor, abs_floor, elec_abs_floor : float
        Relative and absolute amplitude noise floors (:func:`emtaichi.analysis.pipeline.analyse`).
    radius, distance : float, optional
        Circle-score radius and pairing distance (coordinate units); default 0.15 and 0.3 wavelengths.
    wavelength : float, optional
        Pattern wavelength (coordinate units) for those defaults; default estimated from the phase.
    margin : int
        Samples next to a non-tissue point that are not analysed either (>= 0; 1: no singularity on
        or next to a masked point).
    threshold_seed, threshold_r : float
        Classifier thresholds (seed's 4-corner score, circle score).
    tips, filaments : bool
        Contour tips; 3D filaments (3D movies only).
    """
    from emtaichi.analysis.phase import hilbert_phase
    from emtaichi.analysis.pipeline import analyse

    if elec is not None:
        check_same_grid(movie, elec)
    check_window(movie.signal.shape[0], window, hop)
    if int(margin) != margin or margin < 0:
        raise ConfigError(f"--margin must be an integer >= 0 samples, got {margin}")
    analysed = None
    sig = movie.signal
    esig = None if elec is None else elec.signal
    tissue = movie.tissue
    if elec is not None and elec.tissue is not None:
        tissue = elec.tissue if tissue is None else (tissue & elec.tissue)
    if tissue is not None and not tissue.all():
        analysed = ~_dilate(~tissue, int(margin))
        if not analysed.any():
            raise ConfigError(f"no point is analysed: every tissue point lies within --margin {margin} "
                              f"samples of a non-tissue point")
        sig = _blank(sig, analysed)
        if esig is not None:
            esig = _blank(esig, analysed)
    for m, s in ((movie, sig), (elec, esig)):
        if s is not None and not np.all(np.isfinite(s)):
            check_finite(replace(m, signal=s, tissue=analysed))
    coords = movie.coords
    params: dict[str, Any] = {"window": window, "hop": hop, "floor": floor, "abs_floor": abs_floor,
                              "elec_abs_floor": elec_abs_floor, "margin": margin,
                              "threshold_seed": threshold_seed, "threshold_r": threshold_r}
    if radius is None or distance is None:
        if wavelength is None:
            ph, amp = hilbert_phase(sig, window, hop)
            wavelength = estimate_wavelength(ph, amp, coords, analysed)
            if not math.isfinite(wavelength):
                raise ConfigError("cannot estimate the wavelength from the phase (no point above a tenth "
                                  "of the largest amplitude); give --wavelength or --radius and "
                                  "--pair-distance")
            params["wavelength_estimated"] = True
            span = max(float(c[-1] - c[0]) for c in coords[:2])
            if wavelength > span:
                log.warning("estimated wavelength %.4g exceeds the field of view %.4g (no clear wave in the "
                            "movie?): the default radius and pairing distance follow it; give --wavelength "
                            "or --radius and --pair-distance", wavelength, span)
        radius = RADIUS_PER_WAVELENGTH * wavelength if radius is None else radius
        distance = DISTANCE_PER_WAVELENGTH * wavelength if distance is None else distance
    params.update({"wavelength": wavelength, "radius": radius, "pair_distance": distance})
    if not (radius > 0 and distance > 0):
        raise ConfigError(f"--radius and --pair-distance must be > 0, got {radius} and {distance}")
    res = analyse(sig, coords, movie.times, elec_signal=esig, window=window, hop=hop, floor=floor,
                  abs_floor=abs_floor, elec_abs_floor=elec_abs_floor, radius=radius, distance=distance,
                  threshold_seed=threshold_seed, threshold_r=threshold_r, tips=tips)
    if analysed is not None:
        _rescore(res, coords, radius, threshold_r, analysed, esig is not None)
        for d in (res.mech, res.elec):
            if d is not None:
                d["phase"] = d["phase"].copy()
                d["phase"][:, ~analysed] = np.nan
    fil: dict[str, Any] = {}
    if filaments and movie.ndim == 3:
        from emtaichi.analysis.filaments import filaments_table, find_filaments, pair_filaments

        fm = find_filaments(res.mech["phase"] if analysed is None else np.nan_to_num(res.mech["phase"]),
                            res.mech["amplitude"], coords, floor=floor, abs_floor=abs_floor)
        fil["mech"] = fm
        fil["mech_table"] = filaments_table(fm)
        if res.elec is not None:
            fe = find_filaments(res.elec["phase"] if analysed is None else np.nan_to_num(res.elec["phase"]),
                                res.elec["amplitude"], coords, floor=floor, abs_floor=elec_abs_floor)
            fil["elec"] = fe
            fil["elec_table"] = filaments_table(fe)
            fil["mech_paired"] = pair_filaments(fm, fe, distance)
    out = MovieAnalysis(res, movie, elec, analysed, fil, params)
    out.tracks = _tracks(res, movie, fil, radius, distance)
    out.summary = _summary(out)
    return out


def _tracks(res, movie, fil, radius, distance) -> dict:
    """The mechanical singularities (2D) or filaments (3D) followed through the movie: links of at most
    the pairing distance per frame, one frame's gap allowed; births and deaths of opposite charges
    within it are a pair's, within the circle radius of the field of view's edge the boundary's."""
    from emtaichi.analysis.tracks import bounds_of, track_filaments, track_points, track_summary

    nt = movie.signal.shape[0]
    dt = float(np.mean(np.diff(movie.times))) if nt > 1 else None
    if movie.ndim == 2:
        track_of, tracks = track_points(res.mech["singularities"], n_frames=nt, max_step=distance, max_gap=1,
                                        pair_distance=distance, bounds=bounds_of(movie.coords), edge=radius)
        return {"track_of": track_of, "tracks": tracks, "summary": track_summary(tracks, dt)}
    if "mech_table" in fil:
        track_of, tracks = track_filaments(fil["mech_table"], n_frames=nt, max_step=distance, max_gap=1)
        life = tracks["frames"].astype(float)
        return {"filament_tracks": tracks,
                "summary": {"filament_tracks": int(tracks.size),
                            "lifetime_frames_median": float(np.median(life)) if life.size else None,
                            "lifetime_frames_max": int(life.max()) if life.size else None}}
    return {}


def _rescore(res, coords, radius, threshold_r, analysed, has_elec) -> None:
    """Replace the circle score by the tissue-aware one and update its class and summary."""
    cls = res.mech["singularities"]
    if cls.size:
        an = normalise_amplitude(res.mech["amplitude"])
        cls["score_r"] = _tissue_circle_score(cls, an, coords, radius, analysed)
        cls["pred_r"] = cls["score_r"] > threshold_r
    s = res.summary["classifier_r"]
    if has_elec:
        s.update(precision_recall(cls["pred_r"], cls["paired"]))
        s["score_paired_range"] = _range(cls["score_r"][cls["paired"]])
        s["score_unpaired_range"] = _range(cls["score_r"][~cls["paired"]])
    else:
        s["predicted_paired_total"] = int(cls["pred_r"].sum())
        s["predicted_unpaired_total"] = int((~cls["pred_r"]).sum())
    s["tissue_aware"] = True


def _summary(a: MovieAnalysis) -> dict:
    m = a.movie
    res = a.result
    nt = m.signal.shape[0]
    s: dict[str, Any] = {
        "source": m.source,
        "shape_t_x_y_z": list(m.signal.shape),
        "file_axes": ",".join(m.file_axes),
        "units": m.units, "length_units": m.length_units, "time_units": m.time_units,
        "spacing": [float(np.mean(np.diff(c))) for c in m.coords],
        "origin": [float(c[0]) for c in m.coords],
        "time_step": float(np.mean(np.diff(m.times))) if nt > 1 else None,
        "tissue_points": int(np.prod(m.spatial_shape) if m.tissue is None else m.tissue.sum()),
        "analysed_points": int(np.prod(m.spatial_shape) if a.analysed is None else a.analysed.sum()),
        "filled_values": int(m.filled),
        "params": dict(a.params),
    }
    if a.elec is not None:
        s["electrical_source"] = a.elec.source
        e = res.elec["singularities"]
        cls = res.mech["singularities"]
        found = pair(e, cls, a.params["pair_distance"])
        s["elec_found_fraction"] = float(found.mean()) if e.size else float("nan")
        for key, pred in (("classifier_seed", "pred_seed"), ("classifier_r", "pred_r")):
            hit = pair(e, cls[cls[pred]], a.params["pair_distance"])
            s[f"elec_found_and_{key}_paired_fraction"] = float(hit.mean()) if e.size else float("nan")
    s.update(res.summary)
    if a.tracks.get("summary"):
        s["tracks"] = a.tracks["summary"]
    if a.filaments:
        fm = a.filaments["mech"]
        c = np.bincount([f.frame for f in fm], minlength=nt)[:nt] if fm else np.zeros(nt, int)
        s["mech_filaments_per_frame_mean"] = float(c.mean())
        s["mech_filaments_closed_total"] = int(sum(f.closed for f in fm))
        if "elec" in a.filaments:
            fe = a.filaments["elec"]
            ce = np.bincount([f.frame for f in fe], minlength=nt)[:nt] if fe else np.zeros(nt, int)
            s["elec_filaments_per_frame_mean"] = float(ce.mean())
            s["mech_filaments_paired_total"] = int(np.sum(a.filaments["mech_paired"]))
    return s


# --------------------------------------------------------------------------------------- output
