"""The table of a sweep and its figure: the scalar values of a point's summary (:func:`scalar_summary`),
``sweep.json`` and ``sweep.h5`` (:func:`write_table`) and ``sweep_<KEY>.png`` (:func:`plot_sweep`), in
``DIR/NAME-sweep/`` (docs/sweep.md).

``sweep.json``
    The table: the sweep's settings and one row per point (id, values, status, error, wall time,
    timestamps, worker, the scalar values of the point's summary ``NAME.json``). Rewritten after every
    finished point, so a stopped sweep leaves its table.
``sweep.h5``
    The same rows as columns: ``id``, ``status``, ``error``, ``wall_time_s``, ``param/<key>`` and
    ``summary/<key>`` (NaN where a point has no value).
``sweep_<KEY>.png``
    With ``--plot KEY``: the summary value ``KEY`` against the first swept parameter, one line per
    combination of the other swept parameters.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["scalar_summary", "write_table", "plot_sweep"]

_MAX_LIST = 16   # summary lists up to this length are flattened into the table


def scalar_summary(summary: Mapping[str, Any], prefix: str = "", depth: int = 0) -> dict[str, Any]:
    """The scalar values of a run's summary (numbers, booleans, strings); nested dicts flattened with
    ``.`` (``analysis.count``); lists and the run's bookkeeping (config, scene, version) left out."""
    skip = {"scene", "emtaichi_version", "config", "complete", "error"} if depth == 0 else set()
    out: dict[str, Any] = {}
    for k, v in summary.items():
        if k in skip:
            continue
        name = f"{prefix}{k}"
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[name] = v
        elif isinstance(v, np.generic):
            out[name] = v.item()
        elif isinstance(v, Mapping) and depth < 3:
            out.update(scalar_summary(v, name + ".", depth + 1))
        elif isinstance(v, (list, tuple)) and len(v) <= _MAX_LIST and depth < 3:
            # short lists (a scene's per-size rows, one entry per point in a sweep) as name.0, name.1
            out.update(scalar_summary({str(i): x for i, x in enumerate(v)}, name + ".", depth + 1))
    return out


def _column(values: list) -> np.ndarray:
    """A column for HDF5: float (NaN for missing) when every present value is a number or boolean,
    else strings (JSON text of non-strings, "" for missing)."""
    present = [v for v in values if v is not None]
    if all(isinstance(v, (bool, int, float)) for v in present):
        return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.array(["" if v is None else v if isinstance(v, str) else json.dumps(v) for v in values],
                    dtype=object)


def write_table(path_json: Path, path_h5: Path, meta: Mapping[str, Any], rows: list[dict]) -> None:
    """Write the sweep's table as JSON (settings + rows) and HDF5 (one column per field), atomically."""
    from emtaichi.record.meta import write_json

    write_json(path_json, {**meta, "points": rows})
    import h5py

    tmp = path_h5.with_suffix(".h5.tmp")
    str_dt = h5py.string_dtype()
    with h5py.File(tmp, "w") as f:
        for k, v in meta.items():
            f.attrs[k] = json.dumps(v) if not isinstance(v, (str, int, float, bool)) else v
        # what `emtaichi info` reads: a sweep table (not a scene's record), complete when every point
        # has a result (ok or failed: a failed point is a result too), none pending or cancelled
        f.attrs["kind"] = "sweep"
        f.attrs["complete"] = all(r["status"] in ("ok", "failed") for r in rows)
        f.create_dataset("id", data=np.array([r["id"] for r in rows], dtype=object), dtype=str_dt)
        f.create_dataset("status", data=np.array([r["status"] for r in rows], dtype=object), dtype=str_dt)
        f.create_dataset("error", data=np.array([r.get("error") or "" for r in rows], dtype=object),
                         dtype=str_dt)
        for col in ("wall_time_s", "cpu_time_s"):
            d = f.create_dataset(col, data=_column([r.get(col) for r in rows]))
            d.attrs["units"] = "s"
        for group, getter in (("param", lambda r: r.get("resolved", {})),
                              ("summary", lambda r: r.get("summary") or {})):
            g = f.create_group(group)
            keys: list[str] = []
            for r in rows:
                keys.extend(k for k in getter(r) if k not in keys)
            for k in keys:
                col = _column([getter(r).get(k) for r in rows])
                g.create_dataset(k.replace("/", "|"), data=col,
                                 dtype=str_dt if col.dtype == object else col.dtype)
    os.replace(tmp, path_h5)


def plot_sweep(rows: list[dict], axes: Sequence[str], key: str, path: Path, title: str = "") -> Path:
    """Figure of summary value ``key`` against the first swept parameter (one line per combination of
    the others); failed points are left out. Raises ConfigError when no finished point has ``key``."""
    ok = [r for r in rows if r["status"] == "ok" and isinstance((r.get("summary") or {}).get(key),
                                                                  (int, float, bool))]
    if not ok:
        avail = sorted({k for r in rows for k, v in (r.get("summary") or {}).items()
                        if isinstance(v, (int, float, bool))})
        raise ConfigError(f"--plot must be a numeric summary value of the sweep's points, got {key!r}"
                          f" (available: {', '.join(avail) or 'none: no point finished'})")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xkey, others = axes[0], list(axes[1:])
    def xval(r):   # a number; a string parameter that reads as one (Ls=3) is drawn as a number too
        x = r["resolved"][xkey]
        if isinstance(x, str):
            with contextlib.suppress(ValueError):
                return float(x)
        return x

    numeric = all(isinstance(xval(r), (int, float)) and not isinstance(xval(r), bool) for r in ok)
    cats = list(dict.fromkeys(str(r["values"][xkey]) for r in rows))
    fig, ax = plt.subplots(figsize=(6.4, 4.4), constrained_layout=True)
    groups: dict[tuple, list[dict]] = {}
    for r in ok:
        groups.setdefault(tuple(r["values"][k] for k in others), []).append(r)
    for combo, rs in groups.items():
        if numeric:
            rs = sorted(rs, key=xval)
            x = [xval(r) for r in rs]
        else:
            x = [cats.index(str(r["values"][xkey])) for r in rs]
        y = [float(r["summary"][key]) for r in rs]
        label = ", ".join(f"{k}={v}" for k, v in zip(others, combo)) or None
        ax.plot(x, y, "o-", label=label)
    if not numeric:
        ax.set_xticks(range(len(cats)), cats)
    failed = [r for r in rows if r["status"] != "ok"]
    ax.set_xlabel(xkey)
    ax.set_ylabel(key)
    ax.set_title(title + (f" ({len(failed)} point(s) failed, not shown)" if failed else ""), fontsize=9)
    ax.grid(alpha=0.3)
    if others:
        ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
