"""Large strain: the lattice's validity range (fiber stretch 0.85 to 1.15) and what guards it.

What a tension several times the seed's does (docs/hard_cases.md, "Large strain"): the lattice follows its
own spring-network law far beyond the range the seed calibrated, but that law is not the continuum's, and
near Ta = 0.35 it collapses (NaN in a dynamic run, no equilibrium in a quasi-static one). So:

- the free box's homogeneous state at one and two seed tensions equals the lattice's analytic uniaxial
  law, derived here from the model's definition (not from the code), by Newton (numpy) and by dynamic
  relaxation (Taichi); at two seed tensions it is finite, no cube inverts, and it is outside the range;
- a Karma tension whose peak (independent point model, scipy) exceeds ta_max or the range's tension is
  refused in one line naming K_t and the largest K_t allowed, before anything is allocated; a prescribed
  tension above the limit is refused where the mechanics would use it;
- a run whose strain leaves the range (an active half beside a passive half, Ta within ta_max) stops at
  the first strain evaluation past it, in both mechanics modes, with one line, finite fields and no
  inverted cube, at the tension where the independent numpy equilibrium crosses the range's end.
"""

import functools
import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from emtaichi.core.config import ConfigError
from emtaichi.excitation.karma import KarmaParams
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.lattice_numpy import corner_jacobians, green_lagrange
from emtaichi.mechanics.quasistatic import QuasiStatic

SEED_PEAK_TA = 0.0985   #: the seed's measured peak tension (pulse_1d, docs/excitation.md)
SEED_K_T = 0.0415
EF_LO = 0.5 * (0.85 ** 2 - 1.0)    #: E_f at the range's lower end, fiber stretch 0.85


# -- independent references ---------------------------------------------------------------------------
def law(l1, p_bar):
    """The lattice's affine state diag(l1, l2, l2) under uniaxial stress along x, from the model: per unit
    cell (k = a = 1, E = 5/2) an edge of stiffness k along each axis, the 6 face diagonals of stiffness k
    (4 of length sqrt(l1^2 + l2^2), 2 of sqrt(2) l2), and 4 body-diagonal penalty pairs of magnitude
    (sqrt 3 p / 4)(1 - V / V0) pushing apart along the body diagonals. Virtual work in l2 = 0 gives l2;
    in l1 the nominal stress, which a uniform tension Ta (pair force Ta E a^2) balances at -Ta E.
    Returns (nominal stress / E, l2)."""
    E, p = 2.5, 2.5 * p_bar

    def gen(l2):
        dxy = math.hypot(l1, l2)
        body = math.sqrt(l1 * l1 + 2 * l2 * l2)
        f_v = math.sqrt(3) * p / 4 * (1 - l1 * l2 * l2)
        d_l1 = (l1 - 1) + 4 * (dxy - math.sqrt(2)) * l1 / dxy - 4 * f_v * l1 / body
        d_l2 = (2 * (l2 - 1) + 4 * (dxy - math.sqrt(2)) * l2 / dxy
                + 2 * math.sqrt(2) * (math.sqrt(2) * l2 - math.sqrt(2)) - 4 * f_v * 2 * l2 / body)
        return d_l1, d_l2

    l2 = brentq(lambda x: gen(x)[1], 0.2, 5.0, xtol=1e-15)
    return gen(l2)[0] / E, l2


def free_stretch(ta, p_bar):
    """(l1, l2) of a free lattice under a uniform Ta with fibers along x."""
    l1 = brentq(lambda x: law(x, p_bar)[0] + ta, 0.5, 1.0, xtol=1e-15)
    return l1, law(l1, p_bar)[1]


@functools.lru_cache(maxsize=None)
def point_model_peak_per_kt(re_):
    """Peak of Ta / K_t of one action potential from U = 3 (the stimulus), by scipy's RK45 with a step
    limit far below the upstroke (not the library's fixed-step loop)."""
    p = KarmaParams(Re=re_)

    def rhs(t, y):
        U, v, ta = y
        h = U * U / (1.0 + math.exp(min(2.0 * (U - p.U_h), 700.0)))
        chi = p.chi_high if U >= p.U_h else p.chi_low
        return [(-U + (p.U_star - v ** p.M) * h) / p.tau_U, ((p.v_max if U >= p.U_v else 0.0) - v) / p.tau_v,
                chi * (U - ta)]

    sol = solve_ivp(rhs, (0.0, 0.4), [3.0, 0.0, 0.0], method="RK45", max_step=1e-4, rtol=1e-9, atol=1e-12)
    return float(sol.y[2].max())


