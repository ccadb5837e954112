"""The scene runner: every scene script and ``emtaichi run NAME`` go through here (docs/model.md, section 8).

A scene is a thin script that declares its parameters and a ``run(ctx)`` function::

    @dataclass(frozen=True)
    class Params(Config):
        cells: int = param(320, "cells per side", ge=8)

    def run(ctx):
        p = ctx.params
        ctx.record.set_grid(x=xs, y=ys, units="m")
        ctx.record.add_field("U", (nx, ny), units="1", description="...")
        for t in ...:
            ctx.frame(t, U=u)            # HDF5 frame + every observer (rerun)
        ctx.summary["period"] = 0.2      # -> NAME.json
        ctx.save_figure(fig)             # -> NAME.png

    scene = Scene("my_scene", Params, run, quick={"cells": 32}, doc="what it shows")
    if __name__ == "__main__":
        scene.main()

Command line: ``[--quick] [--out DIR] [--set key=value ...] [--no-rerun] [--help]``. Parameters are
validated before anything is written; a bad value exits with status 2 and one line on stderr. The
record is opened lazily on first use of ``ctx.record``, so a check that fails before the first frame
(a refused time step, say) leaves no partial record. A run that fails or is interrupted (exception,
SIGINT, SIGTERM) closes its record with ``complete = False`` and its observers properly, and still
writes ``NAME.json`` with ``"complete": false``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from emtaichi import __version__
from emtaichi.config import Config, ConfigError
from emtaichi.progress import Progress

log = logging.getLogger(__name__)

__all__ = ["Scene", "RunContext", "RunResult", "Observer", "find_scene", "list_scenes",
           "DEFAULT_OUT"]

DEFAULT_OUT = "fields"
# Scenes run headless (CI, batch jobs): figures are files, never windows.
os.environ.setdefault("MPLBACKEND", "Agg")
REPO_ROOT = Path(__file__).resolve().parents[1]


class Observer:
    """Something that watches a running scene on the record's cadence (e.g. the rerun recorder).

    Subclasses override what they need. Observers never change the state they are shown.
    """

    def on_frame(self, t: float, fields: Mapping[str, np.ndarray]) -> None:
        """A frame was appended to the record at time ``t``."""

    def on_analysis(self, kind: str, times: np.ndarray, data: Mapping[str, Any]) -> None:
        """An analysis window is complete (``kind`` e.g. ``"mech"`` or ``"elec"``)."""

    def stream_analysis(self, kind: str, field: str, window: int, hop: int | None = None,
                        floor: float | None = None) -> None:
        """Analyse ``field`` window by window as frames arrive (observers that can; others ignore it)."""

    def close(self, ok: bool) -> None:
        """The run ended (``ok`` False after an exception or a signal)."""


def default_observers(ctx: "RunContext") -> list[Observer]:
    """The observers every scene run gets; ``--no-rerun`` (``rerun=False``) leaves out the rerun one."""
    observers: list[Observer] = []
    if getattr(ctx, "rerun", False):
        from emtaichi.record.rerun_log import RerunRecorder

        observers.append(RerunRecorder.for_context(ctx))
    return observers


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Config):
        return obj.to_dict()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_json(obj: Any) -> Any:
    """Replace NaN/inf (not valid JSON) by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON (numpy values converted, NaN/inf as null), atomically."""
    text = json.dumps(_finite_json(json.loads(json.dumps(data, default=_json_default))),
                      indent=2, sort_keys=False)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)


class RunContext:
    """What a scene's ``run`` function works with.

    Attributes
    ----------
    params : Config
        The validated parameters (defaults, then ``--quick``, then ``--set``).
    scene : Scene
    quick : bool
    out_dir : Path
    h5_path, rrd_path, json_path, png_path : Path
        ``DIR/NAME.h5`` etc.
    summary : dict
        Figures for ``NAME.json`` (SI values; say the unit in the key or in the scene's docs).
    observers : list of Observer
    """

    def __init__(self, scene: "Scene", params: Config, out_dir: Path, quick: bool,
                 rerun: bool = True) -> None:
        self.scene = scene
        self.params = params
        self.quick = quick
        self.rerun = rerun
        self.out_dir = Path(out_dir)
        name = scene.name
        self.h5_path = self.out_dir / f"{name}.h5"
        self.rrd_path = self.out_dir / f"{name}.rrd"
        self.json_path = self.out_dir / f"{name}.json"
        self.png_path = self.out_dir / f"{name}.png"
        self.summary: dict[str, Any] = {}
        self.observers: list[Observer] = []
        self._record = None
        self._taichi = None
        self._stop_signal = None     # set by the SIGINT/SIGTERM handler during execute()

    # -- records ------------------------------------------------------------------------------------
    @property
    def record(self):
        """The scene's :class:`~emtaichi.record.hdf5.RecordWriter`, opened on first use."""
        if self._record is None:
            from emtaichi.record.hdf5 import RecordWriter

            config = dict(self.params.to_dict(), quick=self.quick)
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._record = RecordWriter(self.h5_path, self.scene.name, config)
        return self._record

    def grid(self) -> dict[str, np.ndarray] | None:
        """The record's sample coordinates (``/grid``) so far; None before the record is opened.

        Observers use this to place points in field coordinates without opening the record.
        """
        if self._record is None or "grid" not in self._record.file:
            return None
        g = self._record.file["grid"]
        return {k: np.asarray(g[k]) for k in g}

    def add_observer(self, observer: Observer) -> None:
        self.observers.append(observer)

    def frame(self, t: float, **fields: np.ndarray) -> None:
        """Append one frame to the record and show it to every observer."""
        self._raise_if_stopped()
        self.record.append(t, **fields)
        for obs in self.observers:
            obs.on_frame(t, fields)

    def analysis(self, kind: str, times: np.ndarray, **data: Any) -> None:
        """Hand a finished analysis window to the observers (the record is written by the scene)."""
        for obs in self.observers:
            obs.on_analysis(kind, times, data)

    def stream_analysis(self, kind: str, field: str, window: int, hop: int | None = None,
                        floor: float | None = None) -> None:
        """Have the observers analyse ``field`` (phase, amplitude, singularities) window by window.

        Each window of ``window`` frames (advancing by ``hop``) is shown as soon as its last frame is
        written, so a long run can be reviewed while it runs (the rerun recorder logs it under
        ``/analysis/KIND/``). The record's own analysis is still the scene's to write.
        """
        for obs in self.observers:
            obs.stream_analysis(kind, field, window, hop, floor)

    # -- services -----------------------------------------------------------------------------------
    def init_taichi(self, precision: str = "f32", arch: str = "cpu", **kwargs: Any):
        """Initialise Taichi for this run (the only place outside test fixtures that calls ti.init).

        Parameters
        ----------
        precision : {"f32", "f64"}
            Default float type of kernels (literals and ``float`` annotations).
        arch : str
            Taichi arch name; ``cpu`` by default (emtaichi's supported backend).
        """
        if precision not in ("f32", "f64"):
            raise ConfigError(f"precision must be one of f32, f64, got {precision!r}")
        import taichi as ti

        ti.init(arch=getattr(ti, arch), default_fp=getattr(ti, precision), offline_cache=True,
                log_level=ti.WARN, **kwargs)
        self._taichi = precision
        return ti

    def progress(self, total: float, unit: str = "s", start: float = 0.0) -> Progress:
        """A progress bar over simulated time (or frames) with an ETA, labelled with the scene."""
        return Progress(total, unit=unit, label=self.scene.name, start=start)

    def save_figure(self, fig, path: Path | None = None, dpi: int = 110) -> Path:
        """Save a matplotlib figure as the scene's ``NAME.png`` (or ``path``) and close it."""
        import matplotlib.pyplot as plt

        path = Path(path) if path is not None else self.png_path
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
        plt.close(fig)
        return path

    # -- signals ------------------------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        """SIGINT/SIGTERM handler: remember the signal and raise at once.

        The exception can be swallowed when the signal lands inside a finaliser (``__del__``, a weakref
        callback), so the run also checks the remembered signal at every frame and at its end.
        """
        self._stop_signal = signum
        self._raise_if_stopped()

    def _raise_if_stopped(self) -> None:
        sig = self._stop_signal
        if sig is None:
            return
        if sig == signal.SIGINT:
            raise KeyboardInterrupt
        raise _Terminated(f"signal {sig}")

    # -- end of run ---------------------------------------------------------------------------------
    def _finish(self, ok: bool, wall: float, error: str | None) -> None:
        for obs in self.observers:
            try:
                obs.close(ok)
            except Exception:  # one broken observer must not lose the record
                log.exception("observer %r failed to close", obs)
        if self._record is not None:
            self._record.close(complete=ok)
        if self._record is not None or self.summary:
            meta = {
                "scene": self.scene.name,
                "emtaichi_version": __version__,
                "complete": ok,
                "wall_time_s": wall,
                "config": dict(self.params.to_dict(), quick=self.quick),
            }
            if error:
                meta["error"] = error
            self.out_dir.mkdir(parents=True, exist_ok=True)
            write_json(self.json_path, {**meta, **self.summary})


@dataclass
class RunResult:
    """Paths and summary of a finished run."""

    scene: str
    params: Config
    h5: Path
    rrd: Path
    json: Path
    png: Path
    summary: dict = field(default_factory=dict)
    wall_time_s: float = 0.0


class _Terminated(BaseException):
    """Raised from the SIGTERM handler so that cleanup runs as for Ctrl-C."""


class Scene:
    """A named scene: its parameter class, quick preset and run function.

    Parameters
    ----------
    name : str
        File stem of the outputs (``NAME.h5`` ...).
    params : type of Config
        The frozen parameter dataclass.
    run : callable
        ``run(ctx: RunContext) -> None``.
    quick : mapping
        Overrides applied by ``--quick`` (the small preset the tests use).
    doc : str
        One line on what the scene shows (``emtaichi list``, ``--help``).
    """

    def __init__(self, name: str, params: type[Config], run: Callable[[RunContext], None],
                 quick: Mapping[str, Any] | None = None, doc: str = "") -> None:
        self.name = name
        self.params = params
        self.run = run
        self.quick = dict(quick or {})
        self.doc = doc
        # Validate the quick preset now: a broken preset is a programming error, found at import.
        params.from_overrides(self.quick)

    # -- parameters ---------------------------------------------------------------------------------
    def resolve(self, quick: bool = False, overrides: Mapping[str, Any] | None = None) -> Config:
        """Defaults, then the quick preset, then ``overrides``: validated."""
        values = dict(self.quick) if quick else {}
        values.update(overrides or {})
        return self.params.from_overrides(values)

    def help_text(self) -> str:
        rows = self.params.describe()
        w = [max(len(r[i]) for r in rows) if rows else 4 for i in range(3)]
        lines = [
            f"usage: python scenes/{self.name}.py [--quick] [--out DIR] [--set key=value ...] "
            f"[--no-rerun] [--log-level LEVEL]",
            f"       emtaichi run {self.name} [same options]",
            "",
            f"{self.name}: {self.doc}" if self.doc else self.name,
            "",
            "options:",
            "  --quick            the small preset used by the tests: "
            + (", ".join(f"{k}={v}" for k, v in self.quick.items()) or "(none)"),
            f"  --out DIR          output folder (default {DEFAULT_OUT}/): NAME.h5, NAME.rrd, NAME.json, NAME.png",
            "  --set key=value    set a parameter (repeatable)",
            "  --no-rerun         do not write the rerun recording",
            "  --log-level LEVEL  DEBUG, INFO (default), WARNING",
            "",
            "parameters (name, default, unit, allowed values, meaning):",
        ]
        for name, default, unit, allowed, hlp in rows:
            lines.append(f"  {name:<{w[0]}}  {default:<{w[1]}}  {unit:<{w[2]}}  {allowed}. {hlp}")
        return "\n".join(lines)

    def _parser(self) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=self.name, add_help=False)
        p.add_argument("--quick", action="store_true")
        p.add_argument("--out", default=DEFAULT_OUT)
        p.add_argument("--set", action="append", default=[], metavar="key=value")
        p.add_argument("--no-rerun", action="store_true")
        p.add_argument("--log-level", default="INFO")
        p.add_argument("-h", "--help", action="store_true")
        return p

    @staticmethod
    def _parse_sets(items: Sequence[str]) -> dict[str, str]:
        out = {}
        for item in items:
            if "=" not in item:
                raise ConfigError(f"--set expects key=value, got {item!r}")
            k, v = item.split("=", 1)
            out[k.strip()] = v.strip()
        return out

    # -- running ------------------------------------------------------------------------------------
    def execute(self, out_dir: os.PathLike | str = DEFAULT_OUT, quick: bool = False,
                overrides: Mapping[str, Any] | None = None, rerun: bool = True) -> RunResult:
        """Validate, run and record the scene; returns the output paths and summary.

        Raises :class:`ConfigError` before anything is written when a parameter is refused.
        """
        params = self.resolve(quick, overrides)
        ctx = RunContext(self, params, Path(out_dir), quick, rerun=rerun)
        log.info("scene %s: %s", self.name, ", ".join(f"{k}={v}" for k, v in params.to_dict().items()))
        t0 = time.perf_counter()
        ok = False
        error = None
        previous = {}
        try:
            if _in_main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    previous[sig] = signal.signal(sig, ctx._on_signal)
            ctx.observers.extend(default_observers(ctx))
            self.run(ctx)
            ctx._raise_if_stopped()  # a signal whose exception was swallowed still ends the run unclean
            ok = True
        except BaseException as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            wall = time.perf_counter() - t0
            ctx._finish(ok, wall, error)
            log.info("scene %s %s in %.1f s", self.name, "finished" if ok else "FAILED", wall)
        return RunResult(self.name, params, ctx.h5_path, ctx.rrd_path, ctx.json_path, ctx.png_path,
                         ctx.summary, wall)

    def main(self, argv: Sequence[str] | None = None, exit: bool = True) -> int:
        """Command-line entry point; returns (or exits with) the status code."""
        code = self._main(list(sys.argv[1:] if argv is None else argv))
        if exit:
            sys.exit(code)
        return code

    def _main(self, argv: list[str]) -> int:
        parser = self._parser()
        try:
            args, rest = parser.parse_known_args(argv)
        except SystemExit as exc:  # argparse already printed its message
            return int(exc.code or 2)
        if args.help:
            sys.stdout.write(self.help_text() + "\n")
            return 0
        _setup_logging(args.log_level)
        if rest:
            _say(f"{self.name}: unrecognised arguments: {' '.join(rest)} (see --help)")
            return 2
        try:
            overrides = self._parse_sets(args.set)
            self.resolve(args.quick, overrides)  # validate before anything else happens
            result = self.execute(args.out, args.quick, overrides, rerun=not args.no_rerun)
        except ConfigError as exc:
            _say(f"{self.name}: {exc}")
            return 2
        except KeyboardInterrupt:
            _say(f"{self.name}: interrupted; the record is kept with complete=false")
            return 130
        except _Terminated:
            _say(f"{self.name}: terminated; the record is kept with complete=false")
            return 143
        for path in (result.h5, result.rrd, result.json, result.png):
            if path.exists():
                log.info("wrote %s", path)
        return 0


def _say(line: str) -> None:
    """One line for the user on stderr (command-line errors are not log records)."""
    sys.stderr.write(line + "\n")


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _setup_logging(level: str = "INFO") -> None:
    lvl = getattr(logging, str(level).upper(), None)
    if not isinstance(lvl, int):
        lvl = logging.INFO
    logging.basicConfig(level=lvl, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")


# -- scene discovery ----------------------------------------------------------------------------------
def scene_dirs() -> list[Path]:
    """Folders searched for ``NAME.py`` scene scripts: $EMTAICHI_SCENES, ./scenes, the repo's scenes/."""
    dirs = []
    env = os.environ.get("EMTAICHI_SCENES")
    if env:
        dirs.extend(Path(p) for p in env.split(os.pathsep) if p)
    dirs.append(Path.cwd() / "scenes")
    dirs.append(REPO_ROOT / "scenes")
    seen, out = set(), []
    for d in dirs:
        r = d.resolve()
        if r not in seen and r.is_dir():
            seen.add(r)
            out.append(r)
    return out


def _load_module(path: Path):
    name = f"emtaichi_scene_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    # Registered before it runs: dataclasses resolve string annotations through sys.modules.
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def find_scene(name: str) -> Scene:
    """Load ``scenes/NAME.py`` and return its ``scene`` object."""
    for d in scene_dirs():
        path = d / f"{name}.py"
        if path.is_file():
            module = _load_module(path)
            scene = getattr(module, "scene", None)
            if not isinstance(scene, Scene):
                raise ConfigError(f"{path} defines no Scene named 'scene'")
            return scene
    available = ", ".join(s for s, _ in list_scenes()) or "(none found)"
    raise ConfigError(f"scene must be one of {available}, got {name!r}")


def list_scenes() -> list[tuple[str, str]]:
    """``(name, doc)`` of every scene script found (benchmark scripts without a Scene are skipped)."""
    found: dict[str, str] = {}
    for d in scene_dirs():
        for path in sorted(d.glob("*.py")):
            if path.stem.startswith("_") or path.stem in found:
                continue
            text = path.read_text(errors="replace")
            if "Scene(" not in text:
                continue
            try:
                scene = getattr(_load_module(path), "scene", None)
            except Exception as exc:  # a broken scene must not hide the others
                found[path.stem] = f"(fails to load: {type(exc).__name__}: {exc})"
                continue
            if isinstance(scene, Scene):
                found[scene.name] = scene.doc
    return sorted(found.items())
