"""noise_robustness: how much measurement noise, blur and frame-rate loss the singularity classifier survives.

The seed proposes to locate electrical rotor cores from a mechanical measurement (ultrasound strain) by
classifying mechanical phase singularities as paired or unpaired. Its 2D results are noise-free; this
scene measures what a measurement does to them. On the 2D analytic-pattern scenes (``iso_spiral_2d``,
``aniso_spiral_2d``, ``aniso_target_2d``: :mod:`emtaichi.experiments.scenes2d`, the seed's "Two-dimensional FEM
computations"; ``iso_target`` and ``plane_wave`` with free edges can be added to ``scenes``: patterns
without a rotor, for the false-positive rate) the strain movie of one rotation is degraded by

- **resolution**: a Gaussian point-spread function of FWHM ``r`` then voxels of side ``r``
  (:func:`emtaichi.analysis.preprocess.degrade_resolution`), for ``r`` in ``resolutions_mm``;
- **frame rate**: every k-th frame, ``frames_per_rotation`` from 64 down to 8
  (:func:`~emtaichi.analysis.preprocess.decimate_frames`);
- **noise**: additive Gaussian white noise at ``snr_db`` (40 to 0 dB, and on to -10 dB to find where
  the preprocessed analysis breaks) relative to the strain power
  (:func:`~emtaichi.analysis.preprocess.white_noise`: ``SNR = 10 log10(<(s - <s>_t)^2> / sigma_n^2)``),
  added last, on the measured grid and frames, one realisation per ``seeds``;

and analysed with and without the preprocessing a user would apply (:mod:`emtaichi.analysis.preprocess`:
Gaussian smoothing of standard deviation ``smooth_mm`` and a periodic low-pass in time at
``lowpass_harmonics`` times the rotation frequency; the movies span one rotation). The ground truth is
the noise-free tension Ta degraded the same way (its singularities: the electrical rotor) and the
noise-free strain at full resolution (its singularities: the true mechanical ones).

Physical scale (an assumption, stated): the 2D patterns are in units of the spiral wavelength
``lambda_s``; a clinical probe images millimetres, so ``lambda_mm`` (default 8 mm) converts. 8 mm is the
electrical spiral wavelength across the fibers in the seed's 3D slab regime (emtaichi's 2D Karma spiral
measures 5.5 mm across and 13.9 mm along the fibers, docs/excitation.md; a fibrillating human ventricle
has wavelengths of one to a few centimetres, so 8 mm is on the demanding side). Clinical 3D
(matrix-array) echocardiography resolves about 0.5 to 1 mm, i.e. 16 to 8 samples per ``lambda_s``.
The domain is the seed's ``L = 3 lambda_s`` (24 mm at 8 mm).

Measured per condition (scene, resolution, frames per rotation, SNR, preprocessing, seed): mechanical
singularities per frame; *spurious* ones per frame (those left over when every true mechanical
singularity of the frame, from the noise-free full-resolution strain, is matched to at most one
detected singularity within ``pair_distance``, nearest first); the share of electrical singularities with a mechanical one within
``pair_distance`` (*core found*) and with one the classifier calls paired (*core found and classified*);
precision, recall and false positives per frame of both classifiers (the seed's 4-corner score > 0.15
and the circle score > 0.14 at radius 0.15 lambda_s).

Outputs: ``NAME.json`` (every row, and per scene, resolution and preprocessing the lowest SNR at which
the core is still found and classified in >= 90 % of frames, with the false-positive rate there),
``NAME.md`` (those tables, the README summary), ``NAME.png`` (curves), ``/analysis/noise/rows`` in
``NAME.h5`` (one row per condition). Docs: docs/analyse.md.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from emtaichi.plane2d import patterns
from emtaichi.analysis.pipeline import analyse
from emtaichi.analysis.preprocess import (decimate_frames, degrade_resolution, spatial_filter,
                                          temporal_filter, white_noise)
from emtaichi.analysis.singularities import DEFAULT_RADIUS, pair
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.plane2d.eigenstrain import PlaneStressSolver, choose_solver, lu_memory_estimate_mb
from emtaichi.core.fibers import Fibers
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)

#: The 2D scenes measured: name -> (pattern, fibers).
SCENES = {"iso_spiral": ("spiral", "iso"), "aniso_spiral": ("spiral", "x"),
          "aniso_target": ("target", "x"), "iso_target": ("target", "iso"),
          "plane_wave": ("plane", "x")}
#: A core counts as found at a condition when found (and classified) in this share of its frames.
FOUND = 0.9


def _csv_floats(text: str) -> list[float]:
    return [float(v) for v in str(text).split(",") if v.strip()]


def _check_floats(text: str):
    try:
        vals = _csv_floats(text)
    except ValueError:
        return "a comma list of numbers"
    if not vals or not all(math.isfinite(v) for v in vals):
        return "needs at least one finite number"
    return None


def _check_scenes(text: str):
    names = [s.strip() for s in str(text).split(",") if s.strip()]
    bad = [n for n in names if n not in SCENES]
    if not names or bad:
        return f"unknown {bad}; choose from {', '.join(SCENES)}"
    return None


@dataclass(frozen=True)
class Params(Config):
    scenes: str = param("iso_spiral,aniso_spiral,aniso_target", "2D scenes measured (comma list)",
                        unit="-", check=_check_scenes, allowed=f"a comma list of {', '.join(SCENES)}")
    cells: int = param(96, "cells per side of the noise-free movie (L = 3 lambda_s)", unit="-", ge=16)
    frames: int = param(64, "frames per rotation of the noise-free movie", unit="-", ge=8)
    lambda_mm: float = param(8.0, "assumed spiral wavelength lambda_s", unit="mm", gt=0.0)
    resolutions_mm: str = param("0.25,0.5,0.75,1.0", "imaging resolutions (PSF FWHM = voxel side); "
                                "multiples of the movie's cell", unit="mm", check=_check_floats,
                                allowed="a comma list of mm")
    snr_db: str = param("40,30,20,10,5,0,-5,-10", "noise levels, SNR relative to the strain power", unit="dB",
                        check=_check_floats, allowed="a comma list of dB")
    frames_per_rotation: str = param("64,32,16,8", "frame rates of the frame-rate sweep; divide frames",
                                     unit="1/rotation", check=_check_floats, allowed="a comma list")
    fpr_resolution_mm: float = param(0.5, "resolution of the frame-rate sweep", unit="mm", gt=0.0)
    fpr_snr_db: str = param("inf,20,10", "noise levels of the frame-rate sweep (inf: none)", unit="dB",
                            allowed="a comma list of dB or inf")
    seeds: int = param(3, "noise realisations per condition", unit="-", ge=1)
    smooth_mm: float = param(0.5, "preprocessing: Gaussian smoothing standard deviation", unit="mm",
                             ge=0.0)
    lowpass_harmonics: float = param(2.5, "preprocessing: periodic low-pass cutoff", unit="rotation "
                                     "frequencies", ge=0.0)
    pair_distance: float = param(0.3, "pairing distance (ground truth) and spurious-singularity "
                                 "distance", unit="lambda_s", gt=0.0)
    score_radius: float = param(DEFAULT_RADIUS, "circle-score radius", unit="lambda_s", gt=0.0)

    def check(self) -> None:
        h_mm = 3.0 / self.cells * self.lambda_mm
        for r in _csv_floats(self.resolutions_mm) + [self.fpr_resolution_mm]:
            k = r / h_mm
            if abs(k - round(k)) > 1e-6 or round(k) < 1:
                raise ConfigError(f"resolutions_mm must be whole multiples of the movie's cell "
                                  f"3 lambda_s / cells = {h_mm:.4g} mm, got {r:g}")
            if self.cells // round(k) < 8:
                raise ConfigError(f"resolutions_mm {r:g} leaves fewer than 8 samples per side")
        for f in _csv_floats(self.frames_per_rotation):
            if f < 4 or self.frames % int(f) or f != int(f):
                raise ConfigError(f"frames_per_rotation must be integers >= 4 dividing frames = "
                                  f"{self.frames}, got {f:g}")
        try:
            _csv_floats(self.fpr_snr_db)
        except ValueError:
            raise ConfigError(f"fpr_snr_db must be a comma list of dB or inf, got {self.fpr_snr_db!r}") from None


# ------------------------------------------------------------------------------------- the movies
def noise_free_movie(name: str, cells: int, frames: int, L: float = 3.0):
    """Ta and the analysed strain (tr eps for iso, eps_ff otherwise) of a 2D scene: (xs, Ta, strain)."""
    pattern, fib = SCENES[name]
    fibers = Fibers.parse(fib)
    xs = patterns.cell_centres(cells, L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    solver = PlaneStressSolver(cells, L, 0.4, fibers, "free", "auto", 1e-8)
    Ta = np.empty((frames, cells, cells), dtype=np.float32)
    S = np.empty_like(Ta)
    for f in range(frames):
        Ta[f] = patterns.Ta(X, Y, f / frames, pattern, fibers, L=L, amplitude=0.15, sigma=0.15)
        S[f] = solver.fiber_strain(solver.solve(Ta[f]))
    return xs, Ta, S


def measure(S, Ta, xs, factor: int, step: int, snr: float | None, rng, smooth: float = 0.0,
            lowpass: float = 0.0, radius: float = DEFAULT_RADIUS, distance: float = 0.3):
    """Degrade (resolution ``factor``, every ``step``-th frame, noise at ``snr`` dB), optionally
    preprocess (smoothing sigma ``smooth`` in lambda_s, low-pass at ``lowpass`` rotation frequencies)
    and analyse. Returns (analysis, coords, times, step)."""
    coords = (xs, xs)
    s, c, _ = degrade_resolution(S, coords, factor)
    e, _, _ = degrade_resolution(Ta, coords, factor)
    times = np.arange(S.shape[0]) / S.shape[0]
    s, t = decimate_frames(s, times, step)
    e, _ = decimate_frames(e, times, step)
    if snr is not None:
        s = white_noise(s, snr, rng)
    if smooth:
        s = spatial_filter(s, c, smooth)
    if lowpass:
        s = temporal_filter(s, t, lowpass, mode="periodic")
    a = analyse(s.astype(np.float32), c, t, elec_signal=e.astype(np.float32), abs_floor=1.5e-7,
                elec_abs_floor=1.5e-7, radius=radius, distance=distance, tips=False)
    return a, c, t


def metrics(a, truth_mech, step: int, distance: float) -> dict:
    """Counts, spurious singularities, core found, and both classifiers' scores of one analysis."""
    m = a.mech["singularities"]
    e = a.elec["singularities"]
    nt = a.mech["phase"].shape[0]
    mm = m.copy()
    mm["frame"] = m["frame"] * step          # frames of the full-rate truth
    # one to one: a noise singularity next to a true one is spurious too (each true one matches once)
    spurious = ~pair(mm, truth_mech, distance, one_to_one=True)
    row = {
        "frames": nt,
        "mech_per_frame": float(m.size / nt),
        "spurious_per_frame": float(spurious.sum() / nt),
        "elec_per_frame": float(e.size / nt),
        "paired_total": int(m["paired"].sum()),
        "unpaired_total": int((~m["paired"]).sum()),
        "core_found": float(pair(e, m, distance).mean()) if e.size else float("nan"),
    }
    for key, pred in (("seed", "pred_seed"), ("r", "pred_r")):
        p = m[pred]
        t = m["paired"]
        tp, fp, fn, tn = (int((p & t).sum()), int((p & ~t).sum()), int((~p & t).sum()),
                          int((~p & ~t).sum()))
        row[f"{key}_precision"] = tp / (tp + fp) if tp + fp else float("nan")
        row[f"{key}_recall"] = tp / (tp + fn) if tp + fn else float("nan")
        row[f"{key}_fp_per_frame"] = fp / nt
        row[f"{key}_fp_rate"] = fp / (fp + tn) if fp + tn else float("nan")
        row[f"{key}_core_classified"] = (float(pair(e, m[p], distance).mean()) if e.size
                                         else float("nan"))
    return row


