"""A user's own tissue for the mechanics: the masked lattice (kept cubes, frozen nodes) and a fiber field.

References: the box itself (a mask equal to the box, and a sub-box mask against the smaller box, bit
for bit where the arithmetic is the same), the conservation laws of internal forces (zero resultant
and torque on a free body), the exact spectrum of the assembled operators (the Gershgorin bound is a
bound), the quasi-static solve against dynamic relaxation of the Taichi lattice, and an independent
continuum: linear elasticity by trilinear finite elements on the same voxels (tests/continuum_fem.py),
whose moduli are the lattice's continuum limit (springs: lambda = mu = k / a; the penalty adds p to
lambda, which gives the seed's E_v and nu_v).
"""
import numpy as np
import pytest

import continuum_fem as fem
from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.geometry import kept_cubes
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.quasistatic import QuasiStatic

P = LatticeParams.seed_slab()


def _l_mask(r: int = 1) -> np.ndarray:
    """An L-shaped block, 3 x 2 x 1 mm at a = 0.25 mm / r, without its 1.5 x 1 mm corner at (x+, y+)."""
    m = np.ones((12 * r + 1, 8 * r + 1, 4 * r + 1), bool)
    m[6 * r + 1:, 4 * r + 1:, :] = False
    return m


def _run(ti, shape, fibers, mask, u0, ta, fast, n=20, **kw):
    lat = Lattice(P, shape, fibers, active=True, fast=fast, mask=mask, serial=False, **kw)
    taf = ti.field(lat.dtype, shape=shape)
    taf.from_numpy(ta.astype(lat._np_dtype))
    lat.set_state(u0, None, taf)
    lat.step(0.5 * lat.stability()["dt_max"], taf, n=n)
    return lat.u.to_numpy()


@pytest.mark.parametrize("precision, fast", [("f32", True), ("f64", False)])
def test_a_mask_equal_to_the_box_is_the_box_bit_for_bit(precision, fast):
    from conftest import _init_taichi

    ti = _init_taichi(precision)
    shape = (8, 7, 6)
    rng = np.random.default_rng(1)
    ta = 0.05 * rng.random(shape)
    u0 = 1e-5 * rng.standard_normal(shape + (3,))
    a = _run(ti, shape, Fibers.rotating(), None, u0, ta, fast)
    b = _run(ti, shape, Fibers.rotating(), np.ones(shape, bool), u0, ta, fast)
    ti.reset()
    assert np.array_equal(a, b)


def test_a_mask_equal_to_the_box_is_the_box_quasistatic():
    shape = (8, 7, 6)
    ta = 0.05 * np.random.default_rng(2).random(shape)
    for solver in ("lu", "amg"):
        a = QuasiStatic(P, shape, Fibers.rotating(), linear_solver=solver)
        b = QuasiStatic(P, shape, Fibers.rotating(), linear_solver=solver, mask=np.ones(shape, bool))
        a.solve(ta)
        b.solve(ta)
        assert np.array_equal(a.u, b.u)


