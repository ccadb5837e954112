"""Singularities and filaments followed over time: tracks with an ID, birth and death, and how each is
born and dies (numpy and scipy only).

:func:`track_points` links the phase singularities of consecutive frames (2D, or on a surface of a 3D
record) into tracks. Each frame, every live track predicts where its singularity is (its last position
plus its last step: a rotor's core moves smoothly), and predictions and the frame's singularities of
the same charge are matched by the assignment of least total distance (Hungarian; scipy's
``linear_sum_assignment``); no link is longer than ``max_step``. A track missed for up to ``max_gap``
frames may still be continued. A singularity left unmatched starts a track, a track left unmatched
ends. The assignment, not the nearest neighbour, is what keeps two tracks apart when they pass each
other closer than they move per frame.

Each birth and death is classified:

- ``pair``: a track of the opposite charge is born (dies) within ``pair_distance`` in the same frame
  (a pair created or annihilated: topological charge is conserved);
- ``boundary``: within ``edge`` of the domain's boundary (a singularity entering or leaving through a
  free edge);
- ``movie``: at the first (last) frame: it was there before (after) the movie;
- ``other``: none of these (on a surface of a 3D record: a filament's end reaching or leaving it);
- ``none``: never born and never dying: a track of a periodic movie (``periodic=True``, a movie of
  exactly one period, as the 2D scenes' patterns) that comes back to where it started, a closed loop.

With ``periodic=True`` the last frame is followed by the first: a track that reaches the last frame and
goes on in the first is one track (its unpaired singularities' closed loops, in the seed's elliptical
target, are then whole).

:func:`track_filaments` links 3D filaments the same way, by the symmetric mean distance between their
points.

:func:`track_summary` reports lifetimes (paired and unpaired mechanical tracks apart), path lengths
and net displacements, and the share of its life a track spends near a free boundary.
"""
from __future__ import annotations

import logging

import numpy as np

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["track_points", "track_filaments", "track_summary", "track_units", "track_paths", "bounds_of",
           "TRACK_DTYPE", "EVENTS", "FILAMENT_TRACK_DTYPE", "FILAMENT_TRACK_UNITS"]

#: how a track is born or dies
EVENTS = ("pair", "boundary", "movie", "other", "none")

TRACK_DTYPE = np.dtype([("track", "i4"), ("charge", "i4"), ("birth_frame", "i4"), ("death_frame", "i4"),
                        ("frames", "i4"), ("birth", "i1"), ("death", "i1"),
                        ("x0", "f8"), ("y0", "f8"), ("z0", "f8"), ("x1", "f8"), ("y1", "f8"), ("z1", "f8"),
                        ("path_length", "f8"), ("displacement", "f8"), ("paired_fraction", "f8"),
                        ("near_boundary_fraction", "f8"), ("closed", "?")])

_BIG = 1e30

#: the filament tracks' table (:func:`track_filaments`)
FILAMENT_TRACK_DTYPE = np.dtype([("track", "i4"), ("birth_frame", "i4"), ("death_frame", "i4"),
                                 ("frames", "i4"), ("mean_points", "f8")])


def track_units(length: str) -> dict[str, str]:
    """The units of :data:`TRACK_DTYPE`'s columns, positions and lengths in ``length``."""
    lengths = {"x0", "y0", "z0", "x1", "y1", "z1", "path_length", "displacement"}
    return {c: (length if c in lengths else "1") for c in TRACK_DTYPE.names}


#: the units of the filament tracks' columns (counts and frames)
FILAMENT_TRACK_UNITS = {c: "1" for c in FILAMENT_TRACK_DTYPE.names}


def _positions(tab) -> np.ndarray:
    names = tab.dtype.names or ()
    cols = [tab["x"], tab["y"]] + ([tab["z"]] if "z" in names else [])
    return np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=1) if tab.size else \
        np.zeros((0, 3 if "z" in names else 2))


