"""Implicit dynamics of the lattice (emtaichi.mechanics.implicit): Newmark's average acceleration on the
Taichi multigrid, against analytic and independent references.

- the probed operator equals the assembled ``K + c1 C + c0 M`` (numpy tangent, damping matrix, masses);
- a single free-vibration mode (from ``vibration.modes``) oscillates at Newmark's frequency,
  ``tan(w_num dt / 2) = w dt / 2``, with no loss of amplitude, and a damped one follows the scalar
  trapezoidal recurrence of ``x'' + g x' + w^2 x = 0`` (penalty off: then ``C = (c/k) K`` exactly, so the
  mode does not couple to others);
- the energy of an undamped lattice at four times the explicit stability bound is conserved to the order
  of its strain (exactly in the linear limit, as the rule conserves a quadratic energy);
- under a slowly ramped tension the dynamic state converges to the quasi-static solution as ``C^-2`` as
  the wave speed grows, and at the seed's estimate C = 353 m/s it is the quasi-static solution;
- a short driven run agrees with the explicit ``Lattice.step``, the difference falling as ``dt^2`` and
  below Newmark's relative frequency error of the lowest mode.

Boxes are 7 x 6 x 5 nodes; ``mg_coarse_dofs`` is lowered so that they have two multigrid levels.
"""

import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.implicit import (BETA, GAMMA, ImplicitLattice, NewmarkParams, newmark_dt,
                                         newmark_frequency)
from emtaichi.mechanics.kept_tangent import ConvergenceError
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.multigrid import stencil_to_bsr
from emtaichi.mechanics.quasistatic import QuasiStatic
from emtaichi.mechanics.supports import remove_rigid
from test_quasistatic import _smooth_ta  # the tests folder is on the path (no package)

SHAPE = (7, 6, 5)
P = LatticeParams.seed_slab()
MG = dict(mg_coarse_dofs=300)   # two levels on SHAPE: 7x6x5 > 4x4x3


def _modal(im, phi, u):
    """The mass-weighted projection of ``u`` on the mode ``phi``."""
    m = im.mass[..., None]
    return float(np.sum(m * phi * u) / np.sum(m * phi * phi))


def test_probed_operator_is_the_assembled_k_c_m(ti_f64):
    """The multigrid's fine stencil of ``NewmarkOperator`` at the reference (rotating fibers, a
    non-uniform tension, dampers, penalty) equals ``K + (gamma / (beta dt)) C + M / (beta dt^2)`` formed
    from the numpy assembly's tangent and damping matrix and the lumped masses, to f64 round-off."""
    im = ImplicitLattice(P, SHAPE, Fibers.rotating(), active=True,
                         newmark=NewmarkParams(mg_precision="f64", **MG))
    ta = _smooth_ta(SHAPE, 0.1)
    im.state(ta=ta)                                   # primes the lattice at u = 0 under ta
    dt = 4e-5
    im.build_operator(dt)
    A_mg = stencil_to_bsr(im.mg.stencil(0)).toarray()
    qs = QuasiStatic(P, SHAPE, Fibers.rotating(), active=True)
    _, K = qs.evaluate(np.zeros(SHAPE + (3,)), qs.tension(ta), tangent=True)
    C = qs.damping_matrix()
    M = np.diag(np.repeat(qs.mass.reshape(-1), 3))
    A = K.toarray() + GAMMA / (BETA * dt) * C.toarray() + M / (BETA * dt * dt)
    assert np.abs(A_mg - A).max() < 1e-12 * np.abs(A).max()
    # the damping and mass terms are not negligible here (the check would not see them otherwise)
    assert np.abs(GAMMA / (BETA * dt) * C.toarray()).max() > 1e-3 * np.abs(A).max()


