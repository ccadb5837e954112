"""Parameter sweeps on Dask (emtaichi.apps.sweep, docs/sweep.md).

One LocalCluster of 2 worker processes (the sweep's own ``_local_cluster``) serves the module; the scene is
pulse_1d --quick cut to 0.04 s on 20-30 nodes (a point takes well under a second once compiled).
"""

import json
import os
import shutil
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("distributed")

import emtaichi  # noqa: E402
from emtaichi.apps import sweep  # noqa: E402
from emtaichi.core.config import ConfigError  # noqa: E402
from emtaichi.apps.registry import find_scene  # noqa: E402

SCENE = "pulse_1d"
BASE = {"t_end": ["0.04"]}
# dt = 1 ms exceeds pulse_1d's forward-Euler bound (0.28 ms at dx = 0.3 mm): refused inside the run
SETS = {"cells": ["20", "30"], "dt": ["0.0002", "0.001"], **BASE}


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    from emtaichi.run.pool import local_cluster

    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def swept(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    every, sweep.PROGRESS_EVERY = sweep.PROGRESS_EVERY, 0.2     # the periodic progress line runs too
    try:
        return sweep.run_sweep(SCENE, SETS, quick=True, out=out, client=client, plot="apd_s")
    finally:
        sweep.PROGRESS_EVERY = every


def _datasets(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
    return out


def test_local_cluster_listens_on_loopback_only(client):
    cluster = client.cluster
    assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    workers = client.scheduler_info()["workers"]
    assert len(workers) == 2 and all(a.startswith("tcp://127.0.0.1:") for a in workers)
    assert all(w["nthreads"] == 1 for w in workers.values())
    assert cluster.scheduler.http_server.address == "127.0.0.1"
    pids = set(client.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids      # separate processes, not threads


def test_sweep_records_equal_the_points_run_one_by_one(swept, tmp_path):
    """Each ok point's record equals that of the same values run in this process, bit for bit (CPU)."""
    scene = find_scene(SCENE)
    ok = [r for r in swept.rows if r["status"] == "ok"]
    assert [r["values"]["cells"] for r in ok] == ["20", "30"]
    for row in ok:
        assert int(row["worker"].rsplit(":", 1)[1]) != os.getpid()
        serial = scene.execute(tmp_path / row["id"], quick=True, overrides=row["values"], rerun=False)
        a = _datasets(swept.root / row["id"] / f"{SCENE}.h5")
        b = _datasets(serial.h5)
        assert sorted(a) == sorted(b) and "fields/U" in a
        for name in a:
            assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
            assert a[name].tobytes() == b[name].tobytes(), name
        assert row["summary"] == sweep.scalar_summary(serial.summary)


def test_failing_point_is_isolated_and_reported(swept):
    rows = {r["id"]: r for r in swept.rows}
    assert len(rows) == 4
    failed = [r for r in swept.rows if r["status"] == "failed"]
    assert [r["values"]["dt"] for r in failed] == ["0.001", "0.001"]
    for r in failed:
        assert r["error"].startswith("dt must be <=")
        assert "Traceback" in (swept.root / r["id"] / sweep.POINT_LOG).read_text()
        assert not (swept.root / r["id"] / f"{SCENE}.h5").exists()
    table = json.loads(swept.table_json.read_text())
    assert [p["status"] for p in table["points"]] == ["ok", "failed", "ok", "failed"]
    with h5py.File(swept.table_h5, "r") as f:
        assert list(f["status"].asstr()[()]) == ["ok", "failed", "ok", "failed"]
        assert list(f["param/cells"][()]) == [20, 20, 30, 30]
        apd = f["summary/apd_s"][()]
        assert np.isnan(apd[[1, 3]]).all() and np.isfinite(apd[[0, 2]]).all()
        assert f["error"].asstr()[1].startswith("dt must be")
    # `emtaichi info` describes the table as a sweep: every point has a result (two failed), so it is
    # complete; the counts by status and the swept parameters are the table's
    from emtaichi.record.hdf5 import summarize

    info = summarize(swept.table_h5).splitlines()
    assert info[0].endswith(f"sweep of scene '{SCENE}', emtaichi {emtaichi.__version__}, complete=True")
    assert info[1] == "  points: 4 (2 ok, 2 failed)" and info[2].startswith("  swept: cells, dt (product")
    for r in swept.rows:   # the table's row is the one the worker wrote beside the record
        rec = json.loads((swept.root / r["id"] / sweep.POINT_RECORD).read_text())
        assert rec["status"] == r["status"] and rec["summary"] == r["summary"]
    assert swept.figure is not None and swept.figure.stat().st_size > 0


def test_resume_runs_only_the_missing_points(swept, client, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(swept.root, out / f"{SCENE}-sweep")
    root = out / f"{SCENE}-sweep"
    kept = root / "cells=20_dt=0.0002_t_end=0.04" / f"{SCENE}.h5"
    stamp = kept.stat().st_mtime_ns
    (root / "cells=30_dt=0.0002_t_end=0.04" / f"{SCENE}.h5").unlink()   # an incomplete record
    sets = {"cells": ["20", "30", "40"], "dt": ["0.0002"], **BASE}
    with pytest.raises(ConfigError, match="holds an earlier sweep"):
        sweep.run_sweep(SCENE, sets, quick=True, out=out, client=client)
    res = sweep.run_sweep(SCENE, sets, quick=True, out=out, client=client, resume=True)
    assert sorted(res.ran) == ["cells=30_dt=0.0002_t_end=0.04", "cells=40_dt=0.0002_t_end=0.04"]
    assert [r["status"] for r in res.rows] == ["ok", "ok", "ok"]
    assert [r["skipped"] for r in res.rows] == [True, False, False]
    assert kept.stat().st_mtime_ns == stamp
    again = sweep.run_sweep(SCENE, sets, quick=True, out=out, client=client, resume=True)
    assert again.ran == []


def test_resume_of_a_complete_sweep_from_the_command_line_draws_the_figure(swept, tmp_path, capsys, caplog):
    """Nothing left to run: no cluster is started; the table and the figure are rewritten."""
    caplog.set_level("INFO", logger="emtaichi.apps.sweep")
    out = tmp_path / "cli"
    shutil.copytree(swept.root, out / f"{SCENE}-sweep")
    argv = [SCENE, "--quick", "--out", str(out), "--resume"]
    for key, values in {**SETS, "dt": ["0.0002"]}.items():    # the two points that finished
        argv += ["--set", f"{key}={','.join(values)}"]
    argv += ["--plot", "ta_peak"]
    assert sweep.main(argv) == 0
    assert "0 to run" in caplog.text and "worker thread" not in caplog.text
    assert (out / f"{SCENE}-sweep" / "sweep_ta_peak.png").is_file()
    assert sweep.main(argv[:-1] + ["no_such_value"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--plot must name a value of pulse_1d's summary" in err[0] and "no_such_value" in err[0]
    assert sweep.main(argv[:-1] + ["mech_count_mean"]) == 2     # another scene's value, not pulse_1d's
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--plot must be a numeric summary value" in err[0] and "apd_s" in err[0]


def test_a_typo_in_the_plot_key_is_refused_before_any_point_runs(tmp_path, capsys):
    """Issue 31, item 6: ``emtaichi sweep pulse_1d --set cells=20,30 --plot apd_ss`` found the typo only
    after the first point finished, and marked the other, complete point cancelled. Now: exit 2, one line
    naming the key and what it is close to, before any folder or worker exists."""
    from emtaichi.apps.cli import main

    assert main(["sweep", SCENE, "--quick", "--out", str(tmp_path / "o"), "--set", "cells=20,30",
                 "--set", "t_end=0.04", "--plot", "apd_ss"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'apd_ss'" in err[0] and "did you mean apd_s" in err[0], err
    assert not (tmp_path / "o").exists()


def test_a_plot_key_of_another_scene_stops_the_sweep_after_its_first_point(tmp_path):
    """--plot names a value of some scene's summary but not of this one's: found when the first point
    finishes (one ConfigError naming the key and the values there are); every point whose record is
    complete is ok in the table (a point that ended meanwhile is not marked cancelled), the others are
    cancelled for --resume. The sweep's own cluster: its workers end before the records are read, so no
    point can finish after its row was written (on a scheduler not started by the sweep one may)."""
    sets = {"cells": ["20", "30", "40", "50", "60", "70"], **BASE}
    with pytest.raises(ConfigError, match=r"--plot must be a value of pulse_1d's summary, got 'mech_count_mean'; "
                                          r"point .* has .*apd_s"):
        sweep.run_sweep(SCENE, sets, quick=True, out=tmp_path, workers=2, plot="mech_count_mean")
    root = tmp_path / f"{SCENE}-sweep"
    table = json.loads((root / "sweep.json").read_text())
    status = [p["status"] for p in table["points"]]
    assert status.count("ok") >= 1 and status.count("cancelled") >= 1, status
    for p in table["points"]:   # the table agrees with each point's own record
        own = root / p["folder"] / "point.json"
        if own.is_file() and json.loads(own.read_text()).get("status") == "ok":
            assert p["status"] == "ok", (p["id"], p["status"])


@pytest.mark.parametrize("sets, match", [
    (["cells=20,4"], r"point 2 of 2 \(cells=4\): cells must be an integer >= 10"),
    (["precision=f32,__import__('os').system('x')"], r"point 2 of 2 .*precision must be one of f32, f64"),
    (["cellz=20"], r"unknown parameter 'cellz'"),
    (["cells=20,30", "Re=0.8,0.9,1.0"], None),           # product: valid, 6 points
    (["cells=20,,30"], r"empty value"),
    (["cells=20", "cells=30"], r"given twice"),
])
def test_bad_values_refuse_the_sweep_before_any_folder(tmp_path, capsys, sets, match):
    out = tmp_path / "out"
    argv = [SCENE, "--quick", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    if match is None:
        points = sweep.plan(find_scene(SCENE), sweep.parse_sets(sets), quick=True)
        assert len(points) == 6 and len({p.id for p in points}) == 6
        return
    assert sweep.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("emtaichi sweep: ")
    import re

    assert re.search(match, err[0]), err[0]
    assert not out.exists()


@pytest.mark.parametrize("extra, match", [
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "--workers sets the size of the local cluster"),
    (["--scheduler", "tls://127.0.0.1:9"], "needs certificates"),
    (["--scheduler", "http://example.org"], "--scheduler must be a Dask scheduler address"),
    (["--workers", "0"], "--workers must be an integer from 1"),
    (["--resume", "--fresh"], "exclude each other"),
])
def test_bad_options_refuse_the_sweep_before_any_folder(tmp_path, capsys, extra, match):
    out = tmp_path / "out"
    assert sweep.main([SCENE, "--quick", "--set", "cells=20", "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err
    assert not out.exists()


def test_dry_run_lists_the_points_and_creates_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    argv = [SCENE, "--quick", "--set", "cells=20,30", "--set", "Re=0.8,0.9", "--out", str(out), "--dry-run"]
    assert sweep.main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("4 points") and [l.strip() for l in lines[1:]] == [
        "cells=20_Re=0.8", "cells=20_Re=0.9", "cells=30_Re=0.8", "cells=30_Re=0.9"]
    assert sweep.main(argv[:4] + ["--set", "Re=0.8,-1", "--out", str(out), "--dry-run"]) == 2
    assert not out.exists()
    # the --out the sweep would refuse is refused by the dry run too: a file, an empty name
    capsys.readouterr()
    (tmp_path / "afile").write_text("")
    for bad in (str(tmp_path / "afile"), ""):
        assert sweep.main(argv[:6] + ["--out", bad, "--dry-run"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--out must" in err, err


def test_zip_pairs_the_lists_and_ids_are_safe_file_names():
    scene = find_scene(SCENE)
    pts = sweep.plan(scene, {"cells": ["20", "30"], "Re": ["0.8", "0.9"], "t_end": ["0.04"]}, zip_=True)
    assert [p.values for p in pts] == [{"cells": "20", "Re": "0.8", "t_end": "0.04"},
                                      {"cells": "30", "Re": "0.9", "t_end": "0.04"}]
    with pytest.raises(ConfigError, match="--zip needs value lists of one length"):
        sweep.plan(scene, {"cells": ["20", "30"], "Re": ["0.8", "0.9", "1.0"]}, zip_=True)
    odd = sweep._point_id({"a": "x/../y", "b": "1"})
    assert "/" not in odd and not odd.startswith(".") and odd != sweep._point_id({"a": "x_.._y", "b": "1"})
    assert sweep.parse_sets(["Ls=1,2;3"]) == {"Ls": ["1,2", "3"]}


PROBE = """
from dataclasses import dataclass
from emtaichi.core.config import Config, param
from emtaichi.run.scene import Scene

@dataclass(frozen=True)
class Params(Config):
    mode: str = param("ok", "what the point does", choices=("ok", "raise", "crash"))

def run(ctx):
    import os
    if ctx.params.mode == "crash":
        os._exit(3)          # the worker process dies, as in a crash in native code
    if ctx.params.mode == "raise":
        raise RuntimeError("boom")
    ctx.summary["value"] = 1.0

scene = Scene("sweep_crash_probe", Params, run, doc="a point that succeeds, raises or kills its process")
"""


def test_a_point_that_kills_its_worker_fails_alone(client, tmp_path, monkeypatch):
    """A crash that takes the worker process down is a failed row (KilledWorker, not retried on the
    other workers); an exception is a failed row with its message; the ok point finishes."""
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "sweep_crash_probe.py").write_text(PROBE)
    monkeypatch.setenv("EMTAICHI_SCENES", str(scenes))
    where = str(scenes)
    client.run(lambda: os.environ.update(EMTAICHI_SCENES=where))   # a lambda travels by value
    try:
        res = sweep.run_sweep("sweep_crash_probe", {"mode": ["crash", "raise", "ok"]}, out=tmp_path / "o",
                              client=client)
    finally:
        client.run(lambda: os.environ.pop("EMTAICHI_SCENES", None))
    by = {r["values"]["mode"]: r for r in res.rows}
    assert by["ok"]["status"] == "ok" and by["ok"]["summary"] == {"value": 1.0}
    assert by["raise"]["status"] == "failed" and by["raise"]["error"] == "RuntimeError: boom"
    assert by["crash"]["status"] == "failed" and by["crash"]["error"].startswith("KilledWorker")
    client.wait_for_workers(2, timeout=60)      # the nanny restarts the dead worker for the next tests


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
def test_sweep_on_a_scheduler_and_workers_started_from_the_command_line(tmp_path, tls):
    """The README's cluster recipe on this machine: `dask scheduler`, `dask worker` (2 processes), then
    `emtaichi sweep --scheduler`; over TLS with a self-signed certificate as CA, certificate and key."""
    import subprocess

    dask = shutil.which("dask")
    if dask is None:
        pytest.skip("the dask command is not installed")
    extra = []
    if tls:
        if shutil.which("openssl") is None:
            pytest.skip("openssl is needed to make a test certificate")
        cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key),
                        "-out", str(cert), "-days", "1", "-subj", "/CN=localhost"], check=True,
                       capture_output=True)
        extra = ["--tls-ca-file", str(cert), "--tls-cert", str(cert), "--tls-key", str(key)]
    proto = "tls" if tls else "tcp"
    address = f"{proto}://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    logs = open(tmp_path / "dask.log", "w")
    sched = subprocess.Popen([dask, "scheduler", "--protocol", proto, "--host", "127.0.0.1", "--port", port,
                              "--no-dashboard"] + extra, stdout=logs, stderr=logs)
    worker = subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host",
                               "127.0.0.1", "--no-dashboard"] + extra, stdout=logs, stderr=logs)
    try:
        from distributed import Client

        security = sweep._security(*extra[1::2]) if tls else None
        deadline = time.time() + 90
        while True:   # the scheduler takes a moment to listen
            try:
                with Client(address, security=security, timeout="5s") as c:
                    c.wait_for_workers(2, timeout=max(1.0, deadline - time.time()))
                break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(1.0)
        argv = [SCENE, "--quick", "--set", "cells=20,30", "--set", "t_end=0.04", "--scheduler", address,
                "--out", str(tmp_path / "out")] + extra
        assert sweep.main(argv) == 0
        table = json.loads((tmp_path / "out" / f"{SCENE}-sweep" / "sweep.json").read_text())
        assert [p["status"] for p in table["points"]] == ["ok", "ok"]
        assert all(int(p["worker"].rsplit(":", 1)[1]) != os.getpid() for p in table["points"])
    finally:
        for proc in (worker, sched):
            proc.terminate()
        for proc in (worker, sched):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        logs.close()


@pytest.mark.slow
def test_singularity_count_sizes_in_worker_processes_give_the_same_record_and_figure(tmp_path):
    """singularity_count_2d --set workers=2 computes its sizes through the sweep's local cluster; the
    record's datasets, the summary and the figure's pixels equal those of the serial run."""
    import matplotlib.image as mpimg

    scene = find_scene("singularity_count_2d")
    serial = scene.execute(tmp_path / "serial", quick=True, rerun=False)
    parallel = scene.execute(tmp_path / "parallel", quick=True, overrides={"workers": "2"}, rerun=False)
    a, b = _datasets(serial.h5), _datasets(parallel.h5)
    assert sorted(a) == sorted(b) and "analysis/mech/count_per_frame" in a
    for name in a:
        assert a[name].tobytes() == b[name].tobytes(), name
    assert serial.summary == parallel.summary
    assert (mpimg.imread(serial.png) == mpimg.imread(parallel.png)).all()


def test_ctrl_c_on_a_sweep_is_one_line_and_resume_finishes_it(tmp_path):
    """Ctrl-C as a terminal sends it (SIGINT to the whole process group: the sweep and its worker
    processes) while points run: exit 130 and only the sweep's one line on stderr (no worker
    tracebacks, no Dask warnings); the table marks the unfinished points, and --resume runs exactly
    those to the end."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "emtaichi", "sweep", "pulse_1d", "--quick", "--set",
           "cells=2000,2100,2200,2300,2400,2500", "--workers", "2", "--out", str(out)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: (signal.signal(signal.SIGINT, signal.SIG_DFL), os.setpgrp()))
    table = out / "pulse_1d-sweep" / "sweep.json"
    deadline = time.time() + 120
    while time.time() < deadline and not table.exists():
        time.sleep(0.2)
    time.sleep(3.0)           # the workers are in their first points
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    user = [ln for ln in err.strip().splitlines() if " INFO " not in ln]
    assert user == ["emtaichi sweep: interrupted; finished points are kept, `--resume` runs the rest"], err
    rows = json.loads(table.read_text())["points"]
    left = [r["id"] for r in rows if r["status"] != "ok"]
    assert left
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = json.loads(table.read_text())["points"]
    assert all(r["status"] == "ok" for r in rows) and len(rows) == 6
