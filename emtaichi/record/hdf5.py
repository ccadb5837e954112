"""HDF5 record of truth (layout: docs/model.md, "Records").

Layout::

    /                 attrs: emtaichi_version, scene, config (JSON), complete (bool), summary (JSON: the
                      run's own copy of NAME.json, so a summary file beside the record is never taken
                      for its own)
    /grid/x, y, z     1D coordinates of the field samples (attr ``units``)
    /grid_mech/x,...  a second grid where a scene has one (e.g. a coarser mechanics lattice)
    /time             sample times, shape (T,) (attr ``units``)
    /fields/NAME      shape (T, nx[, ny[, nz]]), attrs ``units``, ``description``, ``axis_order``
                      (``"t,x,y"``), ``grid`` (the group holding its coordinates, ``"grid"`` by default)
    /analysis/...     datasets and compound tables written by the analysis layer, each with ``units``
                      (for a table: a JSON object, column -> unit)

Fields are resizable along time, chunked one frame per chunk and compressed (gzip level 1 with the
byte-shuffle filter by default: standard HDF5 filters, so plain h5py and any HDF5 tool read them), and
appended frame by frame; the file is flushed after every frame, so a run that fails or is interrupted
leaves a readable prefix with ``complete = False``. ``complete`` becomes true only in
:meth:`RecordWriter.close` after a clean run.
"""

from __future__ import annotations

import json
import logging
import os
import re
import zlib
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from emtaichi import __version__

log = logging.getLogger(__name__)

__all__ = ["RecordWriter", "Record", "open_record", "summarize", "NotARecordError",
           "DEFAULT_COMPRESSION", "COLUMN_UNITS"]

#: Default filter of fields and large analysis arrays: ``(compression, level, shuffle)``. gzip level 1
#: with the byte shuffle was measured on the default scene's record (docs/model.md, "Records"):
#: higher gzip levels compress these float32 fields only a little more and write several times slower;
#: lzf is faster but the file is larger.
DEFAULT_COMPRESSION = ("gzip", 1, True)

#: Units of the table columns every analysis table uses; ``x, y, z`` take the units of ``/grid``.
COLUMN_UNITS = {"frame": "1", "charge": "1", "paired": "1", "score": "1", "score_r": "1",
                "pred_seed": "1", "pred_r": "1", "filament": "1", "point": "1", "closed": "1"}

_GRID_NAME = re.compile(r"^grid(_[A-Za-z0-9]+)?$")


class NotARecordError(OSError):
    """The file is HDF5 but was not written by emtaichi (no ``scene``/``emtaichi_version``)."""


def _filter_kwargs(compression) -> dict[str, Any]:
    """h5py keyword arguments of ``compression``: None, "gzip", "lzf", or ``(name, level, shuffle)``."""
    if compression is None:
        return {}
    if isinstance(compression, str):
        compression = (compression, None, True)
    name, level, shuffle = compression
    if name not in ("gzip", "lzf"):
        raise ValueError(f"compression must be None, 'gzip' or 'lzf', got {name!r}")
    kw: dict[str, Any] = {"compression": name, "shuffle": bool(shuffle)}
    if name == "gzip":
        kw["compression_opts"] = 4 if level is None else int(level)
    return kw


def _deflate_chunk(arr: np.ndarray, level: int, shuffle: bool) -> bytes:
    """One chunk through HDF5's shuffle and deflate filters, as HDF5 would apply them."""
    data = arr.view(np.uint8).reshape(-1, arr.dtype.itemsize)
    raw = np.ascontiguousarray(data.T).tobytes() if shuffle and arr.dtype.itemsize > 1 else arr.tobytes()
    return zlib.compress(raw, int(level))


