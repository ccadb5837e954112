"""Parameter sweeps of a scene on Dask: ``emtaichi sweep NAME --set key=v1,v2 ...`` (docs/sweep.md).

A sweep is the product (or, with ``--zip``, the pairing) of value lists of a scene's parameters. Each
point is one ordinary run of the scene (:meth:`emtaichi.run.scene.Scene.execute`) in its own folder
``DIR/NAME-sweep/<point-id>/``, executed by a Dask worker *process* with one thread: Taichi's runtime is
per process, so every worker initialises Taichi itself through the scene runner (this module never
imports Taichi). By default the workers are a :class:`distributed.LocalCluster` started for the sweep and
listening on 127.0.0.1 only; ``--scheduler ADDRESS`` uses a running Dask scheduler instead (TLS with
``tls://`` addresses and Dask's security configuration or ``--tls-*`` files).

What travels to a worker is data: the scene's *name*, the point's values as the *strings* the user gave
and a folder. The worker looks the scene up by name and the scene's frozen parameter class parses and
validates the strings, exactly as ``emtaichi run NAME --set key=value`` does; a sweep table or a record
is read back as JSON/HDF5 data and never evaluated, so neither can make a worker run code.

Outputs in ``DIR/NAME-sweep/``: the table ``sweep.json`` + ``sweep.h5`` and, with ``--plot KEY``, the
figure ``sweep_<KEY>.png`` (:mod:`emtaichi.apps.sweep_table`), and one folder ``<point-id>/`` per point
(:mod:`emtaichi.apps.sweep_point`). This module plans the points, runs them on Dask and is the command line.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import itertools
import json
import logging
import os
import signal
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

from emtaichi import __version__
from emtaichi.apps.sweep_point import POINT_LOG, POINT_RECORD, point_complete, run_point
from emtaichi.apps.sweep_table import plot_sweep, scalar_summary, write_table
from emtaichi.core.config import ConfigError
from emtaichi.run.pool import local_cluster, quiet_dask
from emtaichi.run.progress import format_duration

log = logging.getLogger(__name__)

# run_point, point_complete, POINT_RECORD, POINT_LOG (emtaichi.apps.sweep_point) and write_table,
# plot_sweep, scalar_summary (emtaichi.apps.sweep_table) are re-exported for the callers of this module
__all__ = ["Point", "SweepResult", "parse_sets", "plan", "run_point", "run_sweep", "point_complete",
           "write_table", "plot_sweep", "scalar_summary", "main", "POINT_RECORD", "POINT_LOG"]

#: Folder of a sweep under ``--out``: ``DIR/NAME-sweep``.
SWEEP_SUFFIX = "-sweep"
_SAFE = re.compile(r"[^A-Za-z0-9._=+-]")
_MAX_ID = 100
_MAX_WORKERS = 256
#: Seconds between progress lines while no point ends.
PROGRESS_EVERY = 30.0


# -- the plan -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Point:
    """One point of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (0-based).
    id : str
        Folder name: ``key=value`` pairs joined by ``_`` (a hash is appended when a value has characters
        unfit for a file name or the name would be long).
    values : dict
        ``{parameter: value}`` as the strings given on the command line.
    """

    index: int
    id: str
    values: dict = field(default_factory=dict)

    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.values.items())


def parse_sets(items: Sequence[str]) -> dict[str, list[str]]:
    """``["cells=40,60", "Re=0.8"]`` -> ``{"cells": ["40", "60"], "Re": ["0.8"]}``.

    The values of one ``--set`` are split on ``;`` when the text holds one (for values that themselves
    contain commas, e.g. ``Ls=1,2;3,4``), else on ``,``. Raises :class:`ConfigError` (one line) for an
    item without ``=``, an empty value or a parameter set twice.
    """
    out: dict[str, list[str]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects key=v1,v2,..., got {item!r}")
        key, text = (s.strip() for s in item.split("=", 1))
        if not key:
            raise ConfigError(f"--set expects key=v1,v2,..., got {item!r} (no key)")
        if key in out:
            raise ConfigError(f"--set {key} is given twice; put all its values in one --set {key}=v1,v2")
        sep = ";" if ";" in text else ","
        values = [v.strip() for v in text.split(sep)]
        if not values or any(v == "" for v in values):
            raise ConfigError(f"--set {key} must be a list of values separated by {sep!r}, got {text!r} "
                              "(an empty value)")
        out[key] = values
    return out


def _point_id(values: Mapping[str, str]) -> str:
    text = "_".join(f"{k}={v}" for k, v in values.items()) or "default"
    safe = _SAFE.sub("_", text)
    if safe != text or len(safe) > _MAX_ID or safe.startswith("."):
        digest = hashlib.sha1(json.dumps(dict(values), sort_keys=True).encode()).hexdigest()[:8]
        safe = f"{safe.lstrip('.')[:_MAX_ID]}-{digest}"
    return safe


def plan(scene, sets: Mapping[str, Sequence[str]], zip_: bool = False, quick: bool = False) -> list[Point]:
    """The sweep's points, each validated by the scene's parameter class.

    Parameters
    ----------
    scene : emtaichi.run.scene.Scene
    sets : mapping
        ``{parameter: [value strings]}`` (see :func:`parse_sets`).
    zip_ : bool
        Pair the lists element by element (lists of one value are repeated) instead of taking their
        product.
    quick : bool
        Points start from the scene's quick preset.

    Raises
    ------
    ConfigError
        One line naming the first refused point and why, before anything is submitted or created.
    """
    if not sets:
        raise ConfigError("a sweep needs at least one --set key=v1,v2,...")
    keys = list(sets)
    lists = [list(sets[k]) for k in keys]
    if zip_:
        n = max(len(v) for v in lists)
        bad = [f"{k} ({len(v)})" for k, v in zip(keys, lists) if len(v) not in (1, n)]
        if bad:
            raise ConfigError(f"--zip needs value lists of one length ({n}) or a single value, got "
                              + ", ".join(bad))
        combos = [tuple(v[i] if len(v) > 1 else v[0] for v in lists) for i in range(n)]
    else:
        combos = list(itertools.product(*lists))
    points, seen = [], {}
    for i, combo in enumerate(combos):
        values = dict(zip(keys, combo))
        pid = _point_id(values)
        if pid in seen:
            raise ConfigError(f"point {i + 1} of {len(combos)} ({', '.join(f'{k}={v}' for k, v in values.items())}) "
                              f"repeats point {seen[pid] + 1}; give each value once")
        seen[pid] = i
        point = Point(i, pid, values)
        try:
            scene.resolve(quick, values)
        except ConfigError as exc:
            raise ConfigError(f"point {i + 1} of {len(combos)} ({point.label()}): {exc}") from None
        points.append(point)
    return points


def swept_keys(sets: Mapping[str, Sequence[str]]) -> list[str]:
    """The parameters that take more than one value (the sweep's axes), in ``--set`` order."""
    return [k for k, v in sets.items() if len(v) > 1] or list(sets)[:1]


# -- the sweep ----------------------------------------------------------------------------------------

@dataclass
class SweepResult:
    """What a sweep produced.

    Attributes
    ----------
    root : Path
        ``DIR/NAME-sweep``.
    rows : list of dict
        One per point, in sweep order (see :func:`run_point`, plus ``id``, ``values``, ``resolved``,
        ``folder``, ``submitted_at``, ``skipped``).
    table_json, table_h5 : Path
    figure : Path or None
    ran : list of str
        Ids of the points run by this call (the others were complete already, ``--resume``).
    dashboard : str or None
    """

    root: Path
    rows: list
    table_json: Path
    table_h5: Path
    figure: Path | None = None
    ran: list = field(default_factory=list)
    dashboard: str | None = None

    @property
    def failed(self) -> list:
        return [r for r in self.rows if r["status"] != "ok"]


def _check_resources(scene, points: list[Point], quick: bool, root: Path, workers: int) -> None:
    """Refuse a sweep whose ``workers`` largest points would not fit in memory together, or whose
    points' outputs would not fit on the disk (the scene's own ``needs`` estimates)."""
    from emtaichi.run.outputs import Needs, check_needs

    if scene.needs is None:
        return
    needs = [scene.needs(scene.resolve(quick, p.values)) for p in points]
    mem = sorted((n.memory for n in needs), reverse=True)[:max(1, workers)]
    check_needs(Needs(memory=sum(mem), disk=sum(n.disk for n in needs),
                      what=f"{len(points)} points, {workers} at a time"), root, scene.name)


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def _security(tls_ca: str | None, tls_cert: str | None, tls_key: str | None):
    """A :class:`distributed.security.Security` from the ``--tls-*`` files, or None (Dask's config)."""
    if not (tls_ca or tls_cert or tls_key):
        return None
    for name, value in (("--tls-ca-file", tls_ca), ("--tls-cert", tls_cert), ("--tls-key", tls_key)):
        if not value:
            raise ConfigError(f"{name} must be given with the other --tls-* files (CA, certificate, key)")
        if not Path(value).is_file():
            raise ConfigError(f"{name} must be a readable file, got {value!r}")
    from distributed.security import Security

    return Security(tls_ca_file=tls_ca, tls_client_cert=tls_cert, tls_client_key=tls_key,
                    require_encryption=True)


def _check_scheduler(address: str, security=None) -> None:
    m = re.match(r"^(tcp|tls|inproc|ucx|ws|wss)://(\[[^\]]+\]|[^:/]+)(:\d+)?/?$", address or "")
    if not m:
        raise ConfigError(f"--scheduler must be a Dask scheduler address such as tcp://HOST:8786 or "
                          f"tls://HOST:8786, got {address!r}")
    if m.group(1) == "tcp" and m.group(2) not in ("127.0.0.1", "localhost", "[::1]"):
        log.warning("--scheduler %s is unencrypted and unauthenticated: anyone who can reach it can run "
                    "code on its workers; use tls:// with certificates on a shared network (docs/sweep.md)",
                    address)
    if m.group(1) == "tls" and security is None:
        import dask

        if not dask.config.get("distributed.comm.tls.ca-file", None):
            raise ConfigError(f"--scheduler {address} needs certificates: --tls-ca-file, --tls-cert and "
                              "--tls-key, or Dask's configuration distributed.comm.tls.* (docs/sweep.md)")


def run_sweep(scene_name: str, sets: Mapping[str, Sequence[str]], *, zip_: bool = False,
              quick: bool = False, out: os.PathLike | str = "fields", workers: int | None = None,
              scheduler: str | None = None, security=None, resume: bool = False, fresh: bool = False,
              plot: str | None = None, rerun: bool = False, client=None) -> SweepResult:
    """Run a sweep of scene ``scene_name`` on Dask and write its table (and figure).

    Parameters
    ----------
    scene_name : str
    sets : mapping
        ``{parameter: [value strings]}``.
    zip_, quick : bool
        See :func:`plan`.
    out : path
        The sweep goes to ``out/NAME-sweep/``.
    workers : int, optional
        Worker processes of the local cluster (default: one per CPU core, at most one per point).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:8786``, ``tls://HOST:8786``) instead of a
        local cluster; ``out`` must then be a folder every worker can write at the same path.
    security : distributed.security.Security, optional
        TLS settings for ``scheduler`` (default: Dask's configuration).
    resume : bool
        Keep the points whose record is complete, run the others.
    fresh : bool
        Run every point again in a folder that holds an earlier sweep.
    plot : str, optional
        Summary value to draw against the swept parameter (``sweep_<plot>.png``).
    rerun : bool
        Write each point's rerun recording too.
    client : distributed.Client, optional
        Use this client (its cluster) instead of starting one.

    Raises
    ------
    ConfigError
        Before anything is created or submitted: a refused point, an unusable ``out``, too little memory
        or disk, an earlier sweep in the folder without ``resume``/``fresh``.
    """
    from emtaichi.run.outputs import check_out_dir, check_out_name
    from emtaichi.apps.registry import find_scene

    scene = find_scene(scene_name)
    points = plan(scene, sets, zip_, quick)
    if plot is not None:   # a typo is found before any point runs, not after the first one
        check_plot_key(scene.name, plot)
    if workers is not None and not (isinstance(workers, int) and 1 <= workers <= _MAX_WORKERS):
        raise ConfigError(f"--workers must be an integer from 1 to {_MAX_WORKERS}, got {workers!r}")
    if resume and fresh:
        raise ConfigError("--resume and --fresh exclude each other")
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers sets the size of the local cluster; with --scheduler the points run on "
                          "that scheduler's workers (start as many as you need with `dask worker`)")
    check_out_name(out)          # an empty --out is refused, not read as the current folder
    root = Path(out) / f"{scene.name}{SWEEP_SUFFIX}"
    check_out_dir(root)
    n_local = workers or max(1, min(len(points), os.cpu_count() or 1))
    _check_resources(scene, points, quick, root, n_local if scheduler is None and client is None else 1)
    if scheduler is not None and client is None:
        _check_scheduler(scheduler, security)
    table_json, table_h5 = root / "sweep.json", root / "sweep.h5"
    if not (resume or fresh) and (table_json.exists()
                                  or any((root / p.id / POINT_RECORD).exists() for p in points)):
        raise ConfigError(f"{root} holds an earlier sweep; --resume runs only its missing points, --fresh "
                          "runs them all again (or choose another --out)")
    axes = swept_keys(sets)
    meta = {"scene": scene.name, "emtaichi_version": __version__, "quick": bool(quick),
            "mode": "zip" if zip_ else "product", "sets": {k: list(v) for k, v in sets.items()},
            "axes": axes}
    rows = []
    for p in points:
        resolved = scene.resolve(quick, p.values).to_dict()
        rows.append({"id": p.id, "values": dict(p.values), "resolved": {k: resolved[k] for k in p.values},
                     "folder": p.id, "status": "pending", "error": None, "wall_time_s": None,
                     "cpu_time_s": None, "submitted_at": None, "started_at": None, "ended_at": None,
                     "worker": None,
                     "summary": {}, "skipped": False})
    todo = []
    for p, row in zip(points, rows):
        done = point_complete(scene.name, root / p.id, p.values, quick) if resume else None
        if done is not None:
            row.update(done, skipped=True)
        else:
            todo.append(p)
    if resume:
        log.info("sweep %s: %d of %d points complete already, %d to run", scene.name,
                 len(points) - len(todo), len(points), len(todo))
    result = SweepResult(root, rows, table_json, table_h5)
    if todo:   # the folder and the table are created once the workers are reached
        _execute(scene.name, todo, rows, root, quick, rerun, meta, result, n_local, scheduler, security,
                 client, plot=plot, restart=fresh)
    root.mkdir(parents=True, exist_ok=True)
    write_table(table_json, table_h5, meta, rows)
    failed = result.failed
    log.info("sweep %s: %d points, %d ok, %d failed; table %s", scene.name, len(rows),
             len(rows) - len(failed), len(failed), table_json)
    for r in failed:
        log.warning("point %s failed: %s", r["id"], r["error"])
    if plot and len(rows) <= 200:   # the chosen value of every point, as a short table in the log
        width = max(len(r["id"]) for r in rows)
        for r in rows:
            v = (r.get("summary") or {}).get(plot)
            log.info("  %-*s  %-9s  %s = %s", width, r["id"], r["status"], plot,
                     f"{v:.6g}" if isinstance(v, float) else v)
    if plot:
        result.figure = plot_sweep(rows, axes, plot, root / f"sweep_{_SAFE.sub('_', plot)}.png",
                                   title=f"{scene.name} sweep" + (" (quick)" if quick else ""))
        log.info("figure %s", result.figure)
    return result


