"""Hard cases stay numerically stable, and the physics that must hold there still holds.

- near-incompressible material: nu = 0.49 in the 2D solver (Eshelby inclusion, grid convergence with no
  checkerboard) and the lattice at the largest penalty the characterization scene allows (p/E = 10);
- large deformation: 15 % compression and extension of the lattice, no inverted cube, energy bounded;
- steps at 0.95 of the true stability limit (found by bisection and checked against the eigenvalues of
  the linearised scheme) for the lattice and the excitation, over many periods: stable; at 1.05 the
  growth is detected and has the predicted rate;
- scroll-wave breakup (Re = 1.0) in f32 on a small box, f32 against f64;
- the heavy damping of the seed's bar (D_e / (C a) = 100) at the step the bound allows;
- analysis of a signal at the amplitude noise floor and of pure round-off: no singularities, no error.

Each runs long enough to fail if it were unstable. The default run keeps each case short; the longer
versions are marked ``slow`` (``pytest -m slow``). docs/hard_cases.md lists what each asserts and why.
"""

import math
import warnings

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest

from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice_numpy import corner_jacobians

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _cube_volumes(lat) -> np.ndarray:
    """Exact volumes of the trilinear cubes of the current state (m^3)."""
    from emtaichi.mechanics.lattice_numpy import cube_corners, hex_volume

    x = lat.reference_positions() + lat.u.to_numpy().astype(np.float64)
    return hex_volume(cube_corners(x))


def _linear_operators(lat):
    """``M^-1 K``, ``M^-1 C`` and the diagonal of ``M`` of the lattice linearised at the reference state (numerical Jacobian
    of the independent per-cube numpy forces, central differences: exact to round-off for the
    quadratic-free linear part at this amplitude)."""
    from emtaichi.mechanics.lattice_numpy import forces

    P = lat.params
    shape = lat.shape
    n = lat.n_nodes * 3
    m = np.repeat(lat.mass.to_numpy().astype(np.float64).reshape(-1), 3)
    h = 1e-7 * P.a
    z = np.zeros(shape + (3,))
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        e = e.reshape(shape + (3,))
        K[:, j] = -(forces(e, z, P.k, 0.0, P.p, P.a, penalty=lat.penalty)
                    - forces(-e, z, P.k, 0.0, P.p, P.a, penalty=lat.penalty)).reshape(-1) / (2 * h)
        if lat.damping:
            # dampers are linear in v: one evaluation at the reference state suffices
            C[:, j] = -forces(z, e / h, 0.0, P.c, 0.0, P.a, penalty=False).reshape(-1)
    return K / m[:, None], C / m[:, None], m


def _amplification(A, B, dt):
    """Amplification matrix of the predicted-velocity Verlet step on ``(u, v, acc)`` for
    ``acc = -A u - B v`` (A = M^-1 K, B = M^-1 C): the scheme of emtaichi.mechanics.lattice, written out."""
    n = A.shape[0]
    I = np.eye(n)
    Z = np.zeros((n, n))
    # u' = u + dt v + dt^2/2 a ; v* = v + dt a ; a' = -A u' - B v* ; v' = v + dt/2 (a + a')
    Ut = np.hstack([I, dt * I, 0.5 * dt * dt * I])
    Vs = np.hstack([Z, I, dt * I])
    At = -A @ Ut - B @ Vs
    Vt = np.hstack([Z, I, 0.5 * dt * I]) + 0.5 * dt * At
    return np.vstack([Ut, Vt, At])


def _spectral_radius(A, B, dt):
    return float(np.max(np.abs(np.linalg.eigvals(_amplification(A, B, dt)))))


