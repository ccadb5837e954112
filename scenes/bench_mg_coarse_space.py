"""bench_mg_coarse_space: which part of the multigrid limits its rate, the smoother or the coarse space?

A numpy/scipy prototype (no Taichi) on small lattices: the two-grid method of the lattice's tangent at rest
(the seed's material, rotating fibers, pinned 3-2-1 as the quasi-static solver pins it), with an exact
coarse solve, so the rate measured is the smoother's and the coarse space's alone. Compared, each with the
Galerkin coarse operator ``P^T K P``:

- ``cheb4-jacobi``: Chebyshev of degree 4 over the nodal 3x3 blocks, before and after (the Taichi
  multigrid's default; about 8 fine-stencil applications per cycle);
- ``mult-cube``: symmetric multiplicative Schwarz over the 8-node cubes (24 unknowns, exact local solves),
  a forward sweep before, a backward one after (about 32 applications: every node's row is recomputed
  once per cube that holds it, 8, per sweep);
- ``mult-vertex``: the same over the vertex patches (the 27 nodes around each node, 81 unknowns: the
  patch smoother of the robust-multigrid literature; about 108 applications);
- ``cheb2-add-cube`` / ``cheb2-add-vertex``: Chebyshev of degree 2 over the additive Schwarz of those
  patches;
- ``cheb4 + smoothed P``: the nodal Chebyshev smoother with the trilinear prolongation smoothed once by
  damped block Jacobi, ``P_s = (I - w D^-1 K) P`` (smoothed aggregation's step, ``w = 4 / (3 lambda_max)``):
  an energy-minimising coarse space, whose Galerkin operator is no longer a 27-point stencil;
- ``SA rigid``: smoothed aggregation proper (the structured form that keeps 27-point coarse stencils):
  aggregates of 3 consecutive nodes per axis (the last one of an axis takes the 4 or 5 nodes a count
  that is not a multiple of 3 leaves; an axis of fewer than 6 nodes is one aggregate), the 6 rigid-body
  modes of each aggregate (translations, rotations about its centroid) orthonormalised on its free dofs
  as the tentative prolongation ``T`` (6 coarse unknowns per aggregate), smoothed once,
  ``P_s = (I - w D^-1 K) T``, with the same ``w``. Every aggregate is at least 3 nodes wide, so a
  smoothed aggregate reaches only its neighbours' and ``P_s^T K P_s`` is 27-point with 6x6 blocks;
- ``SA tentative``: the same ``T`` unsmoothed (piecewise rigid coarse functions);
- ``SA affine``: the same with the 12 affine modes per aggregate (``u = t + G (x - x_c)``, the rigid
  ones plus the 6 strains; 12 unknowns per aggregate, about as many coarse unknowns as the trilinear
  ``P``), smoothed once.

The coarse unknowns of each space are printed too (``n_c ...``). ``--columns sa`` runs only the nodal
Chebyshev columns (trilinear, smoothed trilinear, the three aggregations), which is cheap enough for
lattices up to 8000 nodes; ``--degree`` and ``--smoothing-range`` set that Chebyshev smoother;
``--aggregate-width 2`` makes the aggregates 2 nodes wide (a diagnostic: the coarsening ratio against
the modes; the smoothed coarse operator is then 125-point). The column names keep ``cheb4`` whatever
``--degree``.

Prints a markdown table of the contraction per cycle (geometric mean over cycles 5 to 14 from a random
error) and writes ``OUT/bench_mg_coarse_space.json``.

    python scenes/bench_mg_coarse_space.py [--shapes 9x9x9,16x14x3] [--columns all|sa] [--degree 4]
        [--smoothing-range 20] [--aggregate-width 3] [--out DIR]
"""

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.multigrid import axis_transfer
from emtaichi.mechanics.quasistatic import QuasiStatic
from emtaichi.mechanics.supports import rigid_modes

P = LatticeParams.seed_slab()


def pinned_system(shape):
    """The pinned tangent at rest ``A`` (free dofs), the trilinear prolongation onto them, ``free``."""
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, linear_solver="lu")
    _, K = qs.evaluate(np.zeros(shape + (3,)), np.zeros(tuple(n - 1 for n in shape)), tangent=True)
    K = K.tocsr()
    free = np.ones(K.shape[0], bool)
    free[qs._pins] = False
    mats = []
    for n in shape:                       # node order: x slowest, as the record's arrays
        nc, pidx, pw, _, _ = axis_transfer(n)
        M = np.zeros((n, nc))
        for i in range(n):
            for a in range(2):
                M[i, pidx[i, a]] += pw[i, a]
        mats.append(sp.csr_matrix(M))
    Pm = sp.kron(sp.kron(sp.kron(mats[0], mats[1]), mats[2]), sp.eye(3)).tocsr()
    return K[free][:, free].tocsr(), Pm[free].tocsr(), free


