"""Checkpoints and ``--resume``: a small coupled box (scroll_cube, mechanics on, f64 on the CPU) stopped
twice, by SIGTERM and by SIGKILL, continues to exactly the record an uninterrupted run writes: every
dataset equal bit for bit, the analysis tables included; so does the excitation-only scroll_3d_ep
stopped twice by SIGINT. Refusals are one line and touch nothing.

The cost of these tests is Taichi's kernel loading, paid again by every segment (each run initialises
Taichi afresh), not the 500 steps of the box.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from emtaichi.run.checkpoint import CHECKPOINT_SUFFIX, Checkpointer, read_checkpoint, write_checkpoint
from emtaichi.core.config import ConfigError
from emtaichi.record.hdf5 import RecordWriter
from emtaichi.run.context import Terminated
from emtaichi.apps.registry import find_scene

# 12 x 12 x 4 nodes, mechanics on a 7 x 7 x 3 lattice from step 100 (t_mech = 10 ms; the first of its two
# start equilibria at step 80), 500 steps, a frame every 10 steps from step 100.
# Dynamic mechanics named: at this size the balanced preset's modal check would pick quasi-static, which
# resumes to within its tolerance, not bit for bit.
BOX = {"nx": 12, "ny": 12, "nz": 4, "t_s2": 0.01, "t_mech": 0.01, "t_analysis": 0.015, "t_end": 0.05,
       "output_dt": 0.001, "precision": "f64", "mechanics_mode": "dynamic"}
MECH_STEP = 100


@pytest.fixture(autouse=True)
def _reset_taichi():
    yield
    import taichi as ti

    ti.reset()


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        complete = bool(f.attrs["complete"])
    return out, complete


def _assert_same_record(got_path, ref):
    got, complete = _datasets(got_path)
    assert complete
    assert sorted(got) == sorted(ref)
    # NaN where a map has no value (no activation, no fit) equals NaN at the same place
    differ = [k for k in ref if got[k].dtype != ref[k].dtype
              or not np.array_equal(got[k], ref[k], equal_nan=got[k].dtype.kind == "f")]
    assert not differ, f"datasets that differ from the uninterrupted run: {differ}"
    assert "analysis/mech/filaments" in ref and "fields/E_f" in ref and ref["time"].size == 40


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run's datasets."""
    out = tmp_path_factory.mktemp("ref")
    res = find_scene("scroll_cube").execute(out, quick=True, rerun=False, overrides=BOX)
    import taichi as ti

    ti.reset()
    ref, complete = _datasets(res.h5)
    assert complete
    return ref


def _stop_with_signals(monkeypatch, plan):
    """Send ``plan[step]`` (a signal) to this process at the end of that step of the time loop: the
    runner's handler takes it as from outside (the step is done; the checkpointer writes, then stops)."""
    orig = Checkpointer.poll

    def poll(self, t, step):
        if step in plan:
            os.kill(os.getpid(), plan.pop(step))
        return orig(self, t, step)

    monkeypatch.setattr(Checkpointer, "poll", poll)


