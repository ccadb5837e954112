"""Mass-spring lattice: conservation laws, objectivity, the seed's analytic moduli, energy behaviour of
the integrator, active contraction, large compression, the step bound, determinism and f32 precision.

Lattices are small (a few hundred nodes): every property tested here is local or, for the bar, exact for
any bar length (roller ends make the linear state affine, see test_bar_small_strain).
"""

import math

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice_numpy import corner_jacobians

RNG = np.random.default_rng(1234)


def _lattice_mod():
    from emtaichi.mechanics import lattice

    return lattice


def _ta_field(ti, shape, values, dtype=None):
    f = ti.field(dtype or ti.f64, shape=shape)
    f.from_numpy(np.asarray(values, dtype=np.float64 if (dtype or ti.f64) == ti.f64 else np.float32))
    return f


def test_forces_match_per_cube_reference_and_balance(ti_f64):
    """Per-node gather == the seed's per-cube construction (numpy, independent code), with springs,
    dampers, penalty and active forces on random states; total force and torque vanish."""
    L = _lattice_mod()
    from emtaichi.mechanics.lattice_numpy import forces

    P = L.LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = L.Lattice(P, shape, Fibers.rotating(), active=True)
    ta_np = RNG.uniform(0, 0.15, shape)
    ta = _ta_field(ti_f64, shape, ta_np)
    u = 0.1 * P.a * RNG.standard_normal(shape + (3,))
    v = 0.01 * RNG.standard_normal(shape + (3,))
    lat.set_state(u, v, ta)
    F = lat.forces(ta)
    Fn = forces(u, v, P.k, P.c, P.p, P.a, E_act=P.E, ta=ta_np, fiber_xi=lat.fiber_xi.to_numpy(),
                fiber_scale=lat.fiber_scale.to_numpy())
    fmax = np.abs(F).max()
    # same arithmetic in a different order: agreement to a few hundred ulps of the largest force
    assert np.abs(F - Fn).max() < 1e-13 * fmax * 10
    # forces computed at kick == forces() of the same state
    assert np.allclose(lat.internal_force(), F, rtol=0, atol=1e-13 * fmax * 10)
    # all forces internal: sum and torque zero to round-off (N terms of size fmax, eps 2.2e-16)
    n = lat.n_nodes
    assert np.abs(F.reshape(-1, 3).sum(0)).max() < 50 * n * 2.2e-16 * fmax
    x = lat.reference_positions() + u
    tq = np.cross(x, F).reshape(-1, 3).sum(0)
    assert np.abs(tq).max() < 50 * n * 2.2e-16 * fmax * np.abs(x).max()


