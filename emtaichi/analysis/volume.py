"""3D analysis of a coupled record: Hilbert phase in chunks, filaments per frame, their pairing, and the
top and bottom surfaces as 2D records (numpy only).

Memory: a 3D analysis window of the slab (900 k nodes) times its frames does not fit comfortably next to
its phase and amplitude, so nothing here needs the whole 4D history at once. :func:`hilbert_chunked`
reads the signal from any array-like indexed ``[t, x, y, z]`` (a numpy array or an h5py dataset) a
slab of z-layers at a time (the transform runs along time, per point) and writes phase and amplitude
into array-likes of the same shape (numpy arrays or h5py datasets); :func:`filaments_per_frame` then
reads one frame at a time.

Pairing of filaments: a mechanical filament is paired when the median distance of its points to the
nearest electrical filament point of the same frame is at most ``distance`` (:func:`pair_filaments`).
"""

import logging
from typing import Any, Sequence

import numpy as np

from emtaichi.analysis.filaments import filaments_table, find_filaments, median_distances
from emtaichi.analysis.pipeline import count_histogram
from emtaichi.analysis.phase import analytic_signal
from emtaichi.analysis.singularities import (
    DEFAULT_FLOOR, DEFAULT_THRESHOLD_R, SEED_THRESHOLD, classify, counts_per_frame, find_singularities,
    precision_recall)

log = logging.getLogger(__name__)

__all__ = ["hilbert_chunked", "filaments_per_frame", "filament_stats", "analyse_surface",
           "ENDS", "filament_table_with_pairing", "median_distances"]

ENDS = ("closed", "boundary", "masked", "mixed")


