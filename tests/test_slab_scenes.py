"""The seed's slab experiments: scroll_slab_rotating, breakup_slab and focal_slab (thin presets of
scroll_slab) end to end at their --quick size, their records and the elimination panel's numbers, and
the case statistics' geometry on hand-made tables."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from emtaichi.apps.registry import find_scene
from emtaichi.scenes.scroll_cube import _bend, _unpaired_geometry
from scene_checks import assert_largest_beat_starts_at_the_paced_top_centre  # tests/ helper

SCENES = ("scroll_slab_rotating", "breakup_slab", "focal_slab")


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """Each scene's --quick run, once for the module."""
    out = {}
    for name in SCENES:
        d = tmp_path_factory.mktemp(name)
        res = find_scene(name).execute(d, quick=True)
        out[name] = SimpleNamespace(dir=d, h5=res.h5, summary=json.loads(res.json.read_text()), png=res.png)
    return out


def test_thin_presets_change_only_their_case():
    """Each scene is scroll_slab with the case's parameters: the same fields and defaults elsewhere, but
    for the preset: the thin cases default to fast (their balanced, quasi-static on the single lattice,
    takes longer than a default run may), scroll_slab to balanced (quasi-static on the single lattice),
    and the fields a preset sets follow it; the slab's balanced is quasi-static in every case."""
    from emtaichi.core.presets import SLAB

    base = find_scene("scroll_slab").params()
    case = {"scroll_slab_rotating": {"fibers": "rotating"},
            "breakup_slab": {"fibers": "rotating", "Re": 1.0},
            "focal_slab": {"fibers": "rotating", "protocol": "focal"}}
    for name, diff in case.items():
        p = find_scene(name).params()
        assert p.field_names() == base.field_names()
        changed = {k for k in p.field_names() if getattr(p, k) != getattr(base, k)}
        assert set(diff) <= changed
        assert changed - set(diff) <= {"pacing_period", "preset", "mech_coarsen", "mechanics_mode"}, name
        assert p.preset == "fast" and base.preset == "balanced"
        for k in ("mech_coarsen", "mechanics_mode"):
            assert getattr(p, k) == SLAB["fast"][k] and getattr(base, k) == SLAB["balanced"][k]
        bal = find_scene(name).resolve(overrides={"preset": "balanced"})
        assert (bal.mech_coarsen, bal.mechanics_mode) == (1, "quasistatic"), name
        for k, v in diff.items():
            assert getattr(p, k) == v


def test_the_top_surfaces_classification_recomputed_independently(quick_runs):
    """The elimination panel's numbers from the record's top-surface tables, each recomputed by other
    means than the analysis': the ground truth by brute force (an electrical singularity of the same
    frame within the pairing distance), the circle score by scipy's bilinear interpolation
    (map_coordinates, order 1) of the stored amplitude, normalised per frame, on 32 points of the circle
    (those outside the surface dropped; the record stores the amplitude in float32, so within 3e-7),
    the classes by the summary's threshold, and the confusion counts in NAME.json by hand. At the quick
    size only the rotating case has mechanical singularities on its top surface; the others' empty
    tables must then give zero counts."""
    checked = 0
    for name in SCENES:
        checked += _check_top_surface(quick_runs[name], name)
    assert checked > 0


