"""XDMF sidecars: a 3D record that ParaView (or any XDMF reader) opens directly, without a copy of its
fields.

:func:`write_xdmf` writes, beside ``NAME.h5``:

- ``NAME.xdmf`` (XDMF 2, read by ParaView's and VTK's XDMF readers): one temporal collection per grid
  of the record's fields (``excitation`` on ``/grid``, ``mechanics`` on ``/grid_mech``), one per kind of
  analysis arrays (``electrical analysis``, ``mechanical analysis``: Hilbert phase and amplitude over
  the analysed window; an ``emtaichi analyse`` record of a voltage movie calls its own ``electrical``),
  the filaments of each kind as polylines and the surface singularities as points. A masked record's
  tissue is the node attribute ``tissue`` (1 on it, 0 off it: ParaView's Threshold keeps the tissue),
  and its surface singularities sit on the tissue's top and bottom surfaces (each column's highest and
  lowest tissue node), not on the box's. Every field value is read from ``NAME.h5`` itself through a hyperslab of its
  ``[t, x, y, z]`` dataset.
- ``NAME.xdmf.h5``: what XDMF cannot take from the record as it is. The node positions of each grid
  (XDMF's rectilinear meshes put x fastest, the record stores z fastest, so the grids are written as
  structured meshes with explicit positions, in the record's own order), and the filament and
  singularity tables as plain arrays (XDMF reads no HDF5 compound type): points, line segments with
  frame-local node indices, and one array per column.

Lengths are in the record's units (metres). Only records with 3D grids get sidecars; a 2D record is
already an image stack any HDF5 viewer shows. numpy and h5py only.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import h5py
import numpy as np

log = logging.getLogger(__name__)

__all__ = ["write_xdmf", "xdmf_paths"]

#: analysis tables drawn as polylines (kind, record path) and as points (kind, surface, record path)
_FILAMENTS = (("elec", "analysis/elec/filaments"), ("mech", "analysis/mech/filaments"))
_SURFACES = ("surface_top", "surface_bottom")
_KIND_NAME = {"elec": "electrical", "mech": "mechanical"}


def xdmf_paths(record: os.PathLike | str) -> tuple[Path, Path]:
    """``(NAME.xdmf, NAME.xdmf.h5)`` beside the record ``NAME.h5``."""
    record = Path(record)
    return record.with_suffix(".xdmf"), record.with_suffix(".xdmf.h5")


def _grids(f) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    return {n: tuple(np.asarray(g[a][()], dtype=np.float64) for a in "xyz") for n, g in f.items()
            if isinstance(g, h5py.Group) and n.startswith("grid") and all(a in g for a in "xyz")}


def _points(xyz) -> np.ndarray:
    """Node positions [nx ny nz, 3] in the record's storage order (x slowest, z fastest)."""
    X, Y, Z = np.meshgrid(*xyz, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)


def _number_type(dtype: np.dtype) -> str:
    dtype = np.dtype(dtype)
    if dtype.itemsize == 1:
        kind = "Char" if dtype.kind == "i" else "UChar"
    else:
        kind = {"f": "Float", "i": "Int", "u": "UInt"}[dtype.kind]
    return f'NumberType="{kind}" Precision="{dtype.itemsize}"'


def _hdf_item(file_name: str, path: str, shape, dtype) -> str:
    dims = " ".join(str(int(s)) for s in shape)
    return (f'<DataItem Dimensions="{dims}" {_number_type(dtype)} Format="HDF">'
            f'{escape(file_name)}:/{escape(path.lstrip("/"))}</DataItem>')


def _slab(file_name: str, path: str, full_shape, dtype, start, count) -> str:
    """A hyperslab ``[start : start + count]`` (stride 1) of an HDF5 dataset, shaped ``count`` with the
    axes of length 1 in front dropped."""
    n = len(full_shape)
    out_dims = [int(c) for c in count]
    while len(out_dims) > 1 and out_dims[0] == 1:
        out_dims = out_dims[1:]
    sel = " ".join(map(str, start)) + "  " + " ".join(["1"] * n) + "  " + " ".join(map(str, count))
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{" ".join(map(str, out_dims))}" Type="HyperSlab">'
            f'<DataItem Dimensions="3 {n}" Format="XML">{sel}</DataItem>'
            f'{_hdf_item(file_name, path, full_shape, dtype)}</DataItem>')


def _fields_by_grid(f) -> dict[str, list[tuple[str, object]]]:
    out: dict[str, list] = {}
    if "fields" not in f:
        return out
    for name, ds in f["fields"].items():
        grid = ds.attrs.get("grid", "grid")
        grid = grid.decode() if isinstance(grid, bytes) else str(grid)
        if ds.ndim in (4, 5) and (ds.ndim == 4 or ds.shape[-1] == 3):
            out.setdefault(grid, []).append((name, ds))
    return out