def test_undamped_mode_has_newmarks_period_and_keeps_its_amplitude(ti_f64):
    """The lowest elastic mode of a free box (penalty on, no dampers), started at rest with an amplitude
    of 1e-5 a (linear: the geometric nonlinearity is of relative order 1e-5 in the force, 1e-10 in the
    frequency), at ``dt`` = a tenth of its period: the modal amplitude is ``cos(n theta)`` with Newmark's
    ``theta = 2 atan(w dt / 2)`` (here 3.1 % below the exact ``w dt``, which the check resolves 30000
    times over) to 1e-6 (the solve's tolerance 1e-9 of the force scale per step, accumulated over 30
    steps), so the period lengthens by Newmark's factor and no amplitude is lost."""
    qs = QuasiStatic(P, SHAPE, Fibers.rotating(), penalty=True, active=False)
    md = qs.modes(n=1, inverse="lu", eig_tol=1e-12)
    w = float(md["omega"][0])
    phi = md["vectors"][:, 0].reshape(SHAPE + (3,))
    phi = phi / np.abs(phi).max()
    nm = NewmarkParams(tol=1e-9, mode_fraction=0.1, **MG)
    dt = newmark_dt(w / (2 * math.pi), 2 * math.pi / w, nm)
    assert dt == pytest.approx(0.1 * 2 * math.pi / w, rel=1e-12)
    im = ImplicitLattice(P, SHAPE, Fibers.rotating(), damping=False, penalty=True, newmark=nm)
    amp = 1e-5 * P.a
    st = im.state(u=amp * phi)
    q = [_modal(im, phi, st.u) / amp]
    for _ in range(30):
        im.step(st, st, dt)
        q.append(_modal(im, phi, st.u) / amp)
    theta = newmark_frequency(w, dt) * dt
    assert abs(theta - w * dt) > 0.03 * w * dt
    n = np.arange(len(q))
    assert np.abs(np.array(q) - np.cos(n * theta)).max() < 1e-6
    assert np.abs(np.array(q) - np.cos(n * w * dt)).max() > 0.3     # the exact period is resolved apart


def test_damped_mode_follows_the_newmark_recurrence(ti_f64):
    """Without the penalty the dampers are ``c/k`` times the springs, ``C = (c/k) K``, so a mode of ``K``
    is one of the damped lattice with ``g = (c/k) w^2`` (``vibration.modes``' gamma). Started at rest
    (1e-5 a), its modal amplitude follows the trapezoidal rule's recurrence for ``x'' + g x' + w^2 x = 0``
    (``y_{n+1} = (I - dt L / 2)^-1 (I + dt L / 2) y_n``, ``L = [[0, 1], [-w^2, -g]]``, computed here in
    numpy) to 1e-6; D_e is 0.3 of the seed's so that the mode rings for several periods (its envelope
    ``exp(-g t / 2)`` falls to about 0.55 in the 3 periods run)."""
    Pd = LatticeParams.from_wave_speed(C=5.0, D_e=3.3e-4)
    qs = QuasiStatic(Pd, SHAPE, Fibers.rotating(), penalty=False, active=False)
    md = qs.modes(n=1, inverse="lu", eig_tol=1e-12)
    w, g = float(md["omega"][0]), float(md["gamma"][0])
    assert g == pytest.approx(Pd.c / Pd.k * w * w, rel=1e-6)
    phi = md["vectors"][:, 0].reshape(SHAPE + (3,))
    phi = phi / np.abs(phi).max()
    dt = 0.1 * 2 * math.pi / w
    im = ImplicitLattice(Pd, SHAPE, Fibers.rotating(), damping=True, penalty=False,
                         newmark=NewmarkParams(tol=1e-9, **MG))
    amp = 1e-5 * Pd.a
    st = im.state(u=amp * phi)
    L = np.array([[0.0, 1.0], [-w * w, -g]])
    B = np.linalg.solve(np.eye(2) - 0.5 * dt * L, np.eye(2) + 0.5 * dt * L)
    y = np.array([1.0, 0.0])
    err = 0.0
    for _ in range(30):
        im.step(st, st, dt)
        y = B @ y
        err = max(err, abs(_modal(im, phi, st.u) / amp - y[0]))
    assert err < 1e-6
    assert math.hypot(y[0], y[1] / w) < 0.7              # it did decay, by the lattice's own dampers