class RecordWriter:
    """Writes one scene's record.

    Parameters
    ----------
    path : path-like
        Output file; an existing file of that name is replaced.
    scene : str
        Scene name (root attribute ``scene``).
    config : mapping
        The full resolved configuration (stored as JSON in the root attribute ``config``).
    flush_every : int
        Flush after this many frames (1: every frame).
    compression : None, str or tuple
        Filter of the fields and of large analysis arrays: None (uncompressed), ``"gzip"``, ``"lzf"``
        or ``(name, gzip level, shuffle)``; ``"default"``: :data:`DEFAULT_COMPRESSION` at the time of the
        call.
    """

    def __init__(self, path: os.PathLike | str, scene: str, config: Mapping[str, Any],
                 flush_every: int = 1, compression="default") -> None:
        self.path = Path(path)
        self._filters = _filter_kwargs(DEFAULT_COMPRESSION if compression == "default" else compression)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, "w")
        self._file.attrs["emtaichi_version"] = __version__
        self._file.attrs["scene"] = scene
        self._file.attrs["config"] = json.dumps(dict(config), sort_keys=True, default=str)
        self._file.attrs["complete"] = False
        self._fields: dict[str, h5py.Dataset] = {}
        self._time = self._file.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8",
                                               chunks=(1024,))
        self._time.attrs["units"] = "s"
        self._time.attrs["description"] = "sample time of each frame of /fields"
        self._frames = 0
        self._flush_every = max(1, int(flush_every))
        self._redeclare: set[str] = set()
        self._start()
        self._file.flush()

    def _start(self) -> None:
        self._pending = None
        # gzip chunks are deflated by worker threads (see append); other filters go through HDF5
        self._pool = None
        if self._filters.get("compression") == "gzip":
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                                            thread_name_prefix="emtaichi-record")

    @classmethod
    def reopen(cls, path: os.PathLike | str, layout: Mapping[str, Any], flush_every: int = 1) -> "RecordWriter":
        """Reopen a stopped run's record to continue it (``--resume``) as it was when ``layout`` was
        taken (:meth:`layout`, saved in the checkpoint): datasets created since are deleted,
        time series written since are cut back to their length then. ``complete`` stays false.

        The fields keep their filters; the scene declares its grids and fields again as in a new run
        (:meth:`add_field` then returns the existing dataset when it matches).

        Raises
        ------
        ValueError
            When a dataset of ``layout`` is missing or shorter than ``layout`` says (a record that does
            not belong to the checkpoint).
        """
        self = cls.__new__(cls)
        self.path = Path(path)
        self._file = h5py.File(self.path, "r+")
        f = self._file
        names: list[str] = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for name, shape in layout.items():
            if name not in f:
                raise ValueError(f"the record {self.path} has no dataset {name} that the checkpoint counts")
            have = f[name].shape
            if shape and have and have[0] < int(shape[0]):
                raise ValueError(f"the record's {name} holds {f[name].shape[0]} rows, the checkpoint "
                                 f"counts {shape[0]}")
        for name in names:
            if name not in layout:
                del f[name]
            elif f[name].maxshape[:1] == (None,) and f[name].shape[0] > int(layout[name][0]):
                f[name].resize(int(layout[name][0]), axis=0)
        f.attrs["complete"] = False
        if "summary" in f.attrs:   # the stopped run's; the continued run writes its own at its end
            del f.attrs["summary"]
        self._time = f["time"]
        self._fields = dict(f["fields"].items()) if "fields" in f else {}
        self._redeclare = set(self._fields)
        self._frames = int(self._time.shape[0])
        ds = next(iter(self._fields.values()), None)
        self._filters = (_filter_kwargs((ds.compression, ds.compression_opts, ds.shuffle))
                         if ds is not None and ds.compression else {})
        self._flush_every = max(1, int(flush_every))
        self._start()
        f.flush()
        log.info("record %s reopened at %d frames", self.path, self._frames)
        return self

    def layout(self) -> dict[str, list[int]]:
        """``{dataset path: shape}`` of every dataset now (for :meth:`reopen`); pending frames are
        written first."""
        self._write_pending()
        out: dict[str, list[int]] = {}
        self._file.visititems(lambda n, o: out.__setitem__(n, list(o.shape))
                              if isinstance(o, h5py.Dataset) else None)
        return out

    # -- layout -----------------------------------------------------------------------------------
    @property
    def file(self) -> h5py.File:
        return self._file

    @property
    def frames(self) -> int:
        """Number of frames appended so far."""
        return self._frames

    def set_time_units(self, units: str) -> None:
        """Units of ``/time`` (``"s"`` by default; ``"T"`` for periods of a dimensionless scene)."""
        self._time.attrs["units"] = units

    def set_grid(self, x=None, y=None, z=None, units: str = "m", name: str = "grid") -> None:
        """Store the 1D sample coordinates of the fields (``/NAME/x`` etc.).

        Parameters
        ----------
        x, y, z : array-like, optional
            Coordinates along each axis (the field's axes after time, in order).
        units : str
            Units of the coordinates (``"m"``, or ``"lambda_s"`` for the dimensionless 2D scenes).
        name : str
            The group: ``"grid"`` (default, the grid of every field that names no other) or
            ``"grid_SUFFIX"``, e.g. ``"grid_mech"`` for a mechanics lattice coarser than the
            excitation lattice; a field on it says so with ``add_field(..., grid="grid_mech")``.
        """
        if not isinstance(name, str) or not _GRID_NAME.match(name):
            raise ValueError(f"grid name must be 'grid' or 'grid_SUFFIX' (letters, digits), got {name!r}")
        grp = self._file.require_group(name)
        for axis, arr in (("x", x), ("y", y), ("z", z)):
            if arr is None:
                continue
            if axis in grp:
                del grp[axis]
            ds = grp.create_dataset(axis, data=np.asarray(arr, dtype=np.float64))
            ds.attrs["units"] = units
            ds.attrs["description"] = f"sample coordinates along {axis}"
        self._file.flush()

    def add_field(self, name: str, shape: tuple[int, ...], units: str, description: str,
                  dtype: str = "f4", grid: str = "grid") -> h5py.Dataset:
        """Declare a time-dependent field ``/fields/NAME`` of spatial ``shape``.

        The dataset has shape ``(T,) + shape`` (axis order ``t, x[, y[, z]]``, written in its
        ``axis_order`` attribute), one chunk per frame, and names the group of its sample coordinates
        in its ``grid`` attribute (``"grid"`` or e.g. ``"grid_mech"``, see :meth:`set_grid`).
        """
        if name in self._redeclare:   # a reopened record: the scene declares its fields again
            ds = self._fields[name]
            if (ds.shape[1:], ds.dtype, ds.attrs.get("grid")) != (tuple(int(s) for s in shape),
                                                                   np.dtype(dtype), grid):
                raise ValueError(f"field {name!r} of the reopened record has shape {ds.shape[1:]}, "
                                 f"{ds.dtype}, grid {ds.attrs.get('grid')}; declared {tuple(shape)}, "
                                 f"{dtype}, {grid}")
            self._redeclare.discard(name)
            return ds
        if name in self._fields:
            raise ValueError(f"field {name!r} already declared")
        if self._frames:
            raise ValueError(f"field {name!r} declared after {self._frames} frames were written")
        if not isinstance(grid, str) or not _GRID_NAME.match(grid):
            raise ValueError(f"grid must be 'grid' or 'grid_SUFFIX', got {grid!r}")
        shape = tuple(int(s) for s in shape)
        if not 1 <= len(shape) <= 3:
            raise ValueError(f"field {name!r}: spatial shape must have 1 to 3 axes, got {shape}")
        grp = self._file.require_group("fields")
        chunks = (1,) + shape
        ds = grp.create_dataset(name, shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype,
                                chunks=chunks, **self._filters)
        ds.attrs["units"] = units
        ds.attrs["description"] = description
        ds.attrs["axis_order"] = ",".join(("t", "x", "y", "z")[: 1 + len(shape)])
        ds.attrs["grid"] = grid
        self._fields[name] = ds
        return ds

    # -- frames -----------------------------------------------------------------------------------
    def append(self, t: float, **fields: np.ndarray) -> None:
        """Append one frame: the time and every declared field (all must be given).

        With gzip compression the frame's chunks are shuffled and deflated in worker threads (zlib
        releases the GIL) and written, already filtered, at the next append, flush or close, so
        compression overlaps the scene's next frame instead of stalling it. The file holds a standard
        gzip + shuffle dataset either way.
        """
        missing = set(self._fields) - set(fields)
        unknown = set(fields) - set(self._fields)
        if missing or unknown:
            raise ValueError(f"frame fields mismatch: missing {sorted(missing)}, undeclared {sorted(unknown)}")
        arrays = {}
        for name, arr in fields.items():
            ds = self._fields[name]
            arr = np.ascontiguousarray(arr, dtype=ds.dtype)
            if arr.shape != ds.shape[1:]:
                raise ValueError(f"field {name!r} has shape {np.shape(arr)}, declared {ds.shape[1:]}")
            arrays[name] = arr
        n = self._frames
        self._frames = n + 1
        if self._pool is None:
            self._write_frame(n, float(t), arrays)
        else:
            self._write_pending()
            level = self._filters.get("compression_opts", 4)
            shuffle = self._filters.get("shuffle", False)
            futures = {name: self._pool.submit(_deflate_chunk, arr, level, shuffle)
                       for name, arr in arrays.items()}
            self._pending = (n, float(t), futures)

    def _write_frame(self, n: int, t: float, chunks: Mapping[str, Any], direct: bool = False) -> None:
        for name, data in chunks.items():
            ds = self._fields[name]
            ds.resize(n + 1, axis=0)
            if direct:
                ds.id.write_direct_chunk((n,) + (0,) * (ds.ndim - 1), data)
            else:
                ds[n] = data
        self._time.resize(n + 1, axis=0)
        self._time[n] = t
        if (n + 1) % self._flush_every == 0:
            self._file.flush()

    def _write_pending(self) -> None:
        if self._pending is None:
            return
        n, t, futures = self._pending
        self._pending = None
        self._write_frame(n, t, {name: f.result() for name, f in futures.items()}, direct=True)

    # -- analysis and other datasets ----------------------------------------------------------------
    def write_dataset(self, path: str, data, units: str | None = None, description: str = "",
                      **attrs: Any) -> h5py.Dataset:
        """Write (or replace) a whole dataset at ``path`` (e.g. ``analysis/mech/phase``).

        ``units`` is required in spirit: every dataset of a record says its units (``"1"`` for a
        dimensionless number, ``"rad"``, ``"s"``...); one written without is logged as a warning and
        marked ``"unknown"``. Arrays of 3 or more axes are chunked one leading index per chunk and
        compressed like the fields.
        """
        if path in self._file:
            del self._file[path]
        data = np.asarray(data)
        if data.ndim >= 3 and data.size > 4096 and data.dtype.names is None:
            ds = self._file.create_dataset(path, shape=data.shape, dtype=data.dtype,
                                           chunks=(1,) + data.shape[1:], **self._filters)
            if self._pool is not None:   # deflate the chunks in the worker threads, as for frames
                level = self._filters.get("compression_opts", 4)
                shuffle = self._filters.get("shuffle", False)
                chunks = self._pool.map(lambda a: _deflate_chunk(np.ascontiguousarray(a), level, shuffle),
                                        data)
                for i, chunk in enumerate(chunks):
                    ds.id.write_direct_chunk((i,) + (0,) * (data.ndim - 1), chunk)
            else:
                ds[...] = data
        else:
            ds = self._file.create_dataset(path, data=data)
        if not units:
            log.warning("record %s: dataset %s written without units", self.path.name, path)
            units = "unknown"
        ds.attrs["units"] = units
        if description:
            ds.attrs["description"] = description
        for k, v in attrs.items():
            ds.attrs[k] = v
        self._file.flush()
        return ds

    def _grid_units(self) -> str:
        g = self._file.get("grid")
        if g is not None:
            for axis in ("x", "y", "z"):
                if axis in g:
                    return str(g[axis].attrs.get("units", "m"))
        return "m"

    def write_table(self, path: str, table: np.ndarray, description: str = "",
                    units: Mapping[str, str] | None = None, **attrs: Any) -> h5py.Dataset:
        """Write a compound (structured) table, one row per item with named columns.

        ``units`` maps column names to units; columns named in :data:`COLUMN_UNITS` need none, and
        ``x, y, z`` default to the units of ``/grid``. The ``units`` attribute of the dataset is the
        JSON object ``{column: unit}`` covering every column.
        """
        table = np.asarray(table)
        if table.dtype.names is None:
            raise ValueError("write_table needs a structured array with named columns")
        return self.write_dataset(path, table, units=self._table_units(path, table, units),
                                  description=description, **attrs)

    def _table_units(self, path: str, table: np.ndarray, units: Mapping[str, str] | None) -> str:
        given = dict(units or {})
        grid_units = self._grid_units()
        col_units = {}
        for col in table.dtype.names:
            if col in given:
                col_units[col] = given[col]
            elif col in COLUMN_UNITS:
                col_units[col] = COLUMN_UNITS[col]
            elif col in ("x", "y", "z"):
                col_units[col] = grid_units
            else:
                log.warning("record %s: table %s column %r written without units", self.path.name,
                            path, col)
                col_units[col] = "unknown"
        return json.dumps(col_units)

    def write_frames(self, path: str, first: int, data, units: str, description: str = "") -> h5py.Dataset:
        """Write frames ``first, first + 1, ...`` of a growing array at ``path`` (streamed analysis).

        The dataset is created on first use, resizable along its first axis (time), chunked per frame
        and compressed like the fields; frames may arrive in any order and several times.
        """
        data = np.asarray(data)
        if path not in self._file:
            ds = self._file.create_dataset(path, shape=(0,) + data.shape[1:], maxshape=(None,) + data.shape[1:],
                                           dtype=data.dtype, chunks=(1,) + data.shape[1:], **self._filters)
            ds.attrs["units"] = units or "unknown"
            if description:
                ds.attrs["description"] = description
            ds.attrs["axis_order"] = ",".join(("t", "x", "y", "z")[: data.ndim])
        ds = self._file[path]
        stop = int(first) + data.shape[0]
        if stop > ds.shape[0]:
            ds.resize(stop, axis=0)
        ds[int(first):stop] = data
        self._file.flush()
        return ds

    def append_rows(self, path: str, table: np.ndarray, description: str = "",
                    units: Mapping[str, str] | None = None) -> h5py.Dataset:
        """Append rows to a growing compound table at ``path`` (created on first use, units as in
        :meth:`write_table`)."""
        table = np.asarray(table)
        if table.dtype.names is None:
            raise ValueError("append_rows needs a structured array with named columns")
        if path not in self._file:
            ds = self._file.create_dataset(path, shape=(0,), maxshape=(None,), dtype=table.dtype,
                                           chunks=(max(1, min(4096, 65536 // max(1, table.dtype.itemsize))),))
            ds.attrs["units"] = self._table_units(path, table, units)
            if description:
                ds.attrs["description"] = description
        ds = self._file[path]
        n = ds.shape[0]
        ds.resize(n + table.shape[0], axis=0)
        ds[n:] = table
        self._file.flush()
        return ds

    def set_attrs(self, path: str = "/", **attrs: Any) -> None:
        obj = self._file[path] if path != "/" else self._file
        for k, v in attrs.items():
            obj.attrs[k] = v

    def set_summary(self, summary: Mapping[str, Any]) -> bool:
        """Keep the run's summary (what ``NAME.json`` holds) in the record's ``summary`` attribute, so
        the record carries its own figures and ``emtaichi plot`` never draws those of a ``NAME.json``
        of another run beside it. Returns False (one warning) where this HDF5 library cannot store an
        attribute that large; readers then fall back on ``NAME.json`` and check it belongs."""
        from emtaichi.record.meta import json_text

        if not self._file.id.valid:
            return False
        text = json_text(summary, indent=None)
        try:
            self._file.attrs["summary"] = text
        except (OSError, RuntimeError, ValueError) as exc:   # HDF5 < 1.8 dense attributes: 64 KB
            log.warning("record %s: its summary (%d bytes) cannot be kept in the record (%s); NAME.json "
                        "beside it is its only copy", self.path.name, len(text), exc)
            return False
        return True

    def flush(self) -> None:
        if self._file.id.valid:
            self._write_pending()
            self._file.flush()

    def close(self, complete: bool = True) -> None:
        """Close the file; ``complete`` is set true only here, after a clean run."""
        if not self._file.id.valid:
            return
        try:
            self._write_pending()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
        self._file.attrs["complete"] = bool(complete)
        n_datasets = 0
        if not self._frames:   # an analysis record (emtaichi analyse) has datasets but no field frames
            found = []
            self._file.visititems(lambda name, obj: found.append(name) if isinstance(obj, h5py.Dataset) else None)
            n_datasets = len(found)
        self._file.flush()
        self._file.close()
        if self._frames or not n_datasets:
            log.info("record %s closed (complete=%s, %d frames)", self.path, complete, self._frames)
        else:
            log.info("record %s closed (complete=%s, %d datasets)", self.path, complete, n_datasets)


class _Fields(dict):
    """The record's fields by name; a missing one is a KeyError that lists those there are."""

    def __missing__(self, name):
        raise KeyError(f"the record has no field {name!r} (its fields: {', '.join(self) or 'none'})")


class Record:
    """A read-only view of a record (use :func:`open_record`).

    Attributes
    ----------
    time : ndarray
    grid : dict of ndarray
        The coordinates in ``/grid``.
    grids : dict of dict of ndarray
        Every grid group (``"grid"``, ``"grid_mech"``...) by name.
    fields : dict of h5py.Dataset (sliced lazily)
    config : dict
    complete : bool
    attrs : dict of the root attributes

    Raises
    ------
    NotARecordError
        When the file is HDF5 but has no ``scene`` and ``emtaichi_version`` root attributes.
    """

    def __init__(self, path: os.PathLike | str) -> None:
        self.path = Path(path)
        self.file = h5py.File(self.path, "r")
        self.attrs = dict(self.file.attrs)
        if "scene" not in self.attrs or "emtaichi_version" not in self.attrs:
            self.file.close()
            raise NotARecordError(f"{self.path} is an HDF5 file but not an emtaichi record "
                                  "(no 'scene' and 'emtaichi_version' root attributes)")
        self.config = json.loads(self.attrs.get("config", "{}"))
        self.complete = bool(self.attrs.get("complete", False))
        self.scene = str(self.attrs.get("scene", ""))
        self.time = self.file["time"][()] if "time" in self.file else np.zeros(0)
        self.grids = {name: {k: v[()] for k, v in grp.items()} for name, grp in self.file.items()
                      if isinstance(grp, h5py.Group) and _GRID_NAME.match(name)}
        self.grid = self.grids.get("grid", {})
        self.fields = _Fields(self.file["fields"].items() if "fields" in self.file else ())

    @property
    def summary(self) -> dict | None:
        """The run's summary kept in the record (:meth:`RecordWriter.set_summary`), or None for a record
        written before records kept it (or whose summary was too large to keep)."""
        text = self.attrs.get("summary")
        if text is None:
            return None
        data = json.loads(text.decode() if isinstance(text, bytes) else str(text))
        if not isinstance(data, dict):
            raise ValueError("its summary attribute is not a JSON object")
        return data

    def summary_or_file(self) -> tuple[dict, str]:
        """The run's summary and where it was read: the record's own (``"the record"``), else the
        ``NAME.json`` beside it when it describes this record (its scene, config and complete agree),
        else ``{}`` when there is none.

        Raises
        ------
        ValueError
            When the summary file is damaged or describes another run (files of two runs side by side):
            a figure drawn from it would show another run's numbers.
        """
        own = self.summary
        if own is not None:
            return own, "the record"
        js = self.path.with_suffix(".json")
        if not js.is_file():
            return {}, ""
        try:
            data = json.loads(js.read_text())
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            raise ValueError(f"the run's summary {js} is damaged ({exc})") from None
        bad = summary_mismatch(data, self)
        if bad:
            raise ValueError(f"{js.name} does not describe {self.path.name}: its {', '.join(bad)} differ(s) "
                             "from the record's (files of two runs side by side?)")
        return data, js.name

    def grid_of(self, field: str) -> dict[str, np.ndarray]:
        """The sample coordinates of a field (its ``grid`` attribute; ``/grid`` when it has none)."""
        name = str(self.fields[field].attrs.get("grid", "grid"))
        return self.grids.get(name, {})

    def __getitem__(self, path: str):
        if path not in self.file:   # h5py's message names an HDF5 object lookup, not the record
            raise KeyError(f"the record {self.path.name} has no {path!r}")
        return self.file[path]

    def __contains__(self, path: str) -> bool:
        return path in self.file

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> "Record":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_record(path: os.PathLike | str) -> Record:
    """Open a record for reading (:class:`NotARecordError` for an HDF5 file emtaichi did not write)."""
    return Record(path)


def summary_mismatch(data: Mapping[str, Any], rec: "Record") -> list[str]:
    """What of a summary ``data`` (scene, complete, config) disagrees with the record ``rec``."""
    return [what for what, differ in (
        ("scene", "scene" in data and data["scene"] != rec.scene),
        ("complete", "complete" in data and bool(data["complete"]) != rec.complete),
        ("config", "config" in data and data["config"] != rec.config)) if differ]


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        if len(v) > 8:
            return "[" + ", ".join(_fmt_value(x) for x in v[:8]) + f", ... ({len(v)} values)]"
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    return str(v)


def _summarize_sweep(rec) -> str:
    """``emtaichi info`` of a sweep table (``sweep.h5`` of ``emtaichi sweep``): its points by status,
    the swept parameters and the summary columns."""
    f = rec.file
    status = [s.decode() if isinstance(s, bytes) else str(s) for s in f["status"][()]]
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    axes = json.loads(f.attrs["axes"]) if "axes" in f.attrs else []
    lines = [f"{rec.path}: sweep of scene {rec.scene!r}, emtaichi {rec.attrs.get('emtaichi_version')}, "
             f"complete={bool(f.attrs.get('complete', False))}",
             f"  points: {len(status)} (" + ", ".join(f"{n} {s}" for s, n in counts.items()) + ")",
             f"  swept: {', '.join(axes) or '(none)'} ({f.attrs.get('mode', '')}"
             f"{', quick' if f.attrs.get('quick') else ''})"]
    for g in ("param", "summary"):
        if g in f:
            names = sorted(f[g])
            lines.append(f"  {g}: {len(names)} columns: " + ", ".join(names[:12])
                         + (f", ... ({len(names) - 12} more)" if len(names) > 12 else ""))
    return "\n".join(lines)


def summarize(path: os.PathLike | str, with_summary: bool = True) -> str:
    """A human-readable summary of a record (used by ``emtaichi info``).

    Lists the root attributes, time, every grid, every dataset with shape, units and description, the
    configuration and, when ``with_summary`` and the run's ``NAME.json`` lies beside the record, the
    figures the scene measured.
    """
    lines = []
    path = Path(path)
    with open_record(path) as rec:
        if rec.attrs.get("kind") == "sweep":
            return _summarize_sweep(rec)
        lines.append(f"{rec.path}: scene {rec.scene!r}, emtaichi {rec.attrs.get('emtaichi_version')}, "
                     f"complete={rec.complete}")
        t = rec.time
        if t.size:
            lines.append(f"  time: {t.size} samples, {t[0]:.6g} .. {t[-1]:.6g} "
                         f"{rec.file['time'].attrs.get('units', '')}")
        for gname, grid in rec.grids.items():
            for k, v in grid.items():
                if v.size:
                    lines.append(f"  {gname}/{k}: {v.size} points, {v[0]:.6g} .. {v[-1]:.6g} "
                                 f"{rec.file[gname][k].attrs.get('units', '')}")

        def visit(name, obj):
            if not isinstance(obj, h5py.Dataset) or name == "time" or name.split("/")[0] in rec.grids:
                return
            units = obj.attrs.get("units", "")
            desc = obj.attrs.get("description", "")
            if obj.dtype.names:
                what = f"table, {obj.shape[0]} rows, columns {', '.join(obj.dtype.names)}"
            else:
                what = f"shape {obj.shape} {obj.dtype}"
                if "axis_order" in obj.attrs:
                    what += f" ({obj.attrs['axis_order']}"
                    what += f" on /{obj.attrs['grid']})" if "grid" in obj.attrs else ")"
            if obj.dtype.names:   # the per-column units are in the attribute; the line stays short
                units = ""
            lines.append(f"  {name}: {what}" + (f" [{units}]" if units else "")
                         + (f" - {desc}" if desc else ""))
        rec.file.visititems(visit)
        cfg = ", ".join(f"{k}={v}" for k, v in sorted(rec.config.items()))
        lines.append(f"  config: {cfg}")
        if not with_summary:
            return "\n".join(lines)
        try:
            data, where = rec.summary_or_file()
        except ValueError as exc:   # damaged, or another run's NAME.json beside a record of its own
            lines.insert(1, f"  WARNING: {exc}")
            data, where = {}, ""
        js = path.with_suffix(".json")
        if where == "the record" and js.is_file():   # say so when the file beside is another run's
            try:
                beside = json.loads(js.read_text())
                bad = summary_mismatch(beside, rec) if isinstance(beside, dict) else ["content"]
            except (OSError, ValueError):
                bad = ["content (damaged)"]
            if bad:
                lines.insert(1, f"  WARNING: {js.name} does not describe this record: its {', '.join(bad)} "
                                "differ(s) from the record's (files of two runs side by side?); the summary "
                                "below is the record's own")
    if data:
        lines.append(f"  summary ({where}):")

        def put(d, indent):
            for k, v in d.items():
                if k == "config":
                    continue
                if isinstance(v, dict) and v and any(isinstance(x, (dict, list)) for x in v.values()):
                    lines.append(" " * indent + f"{k}:")
                    put(v, indent + 2)
                else:
                    lines.append(" " * indent + f"{k}: {_fmt_value(v)}")
        put(data, 4)
    return "\n".join(lines)