def _boxed_qs(P, shape, fibers=None):
    return QuasiStatic(P, shape, fibers or Fibers.uniform(0.0), linear_solver="lu", tol=1e-10, max_steps=200)


def _stretches(u, P):
    """Mean axial (x) and lateral (y) stretch of a box from its face displacements."""
    n = u.shape
    lx = 1 + (u[-1, ..., 0].mean() - u[0, ..., 0].mean()) / ((n[0] - 1) * P.a)
    ly = 1 + (u[:, -1, :, 1].mean() - u[:, 0, :, 1].mean()) / ((n[1] - 1) * P.a)
    return lx, ly


def _em():
    from emtaichi.coupled import electromechanics as m

    return m


def _one_line(exc):
    msg = str(exc)
    assert "\n" not in msg and len(msg) < 700, msg
    return msg


# -- the lattice's own law, inside and beyond the range -----------------------------------------------
def test_the_law_matches_the_lattice_moduli_and_the_library():
    """The analytic law has the slope E_v (Eq. youngvol) at the reference and the bar's measured moduli at
    +-15 % (msm_bar, docs/lattice.md: E = 1.2900 E at +15 %, sigma/E = -0.153 at -15 %, p/E 3); the
    library's range tension is its tension at the fiber stretch 0.85."""
    from emtaichi.mechanics.validity import range_tension, uniaxial_state

    P = LatticeParams.seed_slab()
    slope = (law(1 + 1e-6, 3.0)[0] - law(1 - 1e-6, 3.0)[0]) / 2e-6
    assert slope == pytest.approx(P.E_v / P.E, rel=1e-6)
    assert law(1.15, 3.0)[0] == pytest.approx(1.2900 * 0.15, rel=1e-3)
    assert law(0.85, 3.0)[0] == pytest.approx(-0.153, abs=1e-3)
    for p_bar in (0.0, 3.0):
        assert range_tension(p_bar) == pytest.approx(-law(0.85, p_bar)[0], rel=1e-9)
        assert uniaxial_state(1.1, p_bar)[1] == pytest.approx(law(1.1, p_bar)[1], rel=1e-9)


@pytest.mark.parametrize("multiple, angle", [(1.0, 0.0), (2.0, 0.0), (2.0, math.pi / 2)])
def test_free_box_follows_the_lattice_law_to_twice_the_seed_tension(multiple, angle):
    """A free 4 x 4 x 4 box under a uniform Ta of 1 and 2 times the seed's peak (fibers along x or y),
    brought to equilibrium by Newton (numpy forces): homogeneous, at the law's axial and lateral stretch
    (1e-6), finite, every corner Jacobian positive. At 2x the fiber stretch is 0.796, outside the range,
    and 20 % beyond the linear law -Ta E / E_v: the lattice's own law, not the continuum's."""
    P = LatticeParams.seed_slab()
    shape = (4, 4, 4)
    qs = _boxed_qs(P, shape, Fibers.uniform(angle))
    ta = multiple * SEED_PEAK_TA
    cubes = tuple(n - 1 for n in shape)
    for f in (0.25, 0.5, 0.75, 1.0):                    # continuation along the load
        info = qs.solve(np.full(cubes, f * ta))
    assert info.converged
    u = qs.u
    assert np.isfinite(u).all()
    x = qs.reference_positions() + u
    assert corner_jacobians(x).min() > 0
    along = 0 if angle == 0.0 else 1
    if along == 1:                                       # look at it with the fiber along x
        u = np.transpose(u, (1, 0, 2, 3))[..., [1, 0, 2]]
    l1, l2 = free_stretch(ta, P.p_bar)
    lx, ly = _stretches(u, P)
    assert lx == pytest.approx(l1, rel=1e-6)
    assert ly == pytest.approx(l2, rel=1e-6)
    E = green_lagrange(u, P.a)
    assert np.ptp(E[..., 0, 0]) < 1e-8                   # homogeneous
    assert E[..., 0, 0].mean() == pytest.approx(0.5 * (l1 * l1 - 1), rel=1e-6)
    if multiple == 2.0:
        assert l1 < 0.85 and 0.79 < l1 < 0.80
        assert (1 - l1) > 1.18 * ta * P.E / P.E_v          # the linear law: 0.170; the lattice: 0.204


