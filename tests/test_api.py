"""The Python API (issue 31): ``emtaichi.run`` and ``emtaichi.open``, and the README's example run as
written."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import emtaichi
from emtaichi.core.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_run_returns_the_records_path_and_summary_and_open_gives_arrays(tmp_path):
    """A 2D scene (no Taichi: seconds): run returns the record's path and the summary its NAME.json
    holds; open gives the fields as arrays of the record's shape, the grid the record's coordinates,
    the singularity table with named columns and the summary; the package emtaichi.run stays importable
    as a package after a run."""
    import h5py

    path, summary = emtaichi.run("iso_spiral_2d", quick=True, out=tmp_path / "o", cells=48)
    assert path == tmp_path / "o" / "iso_spiral_2d.h5" and path.is_file()
    on_disk = json.loads(path.with_suffix(".json").read_text())
    assert summary == on_disk and summary["config"]["cells"] == 48
    rec = emtaichi.open(path)
    with h5py.File(path) as f:
        np.testing.assert_array_equal(rec.fields["strain"], f["fields/strain"][()])
        np.testing.assert_array_equal(rec.grid["x"], f["grid/x"][()])
        np.testing.assert_array_equal(rec.time, f["time"][()])
    assert rec.fields["strain"].shape == (16, 48, 48) and rec.complete and rec.scene == "iso_spiral_2d"
    sing = rec.tables["analysis/mech/singularities"]
    assert {"frame", "x", "y", "charge"} <= set(sing.dtype.names)
    assert rec.summary["analysis"]["mech_count_mean"] == summary["analysis"]["mech_count_mean"]
    with pytest.raises(KeyError, match="no 'nope'"):
        rec.fields["nope"]
    import importlib

    importlib.import_module("emtaichi.run.scene")   # the package, imported by the run: still callable
    assert callable(emtaichi.run) and emtaichi.run.scene.Scene


def test_run_refuses_a_bad_parameter_in_one_line_before_writing(tmp_path):
    with pytest.raises(ConfigError) as e:
        emtaichi.run("iso_spiral_2d", quick=True, out=tmp_path / "o", cells=3)
    assert "\n" not in str(e.value) and "cells" in str(e.value)
    assert not (tmp_path / "o").exists()
    with pytest.raises(FileNotFoundError):
        emtaichi.open(tmp_path / "o" / "iso_spiral_2d.h5")


@pytest.mark.slow
def test_the_readmes_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """The README's five lines, run as written (in a temporary folder): scroll_cube --quick at the fast
    preset, a minute or two on a loaded machine (its kernels compile unless cached)."""
    text = (ROOT / "README.md").read_text()
    code = re.search(r"### From Python.*?```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) == 5
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:1] == ["25"] and "(40, 13, 13, 3)" in out[0]
    assert (tmp_path / "fields" / "api" / "scroll_cube.h5").is_file()