def test_stopped_by_sigterm_then_killed_resumes_bit_for_bit(tmp_path, monkeypatch, capsys, reference):
    """Stopped twice. SIGTERM in the excitation-only stretch (step 50): a checkpoint at that step,
    published with the stopped run's set. ``emtaichi run --resume`` in a subprocess, a checkpoint every
    0.1 s of wall time, killed by SIGKILL as soon as its first such checkpoint with the lattice on is
    written (the subprocess sends it itself: no timing to race): the staged
    record and that checkpoint survive. A resume with another parameter is refused in one line, touching
    nothing; ``--resume`` then continues from the last checkpoint (the frames the killed run wrote after
    it are cut and written again) to the uninterrupted run's record, and the checkpoint is gone."""
    scene = find_scene("scroll_cube")
    out = tmp_path / "out"
    _stop_with_signals(monkeypatch, {50: signal.SIGTERM})
    with pytest.raises(Terminated):
        scene.execute(out, quick=True, rerun=False, overrides=BOX)
    ck = read_checkpoint(out / f"scroll_cube{CHECKPOINT_SUFFIX}")
    assert (ck.step, ck.meta["frames"], ck.meta["why"]) == (50, 0, "signal")
    assert ck.t == pytest.approx(50 * 1e-4) and not ck.state["parts"]["em"]["mech_on"]
    assert not json.loads((out / "scroll_cube.json").read_text())["complete"]

    stage = out / ".scroll_cube.partial"
    ck_path = stage / f"scroll_cube{CHECKPOINT_SUFFIX}"
    sets = [a for k, v in BOX.items() for a in ("--set", f"{k}={v}")]
    # event-driven, not timed: the run kills itself (SIGKILL: no handler, no cleanup) right after it
    # has written its first interval checkpoint with the lattice on
    killer = textwrap.dedent(f"""
        import os, signal, sys
        from emtaichi.run.checkpoint import Checkpointer
        save = Checkpointer.save
        def save_then_die(self, t, step, why="interval"):
            save(self, t, step, why)
            if why == "interval" and step > {MECH_STEP}:
                os.kill(os.getpid(), signal.SIGKILL)
        Checkpointer.save = save_then_die
        from emtaichi.apps.cli import main
        sys.exit(main(sys.argv[1:]))
    """)
    cmd = [sys.executable, "-c", killer, "run", "scroll_cube", "--quick", "--out", str(out), "--no-rerun",
           "--resume", "--checkpoint-every", "0.1", *sets]
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=600,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    ck = read_checkpoint(ck_path)
    assert ck.step > MECH_STEP and ck.meta["why"] == "interval" and ck.state["parts"]["em"]["mech_on"]
    before = {p.name: p.stat().st_mtime_ns for p in stage.iterdir()}

    argv = ["--quick", "--out", str(out), "--no-rerun", "--resume", *sets]
    capsys.readouterr()
    assert scene.main(argv + ["--set", "nx=14"], exit=False) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "parameter nx must equal the stopped run's 12" in err, err
    assert {p.name: p.stat().st_mtime_ns for p in stage.iterdir()} == before

    assert scene.main(argv, exit=False) == 0
    _assert_same_record(out / "scroll_cube.h5", reference)
    assert not stage.exists() and not (out / f"scroll_cube{CHECKPOINT_SUFFIX}").exists()
    summary = json.loads((out / "scroll_cube.json").read_text())
    assert summary["complete"] and [r["step"] for r in summary["resumed_from"]] == [50, ck.step]


def test_scroll_3d_ep_stopped_twice_resumes_bit_for_bit(tmp_path, monkeypatch):
    """The excitation-only slab (on the Driver, with the excitation's own clock), with the rerun
    recording: SIGINT at step 300 (before the first recorded frame) and at step 800 (frames recorded);
    two resumes end with the uninterrupted run's record, the tip counts and sample times included, and
    the stopped segment's recording kept as NAME.seg1.rrd."""
    small = {"nx": 16, "ny": 16, "nz": 3, "t_s2": 0.05, "t_end": 0.12, "t_record": 0.05, "output_dt": 0.005,
             "precision": "f64"}
    scene = find_scene("scroll_3d_ep")
    ref = scene.execute(tmp_path / "ref", quick=True, rerun=False, overrides=small)
    reference, _ = _datasets(ref.h5)
    import taichi as ti

    ti.reset()
    out = tmp_path / "out"
    _stop_with_signals(monkeypatch, {300: signal.SIGINT, 800: signal.SIGINT})
    for k in range(2):
        with pytest.raises(KeyboardInterrupt):
            scene.execute(out, quick=True, overrides=small, resume=k > 0)
        assert read_checkpoint(out / f"scroll_3d_ep{CHECKPOINT_SUFFIX}").step == (300, 800)[k]
        ti.reset()
    res = scene.execute(out, quick=True, overrides=small, resume=True)
    got, complete = _datasets(res.h5)
    assert complete and sorted(got) == sorted(reference) and "analysis/elec/tips_top" in got
    assert [k for k in reference if not np.array_equal(got[k], reference[k])] == []
    assert (out / "scroll_3d_ep.seg1.rrd").is_file() and res.rrd.is_file()
    assert not (out / f"scroll_3d_ep{CHECKPOINT_SUFFIX}").exists()