def test_force_balance_f32(ti_f32):
    """Total force and torque vanish in f32 too (tolerance: N terms, f32 eps 1.2e-7)."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = L.Lattice(P, shape, Fibers.uniform(0.5), active=True)
    ta = _ta_field(ti_f32, shape, RNG.uniform(0, 0.15, shape), ti_f32.f32)
    u = 0.1 * P.a * RNG.standard_normal(shape + (3,))
    lat.set_state(u, 0.01 * RNG.standard_normal(shape + (3,)), ta)
    F = lat.forces(ta).astype(np.float64)
    fmax = np.abs(F).max()
    assert np.abs(F.reshape(-1, 3).sum(0)).max() < 50 * lat.n_nodes * 1.2e-7 * fmax
    x = lat.reference_positions() + lat.u.to_numpy()
    tq = np.cross(x, F).reshape(-1, 3).sum(0)
    assert np.abs(tq).max() < 50 * lat.n_nodes * 1.2e-7 * fmax * np.abs(x).max()


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_rigid_motion_gives_zero_force_and_objectivity(ti_any):
    """Rigid translation and a finite rigid rotation (40 degrees, with the rigid velocity field) give
    zero force; with Ta the force rotates with the body (F(R x) = R F(x))."""
    ti, prec = ti_any
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = L.Lattice(P, shape, Fibers.rotating(), active=True)
    dt_ = ti.f32 if prec == "f32" else ti.f64
    zero = _ta_field(ti, shape, np.zeros(shape), dt_)
    X = lat.reference_positions()
    eps = 1.2e-7 if prec == "f32" else 2.2e-16
    scale = P.k * P.a  # force of a unit strain on one spring
    # f32: u of size ~5a is rounded to eps |u|, a strain noise ~ 10 eps per spring
    tol = 1e3 * eps * scale
    lat.set_state(np.broadcast_to([3.0 * P.a, -7.0 * P.a, 2.0 * P.a], X.shape), None, zero)
    assert np.abs(lat.forces(zero)).max() < tol
    R = _rotation([1.0, 2.0, 0.5], math.radians(40))
    c = X.reshape(-1, 3).mean(0)
    u_rot = (X - c) @ R.T + c - X
    omega = np.array([0.3, -0.2, 0.5]) * 100.0
    v_rot = np.cross(omega, X + u_rot - c)
    lat.set_state(u_rot, v_rot, zero)
    assert np.abs(lat.forces(zero)).max() < tol
    # objectivity with active tension and a deformation
    ta = _ta_field(ti, shape, RNG.uniform(0, 0.15, shape), dt_)
    u_def = 0.05 * P.a * RNG.standard_normal(X.shape)
    lat.set_state(u_def, None, ta)
    F0 = lat.forces(ta).astype(np.float64)
    x_def = X + u_def
    lat.set_state((x_def - c) @ R.T + c - X, None, ta)
    F1 = lat.forces(ta).astype(np.float64)
    assert np.abs(F1 - F0 @ R.T).max() < 1e3 * eps * max(scale, np.abs(F0).max())


@pytest.mark.parametrize("p_over_E", [0.0, 3.0])
def test_bar_small_strain_matches_seed_moduli(ti_f64, p_over_E):
    """E and nu at 0.1 % strain within 2 % of the analytic E_v, nu_v at p/E = 0 and the seed's 3.

    A short bar (8 x 4 x 4) suffices: with roller ends the linear quasi-static state is affine (uniform
    uniaxial stress), an exact equilibrium of the lattice whatever its length (the 60 x 6 x 6 bar of
    the seed gives the same digits; see scenes/msm_bar.py). The 0.1 % strain adds a geometric
    nonlinearity of order 1e-3."""
    L = _lattice_mod()
    from emtaichi.experiments.characterize import bar_lattice, bar_tension

    P = L.LatticeParams.seed_bar(p_over_E=p_over_E).replace(c=0.0)
    lat = bar_lattice(P, (8, 4, 4))
    r = bar_tension(lat, 1e-3)
    assert r["converged"] and r["residual_rel"] < 1e-6
    assert r["youngs_modulus"] == pytest.approx(P.E_v, rel=0.02)
    assert r["poisson_ratio"] == pytest.approx(P.nu_v, rel=0.02)
    assert r["poisson_ratio_z"] == pytest.approx(P.nu_v, rel=0.02)
    # the analytic values themselves: nu = 17/38 at p = 15 k / (2 a)
    if p_over_E == 3.0:
        assert P.nu_v == pytest.approx(17 / 38, rel=1e-12)
        assert P.p == pytest.approx(15 * P.k / (2 * P.a), rel=1e-12)


def test_large_compression_stays_stable(ti_f64):
    """15 % compression of the bar (p/E = 3), applied dynamically by a quarter-sine ramp with heavy
    damping, and then quasi-statically by relaxation: every field finite, no inverted cube (all 8 corner Jacobians of
    every cube positive), stress compressive."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_bar(p_over_E=3.0)
    shape = (10, 4, 4)
    lat = L.Lattice(P, shape, damping=True, penalty=True, drag=True,
                    clamp={"x-": "x", "x+": "x"})
    Lx = (shape[0] - 1) * P.a
    P = P.replace(c=P.c / 10)  # D_e / (C a) = 10: heavily damped, yet 10x the seed bar's step
    ramp_t = 5 * Lx / P.C  # 5 transit times of an elastic wave
    omega = math.pi / (2 * ramp_t)
    lat.set_boundary("x-", u1=(0.075 * Lx, 0, 0), omega=omega)
    lat.set_boundary("x+", u1=(-0.075 * Lx, 0, 0), omega=omega)
    lat.set_state()
    dt = 0.9 * lat.stability()["dt_max"]
    nsteps = int(ramp_t / dt)
    lat.step(dt, n=nsteps)
    x = lat.reference_positions() + lat.u.to_numpy()
    assert np.all(np.isfinite(lat.u.to_numpy())) and np.all(np.isfinite(lat.v.to_numpy()))
    assert corner_jacobians(x).min() > 0
    from emtaichi.experiments.characterize import bar_tension

    qs = lat.__class__(P, shape, damping=False, drag=True, clamp={"x-": "x", "x+": "x"})
    r = bar_tension(qs, -0.15)
    assert r["converged"] and r["residual_rel"] < 1e-6 and r["stress"] < 0
    # force balance of the relaxed bar (a conservation law, independent of the model): the two end
    # reactions cancel, and no net force acts across the free lateral faces, to the residual
    scale = P.E_v * 0.15 * P.a ** 2
    fxp, fxm = qs.face_force("x+"), qs.face_force("x-")
    assert np.abs(fxp + fxm).max() < 1e-6 * scale * qs.shape[1] * qs.shape[2]
    for face in ("y-", "y+", "z-", "z+"):
        assert np.abs(qs.face_force(face)[1:]).max() < 1e-6 * scale * qs.shape[0] * qs.shape[2]
    # the square cross-section contracts (expands) the same in y and z (the lattice's symmetry)
    assert r["poisson_ratio_z"] == pytest.approx(r["poisson_ratio"], rel=1e-5)


