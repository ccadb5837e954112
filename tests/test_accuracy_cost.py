"""The accuracy/cost study: every knob's rows, and the physics its mechanics rows must show."""

import json
import math

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.scenes import accuracy_cost


def test_unknown_knob_is_refused_in_one_line_before_any_file(tmp_path):
    with pytest.raises(ConfigError, match=r"knobs must name knobs of the groups mechanics .*got 'nope'"):
        accuracy_cost.scene.preflight(tmp_path / "out", quick=True,
                                      overrides={"groups": "mechanics", "knobs": "mech_coarsen,nope"})
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="groups must be a comma-separated subset of solver2d, excitation, "
                                          "mechanics, got 'mech'"):
        accuracy_cost.scene.preflight(tmp_path / "out", quick=True, overrides={"groups": "mech"})


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("acc")
    res = accuracy_cost.scene.execute(out, quick=True, rerun=False)
    return json.loads(res.json.read_text())


@pytest.mark.slow   # the quick study runs 1.5 min: with -m slow
def test_quick_study_has_every_knob_with_one_reference(quick_study):
    rows = quick_study["rows"]
    groups = accuracy_cost.GROUPS
    for k in accuracy_cost.knobs_of(groups):
        mine = [r for r in rows if r["knob"] == k.key]
        assert len(mine) >= 2, k.key
        refs = [r for r in mine if r["reference"]]
        assert len(refs) == 1, k.key
        assert len({json.dumps(r["value"]) for r in mine}) == len(mine), f"{k.key}: a setting twice"
        for r in mine:
            assert r["wall_s"] > 0 and math.isfinite(r["wall_s"]), (k.key, r["value"])
            assert r["reference"] or math.isfinite(r["error"]), (k.key, r["value"])
        # a knob that changes the numerics changes the result: some setting differs from the reference
        # (a row wired to the reference's own output would give 0 everywhere)
        assert any(r["error"] > 0 for r in mine if not r["reference"]), k.key


def _row(rows, knob, value):
    (r,) = [r for r in rows if r["knob"] == knob and r["value"] == value]
    return r


def _lowest_symmetric_mode_hz(lp, shape):
    """The lowest free-vibration mode (Hz) of the box that is symmetric about its mid-plane z (u_x, u_y
    even in z, u_z odd), from the lattice's modes (sparse LU, the modal check's eigensolve). The study's
    tension is z-uniform (fibers along x, a z-uniform S1-S2 protocol with no-flux faces), so the mirror
    symmetric modes are the only ones it drives; the plate's lower bending modes are odd."""
    from emtaichi.mechanics.quasistatic import QuasiStatic

    m = QuasiStatic(lp, shape, active=False).modes(n=12, inverse="lu")
    V = m["vectors"].reshape(tuple(shape) + (3, -1))
    W = V[:, :, ::-1].copy()
    W[..., 2, :] *= -1
    V, W = V.reshape(-1, V.shape[-1]), W.reshape(-1, V.shape[-1])
    even = np.einsum("ij,ij->j", V, W) / np.einsum("ij,ij->j", V, V)
    f = m["freq_hz"][even > 0.99]
    assert f.size, "no mirror-symmetric mode among the 12 lowest"
    return float(f[0])


def _dynamic_departure(f_s, c_over_k, f_d, lead_s):
    """Bound on the dynamic run's departure from the quasi-static one, relative to E_f's fluctuation,
    for a load varying at most at f_d (Hz) on a Kelvin-Voigt lattice whose lowest driven mode is f_s:

    - inertia: a driven mode is amplified by 1 / (1 - r^2), r = f_d / f_s at most;
    - the viscous lag: every spring's damper adds a loss tangent omega c / k (the penalty has none,
      so a mode's is at most that);
    - the start: each run starts at the static equilibrium, so it rings down the offset (and the
      offset's rate, r times it) the dynamic solution has there: at most (1 + r) times the two above;
      its start velocity, the secant of two equilibria lead_s apart, is off by the acceleration times
      lead_s / 2, ringing at f_s or above with amplitude (omega_d^2 lead_s / 2) / omega_s = r^2 omega_s
      lead_s / 2.

    Returns ``(total, parts)``, parts: inertia, lag, start_offset, start_velocity."""
    r = f_d / f_s
    inertia = r * r / (1 - r * r)
    lag = 2 * math.pi * f_d * c_over_k
    parts = {"inertia": inertia, "lag": lag, "start_offset": (1 + r) * (inertia + lag),
             "start_velocity": r * r * 2 * math.pi * f_s * lead_s / 2}
    return sum(parts.values()), parts


