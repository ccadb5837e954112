"""The scene runner: every scene script and ``emtaichi run NAME`` go through here (docs/model.md, section 8).

A scene is a thin module that declares its parameters and a ``run(ctx)`` function::

    @dataclass(frozen=True)
    class Params(Config):
        cells: int = param(320, "cells per side", ge=8, le=4096)

    def run(ctx):
        p = ctx.params
        ctx.record.set_grid(x=xs, y=ys, units="m")
        ctx.record.add_field("U", (nx, ny), units="1", description="...")
        for t in ...:
            ctx.frame(t, U=u)            # HDF5 frame + every observer (rerun)
        ctx.summary["period"] = 0.2      # -> NAME.json
        ctx.save_figure(fig)             # -> NAME.png

    def needs(p):                        # memory and disk the run will take, checked before it starts
        return Needs(memory=..., disk=..., what=f"cells={p.cells}")

    scene = Scene("my_scene", Params, run, quick={"cells": 32}, doc="what it shows", needs=needs)
    if __name__ == "__main__":
        scene.main()

Command line: ``[--quick] [--out DIR] [--set key=value ...] [--no-rerun] [--log-level LEVEL] [--help]``,
and for a scene that writes checkpoints ``[--resume] [--checkpoint-every SECONDS]`` (:mod:`emtaichi.run.checkpoint`).

Before anything is created: the parameters are validated, ``--out`` must be a folder that exists or can
be created and written, and the scene's estimate of the memory and disk it needs must fit what is
available. A bad value exits with status 2 and one line on stderr. A run holds an OS-level lock on
its scene's outputs in ``DIR`` (:class:`OutputLock`), so a second run of the same scene into the same
folder is refused in one line naming the first's process id. It writes its outputs into
``DIR/.NAME.partial/`` and, when it ends, replaces the previous run's ``NAME.h5``, ``.rrd``, ``.json``
and ``.png`` as a set, so a folder never mixes two runs; a check that refuses a value inside ``run``
before the first output (a time step, say) leaves the folder untouched. A run that fails or is
interrupted (exception, SIGINT, SIGTERM) closes its record with ``complete = False`` and its observers
properly, and still writes ``NAME.json`` with ``"complete": false``; where ``DIR`` already holds a
complete run of the scene, that set is left as it is and the incomplete run's files stay in
``DIR/.NAME.partial/`` (``--resume`` continues from there; the next run that completes replaces both).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from emtaichi import __version__
from emtaichi.run.checkpoint import (CHECKPOINT_SUFFIX, DEFAULT_EVERY_S, Checkpoint, Checkpointer, check_every,
                                 is_resumable, read_checkpoint)
from emtaichi.core.config import Config, ConfigError
from emtaichi.core.machine import available_memory, existing_ancestor, format_bytes
from emtaichi.record.meta import write_json
from emtaichi.record.observer import Observer, StreamedAnalysis
from emtaichi.run.progress import Progress

log = logging.getLogger(__name__)

__all__ = ["Scene", "RunContext", "RunResult", "Observer", "Needs", "DEFAULT_OUT", "LOG_LEVELS"]

DEFAULT_OUT = "fields"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
#: The output set of a run, replaced as a whole (a stopped run's set holds its checkpoint).
OUTPUT_SUFFIXES = (".h5", ".rrd", ".json", ".png", CHECKPOINT_SUFFIX)
# Scenes run headless (CI, batch jobs): figures are files, never windows.
os.environ.setdefault("MPLBACKEND", "Agg")
SCENE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Needs:
    """What a run will take, estimated from its parameters before it starts.

    Attributes
    ----------
    memory : float
        Peak resident memory in bytes (arrays, solver, Taichi fields; a rough upper estimate).
    disk : float
        Bytes of the output set (uncompressed record plus recording and figure).
    what : str
        The parameters that set the size, for the refusal line (e.g. ``"cells=20000, frames=64"``).
    """

    memory: float = 0.0
    disk: float = 0.0
    what: str = ""


def check_out_dir(out: Path) -> None:
    """Refuse (ConfigError) an ``--out`` that is a file or a folder that cannot be created or written.

    Nothing is left behind: a probe folder is created in the nearest existing ancestor and removed.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out must be a folder, got {str(out)!r} (an existing file)")
    anc = existing_ancestor(out)
    if not anc.is_dir():
        raise ConfigError(f"--out must be a folder that can be created, got {str(out)!r} "
                          f"({str(anc)!r} is a file)")
    try:
        probe = tempfile.mkdtemp(prefix=".emtaichi-probe-", dir=anc)
        os.rmdir(probe)
    except OSError as exc:
        raise ConfigError(f"--out must be a folder that can be created and written, got {str(out)!r} "
                          f"({exc.strerror or exc} in {str(anc)!r})") from None


