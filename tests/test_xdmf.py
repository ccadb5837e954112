"""XDMF sidecars (emtaichi.record.xdmf): a 3D record that ParaView opens directly.

A synthetic record with known fields (a function of t, x, y, z on a non-uniform grid, a coarser
mechanics grid whose field starts later), filaments (an open one, a closed loop, a frame with none) and
surface singularities. The XDMF is parsed and every HDF5 reference checked against the files (dataset
exists, shape and number type as stated, hyperslab inside it); the grid positions and the field values
a reader gets are the record's. With VTK installed, its XDMF reader loads the file and returns the
record's values at a time step and the filaments' segments.
"""
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from emtaichi.record.hdf5 import RecordWriter
from emtaichi.record.xdmf import write_xdmf

NX, NY, NZ, T = 5, 4, 3, 6
X = np.array([0.0, 1.0, 2.5, 3.0, 4.5]) * 1e-3     # non-uniform: positions must come from the grid
Y = np.arange(NY) * 0.7e-3
Z = np.arange(NZ) * 0.5e-3
TIMES = 0.1 + 0.01 * np.arange(T)
MX, MY, MZ = X[::2], Y[::2], Z[::2]


def _u(t, x, y, z):
    return np.sin(1e3 * x)[:, None, None] + 2e3 * y[None, :, None] + 3e3 * z[None, None, :] + t


FIL_DTYPE = [("frame", "i4"), ("filament", "i4"), ("point", "i4"), ("x", "f8"), ("y", "f8"), ("z", "f8"),
             ("closed", "?"), ("paired", "?")]
SING_DTYPE = [("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i4"), ("paired", "?")]


def _filaments():
    rows = []
    for k in range(3):
        if k == 1:
            continue                                         # frame 1: none
        for p in range(NZ):                                  # an open filament along z
            rows.append((k, 0, p, 1e-3, 1e-3, Z[p], False, True))
        for p, a in enumerate(np.linspace(0, 2 * np.pi, 6, endpoint=False)):   # a closed loop
            rows.append((k, 1, p, 2e-3 + 5e-4 * np.cos(a), 1e-3 + 5e-4 * np.sin(a), 0.5e-3, True, False))
    return np.array(rows, dtype=FIL_DTYPE)


@pytest.fixture
def record(tmp_path):
    path = tmp_path / "box.h5"
    rec = RecordWriter(path, "box", {"t_end": float(TIMES[-1])})
    rec.set_grid(X, Y, Z, units="m")
    rec.set_grid(MX, MY, MZ, units="m", name="grid_mech")
    rec.add_field("U", (NX, NY, NZ), "1", "voltage")
    rec.add_field("E_f", (MX.size, MY.size, MZ.size), "1", "fiber strain", grid="grid_mech")
    for t in TIMES:
        rec.append(float(t), U=_u(t, X, Y, Z), E_f=-_u(t, MX, MY, MZ))
    rec.write_dataset("analysis/time", TIMES[:3], units="s", description="analysed frames")
    rec.write_dataset("analysis/mech/phase", np.zeros((3, MX.size, MY.size, MZ.size), np.float32),
                      units="rad", grid="grid_mech")
    rec.write_table("analysis/mech/filaments", _filaments())
    rec.write_table("analysis/mech/surface_top/singularities",
                    np.array([(0, 1e-3, 1e-3, 1, True), (0, 3e-3, 1e-3, -1, False), (2, 2e-3, 2e-3, 1, True)],
                             dtype=SING_DTYPE))
    rec.close()
    return path


def _items(root):
    return list(root.iter("DataItem"))


def _resolve(xdmf: Path, text: str):
    file_name, path = text.strip().split(":", 1)
    return xdmf.parent / file_name, path


def check_references(xdmf: Path):
    """Every HDF5 reference of ``xdmf`` exists with the shape and number type it states, and every
    hyperslab lies inside its dataset and yields the shape it states; returns the parsed root."""
    root = ET.parse(xdmf).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "2.0"
    n_hdf = 0
    for item in _items(root):
        if item.get("Format") != "HDF":
            continue
        n_hdf += 1
        file, path = _resolve(xdmf, item.text)
        with h5py.File(file, "r") as f:
            assert path in f, item.text
            ds = f[path]
            assert list(ds.shape) == [int(v) for v in item.get("Dimensions").split()], item.text
            kind = {"Float": "f", "Int": "i", "UInt": "u", "UChar": "u", "Char": "i"}[item.get("NumberType")]
            assert ds.dtype.kind == kind and ds.dtype.itemsize == int(item.get("Precision")), item.text
    assert n_hdf > 0
    # every hyperslab lies inside its dataset and yields the shape it states
    for slab in root.iter("DataItem"):
        if slab.get("ItemType") != "HyperSlab":
            continue
        sel, src = list(slab)
        dims = [int(v) for v in src.get("Dimensions").split()]
        start, stride, count = np.array(sel.text.split(), int).reshape(3, len(dims))
        assert np.all(stride == 1) and np.all(start + count <= dims) and np.all(start >= 0)
        stated = [int(v) for v in slab.get("Dimensions").split()]
        assert int(np.prod(stated)) == int(np.prod(count))
    return root


