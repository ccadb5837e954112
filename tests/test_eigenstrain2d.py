"""2D plane-stress eigenstrain solver: exact solutions, convergence order, Eshelby, spectrum, solvers."""

import math

import numpy as np
import pytest

from emtaichi.plane2d import patterns
from emtaichi.plane2d.eigenstrain import (PlaneStressSolver, SolverError, assemble_operator, eigenstrain,
                                    lame, rigid_body_modes, choose_solver)
from emtaichi.core.fibers import Fibers

NU = 0.4


def centres(n, L):
    x = patterns.cell_centres(n, L)
    return np.meshgrid(x, x, indexing="ij")


@pytest.mark.parametrize("method", ["amg", "lu"])
@pytest.mark.parametrize("fibers", [Fibers.iso(), Fibers.uniform(0.0), Fibers.uniform(math.radians(30))])
def test_uniform_Ta_free_gives_eigenstrain_and_zero_stress(method, fibers):
    # A uniform eigenstrain is compatible: u = eps_star . x is linear, exact in Q1, stress-free.
    # Tolerance: rtol = 1e-10 on the residual, condition number ~ n^2 ~ 1e3 -> errors << 1e-8 * Ta.
    n, Ta0 = 24, 0.12
    s = PlaneStressSolver(n, 3.0, NU, fibers, "free", method, rtol=1e-10)
    Ta = np.full((n, n), Ta0)
    r = s.solve(Ta)
    exx, eyy, exy = eigenstrain(Ta0, fibers, NU)
    for got, want in ((r.eps_xx, exx), (r.eps_yy, eyy), (r.eps_xy, exy)):
        np.testing.assert_allclose(got, want, atol=1e-9 * Ta0)
    for comp in s.stress(r, Ta):
        assert np.max(np.abs(comp)) < 1e-9 * Ta0
    # sign conventions: a free fiber shortens by exactly Ta; contracted tissue has negative strain
    if fibers.kind == "iso":
        np.testing.assert_allclose(s.fiber_strain(r), -2 * Ta0, atol=1e-9 * Ta0)
    else:
        np.testing.assert_allclose(s.fiber_strain(r), -Ta0, atol=1e-9 * Ta0)
    # the free gauge: zero mean displacement and zero mean rotation
    ux, uy = s.nodal
    assert abs(ux.mean()) < 1e-12 and abs(uy.mean()) < 1e-12


def test_eigenstrain_gives_uniaxial_active_stress_along_fiber():
    # C : eps_star = -E Ta f f (docs/model.md, section 2), checked component by component
    lam, mu = lame(NU)
    a = 0.7
    f = np.array([math.cos(a), math.sin(a)])
    exx, eyy, exy = eigenstrain(0.1, Fibers.uniform(a), NU)
    e = np.array([[exx, exy], [exy, eyy]])
    sig = lam * np.trace(e) * np.eye(2) + 2 * mu * e
    np.testing.assert_allclose(sig, -0.1 * np.outer(f, f), atol=1e-15)


def test_free_operator_has_exactly_three_zero_modes():
    n, L = 8, 3.0
    A = assemble_operator(n, L, NU, bc="free").toarray()
    assert np.array_equal(A, A.T)
    w = np.linalg.eigvalsh(A)
    wmax = w[-1]
    # round-off of a dense eigensolver on a matrix of norm wmax: ~ 1e-15 wmax; the first genuine
    # mode (the lowest bending mode of an 8x8 plate) is a few percent of wmax
    assert np.all(np.abs(w[:3]) < 1e-12 * wmax)
    assert w[3] > 1e-3 * wmax
    # and the zero modes are the rigid-body modes (no hourglass / checkerboard mode)
    B = rigid_body_modes(n, L)
    assert np.max(np.abs(A @ B)) < 1e-12 * wmax
    # fixed: SPD
    Af = assemble_operator(n, L, NU, bc="fixed").toarray()
    assert np.linalg.eigvalsh(Af)[0] > 1e-3 * np.linalg.eigvalsh(Af)[-1]


def test_manufactured_solution_second_order():
    # u = grad psi, psi = p(x) p(y), p(s) = (1 - s^2)^2 on [-1, 1]^2: u = 0 on the edges (fixed).
    # div C:eps(u) = (lam + 2 mu) grad lap psi, div C:eps_star = -2 (lam + mu) grad Ta, so
    # Ta = -(lam + 2 mu) / (2 (lam + mu)) lap psi makes u the exact equilibrium under eps_star = -Ta I.
    lam, mu = lame(NU)
    p = lambda s: (1 - s * s) ** 2
    dp = lambda s: -4 * s * (1 - s * s)
    ddp = lambda s: 12 * s * s - 4
    errs = []
    ns = (16, 32, 64)
    for n in ns:
        X, Y = centres(n, 2.0)
        Ta = -(lam + 2 * mu) / (2 * (lam + mu)) * (ddp(X) * p(Y) + p(X) * ddp(Y))
        r = PlaneStressSolver(n, 2.0, NU, Fibers.iso(), "fixed", "lu", rtol=1e-12).solve(Ta)
        e2 = ((r.eps_xx - ddp(X) * p(Y)) ** 2 + (r.eps_yy - p(X) * ddp(Y)) ** 2
              + 2 * (r.eps_xy - dp(X) * dp(Y)) ** 2)
        errs.append(math.sqrt(e2.mean()))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders >= 1.8), (errs, orders)


