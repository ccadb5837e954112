"""3D phase-singularity filaments (docs/model.md, section 7), numpy only.

Phase arrays index ``[t, x, y, z]`` (``indexing="ij"``). For every face of every lattice cube the
wrapped phase differences are summed around the face, oriented by the right-hand rule about the face's
+axis normal (x-faces: y -> z, y-faces: z -> x, z-faces: x -> y, so a z-face carries exactly the 2D
plaquette charge of :mod:`emtaichi.analysis.singularities`). A face with winding ``w != 0`` is crossed by
a filament going along ``sign(w)`` times its normal. The windings of a cube's six faces sum to zero
exactly (every edge difference appears twice with opposite signs), so what enters a cube leaves it:
inside each cube the entering crossings are joined to the leaving ones (nearest first) and the
crossings are traced into oriented polylines, each point the singularity's position on its face from
:func:`~emtaichi.analysis.singularities.plaquette_zeros`: the zero of the bilinear interpolant of the
complex signal ``A exp(i phi)`` when the amplitude is given (exact for a linear field), else the
circular vortex fitted to the face's four phases. A filament ends only on the tissue boundary, or on a cube that has a face
below the amplitude noise floor (its phase is undefined there), or closes on itself.

API
---
``find_filaments(phase, amplitude=None, coords=(x, y, z), floor=DEFAULT_FLOOR, abs_floor=0.0)
-> list[Filament]``; ``face_windings(phase)``; ``filaments_table(filaments)`` (structured array
``frame, filament, point, x, y, z, closed`` for ``/analysis/*/filaments``); ``pair_filaments(mech, elec,
distance)``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from emtaichi.analysis.singularities import DEFAULT_FLOOR, plaquette_zeros, wrap_angle

log = logging.getLogger(__name__)

__all__ = ["Filament", "face_windings", "find_filaments", "filaments_table", "median_distances",
           "pair_filaments", "table_lines"]


@dataclass
class Filament:
    """One oriented filament of one frame.

    ``points``: (N, 3) positions in coordinate units, in the filament's direction (the direction of
    the phase vorticity: phase increases counter-clockwise looking against it). ``closed``: a loop.
    ``ends``: how the open ends terminate, ``(start, end)`` each ``"boundary"`` or ``"masked"``.
    """

    frame: int
    points: np.ndarray
    closed: bool
    ends: tuple[str, str] | None

    @property
    def length(self) -> float:
        p = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def face_windings(phase):
    """Integer windings of the x-, y- and z-faces of a phase array ``[t, x, y, z]``.

    Returns ``(Wx, Wy, Wz)`` with shapes ``(t, nx, ny-1, nz-1)``, ``(t, nx-1, ny, nz-1)``,
    ``(t, nx-1, ny-1, nz)`` (int8); face ``Wx[t, i, j, k]`` has corners ``(i, j..j+1, k..k+1)``.
    """
    p = np.asarray(phase, dtype=np.float64)
    if p.ndim != 4:
        raise ValueError(f"phase must be indexed [t, x, y, z], got shape {p.shape}")
    dX = wrap_angle(np.diff(p, axis=1))
    dY = wrap_angle(np.diff(p, axis=2))
    dZ = wrap_angle(np.diff(p, axis=3))
    two_pi = 2 * np.pi
    Wz = dX[:, :, :-1, :] + dY[:, 1:, :, :] - dX[:, :, 1:, :] - dY[:, :-1, :, :]
    Wx = dY[:, :, :, :-1] + dZ[:, :, 1:, :] - dY[:, :, :, 1:] - dZ[:, :, :-1, :]
    Wy = dZ[:, :-1, :, :] + dX[:, :, :, 1:] - dZ[:, 1:, :, :] - dX[:, :, :, :-1]
    return tuple(np.rint(w / two_pi).astype(np.int8) for w in (Wx, Wy, Wz))


# face axis a in {0: x, 1: y, 2: z}; (u, v) in-face axes in the face's orientation order
_UV = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


def _face_points(ph, a, idx, coords, amp=None, w=None):
    """Sub-face positions of crossings on faces of axis ``a`` at integer corner indices ``idx`` (N, 3):
    :func:`~emtaichi.analysis.singularities.plaquette_zeros` of the face's corners (the complex signal
    ``amp exp(i ph)`` with ``amp``, else the four phases), ``w`` the faces' windings."""
    u_ax, v_ax = _UV[a]
    n = idx.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    off = np.zeros((4, 3), dtype=int)
    off[1, u_ax] = 1
    off[2, v_ax] = 1
    off[3, u_ax] = off[3, v_ax] = 1
    corners = [tuple((idx + o).T) for o in off]
    phases = np.stack([ph[c] for c in corners], axis=1)
    amps = None if amp is None else np.stack([amp[c] for c in corners], axis=1)

    def spacing(ax):
        c, i = coords[ax], idx[:, ax]
        return c[np.minimum(i + 1, c.size - 1)] - c[i]

    u, v = plaquette_zeros(phases, np.sign(w), amps, spacing(v_ax) / spacing(u_ax))
    pos = np.empty((n, 3))
    for ax in range(3):
        c = coords[ax]
        i = idx[:, ax]
        if ax == u_ax or ax == v_ax:
            frac = u if ax == u_ax else v
            pos[:, ax] = c[i] + frac * spacing(ax)
        else:
            pos[:, ax] = c[i]
    return pos