def axis_aggregates(n, width=3):
    """``(start, stop)`` of the aggregates along an axis of ``n`` nodes: ``width`` consecutive nodes
    each, the last one taking the remainder (with width 3: 4 or 5 nodes); fewer than ``2 width`` nodes
    are one aggregate."""
    if n < 2 * width:
        return [(0, n)]
    starts = list(range(0, width * (n // width), width)) + [n]
    return list(zip(starts[:-1], starts[1:]))


def affine_modes(x):
    """The 12 affine modes ``u = t + G (x - x_c)`` at positions ``x`` ``(..., 3)``, as the columns of a
    ``(3 n_nodes, 12)`` array (translations first, then ``G``'s entries row by row)."""
    xc = (x - x.reshape(-1, 3).mean(0)).reshape(-1, 3)
    R = np.zeros((xc.shape[0], 3, 12))
    for d in range(3):
        R[:, d, d] = 1.0
        R[:, d, 3 + 3 * d:6 + 3 * d] = xc
    return R.reshape(-1, 12)


def tentative(shape, free, modes, width=3):
    """The tentative aggregation prolongation onto the free dofs: per aggregate, the near-null modes
    ``modes(x_aggregate)`` restricted to its free dofs and orthonormalised (the Q of a QR)."""
    X = np.stack(np.meshgrid(*[np.arange(n) * P.a for n in shape], indexing="ij"), -1).reshape(-1, 3)
    fmap = -np.ones(len(free), int)
    fmap[free] = np.arange(free.sum())
    idx = np.arange(int(np.prod(shape))).reshape(shape)
    rows, cols, vals = [], [], []
    nc = 0
    for (x0, x1), (y0, y1), (z0, z1) in itertools.product(*[axis_aggregates(n, width) for n in shape]):
        nodes = idx[x0:x1, y0:y1, z0:z1].reshape(-1)
        d = fmap[(3 * nodes[:, None] + np.arange(3)).reshape(-1)]
        B = modes(X[nodes])[d >= 0]
        Q = np.linalg.qr(B)[0]
        r, c = np.nonzero(np.ones_like(Q))
        rows.append(d[d >= 0][r])
        cols.append(nc + c)
        vals.append(Q[r, c])
        nc += Q.shape[1]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(int(free.sum()), nc))


def patches(shape, kind):
    nx, ny, nz = shape
    if kind == "node":
        return [[I] for I in itertools.product(range(nx), range(ny), range(nz))]
    if kind == "cube":
        return [[(i + a, j + b, k + c) for a, b, c in itertools.product((0, 1), repeat=3)]
                for i, j, k in itertools.product(range(nx - 1), range(ny - 1), range(nz - 1))]
    return [[(i + a, j + b, k + c) for a, b, c in itertools.product((-1, 0, 1), repeat=3)
             if 0 <= i + a < nx and 0 <= j + b < ny and 0 <= k + c < nz]
            for i, j, k in itertools.product(range(nx), range(ny), range(nz))]


def local_solvers(shape, free, A, kind):
    """(free dof indices, inverse of A on them) per patch."""
    fmap = -np.ones(len(free), int)
    fmap[free] = np.arange(free.sum())
    out = []
    for patch in patches(shape, kind):
        d = fmap[[3 * np.ravel_multi_index(I, shape) + c for I in patch for c in range(3)]]
        d = d[d >= 0]
        out.append((d, np.linalg.inv(A[d][:, d].toarray())))
    return out


def additive(blocks, r):
    z = np.zeros_like(r)
    for d, Ai in blocks:
        z[d] += Ai @ r[d]
    return z


def multiplicative(A, blocks, x, b, reverse):
    x = x.copy()
    for d, Ai in (reversed(blocks) if reverse else blocks):
        x[d] += Ai @ (b[d] - A[d] @ x)
    return x


def lam_max(A, Minv, n, its=30):
    v = np.random.default_rng(1).standard_normal(n)
    lam = 1.0
    for _ in range(its):
        v = Minv(A @ (v / np.linalg.norm(v)))
        lam = np.linalg.norm(v)
    return lam


def chebyshev(A, Minv, lam, degree, x, b, smoothing_range=20.0):
    """As the Taichi multigrid's smoother: degree ``degree`` in ``Minv A`` on [lam/20, 1.1 lam]."""
    hi = 1.1 * lam
    lo = hi / smoothing_range
    theta, delta = 0.5 * (hi + lo), 0.5 * (hi - lo)
    sigma = theta / delta
    rho = 1.0 / sigma
    r = b - A @ x
    d = Minv(r) / theta
    x = x + d
    for _ in range(degree - 1):
        r = r - A @ d
        rho_new = 1.0 / (2.0 * sigma - rho)
        d = rho_new * rho * d + 2.0 * rho_new / delta * Minv(r)
        x = x + d
        rho = rho_new
    return x


def contraction(A, Pc, pre, post, cycles=14, skip=4):
    """Mean error contraction of the two-grid cycle on ``A e = 0`` from a random error."""
    lu = spla.splu((Pc.T @ A @ Pc).tocsc())
    e = np.random.default_rng(0).standard_normal(A.shape[0])
    zero = np.zeros_like(e)
    norms = []
    for _ in range(cycles):
        e = pre(e, zero)
        e = e + Pc @ lu.solve(Pc.T @ (-(A @ e)))
        e = post(e, zero)
        norms.append(np.linalg.norm(e))
    return float((norms[-1] / norms[skip - 1]) ** (1.0 / (cycles - skip)))


def bench(shape, columns="all", degree=4, smoothing_range=20.0, width=3):
    A, Pt, free = pinned_system(shape)
    n = A.shape[0]
    nodal = local_solvers(shape, free, A, "node")
    Mn = lambda r: additive(nodal, r)                         # noqa: E731
    lam = lam_max(A, Mn, n)
    cheb4 = lambda x, b: chebyshev(A, Mn, lam, degree, x, b, smoothing_range)   # noqa: E731
    row = {"cheb4-jacobi": contraction(A, Pt, cheb4, cheb4)}
    for kind in ("cube", "vertex") if columns == "all" else ():
        blocks = local_solvers(shape, free, A, kind)
        row[f"mult-{kind}"] = contraction(A, Pt, lambda x, b, bl=blocks: multiplicative(A, bl, x, b, False),
                                          lambda x, b, bl=blocks: multiplicative(A, bl, x, b, True))
        Ma = lambda r, bl=blocks: additive(bl, r)             # noqa: E731
        la = lam_max(A, Ma, n)
        c2 = lambda x, b, Ma=Ma, la=la: chebyshev(A, Ma, la, 2, x, b)   # noqa: E731
        row[f"cheb2-add-{kind}"] = contraction(A, Pt, c2, c2)
    rows, cols, vals = [], [], []
    for d, Ai in nodal:
        for a, c in itertools.product(range(len(d)), repeat=2):
            rows.append(d[a])
            cols.append(d[c])
            vals.append(Ai[a, c])
    Dinv = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    smooth = lambda T: (T - (4.0 / (3.0 * lam)) * (Dinv @ (A @ T))).tocsr()   # noqa: E731
    Ps = smooth(Pt)
    row["cheb4 + smoothed P"] = contraction(A, Ps, cheb4, cheb4)
    row["smoothed P nonzeros / trilinear"] = Ps.nnz / Pt.nnz
    T = tentative(shape, free, rigid_modes, width)
    row["SA rigid"] = contraction(A, smooth(T), cheb4, cheb4)
    row["SA tentative"] = contraction(A, T, cheb4, cheb4)
    Ta = tentative(shape, free, affine_modes, width)
    row["SA affine"] = contraction(A, smooth(Ta), cheb4, cheb4)
    row["n_c trilinear"] = Pt.shape[1]
    row["n_c SA rigid"] = T.shape[1]
    row["n_c SA affine"] = Ta.shape[1]
    return row


def _fmt(v):
    return str(v) if isinstance(v, (int, np.integer)) else f"{v:.3f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="9x9x9,16x14x3", help="comma list of NXxNYxNZ node counts")
    ap.add_argument("--columns", choices=("all", "sa"), default="all",
                    help="all: every smoother; sa: the nodal Chebyshev with the trilinear, smoothed "
                         "trilinear and aggregation coarse spaces only (cheaper)")
    ap.add_argument("--degree", type=int, default=4, help="degree of the nodal Chebyshev smoother")
    ap.add_argument("--smoothing-range", type=float, default=20.0,
                    help="its interval is [lambda_max / range, 1.1 lambda_max]")
    ap.add_argument("--aggregate-width", type=int, default=3, choices=(2, 3),
                    help="nodes per aggregate and axis (3: 27-point coarse stencils; 2: a diagnostic, "
                         "whose smoothed coarse operator couples aggregates two apart)")
    ap.add_argument("--out", default="fields", help="folder of bench_mg_coarse_space.json")
    args = ap.parse_args(argv)
    cap = 4000 if args.columns == "all" else 8000
    try:
        shapes = [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",")]
        if any(len(s) != 3 or min(s) < 3 or np.prod(s) > cap for s in shapes):
            raise ValueError
    except ValueError:
        print(f"--shapes: {args.shapes!r} is not a list of NXxNYxNZ, each axis >= 3 and at most {cap} "
              f"nodes in all (with --columns {args.columns})", file=sys.stderr)
        return 2
    if args.degree < 1 or args.smoothing_range <= 1:
        print(f"--degree {args.degree} / --smoothing-range {args.smoothing_range}: need a degree >= 1 "
              "and a range > 1", file=sys.stderr)
        return 2
    rows = {}
    for s in shapes:
        name = "x".join(map(str, s))
        rows[name] = bench(s, args.columns, args.degree, args.smoothing_range, args.aggregate_width)
        print(f"{s}: " + ", ".join(f"{k} {_fmt(v)}" for k, v in rows[name].items()), flush=True)
    keys = list(next(iter(rows.values())))
    print("\n| lattice | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(_fmt(r[k]) for k in keys) + " |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = {k: {c: (int(v) if isinstance(v, (int, np.integer)) else float(v)) for c, v in r.items()}
            for k, r in rows.items()}
    (out / "bench_mg_coarse_space.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