#: the keys every run's summary has (emtaichi.run.context), beside those its scene writes
_RUN_KEYS = ("wall_time_s", "resumed_from")


def _summary_names() -> tuple[set[str], list]:
    """Every name emtaichi's code could give a summary value, read from its source without running
    anything: its string constants and keyword-argument names (``ctx.result(key=...)``), and the
    f-strings with a literal part as patterns (``f"{kind}_count_mean"``: ``\\w+_count_mean``). A
    superset of any scene's summary keys."""
    import ast
    import re

    names: set[str] = set(_RUN_KEYS)
    patterns = []
    pkg = Path(__file__).resolve().parents[1]
    for path in pkg.rglob("*.py"):
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"))
        except (OSError, SyntaxError, UnicodeDecodeError):
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and len(node.value) < 80:
                names.add(node.value)
            elif isinstance(node, ast.keyword) and node.arg:
                names.add(node.arg)
            elif isinstance(node, ast.JoinedStr):
                parts = [v.value if isinstance(v, ast.Constant) else None for v in node.values]
                literal = "".join(v for v in parts if v)
                if len(literal) >= 2 and re.fullmatch(r"\w+", literal):   # a name, not a message
                    patterns.append(re.compile("".join(re.escape(v) if v else r"(\w+)" for v in parts)))
    return names, patterns


