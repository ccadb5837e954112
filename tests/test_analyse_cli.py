"""``emtaichi analyse``: a scene's own movie gives the scene's own analysis, masks, refusals, 3D.

The reference is the analysis that the ``iso_spiral_2d`` scene (``--quick``: 64 x 64 cells, 16 frames)
writes into its record: exported to ``.npy`` and to a foreign HDF5 layout (axes transposed, spacing and
origin as attributes) the command must reproduce it (same float32 input, same parameters: exact arrays,
positions to 1e-12 because the coordinates are rebuilt from origin + i dx). The synthetic vortices have
known analytic phase ``omega t + arg w(x, y)`` (the Hilbert transform of a cosine over whole periods is
exact), so the singularity count, charge and position are known.
"""
import json

import h5py
import numpy as np
import pytest

from emtaichi.apps.analyse import main
from emtaichi.apps.registry import find_scene

TABLES = ("analysis/mech/singularities", "analysis/mech/tips", "analysis/mech/tips_mean",
          "analysis/elec/singularities")
ARRAYS = ("analysis/mech/phase", "analysis/mech/amplitude", "analysis/elec/phase",
          "analysis/elec/amplitude", "analysis/mech/masked")
# the scene's parameters (emtaichi.experiments.scenes2d: radius 0.15, pair_distance 0.3 lambda_s, absolute floors
# 1e-6 of the Ta amplitude 0.15)
SCENE_OPTS = ["--radius", "0.15", "--pair-distance", "0.3", "--abs-floor", "1.5e-7",
              "--elec-abs-floor", "1.5e-7", "--no-rerun", "--no-figure", "--log-level", "WARNING"]


@pytest.fixture(scope="module")
def scene_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("iso")
    res = find_scene("iso_spiral_2d").execute(d / "scene", quick=True, rerun=False)
    with h5py.File(res.h5) as f:
        strain, Ta = f["fields/strain"][()], f["fields/Ta"][()]
        x, t = f["grid/x"][()], f["time"][()]
    return d, res.h5, strain, Ta, x, t


def _same_analysis(ref_h5, out_h5):
    with h5py.File(ref_h5) as a, h5py.File(out_h5) as b:
        for k in TABLES:
            x, y = a[k][()], b[k][()]
            assert x.shape == y.shape and x.dtype.names == y.dtype.names, k
            for n in x.dtype.names:
                if x[n].dtype.kind == "f":
                    np.testing.assert_allclose(y[n], x[n], rtol=1e-12, atol=1e-12, err_msg=f"{k}:{n}")
                else:
                    assert np.array_equal(x[n], y[n]), f"{k}:{n}"
        for k in ARRAYS:
            assert np.array_equal(a[k][()], b[k][()]), k


def test_npy_export_gives_the_scenes_analysis(scene_run, tmp_path, capsys):
    d, ref, strain, Ta, x, t = scene_run
    np.save(tmp_path / "strain.npy", strain)
    np.save(tmp_path / "Ta.npy", Ta)
    h, x0, dt = float(x[1] - x[0]), float(x[0]), float(t[1] - t[0])
    rc = main([str(tmp_path / "strain.npy"), "--dx", repr(h), f"--origin={x0!r},{x0!r}",
               "--dt", repr(dt), "--electrical", str(tmp_path / "Ta.npy"),
               "--out", str(tmp_path / "out")] + SCENE_OPTS)
    assert rc == 0
    _same_analysis(ref, tmp_path / "out" / "strain_analysis.h5")
    s = json.loads((tmp_path / "out" / "strain_analysis.json").read_text())
    scene_summary = json.loads((d / "scene" / "iso_spiral_2d.json").read_text())["analysis"]
    for key in ("mech_count_hist", "elec_count_hist", "mech_paired_total", "mech_unpaired_total"):
        assert s[key] == scene_summary[key]
    assert s["classifier_r"]["recall"] == scene_summary["classifier_r"]["recall"] == 1.0
    assert "precision 1.000, recall 1.000" in capsys.readouterr().out


