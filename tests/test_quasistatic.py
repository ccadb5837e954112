"""Quasi-static lattice mechanics (emtaichi.mechanics.quasistatic): forces and tangent against the Taichi lattice
and finite differences, equilibrium against the dynamic lattice relaxed to rest, the analytic uniform
contraction and bar moduli, Newton's quadratic convergence, vanishing reactions of the rigid-mode
supports, and the free-vibration modes against a dense eigensolver and the Kelvin-Voigt relation.

Lattices are small (at most a few hundred nodes); the AMG hierarchy then has one or two levels, which
changes the speed, not what is tested.
"""

import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.lattice_numpy import green_lagrange
from emtaichi.mechanics.quasistatic import ConvergenceError, QuasiStatic

RNG = np.random.default_rng(4321)


def _ta_field(ti, values):
    f = ti.field(ti.f64, shape=values.shape)
    f.from_numpy(np.asarray(values, np.float64))
    return f


def _smooth_ta(shape, tmax, phase=0.0):
    """A smooth, non-uniform tension pattern (a spiral-like arm across the box), node-indexed."""
    X = np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij"), -1)
    cx, cy = (shape[0] - 1) / 2, (shape[1] - 1) / 2
    th = np.arctan2(X[..., 1] - cy, X[..., 0] - cx)
    r = np.hypot(X[..., 0] - cx, X[..., 1] - cy)
    return tmax * 0.5 * (1 + np.cos(th - 2 * math.pi * r / max(shape) - phase)) * (1 + 0.1 * X[..., 2])


def _gauge(u, X, m):
    """``u`` with the mass-weighted rigid motion removed (centre of mass, Kabsch rotation)."""
    x = (X + u).reshape(-1, 3)
    X = X.reshape(-1, 3)
    m = m.reshape(-1, 1)
    cx, cX = (m * x).sum(0) / m.sum(), (m * X).sum(0) / m.sum()
    U, _, Vt = np.linalg.svd(((x - cx) * m).T @ (X - cX))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return ((x - cx) @ R.T + cX - X).reshape(u.shape)


def test_forces_match_taichi_lattice_and_tangent_matches_finite_differences(ti_f64):
    """Forces == Lattice.forces() (f64, dampers at rest) on a random state with random Ta and rotating
    fibers, for node- and cube-indexed tension; the assembled tangent == central differences of the
    forces (step 1e-7 a: truncation ~1e-14, round-off ~1e-9 relative); the tangent is symmetric at the
    reference and not at finite strain (why the penalty needs GMRES)."""
    from emtaichi.mechanics.lattice import Lattice

    P = LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = Lattice(P, shape, Fibers.rotating(), active=True)
    ta_np = RNG.uniform(0, 0.15, shape)
    ta = _ta_field(ti_f64, ta_np)
    u = 0.1 * P.a * RNG.standard_normal(shape + (3,))
    lat.set_state(u, None, ta)
    F = lat.forces(ta)
    qs = QuasiStatic.from_lattice(lat)
    assert np.array_equal(qs.mass, lat.mass.to_numpy())
    fmax = np.abs(F).max()
    # same arithmetic in another order: a few ulps of the largest force
    assert np.abs(qs.forces(u, ta_np) - F).max() < 1e-14 * fmax
    tab = qs.tension(ta_np)
    assert tab.shape == (4, 3, 2)
    assert np.array_equal(qs.forces(u, tab), qs.forces(u, ta_np))
    # a cube-indexed tension (random, not a corner mean) against the Lattice's cube_tension mode
    tab_r = RNG.uniform(0, 0.15, tab.shape)
    lat_c = Lattice(P, shape, Fibers.rotating(), active=True, cube_tension=True)
    tf = _ta_field(ti_f64, tab_r)
    lat_c.set_state(u, None, tf)
    Fc = lat_c.forces(tf)
    assert np.abs(qs.forces(u, tab_r) - Fc).max() < 1e-14 * np.abs(Fc).max()
    # the Taichi twin as the residual's force evaluation (use_lattice_forces): the same forces, and the
    # numpy ones again once it is removed
    Fn = qs.forces(u, tab_r)
    qs.use_lattice_forces(lat_c)
    assert np.abs(qs.forces(u, tab_r) - Fn).max() < 1e-14 * np.abs(Fn).max()
    qs.use_lattice_forces(None)
    with pytest.raises(ConfigError, match="must match the solver in shape"):
        QuasiStatic(P, (4, 4, 3), Fibers.rotating(), active=True).use_lattice_forces(lat_c)
    # tangent against central differences
    Fq, K = qs.evaluate(u, tab, tangent=True)
    Kd = K.toarray()
    h = 1e-7 * P.a
    J = np.zeros_like(Kd)
    for j in range(qs.ndof):
        e = np.zeros(qs.ndof)
        e[j] = h
        e = e.reshape(u.shape)
        J[:, j] = -(qs.evaluate(u + e, tab) - qs.evaluate(u - e, tab)).reshape(-1) / (2 * h)
    assert np.abs(J - Kd).max() < 1e-7 * np.abs(Kd).max()
    assert np.abs(Kd - Kd.T).max() > 1e-3 * np.abs(Kd).max()
    _, K0 = qs.evaluate(np.zeros_like(u), np.zeros_like(tab), tangent=True)
    K0 = K0.toarray()
    assert np.abs(K0 - K0.T).max() < 1e-13 * np.abs(K0).max()


