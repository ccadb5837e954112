"""What a user met in the first month (issue 31), each finding tested the way it was found: the command
as the user typed it, and a refusal or the correct output."""

import json
import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError


# -- item 2: one angle unit for fibers (radians), and a refusal of values that cannot be radians ------------

def test_check_fiber_angles_takes_radians_and_refuses_degrees():
    """The one check of a fiber field (Python API and command line) takes radians: a fiber rotating from
    -pi/3 to pi/3 passes unchanged; the same field in degrees (-60 to 60) cannot be radians (beyond 2 pi)
    and is refused in one line that says so and gives the conversion."""
    from emtaichi.core.tissue import check_fiber_angles

    shape = (4, 3, 5)
    rad = np.broadcast_to(np.linspace(-math.pi / 3, math.pi / 3, 5), shape).copy()
    np.testing.assert_array_equal(check_fiber_angles(rad, shape), rad)
    with pytest.raises(ConfigError) as e:
        check_fiber_angles(np.degrees(rad), shape)
    msg = str(e.value)
    assert "\n" not in msg and "radians" in msg and "degrees" in msg and "-1.047 rad" in msg
    # off the tissue any value is allowed (it is not used)
    mask = np.ones(shape, bool)
    mask[0] = False
    far = rad.copy()
    far[0] = 1e3
    np.testing.assert_array_equal(check_fiber_angles(far, shape, mask)[1:], rad[1:])