def _check_top_surface(r, name) -> int:
    import h5py
    from scipy.ndimage import map_coordinates

    s = r.summary
    top, cfg = s["surface_top"], s["config"]
    with h5py.File(r.h5) as f:
        ms = f["analysis/mech/surface_top/singularities"][()]
        es = f["analysis/elec/surface_top/singularities"][()]
        amp = f["analysis/mech/surface_top/amplitude"][()].astype(np.float64)
        xm, ym = f["grid_mech/x"][()], f["grid_mech/y"][()]
    for row in ms:
        e = es[es["frame"] == row["frame"]]
        near = bool(e.size) and np.hypot(e["x"] - row["x"], e["y"] - row["y"]).min() <= cfg["pairing_distance"]
        assert bool(row["paired"]) == near
    an = amp / amp.reshape(amp.shape[0], -1).max(axis=1)[:, None, None]
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    hx, hy = xm[1] - xm[0], ym[1] - ym[0]
    for row in ms:
        px = row["x"] + cfg["circle_radius"] * np.cos(ang)
        py = row["y"] + cfg["circle_radius"] * np.sin(ang)
        ok = (px >= xm[0]) & (px <= xm[-1]) & (py >= ym[0]) & (py <= ym[-1])
        v = map_coordinates(an[row["frame"]], [(px[ok] - xm[0]) / hx, (py[ok] - ym[0]) / hy], order=1)
        assert row["score_r"] == pytest.approx(v.mean(), rel=3e-7, abs=1e-12)
    assert np.array_equal(ms["pred_r"], ms["score_r"] > top["classifier_r"]["threshold"])
    for col, key in (("pred_seed", "classifier_seed"), ("pred_r", "classifier_r")):
        p, t = ms[col], ms["paired"]
        counts = {"tp": int(np.sum(p & t)), "fp": int(np.sum(p & ~t)), "fn": int(np.sum(~p & t)),
                  "tn": int(np.sum(~p & ~t))}
        assert {k: top[key][k] for k in counts} == counts, (name, key)
    # the coarse lattice of the quick preset says what it costs
    assert s["accuracy"]["within_budget"] is False and s["accuracy"]["mech_coarsen"] == 2
    return int(ms.size)


def test_focal_pacing_has_no_electrical_filament(quick_runs):
    """Target waves from a paced point: no electrical filament in any analysed frame and no electrical
    singularity on the top surface (a target wave's phase has none anywhere). Not for want of waves
    (a slab at rest has no filament either): the record's largest beat starts inside the stimulated
    box at the top's centre (3 dx either side per axis, scroll_cube's focal protocol), within the
    stimulus's 2 ms and one frame after a pacing time k T. (That no mechanical one is then paired
    follows from the pairing rule, tested in test_scroll_cube.py; at the quick size there are none.)"""
    import h5py

    r = quick_runs["focal_slab"]
    s, cfg = r.summary, r.summary["config"]
    assert sum(s["filaments"]["elec_per_frame"]) == 0
    assert sum(s["surface_top"]["elec_per_frame"]) == 0
    with h5py.File(r.h5) as f:
        t_act = f["analysis/activation/t_act"][()]
        grid = [f[f"grid/{k}"][()] for k in "xyz"]
    assert_largest_beat_starts_at_the_paced_top_centre(t_act, grid, cfg)


def test_plot_redraws_the_figure_pixel_for_pixel(quick_runs, tmp_path):
    from matplotlib.image import imread

    from emtaichi.apps.cli import main

    r = quick_runs["scroll_slab_rotating"]
    out = tmp_path / "redraw.png"
    assert main(["plot", str(r.h5), "--out", str(out)]) in (0, None)
    a, b = imread(r.png), imread(out)
    assert a.shape == b.shape and np.array_equal(a, b)


def _table(rows, dtype):
    return np.array(rows, dtype=dtype)


def test_unpaired_geometry_on_a_hand_made_surface():
    """A 10 x 10 mm surface; electrical singularity (the core) at the centre of frame 0; unpaired
    mechanical ones at 1 mm from the left edge (4 mm from the core) and at the centre + 2 mm in y
    (3 mm from the nearest edge, 2 mm from the core), one paired at the core (ignored), one unpaired in
    frame 1, which has no core."""
    mm = 1e-3
    x = np.linspace(0, 10 * mm, 11)
    xm = [x, x, np.zeros(1)]
    md = [("frame", "i4"), ("x", "f8"), ("y", "f8"), ("paired", "?")]
    mech = _table([(0, 1 * mm, 5 * mm, False), (0, 5 * mm, 7 * mm, False), (0, 5 * mm, 5 * mm, True),
                   (1, 2 * mm, 2 * mm, False)], md)
    elec = _table([(0, 5 * mm, 5 * mm)], [("frame", "i4"), ("x", "f8"), ("y", "f8")])
    g = _unpaired_geometry(mech, elec, xm)
    assert g["unpaired"] == 3 and g["no_core_in_frame"] == 1
    assert g["edge_distance_median_m"] == pytest.approx(2 * mm)      # 1, 3, 2 mm
    assert g["core_distance_median_m"] == pytest.approx(3 * mm)      # 4 and 2 mm
    assert g["far_half_edge_distance_median_m"] == pytest.approx(1 * mm)
    assert g["near_half_edge_distance_median_m"] == pytest.approx(3 * mm)
    # a uniform scatter over a square of side L: the distance to the nearest edge has median
    # (L / 2) (1 - 1 / sqrt 2) (P(d > r) = (1 - 2 r / L)^2 = 1/2)
    assert g["uniform_edge_distance_median_m"] == pytest.approx(5 * mm * (1 - 2 ** -0.5), rel=0.02)


