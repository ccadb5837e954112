"""Geometric multigrid for the lattice's tangent stiffness, in Taichi (set up once per tangent, solve many).

:class:`LatticeMultigrid` solves ``K x = b`` for the tangent stiffness ``K = -dF/du`` of a
:class:`~emtaichi.mechanics.lattice.Lattice` at its current state, as the linear solver of the quasi-static
chord and Newton steps (:mod:`emtaichi.mechanics.quasistatic`). Every kernel runs in Taichi, on both cores of the
CPU or on a GPU from the same source; only the coarsest level (a few thousand unknowns) is a sparse LU.

Levels
------
- **Fine**: the 27-point nodal stencil of ``K`` (a 3x3 block per node and neighbour) read off the exact
  matrix-free Jacobian-vector product (:class:`~emtaichi.mechanics.tangent.LatticeTangent`) by probing: 27 colours
  of nodes 3 apart per axis times 3 components, 81 products, recover every block exactly (no two nodes
  of one colour share a stencil). Stored in the solver's precision (f32 by default: the solves only
  propose steps, the residual is always the lattice's own force).
- **Coarse**: Galerkin operators ``P^T K P`` with ``P`` trilinear (per axis, the coarse nodes are every
  other fine node, plus the last fine node when the number of fine cells is odd: the lattices of the
  scenes have 39 and 149 cells, which no uniform coarse lattice covers). ``P^T K P`` of a 27-point
  stencil with this ``P`` is again 27-point, so it is probed the same way with prolonged coarse
  colours. Coarsening stops below ``coarse_dofs`` unknowns.
- **Coarsest**: the stencil assembled as a sparse matrix, the rigid modes the clamps leave free pinned
  by a 3-2-1 support (:func:`emtaichi.mechanics.supports.choose_pins` at that level), factorised by SuperLU (f64).

Why Galerkin and not the lattice re-discretised at 2a, 4a: the re-discretised lattice needs a coarse
lattice that covers the fine one node for node, which odd cell counts forbid, and it would be a second
model of the same body whose mismatch the smoother must absorb; the Galerkin operator is exact for the
non-uniform last cell, carries the clamps, and costs 81 fine products per tangent.

Smoother
--------
Chebyshev polynomials of degree ``degree`` in ``D^-1 K`` (``D`` the nodal 3x3 diagonal blocks), on the
interval ``[lambda_max / smoothing_range, 1.1 lambda_max]`` with ``lambda_max`` estimated by power
iteration at set-up. Nodal blocks keep the x, y, z coupling of a node (the lattice's small-strain
Poisson ratio is about 0.45, where point smoothers slow down). A cycle is one pre- and one
post-smoothing sweep per level; the coarse levels may take their own degree and interval
(``coarse_degree``, ``coarse_smoothing_range``: they cost 1/8 of the level above).

Cycles
------
``cycle="V"`` visits each coarser level once, ``"W"`` twice (the second visit refines the first's
result), ``"F"`` once as an F-cycle and then once as a V-cycle; the level above the LU is visited once
whatever the shape (the LU is exact). :attr:`LatticeMultigrid.last_work` counts a cycle's stencil
applications, each weighted by its level's nodes over the fine level's: the work in fine-stencil
applications that rates are compared per (docs/multigrid_bench.md).

Boundaries and rigid modes
--------------------------
Clamped degrees of freedom are Dirichlet on every level (rows and columns zero, the mean diagonal on
the diagonal; a coarse node on a clamped face is clamped in the same components). Free rigid modes are
not removed from the fine and intermediate levels: the Chebyshev polynomial leaves a null component
alone, the right-hand side (the lattice's internal force) has zero resultant and moment, and the
coarsest level is pinned. After a solve the rigid motion that takes the fine solution to zero at the
quasi-static solver's own pins is subtracted, so the result is the solution of the pinned system.

Arrays are Taichi fields owned by the solver (its kernels take them as templates: one compiled
instance per level; with Taichi ndarrays, which one kernel would serve for every shape, a later run in
the same process crashed after ``ti.init``). Shapes: per level
``(nx, ny, nz)`` nodes; stencil ``(nx, ny, nz, 27)`` of 3x3 (N/m), the inverse diagonal blocks
``(nx, ny, nz)`` of 3x3 (m/N), vectors ``(nx, ny, nz)`` of vec3 (m or N), clamp mask vec3 (1 free, 0
clamped).
"""

import itertools
import logging
import math
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import taichi as ti

from emtaichi.core.config import ConfigError
from emtaichi.core.precision import check_precision, dtypes
from emtaichi.mechanics.supports import choose_pins, rigid_modes

log = logging.getLogger(__name__)

__all__ = ["LatticeMultigrid", "axis_transfer"]