def test_foreign_hdf5_layout_gives_the_scenes_analysis(scene_run, tmp_path):
    _, ref, strain, Ta, x, t = scene_run
    path = tmp_path / "us.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("acquisition/run1")
        g.attrs["dx"] = x[1] - x[0]           # on the group: found from the dataset's parents
        ds = g.create_dataset("eps", data=np.transpose(strain, (1, 2, 0)))   # (x, y, t)
        ds.attrs["axis_order"] = "x,y,t"
        ds.attrs["origin"] = [x[0], x[0]]
        ds.attrs["fps"] = 1.0 / (t[1] - t[0])
        e = f.create_dataset("acquisition/run1/voltage", data=np.transpose(Ta, (2, 0, 1)))  # (y, t, x)
        e.attrs["axes"] = "y,t,x"
        e.attrs["origin"] = [x[0], x[0]]
    rc = main([str(path), "--dataset", "acquisition/run1/eps", "--electrical",
               f"{path}:acquisition/run1/voltage", "--out", str(tmp_path / "out")] + SCENE_OPTS)
    assert rc == 0
    _same_analysis(ref, tmp_path / "out" / "us_analysis.h5")


def test_emtaichi_record_input_and_outputs(scene_run, tmp_path):
    _, ref, *_ = scene_run
    rc = main([str(ref), "--electrical", f"{ref}:fields/Ta", "--out", str(tmp_path),
               "--radius", "0.15", "--pair-distance", "0.3", "--abs-floor", "1.5e-7",
               "--elec-abs-floor", "1.5e-7", "--log-level", "WARNING"])
    assert rc == 0
    _same_analysis(ref, tmp_path / "iso_spiral_2d_analysis.h5")
    with h5py.File(tmp_path / "iso_spiral_2d_analysis.h5") as f:
        assert f["grid/x"].attrs["units"] == "lambda_s" and f["time"].attrs["units"] == "T"
    assert (tmp_path / "iso_spiral_2d_analysis.png").stat().st_size > 10_000
    from emtaichi.record.rerun_log import read_rrd_summary

    ents = read_rrd_summary(tmp_path / "iso_spiral_2d_analysis.rrd")
    sing = [v for k, v in ents.items() if k.endswith("analysis/mech/singularities")]
    assert sing and sing[0]["frames"] == list(range(16))


def test_a_scene_record_is_analysed_as_its_scene_did(scene_run, tmp_path):
    """``emtaichi analyse RECORD`` with no option repeats the 2D scene's own analysis: its strain signal,
    Ta as the electrical reference, its circle radius, pairing distance, thresholds and noise floors,
    read from the record; the tables equal the scene's. ``--as-recorded no`` falls back to the general
    defaults (the wavelength estimate), which differ."""
    _, ref, *_ = scene_run
    assert main([str(ref), "--out", str(tmp_path / "a"), "--no-rerun", "--no-figure",
                 "--log-level", "WARNING"]) == 0
    _same_analysis(ref, tmp_path / "a" / "iso_spiral_2d_analysis.h5")
    assert main([str(ref), "--out", str(tmp_path / "b"), "--no-rerun", "--no-figure", "--as-recorded", "no",
                 "--log-level", "WARNING"]) == 0
    with h5py.File(tmp_path / "b" / "iso_spiral_2d_analysis.h5") as f:
        assert "analysis/elec" not in f                    # no electrical movie unless asked for
        assert json.loads(f.attrs["analysis_params"])["radius"] != 0.15