def test_equals_dynamic_lattice_relaxed_to_rest(ti_f64):
    """A free 6 x 5 x 4 box with rotating fibers and a non-uniform Ta (max 0.05): the Newton solution equals the
    dynamic lattice relaxed with drag to a residual of 1e-9 of the active force, up to a rigid motion.
    The relaxed state's residual bounds its displacement error by about 1e-9 scale / k ~ 1e-10 a, far
    below the 1e-6 of max |u| allowed."""
    from emtaichi.mechanics.lattice import Lattice

    P = LatticeParams.seed_slab().replace(c=0.0)
    shape = (6, 5, 4)
    ta_np = _smooth_ta(shape, 0.05)
    lat = Lattice(P, shape, Fibers.rotating(), active=True, damping=False, drag=True)
    ta = _ta_field(ti_f64, ta_np)
    lat.set_state(None, None, ta)
    qs = QuasiStatic.from_lattice(lat, tol=1e-11)
    info = qs.solve(ta)
    assert info.converged and info.residual < 1e-11
    scale = info.force_scale
    Cv = math.sqrt(P.E_v / P.rho)
    r = lat.relax(1e-9 * scale, gamma=2 * Cv / ((min(shape) - 1) * P.a), ta=ta)
    assert r["converged"]
    X = qs.reference_positions()
    u_dyn = _gauge(lat.u.to_numpy(), X, qs.mass)
    umax = np.abs(qs.u).max()
    assert umax > 0.01 * P.a  # a real deformation, not the reference
    assert np.abs(qs.u - u_dyn).max() < 1e-6 * umax
    # and the Newton solution is an equilibrium of the Taichi lattice's forces
    lat.set_state(qs.u, None, ta)
    assert lat.residual() < 1e-10 * scale


@pytest.mark.parametrize("angle,rule", [(0.0, "seed"), (math.pi / 2, "seed"), (math.radians(30), "stress")])
def test_uniform_tension_contracts_along_fibers(angle, rule):
    """Uniform Ta = 1e-3 in a free box with uniform fibers: fiber strain -Ta E / E_v, across the fiber
    in plane and along z +nu_v Ta E / E_v, no shear in the fiber frame, every cube alike (the uniform
    uniaxial stress state is an exact equilibrium of the linear lattice; O(Ta) nonlinearity: 1 %).
    Cube-indexed Ta_bar gives the same solution."""
    P = LatticeParams.seed_slab(active_rule=rule)
    shape = (7, 6, 4)
    ta_val = 1e-3
    qs = QuasiStatic(P, shape, Fibers.uniform(angle), active=True, tol=1e-10)
    qs.solve(np.full(shape, ta_val))
    E = green_lagrange(qs.u, P.a)
    f = np.array([math.cos(angle), math.sin(angle), 0.0])
    g = np.array([-math.sin(angle), math.cos(angle), 0.0])
    Ef = np.einsum("i,...ij,j->...", f, E, f)
    e_f = -ta_val * P.E / P.E_v
    assert Ef.mean() == pytest.approx(e_f, rel=0.01)
    assert np.ptp(Ef) < 1e-3 * abs(e_f)
    assert np.einsum("i,...ij,j->...", g, E, g).mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert E[..., 2, 2].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert abs(np.einsum("i,...ij,j->...", f, E, g).mean()) < 0.01 * abs(e_f)
    u_node = qs.u.copy()
    qs.reset()
    qs.solve(np.full((6, 5, 3), ta_val))
    assert np.abs(qs.u - u_node).max() < 1e-8 * np.abs(u_node).max()


