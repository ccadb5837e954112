"""The whole phase and singularity analysis of one record in one call (numpy only, no taichi).

``analyse(signal, coords, times, elec_signal=...)`` runs, for the mechanical signal (and, when given,
the electrical one: the voltage, or Ta for the analytic 2D patterns):

1. Hilbert phase and amplitude (:func:`emtaichi.analysis.phase.hilbert_phase`, optional window/hop);
2. line-integral singularities with the amplitude noise floor (:func:`find_singularities`), and the
   number of masked winding plaquettes per frame;
3. contour-intersection tips of the mechanical signal (:func:`find_tips`), at the seed's level ``s_c``
   (mean of the frame's min and max: ``tips``) and at each point's temporal mean (``tips_mean``);
4. classification of the mechanical singularities (seed score and circle score), ground-truth pairing
   against the electrical singularities within ``distance``, precision and recall of both classifiers.

It returns an :class:`Analysis` whose ``summary`` is JSON-able (counts per frame, classes,
precision/recall, score ranges) and ``timings`` (seconds per part). :func:`write_analysis` stores it in a
record writer (anything with ``write_dataset`` and ``write_table``, e.g.
:class:`emtaichi.record.hdf5.RecordWriter`) under ``analysis/mech/...`` and ``analysis/elec/...``
(docs/model.md, section 8).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from emtaichi.analysis.phase import hilbert_phase
from emtaichi.analysis.singularities import (
    DEFAULT_FLOOR, DEFAULT_RADIUS, DEFAULT_THRESHOLD_R, SEED_THRESHOLD, classify, counts_per_frame,
    find_singularities, find_tips, pair, precision_recall)

log = logging.getLogger(__name__)

__all__ = ["Analysis", "analyse", "write_analysis", "tip_agreement"]


@dataclass
class Analysis:
    """Result of :func:`analyse`. ``mech`` / ``elec``: dicts with ``phase``, ``amplitude``,
    ``singularities`` (mech: classified table), ``masked`` (per frame), mech also ``tips``."""

    mech: dict
    elec: dict | None
    summary: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def tip_agreement(sing, tips, cell: float) -> float:
    """Fraction of singularities with a tip of the same charge within ``cell`` in the same frame."""
    if sing.size == 0:
        return float("nan")
    hit = 0
    for f in np.unique(sing["frame"]):
        s = sing[sing["frame"] == f]
        t = tips[tips["frame"] == f]
        if t.size == 0:
            continue
        d = np.hypot(s["x"][:, None] - t["x"][None], s["y"][:, None] - t["y"][None])
        d = np.where(s["charge"][:, None] == t["charge"][None], d, np.inf)
        hit += int((d.min(axis=1) <= cell).sum())
    return hit / sing.size


def count_histogram(counts) -> dict[str, int]:
    vals, n = np.unique(counts, return_counts=True)
    return {str(int(v)): int(k) for v, k in zip(vals, n)}


def _range(a):
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return [float(a.min()), float(a.max())] if a.size else None


def analyse(signal, coords, times=None, elec_signal=None, window=None, hop=None,
            floor=DEFAULT_FLOOR, abs_floor=0.0, elec_abs_floor=0.0, radius=DEFAULT_RADIUS,
            distance=None, threshold_seed=SEED_THRESHOLD, threshold_r=DEFAULT_THRESHOLD_R,
            tips=True) -> Analysis:
    """Analyse a mechanical signal (and optionally an electrical one).

    Parameters
    ----------
    signal : ndarray [t, x, y] (or [t, x, y, z]); the mechanical signal (strain)
    coords : (x, y[, z]) coordinate arrays
    times : (T,) sample times (for ds/dt of the tips), default frame index
    elec_signal : ndarray like ``signal`` or None; electrical signal (U, or Ta for analytic patterns)
    window, hop : Hilbert analysis window and hop (frames), None: whole record
    floor : relative amplitude noise floor (both signals)
    abs_floor, elec_abs_floor : absolute amplitude floors (signal units)
    radius : circle-score radius (coordinate units)
    distance : pairing distance (coordinate units); default ``2 * radius``
    threshold_seed, threshold_r : classifier thresholds
    tips : also compute contour-intersection tips (2D and 3D per slice)
    """
    timings: dict[str, float] = {}
    distance = 2.0 * radius if distance is None else distance
    sig = np.asarray(signal)
    nt = sig.shape[0]

    def tick(name, t0):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    t0 = time.perf_counter()
    ph, amp = hilbert_phase(sig, window, hop)
    tick("phase_s", t0)
    t0 = time.perf_counter()
    raw, masked = find_singularities(ph, amp, coords=coords, floor=floor, abs_floor=abs_floor,
                                     return_masked=True)
    tick("singularities_s", t0)
    mech = {"phase": ph, "amplitude": amp, "masked": masked}
    elec = None
    esing = None
    if elec_signal is not None:
        t0 = time.perf_counter()
        eph, eamp = hilbert_phase(np.asarray(elec_signal), window, hop)
        tick("phase_s", t0)
        t0 = time.perf_counter()
        esing, emask = find_singularities(eph, eamp, coords=coords, floor=floor,
                                          abs_floor=elec_abs_floor, return_masked=True)
        tick("singularities_s", t0)
        elec = {"phase": eph, "amplitude": eamp, "singularities": esing, "masked": emask}
    if tips:
        t0 = time.perf_counter()
        mech["tips"] = find_tips(sig, coords=coords, times=times, amplitude=amp, floor=floor,
                                 abs_floor=abs_floor, level="frame")
        mech["tips_mean"] = find_tips(sig, coords=coords, times=times, amplitude=amp, floor=floor,
                                      abs_floor=abs_floor, level="mean")
        tick("tips_s", t0)
    t0 = time.perf_counter()
    cls = classify(raw, amp, coords, radius=radius, elec=esing, distance=distance,
                   threshold_seed=threshold_seed, threshold_r=threshold_r)
    tick("classification_s", t0)
    mech["singularities"] = cls

    counts = counts_per_frame(cls, nt)
    s: dict[str, Any] = {
        "noise_floor_relative": floor,
        "noise_floor_absolute": abs_floor,
        "mech_count_per_frame": counts.tolist(),
        "mech_count_mean": float(counts.mean()) if nt else float("nan"),
        "mech_count_hist": count_histogram(counts),
        "mech_charge_sum_per_frame_range": _range([cls["charge"][cls["frame"] == f].sum() for f in range(nt)]),
        "mech_masked_per_frame_max": int(np.max(masked)) if nt else 0,
        "classifier_seed": {"threshold": threshold_seed},
        "classifier_r": {"radius": radius, "threshold": threshold_r},
    }
    if tips:
        xs = np.asarray(coords[0], dtype=float)
        cell = float(np.mean(np.diff(xs)))
        for key, tab in (("tips", mech["tips"]), ("tips_mean", mech["tips_mean"])):
            tc = counts_per_frame(tab, nt)
            s[f"{key}_count_mean"] = float(tc.mean())
            s[f"{key}_count_hist"] = count_histogram(tc)
            for k in (1, 3):
                s[f"{key}_agree_within_{k}_cells"] = tip_agreement(cls, tab, k * cell)
    if esing is not None:
        ec = counts_per_frame(esing, nt)
        paired = cls["paired"]
        s.update({
            "pairing_distance": distance,
            "elec_count_per_frame": ec.tolist(),
            "elec_count_mean": float(ec.mean()),
            "elec_count_hist": count_histogram(ec),
            "elec_masked_per_frame_max": int(np.max(elec["masked"])) if nt else 0,
            "mech_paired_per_frame_mean": float(counts_per_frame(cls[paired], nt).mean()),
            "mech_unpaired_per_frame_mean": float(counts_per_frame(cls[~paired], nt).mean()),
            "mech_paired_total": int(paired.sum()),
            "mech_unpaired_total": int((~paired).sum()),
            "mech_paired_one_to_one_total": int(pair(cls, esing, distance, one_to_one=True).sum()),
        })
        for key, pred, score in (("classifier_seed", "pred_seed", "score"),
                                 ("classifier_r", "pred_r", "score_r")):
            pr = precision_recall(cls[pred], paired)
            s[key].update(pr)
            s[key]["score_paired_range"] = _range(cls[score][paired])
            s[key]["score_unpaired_range"] = _range(cls[score][~paired])
    else:
        for key, pred in (("classifier_seed", "pred_seed"), ("classifier_r", "pred_r")):
            s[key]["predicted_paired_total"] = int(cls[pred].sum())
            s[key]["predicted_unpaired_total"] = int((~cls[pred]).sum())
    return Analysis(mech, elec, s, timings)


def write_analysis(rec, a: Analysis, signal_units: str = "1", elec_units: str = "1",
                   dtype=np.float32) -> None:
    """Write an :class:`Analysis` into a record writer under ``analysis/mech`` and ``analysis/elec``."""
    for kind, d, units in (("mech", a.mech, signal_units), ("elec", a.elec, elec_units)):
        if d is None:
            continue
        rec.write_dataset(f"analysis/{kind}/phase", np.asarray(d["phase"], dtype=dtype), units="rad",
                          description=f"Hilbert phase of the mean-subtracted {kind} signal")
        rec.write_dataset(f"analysis/{kind}/amplitude", np.asarray(d["amplitude"], dtype=dtype),
                          units=units, description=f"Hilbert amplitude of the {kind} signal")
        rec.write_dataset(f"analysis/{kind}/masked", np.asarray(d["masked"], dtype=np.int32),
                          units="1", description="winding plaquettes masked by the noise floor, per frame")
        desc = ("line-integral phase singularities: frame, position in /grid coordinates, charge "
                "(+1: phase increasing counter-clockwise)")
        if kind == "mech":
            desc += ("; paired: an electrical singularity within the pairing distance; score: the seed's "
                     "4-corner normalised amplitude; score_r: mean normalised amplitude on a circle; "
                     "pred_seed / pred_r: classified paired")
        rec.write_table(f"analysis/{kind}/singularities", d["singularities"], description=desc)
        if "tips" in d:
            rec.write_table(f"analysis/{kind}/tips", d["tips"],
                            description="contour-intersection tips: s = s_c (mean of the frame's min "
                                        "and max, the seed's level) meets ds/dt = 0")
        if "tips_mean" in d:
            rec.write_table(f"analysis/{kind}/tips_mean", d["tips_mean"],
                            description="contour-intersection tips with s_c the point's temporal mean "
                                        "(the Hilbert reference)")