def _link(n_frames, frame_items, cost_fn, max_step, max_gap):
    """Frame-by-frame assignment; returns the track id of every item, frame by frame."""
    from scipy.optimize import linear_sum_assignment

    ids = []
    live: dict[int, dict] = {}       # track id -> {"last": item, "frame": f, "prev": item or None}
    next_id = 0
    for f in range(n_frames):
        items = frame_items[f]
        out = np.full(len(items), -1, dtype=np.int64)
        cand = [tid for tid, tr in live.items() if f - tr["frame"] <= max_gap + 1]
        if cand and len(items):
            C = np.array([[cost_fn(live[tid], it, f) for it in items] for tid in cand])
            C = np.where(np.isfinite(C) & (C <= max_step), C, _BIG)
            rows, cols = linear_sum_assignment(C)
            for r, c in zip(rows, cols):
                if C[r, c] < _BIG:
                    tid = cand[r]
                    out[c] = tid
                    tr = live[tid]
                    tr["prev"], tr["prev_frame"] = tr["last"], tr["frame"]
                    tr["last"], tr["frame"] = items[c], f
        for c in np.nonzero(out < 0)[0]:
            out[c] = next_id
            live[next_id] = {"last": items[c], "frame": f, "prev": None, "prev_frame": None}
            next_id += 1
        for tid in [t for t, tr in live.items() if f - tr["frame"] > max_gap]:
            del live[tid]
        ids.append(out)
    return ids


def bounds_of(coords) -> list[tuple[float, float]]:
    """The domain per axis of sample coordinates (cells of one spacing centred on the samples), as
    :func:`track_points` takes it."""
    out = []
    for c in coords:
        c = np.asarray(c, dtype=np.float64)
        h = float(c[1] - c[0]) if c.size > 1 else 1.0
        out.append((float(c[0]) - 0.5 * h, float(c[-1]) + 0.5 * h))
    return out


def track_paths(table, track_of, upto: int | None = None):
    """``(track, rows)`` of each track with at least two rows of ``table`` (frames up to ``upto``, all
    without), the rows in frame order: what the figures and the recording draw as its path."""
    track_of = np.asarray(track_of)
    frames = np.asarray(table["frame"])
    keep = np.ones(track_of.size, bool) if upto is None else frames <= upto
    out = []
    for tid in np.unique(track_of[keep]):
        rows = np.nonzero((track_of == tid) & keep)[0]
        if rows.size > 1:
            out.append((int(tid), rows[np.argsort(frames[rows], kind="stable")]))
    return out


def track_points(table, n_frames: int | None = None, max_step: float = np.inf, max_gap: int = 0,
                 pair_distance: float = 0.0, bounds=None, edge: float = 0.0, periodic: bool = False):
    """Link singularities into tracks.

    Parameters
    ----------
    table : structured ndarray
        Singularities with ``frame``, ``x``, ``y`` (``z`` optional), ``charge`` and optionally
        ``paired`` (the mechanical classification against the electrical ones).
    n_frames : int, optional
        Frames of the movie (default: the last frame in the table + 1).
    max_step : float
        Longest link between frames (length units), from the predicted position.
    max_gap : int
        Frames a track may miss and still be continued.
    pair_distance : float
        Births (deaths) of opposite charges within this distance in one frame are a pair's.
    bounds : sequence of (lo, hi), optional
        The domain per axis (x, y[, z]); with ``edge``, what counts as at the boundary.
    edge : float
        Distance from ``bounds`` within which a birth or death is at the boundary.
    periodic : bool
        The movie is one period: its last frame is followed by its first.

    Returns
    -------
    track_of : ndarray [len(table)] of int
        The track of every row of ``table``.
    tracks : structured ndarray of :data:`TRACK_DTYPE`
        One row per track; ``birth``, ``death`` index :data:`EVENTS`.
    """
    tab = np.asarray(table)
    if tab.size and not {"frame", "x", "y", "charge"} <= set(tab.dtype.names or ()):
        raise ConfigError("track_points needs a table with frame, x, y and charge columns")
    if max_step <= 0:
        raise ConfigError(f"max_step must be > 0, got {max_step}")
    if int(max_gap) != max_gap or max_gap < 0:
        raise ConfigError(f"max_gap must be an integer >= 0, got {max_gap}")
    n_frames = int(tab["frame"].max()) + 1 if n_frames is None and tab.size else int(n_frames or 0)
    pos = _positions(tab)
    rows_of = [np.nonzero(tab["frame"] == f)[0] for f in range(n_frames)]
    frame_items = [[(int(r), pos[r], int(tab["charge"][r])) for r in rows] for rows in rows_of]

    def cost(tr, item, f):
        r_last, p_last, q_last = tr["last"]
        if item[2] != q_last:
            return np.inf
        pred = p_last
        if tr["prev"] is not None:   # constant velocity over the frames since
            gap = tr["frame"] - tr["prev_frame"]
            pred = p_last + (p_last - tr["prev"][1]) / gap * (f - tr["frame"])
        return float(np.linalg.norm(item[1] - pred))

    if periodic and n_frames > 1:   # the first frame once more after the last
        ids = _link(n_frames + 1, frame_items + [frame_items[0]], cost, max_step, max_gap)
        again = ids.pop()
    else:
        ids = _link(n_frames, frame_items, cost, max_step, max_gap)
        again = None
    track_of = np.full(tab.size, -1, dtype=np.int64)
    for rows, tid in zip(rows_of, ids):
        track_of[rows] = tid
    closed, offset = set(), None
    if again is not None:
        track_of, closed, offset = _wrap(track_of, ids[0], again, n_frames)
    return track_of, _tracks_table(tab, pos, track_of, n_frames, pair_distance, bounds, edge, closed, offset)