@pytest.mark.parametrize("p_over_E", [0.0, 3.0])
def test_bar_moduli_of_the_characterization(p_over_E):
    """The characterization's bar (emtaichi.experiments.characterize: roller ends x-: x, x+: x pulled apart by
    -+ eps L / 2): E from the x+ reaction over the cross-section and nu from the middle section's width
    change equal the analytic E_v, nu_v within 2 % at eps = 1e-3 (the roller bar's linear state is
    affine, so exact up to the O(eps) geometric nonlinearity); the reactions balance."""
    from emtaichi.experiments.characterize import _width_strain

    P = LatticeParams.seed_bar(p_over_E=p_over_E).replace(c=0.0)
    shape = (8, 4, 4)
    qs = QuasiStatic(P, shape, penalty=True, active=False, clamp={"x-": "x", "x+": "x"}, tol=1e-10)
    eps = 1e-3
    L = (shape[0] - 1) * P.a
    qs.set_boundary("x-", (-eps * L / 2, 0, 0))
    qs.set_boundary("x+", (eps * L / 2, 0, 0))
    info = qs.solve()
    assert info.converged
    R = qs.reactions()
    area = (shape[1] - 1) * (shape[2] - 1) * P.a ** 2
    sigma = R[-1, ..., 0].sum() / area
    assert sigma / eps == pytest.approx(P.E_v, rel=0.02)
    assert -_width_strain(qs.u, P.a, 1, shape[0] // 2) / eps == pytest.approx(P.nu_v, rel=0.02)
    assert -_width_strain(qs.u, P.a, 2, shape[0] // 2) / eps == pytest.approx(P.nu_v, rel=0.02)
    assert abs(R[..., 0].sum()) < 1e-8 * abs(R[-1, ..., 0].sum())


def test_newton_converges_quadratically():
    """Near the solution the residual is squared each step: for every step from r_k < 1e-2 down to
    round-off (1e-13), r_k+1 < 100 r_k^2 (measured constants 0.3 to 20: the max-norm residual moves
    between nodes, and the Krylov forcing 0.1 r_k adds up to sqrt(dofs) 0.1 r_k^2), and the contraction
    r_k+1 / r_k shrinks at least 5-fold from one such step to the next. A linearly convergent method
    (modified Newton, relaxation) keeps its contraction factor and fails both. With ``reuse_tangent=False``
    (a tangent every step), for both linear solvers (exact LU, inexact AMG-GMRES)."""
    P = LatticeParams.seed_slab()
    shape = (7, 6, 4)
    for linear in ("lu", "amg"):
        qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-14, reuse_tangent=False,
                         linear_solver=linear)
        info = qs.solve(_smooth_ta(shape, 0.1))
        assert info.tangent_builds == info.steps       # Newton: a tangent every step
        _assert_quadratic(info.residuals)


def _assert_quadratic(r):
    steps = [(r[k], r[k + 1]) for k in range(len(r) - 1) if r[k] < 1e-2 and r[k + 1] > 1e-13]
    assert len(steps) >= 2, r
    for a, b in steps:
        assert b < 100 * a * a, r
    rates = [b / a for a, b in steps]
    for q0, q1 in zip(rates, rates[1:]):
        assert q1 < q0 / 5, r


def test_rigid_modes_removed_and_reactions_vanish():
    """Free box: the 6 pinned dofs carry no reaction at equilibrium (internal forces have zero resultant
    and moment), the returned u has no rigid part (mass-weighted mean displacement and mean rotation
    zero), and a warm start from the solution converges at once. A box clamped on x- (xyz): the
    clamp's reactions are non-zero locally but their net force and torque vanish (no external load)."""
    P = LatticeParams.seed_slab()
    shape = (6, 5, 4)
    ta = _smooth_ta(shape, 0.08)
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10)
    info = qs.solve(ta)
    scale = info.force_scale
    assert qs.constrained.sum() == 6
    R = qs.reactions(ta)
    assert np.abs(R).max() < 1e-9 * scale
    X = qs.reference_positions()
    m = qs.mass[..., None]
    assert np.abs((m * qs.u).sum((0, 1, 2))).max() < 1e-12 * np.abs(qs.u).max() * m.sum()
    Xc = X - (m * X).sum((0, 1, 2)) / m.sum()
    rot = np.cross(Xc, m * qs.u).sum((0, 1, 2))
    assert np.abs(rot).max() < 1e-10 * np.abs(qs.u).max() * np.abs(Xc).max() * m.sum()
    again = qs.solve(ta)
    assert again.steps == 0
    # clamped face
    qc = QuasiStatic(P, shape, Fibers.rotating(), active=True, clamp={"x-": "xyz"}, tol=1e-10)
    assert qc.constrained.sum() == 3 * shape[1] * shape[2]
    qc.solve(ta)
    Rc = qc.reactions(ta)
    x = X + qc.u
    assert np.abs(Rc).max() > 0.01 * scale
    assert np.abs(Rc.reshape(-1, 3).sum(0)).max() < 1e-9 * scale
    assert np.abs(np.cross(x, Rc).reshape(-1, 3).sum(0)).max() < 1e-9 * scale * np.abs(x).max()