def test_resume_refusals_are_one_line_and_touch_nothing(tmp_path, capsys):
    """No checkpoint in --out, and a scene that writes none: exit status 2, one line, no folder made."""
    out = tmp_path / "nothing"
    for name, argv, words in (
            ("scroll_cube", ["--quick", "--resume"], "no checkpoint of scroll_cube in"),
            ("scroll_3d_ep", ["--quick", "--resume"], "no checkpoint of scroll_3d_ep in"),
            ("pulse_1d", ["--quick", "--resume"], "writes no checkpoints"),
            ("pulse_1d", ["--quick", "--checkpoint-every", "10"], "writes no checkpoints"),
            ("scroll_cube", ["--quick", "--checkpoint-every", "-1"], "--checkpoint-every must be a number")):
        capsys.readouterr()
        assert find_scene(name).main(argv + ["--out", str(out)], exit=False) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
        assert not out.exists()
    assert not find_scene("pulse_1d").resumable and find_scene("scroll_slab").resumable


def test_record_reopens_as_it_was_at_the_checkpoint(tmp_path):
    """RecordWriter.reopen: time series cut back to the checkpoint's length, datasets made since
    deleted, a field declared again returns the existing one, and frames appended after it are
    written with the field's own filter (read back equal)."""
    path = tmp_path / "r.h5"
    w = RecordWriter(path, "s", {"a": 1})
    w.add_field("U", (3, 4), units="1", description="u")
    frames = [np.full((3, 4), k, np.float32) for k in range(6)]
    for k in range(3):
        w.append(0.1 * k, U=frames[k])
    layout = w.layout()
    w.append(0.3, U=frames[3])
    w.write_dataset("analysis/late", np.arange(3), units="1")
    w.close(complete=False)

    r = RecordWriter.reopen(path, layout)
    assert r.frames == 3 and r.file["fields/U"].shape == (3, 3, 4) and "analysis/late" not in r.file
    assert r.add_field("U", (3, 4), units="1", description="u").name == "/fields/U"
    with pytest.raises(ValueError, match="declared"):
        r.add_field("V", (3, 4), units="1", description="v")
    for k in range(3, 6):
        r.append(0.1 * k, U=frames[k])
    r.close(complete=True)
    with h5py.File(path, "r") as f:
        assert np.array_equal(f["fields/U"][()], np.stack(frames))
        assert np.array_equal(f["time"][()], 0.1 * np.arange(6)) and f.attrs["complete"]
        assert f["fields/U"].compression == "gzip"
    with pytest.raises(ValueError, match="no dataset"):
        RecordWriter.reopen(path, {**layout, "fields/W": [1, 2]})