def find_filaments(phase, amplitude=None, coords=None, floor=DEFAULT_FLOOR, abs_floor=0.0):
    """Oriented filaments of every frame of ``phase[t, x, y, z]`` (see the module docstring).

    Parameters
    ----------
    phase : ndarray [t, x, y, z], radians
    amplitude : ndarray of the same shape, optional: faces with a corner below the floor are masked
    coords : (x, y, z) 1D coordinate arrays (default: indices)
    floor, abs_floor : noise floors as in :func:`emtaichi.analysis.singularities.find_singularities`

    Returns
    -------
    list of :class:`Filament`, ordered by frame.
    """
    ph = np.asarray(phase, dtype=np.float64)
    W = list(face_windings(ph))
    nt, nx, ny, nz = ph.shape
    if coords is None:
        coords = (np.arange(nx, dtype=float), np.arange(ny, dtype=float), np.arange(nz, dtype=float))
    coords = tuple(np.asarray(c, dtype=np.float64) for c in coords)
    if tuple(c.size for c in coords) != (nx, ny, nz):
        raise ValueError(f"coords lengths {[c.size for c in coords]} do not match the grid {(nx, ny, nz)}")
    bad = None
    amp = None
    if amplitude is not None:
        amp = np.asarray(amplitude, dtype=np.float64)
        if amp.shape != ph.shape:
            raise ValueError(f"amplitude shape {amp.shape} differs from phase shape {ph.shape}")
        thr = np.maximum(floor * amp.reshape(nt, -1).max(axis=1), abs_floor)[:, None, None, None]
        bad = ~((amp >= thr) & (amp > 0))
        # a face is masked when any of its 4 corners is; a cube when any of its 8 corners is
        mx = bad[:, :, :-1, :-1] | bad[:, :, 1:, :-1] | bad[:, :, :-1, 1:] | bad[:, :, 1:, 1:]
        my = bad[:, :-1, :, :-1] | bad[:, 1:, :, :-1] | bad[:, :-1, :, 1:] | bad[:, 1:, :, 1:]
        mz = bad[:, :-1, :-1, :] | bad[:, 1:, :-1, :] | bad[:, :-1, 1:, :] | bad[:, 1:, 1:, :]
        for w, m in zip(W, (mx, my, mz)):
            w[m] = 0
        cube_bad = (mz[:, :, :, :-1] | mz[:, :, :, 1:] | mx[:, :-1, :, :] | mx[:, 1:, :, :]
                    | my[:, :, :-1, :] | my[:, :, 1:, :])
    out: list[Filament] = []
    ncube = (nx - 1, ny - 1, nz - 1)
    for t in range(nt):
        out.extend(_trace_frame(t, ph[t], [w[t] for w in W], coords, ncube,
                                None if bad is None else cube_bad[t], None if amp is None else amp[t]))
    return out


