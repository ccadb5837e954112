"""The five 2D eigenstrain scenes: record layout, signal choice, physics signs, bad input."""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.record.hdf5 import open_record

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["iso_spiral_2d", "iso_target_2d", "aniso_spiral_2d", "aniso_target_2d", "plane_wave_2d"]
FIELDS = ["Ta", "strain", "eps_xx", "eps_yy", "eps_xy", "ux", "uy"]


def load(name):
    spec = importlib.util.spec_from_file_location(f"scene_{name}", ROOT / "scenes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.scene


@pytest.mark.parametrize("name", SCENES)
def test_scene_quick_record_layout(name, tmp_path):
    scene = load(name)
    res = scene.execute(out_dir=tmp_path, quick=True, rerun=False, overrides={"record_fields": "all"})
    p = res.params
    assert (p.cells, p.frames) == (64, 16)
    assert res.png.exists() and res.json.exists()
    with open_record(res.h5) as rec:
        assert rec.complete is True
        assert rec.scene == name
        assert rec.config["cells"] == 64 and rec.config["pattern"] == p.pattern
        x = -p.L / 2 + (np.arange(p.cells) + 0.5) * p.L / p.cells
        np.testing.assert_allclose(rec.grid["x"], x)
        np.testing.assert_allclose(rec.grid["y"], x)
        np.testing.assert_allclose(rec.time, np.arange(p.frames) / p.frames)
        assert set(FIELDS) <= set(rec.fields)
        for f in FIELDS:
            ds = rec.fields[f]
            assert ds.shape == (p.frames, p.cells, p.cells)
            assert ds.attrs["units"] and ds.attrs["description"]
        Ta = rec.fields["Ta"][()]
        s = rec.fields["strain"][()]
        exx, eyy = rec.fields["eps_xx"][()], rec.fields["eps_yy"][()]
        # the analysed signal: tr eps for iso tissue, eps_ff (= eps_xx, fibers along x) otherwise
        want = exx + eyy if p.fibers == "iso" else exx
        np.testing.assert_allclose(s, want, atol=1e-6)
        # contracted tissue has negative strain: where Ta peaks the signal is negative
        # (f32 record; the free-edge corners may be pulled, so look at the contracted set as a whole)
        hot = Ta > 0.9 * p.amplitude
        assert np.mean(s[hot]) < 0
        # the recorded strain is the equilibrium of the recorded Ta: an independent solve of one
        # frame by the other solver (AMG against the scene's LU at 64 cells, rtol 1e-10) agrees to the
        # f32 rounding of the record (1e-6 of the strain scale)
        from emtaichi.plane2d.eigenstrain import PlaneStressSolver
        from emtaichi.core.fibers import Fibers

        f = 5
        fib = Fibers.parse(p.fibers)
        chk = PlaneStressSolver(p.cells, p.L, p.nu, fib, p.bc, "amg", rtol=1e-10).solve(
            Ta[f].astype(np.float64))
        scale = np.abs(exx[f]).max() + np.abs(eyy[f]).max()
        for name, arr in (("eps_xx", exx), ("eps_yy", eyy), ("eps_xy", rec.fields["eps_xy"][()])):
            assert np.abs(getattr(chk, name) - arr[f]).max() < 1e-5 * scale, name
    summary = json.loads(res.json.read_text())
    assert summary["complete"] is True
    for key in ("solver", "assembly_s", "setup_s", "solve_s_per_frame", "iterations_per_frame_mean",
                "residual_max", "strain_abs_max"):
        assert key in summary
    assert summary["residual_max"] <= p.rtol


def test_plane_wave_fixed_strain_vanishes(tmp_path):
    res = load("plane_wave_2d").execute(out_dir=tmp_path, quick=True, rerun=False,
                                        overrides={"bc": "fixed", "frames": "4", "solver": "amg"})
    with open_record(res.h5) as rec:
        assert np.max(np.abs(rec.fields["strain"][()])) < 1e-9
        assert np.max(rec.fields["Ta"][()]) > 0.14


@pytest.mark.parametrize("overrides, msg", [
    ({"cells": "3"}, "cells must be an integer >= 8 and <= 4096, got 3"),
    ({"fibers": "rotating"}, "fibers must be"),
    ({"nu": "0.5"}, "nu must be"),
    ({"sigma": "0.01"}, "sigma must be >= 1.5 cell widths"),
    ({"pattern": "scroll"}, "pattern must be one of"),
    ({"rtol": "nan"}, "rtol must be"),
])
def test_bad_input_refused_before_any_file(tmp_path, overrides, msg):
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=msg):
        load("aniso_spiral_2d").execute(out_dir=out, quick=True, overrides=overrides, rerun=False)
    assert not out.exists() or not any(out.iterdir())


def test_bench_quick_smoke(tmp_path):
    js, md = tmp_path / "bench.json", tmp_path / "bench.md"
    r = subprocess.run([sys.executable, str(ROOT / "scenes" / "bench_eigenstrain2d.py"), "--quick",
                        "--json", str(js), "--md", str(md)], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    table = json.loads(js.read_text())
    rows = table["rows"]
    assert [row["cells"] for row in rows] == [80, 160]
    for row in rows:
        amg, lu = row["amg"], row["lu"]
        assert "skipped" not in amg and lu is not None and "skipped" not in lu
        # both solvers solve the same system (free edges: all 2 (n+1)^2 nodal unknowns, three of
        # them pinned in place against rigid motion) to the requested rtol 1e-8
        assert amg["unknowns"] == lu["unknowns"] == 2 * (row["cells"] + 1) ** 2
        assert amg["residual"] <= 1e-8 and lu["residual"] <= 1e-8
        # the bench's claim: starting from the previous frame saves CG iterations
        assert 0 < amg["iterations_warm"] < amg["iterations_cold"]
    assert "| cells" in md.read_text()