def _kind_names(f) -> dict[str, str]:
    """The words of each analysis kind: ``mech`` is the mechanical signal of a scene's record, but in
    ``emtaichi analyse``'s record of a voltage movie it is an electrical one (its summary's
    ``movie_kind``)."""
    names = dict(_KIND_NAME)
    if str(f.attrs.get("scene", "")) == "analyse" and "summary" in f.attrs:
        import json

        try:
            kind = json.loads(f.attrs["summary"]).get("movie_kind")
        except (ValueError, AttributeError):
            kind = None
        if kind in ("mechanical", "electrical"):
            names["mech"] = kind
            if kind == "electrical":
                names["elec"] = "electrical reference"
    return names


def _analysis_by_kind(f) -> list[tuple[str, str, list[tuple[str, object]]]]:
    """``(kind, grid, [(label, dataset)])`` of the analysis arrays, one entry per kind (electrical,
    mechanical), so a block is named by what it analyses, not by the grid it lies on."""
    names = _kind_names(f)
    out = []
    for kind in ("elec", "mech"):
        items, grid = [], None
        for q in ("phase", "amplitude"):
            path = f"analysis/{kind}/{q}"
            if path in f and f[path].ndim == 4:
                g = f[path].attrs.get("grid", "grid")
                grid = g.decode() if isinstance(g, bytes) else str(g)
                items.append((f"{names[kind]} {q}", f[path]))
        if items:
            out.append((names[kind], grid, items))
    return out


#: the tissue mask of each grid (a user's tissue): exported as a node attribute, 1 on the tissue
_TISSUE = {"grid": "analysis/tissue", "grid_mech": "analysis/tissue_mech"}


def _tissue_of(f, grid: str, dims):
    """The record's tissue mask dataset of ``grid`` (None for the whole box)."""
    path = _TISSUE.get(grid)
    if path is None or path not in f or list(f[path].shape) != list(dims):
        return None
    return f[path]


def _on_tissue_surface(pts, xyz, tissue, top: bool) -> np.ndarray:
    """The z of each point (x, y) on the tissue's top (or bottom) surface: the highest (lowest) tissue
    node of the column nearest to it; the box's face where a column holds no tissue."""
    zs = xyz[2]
    t = np.asarray(tissue[()], bool)
    any_t = t.any(axis=2)
    k = (t.shape[2] - 1 - np.argmax(t[:, :, ::-1], axis=2)) if top else np.argmax(t, axis=2)
    k = np.where(any_t, k, t.shape[2] - 1 if top else 0)

    def nearest(c, v):
        i = np.clip(np.searchsorted(c, v), 1, len(c) - 1)
        return np.where(np.abs(v - c[i - 1]) <= np.abs(c[i] - v), i - 1, i)
    i, j = nearest(xyz[0], pts[:, 0]), nearest(xyz[1], pts[:, 1])
    return zs[k[i, j]]


def _grid_label(grid: str) -> str:
    return {"grid": "excitation", "grid_mech": "mechanics"}.get(grid, grid)


def _structured_collection(name, times, grid, dims, side, record, attrs, frame_of, tissue=None) -> list[str]:
    """A temporal collection of a structured grid whose attributes are hyperslabs of the record (and,
    with ``tissue``, the record's tissue mask as the static node attribute ``tissue``)."""
    npts = int(np.prod(dims))
    geo = _hdf_item(side, f"{grid}/points", (npts, 3), np.float64)
    lines = [f'<Grid Name={quoteattr(name)} GridType="Collection" CollectionType="Temporal">']
    for k, t in enumerate(times):
        lines.append(f'<Grid Name={quoteattr(f"{name} {k}")} GridType="Uniform"><Time Value="{float(t)!r}"/>')
        lines.append(f'<Topology TopologyType="3DSMesh" Dimensions="{" ".join(map(str, dims))}"/>')
        lines.append(f'<Geometry GeometryType="XYZ">{geo}</Geometry>')
        if tissue is not None:   # 1 on the tissue, 0 off it (its nodes are not simulated: threshold it away)
            lines.append(f'<Attribute Name="tissue" AttributeType="Scalar" Center="Node">'
                         f'{_hdf_item(record, tissue.name, tissue.shape, tissue.dtype)}</Attribute>')
        for label, ds in attrs:
            i = frame_of(k, ds)
            if i is None:
                continue
            vector = ds.ndim == 5
            start = [i] + [0] * (ds.ndim - 1)
            count = [1] + list(ds.shape[1:])
            lines.append(f'<Attribute Name={quoteattr(label)} AttributeType="{"Vector" if vector else "Scalar"}" '
                         f'Center="Node">{_slab(record, ds.name, ds.shape, ds.dtype, start, count)}</Attribute>')
        lines.append("</Grid>")
    lines.append("</Grid>")
    return lines


