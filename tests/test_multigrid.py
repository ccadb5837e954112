"""The Taichi multigrid of the quasi-static solver (emtaichi.mechanics.tangent, emtaichi.mechanics.multigrid): the
matrix-free Jacobian-vector product against finite differences of the lattice's own forces and against
the assembled tangent; the probed stencils against the tangent and the explicit Galerkin products
``P^T K P``; the V-cycle's contraction bounded and independent of the lattice size; multigrid equilibria
equal to the sparse-LU solver's (free and clamped, fibers x and rotating, f32 and f64, a coarse lattice);
an unreachable tension refused with ConvergenceError; the smoothed aggregation of the numpy
prototype ``scenes/bench_mg_coarse_space.py`` rigid, orthonormal and 27-point.

Boxes are small; ``coarse_dofs`` is lowered so that they still have two or three levels.
"""

import json

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest
import scipy.sparse as sp

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.multigrid import LatticeMultigrid, axis_transfer, stencil_to_bsr
from emtaichi.mechanics.quasistatic import ConvergenceError, QuasiStatic
from emtaichi.mechanics.tangent import LatticeTangent
from test_quasistatic import _smooth_ta  # the tests folder is on the path (no package)

RNG = np.random.default_rng(2024)
P = LatticeParams.seed_slab()


def _field(ti, values, dtype=None):
    f = ti.field(dtype or ti.f64, shape=values.shape)
    f.from_numpy(np.asarray(values))
    return f


def _vec_field(ti, values, dtype):
    f = ti.Vector.field(3, dtype, shape=values.shape[:3])
    f.from_numpy(values)
    return f


@pytest.mark.parametrize("penalty,active", [(False, False), (True, False), (True, True)])
def test_tangent_product_is_the_derivative_of_the_lattice_forces(ti_f64, penalty, active):
    """``J du`` at a random strained state (0.1 a displacements, random cube tension, rotating fibers)
    equals ``-K du`` of the assembled numpy tangent to round-off (1e-12 of its largest entry: the same
    terms in another order), and central differences of ``Lattice.forces`` (step 1e-6 of a: truncation
    ~1e-12, round-off ~1e-10 relative; 1e-7 allowed)."""
    ti = ti_f64
    shape = (5, 4, 3)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, penalty=penalty,
                  active=active, cube_tension=True, serial=False)
    tab = RNG.uniform(0, 0.15, (4, 3, 2))
    ta = _field(ti, tab) if active else None
    u = 0.1 * P.a * RNG.standard_normal(shape + (3,))
    v = RNG.standard_normal(shape + (3,))
    lat.set_state(u, None, ta)
    tg = LatticeTangent(lat)
    du = _vec_field(ti, v, ti.f64)
    out = ti.Vector.field(3, ti.f64, shape=shape)
    tg.apply(du, out)
    jv = out.to_numpy().reshape(-1)
    qs = QuasiStatic(P, shape, Fibers.rotating(), penalty=penalty, active=active)
    _, K = qs.evaluate(u, tab if active else None, tangent=True)
    ref = -(K @ v.reshape(-1))
    assert np.abs(jv - ref).max() < 1e-12 * np.abs(K.data).max() * np.abs(v).max() * 27
    h = 1e-6 * P.a
    lat.set_state(u + h * v, None, ta)
    fp = lat.forces(ta)
    lat.set_state(u - h * v, None, ta)
    fm = lat.forces(ta)
    fd = ((fp - fm) / (2 * h)).reshape(-1)
    assert np.abs(jv - fd).max() < 1e-7 * np.abs(fd).max()


def test_tangent_product_in_f32(ti_f32):
    """An f32 lattice's product agrees with the f64 tangent to f32 round-off (1e-5 of the largest
    component; the displacements and the product are stored in f32)."""
    ti = ti_f32
    shape = (5, 4, 3)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f32", damping=False, active=True,
                  cube_tension=True)
    tab = RNG.uniform(0, 0.15, (4, 3, 2))
    ta = _field(ti, tab.astype(np.float32), ti.f32)
    u = (0.1 * P.a * RNG.standard_normal(shape + (3,))).astype(np.float32)
    v = RNG.standard_normal(shape + (3,)).astype(np.float32)
    lat.set_state(u, None, ta)
    tg = LatticeTangent(lat)
    out = ti.Vector.field(3, ti.f32, shape=shape)
    tg.apply(_vec_field(ti, v, ti.f32), out)
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
    _, K = qs.evaluate(u.astype(np.float64), tab.astype(np.float32).astype(np.float64), tangent=True)
    ref = -(K @ v.reshape(-1).astype(np.float64))
    assert np.abs(out.to_numpy().reshape(-1) - ref).max() < 1e-5 * np.abs(ref).max()