def test_every_reference_exists_with_its_shape_and_type(record):
    xdmf, side = write_xdmf(record)
    assert xdmf == record.with_suffix(".xdmf") and side.name == "box.xdmf.h5"
    root = check_references(xdmf)
    # the collections and their times
    coll = {g.get("Name"): g for g in root.find("Domain") if g.get("CollectionType") == "Temporal"}
    assert set(coll) == {"excitation", "mechanics", "mechanical analysis", "mechanical filaments",
                         "mechanical singularities, top"}
    t_of = lambda g: [float(s.find("Time").get("Value")) for s in g]   # noqa: E731
    assert t_of(coll["excitation"]) == list(TIMES) == t_of(coll["mechanics"])
    assert t_of(coll["mechanical filaments"]) == [TIMES[0], TIMES[2]]        # frame 1 has none
    assert t_of(coll["mechanical singularities, top"]) == [TIMES[0], TIMES[2]]


def _slab_values(xdmf, slab):
    sel, src = list(slab)
    file, path = _resolve(xdmf, src.text)
    start, _, count = np.array(sel.text.split(), int).reshape(3, -1)
    with h5py.File(file, "r") as f:
        return f[path][tuple(slice(a, a + c) for a, c in zip(start, count))]


def test_positions_and_values_are_the_records(record):
    xdmf, side = write_xdmf(record)
    root = ET.parse(xdmf).getroot()
    exc = next(g for g in root.find("Domain") if g.get("Name") == "excitation")
    step = list(exc)[4]
    assert step.find("Topology").get("Dimensions") == f"{NX} {NY} {NZ}"   # the record's order, z fastest
    geo = step.find("Geometry/DataItem")
    file, path = _resolve(xdmf, geo.text)
    with h5py.File(file, "r") as f:
        pts = f[path][()]
    Xg, Yg, Zg = np.meshgrid(X, Y, Z, indexing="ij")
    np.testing.assert_array_equal(pts, np.stack([Xg.ravel(), Yg.ravel(), Zg.ravel()], axis=1))
    u = _slab_values(xdmf, step.find("Attribute[@Name='U']/DataItem"))
    np.testing.assert_allclose(u[0], _u(TIMES[4], X, Y, Z), rtol=1e-6)   # float32 in the record
    # the filaments: the open one gives NZ - 1 segments, the loop of 6 points 6 (it closes)
    fil = next(g for g in root.find("Domain") if g.get("Name") == "mechanical filaments")
    topo = list(fil)[0].find("Topology")
    assert topo.get("TopologyType") == "Polyline" and int(topo.get("NumberOfElements")) == (NZ - 1) + 6
    seg = _slab_values(xdmf, topo.find("DataItem"))
    loop = seg[seg.min(axis=1) >= NZ] - NZ                    # the loop's points follow the open filament's
    assert sorted(map(tuple, np.sort(loop, axis=1))) == sorted(
        [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (0, 5)])


def test_a_2d_record_gets_none(tmp_path):
    rec = RecordWriter(tmp_path / "flat.h5", "flat", {})
    rec.set_grid(X, Y, units="m")
    rec.add_field("U", (NX, NY), "1", "voltage")
    rec.append(0.0, U=np.zeros((NX, NY)))
    rec.close()
    assert write_xdmf(tmp_path / "flat.h5") is None
    assert not (tmp_path / "flat.xdmf").exists()


def test_vtk_reads_the_records_values(record):
    vtk_xdmf = pytest.importorskip("vtkmodules.vtkIOXdmf2")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

    xdmf, _ = write_xdmf(record)
    r = vtk_xdmf.vtkXdmfReader()
    r.SetFileName(str(xdmf))
    r.UpdateInformation()
    steps = r.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    np.testing.assert_allclose(steps, TIMES)
    r.UpdateTimeStep(float(TIMES[2]))
    out = r.GetOutputDataObject(0)
    blocks = {out.GetMetaData(i).Get(out.NAME()): out.GetBlock(i) for i in range(out.GetNumberOfBlocks())}
    exc = blocks["excitation"]
    u = vtk_to_numpy(exc.GetPointData().GetArray("U"))
    np.testing.assert_allclose(u, _u(TIMES[2], X, Y, Z).ravel(), rtol=1e-6)
    pts = vtk_to_numpy(exc.GetPoints().GetData())
    assert pts[:, 0].min() == X[0] and pts[:, 0].max() == pytest.approx(X[-1])
    ef = vtk_to_numpy(blocks["mechanics"].GetPointData().GetArray("E_f"))
    np.testing.assert_allclose(ef, -_u(TIMES[2], MX, MY, MZ).ravel(), rtol=1e-6)
    fil = blocks["mechanical filaments"]
    assert fil.GetNumberOfPoints() == NZ + 6 and fil.GetNumberOfCells() == NZ - 1 + 6
    sing = blocks["mechanical singularities, top"]
    assert sing.GetNumberOfPoints() == 1
    assert vtk_to_numpy(sing.GetPointData().GetArray("charge")).tolist() == [1]