def test_kept_tangent_gives_the_equilibria_of_fresh_newton():
    """Successive frames of a rotating tension pattern: the default solver (tangent kept across frames,
    chord steps with Anderson mixing; f32 LU, or AMG V-cycles) reaches the same equilibria as Newton
    with a fresh tangent at every step, to the tolerance: both converge to 1e-10 of the force scale,
    which bounds their displacement difference by about 1e-10 scale / k (~1e-9 of max |u| here); 1e-7
    is allowed. Later frames reuse the tangent (no new one assembled), so the reuse is really tested.
    """
    P = LatticeParams.seed_slab()
    shape = (6, 5, 4)
    frames = [_smooth_ta(shape, 0.05, phase=0.4 * f) for f in range(3)]
    newton = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, reuse_tangent=False)
    ref = []
    for ta in frames:
        newton.solve(ta)
        ref.append(newton.u.copy())
    for kw in (dict(linear_solver="lu"), dict(linear_solver="amg")):
        qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, **kw)
        builds = []
        for ta, u_ref in zip(frames, ref):
            info = qs.solve(ta)
            builds.append(info.tangent_builds)
            assert info.residual < 1e-10
            assert np.abs(qs.u - u_ref).max() < 1e-7 * np.abs(u_ref).max(), kw
        assert builds[0] >= 1 and sum(builds[1:]) < len(builds) - 1, (kw, builds)


def test_residual_tolerance_bounds_the_strain_error():
    """The frames' tolerance (1e-4 in the quasi-static mode) against a solve to 1e-12 from the same
    start: the fiber strain's relative L2 error stays below the tolerance (measured: 0.1 to 0.5 of it;
    a residual force r Ta E a^2 on a node strains its springs by about r Ta, against strains of order Ta),
    and an f32 LU still reaches 1e-12 (it only proposes steps; the residual is the f64 force)."""
    P = LatticeParams.seed_slab()
    shape = (8, 7, 5)
    ta0, ta1 = _smooth_ta(shape, 0.05), _smooth_ta(shape, 0.05, phase=0.45)
    exact = QuasiStatic(P, shape, Fibers.uniform(0.0), active=True, tol=1e-12, lu_precision="f32")
    exact.solve(ta0)
    u0 = exact.u.copy()
    info = exact.solve(ta1)
    assert info.residual < 1e-12
    e_ref = green_lagrange(exact.u, P.a)[..., 0, 0]
    for tol in (1e-3, 1e-4):
        qs = QuasiStatic(P, shape, Fibers.uniform(0.0), active=True, tol=tol)
        qs.solve(ta0)
        qs.solve(ta1, u0=u0)
        e = green_lagrange(qs.u, P.a)[..., 0, 0]
        assert np.linalg.norm(e - e_ref) / np.linalg.norm(e_ref) < tol