class OutputLock:
    """An OS-level lock on one scene's outputs in one folder, held for a whole run.

    ``DIR/.NAME.lock`` is locked with ``flock``: the kernel releases it when the process ends, however it
    ends, so a killed run never blocks the next. The holder writes its process id into the file, so a
    second run is refused with the first's id. The holder removes the file before it lets go, so a
    finished run leaves nothing behind; a run that finds, once it holds the lock, that the file it
    locked is no longer the one at the path (removed meanwhile) tries again.
    """

    def __init__(self, out_dir: Path, name: str) -> None:
        self.out_dir = Path(out_dir)
        self.name = name
        self.path = self.out_dir / f".{name}.lock"
        self._fd: int | None = None
        self._made = False

    def acquire(self) -> "OutputLock":
        """Take the lock, or raise :class:`ConfigError` naming the process that holds it."""
        try:
            import fcntl
        except ImportError:            # not a POSIX system: runs are not protected from each other
            return self
        self._made = not self.out_dir.exists()      # removed again on release if the run wrote nothing
        self.out_dir.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise ConfigError(f"--out {self.out_dir} is in use: another run of {self.name} (process "
                                  f"{holder}) is writing its outputs there; wait for it to end, stop it, "
                                  "or choose another --out") from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)         # locked a file its holder removed on release: lock the path's new one
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            import fcntl

            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
            if self._made:
                try:
                    self.out_dir.rmdir()
                except OSError:       # the run wrote into it
                    pass


def check_needs(needs: "Needs | None", out: Path, scene: str = "") -> None:
    """Refuse (ConfigError) a run whose estimated memory or disk exceeds what is available."""
    if needs is None:
        return
    what = f" ({needs.what})" if needs.what else ""
    avail = available_memory()
    if needs.memory > 0.9 * avail:
        raise ConfigError(f"the run{what} needs about {format_bytes(needs.memory)} of memory, "
                          f"{format_bytes(avail)} available; choose smaller sizes")
    free = shutil.disk_usage(existing_ancestor(Path(out))).free
    if needs.disk > free:
        raise ConfigError(f"the run{what} writes about {format_bytes(needs.disk)} to {str(out)!r}, "
                          f"{format_bytes(free)} free there; choose smaller sizes or another --out")


def default_observers(ctx: "RunContext") -> list[Observer]:
    """The observers every scene run gets; ``--no-rerun`` (``rerun=False``) leaves out the rerun one."""
    observers: list[Observer] = []
    if getattr(ctx, "rerun", False):
        from emtaichi.record.rerun_log import RerunRecorder

        observers.append(RerunRecorder.for_context(ctx))
    return observers


