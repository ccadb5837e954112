"""The accuracy/cost study: every knob's rows, and the physics its mechanics rows must show."""

import json
import math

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


def test_mechanics_rows_obey_their_error_bounds(quick_study):
    rows = quick_study["rows"]
    # The primary error is relative to E_f's fluctuation, about a tenth of the static strain.
    # f32 against f64: the lattice's response to a slowly varying load is a damped equilibrium, so the
    # round-off does not accumulate; 1e-4 is ~100 float32 epsilons of the static strain
    assert _row(rows, "mechanics.precision", "f32")["error"] < 1e-4
    # the substep at 0.9 of the bound against the seed's 0.41: a second-order integrator's relative
    # error in a response forced at the scroll's ~14 Hz is ~(2 pi 14 Hz dt)^2 ~ 1e-7, so what is left
    # is two f32 runs' round-off (each its own sequence); a first-order error, ~2 pi 14 Hz dt ~ 1e-3,
    # would fail this
    assert _row(rows, "mechanics.dt_frac", 0.9)["error"] < 2e-4
    # quasi-static against dynamic: a mode of frequency f0 driven at f is amplified by
    # 1 / (1 - (f / f0)^2), so even a fully driven lowest mode errs by (f/f0)^2 / (1 - (f/f0)^2); the
    # quick box's lowest mode (a plate's, 12 x 12 x 2 mm) from the modal estimate, the drive the
    # scroll's at most 16.7 Hz
    from emtaichi.mechanics import modal
    from emtaichi.accuracy.mechanics import QUICK_BOX as b
    from emtaichi.mechanics.lattice import LatticeParams

    lp = LatticeParams.from_wave_speed(C=5.0, D_e=11e-4, a=b.dx, p_over_E=b.p_over_E)
    r2 = (1.0 / modal.SCROLL_PERIOD_S / modal.lowest_modes(lp, b.shape, b.dx, n=1)[0][0]) ** 2
    assert _row(rows, "mechanics.mode", "quasistatic")["error"] < r2 / (1 - r2)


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