def test_unconverged_solve_says_by_how_much_and_bad_input_is_refused():
    P = LatticeParams.seed_slab()
    shape = (5, 4, 3)
    for reuse in (True, False):
        qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-12, max_newton=1, max_steps=1,
                         reuse_tangent=reuse)
        with pytest.raises(ConvergenceError, match="times the tolerance"):
            qs.solve(np.full(shape, 0.1))
    with pytest.raises(ConfigError, match=r"node-indexed \(5, 4, 3\) or cube-indexed \(4, 3, 2\)"):
        qs.solve(np.zeros((5, 4, 4)))
    with pytest.raises(ConfigError, match="needs the tension"):
        qs.solve()
    with pytest.raises(ConfigError, match="tol must be"):
        QuasiStatic(P, shape, Fibers.rotating(), tol=0.0)
    with pytest.raises(ConfigError, match="clamp face"):
        QuasiStatic(P, shape, Fibers.rotating(), clamp={"w+": "x"})
    with pytest.raises(ConfigError, match="active fiber force needs fibers"):
        QuasiStatic(P, shape, None, active=True)


@pytest.mark.parametrize("penalty", [False, True])
def test_modes_match_dense_eigensolver_and_kelvin_voigt_rates(penalty):
    """Lowest elastic modes of a free box by shift-invert eigsh with the AMG-CG inverse == scipy's dense
    generalized eigensolver (its first 6 eigenvalues are the rigid modes, ~0); without penalty the
    dampers are c/k times the springs, so each mode decays at gamma = (c/k) omega^2 exactly, and with it
    strictly more slowly (the penalty stiffens without damping)."""
    import scipy.linalg as sla

    P = LatticeParams.seed_slab()
    shape = (6, 5, 4)
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=False, penalty=penalty)
    res = qs.modes(n=5, rtol=1e-12, eig_tol=1e-10)
    _, K = qs.evaluate(np.zeros(shape + (3,)), None, tangent=True)
    w2 = sla.eigh(K.toarray(), np.diag(np.repeat(qs.mass.reshape(-1), 3)), eigvals_only=True)
    assert np.abs(w2[:6]).max() < 1e-8 * w2[6]
    assert res["omega"] ** 2 == pytest.approx(w2[6:11], rel=1e-7)
    if not penalty:
        assert res["gamma"] == pytest.approx(P.c / P.k * res["omega"] ** 2, rel=1e-7)
    else:
        # the dampers are c/k times the springs only, and the penalty adds stiffness without damping:
        # phi^T C phi = (c/k) phi^T K_springs phi lies strictly between 0 and (c/k) phi^T K phi
        assert np.all(res["gamma"] > 0)
        assert np.all(res["gamma"] < P.c / P.k * res["omega"] ** 2)


@pytest.mark.slow
def test_bar_bending_modes_match_euler_bernoulli():
    """A free-free bar 60 a x 4 a x 4 a (seed slab material): its two lowest modes are the bending pair
    at f = 4.730^2 / (2 pi L^2) sqrt(E_v I / (rho A)), I / A = h^2 / 12 (Euler-Bernoulli; shear and
    rotary inertia lower it by about (h / L)^2 ~ 0.5 %, the 4-cube cross-section's lattice effects by a
    few %): within 3 %."""
    P = LatticeParams.seed_slab()
    shape = (61, 5, 5)
    qs = QuasiStatic(P, shape, None, active=False)
    f = qs.modes(n=2)["freq_hz"]
    L, h = (shape[0] - 1) * P.a, (shape[1] - 1) * P.a
    f_eb = 4.730 ** 2 / (2 * math.pi * L ** 2) * math.sqrt(P.E_v / P.rho) * h / math.sqrt(12)
    assert f == pytest.approx([f_eb, f_eb], rel=0.03)
    # clamped on x- (xyz): the cantilever's 1.8751^2 in place of 4.730^2; the fully clamped face
    # stiffens the root a little (no lateral contraction there): within 5 %
    qc = QuasiStatic(P, shape, None, active=False, clamp={"x-": "xyz"})
    f_c = qc.modes(n=2)["freq_hz"]
    assert f_c == pytest.approx([f_eb * (1.8751 / 4.730) ** 2] * 2, rel=0.05)