#: the 27-point stencil, lexicographic (offset n = 9 (ox + 1) + 3 (oy + 1) + (oz + 1))
STENCIL = list(itertools.product((-1, 0, 1), repeat=3))
_CENTRE = 13
#: the 8 node parities of the multicolour Gauss-Seidel sweep
_PARITIES = list(itertools.product((0, 1), repeat=3))
SMOOTHERS = ("gauss-seidel", "chebyshev")
CYCLES = ("auto", "V", "W", "F")
#: ``cycle="auto"``: the W-cycle from this many levels on, the V-cycle below. Measured (docs/multigrid_bench.md,
#: "Cheap levers"; warm quasi-static frames with the cycles alternating in one process): on the seed's slab
#: (4 levels) W took one chord step fewer per frame (5 against 6 to 7), 0.89 to 0.95 of the V frame's time;
#: on the 40^3 cube (3 levels) both took 5 steps, each W step 1.13 to 1.16 times as long
AUTO_W_LEVELS = 4


# -- kernels (fields as templates: one instance per level) --------------------------------------------
@ti.func
def _like(c, v):
    """The scalar ``c`` in the element type of ``v`` (f32 levels under an f64 ``ti.init``)."""
    return ti.cast(c, v.element_type())


@ti.func
def _inside(J, n0, n1, n2):
    return 0 <= J[0] < n0 and 0 <= J[1] < n1 and 0 <= J[2] < n2


