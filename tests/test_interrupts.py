"""Work a user does not lose and interrupts that answer (issue 31, items 8, 10, 11): a tiny resumable scene
(numpy only, no Taichi: each run takes well under a second) stopped by a signal its own step sends, so
every assertion is about an event (the step the run stops before), never a clock."""

import json
import os
import signal
from dataclasses import dataclass

import h5py
import numpy as np
import pytest

from emtaichi.core.config import Config, param
from emtaichi.run.checkpoint import CHECKPOINT_SUFFIX, resumable
from emtaichi.run.driver import Driver
from emtaichi.run.scene import Scene


@dataclass(frozen=True)
class Params(Config):
    steps: int = param(200, "time steps", ge=1)
    signal_at: int = param(-1, "the step during which the run sends itself SIGINT (-1: never)", ge=-1)
    signal_in: str = param("step", "where the signal comes: step (a kernel launch), event (a long start, "
                           "like the mechanics'), analysis (after the loop)",
                           choices=("step", "event", "analysis"))


class _State:
    """The scene's state: a counter, and the steps taken (what a stop must not run past)."""

    def __init__(self):
        self.x = np.zeros(4)
        self.taken = []

    def state_dict(self):
        return {"x": self.x.copy()}

    def load_state_dict(self, d):
        self.x = np.asarray(d["x"]).copy()


def _send(p, where, k):
    if p.signal_at == k and p.signal_in == where:
        os.kill(os.getpid(), signal.SIGINT)


@resumable
def _run(ctx):
    p = ctx.params
    st = _State()
    ctx.record.set_grid(x=np.arange(4.0), units="m")
    ctx.record.add_field("x", (4,), units="1", description="a counter")

    def step():
        st.taken.append(drv.step_count)
        _send(p, "step", drv.step_count)
        st.x += 1.0

    drv = Driver(step, 1e-3, p.steps * 1e-3)
    drv.every_steps(10, lambda t, s: ctx.frame(t, x=st.x))

    def start(t, s):   # a long phase inside one step's start, as the mechanics start is
        for k in range(1000):
            _send(p, "event", s if k == 0 else -2)
            ctx.poll_stop()
    drv.at(0.05, start, name="start")
    with ctx.checkpoints(drv, parts={"st": st}, buffers={"taken": st.taken}):
        drv.run(stop=ctx.raise_if_stopped)
    ctx.summary["steps_taken"] = len(st.taken)
    for k in range(50):   # the analysis: many short pieces of work
        _send(p, "analysis", k)
        ctx.summary.setdefault("analysed", []).append(k)
        ctx.poll_stop()


SCENE = Scene("tick", Params, _run, quick={"steps": 100}, doc="interrupt test scene")


def _frames(out):
    h5 = next(p for p in (out / "tick.h5", out / ".tick.partial" / "tick.h5") if p.is_file())
    with h5py.File(h5) as f:
        return f["fields/x"].shape[0], bool(f.attrs["complete"])