# ------------------------------------------------------------------------------------- the sweep
def _mean(rows, key):
    v = np.array([r[key] for r in rows], dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _aggregate(rows: list[dict]) -> list[dict]:
    """Mean over seeds of every metric, per condition."""
    keys = ("scene", "sweep", "resolution_mm", "frames_per_rotation", "snr_db", "preprocess")
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for g, rs in groups.items():
        d = dict(zip(keys, g))
        d["seeds"] = len(rs)
        for k in rs[0]:
            if k not in keys and k != "seed" and isinstance(rs[0][k], (int, float)):
                d[k] = _mean(rs, k)
        out.append(d)
    return out


def _snr_key(v):
    return math.inf if v is None else v


#: A condition is *usable* when the core is found and classified in >= FOUND of frames with at most
#: this many false positives (unpaired singularities classified paired) per frame.
USABLE_FP = 0.1


def thresholds(agg: list[dict], scenes, resolutions, fpr_full: int) -> list[dict]:
    """Per spiral scene, resolution and preprocessing, for each classifier: the lowest SNR (going down
    from the noise-free end, stopping at the first failure) at which the core is found and classified
    in >= FOUND of frames (``found``), and at which that holds with <= USABLE_FP false positives per
    frame (``usable``), with the false positives per frame and the precision there."""
    out = []
    for sc in scenes:
        if SCENES[sc][0] != "spiral":
            continue
        for res in resolutions:
            for pre in (False, True):
                rows = sorted([r for r in agg if r["scene"] == sc and r["sweep"] == "noise"
                               and r["resolution_mm"] == res and r["preprocess"] == pre
                               and r["frames_per_rotation"] == fpr_full],
                              key=lambda r: -_snr_key(r["snr_db"]))
                d = {"scene": sc, "resolution_mm": res, "preprocess": pre}
                for key in ("r", "seed"):
                    for crit, ok in (("found", lambda r: r[f"{key}_core_classified"] >= FOUND),
                                     ("usable", lambda r: r[f"{key}_core_classified"] >= FOUND
                                      and r[f"{key}_fp_per_frame"] <= USABLE_FP)):
                        last = None
                        nxt = None
                        for r in rows:
                            if not ok(r):
                                nxt = r
                                break
                            last = r
                        d[f"{key}_{crit}_fp_next"] = None if nxt is None else nxt[f"{key}_fp_per_frame"]
                        d[f"{key}_{crit}_min_snr_db"] = None if last is None else _snr_key(last["snr_db"])
                        d[f"{key}_{crit}_fp_per_frame"] = None if last is None else last[f"{key}_fp_per_frame"]
                        d[f"{key}_{crit}_precision"] = None if last is None else last[f"{key}_precision"]
                out.append(d)
    return out


def run(ctx) -> None:
    p = ctx.params
    scenes = [s.strip() for s in p.scenes.split(",") if s.strip()]
    h_mm = 3.0 / p.cells * p.lambda_mm
    resolutions = _csv_floats(p.resolutions_mm)
    snrs = [None] + _csv_floats(p.snr_db)
    fprs = [int(f) for f in _csv_floats(p.frames_per_rotation)]
    fpr_snrs = [None if math.isinf(v) else v for v in _csv_floats(p.fpr_snr_db)]
    smooth = p.smooth_mm / p.lambda_mm           # lambda_s
    lowpass = p.lowpass_harmonics                 # rotation frequencies = 1 / T, times in T
    conds = []
    for sc in scenes:
        for res in resolutions:
            for snr in snrs:
                for pre in (False, True):
                    for seed in range(1 if snr is None else p.seeds):
                        conds.append((sc, "noise", res, p.frames, snr, pre, seed))
        for fpr in fprs:
            for snr in fpr_snrs:
                for pre in (False, True):
                    for seed in range(1 if snr is None else p.seeds):
                        conds.append((sc, "frame_rate", p.fpr_resolution_mm, fpr, snr, pre, seed))
    prog = ctx.progress(total=float(len(conds)), unit="analyses")
    rows = []
    done = 0
    shown = {}
    for sc in scenes:
        xs, Ta, S = noise_free_movie(sc, p.cells, p.frames)
        truth = analyse(S, (xs, xs), np.arange(p.frames) / p.frames, elec_signal=Ta, abs_floor=1.5e-7,
                        elec_abs_floor=1.5e-7, radius=p.score_radius, distance=p.pair_distance,
                        tips=False).mech["singularities"]
        for (name, sweep, res, fpr, snr, pre, seed) in [c for c in conds if c[0] == sc]:
            factor = int(round(res / h_mm))
            step = p.frames // fpr
            rng = np.random.default_rng([seed, int(1000 * res), fpr, 0 if snr is None else int(snr * 10) + 10000])
            a, c, t = measure(S, Ta, xs, factor, step, snr, rng, smooth if pre else 0.0,
                              lowpass if pre else 0.0, p.score_radius, p.pair_distance)
            row = {"scene": sc, "sweep": sweep, "resolution_mm": res, "frames_per_rotation": fpr,
                   "snr_db": snr, "preprocess": pre, "seed": seed}
            row.update(metrics(a, truth, step, p.pair_distance))
            rows.append(row)
            key = (sc, res, snr, pre)
            if sweep == "noise" and seed == 0 and sc == scenes[0] and res == resolutions[0] \
                    and snr in (None, 10.0) and key not in shown:
                shown[key] = True
                _show(ctx, a, c, t, f"mech_{sc}_{res:g}mm_{'clean' if snr is None else f'{snr:g}dB'}"
                      f"{'_pre' if pre else ''}")
            done += 1
            prog.update(float(done))
        log.info("%s: %d conditions analysed", sc, sum(1 for r in rows if r["scene"] == sc))
    prog.close()
    agg = _aggregate(rows)
    thr = thresholds(agg, scenes, resolutions, p.frames)
    _write_record(ctx, rows)
    ctx.summary.update({
        "assumptions": {"lambda_s_mm": p.lambda_mm, "domain_mm": 3.0 * p.lambda_mm,
                        "cell_mm": h_mm, "snr_definition": "10 log10(mean (s - <s>_t)^2 / sigma_n^2)",
                        "resolution_model": "Gaussian PSF FWHM = r, then block mean over voxels of side r",
                        "preprocess": {"smooth_sigma_mm": p.smooth_mm,
                                       "lowpass_cutoff_rotation_frequencies": p.lowpass_harmonics,
                                       "lowpass_mode": "periodic"}},
        "found_criterion": f"core found and classified paired in >= {FOUND:.0%} of frames",
        "usable_criterion": f"found, with <= {USABLE_FP:g} false positives per frame",
        "thresholds": thr,
        "conditions": agg,
    })
    ctx.save_figure(_figure(agg, p, scenes, resolutions, fprs, fpr_snrs))
    # the tables last: NAME.md is written beside the output set (the runner publishes .h5, .rrd, .json,
    # .png as a set; the same tables are in NAME.json)
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    md = markdown(agg, thr, p, scenes, resolutions, fprs, fpr_snrs)
    (ctx.out_dir / f"{ctx.scene.name}.md").write_text(md)


def _show(ctx, a, c, t, kind):
    """A representative analysis for the rerun recording (positions in pixel units of its grid)."""
    xs = c[0]
    h = xs[1] - xs[0]
    m = a.mech["singularities"].copy()
    m["x"] = (m["x"] - xs[0]) / h
    m["y"] = (m["y"] - xs[0]) / h
    ctx.analysis(kind, t, phase=a.mech["phase"], amplitude=a.mech["amplitude"], singularities=m,
                 first_frame=0)


def _write_record(ctx, rows):
    cols = [("scene", "S16"), ("sweep", "S12"), ("resolution_mm", "f8"), ("frames_per_rotation", "i4"),
            ("snr_db", "f8"), ("preprocess", "?"), ("seed", "i4")]
    num = [k for k in rows[0] if k not in dict(cols)]
    dt = np.dtype(cols + [(k, "f8") for k in num])
    tab = np.zeros(len(rows), dtype=dt)
    for i, r in enumerate(rows):
        for k, _ in cols:
            v = r[k]
            tab[k][i] = (np.inf if v is None else v) if k == "snr_db" else v
        for k in num:
            tab[k][i] = r[k]
    units = {k: "1" for k in dt.names}
    units.update({"resolution_mm": "mm", "snr_db": "dB", "frames_per_rotation": "1/rotation",
                  "scene": "-", "sweep": "-"})
    ctx.record.write_table("analysis/noise/rows", tab, units=units,
                           description="one row per condition and noise seed (snr_db inf: no noise); "
                                       "metrics as in the scene's docstring")


def _f(v, fmt="{:.2f}"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return fmt.format(v)


def _usable(r, key) -> str:
    v = r[f"{key}_usable_min_snr_db"]
    if v is None:
        return "-"
    if math.isinf(v):
        return "inf"
    # nothing failed below it: the sweep ended, the limit lies lower
    return f"{'<= ' if r[f'{key}_usable_fp_next'] is None else ''}{v:g} dB"


def _snr_text(v):
    return "clean" if v is None else f"{v:g} dB"


def markdown(agg, thr, p, scenes, resolutions, fprs, fpr_snrs) -> str:
    """The tables of NAME.md (and the README summary)."""
    L = []
    L.append(f"Assumed scale: lambda_s = {p.lambda_mm:g} mm (domain {3 * p.lambda_mm:g} mm, noise-free "
             f"movie {p.cells} cells = {3 * p.lambda_mm / p.cells:.3g} mm, {p.frames} frames per rotation); "
             f"noise seeds per condition: {p.seeds}; preprocessing: Gaussian sigma {p.smooth_mm:g} mm and "
             f"periodic low-pass at {p.lowpass_harmonics:g} x the rotation frequency.")
    L.append("")
    L.append(f"Lowest SNR (going down from the noise-free movie, {p.frames} frames per rotation) at which "
             f"the analysis is *usable*: the paired (electrical) core found and classified paired in "
             f">= {FOUND:.0%} of frames with <= {USABLE_FP:g} false positives (unpaired singularities "
             f"classified paired) per frame; the false positives per frame and the precision there, and the "
             f"false positives per frame at the next SNR down (where it fails). inf: only without noise; "
             f"-: not even without noise. (The core alone is 'found' down to the lowest SNR everywhere: "
             f"noise puts high-scoring singularities next to it, so what fails is the false-positive rate.)")
    L.append("")
    for key, lab in (("r", "circle score > 0.14 (radius 0.15 lambda_s)"),
                     ("seed", "seed's 4-corner score > 0.15")):
        L.append(f"{lab}:")
        L.append("")
        L.append("| scene | resolution | preprocessing | usable down to | FP/frame | precision | "
                 "FP/frame one step lower |")
        L.append("|---|---|---|---|---|---|---|")
        for r in thr:
            L.append(f"| {r['scene']} | {r['resolution_mm']:g} mm | {'yes' if r['preprocess'] else 'no'} | "
                     f"{_usable(r, key)} | {_f(r[f'{key}_usable_fp_per_frame'])} | "
                     f"{_f(r[f'{key}_usable_precision'])} | {_f(r[f'{key}_usable_fp_next'])} |")
        L.append("")
    L.append("Per condition (mean over seeds): singularities per frame, spurious per frame, core found, "
             "core found and classified (circle), circle precision / recall, circle FP per frame, "
             "4-corner precision / recall.")
    L.append("")
    L.append("| scene | sweep | res. | fpr | SNR | pre | sing./frame | spurious/frame | core found | core classified "
             "| circle P / R | circle FP/frame | 4-corner P / R |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted(agg, key=lambda r: (scenes.index(r["scene"]), r["sweep"], r["resolution_mm"],
                                        -r["frames_per_rotation"], -_snr_key(r["snr_db"]), r["preprocess"])):
        L.append(f"| {r['scene']} | {r['sweep']} | {r['resolution_mm']:g} mm | {r['frames_per_rotation']} | "
                 f"{_snr_text(r['snr_db'])} | {'yes' if r['preprocess'] else 'no'} | "
                 f"{_f(r['mech_per_frame'], '{:.1f}')} | {_f(r['spurious_per_frame'], '{:.1f}')} | "
                 f"{_f(r['core_found'])} | {_f(r['r_core_classified'])} | "
                 f"{_f(r['r_precision'])} / {_f(r['r_recall'])} | {_f(r['r_fp_per_frame'])} | "
                 f"{_f(r['seed_precision'])} / {_f(r['seed_recall'])} |")
    return "\n".join(L) + "\n"


def _figure(agg, p, scenes, resolutions, fprs, fpr_snrs):
    """Curves: per spiral scene, against SNR (one line per resolution, dashed raw, solid preprocessed)
    the precision of both classifiers, the circle score's false positives and the spurious
    singularities per frame, and against the frame rate the circle score's precision and the spurious
    count; for each pattern without a rotor (targets, plane wave) the false positives of both
    classifiers and the count."""
    import matplotlib.pyplot as plt

    spirals = [s for s in scenes if SCENES[s][0] == "spiral"]
    others = [s for s in scenes if SCENES[s][0] != "spiral"]
    ncol = max(1, len(spirals) + len(others))
    fig, axes = plt.subplots(6, ncol, figsize=(5.2 * ncol, 23), squeeze=False, constrained_layout=True)
    snr_pos = lambda v: 50.0 if v is None else v  # noqa: E731  noise-free plotted at 50 dB
    floor = 1e-2
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(resolutions)))

    def sweep(ax, sc, key, log=False, title=""):
        for res, col in zip(resolutions, colors):
            for pre, ls in ((False, "--"), (True, "-")):
                rows = sorted([r for r in agg if r["scene"] == sc and r["sweep"] == "noise"
                               and r["resolution_mm"] == res and r["preprocess"] == pre],
                              key=lambda r: snr_pos(r["snr_db"]))
                x = [snr_pos(r["snr_db"]) for r in rows]
                y = [r[key] for r in rows]
                if log:
                    y = [max(v, floor) for v in y]
                ax.plot(x, y, ls, color=col, marker="o", ms=3,
                        label=f"{res:g} mm{' + preprocessing' if pre else ''}")
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("SNR (dB); 50: noise-free")
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
        ax.set_title(f"{sc}: {title}" + (f" ({floor:g}: none)" if log else ""), fontsize=10)

    for j, sc in enumerate(spirals):
        sweep(axes[0, j], sc, "r_precision", title="circle-score precision")
        sweep(axes[1, j], sc, "seed_precision", title="4-corner-score precision")
        sweep(axes[2, j], sc, "r_fp_per_frame", log=True, title="circle-score false positives / frame")
        sweep(axes[3, j], sc, "spurious_per_frame", log=True, title="spurious singularities / frame")
        axes[0, j].legend(fontsize=7)
        for row, key, log, lab in ((4, "r_precision", False, "circle-score precision"),
                                   (5, "spurious_per_frame", True, "spurious singularities / frame")):
            ax = axes[row, j]
            for k, snr in enumerate(fpr_snrs):
                for pre, ls in ((False, "--"), (True, "-")):
                    rows = sorted([r for r in agg if r["scene"] == sc and r["sweep"] == "frame_rate"
                                   and r["snr_db"] == snr and r["preprocess"] == pre],
                                  key=lambda r: r["frames_per_rotation"])
                    y = [max(r[key], floor) if log else r[key] for r in rows]
                    ax.plot([r["frames_per_rotation"] for r in rows], y, ls, color=f"C{k}", marker="o",
                            ms=4, label=f"{_snr_text(snr)}{' + preprocessing' if pre else ''}")
            ax.set_xscale("log", base=2)
            if log:
                ax.set_yscale("log")
            ax.set_xlabel("frames per rotation")
            ax.grid(alpha=0.3)
            ax.set_title(f"{sc}, {p.fpr_resolution_mm:g} mm: {lab} vs frame rate"
                         + (f" ({floor:g}: none)" if log else ""), fontsize=10)
            ax.legend(fontsize=7)
    for j, sc in enumerate(others, start=len(spirals)):
        sweep(axes[0, j], sc, "r_fp_per_frame", log=True, title="circle-score false positives / frame")
        sweep(axes[1, j], sc, "seed_fp_per_frame", log=True, title="4-corner false positives / frame")
        sweep(axes[2, j], sc, "mech_per_frame", log=True, title="singularities / frame")
        axes[0, j].legend(fontsize=7)
        for row in (3, 4, 5):
            axes[row, j].axis("off")
    fig.suptitle(f"noise_robustness: lambda_s = {p.lambda_mm:g} mm; dashed: raw, solid: smoothing sigma "
                 f"{p.smooth_mm:g} mm + periodic low-pass at {p.lowpass_harmonics:g} f_rot")
    return fig