@pytest.mark.slow   # the default suite's 20 minutes: the mode tests keep Newmark's arithmetic in it
def test_undamped_energy_is_conserved_to_the_order_of_the_strain(ti_f64):
    """A free box without dampers and penalty (its energy, springs plus kinetic, is then exact), started
    from random displacements at rest, stepped at four times the explicit lattice's stability bound (every
    mode up to the grid's highest excited) for 100 steps: the average-acceleration rule conserves the
    quadratic energy of a linear system exactly, so the total energy may change only by the springs'
    geometric nonlinearity, of the relative order of the strain: within 10 amp at amplitudes 1e-6 a
    and 1e-3 a (a numerically damped or growing rule would lose or gain a fraction independent of the
    amplitude). A solve held to one chord step at a tolerance below round-off raises ConvergenceError."""
    lat = Lattice(P, SHAPE, precision="f64", damping=False, penalty=False)
    dt = 4 * lat.stability()["dt_max"]
    im = ImplicitLattice.from_lattice(lat, NewmarkParams(tol=1e-10, **MG))
    w = np.random.default_rng(1).standard_normal(SHAPE + (3,))
    for amp in (1e-6, 1e-3):
        st = im.state(u=amp * P.a * w)
        E0 = im.energy(st)["total"]
        dE = 0.0
        for _ in range(100):
            im.step(st, st, dt)
            dE = max(dE, abs(im.energy(st)["total"] / E0 - 1))
        assert dE < 10 * amp, amp
    im.newmark = NewmarkParams(tol=1e-15, max_iter=1, **MG)
    with pytest.raises(ConvergenceError, match="did not converge in 1 chord steps"):
        im.step(st, st, dt)


def _ramp_against_quasistatic(speeds):
    """The difference (relative L2 of u, rigid motion removed) at T = 1 ms between the implicit lattice
    and the quasi-static equilibrium under a non-uniform tension (rotating fibers, Ta up to 0.05)
    ramped in as ``(1 - cos(pi t / T)) / 2`` from rest, in 20 steps of 50 us (fixed: chosen for the
    load, not the modes), dampers at the seed's D_e, for each wave speed (m/s) in ``speeds``."""
    ta = _smooth_ta(SHAPE, 0.05)
    T, n = 1e-3, 20
    im = None
    errs = {}
    for C in speeds:
        Pc = LatticeParams.from_wave_speed(C=C)
        qs = QuasiStatic(Pc, SHAPE, Fibers.rotating(), active=True, tol=1e-10)
        qs.solve(ta)
        if im is None:
            im = ImplicitLattice(Pc, SHAPE, Fibers.rotating(), active=True,
                                 newmark=NewmarkParams(tol=1e-9, **MG))
        else:
            im.set_params(Pc)
        st = im.state(ta=0.0 * ta)
        im.run(st, T / n, n, ta=lambda t: ta * 0.5 * (1 - math.cos(math.pi * min(t, T) / T)))
        u = remove_rigid(st.u, qs.reference_positions(), im.mass)
        errs[C] = np.linalg.norm(u - qs.u) / np.linalg.norm(qs.u)
    return errs


def test_at_the_seeds_estimated_wave_speed_the_dynamics_is_quasistatic(ti_f64):
    """:func:`_ramp_against_quasistatic` at C = 5 m/s (the seed's lattice: the box's lowest mode, 790 Hz,
    is 1.6 ms, so a 1 ms ramp drives it: more than 5 % from quasi-static) and at the seed's estimate of
    the tissue's C = 353 m/s, where the lowest mode is near 56 kHz (``w dt`` = 18: unresolved, and not
    damped by the rule): there the state is the quasi-static one to 1e-4 (the difference falls as
    ``C^-2``, below: 4.5e-3 at 20 m/s scaled by (20/353)^2 is 1.4e-5)."""
    errs = _ramp_against_quasistatic((5.0, 353.0))
    assert errs[5.0] > 0.05 and errs[353.0] < 1e-4, errs


@pytest.mark.slow
def test_converges_to_the_quasistatic_solution_as_the_wave_speed_grows(ti_f64):
    """:func:`_ramp_against_quasistatic`: the dynamic state differs from the equilibrium by the inertia and
    the viscous lag, both ``1 / C^2`` at fixed D_e (``u'' / w^2`` and ``(c/k) u'``): each doubling of C
    from 5 m/s cuts the difference by at least 3 (about 4 expected)."""
    errs = _ramp_against_quasistatic((5.0, 10.0, 20.0))
    assert errs[10.0] < errs[5.0] / 3 and errs[20.0] < errs[10.0] / 3, errs