def test_plot_redraws_the_analysis_figure_pixel_for_pixel(scene_run, tmp_path, capsys):
    """``emtaichi plot NAME_analysis.h5`` redraws analyse's figure from the record alone (the record keeps
    the movie frame the figure shows), pixel for pixel, for a 2D movie with an electrical reference and
    a 3D one without."""
    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main as cli_main

    _, ref, *_ = scene_run
    assert main([str(ref), "--out", str(tmp_path / "a"), "--no-rerun", "--log-level", "WARNING"]) == 0
    X, Y, Z = np.meshgrid(XS[::4], XS[::4], np.linspace(0, 0.3, 4), indexing="ij")
    w = np.tanh(np.hypot(X - 0.1 * Z, Y) / CORE) * np.exp(1j * np.arctan2(Y, X - 0.1 * Z))
    np.save(tmp_path / "scroll.npy", np.real(np.exp(2j * np.pi * np.arange(T) / T)[:, None, None, None] * w))
    assert main([str(tmp_path / "scroll.npy"), "--out", str(tmp_path / "a"), "--no-rerun",
                 "--log-level", "WARNING"]) == 0
    for stem in ("iso_spiral_2d_analysis", "scroll_analysis"):
        png = tmp_path / "a" / f"{stem}.png"
        assert cli_main(["plot", str(png.with_suffix(".h5")), "--out", str(tmp_path / f"{stem}_again.png")]) == 0
        np.testing.assert_array_equal(mpimg.imread(tmp_path / f"{stem}_again.png"), mpimg.imread(png))
    # a record written without the figure's frame says so in one line
    with h5py.File(tmp_path / "a" / "scroll_analysis.h5", "a") as f:
        del f["analysis/figure_frame"]
    capsys.readouterr()
    assert cli_main(["plot", str(tmp_path / "a" / "scroll_analysis.h5"), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no 'analysis/figure_frame'" in err[0] and "analyse the movie again" in err[0]


def test_an_interrupted_record_and_a_partial_period_are_warned_of(scene_run, tmp_path, caplog):
    """A record whose run did not finish is analysed with a warning naming its last frame; so is a movie
    that holds one period or less of its oscillation (here half of one), where the Hilbert phase is
    unreliable. A whole period sampled periodically (the 2D scenes' patterns) is not warned of."""
    import shutil

    _, ref, *_ = scene_run
    opts = ["--no-rerun", "--no-figure", "--log-level", "INFO"]
    with caplog.at_level("WARNING", logger="emtaichi"):
        assert main([str(ref), "--out", str(tmp_path / "a")] + opts) == 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"]
    cut = tmp_path / "cut.h5"
    shutil.copy(ref, cut)
    with h5py.File(cut, "a") as f:
        f.attrs["complete"] = False
        t_last = float(f["time"][-1])
    caplog.clear()
    with caplog.at_level("WARNING", logger="emtaichi"):
        assert main([str(cut), "--out", str(tmp_path / "b")] + opts) == 0
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "did not finish (complete=false)" in warned[0] and f"{t_last:g} T" in warned[0]
    t = np.arange(T) / T
    half = np.real(np.exp(1j * np.pi * t)[:, None, None] * _vortex(0.1, 0.2)[None])   # half a period
    np.save(tmp_path / "half.npy", half)
    caplog.clear()
    with caplog.at_level("WARNING", logger="emtaichi"):
        assert main([str(tmp_path / "half.npy"), "--out", str(tmp_path / "c")] + opts) == 0
    assert any("one period or less" in r.getMessage() for r in caplog.records if r.levelname == "WARNING")


# ------------------------------------------------------------------------------- synthetic vortices
N, T = 64, 16
XS = np.linspace(-1.0, 1.0, N)
H = float(XS[1] - XS[0])
CORE = 0.3   # amplitude core radius: |w| = tanh(r / CORE)


def _vortex(x0, y0, charge=1):
    X, Y = np.meshgrid(XS, XS, indexing="ij")
    r = np.hypot(X - x0, Y - y0)
    return np.tanh(r / CORE) * np.exp(1j * charge * np.arctan2(Y - y0, X - x0))


def _movie(w, frames=T):
    t = np.arange(frames) / frames
    return np.real(np.exp(2j * np.pi * t)[:, None, None] * w[None]).astype(np.float64)


def _run(tmp_path, arrays, *extra, name="v"):
    paths = []
    for k, a in enumerate(arrays):
        p = tmp_path / f"{name}{k}.npy"
        np.save(p, a)
        paths.append(str(p))
    out = tmp_path / f"out_{name}"
    rc = main([paths[0], "--dx", repr(H), "--origin=-1,-1", "--out", str(out), "--no-rerun",
               "--no-figure", "--log-level", "WARNING", *[e.format(*paths) for e in extra]])
    if rc:
        return rc, None
    with h5py.File(out / f"{name}0_analysis.h5") as f:
        return rc, f["analysis/mech/singularities"][()]


def test_vortex_with_mask(tmp_path, caplog):
    i0 = 20                                  # first tissue column: x >= XS[20]
    xb = XS[i0] + 0.5 * H                   # vortex B inside the first tissue plaquette column
    w = _vortex(0.4, 0.1, +1) * _vortex(xb, -0.4, -1) * _vortex(-0.7, 0.5, +1)   # A, B, C (C outside)
    s = _movie(w)
    tissue = np.zeros((N, N), bool)
    tissue[i0:] = True
    np.save(tmp_path / "mask.npy", tissue.astype(np.uint8))
    # unmasked: all three, with their charges
    with caplog.at_level("INFO", logger="emtaichi.record.hdf5"):
        rc, m = _run(tmp_path, [s], "--radius", "0.1", "--pair-distance", "0.2", name="all")
    assert rc == 0
    assert np.array_equal(np.bincount(m["frame"], minlength=T), np.full(T, 3))
    # the analysis record has datasets and no field frames: its closing line counts the datasets
    closed = [r.getMessage() for r in caplog.records if "closed (complete=True" in r.getMessage()]
    assert closed and " datasets)" in closed[-1] and "0 frames" not in closed[-1], closed
    # garbage outside the tissue (NaN where an ultrasound sector has no data) is ignored with a mask
    s_bad = s.copy()
    s_bad[:, :5] = np.nan
    rc, m = _run(tmp_path, [s_bad], "--mask", str(tmp_path / "mask.npy"), "--radius", "0.1",
                 "--pair-distance", "0.2", name="masked")
    assert rc == 0
    # only A survives: C is on masked points, B is next to them (margin 1)
    assert np.array_equal(np.bincount(m["frame"], minlength=T), np.ones(T, int))
    assert np.all(m["charge"] == 1)
    assert np.all(np.hypot(m["x"] - 0.4, m["y"] - 0.1) < 0.5 * H)
    # margin 0: B (in tissue, its plaquette's corners all tissue) is reported, C still is not
    rc, m = _run(tmp_path, [s], "--mask", str(tmp_path / "mask.npy"), "--margin", "0", "--radius",
                 "0.1", "--pair-distance", "0.2", name="margin0")
    assert rc == 0
    assert np.array_equal(np.bincount(m["frame"], minlength=T), np.full(T, 2))
    b = m[m["charge"] == -1]
    assert b.size == T and np.all(np.hypot(b["x"] - xb, b["y"] + 0.4) < 0.5 * H)
    assert np.all(m["x"] > XS[i0])           # never on a masked point


def test_circle_score_ignores_points_outside_the_tissue(tmp_path):
    # one vortex 0.2 from the mask edge, circle radius 0.3: about 27 % of the circle lies outside.
    # |w| = tanh(r / CORE) is radially symmetric, so the tissue-aware score is tanh(0.3 / CORE) over the
    # largest analysed amplitude (bilinear interpolation error ~ h^2 |A''| / 8 ~ 1e-3).
    x0 = 0.0
    i0 = int(np.searchsorted(XS, x0 - 0.2))
    tissue = np.zeros((N, N), bool)
    tissue[i0:] = True
    np.save(tmp_path / "mask.npy", tissue)
    s = _movie(_vortex(x0, 0.0))
    rc, m = _run(tmp_path, [s], "--mask", str(tmp_path / "mask.npy"), "--margin", "0", "--radius",
                 "0.3", "--pair-distance", "0.3", name="circ")
    assert rc == 0 and m.size == T
    X, Y = np.meshgrid(XS[i0:], XS, indexing="ij")
    expected = np.tanh(0.3 / CORE) / np.tanh(np.hypot(X - x0, Y).max() / CORE)
    np.testing.assert_allclose(m["score_r"], expected, rtol=5e-3)
    blind = (1 - np.arccos((x0 - XS[i0]) / 0.3) / np.pi) * expected   # zero amplitude outside
    assert np.all(m["score_r"] > blind * 1.2)


def test_fill_interpolates_isolated_gaps(tmp_path, capsys):
    s = _movie(_vortex(0.1, 0.2))
    s[3, 10, 12] = np.nan
    s[7, 40, 41] = np.inf
    s[8, 40, 41] = np.nan
    rc, _ = _run(tmp_path, [s], name="gaps")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err
    assert "3 non-finite values (2 NaN, 1 inf) at 2 points in 3 of 16 frames" in err
    assert "first at frame 3 at x index 10, y index 12" in err and "--fill interpolate" in err
    rc, m = _run(tmp_path, [s], "--fill", "interpolate", name="gaps")
    assert rc == 0
    assert np.array_equal(np.bincount(m["frame"], minlength=T), np.ones(T, int))
    s2 = json.loads((tmp_path / "out_gaps" / "gaps0_analysis.json").read_text())
    assert s2["filled_values"] == 3


def test_electrical_pairing_precision_recall(tmp_path):
    # mechanical: the rotor A plus an unpaired pair (B, C) away from it; electrical: the rotor only
    mech = _movie(_vortex(0.4, 0.1) * _vortex(-0.5, -0.5, -1) * _vortex(-0.5, 0.3, +1))
    elec = _movie(_vortex(0.4, 0.1))
    rc, m = _run(tmp_path, [mech, elec], "--electrical", "{1}", "--radius", "0.1", "--pair-distance",
                 "0.2", name="pair")
    assert rc == 0
    paired = m[m["paired"]]
    assert paired.size == T and np.all(np.hypot(paired["x"] - 0.4, paired["y"] - 0.1) < H)
    s = json.loads((tmp_path / "out_pair" / "pair0_analysis.json").read_text())
    assert s["mech_paired_total"] == T and s["mech_unpaired_total"] == 2 * T
    assert s["elec_found_fraction"] == 1.0
    for key, pred in (("classifier_seed", "pred_seed"), ("classifier_r", "pred_r")):
        tp = int((m[pred] & m["paired"]).sum())
        fp = int((m[pred] & ~m["paired"]).sum())
        assert s[key]["tp"] == tp and s[key]["fp"] == fp
        assert s[key]["recall"] == tp / T


def test_3d_straight_filament(tmp_path):
    nx, nz, frames = 24, 6, 16
    xs = np.linspace(-1, 1, nx)
    zs = np.linspace(0, 0.5, nz)
    X, Y, Z = np.meshgrid(xs, xs, zs, indexing="ij")
    x0 = 0.05 + 0.2 * Z                       # a tilted straight filament
    w = np.tanh(np.hypot(X - x0, Y) / CORE) * np.exp(1j * np.arctan2(Y, X - x0))
    t = np.arange(frames) / frames
    s = np.real(np.exp(2j * np.pi * t)[:, None, None, None] * w[None])
    np.save(tmp_path / "scroll.npy", s)
    rc = main([str(tmp_path / "scroll.npy"), "--dx", f"{float(xs[1] - xs[0])!r},{float(xs[1] - xs[0])!r},0.1",
               "--origin=-1,-1,0", "--out", str(tmp_path / "o"), "--no-rerun", "--log-level", "WARNING"])
    assert rc == 0
    with h5py.File(tmp_path / "o" / "scroll_analysis.h5") as f:
        fil = f["analysis/mech/filaments"][()]
        sing = f["analysis/mech/singularities"][()]
    assert np.array_equal(np.bincount(sing["frame"], minlength=frames), np.full(frames, nz))
    assert np.all(fil["filament"] == 0) and not fil["closed"].any()   # one open filament per frame
    np.testing.assert_allclose(fil["x"], 0.05 + 0.2 * fil["z"], atol=0.5 * (xs[1] - xs[0]))
    assert np.all(np.abs(fil["y"]) < 0.5 * (xs[1] - xs[0]))


# ------------------------------------------------------------------------------- refusals
def _refused(capsys, argv, *needles, out=None):
    rc = main(argv + ["--log-level", "WARNING"])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.count("\n") == 0 and err.startswith("emtaichi analyse: "), err
    for n in needles:
        assert n in err, err
    if out is not None:
        assert not out.exists()
    return err


def test_refusals(tmp_path, capsys):
    out = tmp_path / "never"
    o = ["--out", str(out)]
    good = _movie(_vortex(0.1, 0.2))
    np.save(tmp_path / "good.npy", good)
    _refused(capsys, [str(tmp_path / "nope.h5")] + o, "FILE must be an existing", out=out)
    # a missing dataset lists what the file has
    with h5py.File(tmp_path / "f.h5", "w") as f:
        f["a/movie"] = good
        f["b/other"] = np.zeros((3, 4))
    _refused(capsys, [str(tmp_path / "f.h5"), "--dataset", "strain"] + o,
             "--dataset 'strain' is not a dataset of f.h5", "a/movie (16, 64, 64)", "b/other (3, 4)", out=out)
    # wrong rank
    np.save(tmp_path / "flat.npy", np.zeros((16, 64)))
    _refused(capsys, [str(tmp_path / "flat.npy")] + o, "rank 2", out=out)
    # axis order that does not match the shape, or is no permutation of t,x,y[,z]
    _refused(capsys, [str(tmp_path / "good.npy"), "--axes", "t,x,y,z"] + o, "names 4 axes", "rank 3", out=out)
    _refused(capsys, [str(tmp_path / "good.npy"), "--axes", "t,x,q"] + o, "permutation of t,x,y", out=out)
    # too short for any analysis, and for the window asked
    np.save(tmp_path / "short.npy", good[:3])
    _refused(capsys, [str(tmp_path / "short.npy")] + o, "3 frames", "at least 4", out=out)
    _refused(capsys, [str(tmp_path / "good.npy"), "--window", "32"] + o,
             "16 frames, too short for one analysis window of --window 32", out=out)
    # electrical movie and mask on another grid
    np.save(tmp_path / "small.npy", good[:, :32])
    _refused(capsys, [str(tmp_path / "good.npy"), "--electrical", str(tmp_path / "small.npy")] + o,
             "--electrical", "(16, 32, 64)", out=out)
    np.save(tmp_path / "m.npy", np.ones((32, 32)))
    _refused(capsys, [str(tmp_path / "good.npy"), "--mask", str(tmp_path / "m.npy")] + o,
             "--mask", "(32, 32)", "(64, 64)", out=out)
    # a bad option value is one line too
    _refused(capsys, [str(tmp_path / "good.npy"), "--dt", "abc"] + o, "--dt", out=out)
    _refused(capsys, [str(tmp_path / "good.npy"), "--dx", "-0.1"] + o, "--dx must be > 0", out=out)
    (tmp_path / "afile").write_text("")
    _refused(capsys, [str(tmp_path / "good.npy"), "--out", str(tmp_path / "afile")], "--out must be a folder")
    # checked before the movie is read: an empty name (not the current folder) and a folder that
    # cannot be created
    _refused(capsys, [str(tmp_path / "good.npy"), "--out", ""], "--out must name a folder, got ''")
    _refused(capsys, [str(tmp_path / "good.npy"), "--out", "/proc/x/y"], "--out must be a folder that can be created")
    # preprocessing options are named as typed (not by their field names), before the movie is read
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    for opt, field in (("--smooth=-3", "spatial_sigma"), ("--downsample=0", "downsample"),
                       ("--lowpass-order=0", "temporal_order"), ("--frame-step=0", "frame_step")):
        err = _refused(capsys, [str(tmp_path / "junk.h5"), opt] + o, opt.split("=")[0] + " must be", out=out)
        assert not err.startswith(f"emtaichi analyse: {field} "), err
    # without --dataset, the choice offered is among the movies, not every dataset of the file
    with h5py.File(tmp_path / "two.h5", "w") as f:
        f["a"], f["b"], f["grid_x"] = good, good, np.zeros(64)
    err = _refused(capsys, [str(tmp_path / "two.h5")] + o, "--dataset is needed", "a (16, 64, 64)",
                   "b (16, 64, 64)", out=out)
    assert "grid_x" not in err


def test_emtaichi_cli_delegates(tmp_path, capsys):
    from emtaichi.apps.cli import main as cli_main

    assert cli_main(["analyse", str(tmp_path / "missing.npy")]) == 2
    assert "emtaichi analyse: FILE must be an existing" in capsys.readouterr().err


def test_npz_with_its_own_axes_and_spacing(tmp_path):
    s = _movie(_vortex(0.3, -0.2))
    np.savez(tmp_path / "m.npz", movie=np.transpose(s, (1, 2, 0)), axes="x,y,t", dx=H,
             origin=np.array([-1.0, -1.0]))
    rc = main([str(tmp_path / "m.npz"), "--out", str(tmp_path), "--no-rerun", "--no-figure",
               "--radius", "0.1", "--pair-distance", "0.2", "--log-level", "WARNING"])
    assert rc == 0
    with h5py.File(tmp_path / "m_analysis.h5") as f:
        m = f["analysis/mech/singularities"][()]
        np.testing.assert_allclose(f["grid/x"][()], XS, atol=1e-12)
    assert m.size == T and np.all(m["charge"] == 1)
    assert np.all(np.hypot(m["x"] - 0.3, m["y"] + 0.2) < 0.5 * H)


def test_preprocessing_recovers_the_core_of_a_noisy_movie(scene_run, tmp_path):
    """White noise at 0 dB (docs/analyse.md: raw precision ~0.04) on the scene's strain; smoothing and the
    automatic periodic low-pass bring back the noise-free result: one singularity per frame, paired, at
    the scene's own core."""
    from emtaichi.analysis.preprocess import white_noise

    _, ref, strain, Ta, x, t = scene_run
    np.save(tmp_path / "noisy.npy", white_noise(strain, 0.0, np.random.default_rng(5)))
    np.save(tmp_path / "Ta.npy", Ta)
    common = [str(tmp_path / "noisy.npy"), "--dx", repr(float(x[1] - x[0])),
              f"--origin={float(x[0])!r},{float(x[0])!r}", "--dt", repr(float(t[1] - t[0])),
              "--electrical", str(tmp_path / "Ta.npy")] + SCENE_OPTS
    assert main(common + ["--out", str(tmp_path / "raw")]) == 0
    raw = json.loads((tmp_path / "raw" / "noisy_analysis.json").read_text())
    assert raw["mech_count_mean"] > 50 and raw["classifier_r"]["precision"] < 0.2
    assert main(common + ["--out", str(tmp_path / "pre"), "--smooth", "0.0625", "--lowpass", "auto",
                          "--lowpass-mode", "periodic"]) == 0
    pre = json.loads((tmp_path / "pre" / "noisy_analysis.json").read_text())
    assert pre["mech_count_hist"] == {"1": 16}
    assert pre["classifier_r"]["precision"] == 1.0 and pre["classifier_r"]["recall"] == 1.0
    assert pre["preprocess"]["temporal_cutoff"] == pytest.approx(2.5)   # 2.5 x one rotation per T
    with h5py.File(ref) as a, h5py.File(tmp_path / "pre" / "noisy_analysis.h5") as b:
        m0, m1 = a["analysis/mech/singularities"][()], b["analysis/mech/singularities"][()]
    assert np.all(m1["charge"] == m0["charge"])
    assert np.all(np.hypot(m1["x"] - m0["x"], m1["y"] - m0["y"]) < 2 * (x[1] - x[0]))


def test_refuses_a_movie_larger_than_the_memory(tmp_path, capsys, monkeypatch):
    import emtaichi.core.machine

    np.save(tmp_path / "good.npy", _movie(_vortex(0.1, 0.2)))
    monkeypatch.setattr(emtaichi.core.machine, "available_memory", lambda: 1e6)   # 1 MB left
    _refused(capsys, [str(tmp_path / "good.npy"), "--out", str(tmp_path / "o")],
             "needs about", "GB are available", "--downsample", out=tmp_path / "o")


@pytest.mark.parametrize("where", [0.02, 0.1, 0.3, 0.5, 0.7, 0.9, 0.98])
def test_a_damaged_hdf5_gives_one_line_never_a_traceback(scene_run, tmp_path, capsys, where):
    """The scene's record with 256 bytes flipped at a fraction of its length (the superblock, object
    headers, B-trees, compressed chunks or the heap, depending on where): the analysis either reads
    what it needs and succeeds, or refuses the file in one line naming it; never a traceback."""
    d, ref, *_ = scene_run
    data = bytearray(ref.read_bytes())
    i = int(where * (len(data) - 256))
    data[i:i + 256] = bytes(b ^ 0xFF for b in data[i:i + 256])
    bad = tmp_path / "bad.h5"
    bad.write_bytes(bytes(data))
    capsys.readouterr()
    rc = main([str(bad), "--out", str(tmp_path / "out")] + SCENE_OPTS)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc != 0:
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and "bad.h5" in lines[0], err


def test_a_drifting_vortex_is_one_track(tmp_path):
    """A +1 vortex drifting 0.02 per frame along x (a meandering rotor's core): analyse follows it as one
    track over the whole movie (born and dying at the movie's ends). Away from the movie's ends, where
    the Hilbert transform's edge effects move the singularity (measured: 0.13 off in the last frame),
    the track follows the drift within 2 cells (measured 1.3)."""
    frames = 24
    X, Y = np.meshgrid(XS, XS, indexing="ij")
    t = np.arange(frames) / 8.0
    s = np.stack([np.real(np.exp(2j * np.pi * tk) * np.tanh(np.hypot(X - (-0.3 + 0.02 * k), Y - 0.1) / CORE)
                          * np.exp(1j * np.arctan2(Y - 0.1, X - (-0.3 + 0.02 * k))))
                  for k, tk in enumerate(t)])
    np.save(tmp_path / "drift.npy", s)
    assert main([str(tmp_path / "drift.npy"), "--dx", repr(H), "--origin=-1,-1", "--radius", "0.15",
                 "--pair-distance", "0.3", "--out", str(tmp_path / "o"), "--no-rerun", "--no-figure",
                 "--log-level", "WARNING"]) == 0
    summary = json.loads((tmp_path / "o" / "drift_analysis.json").read_text())["tracks"]
    assert summary["all"]["tracks"] == 1 and summary["births"]["movie"] == 1 == summary["deaths"]["movie"]
    with h5py.File(tmp_path / "o" / "drift_analysis.h5") as f:
        tr = f["analysis/mech/tracks"][()]
        assert np.all(f["analysis/mech/track_of"][()] == 0)
        m = f["analysis/mech/singularities"][()]
    assert tr["frames"][0] == frames and np.array_equal(m["frame"], np.arange(frames))
    inner = slice(2, frames - 2)
    assert np.all(np.abs(m["x"][inner] - (-0.3 + 0.02 * m["frame"][inner])) <= 2 * H)