@pytest.mark.slow   # the quick study runs 1.5 min: with -m slow
def test_mechanics_rows_obey_their_error_bounds(quick_study):
    rows = quick_study["rows"]
    # The primary error is relative to E_f's fluctuation, about a tenth of the static strain.
    # f32 against f64: the lattice's response to a slowly varying load is a damped equilibrium, so the
    # round-off does not accumulate; 1e-4 is ~100 float32 epsilons of the static strain
    e_prec = _row(rows, "mechanics.precision", "f32")["error"]
    assert e_prec < 1e-4
    # the substep at 0.9 of the bound against the seed's 0.41: a second-order integrator's relative
    # error in a response forced at the scroll's ~14 Hz is ~(2 pi 14 Hz dt)^2 ~ 1e-7, so what is left
    # is two f32 runs' round-off (each its own sequence); a first-order error, ~2 pi 14 Hz dt ~ 1e-3,
    # would fail this
    e_dt = _row(rows, "mechanics.dt_frac", 0.9)["error"]
    assert e_dt < 2e-4
    from emtaichi.mechanics import modal
    from emtaichi.accuracy import mechanics as M
    from emtaichi.mechanics.lattice import LatticeParams

    b = M.QUICK_BOX
    base = M.BASE
    f_d = 1.0 / modal.SCROLL_PERIOD_S          # the scroll's drive, at most 16.7 Hz
    lead = M.EQ_LEAD_STEPS * b.dt              # the start velocity's secant (2 ms)
    lp = LatticeParams.from_wave_speed(C=base.C, D_e=base.D_e, a=b.dx, p_over_E=b.p_over_E)
    # the lowest driven mode (165 Hz here; the lowest of all, 44 Hz, is the 2 mm plate's bending)
    f_s = _lowest_symmetric_mode_hz(lp, b.shape)
    # Every elastic force, springs, penalty and the active pairs (Ta E), scales with E = rho C^2, so the
    # quasi-static state does not depend on C, and with the mass fixed every mode scales as C; the
    # damping (eta = rho D_e) does not act on it either.
    B5, parts5 = _dynamic_departure(f_s, lp.c / lp.k, f_d, lead)
    lp20 = LatticeParams.from_wave_speed(C=20.0, D_e=base.D_e, a=b.dx, p_over_E=b.p_over_E)
    B20, _ = _dynamic_departure(f_s * 20.0 / base.C, lp20.c / lp20.k, f_d, lead)
    # quasi-static against dynamic (C = 5 m/s): the dynamic run's departure, at most B5 (4.2 %; the
    # lowest mode taken whole, as before, allowed 17 %)
    e_mode = _row(rows, "mechanics.mode", "quasistatic")["error"]
    assert e_mode < B5
    # C = 5 against C = 20 m/s: both depart from the same quasi-static state, so the row is the mode
    # row's departure less C = 20's, which is at most B20 (0.45 %); two-sided, the normalisations by the
    # two runs' fluctuations differing by e_mode + B20 at most
    e_C = _row(rows, "mechanics.C", 5.0)["error"]
    assert abs(e_C - e_mode) < B20 + e_mode * (e_mode + B20)
    # D_e = 5.5 against 11 cm^2/s (C = 5): the quasi-static state has no damping, so the row is the
    # difference of two departures whose inertial parts are the same; what D_e changes: the lag
    # (omega c / k halves: lag / 2), the start offset's lag part ((1 + r) lag / 2), and the decay of the
    # start's free oscillations, e^(-g t) against e^(-g t / 2), which differ by at most 1/4 of their
    # amplitude (the maximum of e^(-x / 2) - e^(-x)) whatever the mode's rate g
    r = f_d / f_s
    B_De = (parts5["lag"] / 2 + (1 + r) * parts5["lag"] / 2
            + (parts5["start_offset"] + parts5["start_velocity"]) / 4)
    (de,) = [row for row in rows if row["knob"] == "mechanics.D_e" and not row["reference"]]
    assert de["value"] == pytest.approx(base.D_e / 2) and de["error"] < B_De


@pytest.mark.slow   # the quick study runs 1.5 min: with -m slow
def test_mechanics_preset_rows_are_the_knob_rows(quick_study):
    """The presets' mechanics are settings of the knobs: fast is the coarse lattice (2a, f32, 0.9 of
    the bound, dynamic), balanced the quasi-static mode (the modal check passes on the study's box);
    their reference, seed (0.41 of the bound, f64), differs from the knobs' base (0.9, f32) by the
    substep row's error plus f32's round-off (the precision row's 1e-4 bound, at any substep: it does
    not accumulate), so each preset row equals its knob row within twice that (the two normalisations
    too). Balanced meets the accuracy budget's 5 % of the fluctuation (docs/accuracy.md)."""
    from emtaichi.mechanics import modal

    rows = quick_study["rows"]
    eps = _row(rows, "mechanics.dt_frac", 0.9)["error"] + 1e-4
    e_bal = _row(rows, "mechanics.preset", "balanced")["error"]
    assert e_bal == pytest.approx(_row(rows, "mechanics.mode", "quasistatic")["error"], abs=2 * eps)
    assert e_bal < modal.BUDGET
    assert _row(rows, "mechanics.preset", "fast")["error"] == pytest.approx(
        _row(rows, "mechanics.mech_coarsen", 2)["error"], abs=2 * eps)