@pytest.mark.slow
def test_short_driven_run_agrees_with_the_explicit_lattice(ti_f64):
    """The seed's material (C 5 m/s, D_e 11 cm^2/s) on the box, a rotating spiral of tension at 200 Hz
    ramped in over 2.5 ms, 5 ms, outputs every ms; the explicit ``Lattice.step`` at 0.9 of its stability
    bound (7.2 us) is the reference. Both schemes are second order; the implicit one's step is 9 to 17
    times longer, so the difference is its error: halving its step (mode_fraction 0.1 to 0.05 of the
    lowest mode's period, 790 Hz) divides the largest difference over the outputs by 3 to 5.5 (4
    expected), and at the default 0.05 it is below Newmark's relative frequency error of that mode,
    ``(w dt)^2 / 12``, plus Verlet's ``(w dt_e)^2 / 24``, of the largest displacement."""
    f, Tr, out, nout = 200.0, 2.5e-3, 1e-3, 5

    def ta(t):
        return _smooth_ta(SHAPE, 0.05, 2 * math.pi * f * t) * 0.5 * (1 - math.cos(math.pi * min(t, Tr) / Tr))

    import taichi as ti

    lat = Lattice(P, SHAPE, Fibers.rotating(), precision="f64", active=True)
    taf = ti.field(ti.f64, shape=SHAPE)
    taf.from_numpy(ta(0.0))
    lat.set_state(None, None, taf)
    ne = math.ceil(out / (0.9 * lat.stability()["dt_max"]))
    dte = out / ne
    ref = []
    for _ in range(nout):
        for _ in range(ne):
            taf.from_numpy(ta(lat.t + dte))
            lat.step(dte, taf)
        ref.append(lat.u.to_numpy())
    qs = QuasiStatic(P, SHAPE, Fibers.rotating(), active=True)
    w1 = float(qs.modes(n=1, inverse="lu")["omega"][0])
    im = ImplicitLattice.from_lattice(lat, NewmarkParams(tol=1e-8, **MG))
    diff, dts = {}, {}
    for frac in (0.1, 0.05):
        dt = newmark_dt(w1 / (2 * math.pi), out, NewmarkParams(mode_fraction=frac))
        st = im.state(ta=ta(0.0))
        d = 0.0
        for r in ref:
            im.run(st, dt, int(round(out / dt)), ta)
            d = max(d, np.abs(st.u - r).max())
        diff[frac], dts[frac] = d, dt
    umax = max(np.abs(r).max() for r in ref)
    ratio = diff[0.1] / diff[0.05]
    assert 3.0 < ratio < 5.5, (diff, ratio)
    bound = ((w1 * dts[0.05]) ** 2 / 12 + (w1 * dte) ** 2 / 24) * umax
    assert diff[0.05] < bound, (diff, bound)


def test_bad_input_is_refused_in_one_line(ti_f64):
    """Step rule, parameters, steps, tensions and lattices the implicit lattice cannot take: ConfigError
    naming the parameter and the value."""
    with pytest.raises(ConfigError, match="mode_hz must be a positive finite number"):
        newmark_dt(0.0, 1e-3)
    with pytest.raises(ConfigError, match="output_interval must be a positive finite number"):
        newmark_dt(10.0, -1.0)
    with pytest.raises(ConfigError, match="mode_fraction"):
        NewmarkParams(mode_fraction=0.5)
    with pytest.raises(ConfigError, match="mg_precision"):
        NewmarkParams(mg_precision="f16")
    assert newmark_dt(16.4, 5e-3) == pytest.approx(5e-3 / 2)           # the output rule binds
    assert newmark_dt(100.0, 5e-3) == pytest.approx(5e-3 / 10)         # the mode rule: T / 20
    lat = Lattice(P, (4, 4, 3), precision="f64", clamp={"x-": "x"})
    with pytest.raises(ConfigError, match="clamp is set"):
        ImplicitLattice.from_lattice(lat)
    im = ImplicitLattice(P, (4, 4, 3), penalty=False, newmark=NewmarkParams(**MG))
    st = im.state()
    with pytest.raises(ConfigError, match="dt must be a positive finite number"):
        im.step(st, st, 0.0)
    with pytest.raises(ConfigError, match="active=False"):
        im.step(st, st, 1e-5, ta=np.zeros((4, 4, 3)))
    with pytest.raises(ConfigError, match="u must be finite with shape"):
        im.state(u=np.zeros((4, 4, 2, 3)))
