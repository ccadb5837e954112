"""A record as numpy arrays, for a notebook: :func:`open_arrays` (``emtaichi.open(path)``).

Everything small is read when the record is opened (the summary, the configuration, the time, every
grid, every table); the fields and the other analysis arrays are read on first access and kept, one
dataset at a time, so a slab's movie is not read whole unless it is asked for. No file stays open between
accesses: a record that another process replaces is read as it is then.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from emtaichi.record.hdf5 import open_record

__all__ = ["RecordArrays", "open_arrays"]


class _Lazy(Mapping):
    """Datasets of one record by path, each read into an array on first access."""

    def __init__(self, path: Path, names: list[str], prefix: str = "") -> None:
        self._path = path
        self._names = list(names)
        self._prefix = prefix
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._names:
            raise KeyError(f"{self._path.name} has no {name!r} (it has: {', '.join(self._names) or 'none'})")
        if name not in self._cache:
            with open_record(self._path) as rec:
                self._cache[name] = rec.file[self._prefix + name][()]
        return self._cache[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"<{len(self._names)} arrays of {self._path.name}: {', '.join(self._names)}>"


class RecordArrays:
    """A record's contents as arrays (see :func:`open_arrays`).

    Attributes
    ----------
    path : Path
    scene : str
        The scene that wrote it (``"analyse"`` for ``emtaichi analyse``'s record).
    complete : bool
        False for a run that did not finish (its frames so far).
    config : dict
        The run's resolved parameters.
    summary : dict
        The run's summary (what ``NAME.json`` holds; the record's own copy).
    time : ndarray
        Frame times, ``(T,)``.
    grid : dict of ndarray
        ``/grid``'s coordinates ``x``, ``y``(, ``z``).
    grids : dict of dict of ndarray
        Every grid by name (``"grid"``, ``"grid_mech"``).
    fields : mapping of ndarray
        ``fields["U"]``: ``(T, nx, ny[, nz])``, read on first access.
    tables : dict of structured ndarray
        Every table (compound dataset) by path, e.g. ``tables["analysis/mech/singularities"]``, with
        named columns (``["x"]``).
    arrays : mapping of ndarray
        Every other dataset under ``/analysis`` by path (phases, amplitudes, maps), read on first access.
    units : dict of str
        The ``units`` attribute of every dataset by path (a table's: JSON, column -> unit).
    """

    def __init__(self, path: os.PathLike | str) -> None:
        import h5py

        self.path = Path(path)
        with open_record(self.path) as rec:
            self.scene = rec.scene
            self.complete = rec.complete
            self.config = dict(rec.config)
            self.summary, _ = rec.summary_or_file()
            self.time = np.asarray(rec.time)
            self.grids = {k: dict(v) for k, v in rec.grids.items()}
            self.grid = self.grids.get("grid", {})
            fields = list(rec.fields)
            tables: dict[str, Any] = {}
            others: list[str] = []
            self.units: dict[str, str] = {}

            def visit(name, obj):
                if not isinstance(obj, h5py.Dataset):
                    return
                u = obj.attrs.get("units")
                if u is not None:
                    self.units[name] = u.decode() if isinstance(u, bytes) else str(u)
                if obj.dtype.names is not None:
                    tables[name] = obj[()]
                elif name.startswith("analysis/"):
                    others.append(name)
            rec.file.visititems(visit)
        self.fields = _Lazy(self.path, fields, "fields/")
        self.tables = tables
        self.arrays = _Lazy(self.path, others)

    def __repr__(self) -> str:
        return (f"<emtaichi record {self.path} of {self.scene!r}, complete={self.complete}, {self.time.size} "
                f"frames; fields {', '.join(self.fields) or 'none'}; {len(self.tables)} tables>")


def open_arrays(path: os.PathLike | str) -> RecordArrays:
    """Open the emtaichi record at ``path`` as arrays (:class:`RecordArrays`).

    Raises
    ------
    FileNotFoundError
        When there is no file at ``path``.
    NotARecordError
        When the file is HDF5 but not an emtaichi record.
    ValueError
        When the record has no summary of its own and the ``NAME.json`` beside it is damaged or another
        run's.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no record at {str(path)!r}")
    return RecordArrays(p)