def _prolongation(shape):
    """The explicit trilinear prolongation of :func:`axis_transfer` for node-major xyz dofs."""
    mats = []
    for n in shape:
        nc, pidx, pw, _, _ = axis_transfer(n)
        Pm = np.zeros((n, nc))
        for i in range(n):
            for a in range(2):
                Pm[i, pidx[i, a]] += pw[i, a]
        mats.append(Pm)
    Pn = np.kron(mats[0], np.kron(mats[1], mats[2]))
    return sp.csr_matrix(np.kron(Pn, np.eye(3))), tuple(m.shape[1] for m in mats)


def test_axis_transfer_reproduces_linear_fields_and_is_its_own_transpose():
    """Trilinear prolongation is exact for linear fields (so rigid modes stay in the coarse space), on
    even and odd cell counts, and the restriction tables are its transpose."""
    for n in (2, 3, 7, 8, 40):
        nc, pidx, pw, ridx, rw = axis_transfer(n)
        x_fine = np.arange(n, dtype=float)
        xc = np.zeros(nc)
        for i in range(n):
            if pw[i, 0] == 1.0:
                xc[pidx[i, 0]] = x_fine[i]
        interp = (pw * xc[pidx]).sum(1)
        assert np.allclose(interp, x_fine), n
        Pm = np.zeros((n, nc))
        for i in range(n):
            for a in range(2):
                Pm[i, pidx[i, a]] += pw[i, a]
        R = np.zeros((nc, n))
        for C in range(nc):
            for a in range(3):
                R[C, ridx[C, a]] += rw[C, a]
        assert np.array_equal(R, Pm.T), n
    assert axis_transfer(40)[0] == 21 and axis_transfer(41)[0] == 21 and axis_transfer(150)[0] == 76


def test_probed_stencils_are_the_tangent_and_its_galerkin_products(ti_f64):
    """Level 0 equals the assembled tangent with the clamped rows and columns Dirichlet (mean diagonal),
    level 1 equals ``P^T K P`` formed with the explicit prolongation (odd and even cell counts, a
    clamped face), both to round-off."""
    ti = ti_f64
    shape = (7, 6, 5)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                  cube_tension=True, serial=False)
    tab = RNG.uniform(0, 0.1, (6, 5, 4))
    ta = _field(ti, tab)
    u = 0.05 * P.a * RNG.standard_normal(shape + (3,))
    lat.set_state(u, None, ta)
    clamp = {"x-": "xyz", "y+": "z"}
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, clamp=clamp)
    mg = LatticeMultigrid(LatticeTangent(lat), clamped=qs._clamped, precision="f64", coarse_dofs=30)
    assert len(mg.levels) >= 3
    mg.build()
    _, K = qs.evaluate(u, tab, tangent=True)
    K = K.toarray()
    free = (~qs._clamped).reshape(-1).astype(float)
    ds = np.mean(np.diag(K))
    K0 = free[:, None] * K * free[None, :] + np.diag(ds * (1 - free))
    S0 = stencil_to_bsr(mg.stencil(0)).toarray()
    assert np.abs(S0 - K0).max() < 1e-12 * np.abs(K0).max()
    Pm, cshape = _prolongation(shape)
    assert cshape == mg.levels[1].shape
    fc = mg.levels[1].mask.to_numpy().reshape(-1)
    Pm = Pm.toarray() * fc[None, :]
    K1 = Pm.T @ (free[:, None] * K0 * free[None, :]) @ Pm
    K1 = K1 + np.diag(np.mean(np.diag(K1)) * (1 - fc))
    S1 = stencil_to_bsr(mg.stencil(1)).toarray()
    assert np.abs(S1 - K1).max() < 1e-11 * np.abs(K1).max()