def _trace_frame(t, ph, W, coords, ncube, cube_bad, amp=None):
    # crossings: (axis, i, j, k) -> multiplicity and direction; positions
    faces = {}
    for a in range(3):
        idx = np.argwhere(W[a] != 0)
        if idx.size == 0:
            continue
        pos = _face_points(ph, a, idx, coords, amp, W[a][tuple(idx.T)])
        for (i, j, k), w, p in zip(idx, W[a][tuple(idx.T)], pos):
            faces[(a, int(i), int(j), int(k))] = [int(w), p]
    if not faces:
        return []

    def inside(c):
        if not all(0 <= c[d] < ncube[d] for d in range(3)):
            return False
        return cube_bad is None or not cube_bad[c]

    def cube_after(face, w):
        """The cube the filament enters after crossing ``face`` in direction sign(w)."""
        a, i, j, k = face
        c = [i, j, k]
        if w < 0:
            c[a] -= 1
        return tuple(c)

    def faces_of(c):
        i, j, k = c
        for a in range(3):
            lo = [i, j, k]
            hi = [i, j, k]
            hi[a] += 1
            yield (a,) + tuple(lo), -1   # lower face: leaving means w < 0
            yield (a,) + tuple(hi), +1   # upper face: leaving means w > 0

    # per cube: match entering crossings with leaving ones, nearest first
    link: dict = {}   # (face, copy) -> (face, copy) of the next crossing
    used_out: dict = {}
    cubes = {}
    for f, (w, _) in faces.items():
        for sgn in (+1, -1):
            c = cube_after(f, w) if sgn > 0 else cube_after(f, -w)
            cubes.setdefault(c, None)
    for c in cubes:
        if not inside(c):
            continue
        ins, outs = [], []
        for f, leave_sign in faces_of(c):
            if f not in faces:
                continue
            w, p = faces[f]
            for copy in range(abs(w)):
                if np.sign(w) == leave_sign:
                    outs.append(((f, copy), p))
                else:
                    ins.append(((f, copy), p))
        if len(ins) != len(outs):
            log.debug("frame %d cube %s: %d in, %d out (masked neighbour?)", t, c, len(ins), len(outs))
        pairs = sorted(((np.linalg.norm(pi - po), a, b) for a, (ki, pi) in enumerate(ins)
                        for b, (ko, po) in enumerate(outs)), key=lambda r: r[0])
        ui, uo = set(), set()
        for _, a, b in pairs:
            if a in ui or b in uo:
                continue
            ui.add(a)
            uo.add(b)
            link[ins[a][0]] = outs[b][0]
            used_out[outs[b][0]] = True
    # starts: crossings that nobody links to (entering from the boundary or a masked cube)
    nodes = [(f, copy) for f, (w, _) in faces.items() for copy in range(abs(w))]
    targets = set(link.values())
    seen = set()
    result = []

    def end_kind(node):
        f, _ = node
        w = faces[f][0]
        return "boundary" if not all(0 <= x < n for x, n in zip(cube_after(f, w), ncube)) else "masked"

    def start_kind(node):
        f, _ = node
        w = faces[f][0]
        return "boundary" if not all(0 <= x < n for x, n in zip(cube_after(f, -w), ncube)) else "masked"

    def trace(node):
        """Follow the links from ``node`` until a dead end or a visited crossing."""
        pts, last, cur = [], node, node
        while cur is not None and cur not in seen:
            seen.add(cur)
            pts.append(faces[cur[0]][1])
            last, cur = cur, link.get(cur)
        return np.array(pts), last, cur

    # Open filaments first (they start where nothing links in), then what is left are loops.
    for node in nodes:
        if node in targets or node in seen:
            continue
        pts, last, _ = trace(node)
        result.append(Filament(t, pts, False, (start_kind(node), end_kind(last))))
    for node in nodes:
        if node in seen:
            continue
        pts, _, cur = trace(node)
        result.append(Filament(t, pts, cur == node, None if cur == node else ("masked", "masked")))
    return result


def filaments_table(filaments) -> np.ndarray:
    """Flat table of filament points: ``frame, filament`` (index within the frame), ``point``, ``x, y,
    z``, ``closed`` (for ``/analysis/*/filaments``)."""
    dt = np.dtype([("frame", np.int32), ("filament", np.int32), ("point", np.int32), ("x", np.float64),
                   ("y", np.float64), ("z", np.float64), ("closed", np.bool_)])
    n = sum(f.points.shape[0] for f in filaments)
    out = np.zeros(n, dtype=dt)
    r = 0
    counter: dict[int, int] = {}
    for f in filaments:
        k = counter.get(f.frame, 0)
        counter[f.frame] = k + 1
        m = f.points.shape[0]
        sl = slice(r, r + m)
        out["frame"][sl] = f.frame
        out["filament"][sl] = k
        out["point"][sl] = np.arange(m)
        out["x"][sl], out["y"][sl], out["z"][sl] = f.points.T
        out["closed"][sl] = f.closed
        r += m
    return out


def table_lines(rows):
    """The filaments of a :func:`filaments_table`-like table (one frame's rows, or any selection) as
    polylines, in table order: a list of ``(points (n, 3), first row)``, the points in ``point`` order,
    a closed filament's first point repeated at its end (what a line plot needs)."""
    out = []
    for fid in np.unique(rows["filament"]):
        r = np.sort(rows[rows["filament"] == fid], order="point")
        pts = np.stack([r["x"], r["y"], r["z"]], axis=-1)
        if r["closed"][0]:
            pts = np.vstack([pts, pts[:1]])
        out.append((pts, r[0]))
    return out


def median_distances(mech, elec) -> np.ndarray:
    """For each mechanical filament, the median distance (coordinate units) of its points to the nearest
    electrical filament point of the same frame (inf when that frame has none): the pairing statistic."""
    by_frame: dict[int, list] = {}
    for e in elec:
        by_frame.setdefault(e.frame, []).append(e.points)
    out = np.full(len(mech), np.inf)
    for n, m in enumerate(mech):
        pts = by_frame.get(m.frame)
        if pts:
            ep = np.vstack(pts)
            d = np.sqrt(((m.points[:, None, :] - ep[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
            out[n] = float(np.median(d))
    return out


def pair_filaments(mech, elec, distance) -> np.ndarray:
    """For each mechanical filament, True when the median distance of its points to the nearest
    electrical filament point of the same frame is within ``distance``."""
    return median_distances(mech, elec) <= distance