def test_a_fiber_field_in_degrees_on_the_command_line_is_refused(tmp_path, capsys, wedge_tool):
    """The finding: the README's wedge with a fiber field written in the other unit ran with fibers along
    x. ``emtaichi run scroll_cube --quick --set mask=wedge.npy --set fiber_field=fibers.npy`` with the
    example's fibers in degrees: exit 2, one line naming fiber_field, before anything is written. The
    example tool writes radians, which the same check takes."""
    from emtaichi.apps.cli import main
    from emtaichi.record.movie_files import load_fiber_field

    mask = wedge_tool.wedge(24, 24, 6)
    fib = wedge_tool.rotating_fibers(mask)
    assert math.isclose(fib[mask].min(), -math.pi / 3) and math.isclose(fib[mask].max(), math.pi / 3)
    np.save(tmp_path / "wedge.npy", mask)
    np.save(tmp_path / "fibers.npy", fib)
    np.testing.assert_allclose(load_fiber_field(str(tmp_path / "fibers.npy"), mask.shape, mask), fib)
    np.save(tmp_path / "fibers.npy", np.degrees(fib))
    capsys.readouterr()
    out = tmp_path / "o"
    assert main(["run", "scroll_cube", "--quick", "--out", str(out), "--set", f"mask={tmp_path / 'wedge.npy'}",
                 "--set", f"fiber_field={tmp_path / 'fibers.npy'}"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "fiber_field" in lines[0] and "radians" in lines[0], lines
    assert not out.exists()


def test_make_wedge_tissue_help_shows_its_defaults(wedge_tool, capsys):
    """``python scenes/make_wedge_tissue.py --help`` shows each option's default (it showed none)."""
    with pytest.raises(SystemExit):
        wedge_tool.main(["--help"])
    import re

    out = capsys.readouterr().out
    options = " ".join(out.split("options:", 1)[1].split())   # argparse wraps the help lines
    for opt, default in (("--nx", "50"), ("--ny", "50"), ("--nz", "6"), ("--fibers", "none")):
        assert re.search(rf"{opt} \S+ ((?! --[a-z]).)*\(default: {default}\)", options), (opt, options)
    assert "radians" in options


# -- items 4 and 5: analyse says what its counts are, and flags the Hilbert transform's edges -----------------

def _vortex(nt, n=40, periods=None, drift=0.0):
    """One vortex (a single singularity in every frame) turning ``periods`` times over ``nt`` frames
    (None: one turn per 20 frames, whole periods), its core drifting by ``drift`` in x."""
    x = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    turns = np.arange(nt) / 20 if periods is None else np.arange(nt) / nt * periods
    x0 = -0.5 * drift + drift * np.arange(nt) / nt
    return np.stack([np.cos(np.arctan2(Y, X - x0[i]) - 2 * np.pi * turns[i] + 4 * np.hypot(X - x0[i], Y))
                     for i in range(nt)]).astype(np.float32)


def _analyse(args, capsys):
    from emtaichi.apps.analyse import main

    capsys.readouterr()
    assert main(args + ["--no-rerun", "--no-figure"]) == 0
    return capsys.readouterr()


def test_analyse_of_a_3d_voltage_movie_counts_per_slice_and_calls_them_electrical(tmp_path, capsys):
    """The finding: a 3D movie's count was the sum over its z-slices without a word, and a voltage movie's
    singularities were "mechanical". One vortex through 5 slices of a voltage dataset U: the report says
    electrical, summed over the 5 z-slices, mean 5 (1 per slice), as the summary does."""
    import h5py

    v = np.repeat(_vortex(60)[..., None], 5, axis=3)
    with h5py.File(tmp_path / "volt.h5", "w") as f:
        f["U"] = v
    out = _analyse([str(tmp_path / "volt.h5"), "--out", str(tmp_path / "o")], capsys).out
    line = next(ln for ln in out.splitlines() if "singularities per frame" in ln)
    assert line.strip().startswith("electrical singularities per frame, summed over its 5 z-slices: mean 5.00 "
                                   "(1 per slice)"), line
    assert "mechanical" not in out
    s = json.loads((tmp_path / "o" / "volt_analysis.json").read_text())
    assert s["movie_kind"] == "electrical" and s["mech_count_per_slice_mean"] == 1.0
    assert "5 z-slices" in s["count_counted_over"]
    # --kind says what the name does not
    out = _analyse([str(tmp_path / "volt.h5"), "--kind", "mechanical", "--out", str(tmp_path / "o")], capsys).out
    assert "mechanical singularities per frame, summed over its 5 z-slices" in out


def test_analyse_flags_the_hilbert_edges_of_a_movie_that_is_not_whole_periods(tmp_path, capsys, caplog):
    """The finding: a moving core's movie (not whole periods) had spurious singularities in its first and
    last frames without a warning. One vortex, so one singularity in every frame: the edge frames are
    flagged (a warning and the report), and the mean away from them is the truth, 1; a movie of whole
    periods (the Hilbert transform sees it as periodic) is not flagged."""
    import logging

    np.save(tmp_path / "moving.npy", _vortex(60, periods=2.37, drift=0.6))
    with caplog.at_level(logging.WARNING, logger="emtaichi.apps.analyse"):
        out = _analyse([str(tmp_path / "moving.npy"), "--out", str(tmp_path / "o")], capsys).out
    warned = [r.getMessage() for r in caplog.records if "Hilbert transform's edges" in r.getMessage()]
    assert len(warned) == 1
    s = json.loads((tmp_path / "o" / "moving_analysis.json").read_text())
    e = s["hilbert_edges"]
    assert not e["periodic"] and e["count_mean_away_from_edges"] == 1.0
    assert max(e["counts_first_frames"][0], e["counts_last_frames"][-1]) > 1   # what the edges do here
    assert "away from them (frames 3 to 56): mean 1.00 per frame" in out
    caplog.clear()
    np.save(tmp_path / "whole.npy", _vortex(60))
    with caplog.at_level(logging.WARNING, logger="emtaichi.apps.analyse"):
        out = _analyse([str(tmp_path / "whole.npy"), "--out", str(tmp_path / "o")], capsys).out
    assert not [r for r in caplog.records if "edges" in r.getMessage()] and "not whole periods" not in out
    s = json.loads((tmp_path / "o" / "whole_analysis.json").read_text())
    assert s["hilbert_edges"] == {"periodic": True} and s["mech_count_mean"] == 1.0


# -- item 7 and issue 30: analyse on an interrupted 3D record, and the window its summary gives ---------------

def _cube_record(path, frames, complete, summary=None):
    """A 3D coupled scene's record as scroll_cube writes it (fields E_f and U on a 10 x 10 x 3 grid, its
    config's analysis window), with ``frames`` frames of one vortex every 20 frames, 1 ms apart."""
    from emtaichi.record.hdf5 import RecordWriter

    cfg = {"t_mech": 0.0, "t_analysis": 0.01, "t_end": 0.06, "circle_radius": 0.5, "pairing_distance": 1.0}
    w = RecordWriter(path, "scroll_cube", cfg)
    x = np.arange(10.0)
    w.set_grid(x=x, y=x, z=np.arange(3.0))
    w.add_field("E_f", (10, 10, 3), units="1", description="fiber strain")
    w.add_field("U", (10, 10, 3), units="1", description="voltage")
    v = np.repeat(_vortex(max(frames, 1), n=10)[..., None], 3, axis=3)
    for i in range(frames):
        w.append(1e-3 * i, E_f=v[i], U=v[i])
    if summary is not None:
        w.set_summary(summary)
    w.close(complete=complete)
    return path


def test_analyse_of_an_interrupted_3d_record_without_frames_is_one_line(tmp_path, capsys):
    """The finding: ``emtaichi analyse fields/scroll_cube.h5`` on a run interrupted before its first frame
    was an IndexError traceback. Now: exit 2, one line saying the run did not finish and holds no frame,
    and no output folder."""
    from emtaichi.apps.analyse import main

    h5 = _cube_record(tmp_path / "scroll_cube.h5", 0, complete=False)
    capsys.readouterr()
    assert main([str(h5), "--out", str(tmp_path / "o")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if " INFO " not in ln]
    assert len(err) == 1 and "did not finish" in err[0] and "holds no frame" in err[0], err
    assert not (tmp_path / "o").exists()


def test_analyse_says_where_a_records_window_comes_from(tmp_path, capsys, caplog):
    """Issue 30: an unreadable summary changed analyse's window without a word. The record's own summary
    gives the window (a damaged NAME.json beside it does not matter); without any summary (a run that
    did not finish) the scene's rule gives it, in one warning line naming the cause; a record without its
    own summary beside a damaged NAME.json is refused in one line (a guess would analyse other frames)."""
    import logging

    from emtaichi.apps.analyse import main

    own = _cube_record(tmp_path / "a" / "scroll_cube.h5", 60, True, {"analysis_window_s": [0.02, 0.05]})
    own.with_suffix(".json").write_text("{ damaged")
    _analyse([str(own), "--out", str(tmp_path / "o"), "--name", "own"], capsys)
    s = json.loads((tmp_path / "o" / "own_analysis.json").read_text())
    assert s["shape_t_x_y_z"][0] == 31                  # 20 ms to 50 ms at 1 ms

    bare = _cube_record(tmp_path / "b" / "scroll_cube.h5", 60, False)
    with caplog.at_level(logging.WARNING):
        _analyse([str(bare), "--out", str(tmp_path / "o"), "--name", "bare"], capsys)
    why = [r.getMessage() for r in caplog.records if "no summary of its run" in r.getMessage()]
    assert len(why) == 1 and "0.01 to 0.05 s" in why[0]
    s = json.loads((tmp_path / "o" / "bare_analysis.json").read_text())
    assert s["shape_t_x_y_z"][0] == 41                  # t_analysis 10 ms to t_end - 10 ms

    bare.with_suffix(".json").write_text("{ damaged")
    capsys.readouterr()
    assert main([str(bare), "--out", str(tmp_path / "o"), "--name", "bad", "--no-rerun", "--no-figure"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if " INFO " not in ln and "WARNING" not in ln]
    assert len(err) == 1 and "damaged" in err[0] and "--as-recorded no" in err[0], err
    assert not (tmp_path / "o" / "bad_analysis.h5").exists()


# -- item 16: files that say what they hold -------------------------------------------------------------------

def test_electrical_npy_beside_an_hdf5_movie_with_dx_dt_takes_its_grid(tmp_path, capsys):
    """The finding: ``emtaichi analyse strain.h5 --electrical volt.npy``, the HDF5 movie carrying dx and
    dt attributes, was refused ("x coordinates differ") unless --dx and --dt were given again. A bare
    .npy of the movie's shape takes the movie's coordinates and times: the vortex's singularity pairs
    with its own electrical twin in every frame."""
    import h5py

    v = _vortex(60)
    with h5py.File(tmp_path / "strain.h5", "w") as f:
        d = f.create_dataset("strain", data=v)
        d.attrs["dx"], d.attrs["dt"] = 1e-4, 1e-3
    np.save(tmp_path / "volt.npy", v)
    out = _analyse([str(tmp_path / "strain.h5"), "--electrical", str(tmp_path / "volt.npy"),
                    "--out", str(tmp_path / "o")], capsys).out
    assert "paired mechanical 60, unpaired 0" in out, out


def test_analyse_filament_table_has_the_scenes_length_and_ends(tmp_path, capsys):
    """analyse's filament table has the scene's ``length`` and ``ends`` columns: a vortex line straight
    through 5 z-slices 1 sample apart is 4 samples long and ends on the boundary at both ends."""
    import h5py

    with h5py.File(tmp_path / "volt.h5", "w") as f:
        f["U"] = np.repeat(_vortex(60)[..., None], 5, axis=3)
    _analyse([str(tmp_path / "volt.h5"), "--out", str(tmp_path / "o")], capsys)
    with h5py.File(tmp_path / "o" / "volt_analysis.h5") as f:
        t = f["analysis/mech/filaments"][()]
        units = json.loads(f["analysis/mech/filaments"].attrs["units"])
    assert {"length", "ends"} <= set(t.dtype.names) and units["length"] == "samples"
    np.testing.assert_allclose(t["length"], 4.0, rtol=1e-12)
    assert set(t["ends"]) == {b"boundary"}


def test_analyse_sidecar_names_its_blocks_by_what_they_analyse(tmp_path, capsys):
    """Item 15: analyse's mechanical phase sat in a ParaView block named "excitation analysis" (the grid's
    name). A 3D strain movie's blocks are "mechanical analysis" and "mechanical filaments"; a voltage
    movie's "electrical analysis" and "electrical filaments"."""
    import xml.etree.ElementTree as ET

    import h5py

    v = np.repeat(_vortex(60)[..., None], 5, axis=3)
    for name, kind in (("U", "electrical"), ("strain", "mechanical")):
        with h5py.File(tmp_path / f"{name}.h5", "w") as f:
            f[name] = v
        _analyse([str(tmp_path / f"{name}.h5"), "--out", str(tmp_path / "o")], capsys)
        root = ET.parse(tmp_path / "o" / f"{name}_analysis.xdmf").getroot()
        blocks = {g.get("Name") for g in root.find("Domain")}
        assert {f"{kind} analysis", f"{kind} filaments"} <= blocks and not any("excitation" in b for b in blocks), blocks


# -- item 13: analyse's figure, read as a reader would ----------------------------------------------------------

def test_analyse_figure_maps_at_equal_aspect_in_mm_with_its_markers_explained(tmp_path, capsys):
    """The findings: a 16 x 8 mm field drawn square, overlapping metre tick labels, an unexplained green
    "+", empty score panels on a movie without singularities. A 16 x 8 mm spiral with an electrical
    reference: every map at equal aspect (its axes box 2:1), coordinates in mm, the phase map's legend
    names the "+"; a plane wave (no singularity): each score panel says there is nothing to score. The
    suite's figure audit (conftest) reads both saved figures for overlapping labels."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    from emtaichi.apps.analyse import main
    from emtaichi.record.hdf5 import open_record
    from emtaichi.record.movie_files import analysis_figure

    x, y = np.linspace(-8e-3, 8e-3, 64), np.linspace(-4e-3, 4e-3, 32)
    X, Y = np.meshgrid(x, y, indexing="ij")
    spiral = np.stack([np.cos(np.arctan2(Y, X) - 2 * np.pi * i / 20 + 800 * np.hypot(X, Y)) for i in range(40)])
    plane = np.stack([np.cos(2 * np.pi * i / 20 - 500 * X) for i in range(40)])
    for name, movie in (("rect", spiral), ("plane", plane)):
        with h5py.File(tmp_path / f"{name}.h5", "w") as f:
            d = f.create_dataset("strain", data=movie.astype(np.float32))
            d.attrs["dx"], d.attrs["dt"] = x[1] - x[0], 1e-3
    np.save(tmp_path / "v.npy", spiral.astype(np.float32))
    capsys.readouterr()
    assert main([str(tmp_path / "rect.h5"), "--electrical", str(tmp_path / "v.npy"), "--out", str(tmp_path / "o"),
                 "--no-rerun"]) == 0
    assert main([str(tmp_path / "plane.h5"), "--out", str(tmp_path / "o"), "--no-rerun"]) == 0
    with open_record(tmp_path / "o" / "rect_analysis.h5") as rec:
        fig = analysis_figure(rec, rec.summary)
    fig.canvas.draw()
    maps = fig.axes[0], fig.axes[1], fig.axes[2]
    for ax in maps:
        box = ax.get_window_extent()
        assert ax.get_xlabel() == "x (mm)" and ax.get_aspect() == 1.0
        assert box.width / box.height == pytest.approx(16 / (8 * 31 / 32 * 64 / 63), rel=0.02)
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "electrical reference singularity" in legend
    with open_record(tmp_path / "o" / "plane_analysis.h5") as rec:
        fig = analysis_figure(rec, rec.summary)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert sum("nothing to score" in t for t in texts) == 2