# f64 with -m slow: the default suite keeps f32, the multigrid's default precision
@pytest.mark.parametrize("precision", ["f32", pytest.param("f64", marks=pytest.mark.slow)])
def test_vcycle_contraction_is_bounded_and_independent_of_the_size(ti_f64, precision):
    """One V-cycle contracts the error of the pinned ``K x = 0`` (the tangent at rest) by at most 0.4 at 9^3
    and 17^3 nodes (three and four levels, the coarsest 3^3 solved exactly), and the two rates differ by
    less than 0.1: the rate does not grow as the lattice is refined. Measured: 0.22 to 0.26, f32 and
    f64 alike (the f32 stencil's rounding is far below one cycle's contraction)."""
    ti = ti_f64
    rates = []
    for n in (9, 17):
        shape = (n, n, n)
        lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                      cube_tension=True, serial=False)
        ta = _field(ti, np.zeros((n - 1,) * 3))     # at rest: the null space is exactly rigid
        lat.set_state(None, None, ta)
        qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
        mg = LatticeMultigrid(LatticeTangent(lat), pins=qs._pins, rigid_basis=qs._rigid_basis,
                              precision=precision, coarse_dofs=100, cycle="V")
        assert mg.level_shapes[-1] == (3, 3, 3)
        mg.build()
        rates.append(mg.contraction(10))
    assert max(rates) < 0.4, rates
    assert abs(rates[0] - rates[1]) < 0.1, rates


