"""The run context: what a scene's ``run(ctx)`` works with while it runs, from the first output to the end
of the run (docs/model.md, section 8).

:class:`RunContext` stages the outputs in ``DIR/.NAME.partial/``, opens the record (:attr:`RunContext.record`),
shows each frame to the observers and to the streamed analyses, writes checkpoints
(:meth:`RunContext.checkpoints`) and prepares a resume, initialises Taichi, draws progress bars, turns
SIGINT/SIGTERM into the end of the run (:class:`Terminated`) and, when the run ends, publishes its output
set (:meth:`RunContext.run_scene`, :class:`RunResult`).

When it ends, the run replaces the previous run's ``NAME.h5``, ``.rrd``, ``.json`` and ``.png`` in ``DIR``
as a set, so a folder never mixes two runs. A run that fails or is interrupted (exception, SIGINT, SIGTERM)
closes its record with ``complete = False`` and its observers properly, and still writes ``NAME.json`` with
``"complete": false``; where ``DIR`` already holds a complete run of the scene, that set is left as it is
and the incomplete run's files stay in ``DIR/.NAME.partial/`` (``--resume`` continues from there; the next
run that completes replaces both).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from emtaichi import __version__
from emtaichi.core.config import Config, ConfigError
from emtaichi.record.meta import write_json
from emtaichi.record.observer import Observer, StreamedAnalysis
from emtaichi.run.checkpoint import CHECKPOINT_SUFFIX, DEFAULT_EVERY_S, Checkpoint, Checkpointer
from emtaichi.run.outputs import OUTPUT_SUFFIXES
from emtaichi.run.progress import Progress

log = logging.getLogger(__name__)

__all__ = ["RunContext", "RunResult", "Terminated", "default_observers"]

# Scenes run headless (CI, batch jobs): figures are files, never windows.
os.environ.setdefault("MPLBACKEND", "Agg")


#: Taichi's offline kernel cache may grow to this (bytes). Its default, 100 MB, holds fewer kernels than
#: the scenes compile between them; past it the cache evicts a quarter (LRU), and the evicted kernels
#: compile again on their next run (tens of seconds for a 3D scene)
OFFLINE_CACHE_BYTES = 1 << 30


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
    scene : emtaichi.run.scene.Scene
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

    @staticmethod
    def stage_dir_of(out_dir: Path, name: str) -> Path:
        """Where a run of scene ``name`` into ``out_dir`` writes until it completes (``.NAME.partial``)."""
        return Path(out_dir) / f".{name}.partial"

    def __init__(self, scene, params: Config, out_dir: Path, quick: bool,
                 rerun: bool = True, resume: Checkpoint | None = None,
                 checkpoint_every: float = DEFAULT_EVERY_S) -> None:
        self.scene = scene
        self.params = params
        self.quick = quick
        self.rerun = rerun
        self.out_dir = Path(out_dir)
        name = scene.name
        self.stage_dir = self.stage_dir_of(self.out_dir, name)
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
        self._stop_signal = None     # set by the SIGINT/SIGTERM handler during run_scene()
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
                if (self.stage_dir / f"{self.scene.name}{CHECKPOINT_SUFFIX}").exists():   # --restart
                    log.warning("discarding the checkpoint of that run in %s (--restart)", self.stage_dir)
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

    def activation_maps(self, field: str = "U", level: float = 1.0, level_repol: float | None = None,
                        refractory: float = 0.0, radius: int = 2, t_from: float | None = None,
                        max_jump: float | str | None = None):
        """Activation, APD and conduction-velocity maps of the recorded ``field``, beat by beat, written
        into the record (``/analysis/activation/``) and the summary (``activation``); returns them
        (:class:`~emtaichi.analysis.activation.ActivationMaps`).

        The record's frames are read one at a time (a slab's voltage is never held whole), so the
        activation times are interpolated between frames: their error is a fraction of the record's
        cadence, and the conduction velocity's much less (docs/analysis.md). ``t_from``: frames before
        it are left out (a stimulus' artefact); ``max_jump``: see
        :func:`~emtaichi.analysis.activation.conduction_velocity`.
        """
        from emtaichi.analysis.activation import Crossings, activation_maps
        from emtaichi.record.movie_files import write_activation

        rec = self.record
        rec.flush()
        ds = rec.file[f"fields/{field}"]
        times = rec.file["time"][()]
        first = times.size - ds.shape[0]          # a field that starts later covers the last frames
        grid = str(ds.attrs.get("grid", "grid"))
        coords = [v for k, v in sorted(self.grid(grid).items()) if k in "xyz"]
        crossings = Crossings(level, level_repol)
        for k in range(ds.shape[0]):
            if t_from is None or times[first + k] >= t_from - 1e-12:
                crossings.add(times[first + k], ds[k])
        maps = activation_maps(crossings, None, coords, level, refractory=refractory, radius=radius,
                               max_jump=max_jump)
        length = str(rec.file[f"{grid}/x"].attrs.get("units", "m"))
        time_units = str(rec.file["time"].attrs.get("units", "s"))
        write_activation(rec, maps, time_units, length, grid=grid)
        self.summary["activation"] = dict(maps.summary(length, time_units), field=field)
        return maps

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

        # ti.init prints "[Taichi] Starting on arch=..." unconditionally; it would precede a scene's
        # one-line refusal of its parameters, and the log line below says the same
        kwargs.setdefault("offline_cache_max_size_of_files", OFFLINE_CACHE_BYTES)
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(arch=getattr(ti, arch), default_fp=getattr(ti, precision), offline_cache=True,
                    log_level=ti.WARN, **kwargs)
        # the version banner Taichi prints on import is switched off by the command line (it would
        # come before a one-line refusal); the run's log says it here, once Taichi is needed
        log.info("Taichi %s on %s, default float %s; each kernel compiles on its first use (the first run "
                 "of a 3D scene on a machine: minutes; its cache then serves later runs of the same "
                 "parameters, a --resume once it has compiled its own), while the progress line says "
                 "\"compiling kernels\"", ".".join(map(str, ti.__version__)), arch, precision)
        self._taichi = precision
        # Taichi 1.7 formats an error message's source position for every AST node it transforms,
        # about half of every kernel's front end, in every process: memoised (same IR, same cache keys)
        from emtaichi.run.taichi_frontend import install

        install()
        # the setup's kernels (a scene's subsystems, the mechanics mode's check) compile before any
        # progress bar exists: say so now (a first run spends tens of seconds there)
        logging.getLogger("emtaichi.run.progress").info("%s: compiling kernels (setup)", self.scene.name)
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
        """SIGINT/SIGTERM handler: remember the signal and raise at once, or, inside the checkpointed
        time loop, say at once that the run stops at the end of the step (after its checkpoint); a
        second signal meanwhile stops it at once.

        The exception can be swallowed when the signal lands inside a finaliser (``__del__``, a weakref
        callback), so the run also checks the remembered signal at every frame and at its end. Python
        runs this handler between bytecodes only: a kernel Taichi is compiling (or one long numeric call)
        delays it until it returns, which the progress line says ("compiling kernels").
        """
        again = self._stop_signal is not None
        self._stop_signal = signum
        ck = self._checkpointer
        if ck is not None and ck.active:
            if again:
                ck.stop_now(f"by a second {signal.Signals(signum).name}")
            log.warning("%s: stopping at the end of this step, once its checkpoint is written; %s again "
                        "stops at once (%s)", signal.Signals(signum).name, signal.Signals(signum).name,
                        ck.kept().replace(" for --resume", ""))
            return
        self.raise_if_stopped()

    def poll_stop(self) -> None:
        """A point inside a long phase of a step (a start's solve between two of its iterations, a long
        analysis) where the run may stop: a signal already received stops it here, at once, keeping the
        last checkpoint (the step cannot be checkpointed half done). Pass it as a solver's callback."""
        if self._stop_signal is None:
            return
        ck = self._checkpointer
        if ck is not None and ck.active:
            ck.stop_now("inside a step (a long phase of it, polled)")
        self.raise_if_stopped()

    def solver_callback(self, what: str, every_s: float = 5.0):
        """A solver's ``callback(step, residual)`` for a long solve inside a step (a mechanics start):
        it stops the run at a signal (:meth:`poll_stop`) and shows ``what``, the step and the residual
        in place of the progress line's ETA, at most every ``every_s`` wall seconds."""
        last = [-math.inf]

        def callback(step, residual):
            self.poll_stop()
            now = time.perf_counter()
            if self._progress and now - last[0] >= every_s:
                last[0] = now
                self._progress[-1].note(f"{what}: step {step}, residual {residual:.1e}")

        return callback

    def raise_if_stopped(self) -> None:
        sig = self._stop_signal
        if sig is None:
            return
        if self._checkpointer is not None and self._checkpointer.active:
            return   # the checkpointer stops the run at the end of the step, after its checkpoint
        if sig == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(f"terminated by {signal.Signals(sig).name}")

    # -- the run --------------------------------------------------------------------------------------
    def run_scene(self, where: Path | None = None) -> "RunResult":
        """Run the scene's ``run(ctx)`` in this context, and end the run however it ends.

        SIGINT and SIGTERM (in the main thread) stop the run (:meth:`raise_if_stopped`); the default
        observers are attached first and, when resuming, the stopped run's outputs are brought in from
        ``where``. At the end, or at an exception (raised again), the observers, the record and
        ``NAME.json`` are closed and the output set is published; ``scene.kept_in`` says where its files
        are (:attr:`kept_in`).
        """
        scene = self.scene
        t0 = time.perf_counter()
        ok = False
        error = None
        previous = {}
        try:
            if _in_main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    previous[sig] = signal.signal(sig, self._on_signal)
            self.observers.extend(default_observers(self))
            if self._resume is not None:
                self._prepare_resume(where)
            scene.run(self)
            self.raise_if_stopped()  # a signal whose exception was swallowed still ends the run unclean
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
            wrote = self._staged or self._record is not None
            try:
                self._finish(ok, wall, error)
            finally:
                scene.kept_in = self.kept_in
            if ok or wrote:
                log.info("scene %s %s in %.1f s", scene.name, "finished" if ok else "FAILED", wall)
        return RunResult(scene.name, self.params, self.final_paths[".h5"], self.final_paths[".rrd"],
                         self.final_paths[".json"], self.final_paths[".png"], self.summary, wall)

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
        summary = None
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
            summary = {**meta, **self.summary}
        if self._record is not None:
            if summary is not None:   # the record's own copy: no NAME.json beside it is taken for it
                try:
                    self._record.set_summary(summary)
                except Exception:     # the record is what matters; NAME.json still carries the summary
                    log.exception("the summary could not be kept in the record")
            self._record.close(complete=ok)
            if ok:
                self._write_xdmf()
        ckpt = self.stage_dir / f"{self.scene.name}{CHECKPOINT_SUFFIX}"
        if ok and ckpt.exists():   # a complete record needs no checkpoint
            ckpt.unlink()
        if summary is not None:
            self.stage()
            write_json(self.json_path, summary)
        if not ok and self._staged and self._complete_set_exists():
            # the previous complete run's set stays; this run's files stay in the staging folder
            # (--resume continues from there; the next run that completes replaces both)
            self.kept_in = self.stage_dir
            log.info("kept this incomplete run's files in %s; the previous complete run's set in %s is "
                     "untouched", self.stage_dir, self.out_dir)
            return []
        self.kept_in = self.out_dir if self._staged else None
        return self._publish()

    def _write_xdmf(self) -> None:
        """A 3D record's ParaView sidecars (NAME.xdmf, NAME.xdmf.h5), published with the set; a failure
        costs the sidecars only, never the record."""
        from emtaichi.record.xdmf import write_xdmf

        try:
            write_xdmf(self.h5_path)
        except Exception as exc:   # the record is complete and stays so: one line, no traceback
            log.warning("the ParaView sidecars of %s could not be written (%s: %s); emtaichi xdmf writes "
                        "them later", self.h5_path.name, type(exc).__name__, exc)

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


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()

