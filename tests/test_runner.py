"""The scene runner: options, validation before writing, records kept on failure and on signals."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from emtaichi.core.config import Config, ConfigError, dataclass, param
from emtaichi.run.scene import Scene

SCENE_SOURCE = textwrap.dedent('''
    """A tiny scene for the runner tests: a decaying exponential sampled on a cadence."""
    from __future__ import annotations  # string annotations: the loader must register the module
    import time
    from dataclasses import dataclass
    import numpy as np
    from emtaichi.core.config import Config, param
    from emtaichi.run.scene import Scene

    @dataclass(frozen=True)
    class Params(Config):
        cells: int = param(16, "cells per side", ge=8)
        rate: float = param(2.0, "decay rate", unit="1/s", gt=0.0)
        frames: int = param(5, "frames", ge=1)
        sleep: float = param(0.0, "wall seconds per frame", unit="s", ge=0.0)
        fail_at: int = param(-1, "raise at this frame (-1: never)", ge=-1)

    def run(ctx):
        p = ctx.params
        x = np.linspace(0, 1, p.cells)
        ctx.record.set_grid(x=x, y=x, units="m")
        ctx.record.add_field("U", (p.cells, p.cells), units="1", description="exp(-rate t)")
        prog = ctx.progress(total=p.frames - 1, unit="frames")
        for i in range(p.frames):
            if i == p.fail_at:
                raise RuntimeError("planned failure")
            t = 0.1 * i
            ctx.frame(t, U=np.full((p.cells, p.cells), np.exp(-p.rate * t)))
            prog.update(i)
            time.sleep(p.sleep)
        prog.close()
        ctx.summary["final"] = float(np.exp(-p.rate * 0.1 * (p.frames - 1)))
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots()
        ax.plot(x, x)
        ctx.save_figure(fig)

    scene = Scene("tiny", Params, run, quick={"cells": 8, "frames": 3}, doc="runner test scene")

    if __name__ == "__main__":
        scene.main()
''')


@pytest.fixture
def scene_file(tmp_path):
    d = tmp_path / "scenes"
    d.mkdir()
    path = d / "tiny.py"
    path.write_text(SCENE_SOURCE)
    return path


def _run(args, cwd, **kw):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=120, **kw)


def test_script_writes_record_summary_and_figure(scene_file, tmp_path):
    out = tmp_path / "out"
    r = _run([str(scene_file), "--quick", "--out", str(out), "--set", "rate=1", "--no-rerun"], tmp_path)
    assert r.returncode == 0, r.stderr
    with h5py.File(out / "tiny.h5") as f:
        assert f.attrs["complete"] and f.attrs["scene"] == "tiny"
        cfg = json.loads(f.attrs["config"])
        assert cfg["cells"] == 8 and cfg["rate"] == 1.0 and cfg["quick"] is True
        assert f["fields/U"].shape == (3, 8, 8)
        np.testing.assert_allclose(f["fields/U"][2, 0, 0], np.exp(-0.2), rtol=1e-6)
    summary = json.loads((out / "tiny.json").read_text())
    assert summary["complete"] is True and summary["final"] == pytest.approx(np.exp(-0.2))
    assert (out / "tiny.png").stat().st_size > 0


def test_help_lists_every_parameter_with_default_and_unit(scene_file, tmp_path):
    r = _run([str(scene_file), "--help"], tmp_path)
    assert r.returncode == 0
    for name in ("cells", "rate", "frames", "sleep", "fail_at"):
        assert name in r.stdout
    assert "1/s" in r.stdout and "--quick" in r.stdout


@pytest.mark.parametrize("setting,message", [
    ("cells=3", "tiny: cells must be an integer >= 8, got 3"),
    ("rate=nan", "tiny: rate must be a number > 0 (finite), got nan"),
    ("speed=2", "tiny: unknown parameter 'speed'"),
])
def test_bad_input_exits_nonzero_and_writes_nothing(scene_file, tmp_path, setting, message):
    out = tmp_path / "out"
    r = _run([str(scene_file), "--out", str(out), "--set", setting], tmp_path)
    assert r.returncode == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_failure_keeps_readable_incomplete_record(scene_file, tmp_path):
    out = tmp_path / "out"
    r = _run([str(scene_file), "--out", str(out), "--set", "fail_at=3", "--set", "frames=6"], tmp_path)
    assert r.returncode != 0 and "planned failure" in r.stderr
    with h5py.File(out / "tiny.h5") as f:
        assert not f.attrs["complete"]
        assert f["fields/U"].shape[0] == 3
    summary = json.loads((out / "tiny.json").read_text())
    assert summary["complete"] is False and "planned failure" in summary["error"]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_closes_record_cleanly(scene_file, tmp_path, sig, code):
    out = tmp_path / "out"
    proc = _start_slow(scene_file, out, tmp_path, settle=1.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    with h5py.File(out / "tiny.h5") as f:
        assert not f.attrs["complete"]
        n = f["fields/U"].shape[0]
        assert 1 <= n < 1000 and f["time"].shape[0] == n
    assert json.loads((out / "tiny.json").read_text())["complete"] is False


def test_cli_run_list_info(scene_file, tmp_path):
    env = dict(os.environ, EMTAICHI_SCENES=str(scene_file.parent))
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "emtaichi", "run", "tiny", "--quick", "--out", str(out)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "emtaichi", "list"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "tiny" in r.stdout and "runner test scene" in r.stdout
    r = subprocess.run([sys.executable, "-m", "emtaichi", "info", str(out / "tiny.h5")], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "fields/U: shape (3, 8, 8)" in r.stdout and "complete=True" in r.stdout
    r = subprocess.run([sys.executable, "-m", "emtaichi", "run", "nosuch"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "scene must be one of" in r.stderr and "tiny" in r.stderr
    from emtaichi.apps.cli import main as cli_main

    assert cli_main(["run", "--help"]) == 0 and cli_main(["run"]) == 2   # help is not an error


def test_execute_in_process(tmp_path):
    @dataclass(frozen=True)
    class Q(Config):
        n: int = param(4, "n", ge=1)

    seen = []

    def run(ctx):
        seen.append(ctx.params.n)
        ctx.summary["n2"] = ctx.params.n ** 2

    s = Scene("inproc", Q, run, quick={"n": 2})
    res = s.execute(tmp_path, quick=True, overrides={"n": "3"}, rerun=False)
    assert seen == [3] and res.summary == {"n2": 9}
    assert json.loads(res.json.read_text())["n2"] == 9
    assert not res.h5.exists()  # the scene never touched the record, so none was written
    with pytest.raises(ConfigError):
        s.execute(tmp_path, overrides={"n": "0"})


def test_a_3d_run_publishes_its_paraview_sidecars_and_survives_failing_to(tmp_path, monkeypatch, caplog):
    """A 3D record's run publishes NAME.xdmf and NAME.xdmf.h5 with its set; when they cannot be written
    the run still completes with its record, and says so in one warning line (no traceback)."""
    import logging

    import numpy as np

    @dataclass(frozen=True)
    class Q(Config):
        n: int = param(4, "n", ge=1)

    def run(ctx):
        x = np.arange(4) * 1e-3
        ctx.record.set_grid(x=x, y=x, z=x[:3], units="m")
        ctx.record.add_field("U", (4, 4, 3), units="1", description="a test field")
        for t in range(3):
            ctx.frame(0.01 * t, U=np.full((4, 4, 3), float(t)))

    s = Scene("box3d", Q, run)
    res = s.execute(tmp_path / "a", rerun=False)
    assert {p.name for p in (tmp_path / "a").iterdir()} >= {"box3d.h5", "box3d.xdmf", "box3d.xdmf.h5"}
    import emtaichi.record.xdmf as xdmf

    def broken(path, out=None):
        raise OSError("disk full")

    monkeypatch.setattr(xdmf, "write_xdmf", broken)
    with caplog.at_level(logging.WARNING, logger="emtaichi"):
        res = s.execute(tmp_path / "b", rerun=False)
    assert json.loads(res.json.read_text())["complete"] and res.h5.exists()
    assert not (tmp_path / "b" / "box3d.xdmf").exists()
    warned = [r for r in caplog.records if "sidecars" in r.getMessage()]
    assert len(warned) == 1 and warned[0].exc_info is None and "OSError: disk full" in warned[0].getMessage()


def _files(out, name="tiny"):
    return {p.name: p.read_bytes() for p in sorted(Path(out).glob(f"{name}.*")) if p.is_file()}


def _start_slow(scene_file, out, cwd, settle=0.5, preexec_fn=None):
    """The tiny scene on 1000 slow frames in a subprocess, returned once it writes its record (and
    ``settle`` seconds more)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, str(scene_file), "--out", str(out), "--set", "frames=1000",
                             "--set", "sleep=0.05"], cwd=cwd, env=env, preexec_fn=preexec_fn,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / ".tiny.partial" / "tiny.h5").exists():
        time.sleep(0.1)
    time.sleep(settle)
    return proc


