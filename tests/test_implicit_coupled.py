"""mechanics_mode = implicit: the coupled stepper with Newmark's implicit lattice, against independent
references.

- at the seed's estimate of the tissue's wave speed (C = 353 m/s) the coupled implicit run under a
  ramped tension is the quasi-static equilibrium of the same coupled system (the other mode's solver);
- at the lattice's C = 5 m/s it follows the explicit coupled lattice, the difference falling as ``dt^2``
  when the implicit step halves (slow set);
- a run stopped at a checkpoint and continued in a fresh stepper ends where the uninterrupted one does,
  to the step's tolerance (the Newmark operator is rebuilt, not stored);
- the step is a whole number of excitation steps dividing the output interval; a mask, a fiber field and
  bad steps are refused in one line.

Boxes are 7 x 6 x 5 nodes, one multigrid level (a sparse LU): the tests are about the coupling, the
implicit lattice's own numerics are tests/test_implicit.py's.
"""

import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.implicit import NewmarkParams
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.supports import remove_rigid

SHAPE = (7, 6, 5)
DX = 3e-4


def _em(C, mode, dt=5e-5, tol=1e-9):
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics

    lp = LatticeParams.from_wave_speed(C=C, a=DX)
    em = ElectroMechanics(SHAPE, DX, dt, Effects.parse("mechanics", prescribed_tension=True), lattice=lp,
                          fibers=Fibers.rotating(), precision="f64", mechanics_mode=mode)
    em.newmark = NewmarkParams(tol=tol)
    return em


def _pattern():
    """A smooth, non-uniform node tension (Ta / E up to 0.05): a gradient along x times a bump in y."""
    x, y, z = np.meshgrid(*[np.linspace(0.0, 1.0, n) for n in SHAPE], indexing="ij")
    return 0.05 * (0.4 + 0.6 * x) * (0.6 + 0.4 * np.cos(math.pi * (y - 0.5)))


def _ramp(t, T=1e-3):
    return 0.5 * (1.0 - math.cos(math.pi * min(t, T) / T))


def _run_ramp(em, n_steps, ta, start=True):
    """Steps of the excitation interval, the tension ramped in over 1 ms (each interval from its start
    value to its end value, as the scenes' tension)."""
    if start:
        em.set_tension(0.0 * ta)
        em.start_mechanics("rest")
    for _ in range(n_steps):
        t = em.t
        em.set_tension(ta * _ramp(t), ta * _ramp(t + em.dt))
        em.step()


def _u(em):
    return em.lat.u.to_numpy().astype(np.float64)


def test_at_the_seeds_estimated_wave_speed_the_coupled_implicit_run_is_quasistatic(ti_f64):
    """C = 353 m/s: the box's lowest mode is near 56 kHz, so a 1 ms ramp in 20 implicit steps of 50 us
    leaves the state at the equilibrium to ``(f / f_1)^2`` (1e-5 here; the implicit lattice alone measured
    4e-6). The reference is the quasi-static mode's solver on the same coupled system under the ramp's
    final tension, to 1e-10. It is compared mid-ramp (0.5 ms) as well as at its end: there the tension
    grows by 16 % of itself per step, so a tension taken a step early or late would miss by 1e-2.
    """
    ta = _pattern()
    em = _em(353.0, "implicit")
    assert em.set_implicit_step(5e-5) == pytest.approx(5e-5)
    ref = _em(353.0, "quasistatic")
    for n in (10, 10):
        _run_ramp(em, n, ta, start=em.t == 0.0)
        ref.set_tension(ta * _ramp(em.t))
        u_ref, _ = ref.equilibrium(tol=1e-10)
        X = ref.quasistatic_solver().reference_positions()
        u = remove_rigid(_u(em), X, em.implicit.mass)
        err = np.linalg.norm(u - u_ref) / np.linalg.norm(u_ref)
        assert err < 1e-4, (em.t, err)
    assert em.implicit_steps == 20 and em.mech_substeps_done == 0


def test_the_step_divides_the_output_interval_and_bad_input_is_refused(ti_f64):
    em = _em(5.0, "implicit", dt=1e-4)
    assert em.set_implicit_step(1e-3, output_dt=5e-3) == pytest.approx(1e-3)     # 10 of 50 steps
    assert em.set_implicit_step(1.5e-3, output_dt=5e-3) == pytest.approx(1e-3)   # 15 does not divide 50
    assert em.set_implicit_step(3e-3, output_dt=5e-3) == pytest.approx(2.5e-3)
    assert em.set_implicit_step(1e-5) == pytest.approx(1e-4)                     # at least one step
    for bad, match in ((0.0, "dt_max must be a positive"), (float("nan"), "dt_max must be a positive")):
        with pytest.raises(ConfigError, match=match):
            em.set_implicit_step(bad)
    with pytest.raises(ConfigError, match="output_dt must be a whole number of steps"):
        em.set_implicit_step(1e-3, output_dt=2.5e-4)
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics

    with pytest.raises(ConfigError, match="mechanics_mode implicit needs the whole box.*a tissue mask"):
        ElectroMechanics(SHAPE, DX, 1e-4, Effects.parse("mechanics", prescribed_tension=True),
                         fibers=Fibers.uniform(0.0), mechanics_mode="implicit", mask=np.ones(SHAPE, bool))
    with pytest.raises(ConfigError, match="mechanics_mode must be one of dynamic, quasistatic, implicit"):
        ElectroMechanics(SHAPE, DX, 1e-4, mechanics_mode="newmark")