@pytest.mark.slow   # the quick study runs 1.5 min: with -m slow
def test_mechanics_coarse_lattice_error_bounds(quick_study):
    """The 2a lattice's E_f, interpolated trilinearly onto the reference's nodes, is a field of the
    trilinear space on the 2a nodes: no field there comes closer to the reference's fluctuation than
    its least-squares projection onto that space, frame by frame (the time mean removed before or after
    interpolating is the same), so the row's error is at least the projection's. And it keeps the
    fluctuation's pattern: below 1 (a lattice that lost the fluctuation would be at 1, one that
    inverted it at 2)."""
    from dataclasses import replace

    import taichi as ti

    from emtaichi import accuracy
    from emtaichi.accuracy import mechanics as M

    rows = quick_study["rows"]
    e = _row(rows, "mechanics.mech_coarsen", 2)["error"]

    def init(precision):   # only if the study's cached runs were dropped: they are then rerun
        ti.init(arch=ti.cpu, default_fp=getattr(ti, precision), offline_cache=True,
                offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
        return ti

    accuracy.set_initialiser(init)
    try:
        ref = M.analysed(True, M.BASE)
        coarse = M.analysed(True, replace(M.BASE, mech_coarsen=2))
    finally:
        accuracy.set_initialiser(None)

    def hat(src, dst):     # 1D linear interpolation matrix, nodes src -> points dst (within src)
        out = np.zeros((len(dst), len(src)))
        for i, x in enumerate(dst):
            j = int(np.clip(np.searchsorted(src, x) - 1, 0, len(src) - 2))
            w = (x - src[j]) / (src[j + 1] - src[j])
            out[i, j], out[i, j + 1] = 1 - w, w
        return out

    fine, crs = ref["coords"], coarse["coords"]
    assert all(np.isclose(c[0], f[0]) and np.isclose(c[-1], f[-1]) for c, f in zip(crs, fine))
    interp = np.kron(np.kron(hat(crs[0], fine[0]), hat(crs[1], fine[1])), hat(crs[2], fine[2]))
    F = ref["E_f"] - ref["E_f"].mean(axis=0)
    F = F.reshape(F.shape[0], -1).T
    proj = interp @ np.linalg.lstsq(interp, F, rcond=None)[0]
    e_best = float(np.linalg.norm(proj - F) / np.linalg.norm(F))
    assert e_best < e < 1.0


@pytest.mark.parametrize("name", ["scroll_cube", "scroll_slab", "scroll_3d_ep"])
def test_every_preset_of_the_3d_scenes_is_valid_and_stable(name):
    """Each preset resolves to a valid configuration holding the preset's values, whose steps are within
    the excitation's forward-Euler bound and the mechanics lattice's stability bound (both computed
    independently of the steppers, before anything is allocated); --set still overrides one knob."""
    import importlib

    from emtaichi.coupled.electromechanics import restriction_weights
    from emtaichi.excitation.karma import KarmaParams, check_time_step
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import LatticeParams, gershgorin_rates, stable_dt

    scene = importlib.import_module(f"emtaichi.scenes.{name}").scene
    presets = scene.params.PRESETS
    assert set(presets) == {"fast", "balanced", "seed"}
    for pname, values in presets.items():
        p = scene.resolve(overrides={"preset": pname})
        for k, v in values.items():
            assert getattr(p, k) == v, (pname, k)
        check_time_step(p.dt, p.dx, 3, KarmaParams(Re=p.Re), fibers=Fibers.parse(p.fibers), nz=p.nz)
        if hasattr(p, "mech_coarsen"):
            m = p.mech_coarsen
            lp = LatticeParams.from_wave_speed(C=p.C, D_e=p.D_e, a=m * p.dx, p_over_E=p.p_over_E)
            shape = tuple(restriction_weights(n - 1, m)[0] + 1 for n in (p.nx, p.ny, p.nz))
            bound = stable_dt(*gershgorin_rates(shape, lp, active=True))
            assert p.dt_mech <= bound, (pname, p.dt_mech, bound)
        q = scene.resolve(overrides={"preset": pname, "dt": "5e-5"})
        assert q.dt == 5e-5 and q.preset == pname
