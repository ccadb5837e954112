"""The HDF5 record: the layout of docs/model.md ("Records"), readable prefix after a failure."""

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
    """A process killed mid-run (no close) still leaves every flushed frame readable.

    The frame being compressed when the process dies (at most the last one) may be missing.
    """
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
        n = f["fields/U"].shape[0]
        assert n in (6, 7) and f["time"].shape[0] == n
        np.testing.assert_array_equal(f["fields/U"][:, 0, 0], np.arange(n))
        assert json.loads(f.attrs["config"]) == {}


def test_second_grid_names_each_fields_grid(tmp_path):
    """A coarser mechanics lattice: /grid_mech/x,y,z beside /grid, each field names its grid."""
    path = tmp_path / "two.h5"
    w = RecordWriter(path, "demo", {})
    xe, xm = np.arange(6) * 0.5e-3, np.arange(3) * 1.0e-3
    w.set_grid(x=xe, y=xe, z=xe[:4], units="m")
    w.set_grid(x=xm, y=xm, z=xm[:2], units="m", name="grid_mech")
    w.add_field("U", (6, 6, 4), units="1", description="voltage")
    w.add_field("E_f", (3, 3, 2), units="1", description="fiber strain", grid="grid_mech")
    w.append(0.0, U=np.zeros((6, 6, 4)), E_f=np.ones((3, 3, 2)))
    w.close()
    with h5py.File(path, "r") as f:   # plain h5py sees the layout
        np.testing.assert_array_equal(f["grid_mech/x"][()], xm)
        np.testing.assert_array_equal(f["grid/z"][()], xe[:4])
        assert f["fields/U"].attrs["grid"] == "grid" and f["fields/E_f"].attrs["grid"] == "grid_mech"
        assert f["fields/U"].attrs["axis_order"] == "t,x,y,z"
    with open_record(path) as rec:
        for name in ("U", "E_f"):
            g = rec.grid_of(name)
            assert tuple(g[k].size for k in ("x", "y", "z")) == rec.fields[name].shape[1:]
        np.testing.assert_array_equal(rec.grids["grid_mech"]["y"], xm)
    text = summarize(path)
    assert "grid_mech/x: 3 points" in text and "on /grid_mech" in text
    with pytest.raises(ValueError, match="grid"):
        RecordWriter(tmp_path / "bad.h5", "demo", {}).add_field("U", (2,), "1", "", grid="mech")


def test_fields_chunked_per_frame_compressed_and_labelled(tmp_path):
    path = tmp_path / "c.h5"
    w = RecordWriter(path, "demo", {})
    w.set_grid(x=np.arange(64.0), units="m")
    w.add_field("U", (64,), units="1", description="1D")
    w.add_field("S", (32, 32), units="Pa", description="2D")
    smooth = np.sin(np.linspace(0, 3, 32 * 32)).reshape(32, 32).astype("f4")
    for i in range(4):
        w.append(float(i), U=np.full(64, float(i)), S=smooth * i)
    w.close()
    with h5py.File(path, "r") as f:
        for name, order in (("U", "t,x"), ("S", "t,x,y")):
            ds = f["fields/" + name]
            assert ds.chunks == (1,) + ds.shape[1:] and ds.compression == "gzip"
            assert ds.attrs["axis_order"] == order
        np.testing.assert_array_equal(f["fields/S"][3], smooth * 3)   # lossless
        assert f["fields/S"].id.get_storage_size() < f["fields/S"].nbytes


@pytest.mark.parametrize("compression", [None, "lzf", ("gzip", 1, True), ("gzip", 6, False)])
def test_filters_read_back_bit_exact_by_plain_h5py(tmp_path, compression):
    """The worker-thread deflate writes chunks HDF5's own filters decode (gzip), like HDF5's path."""
    path = tmp_path / "f.h5"
    rng = np.random.default_rng(1)
    frames = [(rng.standard_normal((17, 9, 3)) * 10.0 ** rng.integers(-8, 2)).astype("f4")
              for _ in range(5)]
    w = RecordWriter(path, "demo", {}, compression=compression)
    w.add_field("U", (17, 9, 3), units="1", description="")
    w.add_field("n", (4,), units="1", description="", dtype="i8")
    for i, f in enumerate(frames):
        w.append(float(i), U=f, n=np.arange(4) * i)
    w.write_dataset("analysis/phase", np.stack(frames), units="rad")   # a whole array, same filter
    w.close()
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["fields/U"][()], np.stack(frames))
        np.testing.assert_array_equal(f["analysis/phase"][()], np.stack(frames))
        np.testing.assert_array_equal(f["fields/n"][4], np.arange(4) * 4)
        assert f["fields/U"].compression == (compression if isinstance(compression, str) or
                                             compression is None else compression[0])


def test_every_dataset_has_units(tmp_path):
    path = tmp_path / "u.h5"
    w = RecordWriter(path, "demo", {})
    w.set_grid(x=np.arange(3.0), y=np.arange(3.0), units="lambda_s")
    table = np.zeros(2, dtype=[("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i1"),
                               ("E", "f8")])
    w.write_table("analysis/t", table, units={"E": "Pa"})
    w.write_table("analysis/unlabelled", np.zeros(1, dtype=[("q", "f8")]))
    w.write_dataset("analysis/a", np.zeros(3), units="s")
    w.close()
    with h5py.File(path, "r") as f:
        assert json.loads(f["analysis/t"].attrs["units"]) == {
            "frame": "1", "x": "lambda_s", "y": "lambda_s", "charge": "1", "E": "Pa"}
        # a column without units is marked, never silently unitless
        assert json.loads(f["analysis/unlabelled"].attrs["units"]) == {"q": "unknown"}
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert names and all("units" in f[n].attrs for n in names), names


def test_info_refuses_foreign_hdf5(tmp_path):
    from emtaichi.record.hdf5 import NotARecordError

    path = tmp_path / "foreign.h5"
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(NotARecordError, match="not an emtaichi record"):
        open_record(path)