@pytest.mark.slow
def test_a_resumed_implicit_run_ends_where_the_uninterrupted_one_does(ti_f64):
    """Implicit steps of two excitation steps; a checkpoint (state_dict) taken after 7 of 16 excitation
    steps, i.e. inside an implicit step's interval, loaded into a fresh stepper: the rest of the run ends
    at the uninterrupted run's state to within the steps' tolerance. Each step is solved to 1e-9 of its
    force scale (about 1e-9 of u, since the operator is about the stiffness); the resumed run rebuilds
    its operator, so its chord steps differ: 1e-6 of max |u| allows the steps' differences a
    thousandfold."""
    ta = _pattern()
    a = _em(5.0, "implicit")
    a.set_implicit_step(1e-4)
    _run_ramp(a, 7, ta)
    d = a.state_dict()
    assert d["_implicit_phase"] == 1 and d["implicit_steps"] == 3
    _run_ramp(a, 9, ta, start=False)
    b = _em(5.0, "implicit")
    b.set_implicit_step(1e-4)
    b.set_tension(0.0 * ta)
    b.start_mechanics("rest")
    b.load_state_dict(d)
    assert b.t == pytest.approx(7 * 5e-5) and b.implicit_steps == 3
    _run_ramp(b, 9, ta, start=False)
    ua, ub = _u(a), _u(b)
    assert np.abs(ua).max() > 1e-7
    assert np.abs(ua - ub).max() < 1e-6 * np.abs(ua).max()
    assert b.implicit_steps == a.implicit_steps == 8


@pytest.mark.slow
def test_the_coupled_implicit_run_follows_the_explicit_lattice_as_dt_squared(ti_f64):
    """C = 5 m/s, the lattice's own speed: the box's lowest mode (about 790 Hz, period 1.3 ms) rings after
    the 1 ms ramp. Over 2 ms the implicit run against the explicit coupled lattice (substeps of about
    7 us, interpolated tension; its own error is (7/50)^2 of the implicit one's): Newmark's error is the
    period error ``(w dt)^2 / 12`` of the ringing modes, so halving the implicit step (100 to 50 us) cuts
    the difference about 4-fold (3 to 5.5 asserted, as the implicit lattice's own test), and at 50 us it
    is below the lowest mode's relative period error times its phase over the run, 2 pi (t / T)
    (w dt)^2 / 12 = 0.04."""
    ta = _pattern()
    n = 80                              # 2 ms of 25 us excitation steps
    ref = _em(5.0, "dynamic", dt=2.5e-5)
    _run_ramp(ref, n, ta)
    u_ref = _u(ref)
    errs = {}
    for dt_i in (1e-4, 5e-5):
        em = _em(5.0, "implicit", dt=2.5e-5)
        em.set_implicit_step(dt_i)
        _run_ramp(em, n, ta)
        errs[dt_i] = np.linalg.norm(_u(em) - u_ref) / np.linalg.norm(u_ref)
    ratio = errs[1e-4] / errs[5e-5]
    assert 3.0 < ratio < 5.5, errs
    w = 2 * math.pi * 790.0
    assert errs[5e-5] < 2 * math.pi * (2e-3 * 790.0) * (w * 5e-5) ** 2 / 12, errs


def _scene(tmp_path, mode):
    import subprocess
    import sys

    import h5py

    out = tmp_path / mode
    r = subprocess.run([sys.executable, "-m", "emtaichi", "run", "scroll_cube", "--quick", "--out", str(out),
                        "--no-rerun", "--set", f"mechanics_mode={mode}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    with h5py.File(out / "scroll_cube.h5", "r") as f:
        return f["fields/E_f"][...].astype(np.float64), json_summary(out)


def json_summary(out):
    import json

    s = json.loads((out / "scroll_cube.json").read_text())
    return s.get("summary", s)


@pytest.mark.slow
def test_the_quick_cube_in_implicit_mode_follows_its_explicit_run(tmp_path):
    """``scroll_cube --quick`` (13 x 13 x 3 mechanics nodes at m = 2, its lowest mode 56 Hz) run dynamic
    and implicit (steps of 0.5 ms: 5 excitation steps, a fifth of the 2.5 ms frames) on the same
    excitation: E_f's fluctuation over the record (each node's mean removed) agrees within 1 %. The
    bound is sharp enough to catch a tension taken one implicit step late, which would shift the 15 Hz
    fluctuation by 2 pi f dt = 4.7 %, and loose against Newmark's own error here ((w dt)^2 / 12 = 0.3 %
    of the lowest mode's period per period). Measured: 0.38 %."""
    Ed, sd = _scene(tmp_path, "dynamic")
    Ei, si = _scene(tmp_path, "implicit")
    assert si["mechanics_mode"] == "implicit" and sd["mechanics_mode"] == "dynamic"
    assert si["cost"]["implicit_dt_s"] == pytest.approx(5e-4) and si["cost"]["implicit_steps"] == 200
    assert si["cost"]["mech_substeps"] == 0
    fd, fi = Ed - Ed.mean(0), Ei - Ei.mean(0)
    assert np.abs(fd).max() > 0.1 * np.abs(Ed).max()       # the scroll's fluctuation, not a static strain
    err = np.linalg.norm(fi - fd) / np.linalg.norm(fd)
    assert err < 0.01, err
