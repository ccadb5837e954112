"""The rerun recording: entities and frame counts read back with rerun's own reader."""
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest

from emtaichi.analysis.phase import hilbert_phase
from emtaichi.analysis.singularities import find_singularities
from emtaichi.core.config import Config, param
from emtaichi.record.rerun_log import RerunRecorder, read_rrd_summary
from emtaichi.run.scene import Scene

XS = np.linspace(-1, 1, 21)
YS = np.linspace(-0.5, 1.0, 16)
X, Y = np.meshgrid(XS, YS, indexing="ij")


def _frame(t, n=16):
    return np.cos(np.arctan2(Y, X) + 2 * np.pi * t / n)


def test_recorder_entities_and_frames(tmp_path):
    path = tmp_path / "r.rrd"
    rec = RerunRecorder(path, "test", coords={"x": XS, "y": YS})
    frames = [_frame(t) for t in range(16)]
    for t, s in enumerate(frames):
        rec.on_frame(0.1 * t, {"Ta": s + 1, "strain": -s, "ux": s})
    ph, amp = hilbert_phase(np.stack(frames))
    sing = find_singularities(ph, amp, coords=(XS, YS))
    rec.on_analysis("mech", 0.1 * np.arange(16), {"phase": ph, "amplitude": amp, "singularities": sing})
    rec.close(True)
    rec.close(True)  # idempotent
    info = read_rrd_summary(path)
    for ent in ("/fields/Ta", "/fields/strain", "/analysis/mech/phase", "/analysis/mech/amplitude",
                "/analysis/mech/singularities", "/analysis/mech/count"):
        assert ent in info, sorted(info)
        assert info[ent]["frames"] == list(range(16)), ent
    assert len(info["/fields/Ta"]["sim_time"]) == 16
    assert "/fields/ux" not in info  # only the default fields are shown; the record keeps the rest


def test_tracks_are_line_strips_of_each_live_tracks_path(tmp_path):
    """Two singularities on known paths, tracked: frame k of the recording holds, for every track alive
    in frame k with two points or more, its path over frames 0..k in pixels (node i at i + 0.5, rows
    from the top), and nothing for a track that has died. Track A moves along x on nodes 5..10 of XS (y = 0.2: node 7 of YS) over
    frames 0..5; track B (charge -1) sits at x = -0.8, y = -0.3 + 0.1 f from frame 2 to 3 only."""
    from emtaichi.analysis.tracks import track_points

    rows = [(f, -0.5 + 0.1 * f, 0.2, 1) for f in range(6)] + [(f, -0.8, -0.3 + 0.1 * f, -1) for f in (2, 3)]
    sing = np.array(rows, dtype=[("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i4")])
    track_of, tracks = track_points(sing, n_frames=6, max_step=0.5)
    assert tracks.size == 2
    path = tmp_path / "t.rrd"
    rec = RerunRecorder(path, "test", coords={"x": XS, "y": YS})
    rec.on_analysis("mech", 0.1 * np.arange(6), {"singularities": sing, "track_of": track_of})
    rec.close(True)
    got = _logged(path, "/analysis/mech/tracks", "LineStrips2D:strips")
    assert sorted(got) == list(range(6))
    ny = YS.size
    for k in range(6):
        want = [np.array([[5 + f + 0.5, ny - 1 - 7 + 0.5] for f in range(k + 1)])]
        if k == 3:
            want.append(np.array([[2 + 0.5, ny - 1 - (2 + f) + 0.5] for f in range(2, k + 1)]))
        want = [w for w in want if len(w) > 1]                      # one point is no path yet
        strips = sorted((np.asarray(st) for st in got[k]), key=lambda a: -a[0][0])
        assert len(strips) == len(want), k
        for a, b in zip(strips, want):
            np.testing.assert_allclose(a, b, atol=1e-5)


def test_cadence_and_streamed_analysis(tmp_path):
    path = tmp_path / "s.rrd"
    rec = RerunRecorder(path, "test", every=3, coords={"x": XS, "y": YS})
    rec.stream_analysis("mech", "strain", window=8, hop=4)
    for t in range(20):
        rec.on_frame(float(t), {"strain": _frame(t, 8)})
        if t == 7:   # the first window [0, 8) is complete: its central frames are already logged
            assert rec.analysis_frames_logged["mech"] == 6
    rec.close(True)
    info = read_rrd_summary(path)
    assert info["/fields/strain"]["frames"] == list(range(0, 20, 3))
    assert info["/analysis/mech/phase"]["frames"] == list(range(20))
    assert info["/analysis/mech/singularities"]["frames"] == list(range(20))


@dataclass(frozen=True)
class _P(Config):
    frames: int = param(6, "frames", ge=1)
    fail_at: int = param(-1, "raise at this frame (-1: never)", ge=-1)
    term_at: int = param(-1, "send a signal to self at this frame (-1: never)", ge=-1)
    sig: str = param("TERM", "signal to send", choices=("TERM", "INT"))


def _run(ctx):
    import os
    import signal
    p = ctx.params
    ctx.record.set_grid(x=XS, y=YS, units="1")
    ctx.record.add_field("strain", (XS.size, YS.size), units="1", description="test")
    for f in range(p.frames):
        if f == p.fail_at:
            raise RuntimeError("boom")
        if f == p.term_at:
            os.kill(os.getpid(), getattr(signal, "SIG" + p.sig))
        ctx.frame(0.01 * f, strain=_frame(f))


SCENE = Scene("rr_test", _P, _run, doc="rerun test scene")


