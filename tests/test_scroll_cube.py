"""The scroll_cube scene end to end (quick preset) and the 3D analysis it rests on."""

import json

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.record.hdf5 import open_record
from emtaichi.apps.registry import find_scene
from scene_checks import assert_largest_beat_starts_at_the_paced_top_centre  # tests/ helper


@pytest.fixture(autouse=True)
def _reset_taichi():
    yield
    import taichi as ti

    ti.reset()


def _scroll_phase(shape, xc, yc, n_t=24, tilt=0.0):
    """Phase of a straight rotor about the line x = xc + tilt z, y = yc (a scroll along z), one period."""
    t = np.arange(n_t) / n_t
    x, y, z = np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij")
    ang = np.arctan2(y - yc, x - (xc + tilt * z))
    r = np.hypot(x - (xc + tilt * z), y - yc)
    sig = np.stack([np.tanh(r) * np.cos(ang - 2 * np.pi * s) for s in t])
    return sig


def test_straight_scroll_gives_one_filament_spanning_the_box():
    """A straight untwisted scroll's signal: the chunked Hilbert phase gives exactly one filament per
    frame, from the bottom face to the top, at the rotor's axis (within half a cell), ending on the
    boundary; the chunked transform equals the one-shot transform."""
    from emtaichi.analysis import volume
    from emtaichi.analysis.phase import hilbert_phase

    shape = (12, 11, 7)
    sig = _scroll_phase(shape, 5.3, 4.6).astype(np.float32)
    ph, amp = volume.hilbert_chunked(sig, chunk_bytes=3 * sig[0].nbytes * 4)   # a few layers a time
    ph1, amp1 = hilbert_phase(sig)
    assert np.abs(np.angle(np.exp(1j * (ph - ph1)))).max() < 1e-5
    assert np.abs(amp - amp1).max() < 1e-5
    coords = tuple(np.arange(n, dtype=float) for n in shape)
    fils = volume.filaments_per_frame(ph, amp, coords)
    assert [f.frame for f in fils] == list(range(sig.shape[0]))
    for f in fils:
        assert not f.closed and f.ends == ("boundary", "boundary")
        assert np.ptp(f.points[:, 2]) == pytest.approx(shape[2] - 1)
        assert np.abs(f.points[:, 0] - 5.3).max() < 0.5 and np.abs(f.points[:, 1] - 4.6).max() < 0.5
    stats = volume.filament_stats(fils, fils, [True] * len(fils), sig.shape[0])
    assert stats["elec_per_frame"] == [1] * sig.shape[0]
    assert stats["elec_ends"]["boundary"] == sig.shape[0]


def test_pairing_distance_is_the_median_point_distance():
    """A filament displaced by d from another is paired exactly when d <= the pairing distance."""
    from emtaichi.analysis import volume
    from emtaichi.analysis.filaments import Filament

    z = np.linspace(0, 1, 11)
    e = Filament(0, np.stack([np.zeros_like(z), np.zeros_like(z), z], 1), False, ("boundary", "boundary"))
    ms = [Filament(0, np.stack([np.full_like(z, d), np.zeros_like(z), z], 1), False,
                   ("boundary", "boundary")) for d in (0.1, 0.3)]
    d = volume.median_distances(ms, [e])
    assert d == pytest.approx([0.1, 0.3])
    assert volume.median_distances(ms, []).tolist() == [np.inf, np.inf]