def test_checkpoint_file_round_trip_and_hold(tmp_path):
    """The file keeps nested arrays (dtype and shape), scalars and None; a stop inside a held stretch
    writes no checkpoint (the previous one stays) and still stops the run."""
    state = {"em": {"U": [np.arange(6, dtype=np.float32).reshape(2, 3), np.zeros(2)], "t": 0.1 + 0.2,
                    "on": True, "qs_t": None, "n": 7}}
    path = tmp_path / "x.ckpt.npz"
    write_checkpoint(path, state, {"scene": "s", "step": 4})
    assert not (tmp_path / "x.ckpt.npz.tmp").exists()
    ck = read_checkpoint(path)
    got = ck.state["em"]
    assert got["U"][0].dtype == np.float32 and np.array_equal(got["U"][0], state["em"]["U"][0])
    assert got["t"] == 0.1 + 0.2 and got["on"] is True and got["qs_t"] is None and ck.step == 4
    (tmp_path / "bad.ckpt.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        read_checkpoint(tmp_path / "bad.ckpt.npz")

    class Ctx:
        _stop_signal = signal.SIGTERM

        def raise_if_stopped(self):
            raise Terminated("terminated by SIGTERM")

    class Scene:
        name = "s"

    ctx = Ctx()
    ctx.stage_dir, ctx.scene = tmp_path, Scene()
    ck = Checkpointer(ctx, {}, every_s=1.0)
    ck.hold("between two solves")
    with pytest.raises(Terminated):
        ck.poll(0.5, 5)
    assert ck.written == 0 and not (tmp_path / f"s{CHECKPOINT_SUFFIX}").exists()


def test_resume_with_a_record_left_unreadable_says_what_to_do(tmp_path, monkeypatch):
    """A stopped run whose record a crash left unreadable (cut to its first kilobyte): --resume is refused
    in one line that names the record and says to run again without --resume; nothing is touched."""
    scene = find_scene("scroll_cube")
    out = tmp_path / "out"
    _stop_with_signals(monkeypatch, {50: signal.SIGTERM})
    with pytest.raises(Terminated):
        scene.execute(out, quick=True, rerun=False, overrides=BOX)
    h5 = out / "scroll_cube.h5"
    h5.write_bytes(h5.read_bytes()[:1024])
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    with pytest.raises(ConfigError) as exc:
        scene.execute(out, quick=True, rerun=False, overrides=BOX, resume=True)
    msg = str(exc.value)
    assert "\n" not in msg and "scroll_cube.h5" in msg and "unreadable" in msg and "--restart" in msg
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before
    with pytest.raises(ConfigError, match=r"holds the checkpoint of a stopped run .* --restart discards it"):
        scene.execute(out, quick=True, rerun=False, overrides=BOX)     # nor is it discarded unasked
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before


# the multigrid (the cube's default solver) in the default suite; the LU, the same checkpoint logic, with -m slow
@pytest.mark.parametrize("solver,tissue", [pytest.param("lu", False, marks=pytest.mark.slow), ("mg", False),
                                           pytest.param("lu", True, marks=pytest.mark.slow)])
def test_quasistatic_mechanics_resume_bit_for_bit(tmp_path, monkeypatch, solver, tissue):
    """Quasi-static mechanics (a frame's equilibrium every 10 steps from step 100) stopped by SIGTERM at
    step 250 and resumed: the record equals the uninterrupted run's bit for bit, because the
    checkpoint carries the solver's state (the last solutions, where its operator was built, its
    rebuild counters) and the operator is rebuilt there; with the sparse LU and with the multigrid
    (its coarsest level made small enough for two levels on this lattice), and on a user's tissue (a
    step: the half x >= 6 only 2 layers thick; the masked lattice, its frozen nodes and its record's
    mask survive the stop too)."""
    from emtaichi.mechanics.quasistatic import QuasiStatic

    init = QuasiStatic.__init__

    def small_coarse(self, *a, **kw):
        kw.setdefault("mg_coarse_dofs", 60)
        init(self, *a, **kw)

    monkeypatch.setattr(QuasiStatic, "__init__", small_coarse)
    box = {**BOX, "mechanics_mode": "quasistatic", "qs_solver": solver}
    if tissue:
        mask = np.ones((BOX["nx"], BOX["ny"], BOX["nz"]), bool)
        mask[6:, :, 2:] = False
        np.save(tmp_path / "step.npy", mask)
        box["mask"] = str(tmp_path / "step.npy")
    scene = find_scene("scroll_cube")
    ref_res = scene.execute(tmp_path / "ref", quick=True, rerun=False, overrides=box)
    s = json.loads(ref_res.json.read_text())
    assert s["cost"]["quasistatic_solver"] == solver and s["cost"]["quasistatic_solves"] > 10
    import taichi as ti

    ti.reset()
    ref, _ = _datasets(ref_res.h5)
    out = tmp_path / "out"
    _stop_with_signals(monkeypatch, {250: signal.SIGTERM})
    with pytest.raises(Terminated):
        scene.execute(out, quick=True, rerun=False, overrides=box)
    ck = read_checkpoint(out / f"scroll_cube{CHECKPOINT_SUFFIX}")
    assert ck.step == 250 and "op_cost" in ck.state["parts"]["em"]["qs"]
    ti.reset()
    scene.execute(out, quick=True, rerun=False, overrides=box, resume=True)
    _assert_same_record(out / "scroll_cube.h5", ref)