def _bisect(unstable, lo, hi, rel=1e-3):
    """The boundary between ``lo`` (stable) and ``hi`` (unstable) of a monotone predicate."""
    assert not unstable(lo) and unstable(hi), (lo, hi)
    while hi - lo > rel * lo:
        mid = 0.5 * (lo + hi)
        if unstable(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


# ------------------------------------------------------------------------------------------------
# near-incompressible material
# ------------------------------------------------------------------------------------------------
NU_HARD = 0.49


def test_2d_nu_049_eshelby_inclusion():
    """nu = 0.49: a circular inclusion with eigenstrain -Ta I in a plate strains uniformly by
    -Ta (1 + nu) / 2 per axis (plane-stress Eshelby; the finite free square adds about
    (1 - nu)/(1 + nu) (2 R / L)^2 = 1.4 %, under the 3 % tolerance), with no checkerboard inside: the
    (pi, pi) grid mode of the strain is below 0.1 % of it."""
    from emtaichi.plane2d import patterns
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver

    n, L, Ta0 = 160, 3.0, 0.1
    x = patterns.cell_centres(n, L)
    X, Y = np.meshgrid(x, x, indexing="ij")
    r = np.hypot(X, Y)
    R = L / 10
    s = PlaneStressSolver(n, L, NU_HARD, Fibers.iso(), "free", "lu").solve(np.where(r < R, Ta0, 0.0))
    want = -Ta0 * (1 + NU_HARD) / 2
    inside = r < R / 2
    checker = (-1.0) ** np.add.outer(np.arange(n), np.arange(n))
    for comp in (s.eps_xx, s.eps_yy):
        assert comp[inside].mean() == pytest.approx(want, rel=0.03)
        assert comp[inside].std() < 0.01 * abs(want)
        assert abs((comp * checker)[inside].mean()) < 1e-3 * abs(want)
    assert np.max(np.abs(s.eps_xy[inside])) < 0.01 * abs(want)


def test_2d_nu_049_grid_convergence_no_locking():
    """nu = 0.49, the anisotropic spiral (fibers along x, free edges): the strain on 40, 80 and 160
    cells converges at second order (successive differences, 2 x 2 cell averages against the coarser
    grid, fall by about 4: more than 3), as at nu = 0.4; a locking or checkerboarding discretisation
    would not converge (ratio near 1)."""
    from emtaichi.plane2d import patterns
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver

    fib = Fibers.uniform(0.0)
    sols = {}
    for n in (40, 80, 160):
        x = patterns.cell_centres(n, 3.0)
        X, Y = np.meshgrid(x, x, indexing="ij")
        Ta = patterns.Ta(X, Y, 0.1, "spiral", fib)
        sols[n] = PlaneStressSolver(n, 3.0, NU_HARD, fib, "free", "lu", rtol=1e-12).solve(Ta)

    def coarsen(a):
        return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])

    def diff(fine, coarse):
        return math.sqrt(sum(np.mean((coarsen(getattr(fine, c)) - getattr(coarse, c)) ** 2)
                             for c in ("eps_xx", "eps_yy", "eps_xy")))

    d1 = diff(sols[80], sols[40])
    d2 = diff(sols[160], sols[80])
    scale = math.sqrt(np.mean(sols[160].eps_xx ** 2))
    assert d2 < 0.05 * scale
    assert d1 / d2 > 3.0, (d1, d2)


@pytest.mark.parametrize("strain", [1e-3, -1e-3])
def test_lattice_largest_penalty_matches_seed_moduli(ti_f64, strain):
    """p/E = 10, the largest penalty msm_bar allows: the bar's E and nu at 0.1 % strain (tension and
    compression) within 2 % of Eqs. (youngvol) and (nuvol), nu = 13/27 = 0.4815 (near-incompressible),
    and the relaxation converges to 1e-6 of the load."""
    from emtaichi.experiments.characterize import bar_lattice, bar_tension
    from emtaichi.mechanics.lattice import LatticeParams, poisson_ratio_v, youngs_modulus_v

    P = LatticeParams.seed_bar(p_over_E=10.0).replace(c=0.0)
    # Eq. (nuvol) at p = 10 E = 25 k / a: (25 + 1) / (50 + 4) = 13/27
    assert poisson_ratio_v(P.k, P.p, P.a) == pytest.approx(13 / 27, rel=1e-12)
    r = bar_tension(bar_lattice(P, (8, 4, 4)), strain)
    assert r["converged"] and r["residual_rel"] < 1e-6
    assert r["youngs_modulus"] == pytest.approx(youngs_modulus_v(P.k, P.p, P.a), rel=0.02)
    assert r["poisson_ratio"] == pytest.approx(13 / 27, rel=0.02)
    assert r["poisson_ratio_z"] == pytest.approx(13 / 27, rel=0.02)


