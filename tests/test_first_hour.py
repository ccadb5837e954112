"""What a new user meets in the first hour: a self-contained repository, one-line errors that destroy
nothing, scenes found by name after installation, records that say their units and grids."""

import io
import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from emtaichi.run.progress import Progress, eta_text

ROOT = Path(__file__).resolve().parents[1]

TINY = textwrap.dedent('''
    """A tiny scene for these tests: a rotating vortex sampled frame by frame."""
    from dataclasses import dataclass
    import numpy as np
    from emtaichi.core.config import Config, param
    from emtaichi.run.outputs import Needs
    from emtaichi.run.scene import Scene

    @dataclass(frozen=True)
    class Params(Config):
        cells: int = param(20, "cells per side (even: the vortex centre lies inside a plaquette)", ge=8, le=100000)
        frames: int = param(16, "frames", ge=1)
        figure: bool = param(True, "draw the figure")
        fail_at: int = param(-1, "raise at this frame (-1: never)", ge=-1)
        stream: bool = param(False, "stream the phase analysis of U")

    def run(ctx):
        p = ctx.params
        x = np.linspace(-1, 1, p.cells)
        X, Y = np.meshgrid(x, x, indexing="ij")
        ctx.record.set_grid(x=x, y=x, units="m")
        ctx.record.add_field("U", (p.cells, p.cells), units="1", description="rotating vortex")
        if p.stream:
            ctx.stream_analysis("live", "U", window=8, hop=4)
        for i in range(p.frames):
            if i == p.fail_at:
                raise RuntimeError("planned failure")
            ctx.frame(0.1 * i, U=np.cos(np.arctan2(Y, X) - 2 * np.pi * i / 8))
            ctx.result(step=i, frame_value=float(i))
        ctx.result(final=1.0)
        if p.figure:
            import matplotlib.pyplot as plt
            fig, ax = plt.subplots()
            ax.plot(x, x)
            ctx.save_figure(fig)

    def needs(p):
        return Needs(memory=8.0 * p.cells ** 2 * p.frames, disk=4.0 * p.cells ** 2 * p.frames,
                     what=f"cells={p.cells}")

    scene = Scene("tiny", Params, run, quick={"frames": 8}, doc="first-hour test scene", needs=needs)

    if __name__ == "__main__":
        scene.main()
''')


@pytest.fixture(scope="module")
def pulse_run(tmp_path_factory):
    """One finished pulse_1d --quick run (with its recording), shared by the tests that read it."""
    from emtaichi.apps.registry import find_scene

    return find_scene("pulse_1d").execute(tmp_path_factory.mktemp("pulse") / "D", quick=True)


@pytest.fixture(scope="module")
def spiral_run(tmp_path_factory):
    """One finished iso_spiral_2d --quick run, shared by the record and figure tests."""
    from emtaichi.apps.registry import find_scene

    return find_scene("iso_spiral_2d").execute(tmp_path_factory.mktemp("spiral"), quick=True, rerun=False)


@pytest.fixture
def tiny(tmp_path):
    d = tmp_path / "scenes"
    d.mkdir()
    (d / "tiny.py").write_text(TINY)
    return d / "tiny.py"


def _run(args, cwd, env=None, timeout=240):
    e = dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg", **(env or {}))
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, env=e,
                          timeout=timeout)


_LOG = re.compile(r"^\d\d:\d\d:\d\d (DEBUG|INFO) ")


def _user_lines(stderr: str) -> list[str]:
    """What stderr says to the user besides the run's INFO log records."""
    return [ln for ln in stderr.strip().splitlines() if ln.strip() and not _LOG.match(ln)]


def _snapshot(folder: Path):
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