def _stopped(tmp_path, capsys, **sets):
    out = tmp_path / "o"
    argv = ["--out", str(out), "--no-rerun"] + [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    assert SCENE.main(argv, exit=False) == 130
    return out, capsys.readouterr().err


def test_sigint_during_a_step_stops_before_the_next(tmp_path, capsys):
    """SIGINT during step 37 (the driver's steps launch kernels): step 37 ends, its checkpoint is written
    and the run stops before step 38; the record holds frames up to step 30."""
    out, err = _stopped(tmp_path, capsys, signal_at=37)
    ck = json.loads(str(np.load(out / f"tick{CHECKPOINT_SUFFIX}")["__meta__"][()]))
    assert ck["step"] == 38 and _frames(out) == (3, False)
    assert "checkpoint at t = 0.038 s continues it with --resume" in err


def test_sigint_during_a_long_start_stops_inside_it(tmp_path, capsys, caplog):
    """SIGINT while a phase inside one step runs (the mechanics start's solve, say): the run stops at the
    phase's next poll, not at the end of the step after it; it says at once that it is stopping and
    which checkpoint is kept; none was written yet here, and it says so (it said "step None")."""
    import logging

    with caplog.at_level(logging.INFO, logger="emtaichi"):
        out, err = _stopped(tmp_path, capsys, signal_at=50, signal_in="event")
    text = caplog.text
    assert "step None" not in text and "no checkpoint was written yet" in text
    assert "stopping" in text.lower()
    assert not (out / f"tick{CHECKPOINT_SUFFIX}").exists() and _frames(out) == (5, False)


def test_sigint_in_the_analysis_stops_before_its_next_piece(tmp_path, capsys):
    """SIGINT during the analysis' piece 7: it stops there, before piece 8 (piece 7 does not finish); the
    record is kept incomplete and the checkpoint written at the end of the time loop continues it."""
    out, err = _stopped(tmp_path, capsys, signal_at=7, signal_in="analysis")
    s = json.loads((out / "tick.json").read_text())
    assert s["analysed"] == list(range(7)) and not s["complete"]
    assert "continues it with --resume" in err


def test_a_second_sigint_stops_at_once(tmp_path, capsys):
    """While a stop waits for the end of a step, a second SIGINT stops the run at once (no checkpoint of
    that step; the one before is kept)."""

    @resumable
    def run(ctx):
        st = _State()
        ctx.record.set_grid(x=np.arange(4.0), units="m")
        ctx.record.add_field("x", (4,), units="1", description="a counter")

        def step():
            st.taken.append(drv.step_count)
            if drv.step_count == 20:
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
                st.after = True          # not reached: the second signal raised at once
            st.x += 1.0

        drv = Driver(step, 1e-3, 0.1)
        drv.every_steps(10, lambda t, s: ctx.frame(t, x=st.x))
        with ctx.checkpoints(drv, parts={"st": st}):
            drv.run(stop=ctx.raise_if_stopped)
        ctx.summary["taken"] = len(st.taken)

    scene = Scene("tick", Params, run)
    out = tmp_path / "o"
    assert scene.main(["--out", str(out), "--no-rerun"], exit=False) == 130
    assert not (out / f"tick{CHECKPOINT_SUFFIX}").exists() and _frames(out) == (2, False)


# -- item 8: no work lost to a rerun ---------------------------------------------------------------------------

def test_a_rerun_without_resume_does_not_discard_a_checkpoint(tmp_path, capsys):
    """The finding: a rerun without --resume discarded the stopped run's checkpoint with one INFO line.
    Now: exit 2, one line naming the checkpoint (its time and step) and the two choices, nothing touched;
    --restart starts over; --resume continues."""
    out, _ = _stopped(tmp_path, capsys, signal_at=37)
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    argv = ["--out", str(out), "--no-rerun", "--set", "signal_at=37"]
    assert SCENE.main(argv, exit=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at t = 0.038 s (step 38)" in err[0] and "--resume" in err[0] and "--restart" in err[0]
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before
    assert SCENE.main(["--out", str(out), "--no-rerun", "--set", "signal_at=37", "--resume"], exit=False) == 0
    s = json.loads((out / "tick.json").read_text())
    assert s["complete"] and s["steps_taken"] == 200 and _frames(out) == (20, True)   # 38 restored, 162 run
    out2, _ = _stopped(tmp_path / "b", capsys, signal_at=37)
    assert SCENE.main(["--out", str(out2), "--no-rerun", "--restart"], exit=False) == 0
    assert json.loads((out2 / "tick.json").read_text())["steps_taken"] == 200


def test_a_quick_run_never_replaces_a_full_runs_set(tmp_path, capsys):
    """The finding: the README's --quick example replaced a full default run's set in fields/. Now a
    --quick run into a folder holding a complete full run's set is refused in one line that names another
    --out, and the set is untouched; a full run still replaces a quick one, a quick one a quick one."""
    out = tmp_path / "fields"
    assert SCENE.main(["--out", str(out), "--no-rerun", "--quick"], exit=False) == 0
    assert SCENE.main(["--out", str(out), "--no-rerun", "--quick"], exit=False) == 0
    assert SCENE.main(["--out", str(out), "--no-rerun"], exit=False) == 0
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    capsys.readouterr()
    assert SCENE.main(["--out", str(out), "--no-rerun", "--quick"], exit=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--quick would replace the full run's set" in err[0] and str(out / "quick") in err[0]
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before
    assert SCENE.main(["--out", str(out / "quick"), "--no-rerun", "--quick"], exit=False) == 0


def test_a_sweep_point_stopped_earlier_continues_from_its_checkpoint(tmp_path, capsys, monkeypatch):
    """A sweep point stopped by a cancelled sweep left its checkpoint: the next sweep (--resume) continues
    it rather than being refused or starting over; --fresh (restart) starts it over."""
    import emtaichi.apps.registry as registry
    from emtaichi.apps.sweep_point import run_point

    monkeypatch.setattr(registry, "find_scene", lambda name: SCENE)
    for restart in (False, True):
        out, _ = _stopped(tmp_path / str(restart), capsys, signal_at=37)
        values = {} if restart else {"signal_at": "37"}   # a resume takes the stopped run's parameters
        row = run_point("tick", values, False, str(out), restart=restart)
        assert row["status"] == "ok", row["error"]
        s = json.loads((out / "tick.json").read_text())
        assert s["complete"] and ("resumed_from" in s) is not restart and s["steps_taken"] == 200