@ti.func
def _stencil_row(S: ti.template(), x: ti.template(), i, j, k):
    n0, n1, n2 = x.shape[0], x.shape[1], x.shape[2]
    acc = x[i, j, k] * 0
    # a loop, not 27 unrolled blocks: the unrolled kernel took 10 s to compile per level and shape
    if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:
        # interior: no neighbour test
        for n in range(27):
            acc += S[i, j, k, n] @ x[i + n // 9 - 1, j + (n // 3) % 3 - 1, k + n % 3 - 1]
    else:
        for n in range(27):
            J = ti.Vector([i + n // 9 - 1, j + (n // 3) % 3 - 1, k + n % 3 - 1])
            if _inside(J, n0, n1, n2):
                acc += S[i, j, k, n] @ x[J[0], J[1], J[2]]
    return acc


@ti.kernel
def _k_apply(S: ti.template(), x: ti.template(), y: ti.template()):
    for i, j, k in ti.ndrange(x.shape[0], x.shape[1], x.shape[2]):
        y[i, j, k] = _stencil_row(S, x, i, j, k)


@ti.kernel
def _k_residual(S: ti.template(), x: ti.template(), b: ti.template(),
                r: ti.template()):
    for i, j, k in ti.ndrange(x.shape[0], x.shape[1], x.shape[2]):
        r[i, j, k] = b[i, j, k] - _stencil_row(S, x, i, j, k)


@ti.kernel
def _k_sub_apply(S: ti.template(), d: ti.template(), r: ti.template()):
    for i, j, k in ti.ndrange(d.shape[0], d.shape[1], d.shape[2]):
        r[i, j, k] -= _stencil_row(S, d, i, j, k)


@ti.kernel
def _k_cheb_first(Dinv: ti.template(), r: ti.template(), d: ti.template(),
                  x: ti.template(), c: ti.f64):
    for i, j, k in ti.ndrange(r.shape[0], r.shape[1], r.shape[2]):
        rr = r[i, j, k]
        dd = _like(c, rr) * (Dinv[i, j, k] @ rr)
        d[i, j, k] = dd
        x[i, j, k] += dd


@ti.kernel
def _k_cheb_next(Dinv: ti.template(), r: ti.template(), d: ti.template(),
                 x: ti.template(), c1: ti.f64, c2: ti.f64):
    for i, j, k in ti.ndrange(r.shape[0], r.shape[1], r.shape[2]):
        rr = r[i, j, k]
        dd = _like(c1, rr) * d[i, j, k] + _like(c2, rr) * (Dinv[i, j, k] @ rr)
        d[i, j, k] = dd
        x[i, j, k] += dd


@ti.kernel
def _k_gs_colour(S: ti.template(), Dinv: ti.template(), b: ti.template(),
                 x: ti.template(), c0: ti.i32, c1: ti.i32, c2: ti.i32):
    """One nodal block Gauss-Seidel update of the nodes of parity ``(c0, c1, c2)``: no two of them
    share a 27-point stencil, so they update in parallel without a race."""
    for ii, jj, kk in ti.ndrange((x.shape[0] - c0 + 1) // 2, (x.shape[1] - c1 + 1) // 2,
                                 (x.shape[2] - c2 + 1) // 2):
        i, j, k = 2 * ii + c0, 2 * jj + c1, 2 * kk + c2
        x[i, j, k] += Dinv[i, j, k] @ (b[i, j, k] - _stencil_row(S, x, i, j, k))


@ti.kernel
def _k_dinv_apply(Dinv: ti.template(), y: ti.template(), z: ti.template()):
    for i, j, k in ti.ndrange(y.shape[0], y.shape[1], y.shape[2]):
        z[i, j, k] = Dinv[i, j, k] @ y[i, j, k]


@ti.kernel
def _k_transfer(src: ti.template(), dst: ti.template(), i0: ti.template(), i1: ti.template(),
                i2: ti.template(), w0: ti.template(), w1: ti.template(), w2: ti.template(),
                mask: ti.template(), add: ti.i32):
    """``dst = mask * T src`` (``add``: ``dst += ...``) for a tensor-product transfer ``T`` given per
    axis as, for each ``dst`` index, the ``src`` indices ``i_d`` and weights ``w_d`` (weight 0 pads):
    the prolongation (2 coarse nodes per axis) or the restriction ``P^T`` (up to 3 fine nodes)."""
    for i, j, k in ti.ndrange(dst.shape[0], dst.shape[1], dst.shape[2]):
        acc = dst[i, j, k] * 0
        for a in ti.static(range(i0.shape[1])):
            wa = w0[i, a]
            if wa != 0.0:
                for b in ti.static(range(i1.shape[1])):
                    wb = wa * w1[j, b]
                    if wb != 0.0:
                        for c in ti.static(range(i2.shape[1])):
                            w = wb * w2[k, c]
                            if w != 0.0:
                                acc += w * src[i0[i, a], i1[j, b], i2[k, c]]
        acc = mask[i, j, k] * acc
        if add:
            dst[i, j, k] += acc
        else:
            dst[i, j, k] = acc


@ti.func
def _colour_offset(I, col):
    """The offset ``o`` in {-1, 0, 1}^3 with ``I + o`` of colour ``col`` (indices mod 3)."""
    o = ti.Vector([0, 0, 0])
    for d in ti.static(range(3)):
        m = (col[d] - I[d]) % 3
        o[d] = m if m < 2 else -1
    return o


@ti.func
def _probe_body(e: ti.template(), c0, c1, c2, comp):
    for i, j, k in ti.ndrange(e.shape[0], e.shape[1], e.shape[2]):
        v = e[i, j, k] * 0
        if i % 3 == c0 and j % 3 == c1 and k % 3 == c2:
            v[comp] = 1
        e[i, j, k] = v


@ti.kernel
def _k_probe(e: ti.template(), c0: ti.i32, c1: ti.i32, c2: ti.i32, comp: ti.i32):
    """``e`` = unit vector ``comp`` on the nodes of colour ``(c0, c1, c2)``, zero elsewhere."""
    _probe_body(e, c0, c1, c2, comp)


@ti.func
def _extract_body(y: ti.template(), S: ti.template(), c0, c1, c2, comp, sign):
    for i, j, k in ti.ndrange(S.shape[0], S.shape[1], S.shape[2]):
        I = ti.Vector([i, j, k])
        o = _colour_offset(I, ti.Vector([c0, c1, c2]))
        J = I + o
        if _inside(J, S.shape[0], S.shape[1], S.shape[2]):
            n = 9 * (o[0] + 1) + 3 * (o[1] + 1) + (o[2] + 1)
            v = y[i, j, k]
            for r in ti.static(range(3)):
                S[i, j, k, n][r, comp] = ti.cast(sign * v[r], S[i, j, k, n].element_type())


@ti.kernel
def _k_extract(y: ti.template(), S: ti.template(), c0: ti.i32, c1: ti.i32, c2: ti.i32,
               comp: ti.i32, sign: ti.f64):
    """Column ``comp`` of the block ``(I, J)`` for every node ``I`` and its neighbour ``J`` of the
    probed colour: ``sign * y[I]`` (``y = A e``, a field)."""
    _extract_body(y, S, c0, c1, c2, comp, sign)


@ti.kernel
def _k_diag_mean(S: ti.template()) -> ti.f64:
    """Mean of the diagonal entries of the centre blocks (serial: deterministic)."""
    ti.loop_config(serialize=True)
    s = ti.cast(0.0, ti.f64)
    for i, j, k in ti.ndrange(S.shape[0], S.shape[1], S.shape[2]):
        M = S[i, j, k, _CENTRE]
        s += ti.cast(M[0, 0] + M[1, 1] + M[2, 2], ti.f64)
    return s / (3.0 * S.shape[0] * S.shape[1] * S.shape[2])


@ti.kernel
def _k_constrain(S: ti.template(), mask: ti.template(), dscale: ti.f64):
    """Dirichlet rows and columns of the clamped components, ``dscale`` on their diagonal."""
    for i, j, k, n in ti.ndrange(S.shape[0], S.shape[1], S.shape[2], 27):
        mi = mask[i, j, k]
        J = ti.Vector([i + n // 9 - 1, j + (n // 3) % 3 - 1, k + n % 3 - 1])
        if _inside(J, S.shape[0], S.shape[1], S.shape[2]):
            mj = mask[J[0], J[1], J[2]]
            M = S[i, j, k, n]
            for r in ti.static(range(3)):
                for c in ti.static(range(3)):
                    M[r, c] *= mi[r] * mj[c]
            if n == _CENTRE:
                for r in ti.static(range(3)):
                    M[r, r] += _like(dscale, mi) * (1 - mi[r])
            S[i, j, k, n] = M


@ti.kernel
def _k_dinv(S: ti.template(), Dinv: ti.template()):
    for i, j, k in ti.ndrange(S.shape[0], S.shape[1], S.shape[2]):
        Dinv[i, j, k] = S[i, j, k, _CENTRE].inverse()


def axis_transfer(n: int):
    """Trilinear transfer along one axis of ``n`` fine nodes.

    Coarse nodes are the even fine nodes, plus the last fine node when ``n - 1`` is odd (a last coarse
    cell of one fine cell); an axis of 2 nodes is not coarsened.

    Returns
    -------
    nc : int
        Coarse nodes.
    pidx, pw : ndarray (n, 2)
        Prolongation: fine node ``i`` is ``sum_a pw[i, a] x_c[pidx[i, a]]``.
    ridx, rw : ndarray (nc, 3)
        Restriction (the transpose): coarse node ``C`` gathers ``rw[C, a]`` times fine ``ridx[C, a]``
        (weight 0 pads).
    """
    if n <= 2:
        nc = n
        pidx = np.stack([np.arange(n), np.arange(n)], 1)
        pw = np.tile([1.0, 0.0], (n, 1))
    else:
        nu = (n - 1) // 2
        nc = nu + 1 + (n - 1) % 2
        pidx = np.zeros((n, 2), np.int64)
        pw = np.zeros((n, 2))
        for i in range(n):
            if i > 2 * nu:                      # the last fine node of an odd cell count
                pidx[i] = nc - 1
                pw[i] = (1.0, 0.0)
            elif i % 2 == 0:
                pidx[i] = i // 2
                pw[i] = (1.0, 0.0)
            else:
                pidx[i] = ((i - 1) // 2, (i + 1) // 2)
                pw[i] = (0.5, 0.5)
    ridx = np.zeros((nc, 3), np.int64)
    rw = np.zeros((nc, 3))
    fill = np.zeros(nc, np.int64)
    for i in range(n):
        for a in range(2):
            if pw[i, a] != 0.0:
                C = pidx[i, a]
                ridx[C, fill[C]] = i
                rw[C, fill[C]] = pw[i, a]
                fill[C] += 1
    return nc, pidx, pw, ridx, rw


def stencil_to_bsr(S: np.ndarray) -> sp.bsr_matrix:
    """The 27-point block stencil ``(nx, ny, nz, 27, 3, 3)`` as a BSR matrix (blocksize 3, node order
    ``(i, j, k)`` row-major)."""
    shape = S.shape[:3]
    n_nodes = int(np.prod(shape))
    idx = np.arange(n_nodes).reshape(shape)
    valid = np.zeros(shape + (27,), bool)
    cols = np.zeros(shape + (27,), np.int64)
    for n, o in enumerate(STENCIL):
        si = tuple(slice(max(0, -d), m - max(0, d)) for d, m in zip(o, shape))
        sj = tuple(slice(max(0, -d) + d, m - max(0, d) + d) for d, m in zip(o, shape))
        valid[si + (n,)] = True
        cols[si + (n,)] = idx[sj]
    v = valid.reshape(-1)
    indptr = np.concatenate([[0], np.cumsum(valid.reshape(n_nodes, 27).sum(1))])
    data = S.reshape(-1, 3, 3)[v].astype(np.float64)
    return sp.bsr_matrix((data, cols.reshape(-1)[v], indptr), shape=(3 * n_nodes, 3 * n_nodes))


class _Level:
    """One level's arrays (see the module docstring for shapes and units)."""

    def __init__(self, shape, mask: np.ndarray, dtype, np_dtype):
        self.shape = tuple(int(n) for n in shape)
        self.n_nodes = int(np.prod(self.shape))
        self.S = ti.Matrix.field(3, 3, dtype, shape=self.shape + (27,))
        self.Dinv = ti.Matrix.field(3, 3, dtype, shape=self.shape)
        self.mask_np = mask.astype(np_dtype)
        self.mask = ti.Vector.field(3, dtype, shape=self.shape)
        self.mask.from_numpy(self.mask_np)
        self.x, self.b, self.r, self.d = (ti.Vector.field(3, dtype, shape=self.shape) for _ in range(4))
        self.lam = 1.0
        self.transfer = None        # to the next coarser level: (P index/weight, R index/weight) fields


class LatticeMultigrid:
    """Geometric multigrid for the tangent stiffness of a lattice at its current state.

    Parameters
    ----------
    tangent : LatticeTangent
        The Jacobian-vector product of the lattice (its lattice holds the state; the fine stencil is
        probed from it at :meth:`build`).
    clamped : bool ndarray (nx, ny, nz, 3), optional
        Clamped degrees of freedom (Dirichlet on every level); default none.
    pins : list of int, optional
        Fine dofs the caller pins (a 3-2-1 support of the free rigid modes): solutions are returned
        with zero there. Default: none (the solution's rigid component is left as the V-cycle gives it).
    rigid_basis : ndarray (6, r), optional
        The free rigid modes (:func:`emtaichi.mechanics.supports.choose_pins`'s ``N``) matching ``pins``.
    precision : {"f32", "f64"}
        Precision of the stencils and the V-cycle's vectors.
    smoother : {"chebyshev", "gauss-seidel"}
        Nodal block smoother: Chebyshev over block Jacobi (the default: the best contraction per
        stencil application measured), or multicolour Gauss-Seidel (8 parities, forward before the
        coarse correction and backward after it: a symmetric V-cycle).
    sweeps : int
        Gauss-Seidel sweeps before and after the coarse correction.
    coarse_dofs : int
        Coarsen until a level has at most this many unknowns; that level is solved by a sparse LU.
    pin_coarsest : bool
        Pin the coarsest level's free rigid modes by its own 3-2-1 support (the tangent is singular
        along them). False for an operator without rigid modes, e.g. an implicit step's
        ``K + c1 C + c0 M``, whose mass term makes it positive definite: pins would change it.
    degree : int
        Chebyshev degree of each pre- and post-smoothing sweep (applications of the level's stencil).
    smoothing_range : float
        The Chebyshev interval is ``[lambda_max / smoothing_range, 1.1 lambda_max]`` of ``D^-1 K``.
    cycle : {"auto", "W", "V", "F"}
        The cycle's shape (see the module docstring). W contracts the seed's slab 0.23 per cycle
        against the V-cycle's 0.36 for 1.18 times the work: the best rate per unit of work measured
        (docs/multigrid_bench.md, "Cheap levers"). ``auto`` (the default) takes W on hierarchies of
        :data:`AUTO_W_LEVELS` levels or more, where it saved a chord step per frame, and V below,
        where it saved none (:attr:`cycle_shape`).
    coarse_degree : int, optional
        Chebyshev degree on the levels below the fine one (default: ``degree``).
    coarse_smoothing_range : float, optional
        ``smoothing_range`` on the levels below the fine one (default: ``smoothing_range``).
    power_its : int
        Power iterations for ``lambda_max`` per level at :meth:`build`.
    """

    def __init__(self, tangent, *, clamped: np.ndarray | None = None, pins=None, rigid_basis=None,
                 precision: str = "f32", coarse_dofs: int = 20_000, smoother: str = "chebyshev",
                 sweeps: int = 2, degree: int = 4, smoothing_range: float = 20.0,
                 power_its: int = 12, pin_coarsest: bool = True, cycle: str = "auto",
                 coarse_degree: int | None = None, coarse_smoothing_range: float | None = None) -> None:
        if smoother not in SMOOTHERS:
            raise ConfigError(f"smoother must be one of {', '.join(SMOOTHERS)}, got {smoother!r}")
        if not (isinstance(sweeps, int) and sweeps >= 1):
            raise ConfigError(f"sweeps must be an integer >= 1, got {sweeps!r}")
        self.smoother = smoother
        self.sweeps = sweeps
        check_precision(precision)
        if not (isinstance(coarse_dofs, int) and coarse_dofs >= 3):
            raise ConfigError(f"coarse_dofs must be an integer >= 3, got {coarse_dofs!r}")
        self.tangent = tangent
        self.lattice = tangent.lat
        self.shape = tuple(self.lattice.shape)
        self.a = float(self.lattice.params.a)
        self.precision = precision
        self.dtype, self.np_dtype = dtypes(precision)
        self.set_cycle(cycle=cycle, degree=degree, smoothing_range=smoothing_range,
                       coarse_degree=coarse_degree, coarse_smoothing_range=coarse_smoothing_range)
        self.last_work = 0.0
        self.power_its = int(power_its)
        clamped = np.zeros(self.shape + (3,), bool) if clamped is None else np.asarray(clamped, bool)
        if clamped.shape != self.shape + (3,):
            raise ConfigError(f"clamped must have shape {self.shape + (3,)}, got {clamped.shape}")
        self.clamped = clamped
        self.pins = list(pins or [])
        self.rigid_basis = rigid_basis
        if self.pins and (rigid_basis is None or rigid_basis.shape[1] != len(self.pins)):
            raise ConfigError("pins need the matching rigid_basis (choose_pins's second result)")
        # levels: node positions per axis (fine indices) and clamp masks
        self.levels = []
        pos = [np.arange(n) for n in self.shape]
        mask = ~clamped
        while True:
            lv = _Level(tuple(len(p) for p in pos), mask, self.dtype, self.np_dtype)
            lv.pos = pos
            self.levels.append(lv)
            if 3 * lv.n_nodes <= coarse_dofs or max(lv.shape) <= 2:
                break
            maps = [axis_transfer(n) for n in lv.shape]
            inj = [self._inject(m) for m in maps]
            cpos = [p[i] for p, i in zip(pos, inj)]      # a coarse node sits on its injected fine node
            lv.transfer = [tuple(self._nd(v) for v in m[1:]) for m in maps]
            # a coarse dof is clamped where its fine node is (faces map onto faces)
            cmask = mask[np.ix_(*inj)]
            pos, mask = cpos, cmask
        self._lu = None
        self._coarse_pins = None
        self.pin_coarsest = bool(pin_coarsest)
        self._probe = ti.Vector.field(3, tangent.dtype, shape=self.shape)
        self._jv = ti.Vector.field(3, tangent.dtype, shape=self.shape)
        self._fine_in = ti.Vector.field(3, self.dtype, shape=self.shape)
        self.built = False
        self.build_time_s = 0.0
        log.debug("multigrid levels %s", [lv.shape for lv in self.levels])

    def set_cycle(self, *, cycle: str = "auto", degree: int = 4, smoothing_range: float = 20.0,
                  coarse_degree: int | None = None, coarse_smoothing_range: float | None = None,
                  two_grid_cycles: int | None = None) -> None:
        """Set the cycle's shape and smoothing (the constructor's parameters of those names); none of
        them changes the set-up, so a built multigrid is compared across them without rebuilding.

        ``two_grid_cycles`` (a diagnostic): the fine level's coarse correction is that many W-cycles
        on the second level from zero, i.e. nearly the exact coarse solve of a two-grid method, whose
        rate bounds what any cycle over this coarse space can reach (None: the cycle's own)."""
        if cycle not in CYCLES:
            raise ConfigError(f"cycle must be one of {', '.join(CYCLES)}, got {cycle!r}")
        for name, v, optional in (("degree", degree, False), ("coarse_degree", coarse_degree, True),
                                  ("two_grid_cycles", two_grid_cycles, True)):
            if not (optional and v is None) and not (isinstance(v, int) and not isinstance(v, bool)
                                                     and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        for name, v, optional in (("smoothing_range", smoothing_range, False),
                                  ("coarse_smoothing_range", coarse_smoothing_range, True)):
            if not (optional and v is None) and not (isinstance(v, (int, float))
                                                     and not isinstance(v, bool) and v > 1):
                raise ConfigError(f"{name} must be a number > 1, got {v!r}")
        self.cycle = cycle
        self.degree = int(degree)
        self.smoothing_range = float(smoothing_range)
        self.coarse_degree = int(degree if coarse_degree is None else coarse_degree)
        self.coarse_smoothing_range = float(smoothing_range if coarse_smoothing_range is None
                                            else coarse_smoothing_range)
        self.two_grid_cycles = two_grid_cycles

    @property
    def cycle_shape(self) -> str:
        """The cycle run: :attr:`cycle`, with ``auto`` resolved by the number of levels."""
        if self.cycle != "auto":
            return self.cycle
        return "W" if len(self.levels) >= AUTO_W_LEVELS else "V"

    # -- helpers ------------------------------------------------------------------------------------
    def _nd(self, arr):
        arr = np.ascontiguousarray(arr)
        if arr.dtype.kind == "i":
            out = ti.field(ti.i32, shape=arr.shape)
            out.from_numpy(arr.astype(np.int32))
        else:
            out = ti.field(self.dtype, shape=arr.shape)
            out.from_numpy(arr.astype(self.np_dtype))
        return out

    @staticmethod
    def _inject(maps):
        """Fine index of each coarse node along one axis (the fine node whose weight on it is 1)."""
        nc, pidx, pw = maps[0], maps[1], maps[2]
        out = np.zeros(nc, np.int64)
        for i in range(len(pidx)):
            if pw[i, 0] == 1.0:
                out[pidx[i, 0]] = i
        return out

    def _transfer(self, lv, xc, xf, add: bool):
        (p0, w0, _, _), (p1, w1, _, _), (p2, w2, _, _) = lv.transfer
        _k_transfer(xc, xf, p0, p1, p2, w0, w1, w2, lv.mask, int(add))

    def _restrict(self, lv, rf, bc, cmask):
        (_, _, r0, v0), (_, _, r1, v1), (_, _, r2, v2) = lv.transfer
        _k_transfer(rf, bc, r0, r1, r2, v0, v1, v2, cmask, 0)

    @property
    def level_shapes(self):
        return [lv.shape for lv in self.levels]

    # -- set-up -------------------------------------------------------------------------------------
    def build(self, positions: np.ndarray | None = None) -> float:
        """Set up every level for the tangent at the lattice's current state (``lattice.prime`` must
        have been called at that state). ``positions`` (m, ``(nx, ny, nz, 3)``): the current node
        positions for the rigid modes of the pins (default: the reference). Returns the wall time (s)."""
        t0 = time.perf_counter()
        fine = self.levels[0]
        for c0, c1, c2 in itertools.product(range(3), repeat=3):
            for comp in range(3):
                _k_probe(self._probe, c0, c1, c2, comp)
                self.tangent.apply(self._probe, self._jv)
                _k_extract(self._jv, fine.S, c0, c1, c2, comp, -1.0)
        self._finish_level(fine)
        for lv, cv in zip(self.levels[:-1], self.levels[1:]):
            e_c = cv.x
            for c0, c1, c2 in itertools.product(range(3), repeat=3):
                for comp in range(3):
                    _k_probe(e_c, c0, c1, c2, comp)
                    self._transfer(lv, e_c, lv.d, add=False)
                    _k_apply(lv.S, lv.d, lv.r)
                    self._restrict(lv, lv.r, cv.b, cv.mask)
                    _k_extract(cv.b, cv.S, c0, c1, c2, comp, 1.0)
            self._finish_level(cv)
        self._factor_coarsest()
        if self.pins:
            x = positions if positions is not None else self._reference()
            RN = rigid_modes(np.asarray(x, np.float64)) @ self.rigid_basis
            self._RN = RN
            self._RN_pins_inv = np.linalg.inv(RN[self.pins])
        self.built = True
        self.build_time_s = time.perf_counter() - t0
        log.debug("multigrid built in %.2f s, lambda_max %s", self.build_time_s,
                  [round(lv.lam, 3) for lv in self.levels[:-1]])
        return self.build_time_s

    def _reference(self):
        g = np.meshgrid(*[np.arange(n) * self.a for n in self.shape], indexing="ij")
        return np.stack(g, axis=-1)

    def _finish_level(self, lv):
        lv.dscale = _k_diag_mean(lv.S)
        if not (math.isfinite(lv.dscale) and lv.dscale > 0):
            raise FloatingPointError(f"multigrid level {lv.shape}: mean diagonal {lv.dscale!r} "
                                     "(tangent not positive there)")
        _k_constrain(lv.S, lv.mask, lv.dscale)
        _k_dinv(lv.S, lv.Dinv)
        if lv is self.levels[-1] or self.smoother != "chebyshev":
            return
        # lambda_max of D^-1 K by power iteration from a fixed pseudo-random start
        rng = np.random.default_rng(12345)
        v = (rng.standard_normal(lv.shape + (3,)) * lv.mask_np).astype(self.np_dtype)
        lam = 1.0
        for _ in range(self.power_its):
            nv = float(np.linalg.norm(v))
            lv.d.from_numpy((v / nv).astype(self.np_dtype))
            _k_apply(lv.S, lv.d, lv.r)
            _k_dinv_apply(lv.Dinv, lv.r, lv.x)
            v = lv.x.to_numpy()
            lam = float(np.linalg.norm(v))
        lv.lam = lam

    def _factor_coarsest(self):
        lv = self.levels[-1]
        S = lv.S.to_numpy().astype(np.float64)
        K = stencil_to_bsr(S).tocsr()
        # pin the free rigid modes of this level (its own 3-2-1 support)
        g = np.meshgrid(*[p * self.a for p in lv.pos], indexing="ij")
        x = np.stack(g, axis=-1)
        pins = choose_pins(x, lv.mask_np.reshape(lv.shape + (3,)) == 0)[0] if self.pin_coarsest else []
        self._coarse_pins = pins
        if pins:
            keep = np.ones(K.shape[0])
            keep[pins] = 0.0
            Dk = sp.diags(keep)
            K = (Dk @ K @ Dk + sp.diags(lv.dscale * (1.0 - keep))).tocsc()
        self._lu = spla.splu(K.tocsc(), permc_spec="MMD_AT_PLUS_A")

    # -- the cycle ----------------------------------------------------------------------------------
    def _smooth(self, lv):
        """One Chebyshev sweep on ``K x = b`` from the current ``x``, with ``r`` its residual on entry."""
        fine = lv is self.levels[0]
        degree = self.degree if fine else self.coarse_degree
        hi = 1.1 * lv.lam
        lo = hi / (self.smoothing_range if fine else self.coarse_smoothing_range)
        theta, delta = 0.5 * (hi + lo), 0.5 * (hi - lo)
        sigma = theta / delta
        rho = 1.0 / sigma
        _k_cheb_first(lv.Dinv, lv.r, lv.d, lv.x, 1.0 / theta)
        for _ in range(degree - 1):
            _k_sub_apply(lv.S, lv.d, lv.r)
            self._count(lv)
            rho_new = 1.0 / (2.0 * sigma - rho)
            _k_cheb_next(lv.Dinv, lv.r, lv.d, lv.x, rho_new * rho, 2.0 * rho_new / delta)
            rho = rho_new

    def _count(self, lv, n: int = 1) -> None:
        """Add ``n`` stencil applications on ``lv`` to :attr:`last_work` (fine-application units)."""
        self.last_work += n * lv.n_nodes / self.levels[0].n_nodes

    def _vcycle(self, l: int) -> None:
        """``levels[l].x`` = one cycle (of the shape ``cycle``) for ``levels[l].b`` from zero."""
        self._cycle(l, self.cycle_shape, zero=True)

    def _cycle(self, l: int, kind: str, zero: bool) -> None:
        """One cycle of shape ``kind`` for ``levels[l].b``, from zero or from the current ``x``."""
        lv = self.levels[l]
        if l == len(self.levels) - 1:
            b = lv.b.to_numpy().astype(np.float64).reshape(-1)
            if self._coarse_pins:
                b[self._coarse_pins] = 0.0
            lv.x.from_numpy(self._lu.solve(b).reshape(lv.shape + (3,)).astype(self.np_dtype))
            return
        gs = self.smoother == "gauss-seidel"
        if zero:
            lv.x.fill(0)
        if gs:
            self._gauss_seidel(lv, _PARITIES)
        else:
            if zero:
                lv.r.copy_from(lv.b)
            else:
                _k_residual(lv.S, lv.x, lv.b, lv.r)
                self._count(lv)
            self._smooth(lv)
        _k_residual(lv.S, lv.x, lv.b, lv.r)
        self._count(lv)
        cv = self.levels[l + 1]
        self._restrict(lv, lv.r, cv.b, cv.mask)
        if l == 0 and self.two_grid_cycles is not None:
            visits = ["W"] * self.two_grid_cycles
        else:
            visits = {"V": ["V"], "W": ["W", "W"], "F": ["F", "V"]}[kind]
        if l + 1 == len(self.levels) - 1:
            visits = visits[:1]                # the LU is exact: a second visit changes nothing
        for n, k in enumerate(visits):
            self._cycle(l + 1, k, zero=(n == 0))
        self._transfer(lv, cv.x, lv.x, add=True)
        if gs:
            self._gauss_seidel(lv, _PARITIES[::-1])
        else:
            _k_residual(lv.S, lv.x, lv.b, lv.r)
            self._count(lv)
            self._smooth(lv)

    def _gauss_seidel(self, lv, order):
        for _ in range(self.sweeps):
            for c in order:
                _k_gs_colour(lv.S, lv.Dinv, lv.b, lv.x, *c)
            self._count(lv)

    def _unpin(self, x: np.ndarray) -> np.ndarray:
        if self.pins:
            x = x - self._RN @ (self._RN_pins_inv @ x[self.pins])
            x[self.pins] = 0.0
        return x

    def solve(self, b: np.ndarray, cycles: int = 1) -> np.ndarray:
        """``cycles`` cycles (iterative refinement on the fine stencil) for ``K x = b``.

        ``b`` (N, ``(3 n_nodes,)`` or node-shaped): the right-hand side; its clamped components are
        ignored. Returns ``x`` (m, flat f64) with zero at the clamped dofs and the pins.
        :attr:`last_work` is then the solve's stencil applications in fine-level units."""
        if not self.built:
            raise RuntimeError("LatticeMultigrid.build() must run before solve()")
        fine = self.levels[0]
        b = np.asarray(b, np.float64).reshape(self.shape + (3,)) * (~self.clamped)
        if self.pins:
            # the part of b with a resultant or moment along a free rigid mode is what the pins carry:
            # add those reactions at the pins, so that the unpinned levels see a consistent system
            bf = b.reshape(-1)
            bf[self.pins] -= np.linalg.solve(self._RN[self.pins].T, self._RN.T @ bf)
        fine.b.from_numpy(b.astype(self.np_dtype))
        self.last_work = 0.0
        self._vcycle(0)
        x = fine.x.to_numpy().astype(np.float64)
        for _ in range(cycles - 1):
            self._fine_in.from_numpy(x.astype(self.np_dtype))
            _k_residual(fine.S, self._fine_in, fine.b, fine.r)
            self._count(fine)
            fine.b.copy_from(fine.r)
            self._vcycle(0)
            x = x + fine.x.to_numpy()
            fine.b.from_numpy(b.astype(self.np_dtype))
        return self._unpin(x.reshape(-1))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``K x`` with the fine stencil (clamped rows and columns Dirichlet), flat f64."""
        fine = self.levels[0]
        self._fine_in.from_numpy(np.asarray(x, np.float64).reshape(self.shape + (3,)).astype(self.np_dtype))
        _k_apply(fine.S, self._fine_in, fine.r)
        return fine.r.to_numpy().astype(np.float64).reshape(-1)

    def stencil(self, level: int = 0) -> np.ndarray:
        """The constrained stencil of a level, ``(nx, ny, nz, 27, 3, 3)`` (N/m), as numpy."""
        return self.levels[level].S.to_numpy()

    def contraction(self, cycles: int = 12, seed: int = 0) -> float:
        """Mean error contraction per cycle (of the shape ``cycle``) of the system the quasi-static
        solver solves (clamps and pins as Dirichlet), ``K_p x = 0`` from a random start: ``(|e_n| / |e_k|)^(1/(n-k))`` over
        the cycles after the first two (``k = 2``), a geometric mean of the asymptotic rate, the
        h-independence measure. Without pins the rigid component is removed from the error instead."""
        rng = np.random.default_rng(seed)
        e = (rng.standard_normal(self.shape + (3,)) * (~self.clamped)).reshape(-1)
        e = self._project_rigid(e)
        e[self.pins] = 0.0
        norms = []
        for _ in range(cycles):
            Ke = self.apply(e)                       # K_p e: e is zero at the pins and clamps
            Ke[self.pins] = 0.0
            e = self._project_rigid(e - self.solve(Ke, 1))
            norms.append(float(np.linalg.norm(e)))
        k = min(2, cycles - 1)
        return (norms[-1] / norms[k - 1]) ** (1.0 / (cycles - k)) if norms[k - 1] > 0 else 0.0

    def _project_rigid(self, e):
        """``e`` less its rigid component, where no pins fix the rigid modes (else ``e`` itself)."""
        if self.pins:
            return e
        g = np.meshgrid(*[np.arange(n) * self.a for n in self.shape], indexing="ij")
        Q, _ = np.linalg.qr(rigid_modes(np.stack(g, axis=-1)))
        return e - Q @ (Q.T @ e)