def _wrap(track_of, first_ids, again_ids, n_frames):
    """Join the tracks of a periodic movie across its end: a track that reached a first-frame
    singularity again after the last frame goes on as that singularity's track, a period later.

    Each such link joins one track's end to one track's start, so the links make chains and cycles
    (a cycle: a closed loop, one track or several that take each other's place over the periods).
    Returns the new track of every row, the closed tracks and every row's frame offset (a multiple of
    ``n_frames``) along its track."""
    succ = {int(t_end): int(t0) for t_end, t0 in zip(again_ids, first_ids)}
    has_pred = set(succ.values())
    sub = sorted(set(track_of.tolist()))
    order, closed_roots = {}, set()
    for start in [t for t in sub if t not in has_pred] + sub:   # chains from their start, then cycles
        if start in order:
            continue
        t, m = start, 0
        while t not in order:
            order[t] = (start, m)
            m += 1
            if t not in succ:
                break
            t = succ[t]
        else:
            if order[t][0] == start:   # came back to this chain: a cycle
                closed_roots.add(start)
    roots = sorted({r for r, _ in order.values()})
    new_id = {r: k for k, r in enumerate(roots)}
    out = np.array([new_id[order[t][0]] for t in track_of.tolist()], dtype=np.int64)
    offset = np.array([order[t][1] * n_frames for t in track_of.tolist()], dtype=np.int64)
    return out, {new_id[r] for r in closed_roots}, offset


def _near_boundary(p, bounds, edge) -> bool:
    if bounds is None or edge <= 0:
        return False
    return any(p[k] - lo <= edge or hi - p[k] <= edge for k, (lo, hi) in enumerate(bounds) if k < p.size)


def _tracks_table(tab, pos, track_of, n_frames, pair_distance, bounds, edge, closed=(), offset=None):
    n = int(track_of.max()) + 1 if track_of.size else 0
    out = np.zeros(n, dtype=TRACK_DTYPE)
    births, deaths = [], []
    unwrapped = tab["frame"].astype(np.int64) + (offset if offset is not None else 0)
    for tid in range(n):
        rows = np.nonzero(track_of == tid)[0]
        rows = rows[np.argsort(unwrapped[rows], kind="stable")]
        p = pos[rows]
        if tid in closed:   # the loop closes: its last step leads back to its first position
            p_steps = np.vstack([p, p[:1]])
        else:
            p_steps = p
        steps = np.linalg.norm(np.diff(p_steps, axis=0), axis=1) if len(p_steps) > 1 else np.zeros(0)
        r = out[tid]
        r["closed"] = tid in closed
        r["track"], r["charge"] = tid, tab["charge"][rows[0]]
        r["birth_frame"], r["death_frame"] = tab["frame"][rows[0]], tab["frame"][rows[-1]]
        r["frames"] = len(rows)
        p3 = np.pad(p, ((0, 0), (0, 3 - p.shape[1])))
        r["x0"], r["y0"], r["z0"] = p3[0]
        r["x1"], r["y1"], r["z1"] = p3[-1]
        r["path_length"] = float(steps.sum())
        r["displacement"] = float(np.linalg.norm(p[-1] - p[0]))
        r["paired_fraction"] = (float(np.mean(tab["paired"][rows])) if "paired" in (tab.dtype.names or ())
                                else np.nan)
        r["near_boundary_fraction"] = (float(np.mean([_near_boundary(q, bounds, edge) for q in p]))
                                       if bounds is not None and edge > 0 else np.nan)
        births.append((tid, int(r["birth_frame"]), p[0], int(r["charge"])))
        deaths.append((tid, int(r["death_frame"]), p[-1], int(r["charge"])))
    for events, col, end in ((births, "birth", 0), (deaths, "death", n_frames - 1)):
        for tid, f, p, q in events:
            if tid in closed:
                kind = "none"
            elif f == end and offset is None:   # a periodic movie has no first or last frame
                kind = "movie"
            elif any(g == f and qq == -q and np.linalg.norm(pp - p) <= pair_distance
                     for t2, g, pp, qq in events if t2 != tid):
                kind = "pair"
            elif _near_boundary(p, bounds, edge):
                kind = "boundary"
            else:
                kind = "other"
            out[tid][col] = EVENTS.index(kind)
    return out


