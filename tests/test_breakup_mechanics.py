"""Breakup with mechanics: a small coupled box at Re = 1.0, f32 against f64.

Both tests run with ``-m slow`` (the default suite keeps the f32 slab's finiteness, test_slab_scenes.py).
The box: 40 x 40 x 6 excitation nodes at a = 0.6 mm (2.4 x 2.4 x 0.3 cm; the long one: the 48 x 48 x 6
slab of the excitation-only hard case), fibers rotating through the wall, Karma Re = 1.0, dt 0.2 ms,
the seed's S1-S2 (S2 at 0.35 s), and the mass-spring lattice at 2a (the seed's slab material, 4
substeps per step) switched on at t = 0, when the tissue is at rest and Ta = 0, so that the undeformed
lattice is the exact equilibrium (no jolt, no solver). Each precision runs in its own ``ti.init`` (as
``test_breakup_re1_f32_agrees_with_f64``); beside the coupled run, in the same runtime, an
excitation-only :class:`~emtaichi.excitation.karma.Excitation` with the same stimuli is the independent
reference of how far f32 and f64 excitation trajectories drift apart.

What is asserted, and why:

- finite: two watchdogs (U, v, Ta of the excitation; u, v of the lattice) every 100 steps; U and v in
  range; every mechanics cube's exact (trilinear) volume positive at every 10 ms sample.
- the ordered phase (t <= 0.45 s: the plane wave, S2, the scroll's first rotation; the reference's
  max |dU| stays below 0.05 there, measured 0.02): the fiber strain of f32 and f64 agrees node by
  node within what the excitation's own f32/f64 difference explains. The mechanics is coupled one
  way, stable, damped and quasi-static at these frequencies: E_f = G[Ta], a linear, smoothing
  response to the tension (its static gain E / E_v = 0.86 is the measured ratio of the strain's
  fluctuation to the tension's, 0.86 / 0.85), plus its own f32 rounding. With
  ``rE(t) = max|E32 - E64| / std(E64)`` and ``R(t) = sup_{t' <= t} max|Ta32 - Ta64| / std(Ta64)`` of
  the reference (the sup because the lattice remembers the past tension; Ta, not U, since U's
  difference decays at rest while Ta's accumulated rounding stays), the bound is
  ``rE <= C R + F`` with C = 1 (the mechanics adds no growth) and F the lattice's own rounding, a
  random walk of a few (3) unit roundoffs per substep: ``F = 3 u32 sqrt(n_substeps) max|E| / std(E)``.
  Measured (40 box): rE / (R + F) <= 0.25; before S2 R and F are both accumulated rounding (R 1e-7
  to 6e-6, F up to 5e-5) and rE lies between them; from S2 on the excitation's sensitivity lifts R to 4e-4 - 9e-3 while
  rE stays at 2e-5 - 1.2e-4 (rE / R <= 0.09, 0.11 on the slab): the strain averages the single-node Ta
  differences (a node crossing the tension's rate switch one step apart) over mechanics cubes and
  through the elastic response.
- afterwards, statistics, not trajectories, over a window where the excitation is active everywhere
  (on a tissue at rest the phase's "filaments" are rounding noise): the mean number of electrical
  filaments above the single scroll's 1 (more than 2) and equal within a bound, and the strain's RMS
  (spatial standard deviation of E_f per sample, averaged) within 20 %. The filament count is an
  excitation statistic (the coupling is one way); in boxes this small it has long-lived regimes:
  over independent 1 s windows (6 S2 times x 2 precisions, excitation only) its mean varies by 17 %
  (sd) on the 48 slab and 39 % on the 40 box, so the difference of two independent windows has an sd
  of 24 % on the slab: 50 % there (about 2 sd). The default's window, 0.5 - 0.7 s, is early in the
  breakup, where the two runs are still correlated (RMS dU 7 % of U's spread, the counts equal in 71 %
  of the samples): 30 %, the excitation-only hard case's bound. The strain RMS is steadier: 0.6 s
  windows of a 5 s coupled run vary by 5 % (sd), 7 % for a difference; 20 % is about 3 sd.
  Measured: 40 box, 0.5 - 0.7 s: 4.19 and 4.19 filaments, RMS 0.2 % apart; 48 slab, 1.0 - 2.0 s
  (RMS dU 0.96 of U's spread: separated): 9.94 and 10.23 filaments (3 %), RMS 0.06 % apart.

Cost (the shared 2-core machine, warm Taichi cache): the default is 23 - 24 s of CPU time, about 12 s
per precision, half of it Taichi's compilation of the coupled step's two kernel variants and the other
kernels (the offline cache skips only the LLVM part); wall time 36 s at a load of 5 (55 - 60 s while
the load was 6 and another run of this module shared the cores). The slow one: 46 s of CPU time, 55 s.
"""

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest

from emtaichi.core.fibers import Fibers

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

DX, DT = 0.6e-3, 0.2e-3
SAMPLE = 50                  # steps between samples (10 ms)
T_ORDERED = 0.45             # s: end of the ordered phase


def _run(ti, precision, shape, t_end):
    """The coupled box and, over the ordered phase, the excitation-only reference in one runtime;
    samples every 10 ms."""
    from emtaichi.analysis.filaments import find_filaments
    from emtaichi.coupled.electromechanics import ElectroMechanics
    from emtaichi.excitation.karma import Excitation, KarmaParams
    from emtaichi.mechanics.lattice_numpy import cube_corners, hex_volume
    from emtaichi.excitation.stimulus import s1s2
    from emtaichi.core.watchdog import Watchdog

    karma = KarmaParams(Re=1.0)
    em = ElectroMechanics(shape, DX, DT, karma=karma, fibers=Fibers.rotating(), precision=precision,
                          mech_coarsen=2, mechanics_mode="dynamic")
    ref = Excitation(shape, DX, params=karma, fibers=Fibers.rotating(), precision=precision)
    em.start_mechanics("rest")               # t = 0: at rest, Ta = 0, the undeformed lattice is exact
    lat, am = em.lat, em.m * DX
    assert em.n_sub == 4                     # _rounding_floor counts 4 substeps per step
    sched = s1s2(shape, DX)
    wd_ex = Watchdog({"U": lambda: em.ex.U, "v": em.ex.v, "Ta": lambda: em.ex.Ta}, spacing=DX, every=100)
    wd_mech = Watchdog({"u": lat.u, "v_mech": lat.v}, spacing=am, origin=em.mech_offset, every=100)
    x_ref = lat.reference_positions()
    out = {k: [] for k in ("t", "E", "U", "U_ref", "Ta_ref", "n", "vol_min")}
    nsteps = int(round(t_end / DT))
    n_ref = int(round(T_ORDERED / DT))
    for s in range(1, nsteps + 1):
        if em.t <= sched.t_end + DT:
            sched.apply(em.ex, em.t, DT)
            sched.apply(ref, ref.t, DT)
        em.step(1)
        if s <= n_ref:
            ref.step(DT)
        wd_ex.check(em.t, s)
        wd_mech.check(em.t, s)
        if s % SAMPLE == 0:
            st = em.ex.state()
            U, v = st["U"].astype(np.float64), st["v"].astype(np.float64)
            assert -0.05 < U.min() and U.max() < 4.5 and v.min() > -1e-6
            ph = np.arctan2(v - v.mean(), U - U.mean())
            x = x_ref + lat.u.to_numpy().astype(np.float64)
            out["t"].append(em.t)
            out["E"].append(em.fiber_strain_nodes().astype(np.float64))
            out["U"].append(st["U"].astype(np.float32))
            out["n"].append(len(find_filaments(ph[None])))
            out["vol_min"].append(float(hex_volume(cube_corners(x)).min() / am ** 3))
            if s <= n_ref:
                rs = ref.state()
                out["U_ref"].append(rs["U"].astype(np.float64))
                out["Ta_ref"].append(rs["Ta"].astype(np.float64))
    assert wd_ex.checks == nsteps // 100 and wd_mech.checks == nsteps // 100
    return {k: np.asarray(v) for k, v in out.items()}


def _both(shape, t_end):
    import taichi as ti

    out = {}
    for prec in ("f32", "f64"):
        _init_taichi(prec)     # the fixtures' initialisation, one per precision
        try:
            out[prec] = _run(ti, prec, shape, t_end)
        finally:
            ti.reset()
    return out["f32"], out["f64"]


def _differences(a, b):
    """Per sample of the ordered phase: ``rE``, ``rTa``, ``rU`` (the largest f32 - f64 difference over
    the nodes, over the f64 field's standard deviation across the ordered phase)."""
    o = b["t"] <= T_ORDERED + 1e-9

    def rel(x, y):
        d = np.abs(x - y).reshape(x.shape[0], -1).max(axis=1)
        return d / y.std()

    return rel(a["E"][o], b["E"][o]), rel(a["Ta_ref"], b["Ta_ref"]), rel(a["U_ref"], b["U_ref"])