# ------------------------------------------------------------------------------------------------
# large deformation
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("strain", [-0.15, 0.15])
def test_lattice_15_percent_dynamic_no_inverted_cube_energy_bounded(ti_f64, strain):
    """The bar (p/E = 3, D_e / (C a) = 10) is pulled or pushed to +-15 % by its roller ends over five
    elastic transit times (quarter sine) and held for five more. At every sample: all fields finite,
    every cube's exact (trilinear) volume and all its corner Jacobians positive, and the stored energy
    below 1.2x the quasi-static energy at 15 % (a ramp this slow puts little kinetic energy in). At the
    end the dynamic state has settled onto the quasi-static one found independently by dynamic
    relaxation: the same reaction stress within 2 % and the same energy within 5 %; in compression the
    cubes lost volume, in extension they gained it (nu < 1/2)."""
    from emtaichi.experiments.characterize import bar_lattice, bar_tension
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_bar(p_over_E=3.0)
    P = P.replace(c=P.c / 10)
    shape = (10, 4, 4)
    # the quasi-static reference: dynamic relaxation with drag, no dampers
    qs = bar_lattice(P.replace(c=0.0), shape)
    ref = bar_tension(qs, strain, tol_rel=1e-4)   # residual 1e-4 of the load: 50x below the 2 % compared
    assert ref["converged"]
    e_qs = qs.energy()["total"]

    lat = Lattice(P, shape, damping=True, penalty=True, clamp={"x-": "x", "x+": "x"})
    Lx = (shape[0] - 1) * P.a
    ramp_t = 5 * Lx / P.C
    omega = math.pi / (2 * ramp_t)
    A = 0.5 * strain * Lx
    lat.set_boundary("x-", u1=(-A, 0, 0), omega=omega)
    lat.set_boundary("x+", u1=(A, 0, 0), omega=omega)
    lat.set_state()
    dt = 0.9 * lat.stability()["dt_max"]
    n_ramp = int(ramp_t / dt)
    chunk = max(1, n_ramp // 40)
    v0 = _cube_volumes(lat)
    energies, vmin, jmin = [], [], []

    def sample():
        u = lat.u.to_numpy()
        assert np.isfinite(u).all() and np.isfinite(lat.v.to_numpy()).all()
        vmin.append(float((_cube_volumes(lat) / v0).min()))
        jmin.append(float(corner_jacobians(lat.reference_positions() + lat.u.to_numpy().astype(np.float64)).min()))
        energies.append(lat.energy()["total"])

    for _ in range(n_ramp // chunk):
        lat.step(dt, n=chunk)
        sample()
    # hold at the final strain (velocity zero from the sine's top on)
    lat.set_boundary("x-", u0=(-A * math.sin(omega * lat.t), 0, 0), u1=(0, 0, 0))
    lat.set_boundary("x+", u0=(A * math.sin(omega * lat.t), 0, 0), u1=(0, 0, 0))
    for _ in range(n_ramp // chunk):
        lat.step(dt, n=chunk)
        sample()
    assert min(vmin) > 0 and min(jmin) > 0
    assert max(energies) < 1.2 * e_qs
    lat.prime()
    area = (shape[1] - 1) * (shape[2] - 1) * P.a ** 2
    stress = -lat.face_force("x+")[0] / area
    assert stress == pytest.approx(ref["stress"], rel=0.02)
    assert energies[-1] == pytest.approx(e_qs, rel=0.05)
    vol = _cube_volumes(lat) / v0
    if strain < 0:
        assert vol.max() < 1.0 and stress < 0
    else:
        assert vol.min() > 1.0 and stress > 0


# ------------------------------------------------------------------------------------------------
# the true stability limit
# ------------------------------------------------------------------------------------------------
def _state_size(lat, dt):
    """``max|u| + dt max|v| + dt^2 max|acc|`` (m): the size of the whole state of the scheme. With
    damping the mode that turns unstable first is almost pure acceleration (the predictor's), which
    the energy (u and v only) sees ~1e-14 times weaker."""
    return (np.abs(lat.u.to_numpy()).max() + dt * np.abs(lat.v.to_numpy()).max()
            + dt * dt * np.abs(lat.acc.to_numpy()).max())


def _lattice_unstable(lat, nsteps, amp=1e-6, seed=4):
    """Predicate: the state started at ``amp * a`` in every component (u, v and acc random: acc is
    part of the scheme's state, and a random one excites the acceleration mode at O(1)) grows past
    1e-2 a within ``nsteps`` (a growth of 1e4: rho^10000 > 1e4 once rho > 1.0009)."""
    P = lat.params
    rng = np.random.default_rng(seed)
    shape = lat.shape + (3,)

    def unstable(dt):
        lat.set_state(amp * P.a * rng.standard_normal(shape),
                      amp * P.a / dt * rng.standard_normal(shape))
        lat.acc.from_numpy(amp * P.a / dt ** 2 * rng.standard_normal(shape))
        lat.step(dt, n=nsteps)
        # dt^2 acc: the elastic part of the state (rigid drift from the random v does not count)
        s = dt * dt * np.abs(lat.acc.to_numpy()).max()
        return not math.isfinite(s) or s > 1e-2 * P.a

    return unstable


@pytest.mark.parametrize("damping, p_over_E", [(False, 3.0), (True, 3.0), (False, 10.0)])
def test_lattice_true_limit_095_stable_105_grows(ti_f64, damping, p_over_E):
    """The true limit of the lattice step, found by bisection on runs of 10 000 steps, agrees within
    0.2 % with theory: undamped 2 / w_max, damped the step at which the amplification matrix of the
    linearised scheme (M^-1 K and M^-1 C from the independent numpy forces) reaches spectral
    radius 1; it lies above the Gershgorin bound. At 0.95 of it, 20 000 steps (over 100 periods of the slowest mode) stay within
    the energy bound of the scheme, E <= E0 / (1 - (dt w_max)^2 / 4) undamped, with damping the
    energy decays; at 1.05 the state grows by the predicted factor rho per step (within 5 %). Also at
    p/E = 10 (nu_v = 13/27, the stiffest penalty the scenes allow), where the penalty sets w_max."""
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_slab(p_over_E=p_over_E)
    shape = (4, 3, 3)
    lat = Lattice(P, shape, damping=damping, penalty=True)
    lat.check_dt = lambda dt, gamma=None: None  # this test steps past the bound on purpose
    bound = lat.stability()["dt_max"]
    A, B, m = _linear_operators(lat)
    # eigenvalues of M^-1 K are those of the symmetric M^-1/2 K M^-1/2
    sq = np.sqrt(m)
    Ks = (A * m[:, None]) / sq[:, None] / sq[None, :]
    w2 = np.linalg.eigvalsh(0.5 * (Ks + Ks.T))
    w_max = math.sqrt(w2.max())
    w_min = math.sqrt(w2[w2 > 1e-6 * w2.max()].min())   # the slowest non-rigid mode
    rng = np.random.default_rng(4)
    u0 = 1e-4 * P.a * rng.standard_normal(shape + (3,))
    lo, hi = _bisect(_lattice_unstable(lat, 10000), bound, 3 * bound)
    limit = 0.5 * (lo + hi)
    if damping:
        # the linearised scheme's spectral radius crosses 1 inside the bisection's bracket widened by
        # 0.2 %. (The 6 rigid modes are double eigenvalues 1 that round-off splits by ~1e-8: the
        # threshold 1 + 1e-6 lies above that, far below the radius 1 + O(2e-3) 0.2 % past the limit.)
        assert _spectral_radius(A, B, lo * (1 - 2e-3)) < 1 + 1e-6
        assert _spectral_radius(A, B, hi * (1 + 2e-3)) > 1 + 1e-6
    else:  # velocity Verlet: the fastest mode turns unstable at dt w_max = 2 exactly
        assert limit == pytest.approx(2 / w_max, rel=2e-3)
    assert limit > bound

    # 0.95: stable over many periods
    dt = 0.95 * limit
    nsteps = 20000             # over 100 periods of the slowest mode at this dt
    lat.set_state(u0, None)
    e0 = lat.energy()["total"]
    hw = dt * w_max
    bound_e = e0 / (1 - hw * hw / 4)
    es = []
    for _ in range(100):
        lat.step(dt, n=nsteps // 100)
        es.append(lat.energy()["total"])
    es = np.array(es)
    assert np.isfinite(es).all()
    assert es.max() <= bound_e * (1 + 1e-6)
    if damping:
        assert es[-1] < 0.5 * e0
    else:
        assert es[50:].mean() == pytest.approx(es[:50].mean(), rel=0.1)  # no drift

    # 1.05: growth at the rate of the linear scheme (from an amplitude of 1e-10 a, so that the
    # state grows by 1e6 before the lattice's nonlinearity matters)
    dt = 1.05 * limit
    if damping:
        rho = _spectral_radius(A, B, dt)
    else:  # the fastest mode's root of l^2 - (2 - (dt w)^2) l + 1 = 0
        b_ = 2 - (dt * w_max) ** 2
        rho = abs(b_ - math.sqrt(b_ * b_ - 4)) / 2
    lat.set_state(1e-6 * u0, None)
    s0 = _state_size(lat, dt)
    ss = []
    while len(ss) < 2000 and (not ss or ss[-1] < 1e6 * s0):
        lat.step(dt, n=1)
        ss.append(_state_size(lat, dt))
    ss = np.array(ss)
    assert np.isfinite(ss).all() and ss[-1] > 1e6 * s0
    late = ss > 1e3 * s0  # the fastest-growing mode dominates by then
    assert late.sum() >= 5
    rate = np.polyfit(np.flatnonzero(late), np.log(ss[late]), 1)[0]
    assert rate == pytest.approx(math.log(rho), rel=0.05)


# f64 with -m slow: the default suite keeps f32, the scenes' precision
@pytest.mark.parametrize("precision", ["f32", pytest.param("f64", marks=pytest.mark.slow)])
def test_coupled_stepper_at_its_mechanics_limit(request, precision):
    """The fused coupled stepper (excitation at rest, mechanics on, the lattice's own check bypassed)
    has the true limit of the lattice it steps: the substep at which the amplification matrix of the
    linearised scheme (M^-1 K, M^-1 C of the independent numpy forces at Ta = 0) reaches spectral
    radius 1. At 0.95 of it, over 100 periods of the slowest mode, the watchdog on u and v finds
    nothing and the energy decays under the scheme's bound; at 1.05 the state grows at the predicted
    rate rho per substep (within 5 %) until the springs' nonlinearity bounds it far outside the
    lattice's strain range, where the strain-range check every output frame makes stops the run with
    one line naming E_f and the step."""
    from emtaichi.coupled.electromechanics import ElectroMechanics
    from emtaichi.core.watchdog import NonFiniteError, Watchdog

    request.getfixturevalue("ti_" + precision)
    shape, dx = (4, 3, 3), 3e-4
    em = ElectroMechanics(shape, dx, 1e-4, precision=precision)
    em.start_mechanics("rest")
    lat = em.lat
    lat.check_dt = lambda dt, gamma=None: None   # this test steps past the bound on purpose
    A, B, m = _linear_operators(lat)
    bound = lat.stability(0.0)["dt_max"]
    lo, hi = bound, 3 * bound
    assert _spectral_radius(A, B, lo) < 1 + 1e-6 < _spectral_radius(A, B, hi)
    while hi - lo > 1e-3 * lo:                  # the limit of the linear scheme, to 0.1 %
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _spectral_radius(A, B, mid) > 1 + 1e-6 else (mid, hi)
    limit = 0.5 * (lo + hi)
    assert limit > bound
    sq = np.sqrt(m)
    Ks = (A * m[:, None]) / sq[:, None] / sq[None, :]
    w2 = np.linalg.eigvalsh(0.5 * (Ks + Ks.T))
    w_max = math.sqrt(w2.max())
    w_min = math.sqrt(w2[w2 > 1e-6 * w2.max()].min())
    u0 = 1e-4 * lat.params.a * np.random.default_rng(4).standard_normal(lat.shape + (3,))

    def run_at(factor, n_steps, amp):
        want = factor * limit
        k = max(1, int(1e-4 / want))            # an excitation step of k substeps of exactly `want`
        em.set_time_step(k * want, dt_mech=want)
        assert em.n_sub == k and em.dt_mech == pytest.approx(want, rel=1e-12)
        lat.set_state(amp * u0, None, em.ta_cube)
        wd = Watchdog({"u": lat.u, "v": lat.v}, spacing=lat.params.a, every=10)
        return wd, k

    # 0.95: over 100 periods of the slowest mode, no non-finite value and the energy decays
    wd, k = run_at(0.95, 0, 1.0)
    n_steps = int(math.ceil(100 * 2 * math.pi / w_min / (k * em.dt_mech)))
    e0 = lat.energy()["total"]
    hw = em.dt_mech * w_max
    es = []
    for s in range(1, n_steps + 1):
        em.step()
        wd.check(em.t, s)
        if s % max(1, n_steps // 50) == 0:
            es.append(lat.energy()["total"])
    assert wd.checks == n_steps // 10
    assert max(es) <= e0 / (1 - hw * hw / 4) * (1 + 1e-5) and es[-1] < 0.5 * e0

    # 1.05: growth at the linear scheme's rate
    wd, k = run_at(1.05, 0, 1e-6)
    rho = _spectral_radius(A, B, em.dt_mech)
    dtm = em.dt_mech
    sizes = [_state_size(lat, dtm)]
    while sizes[-1] < 1e-2 * lat.params.a and len(sizes) < 20_000:
        em.step()
        sizes.append(_state_size(lat, dtm))
        wd.check(em.t, len(sizes))
    # the excitation steps where the fastest mode dominates, above round-off and below the lattice's
    # nonlinearity (1e-3 a): k substeps per excitation step
    ss = np.array(sizes)
    late = (ss > 1e3 * ss[0]) & (ss < 1e-3 * lat.params.a)
    assert late.sum() >= 5
    rate = np.polyfit(np.flatnonzero(late), np.log(ss[late]), 1)[0] / k
    assert rate == pytest.approx(math.log(rho), rel=0.05)
    # Past the linear range the springs' nonlinearity holds the unstable state at |u| ~ a/2 (bounded
    # and wrong, never non-finite: the watchdog alone would not see it); the strain-range check of
    # every output frame stops the run there with one line
    from emtaichi.mechanics.validity import StrainRangeError

    with pytest.raises(StrainRangeError) as info:
        for s in range(20_000):
            em.step()
            if s % 10 == 0:
                em.check_strain_range()
    msg = str(info.value)
    assert "\n" not in msg and "E_f" in msg and f"step {em.steps}" in msg


def _diffusion_matrix(coef, shape, dx):
    from emtaichi.excitation.karma import diffusion_numpy

    N = int(np.prod(shape))
    A = np.empty((N, N))
    for col in range(N):
        e = np.zeros(N)
        e[col] = 1.0
        A[:, col] = diffusion_numpy(e.reshape(shape), coef, dx).ravel()
    return A


@pytest.mark.parametrize("beats", [4, pytest.param(25, marks=pytest.mark.slow)])
def test_excitation_true_limit_095_stable_105_grows(ti_f64, beats):
    """Pure diffusion (fibers at 30 degrees, cross terms): the limit found by bisection is 2 / rho,
    rho the spectral radius of the discrete operator (numpy reference stencil), within 0.5 %, and above
    the Gershgorin bound. The full Karma model in resting tissue: the bisected limit is
    2 / (rho + 1/tau_U) within 0.5 % (df/dU = -1/tau_U at rest). At 0.95 of it and paced every 0.4 s
    from the x = 0 edge for 4 beats (25 in the slow run): every stimulus fires one action potential at the far corner, the
    tissue is back at rest before the next, v stays in its range (the upstroke's steeper reaction is transient and does not
    destabilise); at 1.05 the growth is detected in the first rest phase (U past 10 or non-finite)."""
    from emtaichi.excitation.karma import Excitation, KarmaParams, diffusion_coefficients
    from emtaichi.excitation.stimulus import Stimulus, StimulusSchedule

    dx = 3e-4
    shape = (16, 16)
    fib = Fibers.uniform(math.radians(30))
    kp = KarmaParams()
    rho = -np.linalg.eigvalsh(_diffusion_matrix(diffusion_coefficients(kp, fib, 1), shape, dx)).min()
    rng = np.random.default_rng(9)

    diff = Excitation(shape, dx, fibers=fib, precision="f64", kinetics=False, tension=False)
    diff.check_dt = lambda dt: None
    bound = diff.dt_max

    def diffusion_unstable(dt):
        # a growth of 1e3 in 1500 steps: |1 - dt rho| > 1.0046, i.e. dt 0.23 % past 2 / rho
        diff.set_state(U=1e-6 * rng.standard_normal(shape))
        diff.step(dt, 1500)
        U = diff.U.to_numpy()
        return not np.isfinite(U).all() or np.abs(U).max() > 1e-3

    lo, hi = _bisect(diffusion_unstable, bound, 1.7 * bound, rel=2e-3)
    assert 0.5 * (lo + hi) == pytest.approx(2 / rho, rel=5e-3)
    assert lo > bound

    ex = Excitation(shape, dx, params=kp, fibers=fib, precision="f64", track_activation=True)
    ex.check_dt = lambda dt: None
    period = 0.4
    paced = StimulusSchedule([Stimulus(0.0, (None, None), (0.9e-3, None), period=period, count=100)])

    def run(dt, t_end, sched=None, probe=None, rest_at=()):
        """Run from rest plus a 1e-6 perturbation. Returns None if U turns non-finite or leaves
        [-10, 10] (checked every 50 steps), else (final state, the number of ``rest_at`` intervals in
        which ``probe`` activated, max |U| at each time of ``rest_at``)."""
        ex.reset()
        ex.set_state(U=1e-6 * rng.standard_normal(shape))
        fired, s, rest, last = 0, 0, [], 0.0
        marks = list(rest_at)
        while ex.t < t_end:
            if sched is not None:
                sched.apply(ex, ex.t, dt)
            ex.step(dt)
            s += 1
            if marks and ex.t >= marks[0]:
                marks.pop(0)
                rest.append(float(np.abs(ex.U.to_numpy()).max()))
                if probe is not None:
                    ta = float(ex.t_act[probe])   # latest upward crossing of U_v there
                    fired += ta > last
                    last = ex.t
            if s % 50 == 0:
                U = ex.U.to_numpy()
                if not np.isfinite(U).all() or np.abs(U).max() > 10:
                    return None
        return ex.state(), fired, rest

    # Resting tissue, 0.5 s (about 1600 steps). Past the limit the grid-scale mode flips sign every
    # step and grows until the reaction's nonlinearity holds it at |U| ~ 0.5 (a bounded but wrong
    # state): "unstable" is |U| past 1e-3 from the 1e-6 start (a growth of 1e3, reached when
    # |1 - dt (rho + 1/tau_U)| > 1.0045, 0.22 % past the limit).
    def rest_unstable(dt):
        r = run(dt, 0.5, rest_at=(0.5 - 1e-9,))
        return r is None or r[2][-1] > 1e-3

    r_lo, r_hi = _bisect(rest_unstable, bound, 1.7 * bound, rel=2e-3)
    limit = 0.5 * (r_lo + r_hi)
    assert limit == pytest.approx(2 / (rho + 1 / kp.tau_U), rel=5e-3)
    assert limit > bound
    # paced: the tissue fires at every stimulus and is back at rest (|U| < 1e-2, the resting tissue
    # outside its action potential) just before the next one
    ends = [k * period - 0.005 for k in range(1, beats + 1)]
    res = run(0.95 * limit, beats * period - 0.004, paced, probe=(shape[0] - 1, shape[1] - 1),
              rest_at=ends)
    assert res is not None
    st, fired, rest = res
    assert fired == beats
    assert max(rest) < 1e-2, rest
    assert st["v"].min() > -1e-9 and st["v"].max() < kp.v_max
    # 1.05: by the end of the first beat the grid-scale mode has taken over (or overflowed)
    res = run(1.05 * limit, period - 0.004, paced, rest_at=(period - 0.005,))
    assert res is None or res[2][-1] > 0.1


# ------------------------------------------------------------------------------------------------
# scroll-wave breakup
# ------------------------------------------------------------------------------------------------
def _breakup_run(ti, precision, t_end):
    """S1-S2 scroll in a 48 x 48 x 6 slab (a = 0.6 mm: 2.9 cm, rotating fibers), Re = 1.0, dt 0.2 ms.
    Returns the sample times and the number of filaments of the state-space phase every 20 ms; the
    watchdog checks U, v and Ta every 100 steps."""
    from emtaichi.analysis.filaments import find_filaments
    from emtaichi.excitation.karma import Excitation, KarmaParams
    from emtaichi.excitation.stimulus import s1s2
    from emtaichi.core.watchdog import Watchdog

    shape, dx, dt = (48, 48, 6), 0.6e-3, 0.2e-3
    ex = Excitation(shape, dx, params=KarmaParams(Re=1.0), fibers=Fibers.rotating(),
                    precision=precision)
    ex.check_dt(dt)
    sched = s1s2(shape, dx)
    wd = Watchdog({"U": lambda: ex.U, "v": ex.v, "Ta": lambda: ex.Ta}, spacing=dx, every=100)
    times, counts = [], []
    nsteps, every = int(round(t_end / dt)), int(round(0.02 / dt))
    for s in range(1, nsteps + 1):
        if ex.t <= sched.t_end + dt:
            sched.apply(ex, ex.t, dt)
        ex.step(dt)
        wd.check(ex.t, s)
        if s % every == 0:
            st = ex.state()
            U, v = st["U"].astype(np.float64), st["v"].astype(np.float64)
            assert -0.05 < U.min() and U.max() < 4.5 and v.min() > -1e-6
            ph = np.arctan2(v - v.mean(), U - U.mean())
            times.append(ex.t)
            counts.append(len(find_filaments(ph[None])))
    assert wd.checks == nsteps // 100
    return np.array(times), np.array(counts)


def test_breakup_re1_f32_filaments_grow(ti_f32):
    """Re = 1.0 in f32 on a small slab: finite (watchdog), U and v in range, one scroll after S2
    (the median count over 0.36 - 0.5 s is 1) that breaks up: by 0.9 - 1.2 s the mean number of
    filaments is at least 4."""
    t, n = _breakup_run(ti_f32, "f32", 1.2)
    early = (t > 0.355) & (t < 0.505)
    late = t > 0.895
    assert np.median(n[early]) == 1
    assert n[late].mean() >= 4, n


@pytest.mark.slow
def test_breakup_re1_f32_agrees_with_f64():
    """The breakup in f32 against f64 over 1.6 s: the two agree frame by frame in the number of
    filaments while the dynamics are still ordered (at least 80 % of the samples up to 0.7 s equal),
    and, after the chaos has separated them, in the mean count over 1.0 - 1.6 s within 30 % (run to
    run, the seed of the difference is f32 rounding: a statistic, not a trajectory, is the check)."""
    import taichi as ti

    out = {}
    for prec in ("f32", "f64"):
        _init_taichi(prec)     # the fixtures' initialisation, one per precision
        try:
            out[prec] = _breakup_run(ti, prec, 1.6)
        finally:
            ti.reset()
    (t, n32), (_, n64) = out["f32"], out["f64"]
    ordered = t <= 0.7
    assert np.mean(n32[ordered] == n64[ordered]) >= 0.8
    late = t >= 0.995
    assert n32[late].mean() >= 4 and n64[late].mean() >= 4
    assert n32[late].mean() == pytest.approx(n64[late].mean(), rel=0.3)


# ------------------------------------------------------------------------------------------------
# heavy damping
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("t_end_tau", [0.25, pytest.param(3.0, marks=pytest.mark.slow)])
def test_heavy_damping_creep_at_the_bound(ti_f64, t_end_tau):
    """The seed's bar damping, D_e / (C a) = 100 (k 5e5 N/m, c 1414.212 N s/m), without penalty, at
    dt = the bound itself (the damping-limited regime dt g ~ 1): a step of uniform active tension
    Ta = 1e-3 (fibers along x, free lattice) makes the Kelvin-Voigt solid creep as
    eps_xx(t) = -Ta (1 - exp(-t / tau)), eps_yy = eps_zz = -nu eps_xx, nu = 1/4, tau = eta / E = c / k
    (at p = 0 the dampers are the springs times c/k, so every quasi-static mode creeps with the same
    tau). Inertia enters at (L C / (pi D_e))^2 ~ 3e-4 and the geometric nonlinearity at O(Ta): 0.5 %
    tolerance of the final strain."""
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_bar(p_over_E=0.0)          # D_e / (C a) = 100
    shape = (6, 4, 4)
    lat = Lattice(P, shape, Fibers.uniform(0.0), active=True, penalty=False)
    ti = ti_f64
    ta_val = 1e-3
    ta = ti.field(ti.f64, shape=shape)
    ta.fill(ta_val)
    lat.set_state(None, None, ta)
    dt = lat.stability()["dt_max"]
    lat.check_dt(dt)  # the bound itself is allowed
    tau = P.c / P.k
    L = [(n - 1) * P.a for n in shape]

    def strains():
        u = lat.u.to_numpy()
        return [float((u.take(-1, axis=d)[..., d].mean() - u.take(0, axis=d)[..., d].mean()) / L[d])
                for d in range(3)]

    marks = np.linspace(0, t_end_tau, 6)[1:] * tau
    for tm in marks:
        n = int(round((tm - lat.t) / dt))
        lat.step(dt, ta=ta, n=n)
        ex, ey, ez = strains()
        want = -ta_val * (1 - math.exp(-lat.t / tau))
        assert ex == pytest.approx(want, abs=0.005 * ta_val)
        assert ey == pytest.approx(-0.25 * want, abs=0.005 * ta_val)
        assert ez == pytest.approx(-0.25 * want, abs=0.005 * ta_val)
        assert np.isfinite(lat.u.to_numpy()).all()


# ------------------------------------------------------------------------------------------------
# analysis at the noise floor and on pure round-off
# ------------------------------------------------------------------------------------------------
_XS = np.linspace(-1.5, 1.5, 48)   # the core at a plaquette centre, not on a node
_NT = 16


def _rotor(amp, nt=_NT, three_d=False):
    """A rotating wave (one singularity at the origin, counter-clockwise) of amplitude ``amp``."""
    X, Y = np.meshgrid(_XS, _XS, indexing="ij")
    th = np.arctan2(Y, X)
    w = 2 * np.pi * np.arange(nt)[:, None, None] / nt
    s = amp * np.tanh(np.hypot(X, Y) / 0.3)[None] * np.cos(th[None] + w)  # Hilbert phase th + w
    if three_d:
        s = np.repeat(s[..., None], 4, axis=-1)
    return s


def _analyse_strict(sig, elec=None, **kw):
    """pipeline.analyse with numpy's division-by-zero, invalid and overflow turned into errors, and
    every warning (underflow of denormals is exact enough and allowed)."""
    from emtaichi.analysis.pipeline import analyse

    coords = (_XS, _XS) if sig.ndim == 3 else (_XS, _XS, np.arange(sig.shape[-1]) * 0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(divide="raise", invalid="raise", over="raise", under="ignore"):
            return analyse(sig, coords, np.arange(sig.shape[0]) / sig.shape[0], elec_signal=elec,
                           **kw)


@pytest.mark.parametrize("three_d", [False, True])
def test_analysis_signal_at_the_noise_floor(three_d):
    """The 2D scenes' absolute floor (1e-6 of the tension scale, here 1e-7): a rotor at 0.8x the
    floor plus noise at 0.1x reports no singularity, no tip and raises nothing; the same rotor at
    50x the floor is found in every frame with charge +1 at the origin (the test can fail)."""
    floor = 1e-7
    rng = np.random.default_rng(5)
    weak = _rotor(0.8 * floor, three_d=three_d)
    weak = weak + 0.1 * floor * rng.standard_normal(weak.shape)
    a = _analyse_strict(weak, elec=weak, abs_floor=floor, elec_abs_floor=floor)
    assert a.mech["singularities"].size == 0 and a.elec["singularities"].size == 0
    assert a.mech["tips"].size == 0
    assert a.summary["mech_count_mean"] == 0.0
    strong = _rotor(50 * floor, three_d=three_d)
    a = _analyse_strict(strong, abs_floor=floor)
    sing = a.mech["singularities"]
    per_frame = _NT * (4 if three_d else 1)
    assert sing.size == per_frame and np.all(sing["charge"] == 1)
    assert np.all(np.hypot(sing["x"], sing["y"]) < 0.1)


@pytest.mark.parametrize("kind", ["zero", "roundoff", "denormal"])
def test_analysis_pure_roundoff_reports_nothing(kind):
    """A strain that is zero up to round-off, as the fixed-edge plane wave of the 2D solver gives
    (|eps| ~ 1e-16), exactly zero, or denormal (5e-324 .. 1e-310): with the scenes' absolute floor no
    singularity, tip or masked-but-reported point, and no floating-point error or warning (no division
    by a zero amplitude); exactly zero is masked even with no absolute floor."""
    rng = np.random.default_rng(6)
    shape = (_NT, _XS.size, _XS.size)
    if kind == "zero":
        sig = np.zeros(shape)
    elif kind == "roundoff":
        x = rng.uniform(-1, 1, shape)
        sig = ((x + 0.1) - 0.1) - x         # pure rounding residue, ~1e-17
    else:
        sig = rng.integers(-10 ** 6, 10 ** 6, shape) * 5e-324
    for abs_floor in ((1e-7, 0.0) if kind == "zero" else (1e-7,)):
        a = _analyse_strict(sig, elec=sig, abs_floor=abs_floor, elec_abs_floor=abs_floor)
        assert a.mech["singularities"].size == 0 and a.elec["singularities"].size == 0
        assert a.mech["tips"].size == 0 and a.mech["tips_mean"].size == 0
        assert a.summary["mech_count_mean"] == 0.0


# ------------------------------------------------------------------------------------------------
# zero tension everywhere
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["lu", "amg"])
def test_zero_tension_2d_gives_exactly_zero_strain(method):
    """No tension anywhere in the 2D solver (free and fixed edges, fibers at 30 degrees): the load is
    exactly zero, so is the solution: every strain component is 0.0, with no NaN from a zero norm."""
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver

    for bc in ("free", "fixed"):
        s = PlaneStressSolver(20, 3.0, 0.3, Fibers.uniform(math.radians(30)), bc, method)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            r = s.solve(np.zeros((20, 20)))
        for comp in (r.eps_xx, r.eps_yy, r.eps_xy):
            assert np.all(comp == 0.0)


def test_zero_tension_quasistatic_and_lattice_stay_at_the_reference(ti_f64):
    """Zero Ta on a free box: the quasi-static solve returns the reference (u = 0) as converged, and the
    lattice started from rest and stepped stays exactly at rest (no force without tension)."""
    from emtaichi.mechanics.lattice import Lattice, LatticeParams
    from emtaichi.mechanics.quasistatic import QuasiStatic

    P = LatticeParams.seed_slab()
    shape = (6, 5, 4)
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True)
    info = qs.solve(np.zeros(shape))
    assert info.converged and np.all(qs.u == 0.0)
    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", active=True)
    ta = ti_f64.field(ti_f64.f64, shape=shape)
    ta.fill(0.0)
    dt = lat.stability(0.0)["dt_max"] * 0.9
    lat.step(dt, ta=ta, n=50)
    assert np.all(lat.u.to_numpy() == 0.0) and np.all(lat.v.to_numpy() == 0.0)
