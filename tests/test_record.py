"""The HDF5 record: layout of CONVENTIONS section 7, readable prefix after a failure."""

import json
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from emtaichi.record.hdf5 import RecordWriter, open_record, summarize


def test_layout_and_roundtrip(tmp_path):
    path = tmp_path / "r.h5"
    w = RecordWriter(path, "demo", {"cells": 4})
    w.set_grid(x=np.arange(4.0), y=np.arange(3.0), units="m")
    w.add_field("U", (4, 3), units="1", description="voltage")
    frames = [np.random.default_rng(i).random((4, 3)) for i in range(5)]
    for i, f in enumerate(frames):
        w.append(0.1 * i, U=f)
    table = np.zeros(2, dtype=[("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i1")])
    w.write_table("analysis/mech/singularities", table)
    w.close()
    with open_record(path) as rec:
        assert rec.complete and rec.scene == "demo" and rec.config == {"cells": 4}
        np.testing.assert_allclose(rec.time, 0.1 * np.arange(5))
        assert rec.fields["U"].shape == (5, 4, 3)
        np.testing.assert_allclose(rec.fields["U"][3], frames[3].astype("f4"))
        assert rec.fields["U"].attrs["units"] == "1"
        assert rec["analysis/mech/singularities"].dtype.names == ("frame", "x", "y", "charge")
    assert "fields/U: shape (5, 4, 3)" in summarize(path)


def test_frame_shape_checked(tmp_path):
    w = RecordWriter(tmp_path / "r.h5", "demo", {})
    w.add_field("U", (2, 2), units="1", description="")
    with pytest.raises(ValueError, match="shape"):
        w.append(0.0, U=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="missing"):
        w.append(0.0)
    w.close()


def test_killed_writer_leaves_readable_prefix(tmp_path):
    """A process killed mid-run (no close) still leaves every flushed frame readable."""
    path = tmp_path / "killed.h5"
    code = textwrap.dedent(f"""
        import os, numpy as np
        from emtaichi.record.hdf5 import RecordWriter
        w = RecordWriter({str(path)!r}, "demo", {{}})
        w.add_field("U", (8, 8), units="1", description="")
        for i in range(7):
            w.append(float(i), U=np.full((8, 8), i, dtype="f4"))
        os._exit(1)   # no close, no atexit: as hard as an interrupted run gets short of SIGKILL
    """)
    subprocess.run([sys.executable, "-c", code], check=False)
    with h5py.File(path, "r") as f:
        assert not f.attrs["complete"]
        assert f["fields/U"].shape[0] == 7
        assert f["fields/U"][6, 0, 0] == 6
        assert json.loads(f.attrs["config"]) == {}