def _vibrating(L, shape, P, damping, amp=1e-3, seed=7):
    lat = L.Lattice(P, shape, damping=damping, penalty=P.p > 0)
    rng = np.random.default_rng(seed)
    lat.set_state(amp * P.a * rng.standard_normal(shape + (3,)), None)
    return lat


@pytest.mark.parametrize("p_over_E", [0.0, 3.0])
def test_undamped_energy_bounded_over_1e4_steps(ti_f64, p_over_E):
    """Without damping the energy of a freely vibrating lattice stays within the velocity-Verlet bound
    over 10^4 steps and does not drift.

    For a linear mode velocity Verlet conserves ``v^2 + w^2 (1 - (h w)^2/4) x^2`` exactly, so the
    energy deviates from its initial value by at most ``2 (h w)^2/4 / (1 - (h w)^2/4)`` relative, with
    ``w <= omega_max`` (Gershgorin). At h = 0.2 dt_max, ``h omega_max <= 0.4``: bound 8.3 %. The
    amplitude (1e-3 a) keeps the lattice linear (the seed's penalty force is conservative to that
    order). Sampled every 100 steps."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab(p_over_E=p_over_E)
    lat = _vibrating(L, (6, 5, 4), P, damping=False)
    b = lat.stability()
    h = 0.2 * b["dt_max"]
    hw = h * b["omega_max"]
    bound = 2 * (hw ** 2 / 4) / (1 - hw ** 2 / 4)
    E0 = lat.energy()["total"]
    es = []
    for _ in range(100):
        lat.step(h, n=100)
        es.append(lat.energy()["total"])
    es = np.array(es)
    assert np.all(np.isfinite(es))
    assert np.all(np.abs(es - E0) <= bound * E0)
    # no drift: the second half's mean equals the first half's within a tenth of the bound
    assert abs(es[50:].mean() - es[:50].mean()) < 0.1 * bound * E0


def test_damped_energy_decreases_monotonically(ti_f64):
    """With the seed's damping the total energy never increases from one step to the next."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    lat = _vibrating(L, (6, 5, 4), P, damping=True)
    h = 0.5 * lat.stability()["dt_max"]
    es = [lat.energy()["total"]]
    for _ in range(300):
        lat.step(h, n=1)
        es.append(lat.energy()["total"])
    d = np.diff(es)
    assert np.all(d <= 1e-12 * es[0])
    assert es[-1] < 0.5 * es[0]