def track_filaments(table, n_frames: int | None = None, max_step: float = np.inf, max_gap: int = 0):
    """Link 3D filaments across frames.

    ``table`` is a filament table (``frame``, ``filament``, ``x``, ``y``, ``z``). The distance between a
    track's last filament and a frame's filament is the symmetric mean distance from the points of each
    to the nearest point of the other; links longer than ``max_step`` are not made.

    Returns
    -------
    track_of : dict {(frame, filament): track id}
    tracks : structured ndarray (track, birth_frame, death_frame, frames, mean_points)
    """
    tab = np.asarray(table)
    if max_step <= 0:
        raise ConfigError(f"max_step must be > 0, got {max_step}")
    n_frames = int(tab["frame"].max()) + 1 if n_frames is None and tab.size else int(n_frames or 0)
    frame_items = []
    for f in range(n_frames):
        sel = tab[tab["frame"] == f]
        items = []
        for fil in np.unique(sel["filament"]):
            pts = _positions(sel[sel["filament"] == fil])
            items.append((int(fil), pts, 0))
        frame_items.append(items)

    def cost(tr, item, f):
        a, b = tr["last"][1], item[1]
        d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
        return 0.5 * (float(d.min(axis=1).mean()) + float(d.min(axis=0).mean()))

    ids = _link(n_frames, frame_items, cost, max_step, max_gap)
    track_of = {}
    for f, (items, tids) in enumerate(zip(frame_items, ids)):
        for it, tid in zip(items, tids):
            track_of[(f, it[0])] = int(tid)
    n = max(track_of.values()) + 1 if track_of else 0
    out = np.zeros(n, dtype=FILAMENT_TRACK_DTYPE)
    for tid in range(n):
        keys = [k for k, v in track_of.items() if v == tid]
        frames = sorted(k[0] for k in keys)
        sizes = [len(next(it[1] for it in frame_items[f] if it[0] == fil)) for f, fil in keys]
        out[tid] = (tid, frames[0], frames[-1], len(frames), float(np.mean(sizes)))
    return track_of, out


def track_summary(tracks, dt: float | None = None) -> dict:
    """Lifetimes (frames, and time with ``dt``), path lengths and displacements of the tracks, the
    mechanical ones split into paired (paired in at least half their frames) and unpaired; the births
    and deaths by kind; the mean share of its life an unpaired track spends near a free boundary."""
    tr = np.asarray(tracks)

    def stats(sel):
        if not sel.any():
            return {"tracks": 0}
        life = tr["frames"][sel].astype(float)
        d = {"tracks": int(sel.sum()), "lifetime_frames_median": float(np.median(life)),
             "lifetime_frames_max": int(life.max()),
             "path_length_median": float(np.median(tr["path_length"][sel])),
             "displacement_median": float(np.median(tr["displacement"][sel]))}
        if dt is not None:
            d["lifetime_median"] = float(np.median(life) * dt)
        nb = tr["near_boundary_fraction"][sel]
        if np.isfinite(nb).any():
            d["near_boundary_fraction_mean"] = float(np.nanmean(nb))
        return d

    out = {"all": stats(np.ones(tr.size, bool)),
           "births": {k: int(np.sum(tr["birth"] == i)) for i, k in enumerate(EVENTS)},
           "deaths": {k: int(np.sum(tr["death"] == i)) for i, k in enumerate(EVENTS)}}
    pf = tr["paired_fraction"]
    if tr.size and np.isfinite(pf).any():
        out["paired"] = stats(pf >= 0.5)
        out["unpaired"] = stats(pf < 0.5)
    return out
