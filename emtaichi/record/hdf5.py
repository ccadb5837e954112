"""HDF5 record of truth (CONVENTIONS section 7).

Layout::

    /                 attrs: emtaichi_version, scene, config (JSON), complete (bool)
    /grid/x, y, z     1D coordinates of the field samples (attr ``units``)
    /time             sample times, shape (T,) (attr ``units``)
    /fields/NAME      shape (T, nx[, ny[, nz]]), attrs ``units``, ``description``
    /analysis/...     datasets and compound tables written by the analysis layer

Fields are resizable along time and appended frame by frame; the file is flushed after every frame, so a
run that fails or is interrupted leaves a readable prefix with ``complete = False``. ``complete`` becomes
true only in :meth:`RecordWriter.close` after a clean run.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from emtaichi import __version__

log = logging.getLogger(__name__)

__all__ = ["RecordWriter", "Record", "open_record", "summarize"]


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
    """

    def __init__(self, path: os.PathLike | str, scene: str, config: Mapping[str, Any],
                 flush_every: int = 1) -> None:
        self.path = Path(path)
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
        self._frames = 0
        self._flush_every = max(1, int(flush_every))
        self._file.flush()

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

    def set_grid(self, x=None, y=None, z=None, units: str = "m") -> None:
        """Store the 1D sample coordinates of the fields (``/grid/x`` etc.)."""
        grp = self._file.require_group("grid")
        for name, arr in (("x", x), ("y", y), ("z", z)):
            if arr is None:
                continue
            if name in grp:
                del grp[name]
            ds = grp.create_dataset(name, data=np.asarray(arr, dtype=np.float64))
            ds.attrs["units"] = units
        self._file.flush()

    def add_field(self, name: str, shape: tuple[int, ...], units: str, description: str,
                  dtype: str = "f4") -> h5py.Dataset:
        """Declare a time-dependent field ``/fields/NAME`` of spatial ``shape``."""
        if name in self._fields:
            raise ValueError(f"field {name!r} already declared")
        if self._frames:
            raise ValueError(f"field {name!r} declared after {self._frames} frames were written")
        shape = tuple(int(s) for s in shape)
        grp = self._file.require_group("fields")
        chunks = (1,) + shape
        ds = grp.create_dataset(name, shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype,
                                chunks=chunks)
        ds.attrs["units"] = units
        ds.attrs["description"] = description
        self._fields[name] = ds
        return ds

    # -- frames -----------------------------------------------------------------------------------
    def append(self, t: float, **fields: np.ndarray) -> None:
        """Append one frame: the time and every declared field (all must be given)."""
        missing = set(self._fields) - set(fields)
        unknown = set(fields) - set(self._fields)
        if missing or unknown:
            raise ValueError(f"frame fields mismatch: missing {sorted(missing)}, undeclared {sorted(unknown)}")
        n = self._frames
        for name, arr in fields.items():
            ds = self._fields[name]
            arr = np.asarray(arr)
            if arr.shape != ds.shape[1:]:
                raise ValueError(f"field {name!r} has shape {arr.shape}, declared {ds.shape[1:]}")
            ds.resize(n + 1, axis=0)
            ds[n] = arr
        self._time.resize(n + 1, axis=0)
        self._time[n] = float(t)
        self._frames = n + 1
        if self._frames % self._flush_every == 0:
            self._file.flush()

    # -- analysis and other datasets ----------------------------------------------------------------
    def write_dataset(self, path: str, data, units: str = "", description: str = "",
                      **attrs: Any) -> h5py.Dataset:
        """Write (or replace) a whole dataset at ``path`` (e.g. ``analysis/mech/phase``)."""
        if path in self._file:
            del self._file[path]
        data = np.asarray(data)
        kwargs = {}
        if data.ndim >= 3 and data.size > 4096:
            kwargs["chunks"] = (1,) + data.shape[1:]
        ds = self._file.create_dataset(path, data=data, **kwargs)
        if units:
            ds.attrs["units"] = units
        if description:
            ds.attrs["description"] = description
        for k, v in attrs.items():
            ds.attrs[k] = v
        self._file.flush()
        return ds

    def write_table(self, path: str, table: np.ndarray, description: str = "",
                    **attrs: Any) -> h5py.Dataset:
        """Write a compound (structured) table, one row per item with named columns."""
        table = np.asarray(table)
        if table.dtype.names is None:
            raise ValueError("write_table needs a structured array with named columns")
        return self.write_dataset(path, table, description=description, **attrs)

    def set_attrs(self, path: str = "/", **attrs: Any) -> None:
        obj = self._file[path] if path != "/" else self._file
        for k, v in attrs.items():
            obj.attrs[k] = v

    def flush(self) -> None:
        if self._file.id.valid:
            self._file.flush()

    def close(self, complete: bool = True) -> None:
        """Close the file; ``complete`` is set true only here, after a clean run."""
        if not self._file.id.valid:
            return
        self._file.attrs["complete"] = bool(complete)
        self._file.flush()
        self._file.close()
        log.info("record %s closed (complete=%s, %d frames)", self.path, complete, self._frames)


class Record:
    """A read-only view of a record (use :func:`open_record`).

    Attributes
    ----------
    time : ndarray
    grid : dict of ndarray
    fields : dict of h5py.Dataset (sliced lazily)
    config : dict
    complete : bool
    attrs : dict of the root attributes
    """

    def __init__(self, path: os.PathLike | str) -> None:
        self.path = Path(path)
        self.file = h5py.File(self.path, "r")
        self.attrs = dict(self.file.attrs)
        self.config = json.loads(self.attrs.get("config", "{}"))
        self.complete = bool(self.attrs.get("complete", False))
        self.scene = str(self.attrs.get("scene", ""))
        self.time = self.file["time"][()] if "time" in self.file else np.zeros(0)
        self.grid = {k: v[()] for k, v in self.file["grid"].items()} if "grid" in self.file else {}
        self.fields = dict(self.file["fields"].items()) if "fields" in self.file else {}

    def __getitem__(self, path: str):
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
    """Open a record for reading."""
    return Record(path)


def summarize(path: os.PathLike | str) -> str:
    """A human-readable summary of a record (used by ``emtaichi info``)."""
    lines = []
    with open_record(path) as rec:
        lines.append(f"{rec.path}: scene {rec.scene!r}, emtaichi {rec.attrs.get('emtaichi_version')}, "
                     f"complete={rec.complete}")
        t = rec.time
        if t.size:
            lines.append(f"  time: {t.size} samples, {t[0]:.6g} .. {t[-1]:.6g} "
                         f"{rec.file['time'].attrs.get('units', '')}")
        for k, v in rec.grid.items():
            if v.size:
                lines.append(f"  grid/{k}: {v.size} points, {v[0]:.6g} .. {v[-1]:.6g} "
                             f"{rec.file['grid'][k].attrs.get('units', '')}")

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not name.startswith(("grid", "time")):
                units = obj.attrs.get("units", "")
                desc = obj.attrs.get("description", "")
                lines.append(f"  {name}: shape {obj.shape} {obj.dtype}"
                             + (f" [{units}]" if units else "") + (f" - {desc}" if desc else ""))
        rec.file.visititems(visit)
        cfg = ", ".join(f"{k}={v}" for k, v in sorted(rec.config.items()))
        lines.append(f"  config: {cfg}")
    return "\n".join(lines)