class RunContext:
    """What a scene's ``run`` function works with.

    Attributes
    ----------
    params : Config
        The validated parameters (defaults, then ``--quick``, then ``--set``).
    scene : Scene
    quick : bool
    out_dir : Path
        The output folder (``--out``).
    stage_dir : Path
        ``DIR/.NAME.partial``: where the run writes until it ends.
    h5_path, rrd_path, json_path, png_path : Path
        The outputs while the run goes on (in ``stage_dir``).
    final_paths : dict
        ``{".h5": DIR/NAME.h5, ...}``: where they are moved when the run ends.
    summary : dict
        Figures for ``NAME.json`` (SI values; say the unit in the key or in the scene's docs).
    observers : list of Observer
    """

    def __init__(self, scene: "Scene", params: Config, out_dir: Path, quick: bool,
                 rerun: bool = True, resume: Checkpoint | None = None,
                 checkpoint_every: float = DEFAULT_EVERY_S) -> None:
        self.scene = scene
        self.params = params
        self.quick = quick
        self.rerun = rerun
        self.out_dir = Path(out_dir)
        name = scene.name
        self.stage_dir = self.out_dir / f".{name}.partial"
        self.h5_path = self.stage_dir / f"{name}.h5"
        self.rrd_path = self.stage_dir / f"{name}.rrd"
        self.json_path = self.stage_dir / f"{name}.json"
        self.png_path = self.stage_dir / f"{name}.png"
        self.final_paths = {sfx: self.out_dir / f"{name}{sfx}" for sfx in OUTPUT_SUFFIXES}
        self.summary: dict[str, Any] = {}
        self.observers: list[Observer] = []
        self._record = None
        self._taichi = None
        self._staged = False
        self._streams: list[StreamedAnalysis] = []
        self._progress: list[Progress] = []
        self._stop_signal = None     # set by the SIGINT/SIGTERM handler during execute()
        self._resume = resume        # the stopped run's checkpoint (--resume)
        self.checkpoint_every = float(checkpoint_every)
        self._checkpointer: Checkpointer | None = None
        #: where an ended run's files are (out_dir, or stage_dir for an incomplete run that left the
        #: previous complete set in place; None when nothing was written)
        self.kept_in: Path | None = None

    # -- outputs ------------------------------------------------------------------------------------
    def stage(self) -> Path:
        """Create the staging folder (on the run's first output) and return it."""
        if not self._staged:
            if self.stage_dir.exists():   # left by a run that was killed outright
                log.info("removing %s left by an earlier run that did not end", self.stage_dir)
                if (self.stage_dir / f"{self.scene.name}{CHECKPOINT_SUFFIX}").exists():
                    log.warning("%s held a checkpoint of that run, which --resume would have continued",
                                self.stage_dir)
                shutil.rmtree(self.stage_dir)
            self.stage_dir.mkdir(parents=True)
            self._staged = True
        return self.stage_dir

    def _publish(self) -> list[Path]:
        """Replace the previous run's output set in ``out_dir`` by this run's, as a whole."""
        if not self._staged:
            return []
        staged = sorted(p for p in self.stage_dir.iterdir() if p.is_file() and not p.name.endswith(".tmp"))
        targets = (set(self.final_paths.values()) | {self.out_dir / p.name for p in staged}
                   | set(self.out_dir.glob(f"{self.scene.name}.seg*.rrd")))
        old = sorted(p for p in targets if p.exists())
        for p in old:
            p.unlink()
        if old:
            log.info("replaced the previous run's %s in %s", ", ".join(p.name for p in old), self.out_dir)
        moved = []
        for src in staged:   # the set, and any other file the scene wrote beside it
            final = self.out_dir / src.name
            os.replace(src, final)
            moved.append(final)
        shutil.rmtree(self.stage_dir, ignore_errors=True)
        self._staged = False
        return moved

    # -- records ------------------------------------------------------------------------------------
    @property
    def record(self):
        """The scene's :class:`~emtaichi.record.hdf5.RecordWriter`, opened on first use."""
        if self._record is None:
            from emtaichi.record.hdf5 import RecordWriter

            config = dict(self.params.to_dict(), quick=self.quick)
            self.stage()
            if self._resume is not None:
                self._record = RecordWriter.reopen(self.h5_path, self._resume.layout)
            else:
                self._record = RecordWriter(self.h5_path, self.scene.name, config)
        return self._record

    # -- checkpoints ----------------------------------------------------------------------------------
    def checkpoints(self, driver=None, parts: Mapping[str, Any] | None = None,
                    buffers: Mapping[str, Any] | None = None, last_step: int | None = None) -> Checkpointer:
        """The run's :class:`~emtaichi.run.checkpoint.Checkpointer` (see :mod:`emtaichi.run.checkpoint`).

        Parameters
        ----------
        driver : Driver, optional
            The time loop: saved with the parts, and its steps end with the checkpointer's poll.
        parts : mapping name -> object with ``state_dict`` / ``load_state_dict``
        buffers : mapping name -> list or dict
            The scene's analysis buffers, restored in place.
        last_step : int, optional
            The loop's last step, where a checkpoint is written too (default: the driver's).

        Use it as a context manager around the time loop: entering restores the stopped run's state
        when resuming; inside, SIGINT/SIGTERM wait for the end of the step, where a checkpoint is
        written before the run stops.
        """
        parts = dict(parts or {})
        if driver is not None:
            parts["driver"] = driver
        if last_step is None and driver is not None:
            last_step = driver.n_steps
        ck = Checkpointer(self, parts, buffers, every_s=self.checkpoint_every, resume=self._resume,
                          last_step=last_step)
        if driver is not None:
            driver.after_step(ck.poll)
        self._checkpointer = ck
        return ck

    def _prepare_resume(self, where: Path) -> None:
        """Bring the stopped run's outputs (found in ``where``) into the staging folder and reopen its
        record; the stopped run's rerun recording is kept as ``NAME.segK.rrd``."""
        name = self.scene.name
        if where != self.stage_dir:    # a stopped run published its set into out_dir
            if self.stage_dir.exists():
                log.warning("removing %s (a run that ended without a checkpoint) to resume the stopped run "
                            "in %s", self.stage_dir, self.out_dir)
                shutil.rmtree(self.stage_dir)
            self.stage_dir.mkdir(parents=True)
            for p in [where / f"{name}{sfx}" for sfx in OUTPUT_SUFFIXES] + sorted(where.glob(f"{name}.seg*.rrd")):
                if p.exists():
                    os.replace(p, self.stage_dir / p.name)
        self._staged = True
        self._resume.path = self.stage_dir / f"{name}{CHECKPOINT_SUFFIX}"
        # the resumes so far (carried by every checkpoint, so a killed segment's resume is not lost)
        self.summary["resumed_from"] = list(self._resume.meta.get("resumed_from", [])) + [
            {"t_s": self._resume.t, "step": self._resume.step, "frames": self._resume.meta.get("frames")}]
        if self.rrd_path.exists():
            k = 1
            while (self.stage_dir / f"{name}.seg{k}.rrd").exists():
                k += 1
            os.replace(self.rrd_path, self.stage_dir / f"{name}.seg{k}.rrd")
        rec = self.record
        times = np.asarray(rec.file["time"][:])
        for obs in self.observers:
            if hasattr(obs, "resume"):
                obs.resume(rec.frames, times)

    def grid(self, name: str = "grid") -> dict[str, np.ndarray] | None:
        """The record's sample coordinates (``/grid``, or another grid such as ``"grid_mech"``) so far;
        None before the record is opened or the grid is set.

        Observers use this to place points in field coordinates without opening the record.
        """
        if self._record is None or name not in self._record.file:
            return None
        g = self._record.file[name]
        return {k: np.asarray(g[k]) for k in g}

    def _grid_of_field(self, field: str) -> dict[str, np.ndarray] | None:
        if self._record is None or f"fields/{field}" not in self._record.file:
            return self.grid()
        return self.grid(str(self._record.file[f"fields/{field}"].attrs.get("grid", "grid")))

    def add_observer(self, observer: Observer) -> None:
        self.observers.append(observer)

    def frame(self, t: float, **fields: np.ndarray) -> None:
        """Append one frame to the record and show it to every observer (and to streamed analyses)."""
        self.raise_if_stopped()
        if self._resume is not None and (self._checkpointer is None or not self._checkpointer.restored):
            raise RuntimeError(f"scene {self.scene.name} resumed but wrote a frame before restoring its "
                               "checkpoint (ctx.checkpoints(...) as a with block before the time loop)")
        self.record.append(t, **fields)
        for obs in self.observers:
            obs.on_frame(t, fields)
        for st in self._streams:
            st.push(t, fields)

    def analysis(self, kind: str, times: np.ndarray, **data: Any) -> None:
        """Hand a finished analysis window to the observers (the record is written by the scene)."""
        for obs in self.observers:
            obs.on_analysis(kind, times, data)

    def result(self, t: float | None = None, step: int | None = None, **values: float) -> None:
        """Scalar results shown to the observers as series (the rerun recording's ``/results/KEY``).

        ``t``: at simulated time ``t``; ``step``: at run ``step`` of a scene made of separate runs (the
        ``run`` timeline); neither: an end-of-run result, also put into ``NAME.json``.
        """
        if t is None and step is None:
            self.summary.update(values)
        for obs in self.observers:
            obs.on_results(t, values, step=step)

    def stream_analysis(self, kind: str, field: str, window: int, hop: int | None = None,
                        floor: float | None = None) -> None:
        """Analyse ``field`` (phase, amplitude, singularities) window by window as frames arrive.

        Each window of ``window`` frames (advancing by ``hop``) is written into the record under
        ``/analysis/KIND/`` (``phase``, ``amplitude`` frame by frame, ``singularities`` with ``frame``
        the run's frame index) and shown to the observers as soon as its last frame is written, so a
        long run can be reviewed while it runs and the record holds what the recording shows.
        """
        self._streams.append(StreamedAnalysis(kind, field, window, hop, floor,
                                              lambda: self._grid_of_field(field), self._emit_streamed))

    def _emit_streamed(self, kind: str, times: np.ndarray, data: dict) -> None:
        first = int(data["first_frame"])
        rec = self.record
        units = str(rec.file[f"fields/{self._stream_field(kind)}"].attrs.get("units", "1"))
        rec.write_frames(f"analysis/{kind}/phase", first, data["phase"].astype(np.float32), "rad",
                         "Hilbert phase, streamed window by window while the run went on")
        rec.write_frames(f"analysis/{kind}/amplitude", first, data["amplitude"].astype(np.float32),
                         units, "Hilbert amplitude, streamed window by window")
        rows = data["singularities"].copy()
        rows["frame"] += first
        rec.append_rows(f"analysis/{kind}/singularities", rows,
                        description="phase singularities of the streamed windows; frame indexes /time")
        self.analysis(kind, times, **data)

    def _stream_field(self, kind: str) -> str:
        for st in self._streams:
            if st.kind == kind:
                return st.field
        return ""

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

    def progress(self, total: float, unit: str = "s", start: float = 0.0, work=None) -> Progress:
        """A progress bar over simulated time (or frames) with an ETA, labelled with the scene;
        ``work(value)``, when given, is the cumulative cost model the bar and ETA count
        (:class:`~emtaichi.run.progress.Progress`)."""
        prog = Progress(total, unit=unit, label=self.scene.name, start=start, work=work)
        self._progress.append(prog)
        return prog

    def save_figure(self, fig, path: Path | None = None, dpi: int = 110) -> Path:
        """Save a matplotlib figure as the scene's ``NAME.png`` (or ``path``) and close it."""
        import matplotlib.pyplot as plt

        if path is None:
            self.stage()
            path = self.png_path
        path = Path(path)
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
        self.raise_if_stopped()

    def raise_if_stopped(self) -> None:
        sig = self._stop_signal
        if sig is None:
            return
        if self._checkpointer is not None and self._checkpointer.active:
            return   # the checkpointer stops the run at the end of the step, after its checkpoint
        if sig == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(f"terminated by {signal.Signals(sig).name}")

    # -- end of run ---------------------------------------------------------------------------------
    def _finish(self, ok: bool, wall: float, error: str | None) -> list[Path]:
        for prog in self._progress:   # end the bar's line before anything else is printed
            prog.close()
        if ok:
            for st in self._streams:
                st.finish()
        for obs in self.observers:
            try:
                obs.close(ok)
            except Exception:  # one broken observer must not lose the record
                log.exception("observer %r failed to close", obs)
        if self._record is not None:
            self._record.close(complete=ok)
        ckpt = self.stage_dir / f"{self.scene.name}{CHECKPOINT_SUFFIX}"
        if ok and ckpt.exists():   # a complete record needs no checkpoint
            ckpt.unlink()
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
            self.stage()
            write_json(self.json_path, {**meta, **self.summary})
        if not ok and self._staged and self._complete_set_exists():
            # the previous complete run's set stays; this run's files stay in the staging folder
            # (--resume continues from there; the next run that completes replaces both)
            self.kept_in = self.stage_dir
            log.info("kept this incomplete run's files in %s; the previous complete run's set in %s is "
                     "untouched", self.stage_dir, self.out_dir)
            return []
        self.kept_in = self.out_dir if self._staged else None
        return self._publish()

    def _complete_set_exists(self) -> bool:
        """Whether ``out_dir`` holds a complete run of this scene (its NAME.json says so)."""
        js = self.final_paths[".json"]
        try:
            return bool(json.loads(js.read_text()).get("complete")) if js.is_file() else False
        except (OSError, ValueError, AttributeError):
            return False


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


