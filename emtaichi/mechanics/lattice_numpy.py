"""A vectorised numpy implementation of the mass-spring lattice, built cube by cube.

An independent reference for :mod:`emtaichi.mechanics.lattice` (tests compare forces) and the baseline of the
benchmark (``scenes/bench_lattice.py``). It follows the seed's per-cube construction literally: every
cube's 12 edge springs (k/4), 12 face diagonals (k/2), dampers (c/4, c/2), 4 body-diagonal penalty
pairs and the active pair are evaluated on arrays over all cubes and added to the 8 corner slices, so it
shares no code path with the Taichi per-node gather. Also: the lattice's energy, Green-Lagrange strain
per cube, and the exact volume of a trilinear cube. numpy only (no Taichi).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["CORNERS", "cube_corners", "displacement_gradient", "hex_volume", "forces", "energy",
           "NumpyLattice", "green_lagrange"]

CORNERS = list(itertools.product((0, 1), repeat=3))
_EDGES = [(a, b) for a, b in itertools.combinations(range(8), 2)
          if sum(x != y for x, y in zip(CORNERS[a], CORNERS[b])) == 1]
_FACED = [(a, b) for a, b in itertools.combinations(range(8), 2)
          if sum(x != y for x, y in zip(CORNERS[a], CORNERS[b])) == 2]
_BODY = [(a, b) for a, b in itertools.combinations(range(8), 2)
         if sum(x != y for x, y in zip(CORNERS[a], CORNERS[b])) == 3]


def _sl(s, shape):
    return tuple(slice(si, n - 1 + si) for si, n in zip(s, shape))


def cube_corners(arr: np.ndarray) -> list[np.ndarray]:
    """The 8 corner views ``arr[q + s]`` over all cubes ``q`` (order :data:`CORNERS`)."""
    shape = arr.shape[:3]
    return [arr[_sl(s, shape)] for s in CORNERS]


def displacement_gradient(u: np.ndarray, a: float) -> np.ndarray:
    """``H = du/dX`` per cube at its centre, shape ``(nx-1, ny-1, nz-1, 3, 3)``, ``H[..., i, j] =
    d u_i / d X_j`` (the mean of the edge differences along each axis)."""
    uc = cube_corners(u)
    H = np.zeros(uc[0].shape[:3] + (3, 3))
    for s, uu in zip(CORNERS, uc):
        for j in range(3):
            H[..., :, j] += (2 * s[j] - 1) * uu
    return H / (4 * a)


def green_lagrange(u: np.ndarray, a: float) -> np.ndarray:
    """Green-Lagrange strain ``(F^T F - I) / 2 = (H + H^T + H^T H) / 2`` per cube, ``(..., 3, 3)``."""
    H = displacement_gradient(u, a)
    Ht = np.swapaxes(H, -1, -2)
    return 0.5 * (H + Ht + Ht @ H)


def hex_volume(x: list[np.ndarray]) -> np.ndarray:
    """Exact volume of trilinear hexahedra from their 8 corner positions (order :data:`CORNERS`).

    With centred cube coordinates ``x(xi) = a0 + b xi + c eta + d zeta + e xi eta + f eta zeta +
    g xi zeta + h xi eta zeta`` on ``[-1/2, 1/2]^3``, ``V = [b, c, d] + ([b, e, g] + [e, c, f] +
    [g, f, d]) / 12`` (``[.,.,.]`` the triple product): the integral of det J, odd moments vanish.
    """
    sg = [np.array([2 * s[0] - 1, 2 * s[1] - 1, 2 * s[2] - 1]) for s in CORNERS]
    b = sum(s[0] * xx for s, xx in zip(sg, x)) / 4
    c = sum(s[1] * xx for s, xx in zip(sg, x)) / 4
    d = sum(s[2] * xx for s, xx in zip(sg, x)) / 4
    e = sum(s[0] * s[1] * xx for s, xx in zip(sg, x)) / 2
    f = sum(s[1] * s[2] * xx for s, xx in zip(sg, x)) / 2
    g = sum(s[0] * s[2] * xx for s, xx in zip(sg, x)) / 2

    def trip(p, q, r):
        return np.einsum("...i,...i->...", p, np.cross(q, r))

    return trip(b, c, d) + (trip(b, e, g) + trip(e, c, f) + trip(g, f, d)) / 12


def corner_jacobians(x: np.ndarray) -> np.ndarray:
    """Signed volumes of the 8 corner tetrahedra of every cube of node positions ``x`` (nx, ny, nz, 3),
    shape ``(nx-1, ny-1, nz-1, 8)``: all > 0 unless a cube is inverted (a positive hexahedral volume
    alone can hide a folded corner)."""
    xc = cube_corners(x)
    idx = {s: n for n, s in enumerate(CORNERS)}
    out = []
    for s in CORNERS:
        e = []
        for d in range(3):
            t = list(s)
            t[d] = 1 - t[d]
            e.append((xc[idx[tuple(t)]] - xc[idx[s]]) * (1 if s[d] == 0 else -1))
        out.append(np.einsum("...i,...i->...", e[0], np.cross(e[1], e[2])))
    return np.stack(out, axis=-1)


def _fiber_weights(xi: np.ndarray, s) -> np.ndarray:
    w = np.ones(xi.shape[:-1])
    for d in range(3):
        w = w * (xi[..., d] if s[d] == 1 else 1 - xi[..., d])
    return w


def forces(u, vp, k, c, p, a, *, E_act=None, ta=None, fiber_xi=None, fiber_scale=None,
           damping=True, penalty=True):
    """Node forces (N), ``(nx, ny, nz, 3)``, by the per-cube construction.

    Parameters
    ----------
    u, vp : ndarray (nx, ny, nz, 3)
        Displacement (m) and the velocity the dampers see (m/s).
    ta : ndarray (nx, ny, nz), optional
        Tension field; with ``fiber_xi`` (nz-1, 3) and ``fiber_scale`` (nz-1,) it adds the active pairs.
    """
    shape = u.shape[:3]
    X = np.stack(np.meshgrid(*[np.arange(n) * a for n in shape], indexing="ij"), axis=-1)
    uc = cube_corners(u)
    vc = cube_corners(vp)
    Xc = [np.array(s, float) * a for s in CORNERS]
    F = np.zeros(shape + (3,))
    Fc = [np.zeros(uc[0].shape) for _ in range(8)]
    for pairs, ks, cs in ((_EDGES, k / 4, c / 4), (_FACED, k / 2, c / 2)):
        for i, j in pairs:
            D = Xc[j] - Xc[i]
            L0 = np.linalg.norm(D)
            du = uc[j] - uc[i]
            dd = D + du
            l = np.linalg.norm(dd, axis=-1)
            n = dd / l[..., None]
            ext = (2 * du @ D + np.einsum("...i,...i->...", du, du)) / (l + L0)
            fm = ks * ext
            if damping:
                fm = fm + cs * np.einsum("...i,...i->...", n, vc[j] - vc[i])
            fv = fm[..., None] * n
            Fc[i] += fv
            Fc[j] -= fv
    if penalty:
        xcur = [Xc[n] + uc[n] for n in range(8)]
        V = hex_volume(xcur)
        fv_mag = math.sqrt(3) / 4 * p * a * a * (1 - V / a ** 3)
        for i, j in _BODY:
            r = xcur[i] - xcur[j]
            rn = r / np.linalg.norm(r, axis=-1)[..., None]
            Fc[i] += fv_mag[..., None] * rn
            Fc[j] -= fv_mag[..., None] * rn
    if ta is not None:
        tac = cube_corners(ta[..., None])
        tabar = sum(tac)[..., 0] / 8
        xi = np.asarray(fiber_xi)[None, None, :, :] * np.ones(uc[0].shape)
        wp = [_fiber_weights(xi, s) for s in CORNERS]
        wm = [_fiber_weights(1 - xi, s) for s in CORNERS]
        dvec = a * (2 * xi - 1) + sum((wp[n] - wm[n])[..., None] * uc[n] for n in range(8))
        T = tabar * E_act * a * a * np.asarray(fiber_scale)[None, None, :]
        act = (T / np.linalg.norm(dvec, axis=-1))[..., None] * dvec
        for n in range(8):
            Fc[n] += (wm[n] - wp[n])[..., None] * act
    for s, fc in zip(CORNERS, Fc):
        F[_sl(s, shape)] += fc
    del X
    return F


def energy(u, v, mass, k, p, a, penalty=True):
    """Kinetic, spring and penalty energy (J): ``(kinetic, spring, penalty)``.

    Springs store ``k_s (l - L)^2 / 2``. The penalty force along the body diagonals has the potential
    ``p a^3 (1 - V/V0)^2 / 2`` to leading order (its gradient at the reference cube is the force); at
    finite strain the seed's force is not exactly conservative, so this energy is exact only to that order.
    """
    uc = cube_corners(u)
    Xc = [np.array(s, float) * a for s in CORNERS]
    es = 0.0
    for pairs, ks in ((_EDGES, k / 4), (_FACED, k / 2)):
        for i, j in pairs:
            D = Xc[j] - Xc[i]
            dd = D + uc[j] - uc[i]
            es += 0.5 * ks * np.sum((np.linalg.norm(dd, axis=-1) - np.linalg.norm(D)) ** 2)
    ep = 0.0
    if penalty:
        V = hex_volume([Xc[n] + uc[n] for n in range(8)])
        ep = 0.5 * p * a ** 3 * np.sum((1 - V / a ** 3) ** 2)
    ek = 0.5 * np.sum(mass[..., None] * v * v)
    return float(ek), float(es), float(ep)


class NumpyLattice:
    """The same predicted-velocity Verlet step as :class:`emtaichi.mechanics.lattice.Lattice`, in numpy
    (free boundaries; the benchmark's baseline)."""

    def __init__(self, shape, k, c, p, rho, a, dtype=np.float64, damping=True, penalty=True):
        self.shape = tuple(shape)
        self.k, self.c, self.p, self.a = k, c, p, a
        self.damping, self.penalty = damping, penalty
        cnt = [((np.arange(n) >= 1).astype(float) + (np.arange(n) <= n - 2)) for n in shape]
        nc = cnt[0][:, None, None] * cnt[1][None, :, None] * cnt[2][None, None, :]
        self.mass = (rho * a ** 3 * nc / 8).astype(dtype)
        self.u = np.zeros(self.shape + (3,), dtype)
        self.v = np.zeros_like(self.u)
        self.acc = np.zeros_like(self.u)

    def prime(self):
        F = forces(self.u, self.v, self.k, self.c, self.p, self.a, damping=self.damping,
                   penalty=self.penalty)
        self.acc = (F / self.mass[..., None]).astype(self.u.dtype)

    def step(self, dt):
        self.u = self.u + dt * self.v + 0.5 * dt * dt * self.acc
        vp = self.v + dt * self.acc
        F = forces(self.u, vp, self.k, self.c, self.p, self.a, damping=self.damping,
                   penalty=self.penalty)
        an = F / self.mass[..., None]
        self.v = (self.v + 0.5 * dt * (self.acc + an)).astype(self.u.dtype)
        self.acc = an.astype(self.u.dtype)