CASES = {
    "free rotating f32": dict(fibers=Fibers.rotating(), mg_precision="f32"),
    "free fibers x f64": dict(fibers=Fibers.uniform(0.0), mg_precision="f64"),
    "rollers stretched f32": dict(fibers=Fibers.rotating(), mg_precision="f32",
                                  clamp={"x-": "x", "x+": "x"}, stretch=0.02),
    "coarse lattice (2a) f32": dict(fibers=Fibers.rotating(), mg_precision="f32", coarse=True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_multigrid_equilibria_equal_the_sparse_lu_solver(ti_f32, case):
    """Two frames of a rotating tension pattern (Ta up to 0.08, strains of a few per cent): the multigrid
    solver reaches the sparse-LU solver's equilibria. Both converge to 1e-9 of the force scale, which
    bounds their displacement difference by about 1e-9 scale / k (~1e-8 of max |u|); 1e-6 is allowed.
    The coarse case is a lattice 2a apart fed a cube-indexed tension (as ``mech_coarsen = 2`` does)."""
    kw = dict(CASES[case])
    fibers = kw.pop("fibers")
    clamp = kw.pop("clamp", None)
    stretch = kw.pop("stretch", 0.0)
    coarse = kw.pop("coarse", False)
    params = LatticeParams.seed_slab(a=2 * P.a) if coarse else P
    shape = (9, 8, 7)
    frames = [_smooth_ta(shape, 0.08, phase=0.5 * f) for f in range(2)]
    if coarse:  # cube-indexed: each cube's mean over its corners
        frames = [sum(t[i:i + 8, j:j + 7, k:k + 6] for i in (0, 1) for j in (0, 1) for k in (0, 1)) / 8
                  for t in frames]
    sols = {}
    for solver in ("lu", "mg"):
        qs = QuasiStatic(params, shape, fibers, active=True, clamp=clamp, tol=1e-9, linear_solver=solver,
                         mg_coarse_dofs=200, **kw)
        if clamp:
            qs.set_boundary("x+", (stretch * (shape[0] - 1) * params.a, 0.0, 0.0))
        sols[solver] = []
        for ta in frames:
            info = qs.solve(ta)
            assert info.residual < 1e-9
            sols[solver].append(qs.u.copy())
        if solver == "mg":
            assert len(qs._mg.levels) >= 2
    for u_mg, u_lu in zip(sols["mg"], sols["lu"]):
        assert np.abs(u_mg - u_lu).max() < 1e-6 * np.abs(u_lu).max(), case


def test_unreachable_tension_is_a_convergence_error(ti_f32):
    """A tension far beyond what the lattice carries (Ta = 3, cubes collapse along the fibers) ends in
    ConvergenceError saying by how much, not in a non-finite state."""
    shape = (7, 6, 5)
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-6, linear_solver="mg",
                     mg_coarse_dofs=100, max_steps=6)
    with pytest.raises(ConvergenceError, match="tolerance|cannot carry"):
        qs.solve(np.full(shape, 3.0))
    assert np.all(np.isfinite(qs.u))


def test_quasistatic_scroll_cube_quick_has_the_same_filaments_with_either_solver(tmp_path, monkeypatch):
    """``scroll_cube --quick`` in the quasi-static mode, its frames solved by the multigrid (two levels:
    the quick mechanics lattice of 12 x 12 x 3 nodes is coarsened below 400 unknowns) and by the sparse
    LU: both solve every frame to the same tolerance (1e-4 of the force scale, E_f within about 5e-5 of
    the exact equilibrium), so the analysis sees the same fields to that level and finds the same
    mechanical filaments, paired and unpaired, in every frame."""
    from emtaichi.apps.registry import find_scene

    init = QuasiStatic.__init__

    def small_coarse(self, *a, **kw):
        kw.setdefault("mg_coarse_dofs", 400)
        init(self, *a, **kw)

    monkeypatch.setattr(QuasiStatic, "__init__", small_coarse)
    scene = find_scene("scroll_cube")
    runs = {}
    for solver in ("mg", "lu"):
        res = scene.execute(tmp_path / solver, quick=True,
                            overrides={"mechanics_mode": "quasistatic", "qs_solver": solver})
        runs[solver] = json.loads(res.json.read_text())
    cost = runs["mg"]["cost"]
    assert cost["quasistatic_solver"] == "mg" and len(cost["multigrid_levels"]) == 2
    assert runs["lu"]["cost"]["quasistatic_solver"] == "lu"
    fm, fl = runs["mg"]["filaments"], runs["lu"]["filaments"]
    assert fm["elec_per_frame"] == fl["elec_per_frame"]
    assert fm["mech_paired_per_frame"] == fl["mech_paired_per_frame"]
    assert fm["mech_unpaired_per_frame"] == fl["mech_unpaired_per_frame"]


def test_multigrid_on_a_gpu_matches_the_cpu_when_present():
    """The same source on a GPU backend (CUDA or Vulkan), when this machine has one: the probed
    stencil and two V-cycles agree with the CPU's to f32 round-off (sums in another order; 1e-4 of the
    largest value allowed). Skipped where there is none (CI runs on the CPU)."""
    import taichi as ti

    gpus = [a for a in ("cuda", "vulkan") if ti.lang.misc.is_arch_supported(getattr(ti, a))]
    if not gpus:
        pytest.skip("no GPU backend (CUDA, Vulkan) on this machine")
    shape = (9, 8, 7)
    b = np.random.default_rng(3).standard_normal(3 * int(np.prod(shape)))
    out = {}
    for arch in (gpus[0], "cpu"):
        _init_taichi("f32", arch=arch, log_level="error")     # the fixtures' initialisation on each arch
        lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                      cube_tension=True, serial=False)
        ta = ti.field(ti.f64, shape=tuple(n - 1 for n in shape))
        ta.fill(0.05)
        lat.set_state(None, None, ta)
        qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
        mg = LatticeMultigrid(LatticeTangent(lat), pins=qs._pins, rigid_basis=qs._rigid_basis,
                              coarse_dofs=200)
        mg.build()
        out[arch] = (mg.stencil(0).astype(np.float64), mg.solve(b, 2))
        del mg, lat, ta
        ti.reset()
    for g, c in zip(out[gpus[0]], out["cpu"]):
        assert np.abs(g - c).max() <= 1e-4 * np.abs(c).max()