def test_scroll_cube_quick_finds_the_paired_filament(tmp_path):
    """The quick cube (24 x 24 x 6 nodes at 0.5 mm, mechanics at 1 mm over 0.1 s, 0.52 to 0.58 s analysed):
    one straight
    electrical filament along z in every analysed frame, staying inside the box, and a mechanical
    filament within the pairing distance of it in most frames; the top and bottom surfaces classified
    alike (mirror symmetry); the record holds both grids and the tables, the recording the filaments as
    line strips."""
    from emtaichi.record.rerun_log import read_rrd_summary

    scene = find_scene("scroll_cube")
    res = scene.execute(tmp_path, quick=True)
    s = json.loads(res.json.read_text())
    ef = s["elec_filaments"]
    n = s["frames_analysed"]
    assert n >= 24
    assert ef["count_per_frame"] == [1] * n
    assert ef["longest_z_span_fraction_min"] == pytest.approx(1.0)
    assert ef["longest_lateral_wander_max_m"] < 0.5e-3           # straight: within one cell
    assert ef["longest_distance_to_side_min_m"] > 1e-3
    paired = np.array(s["filaments"]["mech_paired_per_frame"])
    assert np.mean(paired >= 1) >= 0.8
    assert s["cost"]["start"]["converged"]
    # the surfaces: with fibers x and a z-uniform stimulus the cube is mirror-symmetric about its
    # mid-plane, so the top and bottom surfaces' singularities and classifications are the same; the
    # electrical core is on each surface in every frame, and a mechanical singularity paired with it
    # in most (as the filaments)
    top, bottom = s["surface_top"], s["surface_bottom"]
    for k in ("elec_per_frame", "mech_per_frame", "mech_paired_per_frame", "classifier_seed", "classifier_r"):
        assert top[k] == bottom[k], k
    assert top["elec_per_frame"] == [1] * n
    assert np.mean(np.array(top["mech_paired_per_frame"]) >= 1) >= 0.8
    with open_record(res.h5) as r:
        f = r.file
        # the ground truth recomputed by brute force from the record's surface tables: a mechanical
        # singularity is paired when an electrical one of the same frame lies within the pairing distance
        ms, es = f["analysis/mech/surface_top/singularities"][:], f["analysis/elec/surface_top/singularities"][:]
        for row in ms:
            e = es[es["frame"] == row["frame"]]
            near = bool(e.size) and np.hypot(e["x"] - row["x"], e["y"] - row["y"]).min() <= s["config"]["pairing_distance"]
            assert bool(row["paired"]) == near
        assert np.bincount(ms["frame"][ms["paired"]], minlength=n).tolist() == top["mech_paired_per_frame"]
        assert f["fields/E_f"].attrs["grid"] == "grid_mech"
        assert f["fields/U"].attrs["grid"] == "grid"
        xm = f["grid_mech/x"][:]
        assert xm[1] - xm[0] == pytest.approx(1e-3)
        assert f["fields/E_f"].shape[1:] == (xm.size, f["grid_mech/y"].size, f["grid_mech/z"].size)
        tab = f["analysis/mech/filaments"][:]
        assert set(tab.dtype.names) >= {"frame", "x", "y", "z", "paired", "median_distance", "ends"}
        assert f["analysis/elec/phase"].shape[0] == n
        assert f["mech/kinetic_energy"].shape == f["mech/time"].shape
    ents = read_rrd_summary(res.rrd)
    assert ents["/filaments/elec"]["rows"] >= n and ents["/filaments/mech"]["rows"] >= 1
    assert "/fields/E_f" in ents
    # the tracks: each filament track's centroid path, the top surface's singularities and their paths
    for ent in ("/filaments/elec_tracks", "/filaments/mech_tracks", "/analysis/mech_top/singularities",
                "/analysis/mech_top/tracks"):
        assert ents[ent]["rows"] == n, ent
    # `emtaichi analyse` on the record reads the scene's fiber strain, analysed window and length scales
    from emtaichi.apps.analyse import main as analyse_main

    assert analyse_main([str(res.h5), "--out", str(tmp_path / "a"), "--no-rerun", "--no-figure",
                         "--log-level", "WARNING"]) == 0
    a = json.loads((tmp_path / "a" / "scroll_cube_analysis.json").read_text())
    assert a["source"].endswith("fields/E_f") and a["shape_t_x_y_z"][0] == n
    assert a["params"]["radius"] == s["config"]["circle_radius"]
    assert a["params"]["pair_distance"] == s["config"]["pairing_distance"]
    # the one straight electrical filament is one filament track over the whole window; the surface's
    # electrical core is paired with a mechanical singularity in most frames, so a paired mechanical
    # track lives through most of the window
    assert ef["tracks"] == {"tracks": 1, "lifetime_frames_median": float(n), "lifetime_frames_max": n,
                            "lifetime_median_s": pytest.approx(n * s["config"]["output_dt"]), "whole_window": 1}
    assert top["tracks"]["paired"]["lifetime_frames_max"] >= 0.8 * n
    # the voltage's activation maps: beats are waves (the window of 0.1 s holds the remnant of the
    # scroll's earlier arm and a rotation and a half of the next), so every node activates in some beat
    # (the maps' speeds are tested against analytic waves in test_activation.py). Against the record's
    # voltage, independently of the activation module: the scroll rotates with a period T (measured here
    # as the interval between a node's two upward crossings of the level in U, by brute force over the
    # frames; 74 ms), so in the recorded span W (97.5 ms) a node's voltage crosses upward floor(W / T)
    # or ceil(W / T) times, and each crossing is one beat at that node. Only at the filament, where the
    # phase is undefined and U hovers at the level (its sub-threshold bumps are not beats), may a node's
    # beats differ from its crossings or from that count: such nodes lie within a cell of the electrical
    # filament. So the summary's activated points, summed over the beats, lie between N floor(W / T)
    # and N ceil(W / T) for the N nodes, and no beat holds a node twice (at most N each).
    act = s["activation"]
    with open_record(res.h5) as r:
        t_act = r.file["analysis/activation/t_act"][()]
        U = r.file["fields/U"][()].astype(np.float64)
        tu = r.file["time"][()]
        grid = [r.file[f"grid/{k}"][()] for k in "xyz"]
        fil = r.file["analysis/elec/filaments"][()]
    assert act["field"] == "U" and t_act.shape[0] == len(act["beats"]) >= 2
    assert np.isfinite(t_act).any(axis=0).all()
    lev = act["level"]
    up = (U[:-1] < lev) & (U[1:] >= lev)
    crossings = up.sum(axis=0)
    w = (lev - U[:-1]) / np.where(up, U[1:] - U[:-1], 1.0)          # where between the frames
    tc = np.where(up, tu[:-1, None, None, None] + w * np.diff(tu)[:, None, None, None], np.nan)
    two = crossings == 2
    period = float(np.median(np.diff(np.sort(tc[:, two], axis=0)[:2], axis=0)))
    span = tu[-1] - tu[0]
    lo, hi = int(np.floor(span / period)), int(np.ceil(span / period))
    assert 0.06 < period < 0.09 and (lo, hi) == (1, 2)            # the README's cube: 70 ms
    beats = np.isfinite(t_act).sum(axis=0)
    odd = np.argwhere((beats != crossings) | (beats < lo) | (beats > hi))
    pts = np.stack([fil["x"], fil["y"], fil["z"]], axis=1)
    for i, j, k in odd:
        node = np.array([grid[0][i], grid[1][j], grid[2][k]])
        assert np.linalg.norm(pts - node, axis=1).min() <= s["config"]["dx"] * 1.01, (i, j, k)
    assert odd.shape[0] <= 2 * U.shape[3]                         # two columns along the filament
    N = U[0].size
    counts = [b["activated_points"] for b in act["beats"]]
    assert N * lo <= sum(counts) <= N * hi and max(counts) <= N
    # ParaView's sidecars beside the record, loaded by the XDMF test's checks
    assert (tmp_path / "scroll_cube.xdmf").is_file() and (tmp_path / "scroll_cube.xdmf.h5").is_file()
    from test_xdmf import check_references

    check_references(tmp_path / "scroll_cube.xdmf")