def test_interrupted_or_failed_run_leaves_the_previous_complete_set(scene_file, tmp_path):
    """A complete run, then a run of the same scene into the same folder stopped by Ctrl-C, then one that
    fails: the complete set stays byte for byte, each incomplete run's record and summary are in the
    staging folder (complete=false) and the message says where; the next complete run replaces both."""
    out = tmp_path / "out"
    assert _run([str(scene_file), "--out", str(out), "--set", "frames=3"], tmp_path).returncode == 0
    before = _files(out)
    assert set(before) >= {"tiny.h5", "tiny.json", "tiny.png"}
    proc = _start_slow(scene_file, out, tmp_path)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    line = err.strip().splitlines()[-1]
    assert ".tiny.partial" in line and "untouched" in line
    assert _files(out) == before
    stage = out / ".tiny.partial"
    with h5py.File(stage / "tiny.h5") as f:
        assert not f.attrs["complete"] and f["fields/U"].shape[0] >= 1
    assert json.loads((stage / "tiny.json").read_text())["complete"] is False
    r = _run([str(scene_file), "--out", str(out), "--set", "fail_at=2", "--set", "frames=6"], tmp_path)
    assert r.returncode == 1 and "untouched" in r.stderr
    assert _files(out) == before
    assert "planned failure" in json.loads((stage / "tiny.json").read_text())["error"]
    assert _run([str(scene_file), "--out", str(out), "--set", "frames=4"], tmp_path).returncode == 0
    assert not stage.exists()
    with h5py.File(out / "tiny.h5") as f:
        assert f.attrs["complete"] and f["fields/U"].shape[0] == 4