def test_dynamic_relaxation_reaches_the_law_at_twice_the_seed_tension(ti_f64):
    """The same state by the other path: the Taichi lattice (its ta_max raised to 0.2, so its stability
    bound covers the tension) relaxed dynamically with a drag, then stepped on without the drag: it stays
    finite, at the law's stretch (1e-4), no cube inverted."""
    ti = ti_f64
    from emtaichi.mechanics.lattice import Lattice

    P = LatticeParams.seed_slab(ta_max=0.2)
    shape = (4, 4, 4)
    lat = Lattice(P, shape, Fibers.uniform(0.0), active=True, drag=True)
    ta = ti.field(ti.f64, shape=shape)
    ta.fill(2.0 * SEED_PEAK_TA)
    lat.set_state(None, None, ta)
    Cv = math.sqrt(P.E_v / P.rho)
    r = lat.relax(1e-7 * 2.0 * SEED_PEAK_TA * P.E * P.a ** 2, gamma=2 * math.pi * Cv / (3 * P.a), ta=ta,
                  max_steps=40_000)
    assert r["converged"]
    lat.step(0.9 * lat.stability(0.0)["dt_max"], ta, n=2000, gamma=0.0)
    u = lat.u.to_numpy()
    assert np.isfinite(u).all() and np.isfinite(lat.v.to_numpy()).all()
    assert corner_jacobians(lat.reference_positions() + u).min() > 0
    l1, l2 = free_stretch(2.0 * SEED_PEAK_TA, P.p_bar)
    lx, ly = _stretches(u, P)
    assert lx == pytest.approx(l1, rel=1e-4) and ly == pytest.approx(l2, rel=1e-4)


# -- the validated limit ------------------------------------------------------------------------------
def test_a_karma_tension_beyond_the_limit_is_refused_naming_k_t(ti_f32):
    """The peak tension is linear in K_t; with the independent point model's peak (0.0979 at Re 0.8) and
    the 2 % tissue margin, the largest K_t is ta_max / (1.02 peak per K_t) = 0.0624 (1.50 times the seed's),
    0.0561 at Re 1.0; on a lattice without penalty the range's own tension (0.1339 < ta_max) binds. 2, 4
    and 8 times the seed's K_t are refused in one line that names K_t, the value and the limit; 1.45 times
    is accepted at Re 0.8 and refused at Re 1.0."""
    m = _em()
    from emtaichi.mechanics.validity import TensionRangeError

    shape, dx, dt = (4, 4, 4), 5e-4, 1e-4
    lp = LatticeParams.from_wave_speed(a=dx)
    for re_ in (0.8, 1.0):
        per_kt = point_model_peak_per_kt(re_)
        if re_ == 0.8:
            assert per_kt * SEED_K_T == pytest.approx(0.0979, abs=2e-4)
        allowed = 0.15 / (1.02 * per_kt)
        for mult in (2.0, 4.0, 8.0):
            with pytest.raises(TensionRangeError) as info:
                m.ElectroMechanics(shape, dx, dt, karma=KarmaParams(K_t=mult * SEED_K_T, Re=re_), lattice=lp)
            msg = _one_line(info.value)
            got = re.match(r"K_t must be <= ([0-9.e-]+), got ([0-9.e-]+): its peak active tension", msg)
            assert got, msg
            assert float(got.group(1)) == pytest.approx(allowed, rel=2e-3)
            assert float(got.group(2)) == pytest.approx(mult * SEED_K_T)
            assert "ta_max" in msg and "stability bound" in msg and "fiber stretch 0.85" in msg
            assert isinstance(info.value, ConfigError)
        if re_ == 0.8:
            assert allowed == pytest.approx(1.50 * SEED_K_T, rel=5e-3)
            m.ElectroMechanics(shape, dx, dt, karma=KarmaParams(K_t=1.45 * SEED_K_T), lattice=lp)
        else:
            assert allowed == pytest.approx(1.35 * SEED_K_T, rel=5e-3)
            with pytest.raises(TensionRangeError):
                m.ElectroMechanics(shape, dx, dt, karma=KarmaParams(K_t=1.45 * SEED_K_T, Re=1.0), lattice=lp)
    # no penalty: the free lattice reaches the range's end at Ta = 0.1339, below ta_max
    t0 = -law(0.85, 0.0)[0]
    assert t0 == pytest.approx(0.1339, abs=1e-4)
    with pytest.raises(TensionRangeError) as info:
        m.ElectroMechanics(shape, dx, dt, karma=KarmaParams(K_t=1.4 * SEED_K_T),
                           lattice=LatticeParams.from_wave_speed(a=dx, p_over_E=0.0))
    msg = _one_line(info.value)
    got = re.match(r"K_t must be <= ([0-9.e-]+), got", msg)
    assert float(got.group(1)) == pytest.approx(t0 / (1.02 * point_model_peak_per_kt(0.8)), rel=2e-3)
    assert "p/E = 0" in msg