def check_plot_key(scene_name: str, key: str) -> None:
    """Refuse (one-line :class:`ConfigError`) a ``--plot`` key that no summary of ``scene_name`` can have,
    before any point runs: every part of the dotted key (``analysis.mech_count_mean``) must be a name
    emtaichi's code writes or builds (:func:`_summary_names`) or a list index. A key that passes may
    still be absent from a point's summary: that is checked when the first point ends."""
    import difflib

    if not key or not key.strip():
        raise ConfigError(f"--plot must name a value of {scene_name}'s summary, got {key!r}")
    names, patterns = _summary_names()
    if names == set(_RUN_KEYS):
        # no source to read (an install of compiled modules only): the check after the first point
        # is the only one then, rather than refusing every key
        log.debug("--plot %r: emtaichi's sources are not readable here; checked after the first point", key)
        return

    def known(part: str) -> bool:   # a built name's variable parts must be names too (mech_{k}: k)
        if part in names or part.isdigit():
            return True
        for pat in patterns:
            m = pat.fullmatch(part)
            if m and all(g in names or g.isdigit() for g in m.groups()):
                return True
        return False
    unknown = [part for part in key.split(".") if not known(part)]
    if unknown:
        close = difflib.get_close_matches(unknown[0], [n for n in names if n.isidentifier() and n[0] != "_"],
                                            n=3, cutoff=0.75)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(f"--plot must name a value of {scene_name}'s summary (NAME.json; dotted for a "
                          f"nested one: analysis.mech_count_mean), got {key!r}: no summary has "
                          f"{unknown[0]!r}{hint}")