def test_second_run_into_the_same_folder_is_refused_and_a_killed_one_blocks_nothing(scene_file, tmp_path):
    """While a run writes, a second run of the scene into the same folder is refused in one line naming
    the first's process id and touches nothing (the first's staging folder keeps growing); once the first
    is killed outright (SIGKILL: no handler runs), the kernel has released its lock and the next run
    goes ahead, removing the stale staging folder."""
    out = tmp_path / "out"
    proc = _start_slow(scene_file, out, tmp_path)
    try:
        stage = out / ".tiny.partial"
        r = _run([str(scene_file), "--out", str(out), "--set", "frames=3"], tmp_path)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and f"process {proc.pid}" in lines[0] and "in use" in lines[0]
        assert stage.is_dir() and not (out / "tiny.json").exists()
        t0 = (stage / "tiny.h5").stat().st_mtime_ns  # the first run goes on writing (a flush per frame;
        time.sleep(1.5)                              # opening the file mid-write is not safe)
        assert (stage / "tiny.h5").stat().st_mtime_ns > t0
    finally:
        proc.kill()
        proc.communicate(timeout=60)
    r = _run([str(scene_file), "--out", str(out), "--set", "frames=3"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "left by an earlier run" in r.stderr and not (out / ".tiny.partial").exists()
    assert json.loads((out / "tiny.json").read_text())["complete"] is True


def test_info_warns_when_the_summary_beside_a_record_is_another_runs(scene_file, tmp_path):
    """emtaichi info: no warning for a run's own pair; a NAME.json of another run (other parameters, or
    an incomplete one) beside the record is named as not describing it."""
    from emtaichi.record.hdf5 import summarize

    a, b = tmp_path / "a", tmp_path / "b"
    assert _run([str(scene_file), "--out", str(a), "--set", "frames=3"], tmp_path).returncode == 0
    assert _run([str(scene_file), "--out", str(b), "--set", "frames=4"], tmp_path).returncode == 0
    assert "WARNING" not in summarize(a / "tiny.h5")
    (a / "tiny.json").write_bytes((b / "tiny.json").read_bytes())
    text = summarize(a / "tiny.h5")
    warn = [ln for ln in text.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and "config" in warn[0] and "complete" not in warn[0]
    s = json.loads((b / "tiny.json").read_text())
    s["complete"] = False
    (a / "tiny.json").write_text(json.dumps(s))
    assert "complete" in [ln for ln in summarize(a / "tiny.h5").splitlines() if "WARNING" in ln][0]


def test_a_value_refused_inside_the_run_leaves_no_folder_and_no_lock(tmp_path):
    """A time step the stability bound refuses inside run() (after the runner took its lock) into a new
    --out: exit 2, one line, and neither the folder nor a lock file is left."""
    from emtaichi.apps.registry import find_scene

    out = tmp_path / "new"
    code = find_scene("pulse_1d").main(["--quick", "--out", str(out), "--set", "dt=0.01"], exit=False)
    assert code == 2 and not out.exists()


def test_a_scene_started_with_sigint_ignored_still_stops_on_it(scene_file, tmp_path):
    """Started from a script that ignores SIGINT (the disposition a child inherits, e.g. from a shell's
    background job): the runner installs its own handler, so SIGINT still stops the run cleanly (exit
    130, record kept with complete=false) instead of being ignored."""
    out = tmp_path / "out"
    proc = _start_slow(scene_file, out, tmp_path,
                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    with h5py.File(out / "tiny.h5") as f:
        assert not f.attrs["complete"] and 1 <= f["fields/U"].shape[0] < 1000