def test_fibers_rotating_minus_60_to_60_give_the_half_turn_symmetric_equilibrium():
    """Fibers rotating from -60 to +60 degrees through the wall: the fiber field maps onto itself under
    the half turn about the x axis through the box's centre (y -> -y, z -> -z turns the angle at height
    z into minus the angle at -z, which is the same fiber there), and so must the equilibrium under a
    uniform tension: every edge's deformed length equals its image's (rigid motion does not enter).
    The seed's 0 to 90 degrees has no such symmetry, and its lengths differ (the check can fail)."""
    P = LatticeParams.seed_slab()
    shape = (7, 6, 6)

    def edge_lengths(fibers):
        qs = QuasiStatic(P, shape, fibers, active=True)
        assert qs.solve(np.full(shape, 0.05), tol=1e-10).converged
        x = qs.reference_positions() + qs.u
        return [np.linalg.norm(np.diff(x, axis=ax), axis=-1) - P.a for ax in range(3)]

    for L in edge_lengths(Fibers.parse("rotating:-60:60")):
        scale = np.abs(L).max()
        assert scale > 1e-3 * P.a
        np.testing.assert_allclose(L, L[:, ::-1, ::-1], atol=1e-7 * scale)
    L = edge_lengths(Fibers.rotating())[0]
    assert np.abs(L - L[:, ::-1, ::-1]).max() > 1e-2 * np.abs(L).max()


@pytest.mark.parametrize("linear_solver", ["lu", "amg"])
def test_stiffest_penalty_uniform_tension_equilibrium(linear_solver):
    """p/E = 10 (nu_v = 13/27, near-incompressible: the penalty dominates the tangent): a free box under
    a uniform Ta = 1e-3 along x reaches the lattice's homogeneous equilibrium, fiber strain
    -Ta E / E_v and transverse -nu_v times it (the analytic E_v, nu_v; 1 % for the O(Ta) nonlinearity),
    with either linear solver."""
    from emtaichi.mechanics.lattice import poisson_ratio_v

    P = LatticeParams.seed_slab(p_over_E=10.0)
    assert poisson_ratio_v(P.k, P.p, P.a) == pytest.approx(13 / 27, rel=1e-12)
    shape = (7, 6, 5)
    qs = QuasiStatic(P, shape, Fibers.uniform(0.0), active=True, linear_solver=linear_solver)
    ta = 1e-3
    assert qs.solve(np.full(shape, ta), tol=1e-10).converged
    x = qs.reference_positions() + qs.u
    # the mean deformation gradient F[c, ax] = d x_c / d X_ax (homogeneous: any edge gives it)
    F = np.array([[np.diff(x, axis=ax)[..., c].mean() / P.a for ax in range(3)] for c in range(3)])
    E = 0.5 * (F.T @ F - np.eye(3))
    e_f = -ta * P.E / P.E_v
    assert E[0, 0] == pytest.approx(e_f, rel=0.01)
    assert E[1, 1] == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert E[2, 2] == pytest.approx(-P.nu_v * e_f, rel=0.01)