def test_scroll_cube_refuses_bad_input_before_writing(tmp_path):
    scene = find_scene("scroll_cube")
    for over, msg in (({"fibers": "iso"}, "fibers must be x, y, degrees, rotating"),
                      ({"effects": "mechanics"}, "mechanics needs tension"),
                      ({"t_analysis": 0.5, "t_mech": 0.55}, "t_analysis must be in"),
                      ({"mech_coarsen": 7}, "mech_coarsen must be")):
        with pytest.raises(ConfigError, match=msg):
            scene.execute(tmp_path / "out", quick=True, overrides=over)
    assert not (tmp_path / "out").exists()


def test_focal_pacing_has_no_electrical_filament_where_s1s2_has_one(tmp_path):
    """Excitation-only runs of the quick cube (effects without mechanics: nothing of the lattice is
    built): S1-S2 leaves one scroll, so one electrical filament in every analysed frame; focal pacing at
    the top surface's centre makes target waves, whose phase has no singularity anywhere. Not for want of
    waves (a cube at rest has no filament either): the focal record's largest beat starts inside the
    stimulated box (3 dx either side per axis of the top's centre), within the stimulus's 2 ms and one
    frame after a pacing time k T."""
    scene = find_scene("scroll_cube")
    common = {"effects": "excitation,tension", "t_end": 0.95, "t_mech": 0.5, "t_analysis": 0.55}
    out = {}
    for proto in ("s1s2", "focal"):
        res = scene.execute(tmp_path / proto, quick=True, rerun=False,
                            overrides=dict(common, protocol=proto, pacing_period=0.25))
        s = json.loads(res.json.read_text())
        out[proto] = s["elec_filaments"]["count_per_frame"]
        with open_record(res.h5) as r:
            assert "fields/E_f" not in r.file and "grid_mech" not in r.file
            t_act = r.file["analysis/activation/t_act"][()]
            grid = [r.file[f"grid/{k}"][()] for k in "xyz"]
        if proto == "focal":
            cfg = s["config"]
            assert_largest_beat_starts_at_the_paced_top_centre(t_act, grid, cfg)
    assert out["s1s2"] == [1] * len(out["s1s2"])
    assert max(out["focal"]) == 0