def needs(p) -> Needs:
    """Memory and disk, estimated before the run: the solver of one noise-free movie (LU: the fit of
    :func:`~emtaichi.plane2d.eigenstrain.lu_memory_estimate_mb`; AMG 1.1 kB per unknown), Ta and the strain
    (float32) and the analysis of a degraded copy of both (about 64 B per sample: the float64 copies,
    the complex analytic signal, phase and amplitude of two signals); the record holds only the table."""
    n, F = p.cells, p.frames
    solver = lu_memory_estimate_mb(n) * 1e6 if choose_solver(n, F) == "lu" else 1.1e3 * 2.0 * (n + 1) ** 2
    samples = float(F) * n * n
    return Needs(memory=solver + 8.0 * samples + 2 * 64.0 * samples + 200e6, disk=5e6,
                 what=f"cells={n}, frames={F}")


scene = Scene("noise_robustness", Params, run, needs=needs,
              quick={"scenes": "aniso_spiral,aniso_target", "cells": 48, "frames": 16,
                     "resolutions_mm": "0.5,1.0", "snr_db": "20,0", "frames_per_rotation": "16,8",
                     "fpr_resolution_mm": 0.5, "fpr_snr_db": "inf,10", "seeds": 1},
              doc="precision/recall of both singularity classifiers and spurious singularities vs "
                  "noise (SNR), ultrasound resolution and frame rate, with and without preprocessing")

if __name__ == "__main__":
    scene.main()