def test_emtaichi_xdmf_writes_them_for_an_existing_record_and_refuses_in_one_line(record, tmp_path, capsys):
    from emtaichi.apps.cli import main

    assert main(["xdmf", str(record)]) == 0
    assert "ParaView: open box.xdmf" in capsys.readouterr().out
    check_references(record.with_suffix(".xdmf"))
    flat = tmp_path / "flat.h5"
    rec = RecordWriter(flat, "flat", {})
    rec.set_grid(X, Y, units="m")
    rec.close()
    import shutil

    shutil.copy(record, tmp_path / "cut.h5")   # a copy whose run did not finish
    with h5py.File(tmp_path / "cut.h5", "a") as f:
        f.attrs["complete"] = False
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    for path, why in ((flat, "has no 3D grid"), (tmp_path / "cut.h5", "incomplete (complete=false)"),
                      (tmp_path / "junk.h5", "not a readable HDF5 record"), (tmp_path / "nope.h5", "must be an existing")):
        assert main(["xdmf", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0], err
        assert not path.with_suffix(".xdmf").exists()


def test_a_masked_records_sidecar_carries_its_tissue_and_places_surface_points_on_it(record, tmp_path):
    """Issue 31, item 15: a masked record's sidecar showed off-tissue nodes as tissue at 0 and its top
    singularities at the box's top z, above a wedge's tissue. With the tissue a wedge (x < 2 nodes all
    layers, beyond them only the lowest two): the excitation block carries the mask as the node
    attribute ``tissue`` (read from the record), and each top singularity sits at the top tissue node of
    its nearest column (z[2] at x = 1 mm, z[0] beyond x = 2 nodes), the box's z where the mask is absent."""
    import shutil

    masked = tmp_path / "wedge.h5"
    shutil.copy(record, masked)
    tissue = np.ones((NX, NY, NZ), np.uint8)
    tissue[2:, :, 2:] = 0                                  # x >= X[2] = 2.5 mm: the lowest two layers
    tissue_mech = np.ones((MX.size, MY.size, MZ.size), np.uint8)
    tissue_mech[1:, :, 1:] = 0                             # x >= MX[1] = 2.5 mm: the lowest layer
    with h5py.File(masked, "a") as f:
        f["analysis/tissue"] = tissue
        f["analysis/tissue_mech"] = tissue_mech
    xdmf, side = write_xdmf(masked)
    root = check_references(xdmf)
    exc = next(g for g in root.find("Domain") if g.get("Name") == "excitation")
    attr = list(exc)[0].find("Attribute[@Name='tissue']/DataItem")
    assert attr.text.endswith(":/analysis/tissue")
    with h5py.File(side) as f:
        z = f["singularities/mech/surface_top/points"][:, 2]
        x = f["singularities/mech/surface_top/points"][:, 0]
    # the three top singularities, frame order: x = 1, 3, 2 mm; nearest mech columns MX = 0, 2.5, 2.5 (2.5 is
    # nearer 3 and, at 2, nearer than 0)
    np.testing.assert_array_equal(x, [1e-3, 3e-3, 2e-3])
    np.testing.assert_array_equal(z, [MZ[-1], MZ[0], MZ[0]])
    write_xdmf(record)
    with h5py.File(record.with_suffix(".xdmf.h5")) as f:   # the box's: the top face
        np.testing.assert_array_equal(f["singularities/mech/surface_top/points"][:, 2], [MZ[-1]] * 3)
    vtk_xdmf = pytest.importorskip("vtkmodules.vtkIOXdmf2")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    r = vtk_xdmf.vtkXdmfReader()
    r.SetFileName(str(xdmf))
    r.UpdateInformation()
    r.UpdateTimeStep(float(TIMES[0]))
    out = r.GetOutputDataObject(0)
    blocks = {out.GetMetaData(i).Get(out.NAME()): out.GetBlock(i) for i in range(out.GetNumberOfBlocks())}
    got = vtk_to_numpy(blocks["excitation"].GetPointData().GetArray("tissue"))
    np.testing.assert_array_equal(got, tissue.ravel())
    got = vtk_to_numpy(blocks["mechanics"].GetPointData().GetArray("tissue"))
    np.testing.assert_array_equal(got, tissue_mech.ravel())