def test_scene_stops_with_one_line_when_a_frame_cannot_converge(tmp_path, monkeypatch, capsys):
    """A quasi-static solve that cannot reach its tolerance (here: one chord step allowed) ends the
    scene with exit status 1 and one line naming ConvergenceError and by how much, no traceback; the
    record written so far is kept, marked incomplete, its summary saying why."""
    import h5py

    from emtaichi.apps.registry import find_scene

    init = QuasiStatic.__init__

    def one_step(self, *a, **kw):
        kw["max_steps"] = 1
        init(self, *a, **kw)

    monkeypatch.setattr(QuasiStatic, "__init__", one_step)
    out = tmp_path / "out"
    code = find_scene("scroll_cube").main(["--quick", "--out", str(out), "--no-rerun", "--set",
                                           "mechanics_mode=quasistatic"], exit=False)
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback" not in err
    last = [ln for ln in err.strip().splitlines() if "ConvergenceError" in ln]
    assert len(last) == 1 and "times the tolerance" in last[0]
    with h5py.File(out / "scroll_cube.h5") as f:
        assert not f.attrs["complete"]
    summary = json.loads((out / "scroll_cube.json").read_text())
    assert summary["complete"] is False and "ConvergenceError" in summary["error"]


def _pinned_reference(qs, b):
    """The pinned system's solution by a direct solve of the assembled tangent at rest (scipy): zero at
    the pins, ``(K x)_f = b_f`` on every other dof. Independent of the multigrid's levels and cycle."""
    import scipy.sparse.linalg as spla

    _, K = qs.evaluate(np.zeros(qs.shape + (3,)), np.zeros(tuple(n - 1 for n in qs.shape)), tangent=True)
    K = K.tocsr()
    free = np.ones(K.shape[0], bool)
    free[qs._pins] = False
    x = np.zeros(K.shape[0])
    x[free] = spla.spsolve(K[free][:, free].tocsc(), b[free])
    return x


@pytest.mark.parametrize("shape,smoother,cycles", [
    ((10, 10, 10), "chebyshev", 30),        # 9 cells per axis: odd, as the scenes' 39 and 149
    ((16, 14, 3), "chebyshev", 120),        # a thin plate: z stops coarsening at 2 nodes
    pytest.param((10, 10, 10), "gauss-seidel", 30, marks=pytest.mark.slow),
])
def test_vcycles_converge_to_the_direct_solution_on_odd_counts_and_a_thin_plate(ti_f64, shape, smoother,
                                                                                 cycles):
    """Repeated V-cycles on ``K x = b`` (a random right-hand side, the tangent at rest, pinned 3-2-1)
    reach the direct solution of the assembled pinned system to 1e-6 of its largest component: in 30
    cycles on the odd box (a contraction below 0.63 per cycle; measured 0.3), in 120 on the plate (below
    0.89; measured 0.84: the multigrid's known weakness, its coarse levels are one or two cubes thick
    and trilinear cubes lock in bending, so the plate's soft bending modes are corrected too little;
    coarsening only in plane did not help, 0.88). A coarse level that does not represent the fine one
    at all stalls at 1, which this fails. The levels really are uneven: an odd count's last coarse cell
    is one fine cell wide, the plate's z levels stop at 2 nodes."""
    ti = ti_f64
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                  cube_tension=True, serial=False)
    lat.set_state(None, None, _field(ti, np.zeros(tuple(n - 1 for n in shape))))
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
    mg = LatticeMultigrid(LatticeTangent(lat), pins=qs._pins, rigid_basis=qs._rigid_basis,
                          precision="f64", coarse_dofs=60, smoother=smoother, cycle="V")
    shapes = mg.level_shapes
    assert len(shapes) >= 3, shapes
    if shape[2] == 3:
        assert shapes[1][2] == 2 and shapes[-1][2] == 2, shapes
    else:
        assert shapes[1] == (6, 6, 6), shapes          # 9 cells: 4 of 2a and a last one of a
    mg.build()
    b = np.random.default_rng(7).standard_normal(3 * int(np.prod(shape)))
    ref = _pinned_reference(qs, b)
    x = mg.solve(b, cycles=cycles)
    assert np.abs(x - ref).max() < 1e-6 * np.abs(ref).max()


