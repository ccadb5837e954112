"""2D quasi-static plane-stress elasticity driven by an active eigenstrain (docs/model.md, section 2).

Model
-----
Stress ``sigma = C : (eps - eps_star)`` with plane-stress isotropic ``C`` (``lambda = E nu / (1 - nu^2)``,
``mu = E / (2 (1 + nu))``), ``eps`` the linear strain of the displacement ``u``. The eigenstrain is
``eps_star = -Ta I`` (isotropic tissue) or ``eps_star = -Ta (f f - nu f_perp f_perp)`` (fibers along the
unit vector ``f``), so that ``C : eps_star = -E Ta f f``: a free fiber shortens by exactly ``Ta``.
Contracted tissue has negative strain. Lengths are in units of lambda_s, ``E = 1`` by default (the
quasi-static strain does not depend on E).

Discretisation
--------------
The square ``[-L/2, L/2]^2`` is cut into ``cells x cells`` square cells of side ``h = L / cells``;
displacements live on the ``(cells + 1)^2`` nodes. The operator is the Q1 (bilinear) finite-element
stiffness with full 2 x 2 Gauss quadrature, which on this uniform grid is exact integration and gives a
fixed 9-point nodal stencil: an energy-consistent finite-difference scheme. It is assembled as a sum of
Kronecker products of the 1D stiffness, mass and first-derivative matrices, directly in BSR form with
2 x 2 blocks (the unknowns of a node, ``ux`` then ``uy``, are adjacent). Properties:

- symmetric positive semi-definite; under ``free`` its null space is exactly the 3 rigid-body modes
  (full quadrature of Q1 has no hourglass or checkerboard modes; tested on the eigenvalues);
- second-order accurate: nodal displacements and the strain sampled at cell centres (the
  superconvergent points of Q1 on a uniform grid) converge as ``h^2`` (tested).

``Ta`` is given per cell (at cell centres, midpoint rule), the eigenstrain is cell-constant and the
right-hand side is the consistent load ``f = sum_cells int B^T C eps_star dA``. Strains are sampled at
cell centres (the average of the two edge differences of a cell); displacements are reported at cell
centres too (the mean of the four corners), so every recorded field shares one grid.

Boundary conditions
-------------------
``fixed``
    ``u = 0`` on every boundary node; only interior nodes are unknowns (SPD).
``free``
    Traction-free edges. The operator is singular with the 3 rigid-body modes. We pin three unknowns
    (``ux, uy`` of the centre node and ``uy`` of the node at the middle of the right edge): the reduced
    matrix is SPD, and because the eigenstrain load is self-equilibrated (zero net force and moment,
    which holds exactly for the assembled load; we still project the load onto the range of the
    operator in floating point) the pinned solution solves the unpinned system with zero reactions.
    The rigid-body part is then removed by an L2 projection: the returned displacement has zero mean and
    zero mean rotation. The strain does not depend on this gauge.

Solvers
-------
``amg``
    pyamg smoothed aggregation with the 3 rigid-body modes as near-null space (built once per grid,
    material and bc), used as the preconditioner of CG; each frame starts from the previous solution.
``lu``
    ``scipy.sparse.linalg.splu`` factorized once, one back-substitution per frame.
``auto``
    The rule of :func:`choose_solver`, from the benchmark ``scenes/bench_eigenstrain2d.py``: LU up to
    640 cells per side when its memory fits, AMG above.

Either way convergence is judged on the true relative residual ``||b - A x|| / ||b||``; a solve that does
not reach ``rtol`` raises :class:`SolverError` with the residual reached.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from emtaichi.core.fibers import Fibers
from emtaichi.core.machine import available_memory

log = logging.getLogger(__name__)

__all__ = [
    "PlaneStressSolver", "Strains", "SolverError", "SolveInfo", "choose_solver", "eigenstrain",
    "lame", "assemble_operator", "rigid_body_modes", "LU_MAX_CELLS", "BCS", "SOLVERS",
    "lu_memory_estimate_mb",
]

BCS = ("free", "fixed")
SOLVERS = ("auto", "amg", "lu")

#: ``solver="auto"`` picks LU up to this many cells per side and AMG above (see :func:`choose_solver`).
LU_MAX_CELLS = 640


class SolverError(RuntimeError):
    """A linear solve did not reach the requested relative residual."""


def lu_memory_estimate_mb(cells: int) -> float:
    """Peak memory of the LU solve (MB) fitted to the benchmark: 1014 MB at 320 cells, growing as
    ``unknowns^1.13`` (measured 4821 MB at 640 cells; docs/eigenstrain2d_bench.md)."""
    unknowns = 2.0 * (cells + 1) ** 2
    return 1014.0 * (unknowns / 206082.0) ** 1.13


def choose_solver(cells: int, frames: int | None = None) -> str:
    """The method ``solver="auto"`` uses for a ``cells x cells`` grid.

    Rule, from ``docs/eigenstrain2d_bench.md`` (2-core machine): LU (factorized once, one
    back-substitution per frame) when ``cells <= LU_MAX_CELLS`` (640) and its estimated memory
    (:func:`lu_memory_estimate_mb`) is below half the memory available now; AMG otherwise. Up to 640
    cells a 64-frame scene is 6-10x faster with LU; at 1280 cells the LU factors (about 22 GB
    extrapolated) do not fit the machine, while AMG's cost stays about linear in the unknowns.
    ``frames`` is accepted for future refinement and not used by the rule.
    """
    if cells > LU_MAX_CELLS:
        return "amg"
    avail = available_memory() / 2 ** 20   # MiB, as the benchmark measured; inf when unknown
    if lu_memory_estimate_mb(cells) > 0.5 * avail:
        return "amg"
    return "lu"


def lame(nu: float, E: float = 1.0) -> tuple[float, float]:
    """Plane-stress Lame parameters ``(lambda, mu)`` = ``(E nu / (1 - nu^2), E / (2 (1 + nu)))``."""
    return E * nu / (1.0 - nu * nu), E / (2.0 * (1.0 + nu))


def eigenstrain(Ta, fibers: Fibers, nu: float):
    """Eigenstrain components ``(exx, eyy, exy)`` (tensor shear, not engineering) of active tension Ta.

    ``-Ta I`` for iso fibers; ``-Ta (f f - nu f_perp f_perp)`` for uniform fibers at angle ``a``.
    """
    Ta = np.asarray(Ta, dtype=np.float64)
    if fibers.kind == "iso":
        return -Ta, -Ta, np.zeros_like(Ta)
    if fibers.kind != "uniform":
        raise ValueError(f"2D eigenstrain takes iso or uniform fibers, got {fibers.kind}")
    c, s = math.cos(fibers.angle), math.sin(fibers.angle)
    return (-Ta * (c * c - nu * s * s), -Ta * (s * s - nu * c * c), -Ta * (c * s * (1.0 + nu)))


def _tridiag_1d(n_el: int, h: float, interior: bool):
    """1D Q1 matrices on ``n_el`` elements as (lower, diag, upper) arrays over the kept nodes.

    K = int phi_a' phi_b', M = int phi_a phi_b, C = int phi_a' phi_b (row a, column b).
    ``lower[i] = A[i, i-1]``, ``upper[i] = A[i, i+1]``. With ``interior`` only nodes 1..n_el-1 are kept.
    """
    n = n_el + 1
    K = [np.full(n, -1.0 / h), np.full(n, 2.0 / h), np.full(n, -1.0 / h)]
    M = [np.full(n, h / 6.0), np.full(n, 4.0 * h / 6.0), np.full(n, h / 6.0)]
    C = [np.full(n, 0.5), np.zeros(n), np.full(n, -0.5)]
    K[1][[0, -1]] = 1.0 / h
    M[1][[0, -1]] = 2.0 * h / 6.0
    C[1][0], C[1][-1] = -0.5, 0.5
    out = []
    for A in (K, M, C):
        lo, di, up = (a.copy() for a in A)
        lo[0] = 0.0
        up[-1] = 0.0
        if interior:
            lo, di, up = lo[1:-1].copy(), di[1:-1].copy(), up[1:-1].copy()
            lo[0] = 0.0
            up[-1] = 0.0
        out.append(np.stack([lo, di, up], axis=1))   # (n_kept, 3): offsets -1, 0, +1
    return out


def assemble_operator(cells: int, L: float, nu: float, E: float = 1.0, bc: str = "free") -> sp.bsr_matrix:
    """Q1 plane-stress stiffness on the uniform grid, BSR with 2 x 2 node blocks.

    Under ``free`` every node is an unknown (singular: 3 rigid-body modes); under ``fixed`` only the
    interior nodes. Node ``(i, j)`` (i along x) of the kept ``m x m`` nodes has index ``i * m + j`` and
    unknowns ``2 n`` (ux) and ``2 n + 1`` (uy).
    """
    if bc not in BCS:
        raise ValueError(f"bc must be one of {', '.join(BCS)}, got {bc!r}")
    h = L / cells
    lam, mu = lame(nu, E)
    K1, M1, C1 = _tridiag_1d(cells, h, interior=(bc == "fixed"))
    m = K1.shape[0]
    # kron(A, B)[(i,j),(k,l)] = A[i,k] B[j,l]; offsets (di, dj) in {-1,0,1}^2, column order sorted.
    C1T = np.empty_like(C1)            # transpose of a tridiagonal: (C^T)[i,i-1] = C[i-1,i]
    C1T[:, 1] = C1[:, 1]
    C1T[1:, 0] = C1[:-1, 2]
    C1T[0, 0] = 0.0
    C1T[:-1, 2] = C1[1:, 0]
    C1T[-1, 2] = 0.0
    ii = np.arange(m)
    blocks = []
    cols = []
    valid = []
    for a, di in enumerate((-1, 0, 1)):
        for b, dj in enumerate((-1, 0, 1)):
            kx = K1[:, a][:, None]
            mx = M1[:, a][:, None]
            cx = C1[:, a][:, None]
            cxt = C1T[:, a][:, None]
            ky = K1[:, b][None, :]
            my = M1[:, b][None, :]
            cy = C1[:, b][None, :]
            cyt = C1T[:, b][None, :]
            kxx = (lam + 2 * mu) * kx * my + mu * mx * ky
            kyy = mu * kx * my + (lam + 2 * mu) * mx * ky
            kxy = lam * cx * cyt + mu * cxt * cy
            kyx = lam * cxt * cy + mu * cx * cyt
            blk = np.stack([np.stack([kxx, kxy], -1), np.stack([kyx, kyy], -1)], -2)  # (m, m, 2, 2)
            ok = ((ii + di >= 0) & (ii + di < m))[:, None] & ((ii + dj >= 0) & (ii + dj < m))[None, :]
            blocks.append(blk)
            cols.append((ii[:, None] + di) * m + (ii[None, :] + dj))
            valid.append(ok)
    blocks = np.stack(blocks, axis=2).reshape(m * m, 9, 2, 2)
    cols = np.stack(cols, axis=2).reshape(m * m, 9)
    valid = np.stack(valid, axis=2).reshape(m * m, 9)
    counts = valid.sum(axis=1)
    indptr = np.zeros(m * m + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    idx_dtype = np.int32 if indptr[-1] < 2**31 - 1 else np.int64
    A = sp.bsr_matrix((blocks[valid], cols[valid].astype(idx_dtype), indptr.astype(idx_dtype)),
                      shape=(2 * m * m, 2 * m * m))
    return A


def rigid_body_modes(cells: int, L: float, bc: str = "free") -> np.ndarray:
    """The 3 rigid-body modes (x, y translation, rotation ``(-y, x)``) on the kept nodes, shape (2n, 3)."""
    xs = np.linspace(-0.5 * L, 0.5 * L, cells + 1)
    if bc == "fixed":
        xs = xs[1:-1]
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    n = X.size
    B = np.zeros((2 * n, 3))
    B[0::2, 0] = 1.0
    B[1::2, 1] = 1.0
    B[0::2, 2] = -Y.ravel()
    B[1::2, 2] = X.ravel()
    return B


class Strains(NamedTuple):
    """One frame's solution, every array of shape (cells, cells) at cell centres, ``[x, y]`` indexing.

    ``ux, uy`` in lambda_s; ``eps_xx, eps_yy, eps_xy`` dimensionless (``eps_xy`` is the tensor shear).
    """

    ux: np.ndarray
    uy: np.ndarray
    eps_xx: np.ndarray
    eps_yy: np.ndarray
    eps_xy: np.ndarray


@dataclass
class SolveInfo:
    """Statistics of the last solve: method, iterations (AMG; 0 for LU), relative true residual, s."""

    method: str = ""
    iterations: int = 0
    residual: float = 0.0
    seconds: float = 0.0


@dataclass
class PlaneStressSolver:
    """Quasi-static plane-stress eigenstrain solver on a uniform ``cells x cells`` grid.

    Parameters
    ----------
    cells : int
        Cells per side (>= 4).
    L : float
        Domain side in lambda_s; the domain is ``[-L/2, L/2]^2``.
    nu : float
        Poisson's ratio, ``0 <= nu < 0.5``.
    fibers : Fibers
        ``Fibers.iso()`` or ``Fibers.uniform(angle)``.
    bc : {"free", "fixed"}
    solver : {"auto", "amg", "lu"}
    rtol : float
        Required true relative residual ``||b - A x|| / ||b||``.
    E : float
        Young's modulus (1 in the dimensionless problem).
    maxiter : int
        CG iteration limit per frame (AMG).
    warm_start : bool
        Start each AMG solve from the previous solution.

    Attributes
    ----------
    A : scipy.sparse.bsr_matrix
        The operator on the unknowns (pinned under ``free``).
    timings : dict
        ``assembly_s``, ``setup_s`` (AMG hierarchy or LU factorization) in seconds.
    last : SolveInfo
        Statistics of the last :meth:`solve`.
    nodal : tuple of ndarray or None
        Last nodal displacement ``(ux, uy)``, shape (cells + 1, cells + 1).
    """

    cells: int
    L: float = 3.0
    nu: float = 0.4
    fibers: Fibers = field(default_factory=Fibers.iso)
    bc: str = "free"
    solver: str = "auto"
    rtol: float = 1e-8
    E: float = 1.0
    maxiter: int = 200
    warm_start: bool = True

    #: Clock of :attr:`timings` and :attr:`last` (wall clock; the benchmark sets ``time.process_time``
    #: on the class to measure CPU seconds on a shared machine).
    clock = staticmethod(time.perf_counter)

    def __post_init__(self) -> None:
        if int(self.cells) != self.cells or self.cells < 4:
            raise ValueError(f"cells must be an integer >= 4, got {self.cells}")
        if not (0.0 <= self.nu < 0.5):
            raise ValueError(f"nu must be in [0, 0.5), got {self.nu}")
        if self.bc not in BCS:
            raise ValueError(f"bc must be one of {', '.join(BCS)}, got {self.bc!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if not (0.0 < self.rtol < 1.0):
            raise ValueError(f"rtol must be in (0, 1), got {self.rtol}")
        if self.fibers.kind == "rotating":
            raise ValueError("2D solver takes iso or uniform fibers, got rotating")
        self.cells = int(self.cells)
        self.h = self.L / self.cells
        self.method = choose_solver(self.cells) if self.solver == "auto" else self.solver
        self.timings = {}
        self.last = SolveInfo()
        self.nodal = None
        self._x = None
        t0 = self.clock()
        n1 = self.cells + 1
        full = assemble_operator(self.cells, self.L, self.nu, self.E, self.bc)
        if self.bc == "free":
            self._null = rigid_body_modes(self.cells, self.L, "free")
            # orthonormal basis of the null space for projections
            self._q, _ = np.linalg.qr(self._null)
            c = self.cells // 2
            centre = c * n1 + c
            right = self.cells * n1 + c
            self._pinned = np.array([2 * centre, 2 * centre + 1, 2 * right + 1])
            # pin by identity rows/columns: keeps the 2 x 2 node-block structure for aggregation
            d = np.ones(2 * n1 * n1)
            d[self._pinned] = 0.0
            D = sp.diags(d)
            A = (D @ full.tocsr() @ D + sp.diags(1.0 - d)).tocsr()
            A.eliminate_zeros()
            self._near_null = self._null.copy()
        else:
            A = full.tocsr()
            self._near_null = rigid_body_modes(self.cells, self.L, "fixed")
        self.A = A.tocsr()
        self._full = full
        self.timings["assembly_s"] = self.clock() - t0
        t0 = self.clock()
        if self.method == "amg":
            import pyamg
            Abs = self.A.tobsr(blocksize=(2, 2))
            self._ml = pyamg.smoothed_aggregation_solver(
                Abs, B=self._near_null, symmetry="hermitian", strength="symmetric", max_coarse=500, coarse_solver="splu",
                presmoother=("block_gauss_seidel", {"sweep": "forward"}),
                postsmoother=("block_gauss_seidel", {"sweep": "backward"}))
            self._M = self._ml.aspreconditioner(cycle="V")
        else:
            self._lu = spla.splu(self.A.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                 options=dict(SymmetricMode=True))
        self.timings["setup_s"] = self.clock() - t0
        log.info("plane stress %dx%d bc=%s %s: %d unknowns, assembly %.2fs, setup %.2fs",
                 self.cells, self.cells, self.bc, self.method, self.A.shape[0],
                 self.timings["assembly_s"], self.timings["setup_s"])

    # -- pieces ------------------------------------------------------------------------------------
    @property
    def unknowns(self) -> int:
        return self.A.shape[0]

    def hierarchy_info(self) -> dict:
        """AMG levels and operator complexity (empty for LU)."""
        if self.method != "amg":
            return {"lu_nnz": int(self._lu.L.nnz + self._lu.U.nnz)}
        return {"levels": len(self._ml.levels),
                "operator_complexity": float(self._ml.operator_complexity())}

    def load(self, Ta_cells) -> np.ndarray:
        """Consistent load on all nodes, shape (2 (cells+1)^2,), from cell-centre ``Ta``."""
        Ta_cells = np.asarray(Ta_cells, dtype=np.float64)
        n = self.cells
        if Ta_cells.shape != (n, n):
            raise ValueError(f"Ta must have shape ({n}, {n}), got {Ta_cells.shape}")
        exx, eyy, exy = eigenstrain(Ta_cells, self.fibers, self.nu)
        lam, mu = lame(self.nu, self.E)
        tr = exx + eyy
        sxx = lam * tr + 2 * mu * exx
        syy = lam * tr + 2 * mu * eyy
        sxy = 2 * mu * exy
        hh = 0.5 * self.h
        fx = np.zeros((n + 1, n + 1))
        fy = np.zeros((n + 1, n + 1))
        # int_cell dN/dx = +-h/2 (right/left corners), dN/dy = +-h/2 (top/bottom corners)
        for si, sl in ((-1.0, slice(0, n)), (1.0, slice(1, n + 1))):
            for sj, tl in ((-1.0, slice(0, n)), (1.0, slice(1, n + 1))):
                fx[sl, tl] += hh * (si * sxx + sj * sxy)
                fy[sl, tl] += hh * (si * sxy + sj * syy)
        f = np.empty(2 * (n + 1) ** 2)
        f[0::2] = fx.ravel()
        f[1::2] = fy.ravel()
        return f

    def _reduce(self, f_full: np.ndarray) -> np.ndarray:
        n1 = self.cells + 1
        if self.bc == "free":
            f_full = f_full - self._q @ (self._q.T @ f_full)     # onto the range (round-off only)
            f_full[self._pinned] = 0.0
            return f_full
        F = f_full.reshape(n1, n1, 2)[1:-1, 1:-1]
        return np.ascontiguousarray(F).ravel()

    def _expand(self, x: np.ndarray) -> np.ndarray:
        n1 = self.cells + 1
        if self.bc == "free":
            u = x
            return u - self._q @ (self._q.T @ u)                  # remove rigid-body part
        U = np.zeros((n1, n1, 2))
        U[1:-1, 1:-1] = x.reshape(n1 - 2, n1 - 2, 2)
        return U.ravel()

    def forget_warm_start(self) -> None:
        """Start the next iterative solve from zero (the warm start from the previous frame dropped)."""
        self._x = None

    def solve_linear(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b`` on the unknowns to the true relative residual ``rtol``."""
        t0 = self.clock()
        nb = float(np.linalg.norm(b))
        if nb == 0.0:
            x = np.zeros_like(b)
            self.last = SolveInfo(self.method, 0, 0.0, self.clock() - t0)
            return x
        its = 0
        if self.method == "lu":
            x = self._lu.solve(b)
            res = float(np.linalg.norm(b - self.A @ x)) / nb
            if res > self.rtol:        # one step of iterative refinement
                x += self._lu.solve(b - self.A @ x)
                res = float(np.linalg.norm(b - self.A @ x)) / nb
        else:
            from pyamg.krylov import cg
            x0 = self._x if (self.warm_start and self._x is not None) else np.zeros_like(b)
            count = [0]

            def cb(_xk):
                count[0] += 1

            x = x0
            res = float(np.linalg.norm(b - self.A @ x)) / nb
            tol = self.rtol
            for _attempt in range(4):
                if res <= self.rtol or count[0] >= self.maxiter:
                    break
                # pyamg's 'rr' criterion is the recurrence residual relative to ||b||; re-check the
                # true residual and tighten if recurrence drift left it above rtol.
                x, _ = cg(self.A, b, x0=x, tol=tol, criteria="rr", maxiter=self.maxiter - count[0],
                          M=self._M, callback=cb)
                res = float(np.linalg.norm(b - self.A @ x)) / nb
                tol *= 0.1
            its = count[0]
        self.last = SolveInfo(self.method, its, res, self.clock() - t0)
        if not res <= self.rtol:
            raise SolverError(
                f"{self.method} solve on {self.cells}x{self.cells} ({self.bc}) reached relative residual "
                f"{res:.3e} after {its} iterations, above rtol {self.rtol:.1e} by a factor {res / self.rtol:.3g}")
        if self.method == "amg":
            self._x = x
        return x

    def strains_from_nodal(self, u_full: np.ndarray) -> Strains:
        """Cell-centre displacements and strains from the nodal displacement vector (all nodes)."""
        n1 = self.cells + 1
        U = u_full.reshape(n1, n1, 2)
        ux, uy = U[..., 0], U[..., 1]
        h2 = 2.0 * self.h

        def dx(a):
            return (a[1:, 1:] + a[1:, :-1] - a[:-1, 1:] - a[:-1, :-1]) / h2

        def dy(a):
            return (a[1:, 1:] + a[:-1, 1:] - a[1:, :-1] - a[:-1, :-1]) / h2

        def mean(a):
            return 0.25 * (a[1:, 1:] + a[1:, :-1] + a[:-1, 1:] + a[:-1, :-1])

        return Strains(mean(ux), mean(uy), dx(ux), dy(uy), 0.5 * (dy(ux) + dx(uy)))

    def solve(self, Ta_cells) -> Strains:
        """Equilibrium under the active tension ``Ta_cells`` (shape (cells, cells), cell centres).

        Returns the cell-centre :class:`Strains`; statistics in :attr:`last`, nodal displacement in
        :attr:`nodal`. Raises :class:`SolverError` if ``rtol`` is not reached.
        """
        b = self._reduce(self.load(Ta_cells))
        x = self.solve_linear(b)
        u = self._expand(x)
        n1 = self.cells + 1
        U = u.reshape(n1, n1, 2)
        self.nodal = (U[..., 0].copy(), U[..., 1].copy())
        return self.strains_from_nodal(u)

    def stress(self, s: Strains, Ta_cells) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell-centre stress ``C : (eps - eps_star)`` as ``(sxx, syy, sxy)`` in units of E."""
        exx, eyy, exy = eigenstrain(Ta_cells, self.fibers, self.nu)
        lam, mu = lame(self.nu, self.E)
        dxx, dyy, dxy = s.eps_xx - exx, s.eps_yy - eyy, s.eps_xy - exy
        tr = dxx + dyy
        return lam * tr + 2 * mu * dxx, lam * tr + 2 * mu * dyy, 2 * mu * dxy

    def fiber_strain(self, s: Strains) -> np.ndarray:
        """``eps_ff = f . eps f`` for uniform fibers; ``tr eps`` for iso (the scene's analysed signal)."""
        if self.fibers.kind == "iso":
            return s.eps_xx + s.eps_yy
        c, sn = math.cos(self.fibers.angle), math.sin(self.fibers.angle)
        return c * c * s.eps_xx + sn * sn * s.eps_yy + 2 * c * sn * s.eps_xy