# -- the repository stands alone ------------------------------------------------------------------------
def test_no_pointer_outside_the_repository():
    """README, docs, docstrings and --help name the paper and docs/model.md, never files a clone lacks."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if not files:
        pytest.skip("not a git checkout")
    bad = re.compile(r"\.\./shared|/work/shared|CONVENTIONS|seed/0")
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix not in (".py", ".md", ".toml", ".txt", ".cfg") or not path.is_file():
            continue
        for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if bad.search(line) and name != "tests/test_first_hour.py":
                hits.append(f"{name}:{k}: {line.strip()}")
    assert not hits, "\n".join(hits)
    model = (ROOT / "docs" / "model.md").read_text()
    assert "Spatiotemporal Organization of Electromechanical Phase Singularities" in model
    assert "Karma" in model and "arXiv:2107.09223" in model


# -- errors are one line and destroy nothing --------------------------------------------------------------
def test_refused_time_step_touches_nothing(pulse_run, tmp_path):
    """A dt the stability bound refuses, in a folder holding a finished run: one line, exit 2, and the
    earlier run's four files are untouched (before: its .rrd was replaced by an empty one)."""
    out = pulse_run.h5.parent
    before = _snapshot(out)
    assert set(before) == {"pulse_1d.h5", "pulse_1d.rrd", "pulse_1d.json", "pulse_1d.png"}
    r = _run([str(ROOT / "scenes" / "pulse_1d.py"), "--quick", "--out", str(out), "--set", "dt=0.01"],
             tmp_path)
    assert r.returncode == 2
    lines = _user_lines(r.stderr)
    assert len(lines) == 1 and "dt must be <=" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert _snapshot(out) == before