def test_a_tangent_that_is_not_positive_is_refused_at_build(ti_f64):
    """A lattice crushed to a tenth of its size (springs only): every spring's geometric term
    ``k (1 - L/l)`` is -9 k, so the tangent's diagonal, ``k (3 - 2 L/l)`` per spring, is negative; the
    build refuses it, naming the level and its mean diagonal, instead of smoothing with a negative
    inverse."""
    ti = ti_f64
    shape = (5, 5, 5)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, penalty=False,
                  active=False, serial=False)
    X = np.stack(np.meshgrid(*[np.arange(n) * P.a for n in shape], indexing="ij"), -1)
    lat.set_state(-0.9 * X, None, None)
    lat.prime(None)
    mg = LatticeMultigrid(LatticeTangent(lat), precision="f64", coarse_dofs=60)
    with pytest.raises(FloatingPointError, match=r"level \(5, 5, 5\): mean diagonal -"):
        mg.build()


def _coarse_space_bench():
    """``scenes/bench_mg_coarse_space.py`` (the numpy two-grid prototype) as a module."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "_bench_mg_coarse_space", Path(__file__).resolve().parents[1] / "scenes" / "bench_mg_coarse_space.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_prototype_aggregation_is_rigid_orthonormal_and_keeps_27_point_coarse_stencils():
    """The smoothed aggregation of the prototype whose rates docs/multigrid_bench.md reports (the
    negative result of issue 29, item 2): on a thin plate 14 x 11 x 3 with aggregates 3, 3, 3, 5 and
    3, 3, 5 wide (the remainders) and the 3-2-1 pins removed, the tentative prolongation ``T`` has
    orthonormal columns, reproduces the 6 rigid modes exactly (least squares residual at round-off),
    and the Galerkin operator of ``P_s = (I - w D^-1 K) T`` couples only aggregates at most one apart
    per axis (27-point, 6x6 blocks; here 9-point in plane, the plate being one aggregate thick), with
    all 9 present at the interior aggregates."""
    import scipy.sparse.linalg as spla

    from emtaichi.mechanics.supports import rigid_modes

    B = _coarse_space_bench()
    shape = (14, 11, 3)
    A, _, free = B.pinned_system(shape)
    assert [b - a for a, b in B.axis_aggregates(14)] == [3, 3, 3, 5]
    assert [b - a for a, b in B.axis_aggregates(11)] == [3, 3, 5]
    assert B.axis_aggregates(3) == [(0, 3)]
    T = B.tentative(shape, free, rigid_modes)
    cshape = (4, 3, 1)
    assert T.shape == (int(free.sum()), 6 * int(np.prod(cshape)))
    np.testing.assert_allclose((T.T @ T).toarray(), np.eye(T.shape[1]), atol=1e-13)
    X = np.stack(np.meshgrid(*[np.arange(n) * P.a for n in shape], indexing="ij"), -1)
    R = rigid_modes(X)[free]
    coef = T.T @ R                        # T orthonormal: the least-squares coefficients
    assert np.linalg.norm(T @ coef - R) <= 1e-12 * np.linalg.norm(R)
    # P_s with the nodal block-diagonal inverse (the pinned dofs removed: blocks 1 to 3 wide)
    rows, cols, vals = [], [], []
    for d, Ai in B.local_solvers(shape, free, A, "node"):
        rows += np.repeat(d, len(d)).tolist()
        cols += np.tile(d, len(d)).tolist()
        vals += Ai.reshape(-1).tolist()
    Dinv = sp.csr_matrix((vals, (rows, cols)), shape=A.shape)
    lam = float(np.max(np.abs(spla.eigs(Dinv @ A, k=1, which="LM", return_eigenvectors=False))))
    Ps = T - (4.0 / (3.0 * lam)) * (Dinv @ (A @ T))
    Ac = (Ps.T @ A @ Ps).tocoo()
    big = np.abs(Ac.data) > 1e-12 * np.abs(Ac.data).max()
    ci = np.array(np.unravel_index(Ac.row[big] // 6, cshape))
    cj = np.array(np.unravel_index(Ac.col[big] // 6, cshape))
    assert np.abs(ci - cj).max() == 1
    # the interior aggregates (1, 1, 0) and (2, 1, 0) see all 9 in-plane neighbours (one aggregate thick)
    for centre in ((1, 1, 0), (2, 1, 0)):
        at = np.all(ci == np.array(centre)[:, None], axis=0)
        assert len({tuple(o) for o in (cj[:, at] - np.array(centre)[:, None]).T}) == 9


def _plate_multigrid(ti, coarse_dofs, **kw):
    shape = (16, 14, 3)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                  cube_tension=True, serial=False)
    lat.set_state(None, None, _field(ti, np.zeros(tuple(n - 1 for n in shape))))
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
    mg = LatticeMultigrid(LatticeTangent(lat), pins=qs._pins, rigid_basis=qs._rigid_basis,
                          precision="f64", coarse_dofs=coarse_dofs, **kw)
    mg.build()
    return mg, lat, qs


@pytest.mark.slow       # two multigrids of their own kernels: 80 s at load 8 (compiles, mostly)
def test_w_and_f_cycles_count_their_work_and_reach_the_two_grid_solution(ti_f64):
    """On the thin plate's four levels (16x14x3 > 9x8x2 > 5x5x2 > 3x3x2 LU): (1) the counted work of
    a cycle is the analytic count, 2 degree stencil applications per visit of a smoothed level (a
    visit from a non-zero start one more), weighted by its nodes over the fine level's: V visits the
    levels 1, 1, 1 times, W 1, 2, 4 (the level above the LU once per visit of its parent), F 1, 2, 3;
    (2) the two-grid diagnostic (the coarse correction by k W-cycles on level 1) converges, as k
    grows, to one cycle of the two-level multigrid whose level 1 is the LU (the same coarse space: the
    difference contracts like the W-cycle, measured 0.67 per cycle, so 40 cycles leave below 1e-5);
    (3) W- and F-cycles reach the direct solution (contraction below 0.79 per cycle; measured 0.67 and
    0.69 against the V-cycle's 0.84: tests above)."""
    ti = ti_f64
    mg, lat, qs = _plate_multigrid(ti, 60)
    assert mg.level_shapes == [(16, 14, 3), (9, 8, 2), (5, 5, 2), (3, 3, 2)]
    r1, r2 = 144 / 672, 50 / 672
    b = np.random.default_rng(3).standard_normal(3 * 672)
    for cycle, (v1, v2, extra1, extra2) in {"V": (1, 1, 0, 0), "W": (2, 4, 1, 2),
                                             "F": (2, 3, 1, 1)}.items():
        for degree, coarse in ((4, None), (3, 8)):
            mg.set_cycle(cycle=cycle, degree=degree, coarse_degree=coarse)
            mg.solve(b, 1)
            cd = degree if coarse is None else coarse
            want = 2 * degree + r1 * (2 * cd * v1 + extra1) + r2 * (2 * cd * v2 + extra2)
            assert mg.last_work == pytest.approx(want, rel=1e-12), (cycle, degree, coarse)
    mg2, _, _ = _plate_multigrid(ti, 500)
    assert mg2.level_shapes == [(16, 14, 3), (9, 8, 2)]
    # cycle="auto" (the default): W on four levels or more, V below (AUTO_W_LEVELS)
    mg.set_cycle(cycle="auto")
    assert (mg.cycle_shape, mg2.cycle_shape) == ("W", "V")
    x2 = mg2.solve(b, 1)
    errs = []
    for k in (5, 10, 20, 40):
        mg.set_cycle(two_grid_cycles=k)
        errs.append(np.linalg.norm(mg.solve(b, 1) - x2) / np.linalg.norm(x2))
    assert all(e1 < 0.5 * e0 for e0, e1 in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-5, errs
    ref = _pinned_reference(qs, b)
    for cycle in ("W", "F"):
        mg.set_cycle(cycle=cycle)
        x = mg.solve(b, cycles=60)
        assert np.abs(x - ref).max() < 1e-6 * np.abs(ref).max(), cycle
    with pytest.raises(ConfigError, match="cycle must be one of auto, V, W, F, got 'X'"):
        mg.set_cycle(cycle="X")
    with pytest.raises(ConfigError, match="coarse_degree must be an integer >= 1, got 0"):
        mg.set_cycle(coarse_degree=0)
    with pytest.raises(ConfigError, match="coarse_smoothing_range must be a number > 1, got 1"):
        mg.set_cycle(coarse_smoothing_range=1)