def _rounding_floor(b):
    """``F(t)``: the lattice's own f32 rounding, a random walk of a few (3) unit roundoffs per substep,
    relative to the strain (``max |E|``) and normalised as ``rE`` is."""
    o = b["t"] <= T_ORDERED + 1e-9
    E = b["E"][o]
    n_sub = 4 * np.round(b["t"][o] / DT)           # the lattice's substeps so far (4 per step)
    return 3 * 2.0 ** -24 * np.sqrt(n_sub) * np.abs(E).reshape(E.shape[0], -1).max(axis=1) / E.std()


def _check(a, b, late, count_rel, rms_rel):
    """The assertions common to both lengths (module docstring); returns what was measured."""
    t = b["t"]
    np.testing.assert_array_equal(a["t"], t)
    # finite and not inverted
    assert np.isfinite(a["E"]).all() and np.isfinite(b["E"]).all()
    assert a["vol_min"].min() > 0 and b["vol_min"].min() > 0, (a["vol_min"].min(), b["vol_min"].min())
    # ordered phase: node by node, within R(t) + F(t) (module docstring)
    o = t <= T_ORDERED + 1e-9
    assert o.sum() == a["U_ref"].shape[0] == b["U_ref"].shape[0] >= 40
    dU_ref = np.abs(a["U_ref"] - b["U_ref"]).max()
    assert dU_ref < 0.05, dU_ref                                     # the reference: still ordered
    rE, rTa, rU = _differences(a, b)
    R = np.maximum.accumulate(rTa)
    F = _rounding_floor(b)
    assert (R > 0).all()
    k = int(np.argmax(rE / (R + F)))
    assert np.all(rE <= R + F), (t[k], rE[k], R[k], F[k])          # C = 1
    # afterwards: statistics, over a window where the excitation is still active everywhere (a
    # resting box would make the phase's filaments rounding noise)
    w = (t >= late[0] - 1e-9) & (t <= late[1] + 1e-9)
    for x in (a, b):
        assert x["U"][w].reshape(w.sum(), -1).std(axis=1).min() > 0.5
    n32, n64 = a["n"][w].mean(), b["n"][w].mean()
    assert n32 > 2 and n64 > 2, (n32, n64)                           # broken up: one scroll is 1
    assert n32 == pytest.approx(n64, rel=count_rel), (n32, n64)
    rms32 = a["E"][w].reshape(w.sum(), -1).std(axis=1).mean()
    rms64 = b["E"][w].reshape(w.sum(), -1).std(axis=1).mean()
    assert rms32 == pytest.approx(rms64, rel=rms_rel), (rms32, rms64)
    d = (a["U"][w].astype(np.float64) - b["U"][w]).reshape(w.sum(), -1)
    return {"rE": rE, "rTa": rTa, "rU": rU, "R": R, "F": F, "n": (n32, n64), "rms": (rms32, rms64),
            "late_dU_rms_over_std": float(np.sqrt((d ** 2).mean()) / b["U"][w].std())}


@pytest.mark.slow   # 23 s of CPU, 30 to 70 s of wall time on the 2-core CI machine: past the suite's budget
def test_breakup_with_mechanics_f32_agrees_with_f64():
    """40 x 40 x 6, 0.7 s: finite, volumes positive, the ordered phase's strain node by node within
    R + F of f64 (the reference's tension difference and the lattice's rounding), and over
    0.5 - 0.7 s the mean filament count (30 %) and the strain's RMS (20 %) of f32 and f64 agree."""
    a, b = _both((40, 40, 6), 0.7)
    _check(a, b, late=(0.5, 0.7), count_rel=0.3, rms_rel=0.2)


@pytest.mark.slow
def test_breakup_with_mechanics_f32_agrees_with_f64_long():
    """48 x 48 x 6 (the excitation-only hard case's slab), 2.0 s: as the default, with the statistics
    over 1.0 - 2.0 s, where the trajectories have separated (the RMS difference of U is more than
    half that of two unrelated states, sqrt(2) times U's spread; measured 0.96 of the spread): mean
    filament count within 50 %, strain RMS within 20 %."""
    a, b = _both((48, 48, 6), 2.0)
    m = _check(a, b, late=(1.0, 2.0), count_rel=0.5, rms_rel=0.2)
    assert m["late_dU_rms_over_std"] > 0.7, m["late_dU_rms_over_std"]