def test_eshelby_circular_inclusion():
    # Plane-stress Eshelby: a circular inclusion with eigenstrain -Ta I in an infinite plate strains
    # uniformly by -Ta (1 + nu) / 2 per axis. R = L/10 in a free square: the finite plate adds
    # about (1 - nu)/(1 + nu) (R / (L/2))^2 = 1.7 % (exact for a circular plate), under the 3 % bound.
    n, L, Ta0 = 160, 3.0, 0.1
    X, Y = centres(n, L)
    r = np.hypot(X, Y)
    R = L / 10
    s = PlaneStressSolver(n, L, NU, Fibers.iso(), "free", "lu").solve(np.where(r < R, Ta0, 0.0))
    want = -Ta0 * (1 + NU) / 2
    inside = r < R / 2           # away from the stair-cased interface (R = 16 cells)
    for comp in (s.eps_xx, s.eps_yy):
        assert comp[inside].mean() == pytest.approx(want, rel=0.03)
        assert comp[inside].std() < 0.01 * abs(want)          # uniform inside
    assert np.max(np.abs(s.eps_xy[inside])) < 0.01 * abs(want)


def test_plane_wave_fibers_x_fixed_has_zero_strain():
    # Ta(y) along x-fibers: the active stress -E Ta(y) e_x e_x is divergence-free and u = 0 fits
    # the fixed edges, so the strain vanishes (the load is exactly zero on the interior nodes).
    n = 48
    X, Y = centres(n, 3.0)
    Ta = patterns.Ta(X, Y, 0.3, "plane", "x", L=3.0)
    fixed = PlaneStressSolver(n, 3.0, NU, Fibers.uniform(0.0), "fixed", "amg").solve(Ta)
    for comp in fixed:
        assert np.max(np.abs(comp)) < 1e-12
    # not vacuous: with free edges the same wave strains the tissue (the seed's wave break)
    free = PlaneStressSolver(n, 3.0, NU, Fibers.uniform(0.0), "free", "amg").solve(Ta)
    assert np.max(np.abs(free.eps_xx)) > 0.05


@pytest.mark.parametrize("bc", ["free", "fixed"])
def test_amg_agrees_with_direct(bc):
    n = 40
    X, Y = centres(n, 3.0)
    fib = Fibers.uniform(math.radians(20))
    Ta = patterns.Ta(X, Y, 0.1, "spiral", fib)
    amg = PlaneStressSolver(n, 3.0, NU, fib, bc, "amg", rtol=1e-12)
    lu = PlaneStressSolver(n, 3.0, NU, fib, bc, "lu", rtol=1e-12)
    ra, rl = amg.solve(Ta), lu.solve(Ta)
    # both at residual 1e-12 and cond ~ 1e3-1e4: agreement far better than the 1e-8 asked for
    for a, b in zip(ra, rl):
        assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(b))
    assert amg.last.iterations > 0 and amg.last.residual <= 1e-12


def test_warm_start_reuses_hierarchy_and_saves_iterations(monkeypatch):
    """The AMG hierarchy is built once per solver (pyamg's setup runs once for three frames, the
    preconditioner object is the same), and starting from the previous frame's solution takes fewer
    CG iterations than a cold start of the same frame, to the same residual."""
    import pyamg

    built = []
    real = pyamg.smoothed_aggregation_solver

    def counting(*args, **kw):
        built.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(pyamg, "smoothed_aggregation_solver", counting)
    n = 48
    X, Y = centres(n, 3.0)
    fib = Fibers.uniform(0.0)
    s = PlaneStressSolver(n, 3.0, NU, fib, "free", "amg")
    ml = s._ml
    its = []
    for f in range(3):
        s.solve(patterns.Ta(X, Y, f / 64, "spiral", fib))
        its.append(s.last.iterations)
        assert s.last.residual <= 1e-8
    assert len(built) == 1 and s._ml is ml
    cold = PlaneStressSolver(n, 3.0, NU, fib, "free", "amg", warm_start=False)
    cold.solve(patterns.Ta(X, Y, 2 / 64, "spiral", fib))
    assert len(built) == 2
    assert cold.last.residual <= 1e-8
    assert its[-1] < cold.last.iterations, (its, cold.last.iterations)


def test_unreached_tolerance_raises_with_the_residual():
    n = 32
    X, Y = centres(n, 3.0)
    s = PlaneStressSolver(n, 3.0, NU, Fibers.iso(), "free", "amg", rtol=1e-14, maxiter=2)
    with pytest.raises(SolverError, match="above rtol 1.0e-14 by a factor"):
        s.solve(patterns.Ta(X, Y, 0.0, "target"))


def test_bad_arguments():
    with pytest.raises(ValueError, match="bc must be"):
        PlaneStressSolver(8, bc="clamped")
    with pytest.raises(ValueError, match="solver must be"):
        PlaneStressSolver(8, solver="gmres")
    s = PlaneStressSolver(8, solver="lu")
    with pytest.raises(ValueError, match="shape"):
        s.solve(np.zeros((9, 9)))
    assert choose_solver(1280) == "amg"          # LU factors of 1280 cells do not fit (bench)
    assert choose_solver(80) == "lu"
