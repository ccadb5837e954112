"""One point of a sweep, run in whatever process calls it (a Dask worker, or this one): the scene's run
in the point's folder ``DIR/NAME-sweep/<point-id>/`` (:func:`run_point`), and whether an earlier sweep left
that point complete (:func:`point_complete`, for ``--resume``) (docs/sweep.md).

Only data come in: the scene's name, the point's values as the strings the user gave and a folder; the
scene is looked up by name and its parameter class parses and validates the strings. The folder holds the
point's run (``NAME.h5``, ``NAME.json``, ``NAME.png``, ``NAME.rrd`` with ``--rerun``), ``point.json`` (its
row) and ``point.log`` (its log records).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any, Mapping

from emtaichi.apps.sweep_table import scalar_summary
from emtaichi.core.config import ConfigError

__all__ = ["POINT_RECORD", "POINT_LOG", "run_point", "point_complete"]

POINT_RECORD = "point.json"
POINT_LOG = "point.log"


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


class _NotATerminal(io.TextIOBase):
    """stderr of a point: a log file, never a terminal (no progress bars from parallel workers)."""

    def __init__(self, fh) -> None:
        self._fh = fh

    def write(self, s: str) -> int:
        return self._fh.write(s)

    def flush(self) -> None:
        self._fh.flush()

    def isatty(self) -> bool:
        return False


def run_point(scene_name: str, values: Mapping[str, str], quick: bool, folder: str,
              rerun: bool = False, restart: bool = False) -> dict:
    """Run one point of a sweep (in whatever process calls it: a Dask worker, or this one).

    Only data come in: the scene is looked up by name and the value strings are parsed and validated by
    its parameter class (as ``--set`` is). Never raises for a failed run: the returned row has
    ``status = "failed"`` and the error. The row is also written to ``folder/point.json``. A point
    stopped earlier (a cancelled sweep) whose folder holds its checkpoint continues from it; ``restart``
    (``--fresh``) starts it over instead.

    Returns
    -------
    dict
        ``status`` ("ok" or "failed"), ``error``, ``wall_time_s`` (the scene's run), ``started_at`` and
        ``ended_at`` (epoch seconds in the worker), ``cpu_time_s`` (the worker process's CPU time over
        the task), ``worker`` (host:pid), ``summary`` (scalars).
    """
    started = time.time()
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    from emtaichi.apps.registry import find_scene
    from emtaichi.record.meta import write_json

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    row: dict[str, Any] = {"status": "failed", "error": None, "wall_time_s": None, "started_at": started,
                           "worker": _worker_name(), "summary": {}}
    root = logging.getLogger()
    handler = logging.FileHandler(out / POINT_LOG, mode="w")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s", "%H:%M:%S"))
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(min(old_level, logging.INFO) if old_level else logging.INFO)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with contextlib.redirect_stderr(_NotATerminal(handler.stream)):
            scene = find_scene(scene_name)
            stopped = scene.resumable and not restart and scene.stopped_checkpoint(out) is not None
            result = scene.execute(out, quick, dict(values), rerun=rerun, resume=stopped,
                                   restart=restart and scene.resumable)
        row.update(status="ok", wall_time_s=result.wall_time_s,
                   summary=scalar_summary(result.summary))
    except Exception as exc:   # one failed point is a row of the table, never the end of the sweep
        logging.getLogger(__name__).error("point failed", exc_info=True)   # the traceback: point.log
        row["error"] = f"{type(exc).__name__}: {exc}" if not isinstance(exc, ConfigError) else str(exc)
        row["wall_time_s"] = time.perf_counter() - t0
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
        handler.close()
    row["ended_at"] = time.time()
    row["cpu_time_s"] = time.process_time() - c0   # this process's CPU time over the task (all threads)
    write_json(out / POINT_RECORD, {"scene": scene_name, "values": dict(values), "quick": bool(quick),
                                    **row})
    return row


def point_complete(scene_name: str, folder: Path, values: Mapping[str, str], quick: bool) -> dict | None:
    """The row of a point whose record in ``folder`` is complete (same values, ``status`` ok, the run's
    ``NAME.json`` says ``complete`` and ``NAME.h5`` exists), else None."""
    try:
        rec = json.loads((folder / POINT_RECORD).read_text())
        meta = json.loads((folder / f"{scene_name}.json").read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(rec, dict) and isinstance(meta, dict)):
        return None
    if (rec.get("scene") != scene_name or rec.get("values") != dict(values)
            or bool(rec.get("quick")) != bool(quick) or rec.get("status") != "ok"
            or meta.get("complete") is not True or not (folder / f"{scene_name}.h5").is_file()):
        return None
    keys = ("status", "error", "wall_time_s", "cpu_time_s", "started_at", "ended_at", "worker", "summary")
    return {k: rec.get(k) for k in keys}