def test_new_run_replaces_the_old_set_as_a_whole(tiny, tmp_path):
    out = tmp_path / "o"
    r = _run([str(tiny), "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} == {"tiny.h5", "tiny.rrd", "tiny.json", "tiny.png"}
    # a run that fails before its figure: the complete set stays as it was, the failed run's files
    # stay in the staging folder (never an earlier figure beside a new record)
    r = _run([str(tiny), "--out", str(out), "--set", "fail_at=3"], tmp_path)
    assert r.returncode == 1
    lines = _user_lines(r.stderr)
    assert len(lines) == 1 and "planned failure" in lines[0] and "Traceback" not in r.stderr
    assert "untouched" in lines[0]
    assert {p.name for p in out.iterdir()} == {"tiny.h5", "tiny.rrd", "tiny.json", "tiny.png", ".tiny.partial"}
    assert json.loads((out / "tiny.json").read_text())["complete"] is True
    stage = out / ".tiny.partial"
    assert {p.name for p in stage.iterdir()} == {"tiny.h5", "tiny.rrd", "tiny.json"}
    with h5py.File(stage / "tiny.h5") as f:
        assert not f.attrs["complete"] and f["fields/U"].shape[0] == 3
    assert json.loads((stage / "tiny.json").read_text())["complete"] is False
    # a run without a recording leaves no recording of an earlier run either
    r = _run([str(tiny), "--out", str(out), "--no-rerun"], tmp_path)
    assert r.returncode == 0 and {p.name for p in out.iterdir()} == {"tiny.h5", "tiny.json", "tiny.png"}


@pytest.mark.parametrize("args,expect", [
    (["--out", "FILE"], "--out must be a folder, got"),
    (["--out", "/proc/x/y"], "--out must be a folder that can be created"),
    (["--out", ""], "--out must name a folder, got ''"),
    (["--set", "cells=90000"], "needs about"),
    (["--log-level", "LOUD"], "--log-level must be one of DEBUG, INFO, WARNING, ERROR, got 'LOUD'"),
    (["--set", "cells=1e9"], "cells must be an integer >= 8 and <= 100000, got 1000000000"),
])
def test_bad_command_lines_are_one_line(tiny, tmp_path, args, expect):
    (tmp_path / "FILE").write_text("not a folder")
    before = sorted(p.name for p in tmp_path.iterdir())
    args = [str(tmp_path / "FILE") if a == "FILE" else a for a in args]
    r = _run([str(tiny), *args], tmp_path)
    assert r.returncode == 2, r.stderr
    lines = _user_lines(r.stderr)
    assert len(lines) == 1 and expect in lines[0], r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before   # nothing created (no fields/)


def test_memory_refusal_gives_estimate_and_available():
    from emtaichi.core.config import ConfigError
    from emtaichi.apps.registry import find_scene

    with pytest.raises(ConfigError, match=r"needs about .* of memory, .* available"):
        find_scene("aniso_spiral_2d").preflight("fields", overrides={"cells": "4096", "frames": "4096"})


def test_run_help_lists_every_option_and_exits_0(capsys):
    """``emtaichi run --help`` (no scene named): the whole usage, each option the scenes take, and where a
    scene's own parameters are listed; exit status 0. Without a name and without --help: status 2."""
    from emtaichi.apps.cli import main

    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    for opt in ("--quick", "--out DIR", "--set key=value", "--no-rerun", "--log-level LEVEL", "--resume",
                "--checkpoint-every SECONDS", "emtaichi run NAME --help"):
        assert opt in out, opt
    assert main(["run"]) == 2
    assert "usage: emtaichi run NAME" in capsys.readouterr().err


def test_no_taichi_banner_before_a_refusal_or_help(tmp_path):
    """A 3D scene's refusal is its one line and its --help starts with the usage: Taichi's version
    banner (printed when Taichi is imported) does not come first."""
    r = _run(["-m", "emtaichi", "run", "scroll_cube", "--set", "dx=abc", "--out", str(tmp_path / "o")],
             tmp_path)
    assert r.returncode == 2
    assert (r.stdout + r.stderr).strip().splitlines() == [
        "scroll_cube: dx must be a number > 0 and <= 0.005 (finite), got 'abc'"]
    r = _run(["-m", "emtaichi", "run", "scroll_cube", "--help"], tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("usage: emtaichi run scroll_cube") and not r.stderr
    # a refusal that comes after Taichi started (the stability bound needs the lattice): ti.init's own
    # "[Taichi] Starting on arch=..." line is not printed either
    r = _run(["-m", "emtaichi", "run", "spiral_2d", "--quick", "--set", "dt=0.01", "--out",
              str(tmp_path / "o")], tmp_path)
    assert r.returncode == 2 and "Taichi 1." in r.stderr, r.stderr   # the run's log says it started
    assert "[Taichi]" not in r.stdout + r.stderr
    assert _user_lines(r.stderr) == [r.stderr.strip().splitlines()[-1]] and "dt must be <=" in r.stderr


def test_run_help_explains_the_rotating_fiber_text(capsys):
    """Every 3D scene's --help says what B and T of rotating:B:T are, not only that the form exists."""
    from emtaichi.apps.cli import main

    for name in ("scroll_cube", "scroll_3d_ep", "scroll_slab_rotating", "breakup_slab", "focal_slab"):
        assert main(["run", name, "--help"]) == 0
        out = " ".join(capsys.readouterr().out.split())
        assert "rotating:B:T turns the fibers about z, linearly from B degrees (from +x) at the bottom to T " \
               "at the top; rotating alone is rotating:0:90" in out, name


def test_debug_log_is_emtaichis_own(tmp_path):
    """--log-level DEBUG adds emtaichi's debug records and no other library's (matplotlib's font manager
    alone wrote hundreds of lines)."""
    r = _run(["-m", "emtaichi", "run", "pulse_1d", "--quick", "--no-rerun", "--out", str(tmp_path / "o"),
              "--log-level", "DEBUG"], tmp_path)
    assert r.returncode == 0, r.stderr
    recs = [l.split()[1:3] for l in r.stderr.splitlines() if re.match(r"^\d\d:\d\d:\d\d ", l)]
    assert any(level == "DEBUG" for level, _ in recs)
    assert all(name.startswith("emtaichi") for level, name in recs if level == "DEBUG"), recs


def test_scene_names_not_paths(tmp_path):
    r = _run(["-m", "emtaichi", "run", "../tests/conftest"], tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "scene must be a scene name" in r.stderr


def test_info_on_a_foreign_hdf5_file(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    r = _run(["-m", "emtaichi", "info", str(path)], tmp_path)
    assert r.returncode == 2 and "not an emtaichi record" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("name", ["aniso_spiral_2d", "singularity_count_2d", "spiral_2d"])
def test_fibers_message_once_and_only_2d_choices(tmp_path, name):
    r = _run(["-m", "emtaichi", "run", name, "--quick", "--set", "fibers=diagonal"], tmp_path)
    assert r.returncode == 2
    line = r.stderr.strip()
    assert line == f"{name}: fibers must be iso, x, y or an angle in degrees, got 'diagonal'"
    assert not (tmp_path / "fields").exists()


def test_sigterm_summary_names_the_signal(tiny, tmp_path):
    import signal

    out = tmp_path / "o"
    env = dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    slow = TINY.replace("ctx.frame(0.1 * i,", "__import__('time').sleep(0.05); ctx.frame(0.1 * i,")
    tiny.write_text(slow)
    proc = subprocess.Popen([sys.executable, str(tiny), "--out", str(out), "--set", "frames=2000"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / ".tiny.partial" / "tiny.h5").exists():
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    summary = json.loads((out / "tiny.json").read_text())
    assert summary["complete"] is False and summary["error"] == "terminated by SIGTERM"


# -- records and recordings -----------------------------------------------------------------------------
def test_streamed_analysis_reaches_the_record(tiny, tmp_path):
    """The windows the recording shows are in the record: one vortex at the centre in every frame."""
    from emtaichi.record.rerun_log import read_rrd_summary
    from emtaichi.apps.registry import load_module

    scene = load_module(tiny).scene
    res = scene.execute(tmp_path / "o", overrides={"stream": "true", "frames": "24"})
    with h5py.File(res.h5) as f:
        sing = f["analysis/live/singularities"][()]
        assert f["analysis/live/phase"].shape == (24, 20, 20)
        assert f["analysis/live/phase"].attrs["units"] == "rad"
    assert sorted(set(sing["frame"])) == list(range(24))
    # U = cos(theta - w t): the Hilbert phase in time is w t - theta, decreasing counter-clockwise
    assert np.all(sing["charge"] == -1) and sing.size == 24
    np.testing.assert_allclose(sing["x"], 0.0, atol=0.1 * 2 / 19)
    np.testing.assert_allclose(sing["y"], 0.0, atol=0.1 * 2 / 19)
    info = read_rrd_summary(res.rrd)
    assert info["/analysis/live/singularities"]["frames"] == list(range(24))
    assert "/results/final" in info and info["/results/frame_value"]["rows"] == 24


def test_1d_scene_recording_shows_data(pulse_run):
    from emtaichi.record.rerun_log import read_rrd_summary
    from emtaichi.apps.registry import find_scene

    res = pulse_run
    info = read_rrd_summary(res.rrd)
    with h5py.File(res.h5) as f:
        n = f["time"].shape[0]
        assert f["fields/U"].attrs["axis_order"] == "t,x"
    assert "/results/conduction_velocity_m_per_s" in info
    for name in ("U", "v", "Ta"):
        assert info[f"/fields/{name}/profile"]["frames"] == list(range(n))
        assert len(info[f"/fields/{name}/probe/1"]["sim_time"]) == n
    # the figure redrawn from the record: the probe's series peak where the run measured them
    from emtaichi.record.hdf5 import open_record

    summary = json.loads(res.json.read_text())
    with open_record(res.h5) as rec:
        fig = find_scene("pulse_1d").plot(rec, summary)
    ta_line = fig.axes[1].get_lines()[0]
    assert max(ta_line.get_ydata()) == pytest.approx(summary["ta_peak"], rel=0.02)


def test_every_dataset_of_a_scene_record_has_units(spiral_run):
    with h5py.File(spiral_run.h5) as f:
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for n in names:
            u = f[n].attrs.get("units")
            assert u and "unknown" not in str(u), n
        for n in f["fields"]:
            assert f["fields"][n].attrs["axis_order"] == "t,x,y" and f["fields"][n].attrs["grid"] == "grid"
            assert f["fields"][n].chunks == (1, 64, 64) and f["fields"][n].compression == "gzip"


def test_plot_redraws_the_figure_from_the_record(spiral_run, tmp_path):
    res = spiral_run
    r = _run(["-m", "emtaichi", "plot", str(res.h5), "--out", str(tmp_path / "again.png")], tmp_path)
    assert r.returncode == 0, r.stderr
    import matplotlib.image as mpimg

    np.testing.assert_array_equal(mpimg.imread(tmp_path / "again.png"), mpimg.imread(res.png))
    r = _run(["-m", "emtaichi", "info", str(res.h5)], tmp_path)
    assert r.returncode == 0 and "summary (the record):" in r.stdout and "solver:" in r.stdout


def test_plot_never_draws_another_runs_summary_beside_the_record(spiral_run, tmp_path, capsys):
    """Issue 31, item 1: a NAME.json of another run beside a record (its precision 0.33 where the run's
    is 1.00) is not what emtaichi plot draws: the record carries its own summary, so the figure is the
    run's own, pixel for pixel; info says the file beside is another run's. A record without its own copy
    (written before records kept one) with such a file beside it is refused in one line."""
    import shutil

    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main

    d = tmp_path / "set"
    shutil.copytree(spiral_run.h5.parent, d)
    h5, js = d / spiral_run.h5.name, d / spiral_run.json.name
    other = json.loads(js.read_text())
    assert other["analysis"]["classifier_r"]["precision"] == 1.0
    other["analysis"]["classifier_r"]["precision"] = 0.33
    other["config"]["cells"] = 48
    js.write_text(json.dumps(other))
    capsys.readouterr()
    assert main(["plot", str(h5), "--out", str(tmp_path / "own.png")]) == 0
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "own.png"), mpimg.imread(spiral_run.png))
    assert main(["info", str(h5)]) == 0
    warn = [ln for ln in capsys.readouterr().out.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and js.name in warn[0] and "config" in warn[0]
    with h5py.File(h5, "a") as f:
        del f.attrs["summary"]
    assert main(["plot", str(h5), "--out", str(tmp_path / "other.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{js.name} does not describe {h5.name}" in err[0] and "config" in err[0]
    assert not (tmp_path / "other.png").exists()


def test_observer_module_below_runner_and_recorder():
    code = ("import sys, emtaichi.record.rerun_log, emtaichi.record.observer; "
            "assert 'emtaichi.run.scene' not in sys.modules, 'rerun_log imports the runner'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


# -- the terminal -----------------------------------------------------------------------------------------
def test_progress_eta_waits_then_extrapolates():
    assert eta_text(0.01, 10.0, 0.0) == "?"           # too little done: no wild first ETA
    assert eta_text(0.5, 1.0, 0.0) == "?"             # too little wall time
    assert eta_text(0.5, 10.0, 0.0) == "0:10"         # half done in 10 s: 10 s to go
    assert eta_text(0.6, 10.0, 0.2) == "0:10"         # rate from the first update, not the start
    assert eta_text(1.0, 10.0, 0.0) == "0:00"


def test_progress_says_compiling_kernels_where_the_bar_cannot_move():
    """The driver notes "compiling kernels" before the first step of a run and before the first step
    after an event (a new phase such as the mechanics start, whose kernels Taichi compiles then); the
    bar shows the note in place of the ETA until the step's update."""
    from emtaichi.run.driver import Driver
    from emtaichi.run.progress import Progress

    seen = []

    class Recording(Progress):
        def note(self, text):
            super().note(text)
            seen.append((round(self.value, 9), text, self.eta()))

        def update(self, value):
            super().update(value)
            assert "compiling" not in self.eta()

    drv = Driver(lambda: None, dt=0.1, t_end=1.0)
    drv.at(0.5, lambda t, s: None, name="phase")
    drv.run(progress=Recording(1.0, stream=io.StringIO()))
    assert seen == [(0.0, "compiling kernels", "compiling kernels"),
                    (0.5, "phase (may compile kernels)", "phase (may compile kernels)"),
                    (0.5, "compiling kernels", "compiling kernels")]


def test_progress_eta_never_extrapolates_a_compile(monkeypatch):
    """The finding: "ETA 4:57:36" on a run that ended 18 s later, right after a compile. A run at 1 % per
    wall second, then a 200 s compile (noted, as the driver notes it) at 30 %: the ETA after it is "?"
    until it has measured the run's rate again, then the remaining 65 % at that rate (65 s), never
    200 s of compile extrapolated. The clock is a counter the test advances, not the machine's."""
    from emtaichi.run import progress as prog

    now = [0.0]
    monkeypatch.setattr(prog.time, "perf_counter", lambda: now[0])
    bar = prog.Progress(1.0, stream=io.StringIO())
    for k in range(1, 31):
        now[0] += 1.0
        bar.update(0.01 * k)
    assert bar.eta() == "1:10"                 # 70 % left at 1 % per second
    bar.note("compiling kernels")
    now[0] += 200.0
    bar.update(0.31)
    assert bar.eta() == "?"
    for k in range(32, 36):
        now[0] += 1.0
        bar.update(0.01 * k)
    assert bar.eta() == "1:05"


def test_driver_hands_the_steppers_own_clock_to_its_handlers():
    """With ``clock``, the driver's handlers see the stepper's own time (accumulated ``t += dt``, whose
    last bits differ from ``t0 + n dt``) while the cadences are still counted in steps: a handler
    every 3 steps runs after steps 3, 6, 9 and sees exactly the stepper's t there."""
    from emtaichi.run.driver import Driver

    dt = 0.1
    state = {"t": 0.0}

    def step():
        state["t"] += dt

    seen = []
    drv = Driver(step, dt=dt, t_end=1.0, clock=lambda: state["t"])
    drv.every_steps(3, lambda t, s: seen.append((s, t)), name="h")
    drv.run()
    acc = [0.0]
    for _ in range(10):
        acc.append(acc[-1] + dt)
    assert seen == [(3, acc[3]), (6, acc[6]), (9, acc[9])]
    assert any(acc[k] != k * dt for k in (3, 6, 9))     # the two clocks do differ in the last bits
    assert drv.step_count == 10 and drv.t == state["t"]


def test_progress_ends_its_line_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    p = Progress(10.0, unit="s", label="demo", stream=out)
    for v in (1.0, 5.0, 10.0):
        p.update(v)
    p.close()
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue())   # drop colours and cursor codes
    assert text.endswith("\n") and "100.0%" in text and "10/10 s" in text


# -- installed from a wheel -----------------------------------------------------------------------------
@pytest.mark.slow
def test_wheel_in_a_fresh_venv_lists_and_runs_scenes(tmp_path):
    """Build a wheel, install it (no network: --no-deps into a venv that sees the system packages) and
    run `emtaichi list` and a --quick scene from a folder that has no scenes/."""
    import setuptools

    if tuple(int(x) for x in setuptools.__version__.split(".")[:2]) < (70, 1):
        pytest.importorskip("wheel", reason="building a wheel offline needs the wheel package")
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-w", str(dist), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(dist.glob("emtaichi-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True,
                   timeout=300)
    py = venv / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-build-isolation",
                        str(wheel)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "EMTAICHI_SCENES"}
    env["MPLBACKEND"] = "Agg"
    where = subprocess.run([str(py), "-c", "import emtaichi; print(emtaichi.__file__)"], cwd=work,
                           capture_output=True, text=True, env=env, timeout=120).stdout
    assert str(venv) in where, where              # the wheel, not the source tree
    emt = venv / "bin" / "emtaichi"
    r = subprocess.run([str(emt), "list"], cwd=work, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    for name in ("aniso_spiral_2d", "pulse_1d", "spiral_2d", "scroll_3d_ep"):
        assert name in r.stdout
    r = subprocess.run([str(emt), "run", "pulse_1d", "--quick", "--out", "o"], cwd=work,
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert {p.name for p in (work / "o").iterdir()} == {"pulse_1d.h5", "pulse_1d.rrd", "pulse_1d.json",
                                                         "pulse_1d.png"}


def test_msm_recording_shows_results_and_plot_redraws_the_figure(tmp_path):
    """msm_viscoelastic: each run's loss ratio on the recording's run timeline; `emtaichi plot` draws
    the run's own figure again from the record (pixel for pixel)."""
    import matplotlib.image as mpimg

    from emtaichi.record.rerun_log import read_rrd_summary
    from emtaichi.apps.registry import find_scene

    res = find_scene("msm_viscoelastic").execute(tmp_path, quick=True)
    runs = json.loads(res.json.read_text())["runs"]
    info = read_rrd_summary(res.rrd)
    assert info["/results/loss_ratio"]["rows"] == len(runs) == 6
    again = tmp_path / "again.png"
    r = _run(["-m", "emtaichi", "plot", str(res.h5), "--out", str(again)], tmp_path)
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(mpimg.imread(again), mpimg.imread(res.png))


def test_progress_counts_work_and_its_eta_follows_the_current_phase(monkeypatch):
    """A run whose second half (simulated 0.5 to 1 s) costs 10x its first (the mechanics phase): with
    the work model the bar is at 1/11 when half the simulated time is done; with a model that is wrong
    by 2x, the ETA once rate_window seconds of the costly phase have passed is the true remaining time
    (the rate is the current phase's), while the simulated-time ETA is off by about 10x."""
    import io

    from emtaichi.run import progress as pg

    clock = [0.0]
    monkeypatch.setattr(pg.time, "perf_counter", lambda: clock[0])

    def wall(t):   # the true cost: 1 s of wall per 0.1 s simulated, then 10 s per 0.1 s
        return 10 * t if t <= 0.5 else 5 + 100 * (t - 0.5)

    right = pg.Progress(1.0, stream=io.StringIO(), work=lambda t: t + 9 * max(0.0, t - 0.5), rate_window=30)
    wrong = pg.Progress(1.0, stream=io.StringIO(), work=lambda t: t + 4.5 * max(0.0, t - 0.5), rate_window=30)
    plain = pg.Progress(1.0, stream=io.StringIO())
    t = 0.0
    while t < 0.8 - 1e-12:
        t += 0.001
        clock[0] = wall(t)
        for p in (right, wrong, plain):
            p.update(t)
        if abs(t - 0.5) < 1e-9:
            assert right.fraction == pytest.approx(0.5 / 5.5)
    remaining = wall(1.0) - wall(t)                 # 20 s of the 50 s costly phase

    def secs(text):
        parts = [int(x) for x in text.split(":")]
        return sum(v * 60 ** i for i, v in enumerate(reversed(parts)))
    assert secs(right.eta()) == pytest.approx(remaining, abs=1.5)
    assert secs(wrong.eta()) == pytest.approx(remaining, abs=1.5)
    assert secs(plain.eta()) < 0.5 * remaining


def test_plot_of_a_record_without_a_field_its_figure_needs(spiral_run, tmp_path, capsys):
    """A record that lacks a field its figure draws: one line naming the field and those it has (it was a
    bare 'strain', the KeyError's text)."""
    import shutil

    from emtaichi.apps.cli import main

    d = tmp_path / "set"
    shutil.copytree(spiral_run.h5.parent, d)
    h5 = d / spiral_run.h5.name
    with h5py.File(h5, "a") as f:
        del f["fields/strain"]
    capsys.readouterr()
    assert main(["plot", str(h5), "--out", str(tmp_path / "x.png")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"emtaichi: cannot redraw the figure of {h5}: the record has no field 'strain' (its fields: Ta)"]
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("damage", ["json garbage", "json truncated", "json not an object", "h5 flipped",
                                    "old record, json garbage"])
def test_plot_of_a_damaged_set_is_one_line(pulse_run, tmp_path, capsys, damage):
    """emtaichi plot on a set whose NAME.json is damaged (garbage, cut short by a crash, not an object):
    the record carries its own summary, so the figure is redrawn as the run drew it (exit 0). A record
    whose HDF5 has its data bytes flipped, or one without its own summary (written before records kept
    one) beside a damaged NAME.json: exit 2 and one line naming the file, never a traceback."""
    import shutil

    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main

    d = tmp_path / "set"
    shutil.copytree(pulse_run.h5.parent, d)
    h5, js = d / pulse_run.h5.name, d / pulse_run.json.name
    assert main(["plot", str(h5), "--out", str(tmp_path / "ok.png")]) == 0
    if damage.startswith("old record"):
        with h5py.File(h5, "a") as f:
            del f.attrs["summary"]
    if damage.endswith("json garbage"):
        js.write_bytes(b"\x00\xff not json")
    elif damage == "json truncated":
        js.write_bytes(js.read_bytes()[: len(js.read_bytes()) // 2])
    elif damage == "json not an object":
        js.write_text("[1, 2]")
    else:
        data = bytearray(h5.read_bytes())
        i = len(data) // 2
        data[i:i + 4096] = bytes(b ^ 0xFF for b in data[i:i + 4096])
        h5.write_bytes(bytes(data))
    capsys.readouterr()
    rc = main(["plot", str(h5), "--out", str(tmp_path / "bad.png")])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if damage.startswith("json"):
        assert rc == 0, err
        np.testing.assert_array_equal(mpimg.imread(tmp_path / "bad.png"), mpimg.imread(tmp_path / "ok.png"))
        return
    lines = err.strip().splitlines()
    assert rc in (1, 2) and len(lines) == 1, err
    assert (js.name if "json" in damage else h5.name) in lines[0]


def test_plot_of_an_interrupted_run_is_refused_as_the_readme_says(spiral_run, tmp_path, capsys):
    """Issue 31, item 9: the README said plot reads an interrupted run's files; plot refuses every
    incomplete record. They agree now: the README says plot draws complete records only, and plot on a
    record with complete=false is one line saying so (info still summarises it)."""
    import shutil

    from emtaichi.apps.cli import main

    d = tmp_path / "set"
    shutil.copytree(spiral_run.h5.parent, d)
    h5 = d / spiral_run.h5.name
    with h5py.File(h5, "a") as f:
        f.attrs["complete"] = False
    capsys.readouterr()
    assert main(["plot", str(h5), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "incomplete" in err[0] and not (tmp_path / "x.png").exists()
    assert main(["info", str(h5)]) == 0 and "complete=False" in capsys.readouterr().out
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "`emtaichi plot` draws complete records only" in readme