def test_integrator_second_order_with_damping(ti_f64):
    """Step halving: the error at a fixed time falls by 4 per halving with damping on (second order)."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = _vibrating(L, shape, P, damping=True, amp=1e-2)
    u0 = lat.u.to_numpy()
    h0 = 0.5 * lat.stability()["dt_max"]
    res = []
    for m in (1, 2, 4, 8):
        lat.set_state(u0, None)
        lat.t = 0.0
        lat.step(h0 / m, n=64 * m)
        res.append(lat.u.to_numpy())
    e1 = np.abs(res[0] - res[3]).max()
    e2 = np.abs(res[1] - res[3]).max()
    e3 = np.abs(res[2] - res[3]).max()
    # Richardson against the finest run: ratios (e1/e2, e2/e3) -> 4 * (1 - 1/16)/(1 - 1/4) ... near 4-5
    assert 3.3 < e1 / e2 < 5.5 and 3.3 < e2 / e3 < 5.5
    # and the error is small in absolute terms: at half the bound, after 64 steps (T), below 1 % of
    # the displacement scale (second order: (dt w)^2 / 12 per radian of the fastest mode)
    assert e1 < 1e-2 * np.abs(res[3]).max()


@pytest.mark.parametrize("angle", [0.0, math.pi / 2])
def test_uniform_tension_contracts_along_fibers(ti_f64, angle):
    """A small uniform Ta in a free lattice with uniform fibers: strain along the fibers -Ta E / E_v
    (contraction, docs/model.md section 5) and +nu Ta E / E_v across (both transverse axes).

    The uniform uniaxial stress state is an exact equilibrium of the linear lattice; at Ta = 1e-3 the
    geometric nonlinearity and the Green-Lagrange quadratic term are O(1e-3) relative: tolerance 1 %."""
    L = _lattice_mod()
    from emtaichi.mechanics.strain import Strain

    P = L.LatticeParams.seed_slab()
    shape = (7, 6, 4)
    lat = L.Lattice(P, shape, Fibers.uniform(angle), active=True, drag=True)
    ta_val = 1e-3
    ta = _ta_field(ti_f64, shape, np.full(shape, ta_val))
    lat.set_state(None, None, ta)
    scale = ta_val * P.E * P.a ** 2
    Cv = math.sqrt(P.E_v / P.rho)
    r = lat.relax(1e-8 * scale, gamma=2 * Cv / ((min(shape) - 1) * P.a), ta=ta)
    assert r["converged"]
    st = Strain(lat)
    st.compute()
    E = st.tensor()
    e_f = -ta_val * P.E / P.E_v
    along = 0 if angle == 0.0 else 1
    across = 1 - along
    assert E[..., along, along].mean() == pytest.approx(e_f, rel=0.01)
    assert E[..., across, across].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert E[..., 2, 2].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert st.fiber_strain().mean() == pytest.approx(e_f, rel=0.01)
    # uniform: every cube has the same strain
    assert np.ptp(E[..., along, along]) < 1e-3 * abs(e_f)


def _omega_max(lat):
    """Largest eigenfrequency (rad/s) of the lattice linearised at rest, from the independent numpy
    per-cube forces (central differences) and the node masses: sqrt(max eig M^-1/2 K M^-1/2)."""
    from emtaichi.mechanics.lattice_numpy import forces

    P = lat.params
    n = 3 * lat.n_nodes
    m = np.repeat(lat.mass.to_numpy().astype(np.float64).reshape(-1), 3)
    h = 1e-7 * P.a
    z = np.zeros(lat.shape + (3,))
    K = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        e = e.reshape(z.shape)
        K[:, j] = -(forces(e, z, P.k, 0.0, P.p, P.a) - forces(-e, z, P.k, 0.0, P.p, P.a)).reshape(-1) / (2 * h)
    Ks = K / np.sqrt(m)[:, None] / np.sqrt(m)[None, :]
    return math.sqrt(np.linalg.eigvalsh(0.5 * (Ks + Ks.T)).max())


def test_step_bound_just_below_is_stable_and_above_is_refused(ti_f64):
    """dt = 0.99 of the bound for 5000 steps (about 1100 periods of the fastest mode): without
    damping the energy stays within the velocity-Verlet bound E0 / (1 - (dt w_max)^2 / 4) with the
    true w_max (eigenvalues of the linearised lattice) and does not drift; with the seed's damping it
    stays within the same bound and decays. dt = 1.01 of the bound is refused with the bound in the
    message."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    w_max = None
    for damping in (False, True):
        lat = _vibrating(L, (6, 5, 4), P, damping=damping)
        if w_max is None:
            w_max = _omega_max(lat)
        b = lat.stability()
        h = 0.99 * b["dt_max"]
        assert h * w_max < 2
        bound = 1 / (1 - (h * w_max) ** 2 / 4)
        E0 = lat.energy()["total"]
        es = []
        for _ in range(50):
            lat.step(h, n=100)
            es.append(lat.energy()["total"])
        es = np.array(es)
        assert np.isfinite(es).all() and es.max() <= bound * E0 * (1 + 1e-6)
        if damping:
            assert es[-1] < 0.1 * E0
        else:
            assert es[25:].mean() == pytest.approx(es[:25].mean(), rel=0.1)
        with pytest.raises(L.StabilityError, match="stability bound") as info:
            lat.step(1.01 * b["dt_max"])
        assert f"{b['dt_max']:.6g}" in str(info.value)
    # the seed's dt is below the bound of the seed's slab
    lat = L.Lattice(L.LatticeParams.seed_slab(), (6, 5, 4), Fibers.rotating(), active=True)
    lat.check_dt(L.SEED_SLAB_DT)