def test_scroll_slab_is_the_cube_run_with_the_slab_defaults():
    slab = find_scene("scroll_slab")
    p = slab.resolve()
    assert (p.nx, p.ny, p.nz, p.dx) == (150, 150, 40, 3e-4)
    # the slab's default is balanced: the seed's single lattice (quasi-static by the modal check)
    assert p.t_s2 == 0.35 and p.preset == "balanced" and p.mech_coarsen == 1 and p.t_analysis < p.t_end
    assert slab.resolve(overrides={"preset": "fast"}).mech_coarsen == 3
    assert slab.run is find_scene("scroll_cube").run
    with pytest.raises(ConfigError, match="mech_coarsen must be"):
        slab.resolve(overrides={"mech_coarsen": "5"})


def test_scroll_cube_in_the_example_wedge_with_its_fibers(tmp_path, capsys, wedge_tool):
    """scroll_cube --quick on the example tissue (scenes/make_wedge_tissue.py) with its fibers rotating
    through the wall, for the excitation and the mechanics: the box's S1-S2 scroll forms (one electrical
    filament in every analysed frame) with a mechanical filament paired to it in most frames, as the
    seed finds in the box; the strain is exactly 0 at every frozen mechanics node and finite elsewhere;
    the record keeps both masks and plot redraws the figure pixel for pixel. A mask whose cubes fall
    apart is refused in one line before anything is written."""

    import h5py
    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main as cli_main

    mod = wedge_tool
    mask = mod.wedge(24, 24, 6)
    np.save(tmp_path / "wedge.npy", mask)
    np.save(tmp_path / "fibers.npy", mod.rotating_fibers(mask))
    scene = find_scene("scroll_cube")
    res = scene.execute(tmp_path / "o", quick=True, rerun=False,
                        overrides={"mask": str(tmp_path / "wedge.npy"), "fiber_field": str(tmp_path / "fibers.npy")})
    s = json.loads(res.json.read_text())
    assert s["elec_filaments"]["count_per_frame"] == [1] * s["frames_analysed"]
    paired = np.asarray(s["filaments"]["mech_paired_per_frame"])
    assert np.mean(paired >= 1) >= 0.9
    with h5py.File(res.h5) as f:
        assert np.array_equal(f["analysis/tissue"][()].astype(bool), mask)
        live = f["analysis/tissue_mech"][()].astype(bool)
        ef = f["fields/E_f"][()]
    assert not live.all() and np.all(ef[:, ~live] == 0.0)
    assert np.all(np.isfinite(ef)) and np.abs(ef[:, live]).max() > 1e-3
    assert cli_main(["plot", str(res.h5), "--out", str(tmp_path / "again.png")]) == 0
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "again.png"), mpimg.imread(res.png))
    two = np.zeros((24, 24, 6), bool)
    two[:10, :10] = True
    two[9:, 9:] = True                   # two blocks sharing one column of nodes: a hinge
    np.save(tmp_path / "two.npy", two)
    capsys.readouterr()
    assert scene.main(["--quick", "--set", f"mask={tmp_path / 'two.npy'}", "--out", str(tmp_path / "n")],
                      exit=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "joined by no face" in err[-1] and len(err) == 1, err
    assert not (tmp_path / "n").exists()