def _table_arrays(tab, top_z: float | None):
    """Positions [n, 3] and scalar columns of a filament or singularity table."""
    z = tab["z"] if "z" in (tab.dtype.names or ()) else np.full(tab.size, top_z, dtype=np.float64)
    pts = np.stack([tab["x"], tab["y"], z], axis=1).astype(np.float64)
    cols = {c: np.asarray(tab[c]) for c in tab.dtype.names
            if c not in ("x", "y", "z", "frame", "point") and tab[c].ndim == 1 and tab[c].dtype.kind in "fiub"}
    cols = {c: (v.astype(np.uint8) if v.dtype.kind == "b" else v) for c, v in cols.items()}
    return pts, cols


def _polydata_collection(name, times, side, group, frames_rows, segments_rows, cols) -> list[str]:
    """A temporal collection of points (``segments_rows`` None: polyvertex) or line segments, read from
    the sidecar's ``group`` by frame."""
    lines = [f'<Grid Name={quoteattr(name)} GridType="Collection" CollectionType="Temporal">']
    n_all = int(frames_rows[-1]) if len(frames_rows) else 0
    for k, t in enumerate(times):
        p0, p1 = int(frames_rows[k]), int(frames_rows[k + 1])
        n = p1 - p0
        if n == 0:   # XDMF readers reject empty data items: a frame with nothing has no grid
            continue
        lines.append(f'<Grid Name={quoteattr(f"{name} {k}")} GridType="Uniform"><Time Value="{float(t)!r}"/>')
        if segments_rows is None:
            lines.append(f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>')
        else:
            s0, s1 = int(segments_rows[k]), int(segments_rows[k + 1])
            n_seg_all = int(segments_rows[-1])
            topo = _slab(side, f"{group}/segments", (n_seg_all, 2), np.int64, [s0, 0], [s1 - s0, 2])
            if s1 == s0:   # a frame of single-point filaments: drawn as points
                lines.append(f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>')
            else:
                lines.append(f'<Topology TopologyType="Polyline" NumberOfElements="{s1 - s0}" '
                             f'NodesPerElement="2">{topo}</Topology>')
        lines.append(f'<Geometry GeometryType="XYZ">'
                     f'{_slab(side, f"{group}/points", (n_all, 3), np.float64, [p0, 0], [n, 3])}</Geometry>')
        for c, v in cols.items():
            lines.append(f'<Attribute Name={quoteattr(c)} AttributeType="Scalar" Center="Node">'
                         f'{_slab(side, f"{group}/{c}", (n_all,), v.dtype, [p0], [n])}</Attribute>')
        lines.append("</Grid>")
    lines.append("</Grid>")
    return lines


def _write_filaments(g, tab, n_frames):
    """Points sorted by (frame, filament, point), frame-local segments between consecutive points of
    one filament (and the closing one of a loop); returns the frame row offsets of points and segments."""
    order = np.lexsort((tab["point"], tab["filament"], tab["frame"]))
    tab = tab[order]
    pts, cols = _table_arrays(tab, None)
    counts = np.bincount(tab["frame"], minlength=n_frames)[:n_frames]
    rows = np.concatenate([[0], np.cumsum(counts)])
    segs, seg_rows = [], [0]
    for k in range(n_frames):
        p0, p1 = rows[k], rows[k + 1]
        fil = tab["filament"][p0:p1]
        local = np.arange(p1 - p0)
        same = fil[1:] == fil[:-1]
        s = np.stack([local[:-1][same], local[1:][same]], axis=1) if p1 - p0 > 1 else np.zeros((0, 2), int)
        if "closed" in tab.dtype.names:   # a loop's last point joins its first
            for fi in np.unique(fil):
                idx = local[fil == fi]
                if idx.size > 2 and bool(tab["closed"][p0 + idx[0]]):
                    s = np.vstack([s, [[idx[-1], idx[0]]]])
        segs.append(s.astype(np.int64))
        seg_rows.append(seg_rows[-1] + len(s))
    g.create_dataset("points", data=pts)
    g.create_dataset("segments", data=np.vstack(segs) if segs else np.zeros((0, 2), np.int64))
    for c, v in cols.items():
        g.create_dataset(c, data=v)
    return rows, np.asarray(seg_rows), cols


def _write_points(g, tab, n_frames, z, surface=None):
    """``surface``: ``(xyz, tissue, top)`` to place each point on the tissue's surface (a mask's)."""
    order = np.argsort(tab["frame"], kind="stable")
    tab = tab[order]
    pts, cols = _table_arrays(tab, z)
    if surface is not None and "z" not in (tab.dtype.names or ()) and pts.shape[0]:
        pts[:, 2] = _on_tissue_surface(pts, *surface)
    counts = np.bincount(tab["frame"], minlength=n_frames)[:n_frames]
    g.create_dataset("points", data=pts)
    for c, v in cols.items():
        g.create_dataset(c, data=v)
    return np.concatenate([[0], np.cumsum(counts)]), cols


def write_xdmf(record: os.PathLike | str, out: os.PathLike | str | None = None) -> tuple[Path, Path] | None:
    """Write the XDMF sidecars of the 3D record ``record`` (``NAME.xdmf`` and ``NAME.xdmf.h5`` beside it,
    or beside ``out``, a ``.xdmf`` path); None for a record without a 3D grid.

    The sidecar's own arrays are written to a temporary name and renamed into place, and the XDMF last,
    so an interrupted call never leaves a sidecar that points at missing data.
    """
    record = Path(record)
    xdmf, side = xdmf_paths(out if out is not None else record)
    with h5py.File(record, "r") as f:
        grids = _grids(f)
        if not grids:
            return None
        times = np.asarray(f["time"][()], dtype=np.float64) if "time" in f else np.zeros(0)
        # the analysed frames (a scene's window); an analyse record's analysis covers its /time
        an_times = (np.asarray(f["analysis/time"][()], dtype=np.float64) if "analysis/time" in f
                    else times if "analysis" in f and times.size else None)
        rel = os.path.relpath(record, xdmf.parent)
        side_rel = os.path.relpath(side, xdmf.parent)
        body: list[str] = []
        tmp = side.with_name(side.name + ".tmp")
        with h5py.File(tmp, "w") as s:
            for name, xyz in grids.items():
                s.create_dataset(f"{name}/points", data=_points(xyz))
            for grid, attrs in _fields_by_grid(f).items():
                if grid not in grids:
                    continue
                dims = [len(a) for a in grids[grid]]
                # a field with fewer frames than /time (a later start) covers its last frames
                body += _structured_collection(
                    _grid_label(grid), times, grid, dims, side_rel, rel, attrs,
                    lambda k, ds: (k - (times.size - ds.shape[0])) if k >= times.size - ds.shape[0] else None,
                    tissue=_tissue_of(f, grid, dims))
            names = _kind_names(f)
            if an_times is not None:
                for kind_name, grid, attrs in _analysis_by_kind(f):
                    if grid not in grids:
                        continue
                    dims = [len(a) for a in grids[grid]]
                    body += _structured_collection(f"{kind_name} analysis", an_times, grid, dims,
                                                   side_rel, rel, attrs, lambda k, ds: k,
                                                   tissue=_tissue_of(f, grid, dims))
                for kind, path in _FILAMENTS:
                    if path in f and f[path].shape[0]:
                        g = s.create_group(f"filaments/{kind}")
                        rows, seg_rows, cols = _write_filaments(g, f[path][()], an_times.size)
                        body += _polydata_collection(f"{names[kind]} filaments", an_times, side_rel,
                                                     g.name.lstrip("/"), rows, seg_rows, cols)
                for kind in ("elec", "mech"):
                    for surf in _SURFACES:
                        path = f"analysis/{kind}/{surf}/singularities"
                        grid = "grid_mech" if kind == "mech" and "grid_mech" in grids else "grid"
                        if path in f and f[path].shape[0] and grid in grids:
                            zs = grids[grid][2]
                            tissue = _tissue_of(f, grid, [len(a) for a in grids[grid]])
                            g = s.create_group(f"singularities/{kind}/{surf}")
                            rows, cols = _write_points(
                                g, f[path][()], an_times.size, zs[-1] if surf == "surface_top" else zs[0],
                                None if tissue is None else (grids[grid], tissue, surf == "surface_top"))
                            label = f"{names[kind]} singularities, {surf.replace('surface_', '')}"
                            body += _polydata_collection(label, an_times, side_rel, g.name.lstrip("/"),
                                                         rows, None, cols)
        os.replace(tmp, side)
    text = ['<?xml version="1.0" ?>', '<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>', '<Xdmf Version="2.0">',
            f'<Domain Name={quoteattr(record.stem)}>'] + body + ["</Domain>", "</Xdmf>", ""]
    tmp = xdmf.with_name(xdmf.name + ".tmp")
    tmp.write_text("\n".join(text))
    os.replace(tmp, xdmf)
    log.info("wrote %s and %s (ParaView: open %s)", xdmf, side, xdmf.name)
    return xdmf, side