def test_step_is_deterministic(ti_f32):
    """Two identical parallel runs give bit-identical arrays (gather, no atomics)."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (16, 12, 8)
    rng = np.random.default_rng(3)
    ta_np = rng.uniform(0, 0.15, shape).astype(np.float32)
    u0 = (0.05 * P.a * rng.standard_normal(shape + (3,))).astype(np.float32)
    outs = []
    for _ in range(2):
        lat = L.Lattice(P, shape, Fibers.rotating(), active=True, serial=False)
        ta = _ta_field(ti_f32, shape, ta_np, ti_f32.f32)
        lat.set_state(u0, None, ta)
        lat.step(0.5 * lat.stability()["dt_max"], ta=ta, n=30)
        outs.append((lat.u.to_numpy(), lat.v.to_numpy(), lat.acc.to_numpy()))
    for a, b in zip(*outs):
        assert np.array_equal(a, b)


def test_f32_resolves_a_1e6_strain(ti_f32):
    """Displacements are stored, so an f32 lattice resolves a 1e-6 strain: Green-Lagrange E_xx to
    1e-4 relative (positions would leave ~6e-8 / 1e-6 = 6 % error), and the spring/penalty forces to
    1e-4 relative of the f64 per-cube reference."""
    L = _lattice_mod()
    from emtaichi.mechanics.lattice_numpy import forces
    from emtaichi.mechanics.strain import Strain

    P = L.LatticeParams.seed_slab()
    shape = (9, 5, 4)
    lat = L.Lattice(P, shape, Fibers.uniform(0.0), damping=False)
    X = lat.reference_positions()
    u = np.zeros(X.shape)
    eps = 1e-6
    u[..., 0] = eps * X[..., 0]
    u[..., 1] = -0.3 * eps * X[..., 1]
    lat.set_state(u, None)
    st = Strain(lat)
    st.compute()
    E = st.tensor()
    assert np.abs(E[..., 0, 0] / eps - 1).max() < 1e-4
    assert np.abs(E[..., 1, 1] / (-0.3 * eps) - 1).max() < 1e-4
    assert np.abs(st.fiber_strain() / eps - 1).max() < 1e-4
    F = lat.forces()
    Fr = forces(u, np.zeros_like(u), P.k, 0.0, P.p, P.a, damping=False)
    assert np.abs(F - Fr).max() < 1e-4 * np.abs(Fr).max()


def test_strain_of_affine_deformation(ti_f64):
    """Green-Lagrange (F^T F - I)/2 is exact per cube for an affine map (a finite rotation times a
    stretch), and E_f = f . E f with the rotating fibers' reference directions."""
    L = _lattice_mod()
    from emtaichi.mechanics.strain import Strain

    P = L.LatticeParams.seed_slab()
    shape = (4, 4, 5)
    fib = Fibers.rotating()
    lat = L.Lattice(P, shape, fib)
    X = lat.reference_positions()
    Fm = _rotation([0.2, 1.0, 0.3], 0.7) @ np.array([[1.1, 0.05, 0.0], [0.0, 0.9, 0.02], [0.01, 0.0, 1.2]])
    lat.set_state(X @ Fm.T - X, None)
    st = Strain(lat)
    st.compute()
    Eex = 0.5 * (Fm.T @ Fm - np.eye(3))
    assert np.abs(st.tensor() - Eex).max() < 1e-12
    f = fib.direction_at((np.arange(shape[2] - 1) + 0.5) / (shape[2] - 1))
    ef = np.einsum("ki,ij,kj->k", f, Eex, f)
    assert np.abs(st.fiber_strain() - ef[None, None, :]).max() < 1e-12
    nodes = Strain.node_average(st.fiber_strain())
    assert nodes.shape == shape


def test_bad_input_is_refused_before_kernels(ti_f64):
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    with pytest.raises(ConfigError, match="clamp face"):
        L.Lattice(P, (4, 4, 4), clamp={"left": "x"})
    with pytest.raises(ConfigError, match="uniform or rotating"):
        L.Lattice(P, (4, 4, 4), Fibers.iso(), active=True)
    with pytest.raises(ConfigError, match="shape"):
        L.Lattice(P, (4, 1, 4))
    with pytest.raises(ConfigError, match="k must be"):
        L.LatticeParams(k=-1.0)
    lat = L.Lattice(P, (4, 4, 4), damping=False, penalty=False)
    assert lat.pen is None and lat.act is None and lat.fiber_dir is None


def test_params_constructors_match_seed_tables():
    """The seed's bar table (k 5e5 N/m, c 1414.212 N s/m, a 1 cm -> E 125 MPa, eta 353553 Pa s,
    C 353.553 m/s) and slab (C 5 m/s, D_e 11 cm^2/s, a 0.3 mm)."""
    L = _lattice_mod()
    bar = L.LatticeParams.seed_bar()
    assert bar.E == pytest.approx(125e6)
    assert bar.eta == pytest.approx(353553, rel=1e-5)
    assert bar.C == pytest.approx(353.553, rel=1e-5)
    slab = L.LatticeParams.seed_slab()
    assert slab.C == pytest.approx(5.0)
    assert slab.D_e == pytest.approx(11e-4)
    assert slab.p_bar == pytest.approx(3.0)
    assert L.youngs_modulus_v(1.0, 0.0, 1.0) == pytest.approx(2.5)