# the reference gather with -m slow: the default suite keeps the fast path, the scenes'
@pytest.mark.parametrize("fast", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_a_sub_box_mask_is_the_smaller_box(ti_f64, fast):
    """The tissue's nodes move as the smaller box's, bit for bit (the same sums: the kept cubes and
    multiplicities are the smaller box's), and the frozen nodes never move."""
    small, big = (8, 7, 6), (12, 10, 9)
    sl = (slice(2, 10), slice(1, 8), slice(3, 9))
    m = np.zeros(big, bool)
    m[sl] = True
    rng = np.random.default_rng(3)
    ta = 0.05 * rng.random(small)
    u0 = 1e-5 * rng.standard_normal(small + (3,))
    TA, U0 = np.zeros(big), np.zeros(big + (3,))
    TA[sl], U0[sl] = ta, u0
    a = _run(ti_f64, small, Fibers.uniform(0.3), None, u0, ta, fast)
    b = _run(ti_f64, big, Fibers.uniform(0.3), m, U0, TA, fast)
    assert np.array_equal(b[sl], a)
    assert not np.any(b[~m])
    qa = QuasiStatic(P, small, Fibers.uniform(0.3), linear_solver="lu", tol=1e-10)
    qb = QuasiStatic(P, big, Fibers.uniform(0.3), linear_solver="lu", tol=1e-10, mask=m)
    qa.solve(ta)
    qb.solve(TA)
    # the supports (pins) differ, so the iterates do: equal to the solve's tolerance
    assert np.abs(qb.u[sl] - qa.u).max() <= 1e-9 * np.abs(qa.u).max()
    assert not np.any(qb.u[~m])


def test_masked_forces_are_internal_and_frozen_nodes_feel_none(ti_f64):
    """On a tissue with holes and a notch, at a random displacement, the forces sum to zero and have no
    torque (free body), and a node of no kept cube gets no force (so it stays at rest)."""
    shape = (10, 9, 7)
    m = np.ones(shape, bool)
    m[6:, 5:, :] = False                 # notch
    m[3:5, 2:4, 2:5] = False             # a hole through the middle layers
    m[0, 8, 0] = False
    m[6:, 6, 3] = True                   # a fin one node thick into the notch: in no kept cube
    rng = np.random.default_rng(4)
    lat = Lattice(P, shape, Fibers.rotating(), active=True, mask=m, cube_tension=True, serial=False)
    live = lat.geometry.live_nodes()
    u = np.where(live[..., None], 2e-5 * rng.standard_normal(shape + (3,)), 0.0)
    v = np.where(live[..., None], 1e-3 * rng.standard_normal(shape + (3,)), 0.0)
    taf = ti_f64.field(ti_f64.f64, shape=lat.geometry.cshape)
    taf.from_numpy(0.1 * rng.random(lat.geometry.cshape))
    lat.set_state(u, v, taf)
    f = lat.forces(taf)
    scale = np.abs(f).max()
    x = lat.reference_positions() + u
    assert np.abs(f.reshape(-1, 3).sum(0)).max() < 1e-12 * scale * f.size
    torque = np.cross((x - x.reshape(-1, 3).mean(0)).reshape(-1, 3), f.reshape(-1, 3)).sum(0)
    assert np.abs(torque).max() < 1e-12 * scale * f.size * P.a * max(shape)
    assert not np.any(f[~live])
    assert np.any(~live & m)            # the fin's nodes: tissue, frozen
    lat.step(0.5 * lat.stability()["dt_max"], taf, n=50)
    assert not np.any(lat.u.to_numpy()[~live])


def test_the_stability_bound_bounds_the_masked_spectrum():
    """Gershgorin over the kept cubes: the largest eigenfrequency of M^-1 K (live nodes, exact,
    dense) is below omega_max, and the bound is not vacuous (within a factor 2, as on the box)."""
    import scipy.linalg as sla

    from emtaichi.mechanics.lattice import gershgorin_rates

    m = _l_mask(1)[:9, :7, :4]
    qs = QuasiStatic(P, m.shape, Fibers.uniform(0.0), active=False, mask=m)
    _, K = qs.assembly.evaluate(np.zeros(m.shape + (3,)), None, tangent=True)
    live = np.repeat(qs.geometry.live_nodes().reshape(-1), 3)
    Kd = K.toarray()[np.ix_(live, live)]
    mass = np.repeat(qs.mass.reshape(-1), 3)[live]
    lam = sla.eigh(Kd, np.diag(mass), eigvals_only=True)
    W, _ = gershgorin_rates(m.shape, P, damping=False, cube_mask=qs.geometry.cube_mask())
    assert np.sqrt(lam.max()) <= W
    assert W < 2.0 * np.sqrt(lam.max())


def test_l_shape_dynamic_relaxation_reaches_the_quasistatic_equilibrium(ti_f64):
    """Both paths on a clamped L under uniform tension: the fast Taichi step with a drag relaxes to the
    equilibrium the Newton solve finds (to the relaxation's residual, 1e-9 of the force scale)."""
    m = _l_mask(1)
    T = np.full(m.shape, 0.01)
    q = QuasiStatic(P, m.shape, Fibers.uniform(0.0), linear_solver="lu", mask=m, tol=1e-9,
                    clamp={"x-": "xyz"})
    q.solve(T)
    lat = Lattice(P, m.shape, Fibers.uniform(0.0), active=True, drag=True, mask=m, clamp={"x-": "xyz"})
    taf = ti_f64.field(ti_f64.f64, shape=m.shape)
    taf.from_numpy(T)
    lat.set_state(None, None, taf)
    r = lat.relax(tol=1e-9 * 0.01 * P.E * P.a ** 2, gamma=2e3, ta=taf, max_steps=100_000)
    assert r["converged"]
    assert np.abs(lat.u.to_numpy() - q.u).max() < 1e-6 * np.abs(q.u).max()


@pytest.mark.parametrize("p_over_E", [0.0, 3.0])
def test_l_shape_matches_a_continuum_fem_and_converges_to_it(p_over_E):
    """A clamped L-shaped block under a uniform active stress along x, its re-entrant corner a stress
    singularity: the lattice against the finite-element continuum on the same voxels (moduli mu = k / a,
    lambda = k / a + p), relative L2 difference of the displacement over the tissue. Two different
    discretisations of one continuum: the difference must be small at the coarse lattice (measured
    0.30 % without penalty, 0.96 % at p/E = 3; bound 2 %) and fall when both are refined (measured by
    2.9 and 2.8 times from a = 0.25 to 0.125 mm, and 1.7 and 1.9 times more to 0.083 mm; asserted: at
    least 2 times for the first halving)."""
    ta = 1e-3          # small: the lattice's geometric nonlinearity (1e-3 of the response) is negligible
    errs = []
    for r in (1, 2):
        a = 0.25e-3 / r
        lp = LatticeParams.from_moduli(P.E, 0.0, 1000.0, a, p_over_E)
        m = _l_mask(r)
        q = QuasiStatic(lp, m.shape, Fibers.uniform(0.0), mask=m, clamp={"x-": "xyz"}, linear_solver="lu",
                        tol=1e-10)
        q.solve(np.full(m.shape, ta))
        cubes = kept_cubes(m)
        uf = fem.solve(cubes, a, lp.k / a + lp.p, lp.k / a, np.full(cubes.shape, ta * lp.E))
        live = q.geometry.live_nodes()
        d = q.u - uf
        errs.append(float(np.sqrt((d[live] ** 2).sum() / (uf[live] ** 2).sum())))
    assert errs[0] < 0.02, errs
    assert errs[1] < errs[0] / 2.0, errs


def test_a_fiber_field_of_the_rotating_layers_is_the_layers(ti_f64):
    """Node angles of the rotating fibers' layers: each cube's fiber (the mean of its corners' tensors)
    is its layer's, so the step and the equilibrium are the layers' to round-off."""
    shape = (7, 6, 8)
    fib = Fibers.rotating()
    ang = np.broadcast_to(fib.layer_angles(shape[2])[None, None, :], shape).copy()
    rng = np.random.default_rng(5)
    ta = 0.05 * rng.random(shape)
    u0 = 1e-5 * rng.standard_normal(shape + (3,))
    for fast in (True, False):
        a = _run(ti_f64, shape, fib, None, u0, ta, fast)
        b = _run(ti_f64, shape, fib, None, u0, ta, fast, fiber_angles=ang)
        assert np.abs(a - b).max() < 1e-12 * np.abs(a).max()
    qa = QuasiStatic(P, shape, fib, linear_solver="lu", tol=1e-10)
    qb = QuasiStatic(P, shape, fib, linear_solver="lu", tol=1e-10, fiber_angles=ang)
    qa.solve(ta)
    qb.solve(ta)
    assert np.abs(qa.u - qb.u).max() < 1e-9 * np.abs(qa.u).max()


def test_bad_tissue_is_refused_in_one_line():
    shape = (8, 8, 6)
    sheet = np.zeros(shape, bool)
    sheet[:, :, 2] = True                                 # one node thick: no cube
    with pytest.raises(ConfigError, match="keeps no cube"):
        QuasiStatic(P, shape, Fibers.uniform(0.0), mask=sheet)
    hinge = np.zeros(shape, bool)
    hinge[:4, :4, :] = True
    hinge[3:, 3:, :] = True                               # two blocks sharing one column of nodes
    with pytest.raises(ConfigError, match=r"form 2 parts joined by no face \(of 80, 45 cubes\)"):
        QuasiStatic(P, shape, Fibers.uniform(0.0), mask=hinge)
    with pytest.raises(ConfigError, match="needs lu or amg"):
        QuasiStatic(P, shape, Fibers.uniform(0.0), mask=np.ones(shape, bool), linear_solver="mg")
    ang = np.zeros(shape)
    ang[2, 3, 1] = np.nan
    with pytest.raises(ConfigError, match="non-finite values on the tissue"):
        QuasiStatic(P, shape, Fibers.uniform(0.0), fiber_angles=ang)
    with pytest.raises(ConfigError, match="mask must have the lattice's shape"):
        QuasiStatic(P, shape, Fibers.uniform(0.0), mask=np.ones((8, 8, 5), bool))


# without a fiber field with -m slow: the default suite keeps the mask with a field (both switches)
@pytest.mark.parametrize("field", [pytest.param(False, marks=pytest.mark.slow), True])
def test_coupled_step_on_a_tissue_is_its_excitation_then_its_lattice(ti_f64, field):
    """The fused electromechanical step on an L-shaped tissue (and a fiber field turning through the
    wall) gives what the masked Excitation and the masked Lattice give stepped apart, with the tension
    interpolated in time (round-off); the excitation off the tissue stays at rest and the strain there
    is 0."""
    from emtaichi.coupled.electromechanics import ElectroMechanics
    from emtaichi.excitation.karma import Excitation
    from test_electromechanics import step_apart

    ti = ti_f64
    shape, dx, dt = (9, 8, 5), 3e-4, 1e-4
    m = np.ones(shape, bool)
    m[5:, 4:, :] = False
    fib = Fibers.rotating()
    ang = None
    if field:
        ang = np.broadcast_to(np.linspace(-1.0, 1.0, shape[2])[None, None, :] + 0.3 * np.arange(shape[0])
                              [:, None, None] / shape[0], shape).copy()
    em = ElectroMechanics(shape, dx, dt, precision="f64", fibers=fib, mask=m, fiber_angles=ang)
    rng = np.random.default_rng(6)
    x = np.arange(shape[0])[:, None, None] * np.ones(shape)
    U0, v0, Ta0 = 3.0 * (x < 3) * m, np.zeros(shape), 0.05 * rng.random(shape) * m
    em.ex.set_state(U0, v0, Ta0)
    em.start_mechanics("rest")
    ex = Excitation(shape, dx, params=em.karma, fibers=fib, precision="f64", mask=m, fiber_angles=ang)
    ex.set_state(U0, v0, Ta0)
    lat = Lattice(em.mech_params, shape, fib, precision="f64", active=True, drag=True, serial=True, mask=m,
                  fiber_angles=ang)
    ta = ti.field(ti.f64, shape=shape)
    ta.from_numpy(Ta0)
    lat.set_state(None, None, ta)
    step_apart(em, ex, lat, ta, dt, 4)
    u_ref = lat.u.to_numpy()
    assert np.abs(u_ref).max() > 1e-6
    assert np.abs(em.lat.u.to_numpy() - u_ref).max() <= 1e-12 * np.abs(u_ref).max()
    for name in ("U", "Ta"):
        a, b = getattr(em.ex, name).to_numpy(), getattr(ex, name).to_numpy()
        assert np.abs(a - b).max() <= 1e-14 * np.abs(b).max()
        assert not np.any(a[~m])
    ef = em.fiber_strain_nodes()
    assert not np.any(ef[~em.lat.geometry.live_nodes()]) and np.abs(ef).max() > 0