def test_load_steps_reach_the_direct_equilibrium_and_the_callback_sees_every_step():
    """A start from rest in load steps (``stages``) is a path to the same equilibrium: the lattice's
    equilibrium under a given tension is unique near the reference, so the staged and the direct
    solutions (both to 1e-10 of the force scale, displacement error of order 1e-10 of the largest
    displacement over the stiffness' condition) agree to 1e-7 of max |u|. The callback is called before
    every step with the steps done so far, and an exception it raises ends the solve with the solver's
    previous solution kept."""
    P = LatticeParams.seed_slab()
    shape = (7, 6, 4)
    ta = _smooth_ta(shape, 0.1)
    direct = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, linear_solver="lu")
    direct.solve(ta)
    staged = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, linear_solver="lu")
    assert staged.at_rest
    seen = []
    info = staged.solve(ta, stages=3, callback=lambda step, r: seen.append((step, r)))
    assert not staged.at_rest
    umax = np.abs(direct.u).max()
    assert np.abs(staged.u - direct.u).max() < 1e-7 * umax
    assert [s for s, _ in seen] == list(range(info.steps))       # every step, counted over the stages
    assert info.residual < 1e-10
    # an interrupt at the second step: the solve ends, the previous solution stays
    before = staged.u.copy()

    class Stop(Exception):
        pass

    def stop_at_two(step, r):
        if step == 2:
            raise Stop

    with pytest.raises(Stop):
        staged.solve(_smooth_ta(shape, 0.1, phase=1.0), callback=stop_at_two)
    assert np.array_equal(staged.u, before)
    with pytest.raises(ConfigError, match="stages"):
        staged.solve(ta, stages=0)
    with pytest.raises(ConfigError, match="stage_tol"):
        staged.solve(ta, stages=2, stage_tol=-1.0)


def test_a_taichi_whose_runtime_cannot_be_read_is_said_not_skipped_silently(monkeypatch, caplog):
    """Where Taichi's internals do not show whether it is initialised (another version's layout), the
    solver's ``auto`` falls back to the numpy paths and says so in one warning naming the cause."""
    import logging
    import sys
    import types

    from emtaichi.mechanics.kept_tangent import taichi_ready

    monkeypatch.setitem(sys.modules, "taichi", types.SimpleNamespace(lang=types.SimpleNamespace()))
    with caplog.at_level(logging.WARNING, logger="emtaichi.mechanics.kept_tangent"):
        assert taichi_ready() is False
    assert len(caplog.records) == 1 and "LU or pyamg" in caplog.records[0].getMessage()
    assert "impl" in caplog.records[0].getMessage()


def test_a_nested_cold_start_reaches_the_same_equilibrium_in_fewer_steps():
    """A ``nested`` cold solve starts from the equilibrium of the box twice as coarse (and that one from
    its own coarser box), interpolated: the same equilibrium as the staged solve from rest (both to
    1e-10 of the force scale: 1e-7 of max |u|, as above), reached in fewer steps on this lattice. The
    guess is the coarse lattice's equilibrium, which differs from this one's by the discretisation at
    2a: on this 21 x 21 x 9 box under a rotating-fiber tension 4.8 % of max |u| (measured), so it must be
    far closer than rest (bound 15 %; the rigid motion, which the solve removes, taken out). A masked
    or clamped box, or one thinner than 5 nodes, does not nest."""
    from emtaichi.mechanics.supports import remove_rigid

    P = LatticeParams.seed_slab()
    shape = (21, 21, 9)
    ta = _smooth_ta(shape, 0.1)
    staged = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, linear_solver="lu")
    plain = staged.solve(ta, stages=4)
    nest = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=1e-10, linear_solver="lu")
    assert not nest.nests                       # a box of 4 000 nodes is below the default threshold
    nest.nested_min_nodes = 100
    assert nest.nests
    guess = remove_rigid(nest.coarse_guess(nest.tension(ta), 4), nest.reference_positions(), nest.mass)
    umax = np.abs(staged.u).max()
    assert np.abs(guess - staged.u).max() < 0.15 * umax
    info = nest.solve(ta, stages=4, nested=True)
    assert info.residual < 1e-10
    assert np.abs(nest.u - staged.u).max() < 1e-7 * umax
    assert info.steps < plain.steps
    mask = np.ones(shape, bool)
    mask[0, 0, :] = False
    for other in (QuasiStatic(P, shape, Fibers.rotating(), mask=mask, linear_solver="lu"),
                  QuasiStatic(P, shape, Fibers.rotating(), clamp={"z-": "xyz"}, linear_solver="lu"),
                  QuasiStatic(P, (21, 21, 4), Fibers.rotating(), linear_solver="lu")):
        other.nested_min_nodes = 100
        assert not other.nests