@pytest.mark.parametrize("rule", ["seed", "stress"])
def test_oblique_fibers_active_stress_rule(ti_f64, rule):
    """Fibers at 30 degrees: the pair's bilinear corner forces equal the continuum traction of the
    uniaxial active stress, so a free lattice again strains uniformly. With ``active_rule="stress"``
    the fiber strain is -Ta E / E_v at any angle; with the seed's rule the chord a / cos(30) makes it
    1 / cos(30) larger (model note in docs/lattice.md). Across the fiber in-plane and along z: -nu times
    that; no shear in the fiber frame. Tolerance 1 % (O(Ta) nonlinearity at Ta = 1e-3)."""
    L = _lattice_mod()
    from emtaichi.mechanics.strain import Strain

    P = L.LatticeParams.seed_slab(active_rule=rule)
    shape = (7, 6, 4)
    ang = math.radians(30)
    lat = L.Lattice(P, shape, Fibers.uniform(ang), active=True, drag=True)
    ta_val = 1e-3
    ta = _ta_field(ti_f64, shape, np.full(shape, ta_val))
    lat.set_state(None, None, ta)
    Cv = math.sqrt(P.E_v / P.rho)
    r = lat.relax(1e-8 * ta_val * P.E * P.a ** 2, gamma=2 * Cv / ((min(shape) - 1) * P.a), ta=ta)
    assert r["converged"]
    st = Strain(lat)
    st.compute()
    E = st.tensor().reshape(-1, 3, 3).mean(0)
    f = np.array([math.cos(ang), math.sin(ang), 0.0])
    g = np.array([-math.sin(ang), math.cos(ang), 0.0])
    e_f = -ta_val * P.E / P.E_v * (1.0 if rule == "stress" else 1 / math.cos(ang))
    assert f @ E @ f == pytest.approx(e_f, rel=0.01)
    assert g @ E @ g == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert E[2, 2] == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert abs(f @ E @ g) < 0.01 * abs(e_f)


