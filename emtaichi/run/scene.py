"""A scene and its command line: every scene script and ``emtaichi run NAME`` go through here (docs/model.md,
section 8).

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
available (:mod:`emtaichi.run.outputs`). A bad value exits with status 2 and one line on stderr. A run
holds a lock on its scene's outputs in ``DIR`` (:class:`~emtaichi.run.outputs.OutputLock`), writes into
``DIR/.NAME.partial/`` and, when it ends, replaces the previous run's set (:mod:`emtaichi.run.context`); a
check that refuses a value inside ``run`` before the first output (a time step, say) leaves the folder
untouched.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from emtaichi.core.config import Config, ConfigError
from emtaichi.run.checkpoint import (CHECKPOINT_SUFFIX, DEFAULT_EVERY_S, Checkpoint, check_every, is_resumable,
                                     read_checkpoint)
from emtaichi.run.context import RunContext, RunResult, Terminated
from emtaichi.run.outputs import Needs, OutputLock, check_needs, check_out_dir, check_out_name

log = logging.getLogger(__name__)

# RunContext, RunResult, Terminated (emtaichi.run.context) and Needs (emtaichi.run.outputs) are
# re-exported for the scene modules that import them from here
__all__ = ["Scene", "RunContext", "RunResult", "Terminated", "Needs", "DEFAULT_OUT", "LOG_LEVELS",
           "setup_logging"]

DEFAULT_OUT = "fields"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
SCENE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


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
            f"[--no-rerun] [--log-level LEVEL]" + (" [--resume | --restart] [--checkpoint-every SECONDS]"
                                                   if self.resumable else ""),
            f"       python scenes/{self.name}.py [same options]   (in a source checkout)",
            "",
            f"{self.name}: {self.doc}" if self.doc else self.name,
            "",
            "options:",
            "  --quick            the small preset used by the tests: "
            + (", ".join(f"{k}={v}" for k, v in self.quick.items()) or "(none)"),
            f"  --out DIR          output folder (default {DEFAULT_OUT}/): NAME.h5, NAME.rrd, NAME.json, "
            "NAME.png, replacing an earlier run's set (a --quick run never replaces a full run's)",
            "  --set key=value    set a parameter (repeatable)",
            "  --no-rerun         do not write the rerun recording",
            f"  --log-level LEVEL  {', '.join(LOG_LEVELS)} (default INFO)",
            *(["  --resume           continue the stopped run in --out from its checkpoint (same parameters)",
               "  --restart          start over where a stopped run left a checkpoint, discarding it (without "
               "--resume or --restart such a run is refused)",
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
        p.add_argument("--restart", action="store_true")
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
        check_out_dir(out_dir)
        if self.needs is not None:
            check_needs(self.needs(params), Path(out_dir), self.name)
        return params

    def stopped_checkpoint(self, out_dir: os.PathLike | str) -> Path | None:
        """The checkpoint a stopped run of this scene left in ``out_dir`` (in its partial folder, or
        moved into ``out_dir`` with its set), or None."""
        out = Path(out_dir)
        fname = f"{self.name}{CHECKPOINT_SUFFIX}"
        return next((d / fname for d in (RunContext.stage_dir_of(out, self.name), out)
                     if (d / fname).is_file()), None)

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
        fname = f"{self.name}{CHECKPOINT_SUFFIX}"
        found = self.stopped_checkpoint(out)
        if found is None:
            raise ConfigError(f"--resume: no checkpoint of {self.name} in {out} (neither {fname} nor "
                              f"{RunContext.stage_dir_of(out, self.name).name}/{fname}); nothing to resume, "
                              "run without --resume")
        where = found.parent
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
                              f"({exc}), so its checkpoint cannot be continued; run again with --restart "
                              "instead of --resume to start over (that removes the stopped run's files)") from None
        return ck, where

    def execute(self, out_dir: os.PathLike | str = DEFAULT_OUT, quick: bool = False,
                overrides: Mapping[str, Any] | None = None, rerun: bool = True, resume: bool = False,
                checkpoint_every: float | None = None, restart: bool = False) -> RunResult:
        """Validate, run and record the scene; returns the output paths and summary.

        Raises :class:`ConfigError` before anything is written when a parameter is refused (see
        :meth:`preflight`). The outputs replace an earlier run's set in ``out_dir`` when the run ends.
        ``resume``: continue the stopped run in ``out_dir`` from its checkpoint (:meth:`find_checkpoint`);
        ``checkpoint_every``: wall-clock seconds between checkpoints of a resumable scene (default
        :data:`~emtaichi.run.checkpoint.DEFAULT_EVERY_S`, 0: none); ``restart``: start over where a
        stopped run left a checkpoint (discarding it; without ``resume`` or ``restart`` such a run is
        refused, :meth:`check_replaces`).
        """
        params = self.preflight(out_dir, quick, overrides)
        every = DEFAULT_EVERY_S if checkpoint_every is None else check_every(checkpoint_every)
        if resume and restart:
            raise ConfigError("--resume continues the stopped run, --restart discards it: give one")
        lock = OutputLock(Path(out_dir), self.name).acquire()    # held until the outputs are in place
        try:
            return self._execute_locked(params, Path(out_dir), quick, rerun, resume, every, restart)
        finally:
            lock.release()

    def check_replaces(self, out_dir: os.PathLike | str, quick: bool, restart: bool = False) -> None:
        """Refuse (one-line :class:`ConfigError`, nothing touched) a new run that would lose work in
        ``out_dir``: a ``--quick`` run where a complete full run's set lies (it would replace it), and,
        without ``restart``, a run where a stopped run left its checkpoint (``--resume`` continues it)."""
        out = Path(out_dir)
        own = self._set_config(out)
        if quick and own is not None and own[0] and not own[1].get("quick", False):
            raise ConfigError(f"--quick would replace the full run's set of {self.name} in {out} (its "
                              f"{self.name}.h5 is complete and not quick): give another --out for the quick "
                              f"run (e.g. --out {out / 'quick'})")
        if restart:
            return
        found = self.stopped_checkpoint(out)
        if found is not None:
            try:
                ck = read_checkpoint(found)
                at = f"at t = {ck.t:.6g} s (step {ck.step}) "
            except ConfigError:
                at = ""
            raise ConfigError(f"{out} holds the checkpoint of a stopped run of {self.name} {at}({found}): "
                              "--resume continues it, --restart discards it and starts over")

    def _set_config(self, out: Path):
        """``(complete, config)`` of the scene's record in ``out``, or None when there is none readable."""
        from emtaichi.record.hdf5 import open_record

        h5 = out / f"{self.name}.h5"
        if not h5.is_file():
            return None
        try:
            with open_record(h5) as rec:
                return rec.complete, dict(rec.config)
        except (OSError, RuntimeError, ValueError):
            return None

    def _execute_locked(self, params, out_dir: Path, quick, rerun, resume, every, restart=False) -> RunResult:
        self.kept_in = None
        if not resume:
            self.check_replaces(out_dir, quick, restart)
        ckpt, where = self.find_checkpoint(out_dir, params) if resume else (None, None)
        ctx = RunContext(self, params, Path(out_dir), quick, rerun=rerun, resume=ckpt, checkpoint_every=every)
        log.info("scene %s: %s", self.name, ", ".join(f"{k}={v}" for k, v in params.to_dict().items()))
        if ckpt is not None:
            log.info("resuming the stopped run in %s from its checkpoint at t = %.6g s (step %d, %d frames)",
                     where, ckpt.t, ckpt.step, ckpt.meta.get("frames", 0))
        return ctx.run_scene(where)    # sets self.kept_in, however the run ends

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
        try:
            check_out_name(args.out)    # before Path() turns an empty name into the current folder
        except ConfigError as exc:
            _say(f"{self.name}: {exc}")
            return 2
        out = Path(args.out).expanduser()
        self.kept_in = None

        def where():   # where an ended run's files are, once it has ended
            if self.kept_in is not None and self.kept_in != out:
                return f"in {self.kept_in}; the previous complete run's set in {out} is untouched"
            return f"in {out}"

        try:
            overrides = self._parse_sets(args.set)
            if (args.resume or args.restart or args.checkpoint_every is not None) and not self.resumable:
                opt = '--resume' if args.resume else '--restart' if args.restart else '--checkpoint-every'
                raise ConfigError(f"{opt}: scene {self.name} writes no checkpoints, so a stopped run of it "
                                  "cannot be continued")
            result = self.execute(out, args.quick, overrides, rerun=not args.no_rerun, resume=args.resume,
                                  checkpoint_every=args.checkpoint_every, restart=args.restart)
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


def setup_logging(level: str = "INFO") -> None:
    lvl = getattr(logging, str(level).upper(), None)
    if not isinstance(lvl, int):
        lvl = logging.INFO
    logging.basicConfig(level=lvl, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    # --log-level DEBUG is for emtaichi's own records: other libraries' debug lines (matplotlib's font
    # manager alone writes hundreds) stay out, their INFO and above pass as before
    for h in logging.getLogger().handlers:
        if not any(isinstance(f, _OwnDebugOnly) for f in h.filters):
            h.addFilter(_OwnDebugOnly())


class _OwnDebugOnly(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.INFO or record.name.split(".")[0] == "emtaichi"