def test_a_prescribed_tension_beyond_the_limit_is_refused_when_the_mechanics_start(ti_f64):
    """A prescribed tension of twice the seed's peak is refused when the mechanics start, in one line naming
    Ta, its value and the limit (ta_max); restricting it alone is not refused (a restriction has no range).
    (One set after the start is refused at the next step: the runtime test below.)"""
    m = _em()
    from emtaichi.mechanics.validity import TensionRangeError

    shape = (4, 4, 4)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            precision="f64")
    em.set_tension(np.full(shape, 2 * SEED_PEAK_TA))
    assert em.ta_cube.to_numpy() == pytest.approx(2 * SEED_PEAK_TA)
    with pytest.raises(TensionRangeError) as info:
        em.start_mechanics("quasistatic")
    msg = _one_line(info.value)
    assert msg.startswith("Ta must be <= 0.15, got a prescribed tension of 0.197: the lattice's ta_max, the "
                          "largest tension its stability bound covers"), msg
    assert not em.mech_on


# -- the runtime stop -----------------------------------------------------------------------------------
def _half_tension(shape, ta):
    """Node-indexed Ta on the half y < L/2 of the box (the nodes of the active cubes' layer included)."""
    a = np.zeros(shape)
    a[:, : shape[1] // 2, :] = ta
    return a


@pytest.mark.parametrize("mode", ["dynamic", "quasistatic"])
def test_a_run_pushed_out_of_the_range_stops_with_one_line(ti_f64, mode):
    """An active half beside a passive half (fibers along x; a wave front) strains its cubes beyond the free
    lattice: ramped up to ta_max, it crosses the fiber stretch 0.85 at a tension the independent numpy
    equilibrium puts below ta_max. Dynamic and quasi-static runs stop at the first strain evaluation past
    it with one line naming E_f, the cube, its position and the time; the fields are finite and no cube is
    inverted; the stop comes within one frame of the crossing."""
    m = _em()
    from emtaichi.mechanics.validity import StrainRangeError, TensionRangeError

    shape, dx = (6, 6, 4), 3e-4
    # the reference: numpy Newton on the same node-indexed tension, its smallest E_f against Ta
    P = LatticeParams.seed_slab()
    qs = _boxed_qs(P, shape)
    levels = np.linspace(0.13, 0.15, 5)
    ef_min = []
    for ta in levels:
        qs.solve(_half_tension(shape, ta))
        if ta == levels[0]:
            u_start = qs.u.copy()
        ef_min.append(green_lagrange(qs.u, P.a)[..., 0, 0].min())
    ef_min = np.array(ef_min)
    assert ef_min[0] > EF_LO > ef_min[-1]                # crosses the range's end below ta_max
    ta_cross = float(np.interp(-EF_LO, -ef_min, levels))

    em = m.ElectroMechanics(shape, dx, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            fibers=Fibers.uniform(0.0), precision="f64", mechanics_mode=mode)
    em.set_tension(_half_tension(shape, 0.13))
    if mode == "dynamic":             # from the reference's equilibrium (the start's solve: tested elsewhere)
        em.start_mechanics("rest")
        em.lat.set_state(u_start, None, em.ta_cube, t=em.t)
    else:
        em.start_mechanics("quasistatic", tol=1e-9)
    n_steps, frame = 100, 5                               # 0.13 -> 0.15 over 10 ms, a frame every 0.5 ms
    ramp = np.linspace(0.13, 0.15, n_steps + 1)
    stopped = None
    for s in range(n_steps):
        em.set_tension(_half_tension(shape, ramp[s]), _half_tension(shape, ramp[s + 1]))
        em.step()
        if (s + 1) % frame == 0:
            try:
                em.fiber_strain_nodes()
            except StrainRangeError as exc:
                stopped = (ramp[s + 1], exc)
                break
    assert stopped is not None
    ta_stop, exc = stopped
    msg = _one_line(exc)
    assert re.match(r"fiber strain E_f = -0\.1[0-9]+ \(fiber stretch 0\.84[0-9]+\) in mechanics cube "
                    r"\[\d, \d, \d\] \(x = [0-9.]+ mm, y = [0-9.]+ mm, z = [0-9.]+ mm\) at t = [0-9.e-]+ s, "
                    r"step \d+ \(\d+ of 75 cubes outside\): outside the lattice's validity range, fiber "
                    r"stretch 0\.85 to 1\.15", msg), msg
    assert f"t = {em.t:.6g} s" in msg
    assert 0.14 < ta_cross < 0.15
    assert ta_cross - 5e-4 <= ta_stop <= ta_cross + frame * (ramp[1] - ramp[0]) + 5e-4
    u = em.lat.u.to_numpy()
    assert np.isfinite(u).all() and np.isfinite(em.lat.v.to_numpy()).all()
    assert corner_jacobians(em.lat.reference_positions() + u).min() > 0
    # the cube named is one of those outside, and its centre is where the message says
    i, j, k = (int(v) for v in re.search(r"cube \[(\d), (\d), (\d)\]", msg).groups())
    em.fiber_stretch_range = None                         # unchecked: read the strain that stopped it
    ef = em.fiber_strain_cubes()
    assert ef[i, j, k] == pytest.approx(ef.min(), abs=1e-12) and ef.min() < EF_LO
    assert f"x = {(i + 0.5) * dx * 1e3:.4g} mm, y = {(j + 0.5) * dx * 1e3:.4g} mm" in msg
    # a prescribed tension raised past ta_max after the start is refused at the next step (quasi-static:
    # at the next strain evaluation), before it reaches the lattice
    em.fiber_stretch_range = m.ElectroMechanics.fiber_stretch_range
    em.set_tension(_half_tension(shape, 0.16))
    t_before = em.lat.t
    with pytest.raises(TensionRangeError, match=r"^Ta must be <= 0\.15, got a prescribed tension of 0\.16: "):
        em.step()
        em.fiber_strain_cubes()
    assert mode == "quasistatic" or em.lat.t == t_before


def test_a_non_finite_strain_is_the_watchdogs_one_line(ti_f64):
    """A non-finite E_f handed to the range check is reported as the watchdog does: NonFiniteError naming
    E_f, the cube and its centre."""
    m = _em()
    from emtaichi.core.watchdog import NonFiniteError

    shape = (4, 4, 4)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            precision="f64")
    ef = np.zeros((3, 3, 3))
    ef[1, 2, 0] = np.nan
    with pytest.raises(NonFiniteError, match=r"^non-finite value nan in field E_f\[1, 2, 0\] \(x = 0\.45 mm, "
                                             r"y = 0\.75 mm, z = 0\.15 mm\)"):
        em.check_strain_range(ef)
    em.check_strain_range(np.full((3, 3, 3), EF_LO + 1e-9))     # inside: nothing