def test_serial_and_parallel_steps_agree(ti_f64):
    """The one-launch serial path (small lattices) and the three parallel passes run the same
    ti.funcs: after 20 damped, active steps they agree to round-off (1e-12 relative)."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (6, 5, 4)
    rng = np.random.default_rng(5)
    ta_np = rng.uniform(0, 0.15, shape)
    u0 = 0.05 * P.a * rng.standard_normal(shape + (3,))
    out = []
    for serial in (True, False):
        lat = L.Lattice(P, shape, Fibers.rotating(), active=True, serial=serial,
                        clamp={"x-": "xyz"})
        lat.set_boundary("x-", u1=(0.01 * P.a, 0, 0), omega=2e3)
        ta = _ta_field(ti_f64, shape, ta_np)
        lat.set_state(u0, None, ta)
        lat.step(0.5 * lat.stability()["dt_max"], ta=ta, n=20)
        out.append(lat.u.to_numpy())
    assert np.abs(out[0] - out[1]).max() <= 1e-12 * np.abs(out[0]).max()


def test_funcs_from_an_external_kernel_reproduce_the_step(ti_f64):
    """A kernel written outside the class (what a fused electromechanics stepper does) calling the
    lattice's ti.funcs drift_node, cube_update and kick_node with the tension field as a template
    reproduces Lattice.step (damped, active, a clamped face) to round-off, and node_force alone gives
    the independent per-cube numpy forces."""
    import taichi as ti

    L = _lattice_mod()
    from emtaichi.mechanics.lattice_numpy import forces

    P = L.LatticeParams.seed_slab()
    shape = (6, 5, 4)
    rng = np.random.default_rng(8)
    ta_np = rng.uniform(0, 0.15, shape)
    u0 = 0.05 * P.a * rng.standard_normal(shape + (3,))
    v0 = 0.01 * rng.standard_normal(shape + (3,))
    lats = []
    for _ in range(2):
        lat = L.Lattice(P, shape, Fibers.rotating(), active=True, serial=False, clamp={"x-": "xyz"})
        lat.set_boundary("x-", u1=(0.01 * P.a, 0, 0), omega=2e3)
        lats.append(lat)
    ta = _ta_field(ti, shape, ta_np)
    ref, ext = lats
    for lat in lats:
        lat.set_state(u0, v0, ta)

    @ti.kernel
    def fused(lat: ti.template(), ta: ti.template(), dt: ti.f64, t_new: ti.f64, ks: ti.f64,
              cs: ti.f64, p: ti.f64, e_act: ti.f64, a: ti.f64, omega: ti.f64):
        for I in ti.grouped(lat.u):
            lat.drift_node(I, dt, omega, t_new)
        for Q in ti.grouped(lat.pen):
            lat.cube_update(Q, ta, p, e_act, a)
        for I in ti.grouped(lat.u):
            lat.kick_node(I, dt, ks, cs, a, 0.0, omega, t_new)

    @ti.kernel
    def gather(lat: ti.template(), out: ti.template(), ks: ti.f64, cs: ti.f64, a: ti.f64):
        for I in ti.grouped(lat.u):
            out[I] = lat.node_force(I, ks, cs, a)

    dt = 0.5 * ref.stability()["dt_max"]
    for _ in range(10):
        fused(ext, ta, dt, ext.t + dt, P.k, P.c, P.p, P.E, P.a, ext.omega)
        ext.t += dt
    ref.step(dt, ta=ta, n=10)
    scale = np.abs(ref.u.to_numpy()).max()
    assert np.abs(ext.u.to_numpy() - ref.u.to_numpy()).max() <= 1e-12 * scale
    assert np.abs(ext.v.to_numpy() - ref.v.to_numpy()).max() <= 1e-12 * np.abs(ref.v.to_numpy()).max()
    # node_force from outside: the forces of the current state (vp = v after prime) against numpy
    ext.prime(ta)
    out = ti.Vector.field(3, ti.f64, shape=shape)
    gather(ext, out, P.k, P.c, P.a)
    F = out.to_numpy()
    Fn = forces(ext.u.to_numpy(), ext.v.to_numpy(), P.k, P.c, P.p, P.a, E_act=P.E, ta=ta_np,
                fiber_xi=ext.fiber_xi.to_numpy(), fiber_scale=ext.fiber_scale.to_numpy())
    assert np.abs(F - Fn).max() < 1e-12 * np.abs(Fn).max()


def test_prescribed_velocity_boundary_follows_and_drives(ti_f64):
    """Clamped faces follow u0 + u1 sin(omega t) with velocity u1 omega cos(omega t) exactly at every
    step (both components prescribed, the third free), the unclamped components of those faces move
    freely, and the drive reaches the far end as an elastic wave at the bar speed: with x- driven
    along x and x+ free, the far end starts moving about L / C_bar after the start (C_bar =
    sqrt(E_v / rho), the uniaxial-stress wave of a thin bar), not before."""
    L = _lattice_mod()
    P = L.LatticeParams.seed_bar(p_over_E=0.0).replace(c=0.0)
    shape = (40, 2, 2)
    lat = L.Lattice(P, shape, damping=False, penalty=False, clamp={"x-": "xy"})
    A, omega = 1e-4 * P.a, 2 * math.pi * 2e4
    lat.set_boundary("x-", u0=(0.0, 2e-5 * P.a, 0.0), u1=(A, 0.0, 0.0), omega=omega)
    lat.set_state()
    dt = 0.5 * lat.stability()["dt_max"]
    Lx = (shape[0] - 1) * P.a
    C_bar = math.sqrt(P.E_v / P.rho)
    arrival = None
    for s in range(1, 2001):
        lat.step(dt)
        u, v = lat.u.to_numpy(), lat.v.to_numpy()
        t = lat.t
        assert np.allclose(u[0, ..., 0], A * math.sin(omega * t), rtol=0, atol=1e-12 * A)
        assert np.allclose(v[0, ..., 0], A * omega * math.cos(omega * t), rtol=0,
                           atol=1e-9 * A * omega)
        assert np.allclose(u[0, ..., 1], 2e-5 * P.a, rtol=0, atol=1e-15 * P.a)
        assert np.allclose(v[0, ..., 1], 0.0, atol=1e-15)
        if arrival is None and np.abs(u[-1, ..., 0]).max() > 1e-3 * A:
            arrival = t
    # the free z component of the driven face moved (Poisson contraction), the clamped ones did not
    assert np.abs(lat.u.to_numpy()[0, ..., 2]).max() > 0
    assert arrival is not None
    assert arrival == pytest.approx(Lx / C_bar, rel=0.15)


def test_f32_and_f64_trajectories_agree():
    """The same damped, active run in f32 and in f64 (each with Taichi initialised in its precision):
    after 400 steps the f32 displacement agrees with the f64 one to 1e-4 of its scale (f32 rounding,
    1.2e-7 per operation, damped, does not accumulate past that), and it is not bit-identical (the
    fields really are f32)."""
    import taichi as ti

    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    shape = (8, 6, 4)
    rng = np.random.default_rng(12)
    ta_np = rng.uniform(0, 0.15, shape)
    u0 = 0.05 * P.a * rng.standard_normal(shape + (3,))
    out = {}
    for prec in ("f64", "f32"):
        _init_taichi(prec)     # the fixtures' initialisation, one per precision
        try:
            dt_ = getattr(ti, prec)
            lat = L.Lattice(P, shape, Fibers.rotating(), active=True)
            assert lat.precision == prec
            ta = _ta_field(ti, shape, ta_np, dt_)
            lat.set_state(u0, None, ta)
            lat.step(0.5 * lat.stability()["dt_max"], ta=ta, n=400)
            out[prec] = lat.u.to_numpy().astype(np.float64)
        finally:
            ti.reset()
    scale = np.abs(out["f64"]).max()
    diff = np.abs(out["f32"] - out["f64"]).max()
    assert 0 < diff < 1e-4 * scale


# round-off bound of the fast path against the reference: a node's force is a sum of about 26 terms
# taken in another order (each a few ulp of the largest), and 20 steps of a stable, damped scheme
# carry that along without amplifying it much; measured below 5 ulp, asserted at 200
_ULP = {"f32": float(np.finfo(np.float32).eps), "f64": float(np.finfo(np.float64).eps)}


def _fast_and_reference(ti, precision, shape, kw, clamp, steps=20, gamma=0.0):
    L = _lattice_mod()
    P = L.LatticeParams.seed_slab()
    rng = np.random.default_rng(11)
    ta_np = rng.uniform(0, 0.15, shape)
    u0 = 0.05 * P.a * rng.standard_normal(shape + (3,))
    v0 = 0.01 * rng.standard_normal(shape + (3,))
    npd = np.float32 if precision == "f32" else np.float64
    out = {}
    for fast in (False, True):
        for serial in (False, True):
            lat = L.Lattice(P, shape, Fibers.rotating(), precision=precision, serial=serial, fast=fast,
                            clamp=clamp, drag=gamma > 0, **kw)
            if "x-" in clamp:
                lat.set_boundary("x-", u1=(0.01 * P.a, 0, 0.005 * P.a), omega=2e3)
            if "y+" in clamp:
                lat.set_boundary("y+", u0=(0, 0, 0.01 * P.a))
            ta = None
            if lat.active:
                ta = ti.field(lat.dtype, shape=shape)
                ta.from_numpy(ta_np.astype(npd))
            lat.set_state(u0, v0, ta)
            f0 = lat.internal_force()
            lat.step(0.5 * lat.stability(gamma)["dt_max"], ta=ta, n=steps,
                     gamma=gamma if gamma else None)
            out[fast, serial] = {"force": f0, "u": lat.u.to_numpy().astype(np.float64),
                                 "v": lat.v.to_numpy().astype(np.float64),
                                 "acc": lat.acc.to_numpy().astype(np.float64), "t": lat.t}
    return out


# f64 with -m slow: the default suite keeps f32, the scenes' precision
@pytest.mark.parametrize("precision", ["f32", pytest.param("f64", marks=pytest.mark.slow)])
def test_fast_path_equals_reference_gather(ti_f64, precision):
    """The fast path (each bond once, the interior without index tests, the drift fused into the
    kick) gives the reference gather's forces and trajectory to round-off, in parallel and in one
    serial launch: dampers, penalty, active force with rotating fibers, a drag, a face clamped with a
    moving displacement and a roller face, on a lattice whose nodes are mostly on faces."""
    out = _fast_and_reference(ti_f64, precision, (7, 6, 5), {"active": True},
                              {"x-": "xyz", "y+": "z"}, gamma=50.0)
    ref = out[False, False]
    assert np.abs(ref["u"]).max() > 0
    tol = 200 * _ULP[precision]
    for key, got in out.items():
        assert got["t"] == ref["t"]
        for name in ("force", "u", "v", "acc"):
            err = np.abs(got[name] - ref[name]).max() / np.abs(ref[name]).max()
            assert err <= tol, (key, name, err)


def test_fast_path_without_penalty_and_active_force(ti_f64):
    """Structural switches off (springs and dampers only, free faces): still the reference to
    round-off."""
    out = _fast_and_reference(ti_f64, "f64", (6, 5, 4), {"active": False, "penalty": False}, {})
    ref = out[False, False]
    for key, got in out.items():
        for name in ("force", "u", "v"):
            err = np.abs(got[name] - ref[name]).max() / np.abs(ref[name]).max()
            assert err <= 200 * _ULP["f64"], (key, name, err)