def test_runner_writes_rrd_on_success_and_on_exception(tmp_path):
    res = SCENE.execute(out_dir=tmp_path)
    assert read_rrd_summary(res.rrd)["/fields/strain"]["frames"] == list(range(6))
    with pytest.raises(RuntimeError):
        SCENE.execute(out_dir=tmp_path / "b", overrides={"fail_at": "3"})
    assert read_rrd_summary(tmp_path / "b" / "rr_test.rrd")["/fields/strain"]["frames"] == [0, 1, 2]
    SCENE.execute(out_dir=tmp_path / "c", rerun=False)
    assert not (tmp_path / "c" / "rr_test.rrd").exists()


@pytest.mark.parametrize("sig,code", [("TERM", 143), ("INT", 130)])
def test_signal_closes_the_recording(tmp_path, sig, code):
    script = tmp_path / "rr_term.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        sys.path.insert(0, {str(__import__('pathlib').Path(__file__).parent)!r})
        from test_rerun import SCENE
        SCENE.main(["--out", {str(tmp_path / 'd')!r}, "--set", "term_at=4", "--set", "sig={sig}"])
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == code, proc.stderr
    assert read_rrd_summary(tmp_path / "d" / "rr_test.rrd")["/fields/strain"]["frames"] == [0, 1, 2, 3]


def test_streamed_analysis_of_a_3d_field(tmp_path):
    # a straight scroll wave in a [x, y, z] field: each window's singularities are logged (top layer)
    zs = np.linspace(0, 1, 4)
    rec = RerunRecorder(tmp_path / "v.rrd", "test", coords={"x": XS, "y": YS, "z": zs})
    rec.stream_analysis("mech", "E_f", window=8)
    for t in range(16):
        rec.on_frame(float(t), {"E_f": np.repeat(_frame(t, 8)[..., None], zs.size, axis=2)})
    rec.close(True)
    info = read_rrd_summary(tmp_path / "v.rrd")
    assert info["/fields/E_f"]["frames"] == list(range(16))
    assert info["/analysis/mech/singularities"]["frames"] == list(range(16))
    assert rec.analysis_frames_logged["mech"] == 16


def _logged(path, entity, component) -> dict:
    """``{frame: value}`` of one component of one entity in a recording, read with rerun's reader."""
    from rerun.chunk import RrdReader

    out = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if str(chunk.entity_path) == entity:
            rb = chunk.to_record_batch()
            for fr, v in zip(rb.column("frame").to_pylist(), rb.column(component).to_pylist()):
                out[int(fr)] = v
    return out


def test_filament_tracks_are_3d_line_strips_of_each_tracks_centroid(tmp_path):
    """Two straight filaments drifting in x, their ids swapped every other frame, followed as two
    tracks (track_filaments): frame k of the recording holds, per track, the path of its centroid over
    frames 0..k (in mm), which is the known drift."""
    from emtaichi.analysis.tracks import track_filaments

    dt = [("frame", "i4"), ("filament", "i4"), ("point", "i4"), ("x", "f8"), ("y", "f8"), ("z", "f8"),
          ("closed", "?")]
    rows = []
    start = ((2e-3, 2e-4), (8e-3, -1e-4))                  # x (m) and its drift per frame
    for f in range(6):
        for k, (x, vx) in enumerate(start):
            for p, z in enumerate(np.linspace(0, 3e-3, 5)):
                rows.append((f, k if f % 2 else 1 - k, p, x + vx * f, 5e-3, z, False))
    table = np.array(rows, dtype=dt)
    track_of, tracks = track_filaments(table, max_step=1e-3)
    col = np.array([track_of[(int(f), int(k))] for f, k in zip(table["frame"], table["filament"])])
    assert tracks.size == 2
    path = tmp_path / "f.rrd"
    rec = RerunRecorder(path, "test", coords={"x": XS, "y": YS})
    rec.on_analysis("elec", 0.1 * np.arange(6), {"filaments": table, "filament_track_of": col, "first_frame": 0})
    rec.close(True)
    got = {fr: [np.asarray(st) for st in v]
           for fr, v in _logged(path, "/filaments/elec_tracks", "LineStrips3D:strips").items()}
    assert sorted(got) == list(range(6)) and got[0] == []     # one point is no path yet
    last = sorted(got[5], key=lambda s: s[0][0])
    for s, (x, vx) in zip(last, start):
        want = np.stack([x + vx * np.arange(6), np.full(6, 5e-3), np.full(6, 1.5e-3)], -1) * 1e3
        np.testing.assert_allclose(s, want, rtol=1e-6, atol=1e-9)


def test_singularities_of_another_grid_are_placed_by_its_coords(tmp_path):
    """A surface of the mechanics lattice (coarser than the record's grid): its singularities and
    tracks are placed in pixels of their own grid (``coords``), the pixel centre at a node."""
    xm, ym = np.linspace(-1, 1, 11), np.linspace(-0.5, 1.0, 6)
    sing = np.array([(0, 0.2, 0.1, 1), (1, 0.3, 0.1, 1)],
                    dtype=[("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i4")])
    path = tmp_path / "c.rrd"
    rec = RerunRecorder(path, "test", coords={"x": XS, "y": YS})
    rec.on_analysis("mech_top", np.array([0.0, 0.1]), {"phase": np.zeros((2, 11, 6)), "singularities": sing,
                                                        "track_of": np.array([0, 0]), "coords": (xm, ym),
                                                        "first_frame": 0})
    rec.close(True)
    pos = {fr: np.asarray(v) for fr, v in _logged(path, "/analysis/mech_top/singularities",
                                                   "Points2D:positions").items()}
    # x = 0.2 is node 6 of xm (spacing 0.2), y = 0.1 node 2 of ym (0.3): row from the top, 5 - 2
    np.testing.assert_allclose(pos[0], [[6 + 0.5, 5 - 2 + 0.5]], atol=1e-6)
    np.testing.assert_allclose(pos[1], [[6.5 + 0.5, 5 - 2 + 0.5]], atol=1e-6)