def hilbert_chunked(signal, phase_out=None, amp_out=None, chunk_bytes: float = 256e6):
    """Phase and amplitude of ``signal[t, x, y, z]`` along time, a few z-layers at a time.

    Parameters
    ----------
    signal : array-like [t, x, y, z]
        Any object with ``shape`` and numpy slicing (ndarray, h5py dataset).
    phase_out, amp_out : array-like of the same shape, optional
        Where to write (e.g. h5py datasets of the record); default new float32 arrays.
    chunk_bytes : float
        Size of the complex working block (bytes): sets how many z-layers are read at once.

    Returns
    -------
    phase_out, amp_out
    """
    nt, nx, ny, nz = signal.shape
    if phase_out is None:
        phase_out = np.empty(signal.shape, np.float32)
    if amp_out is None:
        amp_out = np.empty(signal.shape, np.float32)
    per_layer = nt * nx * ny * 16          # complex128 working copy of one z-layer
    step = max(1, int(chunk_bytes // max(per_layer, 1)))
    for z0 in range(0, nz, step):
        z1 = min(nz, z0 + step)
        block = np.asarray(signal[:, :, :, z0:z1], dtype=np.float64)
        z = analytic_signal(block)
        phase_out[:, :, :, z0:z1] = np.angle(z).astype(np.float32)
        amp_out[:, :, :, z0:z1] = np.abs(z).astype(np.float32)
    return phase_out, amp_out


def filaments_per_frame(phase, amplitude, coords, floor=DEFAULT_FLOOR, frames: Sequence[int] | None = None):
    """Filaments of every frame, reading one frame of ``phase`` / ``amplitude`` at a time.

    Returns a list of :class:`~emtaichi.analysis.filaments.Filament` with ``frame`` the index into
    ``phase`` (not into ``frames``).
    """
    out = []
    idx = range(phase.shape[0]) if frames is None else frames
    for t in idx:
        ph = np.asarray(phase[t:t + 1], dtype=np.float64)
        am = np.asarray(amplitude[t:t + 1], dtype=np.float64)
        for f in find_filaments(ph, am, coords=coords, floor=floor):
            f.frame = int(t)
            out.append(f)
    return out


def _end_kind(f) -> str:
    if f.closed:
        return "closed"
    a, b = f.ends
    return a if a == b else "mixed"


def filament_stats(elec, mech, paired, n_frames: int) -> dict[str, Any]:
    """Per-frame counts of electrical, paired and unpaired mechanical filaments, lengths and ends."""
    ec = np.bincount([f.frame for f in elec], minlength=n_frames)[:n_frames]
    pm = np.bincount([f.frame for f, p in zip(mech, paired) if p], minlength=n_frames)[:n_frames]
    um = np.bincount([f.frame for f, p in zip(mech, paired) if not p], minlength=n_frames)[:n_frames]

    def ends(fils, sel=None):
        out = {k: 0 for k in ENDS}
        for i, f in enumerate(fils):
            if sel is None or sel[i]:
                out[_end_kind(f)] += 1
        return out

    def lengths(fils, sel=None):
        L = [f.length for i, f in enumerate(fils) if sel is None or sel[i]]
        return [float(min(L)), float(np.median(L)), float(max(L))] if L else None

    unp = [not p for p in paired]
    return {
        "elec_per_frame": ec.tolist(),
        "mech_paired_per_frame": pm.tolist(),
        "mech_unpaired_per_frame": um.tolist(),
        "elec_count_hist": count_histogram(ec),
        "mech_paired_hist": count_histogram(pm),
        "mech_unpaired_hist": count_histogram(um),
        "elec_length_min_median_max_m": lengths(elec),
        "mech_paired_length_min_median_max_m": lengths(mech, list(paired)),
        "mech_unpaired_length_min_median_max_m": lengths(mech, unp),
        "elec_ends": ends(elec),
        "mech_paired_ends": ends(mech, list(paired)),
        "mech_unpaired_ends": ends(mech, unp),
        "frames_with_unpaired_fraction": float(np.mean(um > 0)) if n_frames else 0.0,
    }


def filament_table_with_pairing(fils, paired=None, dist=None) -> np.ndarray:
    """:func:`filaments_table` plus per-point ``length`` and ``ends`` code of its filament and (mech)
    ``paired`` and ``median_distance``."""
    base = filaments_table(fils)
    extra = [("length", np.float64), ("ends", "S8")]
    if paired is not None:
        extra += [("paired", np.bool_), ("median_distance", np.float64)]
    out = np.zeros(base.size, dtype=np.dtype(base.dtype.descr + extra))
    for name in base.dtype.names:
        out[name] = base[name]
    r = 0
    for i, f in enumerate(fils):
        n = f.points.shape[0]
        out["length"][r:r + n] = f.length
        out["ends"][r:r + n] = _end_kind(f).encode()
        if paired is not None:
            out["paired"][r:r + n] = bool(paired[i])
            out["median_distance"][r:r + n] = dist[i]
        r += n
    return out


def analyse_surface(mech_signal, mech_coords, elec_signal, elec_coords, radius: float, distance: float,
                    floor=DEFAULT_FLOOR, threshold_seed=SEED_THRESHOLD, threshold_r=DEFAULT_THRESHOLD_R,
                    lead: int = 0):
    """A surface (``[t, x, y]``) of a 3D record as a 2D record: singularities of both signals, each on
    its own grid, both classifier scores of the mechanical ones (amplitude normalised per surface frame;
    circle score of radius ``radius``, coordinate units) and their pairing with the electrical ones
    within ``distance``, with precision and recall.

    The first ``lead`` frames enter the Hilbert transform but not the results (the transform's
    start-of-window artefact falls there); frame numbers count from the first frame kept.

    Returns
    -------
    dict with ``mech`` (classified table), ``elec`` (table), ``mech_phase``, ``mech_amplitude``,
    ``summary`` (JSON-able).
    """
    ms = np.asarray(mech_signal, dtype=np.float64)
    es = np.asarray(elec_signal, dtype=np.float64)
    zm = analytic_signal(ms)[lead:]
    ze = analytic_signal(es)[lead:]
    nt = zm.shape[0]
    mph, mamp = np.angle(zm), np.abs(zm)
    eph, eamp = np.angle(ze), np.abs(ze)
    msing = find_singularities(mph, mamp, coords=mech_coords, floor=floor)
    esing = find_singularities(eph, eamp, coords=elec_coords, floor=floor)
    cls = classify(msing, mamp, mech_coords, radius=radius, elec=esing, distance=distance,
                   threshold_seed=threshold_seed, threshold_r=threshold_r)
    paired = cls["paired"]
    s = {
        "elec_per_frame": counts_per_frame(esing, nt).tolist(),
        "mech_per_frame": counts_per_frame(cls, nt).tolist(),
        "mech_paired_per_frame": counts_per_frame(cls[paired], nt).tolist(),
        "mech_unpaired_per_frame": counts_per_frame(cls[~paired], nt).tolist(),
        "pairing_distance_m": distance,
        "classifier_seed": dict(threshold=threshold_seed, **precision_recall(cls["pred_seed"], paired)),
        "classifier_r": dict(threshold=threshold_r, radius_m=radius,
                             **precision_recall(cls["pred_r"], paired)),
    }
    return {"mech": cls, "elec": esing, "mech_phase": mph.astype(np.float32),
            "mech_amplitude": mamp.astype(np.float32), "summary": s}