class Terminated(BaseException):
    """Raised from the SIGTERM handler so that cleanup runs as for Ctrl-C."""


_Terminated = Terminated  # the name earlier versions used


class Scene:
    """A named scene: its parameter class, quick preset and run function.

    Parameters
    ----------
    name : str
        File stem of the outputs (``NAME.h5`` ...): letters, digits and underscores.
    params : type of Config
        The frozen parameter dataclass.
    run : callable
        ``run(ctx: RunContext) -> None``.
    quick : mapping
        Overrides applied by ``--quick`` (the small preset the tests use).
    doc : str
        One line on what the scene shows (``emtaichi list``, ``--help``).
    needs : callable, optional
        ``needs(params) -> Needs``: the memory and disk the run takes, checked before it starts.
    plot : callable, optional
        ``plot(record, summary) -> matplotlib Figure``: the scene's figure redrawn from a finished
        record (``emtaichi plot NAME.h5``).
    """

    def __init__(self, name: str, params: type[Config], run: Callable[[RunContext], None],
                 quick: Mapping[str, Any] | None = None, doc: str = "",
                 needs: Callable[[Config], Needs] | None = None,
                 plot: Callable[..., Any] | None = None) -> None:
        if not SCENE_NAME.match(name):
            raise ValueError(f"scene name must be letters, digits and underscores, got {name!r}")
        self.name = name
        self.params = params
        self.run = run
        self.quick = dict(quick or {})
        self.doc = doc
        self.needs = needs
        self.plot = plot
        #: where the last run's files were left (RunContext.kept_in)
        self.kept_in: Path | None = None
        #: whether ``run`` writes checkpoints (marked with :func:`emtaichi.run.checkpoint.resumable`)
        self.resumable = is_resumable(run)
        # Validate the quick preset now: a broken preset is a programming error, found at import.
        params.check_presets()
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
            f"usage: emtaichi run {self.name} [--quick] [--out DIR] [--set key=value ...] "
            f"[--no-rerun] [--log-level LEVEL]" + (" [--resume] [--checkpoint-every SECONDS]"
                                                   if self.resumable else ""),
            f"       python scenes/{self.name}.py [same options]   (in a source checkout)",
            "",
            f"{self.name}: {self.doc}" if self.doc else self.name,
            "",
            "options:",
            "  --quick            the small preset used by the tests: "
            + (", ".join(f"{k}={v}" for k, v in self.quick.items()) or "(none)"),
            f"  --out DIR          output folder (default {DEFAULT_OUT}/): NAME.h5, NAME.rrd, NAME.json, "
            "NAME.png, replacing an earlier run's set",
            "  --set key=value    set a parameter (repeatable)",
            "  --no-rerun         do not write the rerun recording",
            f"  --log-level LEVEL  {', '.join(LOG_LEVELS)} (default INFO)",
            *(["  --resume           continue the stopped run in --out from its checkpoint (same parameters)",
               f"  --checkpoint-every SECONDS  wall-clock seconds between checkpoints (default "
               f"{DEFAULT_EVERY_S:g}; 0: none); one is also written at SIGINT/SIGTERM"]
              if self.resumable else []),
            "",
            "parameters (name, default, unit, allowed values, meaning); conventions: docs/model.md",
        ]
        for name, default, unit, allowed, hlp in rows:
            lines.append(f"  {name:<{w[0]}}  {default:<{w[1]}}  {unit:<{w[2]}}  {allowed}. {hlp}")
        if self.params.PRESETS:
            lines += ["", "presets (--set preset=NAME; a --set of one of these parameters still overrides it; "
                      "measured error and cost: docs/accuracy.md):"]
            for name, values in self.params.PRESETS.items():
                lines.append(f"  {name:<9} " + (", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                                          for k, v in values.items()) or "(the defaults)"))
        return "\n".join(lines)

    def _parser(self) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=self.name, add_help=False)
        p.add_argument("--quick", action="store_true")
        p.add_argument("--out", default=DEFAULT_OUT)
        p.add_argument("--set", action="append", default=[], metavar="key=value")
        p.add_argument("--no-rerun", action="store_true")
        p.add_argument("--log-level", default="INFO")
        p.add_argument("--resume", action="store_true")
        p.add_argument("--checkpoint-every", default=None)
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
    def preflight(self, out_dir: os.PathLike | str = DEFAULT_OUT, quick: bool = False,
                  overrides: Mapping[str, Any] | None = None) -> Config:
        """Every check that runs before anything is written; returns the validated parameters.

        Raises :class:`ConfigError` (one line) for a refused parameter, an unusable ``--out`` or a run
        whose estimated memory or disk exceeds what is available.
        """
        params = self.resolve(quick, overrides)
        check_out_dir(Path(out_dir))
        if self.needs is not None:
            check_needs(self.needs(params), Path(out_dir), self.name)
        return params

    def find_checkpoint(self, out_dir: os.PathLike | str, params: Config) -> tuple[Checkpoint, Path]:
        """The stopped run's checkpoint in ``out_dir`` and the folder holding it with its record (the
        staging folder of a killed run first, then ``out_dir`` where a stopped run published its set).

        Raises :class:`ConfigError` (one line, nothing touched) when the scene writes no checkpoints,
        none is there, its record is missing, unreadable or complete, or a parameter differs.
        """
        if not self.resumable:
            raise ConfigError(f"--resume: scene {self.name} writes no checkpoints, so a stopped run of it "
                              "cannot be continued; run it again without --resume")
        out = Path(out_dir)
        stage = out / f".{self.name}.partial"
        fname = f"{self.name}{CHECKPOINT_SUFFIX}"
        where = next((d for d in (stage, out) if (d / fname).is_file()), None)
        if where is None:
            raise ConfigError(f"--resume: no checkpoint of {self.name} in {out} (neither {fname} nor "
                              f".{self.name}.partial/{fname}); nothing to resume, run without --resume")
        ck = read_checkpoint(where / fname)
        if ck.meta.get("scene") != self.name:
            raise ConfigError(f"--resume: {where / fname} is a checkpoint of scene {ck.meta.get('scene')!r}, "
                              f"not {self.name}")
        saved, now = ck.meta.get("params", {}), params.to_dict()
        for k in list(now) + [k for k in saved if k not in now]:
            if k not in saved or k not in now or saved[k] != now[k]:
                was = repr(saved[k]) if k in saved else "(absent)"
                got = repr(now[k]) if k in now else "(absent)"
                raise ConfigError(f"--resume: parameter {k} must equal the stopped run's {was} (its "
                                  f"checkpoint in {where}), got {got}")
        h5 = where / f"{self.name}.h5"
        from emtaichi.record.hdf5 import open_record

        try:
            with open_record(h5) as rec:
                if rec.complete:
                    raise ConfigError(f"--resume: the record {h5} is complete; nothing to resume")
                for name, shape in ck.layout.items():
                    if name not in rec.file or (shape and rec.file[name].shape[0] < shape[0]):
                        raise ConfigError(f"--resume: the record {h5} lacks {name} as its checkpoint "
                                          "counts it (not the record of that checkpoint)")
        except (OSError, RuntimeError) as exc:
            raise ConfigError(f"--resume: the stopped run's record {h5} is missing or unreadable "
                              f"({exc}), so its checkpoint cannot be continued; run again without --resume "
                              "to start over (that removes the stopped run's files)") from None
        return ck, where

    def execute(self, out_dir: os.PathLike | str = DEFAULT_OUT, quick: bool = False,
                overrides: Mapping[str, Any] | None = None, rerun: bool = True, resume: bool = False,
                checkpoint_every: float | None = None) -> RunResult:
        """Validate, run and record the scene; returns the output paths and summary.

        Raises :class:`ConfigError` before anything is written when a parameter is refused (see
        :meth:`preflight`). The outputs replace an earlier run's set in ``out_dir`` when the run ends.
        ``resume``: continue the stopped run in ``out_dir`` from its checkpoint (:meth:`find_checkpoint`);
        ``checkpoint_every``: wall-clock seconds between checkpoints of a resumable scene (default
        :data:`~emtaichi.run.checkpoint.DEFAULT_EVERY_S`, 0: none).
        """
        params = self.preflight(out_dir, quick, overrides)
        every = DEFAULT_EVERY_S if checkpoint_every is None else check_every(checkpoint_every)
        lock = OutputLock(Path(out_dir), self.name).acquire()    # held until the outputs are in place
        try:
            return self._execute_locked(params, Path(out_dir), quick, rerun, resume, every)
        finally:
            lock.release()

    def _execute_locked(self, params, out_dir: Path, quick, rerun, resume, every) -> RunResult:
        self.kept_in = None
        ckpt, where = self.find_checkpoint(out_dir, params) if resume else (None, None)
        ctx = RunContext(self, params, Path(out_dir), quick, rerun=rerun, resume=ckpt, checkpoint_every=every)
        log.info("scene %s: %s", self.name, ", ".join(f"{k}={v}" for k, v in params.to_dict().items()))
        if ckpt is not None:
            log.info("resuming the stopped run in %s from its checkpoint at t = %.6g s (step %d, %d frames)",
                     where, ckpt.t, ckpt.step, ckpt.meta.get("frames", 0))
        t0 = time.perf_counter()
        ok = False
        error = None
        previous = {}
        try:
            if _in_main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    previous[sig] = signal.signal(sig, ctx._on_signal)
            ctx.observers.extend(default_observers(ctx))
            if ckpt is not None:
                ctx._prepare_resume(where)
            self.run(ctx)
            ctx.raise_if_stopped()  # a signal whose exception was swallowed still ends the run unclean
            ok = True
        except KeyboardInterrupt:
            error = "interrupted by SIGINT (Ctrl-C)"
            raise
        except Terminated as exc:
            error = str(exc)
            raise
        except BaseException as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            wall = time.perf_counter() - t0
            wrote = ctx._staged or ctx._record is not None
            try:
                ctx._finish(ok, wall, error)
            finally:
                self.kept_in = ctx.kept_in
            if ok or wrote:
                log.info("scene %s %s in %.1f s", self.name, "finished" if ok else "FAILED", wall)
        return RunResult(self.name, params, ctx.final_paths[".h5"], ctx.final_paths[".rrd"],
                         ctx.final_paths[".json"], ctx.final_paths[".png"], ctx.summary, wall)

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
        level = str(args.log_level).upper()
        if level not in LOG_LEVELS:
            _say(f"{self.name}: --log-level must be one of {', '.join(LOG_LEVELS)}, got {args.log_level!r}")
            return 2
        setup_logging(level)
        if rest:
            _say(f"{self.name}: unrecognised arguments: {' '.join(rest)} (see --help)")
            return 2
        out = Path(args.out).expanduser()
        self.kept_in = None

        def where():   # where an ended run's files are, once it has ended
            if self.kept_in is not None and self.kept_in != out:
                return f"in {self.kept_in}; the previous complete run's set in {out} is untouched"
            return f"in {out}"

        try:
            overrides = self._parse_sets(args.set)
            if (args.resume or args.checkpoint_every is not None) and not self.resumable:
                raise ConfigError(f"{'--resume' if args.resume else '--checkpoint-every'}: scene {self.name} "
                                  "writes no checkpoints, so a stopped run of it cannot be continued")
            result = self.execute(out, args.quick, overrides, rerun=not args.no_rerun, resume=args.resume,
                                  checkpoint_every=args.checkpoint_every)
        except ConfigError as exc:
            _say(f"{self.name}: {exc}")
            return 2
        except KeyboardInterrupt:
            _say(f"{self.name}: interrupted; what was written is kept with complete=false {where()}"
                 + self._resume_hint(self.kept_in or out))
            return 130
        except Terminated:
            _say(f"{self.name}: terminated; what was written is kept with complete=false {where()}"
                 + self._resume_hint(self.kept_in or out))
            return 143
        except MemoryError:
            _say(f"{self.name}: ran out of memory; choose smaller sizes (see --help)")
            return 1
        except OSError as exc:
            log.debug("output error", exc_info=True)
            _say(f"{self.name}: cannot write the outputs: {exc}")
            return 1
        except Exception as exc:
            log.debug("the run failed", exc_info=True)
            _say(f"{self.name}: failed: {type(exc).__name__}: {exc}{_where(exc)}; what was written is "
                 f"kept with complete=false {where()} (the traceback: --log-level DEBUG)")
            return 1
        for path in (result.h5, result.rrd, result.json, result.png):
            if path.exists():
                log.info("wrote %s", path)
        return 0


    def _resume_hint(self, out: Path) -> str:
        ck = out / f"{self.name}{CHECKPOINT_SUFFIX}"
        if not ck.is_file():
            return ""
        try:
            t = read_checkpoint(ck).t
        except ConfigError:
            return ""
        return f"; its checkpoint at t = {t:.6g} s continues it with --resume (same parameters)"


def _where(exc: BaseException) -> str:
    """`` at file:line`` of the innermost frame of a traceback."""
    tb = exc.__traceback__
    if tb is None:
        return ""
    while tb.tb_next is not None:
        tb = tb.tb_next
    return f" (at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno})"


def _say(line: str) -> None:
    """One line for the user on stderr (command-line errors are not log records)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def setup_logging(level: str = "INFO") -> None:
    lvl = getattr(logging, str(level).upper(), None)
    if not isinstance(lvl, int):
        lvl = logging.INFO
    logging.basicConfig(level=lvl, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
