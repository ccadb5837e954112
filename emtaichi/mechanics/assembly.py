"""The quasi-static lattice's internal forces and its sparse tangent stiffness, assembled in numpy.

:class:`TangentAssembly` evaluates, for one :class:`~emtaichi.mechanics.geometry.LatticeGeometry`, the exact
internal forces ``F(u; Ta)`` of the lattice's static model (the model of :mod:`emtaichi.mechanics.lattice`:
springs ``k/4``, ``k/2`` per cube, the volumetric penalty on the 4 body diagonals with the exact trilinear
volume, the active fiber pair of magnitude ``Ta_bar E a^2 fiber_scale`` between the two material points
with bilinear corner weights; dampers and drag do not act at rest) and, on request, the tangent stiffness
``K = -dF/du`` (exact, including the geometric stiffness of springs, penalty and active pairs), and the
Kelvin-Voigt damping matrix at the reference. The quasi-static solver
(:mod:`emtaichi.mechanics.quasistatic`) and the free-vibration analysis (:mod:`emtaichi.mechanics.vibration`)
use it.

Structured: the tangent's nonzero pattern is the 27-point nodal stencil, stored as a block array
``(nx, ny, nz, 27, 3, 3)`` filled by slice additions (9 spring directions with their cube multiplicities,
64 corner pairs of the per-cube penalty and active terms), then compressed to a BSR matrix (blocksize 3)
whose column order is the stencil order. No Python loop runs per cube or per node. The tangent:

- springs: ``K_s = k_s [(1 - L/l) I + (L/l) n n^T]`` per pair, symmetric;
- active pair (a fixed force ``T`` along the current chord ``d``, the gradient of ``T |d|``):
  ``K_nm = w_n w_m (T / |d|)(I - d d^T / |d|^2)``, symmetric positive semi-definite (a taut string);
- penalty: ``K_nm = (sqrt 3 p / 4 a) rho_n (dV/dx_m)^T - f_v G_n (delta_nm - delta_opp(n),m)`` with
  ``rho_n`` the unit body diagonal at corner ``n``: the rank-one part pairs ``rho_n`` with ``dV/dx_m``,
  which are parallel only in the undeformed cube, so the tangent is *not* symmetric at finite strain
  (the seed's penalty force has no potential there).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import scipy.sparse as sp

from emtaichi.mechanics.geometry import CORNERS, LatticeGeometry

__all__ = ["TangentAssembly"]

#: the 27-point stencil, lexicographic (this is also the BSR column order of every block row)
_STENCIL = list(itertools.product((-1, 0, 1), repeat=3))
_SIDX = {o: n for n, o in enumerate(_STENCIL)}
_CENTRE = _SIDX[(0, 0, 0)]
#: the 9 spring directions (each node pair once) with their per-cube share of k
_SPRINGS = [((1, 0, 0), 0.25), ((0, 1, 0), 0.25), ((0, 0, 1), 0.25),
            ((1, 1, 0), 0.5), ((1, -1, 0), 0.5), ((1, 0, 1), 0.5), ((1, 0, -1), 0.5),
            ((0, 1, 1), 0.5), ((0, 1, -1), 0.5)]


class TangentAssembly:
    """Internal forces and sparse tangent of one lattice (the BSR pattern set up once).

    Parameters
    ----------
    geometry : LatticeGeometry
    penalty, active : bool
        The volumetric penalty and the active fiber force (as the Lattice's switches); ``active`` needs
        directed fibers (their layers are sampled here).
    """

    def __init__(self, geometry: LatticeGeometry, *, penalty: bool = True, active: bool = True) -> None:
        self.geometry = geometry
        self.params = geometry.params
        self.shape = geometry.shape
        self.penalty = bool(penalty)
        self.active = bool(active)
        self.n_nodes = geometry.n_nodes
        self.ndof = 3 * self.n_nodes
        cs = geometry.cshape
        #: kept cubes as 0/1 (a user's tissue; None: all of them, and no product is taken)
        self._cm = geometry.cube_mask().astype(float) if geometry.masked else None
        if self.active:
            layers = geometry.fiber_layers()
            if geometry.cube_fibers:     # one fiber per cube: (nx-1, ny-1, nz-1, ...)
                self.fiber_xi, self.fiber_scale, self.fiber_w = layers.xi, layers.scale, layers.w
            else:                        # the layers' (nz-1, ...), broadcast over the cubes (views)
                self.fiber_xi = np.broadcast_to(layers.xi, cs + (3,))
                self.fiber_scale = np.broadcast_to(layers.scale, cs)
                self.fiber_w = np.broadcast_to(layers.w, cs + (8,))
            #: the active pair's force scale per cube, zero on a cube the mask removes (the force scale
            #: of the quasi-static residual)
            self.active_scale = self.fiber_scale if self._cm is None else self.fiber_scale * self._cm
        self._build_pattern()

    def _pair_slices(self, o):
        """Slices of the nodes ``i`` and ``j = i + o`` over all pairs that exist."""
        si = tuple(slice(max(0, -d), n - max(0, d)) for d, n in zip(o, self.shape))
        sj = tuple(slice(max(0, -d) + d, n - max(0, d) + d) for d, n in zip(o, self.shape))
        return si, sj

    def _build_pattern(self):
        """BSR pattern of the 27-point stencil, the transpose permutation, and spring multiplicities."""
        nx, ny, nz = self.shape
        idx = np.arange(self.n_nodes).reshape(self.shape)
        valid = np.zeros(self.shape + (27,), bool)
        cols = np.zeros(self.shape + (27,), np.int64)
        for n, o in enumerate(_STENCIL):
            si, sj = self._pair_slices(o)
            valid[si + (n,)] = True
            cols[si + (n,)] = idx[sj]
        self._valid = valid.reshape(-1)
        self._indices = cols.reshape(-1)[self._valid].astype(np.int32)
        self._indptr = np.concatenate([[0], np.cumsum(valid.reshape(self.n_nodes, 27).sum(1))]
                                      ).astype(np.int32)
        # position of each block in the compressed data, and of its transpose (block (m, n))
        pos = np.full(self.n_nodes * 27, -1, np.int64)
        pos[self._valid] = np.arange(self._valid.sum())
        pos = pos.reshape(self.shape + (27,))
        tperm = np.zeros(self.shape + (27,), np.int64)
        for n, o in enumerate(_STENCIL):
            si, sj = self._pair_slices(o)
            tperm[si + (n,)] = pos[sj + (_SIDX[tuple(-d for d in o)],)]
        self._tperm = tperm.reshape(-1)[self._valid]
        self._rownode = np.repeat(np.arange(self.n_nodes), np.diff(self._indptr))
        self._diagpos = pos[..., _CENTRE].reshape(-1)
        self._mult = {}
        for o, share in _SPRINGS:
            si, _ = self._pair_slices(o)
            self._mult[o] = share * self.geometry.bond_counts(o)[si]     # the kept cubes containing the pair

    def _cube_corner(self, arr, s):
        return arr[tuple(slice(si, n - 1 + si) for si, n in zip(s, self.shape))]

    def evaluate(self, u: np.ndarray, tabar=None, tangent: bool = False):
        """Internal forces (N) ``(nx, ny, nz, 3)`` at displacement ``u`` (m) and, with ``tangent``,
        the tangent stiffness ``K = -dF/du`` as a BSR matrix (blocksize 3, unconstrained).

        ``tabar`` is the cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)`` (with ``active``)."""
        P = self.params
        a = P.a
        u = np.asarray(u, np.float64)
        F = np.zeros(self.shape + (3,))
        B = np.zeros(self.shape + (27, 3, 3)) if tangent else None
        eye = np.eye(3)
        for o, _share in _SPRINGS:
            si, sj = self._pair_slices(o)
            D = np.array(o, float) * a
            L = float(np.linalg.norm(D))
            du = u[sj] - u[si]
            dd = du + D
            l = np.sqrt(np.einsum("...i,...i->...", dd, dd))
            q = 1.0 / (l * (l + L))
            ext = (2.0 * (du @ D) + np.einsum("...i,...i->...", du, du)) * q    # (l - L) / l
            ksm = P.k * self._mult[o]
            fv = (ksm * ext)[..., None] * dd
            F[si] += fv
            F[sj] -= fv
            if tangent:
                S = (ksm * ext)[..., None, None] * eye + (ksm * L / l ** 3)[..., None, None] * (
                    dd[..., :, None] * dd[..., None, :])
                B[si + (_CENTRE,)] += S
                B[sj + (_CENTRE,)] += S
                B[si + (_SIDX[o],)] -= S
                B[sj + (_SIDX[tuple(-d for d in o)],)] -= S
        if not (self.penalty or self.active):
            return (F, self.to_bsr(B)) if tangent else F
        uc = [self._cube_corner(u, s) for s in CORNERS]
        Fc = [np.zeros(uc[0].shape) for _ in range(8)]
        sig = [np.array([2 * s[0] - 1, 2 * s[1] - 1, 2 * s[2] - 1], float) for s in CORNERS]
        opp = [CORNERS.index(tuple(1 - x for x in s)) for s in CORNERS]
        if self.penalty:
            H = [sum(sg[d] * uu for sg, uu in zip(sig, uc)) * (0.25 / a) for d in range(3)]
            tr = H[0][..., 0] + H[1][..., 1] + H[2][..., 2]
            tr2 = (H[0][..., 0] ** 2 + H[1][..., 1] ** 2 + H[2][..., 2] ** 2
                   + 2.0 * (H[1][..., 0] * H[0][..., 1] + H[2][..., 0] * H[0][..., 2]
                            + H[2][..., 1] * H[1][..., 2]))

            def trip(p_, q_, r_):
                return np.einsum("...i,...i->...", p_, np.cross(q_, r_))

            det = trip(H[0], H[1], H[2])
            j1 = tr + 0.5 * (tr * tr - tr2) + det
            b, c, d = (H[i] + eye[i] for i in range(3))
            e = sum(sg[0] * sg[1] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            f = sum(sg[1] * sg[2] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            g = sum(sg[0] * sg[2] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            corr = (trip(b, e, g) + trip(e, c, f) + trip(g, f, d)) / 12.0
            pen = math.sqrt(3.0) / 4.0 * P.p * a * a * (-(j1 + corr))
            if self._cm is not None:
                pen = pen * self._cm
            rho, rlen = [], []
            for n, s in enumerate(CORNERS):
                r = sig[n] * a + (uc[n] - uc[opp[n]])          # x_n - x_opp(n)
                rl = np.sqrt(np.einsum("...i,...i->...", r, r))
                rho.append(r / rl[..., None])
                rlen.append(rl)
                Fc[n] += pen[..., None] * rho[n]
            if tangent:
                # dV/dx_n = a^2 sum_v alpha_v(n) dV/dv (dimensionless b..g, V / a^3)
                cr = np.cross
                gb = cr(c, d) + cr(e, g) / 12.0
                gc = cr(d, b) + cr(f, e) / 12.0
                gd = cr(b, c) + cr(g, f) / 12.0
                ge = (cr(g, b) + cr(c, f)) / 12.0
                gf = (cr(d, g) + cr(e, c)) / 12.0
                gg = (cr(b, e) + cr(f, d)) / 12.0
                gV = [a * a * (sg[0] / 4 * gb + sg[1] / 4 * gc + sg[2] / 4 * gd + sg[0] * sg[1] / 2 * ge
                               + sg[1] * sg[2] / 2 * gf + sg[0] * sg[2] / 2 * gg) for sg in sig]
                cpen = math.sqrt(3.0) / 4.0 * P.p / a
                if self._cm is not None:
                    cpen = cpen * self._cm[..., None, None]
                Gp = [(pen / rlen[n])[..., None, None] * (eye - rho[n][..., :, None] * rho[n][..., None, :])
                      for n in range(8)]
        if self.active:
            tab = np.asarray(tabar, np.float64)
            w = self.fiber_w                                # (nx-1, ny-1, nz-1, 8)
            xi = self.fiber_xi
            dvec = a * (2.0 * xi - 1.0) + sum(w[..., n, None] * uc[n] for n in range(8))
            T = tab * P.E * a * a * self.fiber_scale
            if self._cm is not None:
                T = T * self._cm
            dl = np.sqrt(np.einsum("...i,...i->...", dvec, dvec))
            act = (T / dl)[..., None] * dvec
            for n in range(8):
                Fc[n] -= w[..., n, None] * act
            if tangent:
                dh = dvec / dl[..., None]
                Pact = (T / dl)[..., None, None] * (eye - dh[..., :, None] * dh[..., None, :])
        for n, s in enumerate(CORNERS):
            F[tuple(slice(si, nn - 1 + si) for si, nn in zip(s, self.shape))] += Fc[n]
        if tangent:
            for n, s in enumerate(CORNERS):
                sln = tuple(slice(si, nn - 1 + si) for si, nn in zip(s, self.shape))
                for m, t in enumerate(CORNERS):
                    Kc = 0.0
                    if self.penalty:
                        Kc = cpen * (rho[n][..., :, None] * gV[m][..., None, :])
                        if m == n:
                            Kc = Kc - Gp[n]
                        elif m == opp[n]:
                            Kc = Kc + Gp[n]
                    if self.active:
                        Kc = Kc + (w[..., n] * w[..., m])[..., None, None] * Pact
                    B[sln + (_SIDX[tuple(tt - ss for tt, ss in zip(t, s))],)] += Kc
            return F, self.to_bsr(B)
        return F

    def to_bsr(self, B) -> sp.bsr_matrix:
        """The BSR matrix (blocksize 3) of stencil blocks ``B`` ``(nx, ny, nz, 27, 3, 3)``."""
        data = B.reshape(-1, 3, 3)[self._valid]
        return sp.bsr_matrix((data, self._indices, self._indptr), shape=(self.ndof, self.ndof))

    def damping_matrix(self) -> sp.bsr_matrix:
        """Kelvin-Voigt damping matrix at the reference (the springs' pattern with ``c`` for ``k``)."""
        B = np.zeros(self.shape + (27, 3, 3))
        for o, _share in _SPRINGS:
            si, sj = self._pair_slices(o)
            n = np.array(o, float) / np.linalg.norm(o)
            S = self.params.c * self._mult[o][..., None, None] * np.outer(n, n)
            B[si + (_CENTRE,)] += S
            B[sj + (_CENTRE,)] += S
            B[si + (_SIDX[o],)] -= S
            B[sj + (_SIDX[tuple(-d for d in o)],)] -= S
        return self.to_bsr(B)

    def constrain(self, K: sp.bsr_matrix, free: np.ndarray) -> sp.bsr_matrix:
        """``K`` (this pattern) with the rows and columns of the dofs not ``free`` (flat bool, ``ndof``)
        zeroed and a unit-scaled diagonal there (the mean diagonal of ``K``)."""
        free = free.reshape(-1, 3).astype(float)
        data = K.data * free[self._rownode][:, :, None] * free[K.indices][:, None, :]
        dscale = float(np.mean(K.diagonal()))
        con = 1.0 - free
        for r in range(3):
            data[self._diagpos, r, r] += dscale * con[:, r]
        return sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)

    def symmetric_part(self, K: sp.bsr_matrix) -> sp.bsr_matrix:
        """``(K + K^T) / 2`` of a matrix of this pattern (block transposes by the stored permutation)."""
        data = 0.5 * (K.data + K.data[self._tperm].transpose(0, 2, 1))
        return sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)