class _WrongPlotKey(ConfigError):
    """``--plot`` names no value of the points' summary (raised after the first finished point)."""


def _execute(name: str, todo: list[Point], rows: list[dict], root: Path, quick: bool, rerun: bool,
             meta: dict, result: SweepResult, n_local: int, scheduler, security, client,
             plot: str | None = None, restart: bool = False) -> None:
    """Submit the points, follow them to the end (progress, table after every point), close what was
    started here; Ctrl-C cancels the rest (their rows stay ``pending``/``cancelled``: ``--resume``), and
    so does a ``plot`` key that the first finished point's summary does not have (a ConfigError then:
    the key is known wrong after one point, not after the whole sweep)."""
    from distributed import Client, wait

    if not log.isEnabledFor(logging.DEBUG):   # Dask's INFO lines (nannies, comms closing) are noise here
        logging.getLogger("distributed").setLevel(logging.WARNING)
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")   # inherited by spawned workers
    cluster = own_client = None
    in_flight: dict = {}
    try:
        if client is None:
            if scheduler is None:
                # the workers start with SIGINT ignored (an ignored signal stays ignored across exec):
                # Ctrl-C in a terminal reaches the whole process group, and only this process should
                # act on it, cancelling the points and closing the workers (no worker tracebacks)
                main = threading.current_thread() is threading.main_thread()
                prev = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
                try:
                    cluster = local_cluster(min(n_local, len(todo)))
                finally:
                    if main:
                        signal.signal(signal.SIGINT, prev)
                own_client = Client(cluster)
            else:
                try:
                    own_client = Client(scheduler, security=security, timeout="20s")
                except (OSError, TypeError, ValueError) as exc:   # unreachable, TLS mismatch
                    raise ConfigError(f"--scheduler {scheduler} cannot be reached: {type(exc).__name__}: "
                                      f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
            client = own_client
        if not client.nthreads():
            log.warning("the scheduler has no workers yet: the points wait for them")
        root.mkdir(parents=True, exist_ok=True)
        write_table(result.table_json, result.table_h5, meta, rows)
        # the scheduler always serves HTTP (health, metrics); it is a dashboard only with bokeh, which
        # can be checked here for the local cluster (its scheduler runs in this process) only
        link = None
        if client.scheduler_info().get("services", {}).get("dashboard"):
            link = client.dashboard_link
        if link and not (scheduler or _has_bokeh()):
            link, where = None, " (no dashboard: install bokeh for one)"
        elif link:
            where = f"; dashboard {link}" + (" (if the scheduler has bokeh)" if scheduler else "")
        else:
            where = " (no dashboard)"
        result.dashboard = link
        workers = len(client.nthreads())        # one entry per worker process (its threads the value)
        log.info("sweep %s: %d points on %d worker process(es) at %s%s", name, len(todo), workers,
                 client.scheduler.address, where)
        by_id = {r["id"]: r for r in rows}
        waiting = list(todo)

        def fill() -> None:
            # no more points in flight than worker threads: a worker holds only the point it runs, so a
            # point that kills its worker takes no queued point with it, and "running" is exact
            limit = max(1, sum(client.nthreads().values()))
            while waiting and len(in_flight) < limit:
                p = waiting.pop(0)
                by_id[p.id]["submitted_at"] = time.time()
                fut = client.submit(run_point, name, dict(p.values), bool(quick), str(root / p.id),
                                    bool(rerun), bool(restart),
                                    key=f"emtaichi-{name}-{p.id}-{os.getpid()}-{time.time_ns()}",
                                    pure=False, retries=0)
                in_flight[fut] = p.id

        t0 = time.perf_counter()
        done = failed = 0
        fill()
        while in_flight:
            try:   # a progress line at least every PROGRESS_EVERY seconds, even while no point ends
                wait(list(in_flight), timeout=PROGRESS_EVERY, return_when="FIRST_COMPLETED")
            except TimeoutError:
                elapsed = time.perf_counter() - t0
                eta = elapsed / done * (len(todo) - done) if done else None
                log.info("sweep %s: %d/%d done, %d running, %d failed; elapsed %s, ETA %s", name, done,
                         len(todo), len(in_flight), failed, format_duration(elapsed), format_duration(eta))
                continue
            for fut in [f for f in in_flight if f.done()]:
                row = by_id[in_flight.pop(fut)]
                try:
                    row.update(fut.result())
                except Exception as exc:   # the worker died (KilledWorker), the task was lost, ...
                    row.update(status="failed", error=f"{type(exc).__name__}: {exc}", ended_at=time.time())
                fut.release()
                result.ran.append(row["id"])
                done += 1
                failed += row["status"] != "ok"
                fill()
                left = len(todo) - done
                elapsed = time.perf_counter() - t0
                eta = elapsed / done * left if done else None
                log.info("sweep %s: %d/%d done, %d running, %d failed; point %s %s in %.1f s; ETA %s",
                         name, done, len(todo), len(in_flight), failed, row["id"], row["status"],
                         row["wall_time_s"] or 0.0, format_duration(eta))
                write_table(result.table_json, result.table_h5, meta, rows)
                if plot and row["status"] == "ok" and plot not in (row.get("summary") or {}):
                    keys = sorted(row.get("summary") or {})
                    raise _WrongPlotKey(
                        f"--plot must be a value of {name}'s summary, got {plot!r}; point {row['id']} has "
                        f"{', '.join(keys[:12])}{', ...' if len(keys) > 12 else ''}. The sweep stopped: its "
                        f"finished points are kept, `--resume --plot KEY` runs the rest")
    except (KeyboardInterrupt, _WrongPlotKey):
        # what Dask says while its workers are stopped mid-task (tasks failed, nannies killing) is
        # the interruption itself: the user gets the one line of main()
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        if in_flight and client is not None:
            with contextlib.suppress(Exception):
                client.cancel(list(in_flight))
        if own_client is not None and cluster is not None:   # and on the workers this sweep started
            with contextlib.suppress(Exception):
                own_client.run(quiet_dask)
            # the workers end before the records are read: a point still running could otherwise
            # finish its record after its row was marked cancelled (the table would contradict it)
            with contextlib.suppress(Exception):
                own_client.close()
            with contextlib.suppress(Exception):
                cluster.close()
            own_client = cluster = None
        elif in_flight:
            # Dask cannot stop a task that a worker already runs: on a scheduler not started here
            # such a point may still complete its record, which --resume then counts as done
            log.warning("sweep %s: %d point(s) were running on the scheduler's workers and may still "
                        "finish; `--resume` keeps a finished point's record", name, len(in_flight))
        for r in rows:
            if r["status"] == "pending":
                # a point that ended while the sweep stopped keeps what it wrote: its row says ok
                done = point_complete(name, root / r["folder"], r["values"], quick)
                if done is not None:
                    r.update(done)
                else:
                    r["status"] = "cancelled"
        write_table(result.table_json, result.table_h5, meta, rows)
        raise
    finally:
        if own_client is not None:
            with contextlib.suppress(Exception):
                own_client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()


# -- command line -------------------------------------------------------------------------------------

USAGE = ("emtaichi sweep NAME --set key=v1,v2 [--set other=a,b] [--zip] [--workers N] "
         "[--scheduler ADDRESS] [--out DIR] [--quick] [--resume | --fresh] [--plot KEY] [--rerun] [--dry-run]")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="emtaichi sweep", usage=USAGE,
        description="Run a scene at every point of a parameter sweep on Dask worker processes, each point "
                    "in DIR/NAME-sweep/<point-id>/, and write the table sweep.json + sweep.h5 "
                    "(docs/sweep.md).")
    p.add_argument("name", help="the scene (emtaichi list)")
    p.add_argument("--set", action="append", default=[], metavar="key=v1,v2",
                   help="values of a parameter (repeatable); ';' separates values that contain commas")
    p.add_argument("--zip", action="store_true", help="pair the value lists instead of their product")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local cluster (default: one per core, at most one per point)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://HOST:8786, tls://HOST:8786) instead of a local cluster")
    p.add_argument("--tls-ca-file", default=None, help="CA certificate for a tls:// scheduler")
    p.add_argument("--tls-cert", default=None, help="client certificate for a tls:// scheduler")
    p.add_argument("--tls-key", default=None, help="client private key for a tls:// scheduler")
    p.add_argument("--out", default="fields", help="the sweep goes to DIR/NAME-sweep/ (default fields/)")
    p.add_argument("--quick", action="store_true", help="every point starts from the scene's quick preset")
    p.add_argument("--resume", action="store_true", help="run only the points whose record is not complete")
    p.add_argument("--fresh", action="store_true", help="run every point again over an earlier sweep")
    p.add_argument("--plot", default=None, metavar="KEY",
                   help="draw summary value KEY against the swept parameter (sweep_KEY.png)")
    p.add_argument("--rerun", action="store_true", help="write each point's rerun recording (.rrd) too")
    p.add_argument("--dry-run", action="store_true",
                   help="validate and list the points (id and values) without creating or running anything")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   type=str.upper)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``emtaichi sweep ...``; returns the exit status (0: every point ok, 1: some failed, 2: refused)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")
    import signal
    import threading

    def _terminate(signum, frame):   # SIGTERM (a batch system's stop) ends the sweep as Ctrl-C does
        raise KeyboardInterrupt

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        security = _security(args.tls_ca_file, args.tls_cert, args.tls_key)
        if security is not None and not (args.scheduler or "").startswith("tls://"):
            raise ConfigError("--tls-* files need a --scheduler tls://HOST:PORT address")
        if args.dry_run:
            from emtaichi.apps.registry import find_scene

            from emtaichi.run.outputs import check_out_dir, check_out_name

            points = plan(find_scene(args.name), parse_sets(args.set), args.zip, args.quick)
            check_out_name(args.out)     # what the sweep itself would refuse: an empty name, a file
            root = Path(args.out) / f"{args.name}{SWEEP_SUFFIX}"
            check_out_dir(root)
            sys.stdout.write(f"{len(points)} points, each in {root}/<id>/:\n")
            for p in points:
                sys.stdout.write(f"  {p.id}\n")
            return 0
        result = run_sweep(args.name, parse_sets(args.set), zip_=args.zip, quick=args.quick, out=args.out,
                           workers=args.workers, scheduler=args.scheduler, security=security,
                           resume=args.resume, fresh=args.fresh, plot=args.plot, rerun=args.rerun)
    except ConfigError as exc:
        sys.stderr.write(f"emtaichi sweep: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("emtaichi sweep: interrupted; finished points are kept, `--resume` runs the rest\n")
        return 130
    except OSError as exc:   # a scheduler that cannot be reached, a folder that cannot be written
        sys.stderr.write(f"emtaichi sweep: {type(exc).__name__}: {exc}\n")
        return 1
    except Exception as exc:   # a scene module that does not import, ...: one line, not a traceback
        log.debug("the sweep failed", exc_info=True)
        sys.stderr.write(f"emtaichi sweep: failed: {type(exc).__name__}: {exc} (the traceback: "
                         "--log-level DEBUG)\n")
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 1 if result.failed else 0


if __name__ == "__main__":
    sys.exit(main())