def test_bend_of_straight_and_tilted_filaments():
    """A filament along z has no lateral wander; one tilted across dx over its height wanders dx / 2
    from its mean at both ends."""
    z = np.linspace(0, 1, 11)
    straight = SimpleNamespace(points=np.stack([np.full(11, 0.3), np.full(11, 0.2), z], axis=1))
    tilted = SimpleNamespace(points=np.stack([0.4 * z, np.zeros(11), z], axis=1))
    b = _bend([straight, tilted], 2)
    assert b["filaments"] == 2
    assert b["lateral_wander_max_m"] == pytest.approx(0.2)
    assert b["lateral_wander_median_m"] == pytest.approx(0.1)
    assert _bend([], 2)["lateral_wander_max_m"] is None


@pytest.mark.slow   # breakup's mechanics (test_breakup_mechanics.py) is all in the slow set
def test_breakup_with_mechanics_stays_finite_and_multiplies_filaments(tmp_path, caplog):
    """breakup_slab on a small slab (48 x 48 x 9 nodes at 0.6 mm: 2.9 cm, rotating fibers, f32,
    mechanics at 2a over 0.95 to 1.12 s): the record's E_f is finite in every frame, and at Re = 1.0 the
    scroll has broken up: at least twice as many electrical filaments per frame (mean) as the same slab
    at Re = 0.8, where restitution is flatter and the scroll stays whole. The run's log names its own
    scene (it said scroll_cube, whose run the slab presets share)."""
    import logging

    import h5py

    caplog.set_level(logging.INFO, logger="emtaichi")

    box = {"nx": 48, "ny": 48, "nz": 9, "dx": 0.6e-3, "dt": 0.2e-3, "t_s2": 0.35, "t_mech": 0.95,
           "t_analysis": 0.97, "t_end": 1.12, "output_dt": 0.005}
    mean = {}
    for re in (1.0, 0.8):
        res = find_scene("breakup_slab").execute(tmp_path / str(re), quick=True, rerun=False,
                                                 overrides={**box, "Re": re})
        with h5py.File(res.h5) as f:
            assert np.isfinite(f["fields/E_f"][()]).all()
        s = json.loads(res.json.read_text())
        assert s["config"]["precision"] == "f32"
        mean[re] = np.mean(s["filaments"]["elec_per_frame"])
    assert mean[0.8] >= 1 and mean[1.0] >= 2 * mean[0.8], mean
    analysed = [r.getMessage() for r in caplog.records if "frames analysed" in r.getMessage()]
    assert len(analysed) == 2 and all(m.startswith("breakup_slab: ") for m in analysed), analysed


def test_plot_redraws_a_record_of_an_earlier_version(quick_runs, tmp_path):
    """A record written before the top surface's phase and amplitude were stored: the figure falls back
    on the volume transform's top layer and is drawn (exit 0), not refused; it is the figure of the
    same record whose surface datasets hold that top layer, pixel for pixel."""
    import shutil

    import h5py
    from matplotlib.image import imread

    from emtaichi.apps.cli import main

    r = quick_runs["scroll_slab_rotating"]
    for sub in ("old", "layer"):
        d = tmp_path / sub
        d.mkdir()
        for p in (r.h5, r.h5.with_suffix(".json")):
            shutil.copy(p, d / p.name)
    with h5py.File(tmp_path / "old" / r.h5.name, "a") as f:
        del f["analysis/mech/surface_top/phase"], f["analysis/mech/surface_top/amplitude"]
    with h5py.File(tmp_path / "layer" / r.h5.name, "a") as f:
        for k in ("phase", "amplitude"):
            top = f[f"analysis/mech/{k}"][..., -1]
            assert top.shape == f[f"analysis/mech/surface_top/{k}"].shape
            f[f"analysis/mech/surface_top/{k}"][...] = top
    for sub in ("old", "layer"):
        assert main(["plot", str(tmp_path / sub / r.h5.name), "--out", str(tmp_path / f"{sub}.png")]) in (0, None)
    assert np.array_equal(imread(tmp_path / "old.png"), imread(tmp_path / "layer.png"))
