"""Checkpoints of a running scene and the resume of a stopped run (docs/hard_cases.md, "Checkpoints and
resume").

A checkpoint is one file, ``NAME.ckpt.npz`` beside the staged record (``DIR/.NAME.partial/``): numpy
copies of the simulation's state (every mutable Taichi field and the scalar counters of each subsystem,
from their ``state_dict()``), the time loop's position (:class:`~emtaichi.run.driver.Driver`: step count,
events done), the scene's analysis buffers (the lists it fills frame by frame), and in ``meta`` the
scene, its parameters and the length of every dataset of the record at that moment. It is written
atomically (a ``.tmp`` file, fsync, ``os.replace``), so a checkpoint on disk is always whole: a
``kill -9`` loses at most the steps since the last one.

A scene supports checkpoints by marking its run function with :func:`resumable` and, once it has built
its subsystems, asking the runner for a :class:`Checkpointer`::

    ck = ctx.checkpoints(driver=drv, parts={"em": em}, buffers={"times": times, "kinetic": kinetic})
    with ck:                      # restores the stopped run's state first when resuming
        drv.run(progress=..., stop=ctx.raise_if_stopped)

The checkpointer writes on a wall-clock cadence (``--checkpoint-every SECONDS``, default
:data:`DEFAULT_EVERY_S`), at the loop's last step, and at SIGINT/SIGTERM: inside the ``with`` block a
signal only sets the runner's stop flag; the step in progress completes, the checkpoint is written and
then the run stops as it always does (record closed with ``complete = false``). Constant fields
(diffusion coefficients, lookup tables, fiber layers) are not saved: they are rebuilt from the
parameters, which a resume must repeat exactly.

This module imports neither Taichi nor h5py at module level (the subsystems' ``state_dict`` methods use
:mod:`emtaichi.core.state`; the record is reached through the runner).
"""

import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["CHECKPOINT_SUFFIX", "DEFAULT_EVERY_S", "Checkpoint", "Checkpointer", "resumable",
           "is_resumable", "write_checkpoint", "read_checkpoint",
           "check_every"]

#: File name of a scene's checkpoint: ``NAME`` + this.
CHECKPOINT_SUFFIX = ".ckpt.npz"
#: Default wall-clock interval between checkpoints (s): a few seconds of writing per interval even for
#: the seed's slab (tens of MB of state), at most five minutes lost to a ``kill -9``.
DEFAULT_EVERY_S = 300.0
FORMAT = 1
_META = "__meta__"
_ARRAY = "__array__"


def resumable(run: Callable) -> Callable:
    """Mark a scene's ``run(ctx)`` as writing checkpoints (so ``--resume`` is accepted for it)."""
    run.resumable = True
    return run


def is_resumable(run: Callable) -> bool:
    return bool(getattr(run, "resumable", False))


def check_every(value) -> float:
    """``--checkpoint-every``: seconds > 0, or 0 for no checkpoints (ConfigError otherwise)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (math.isfinite(v) and v >= 0):
        raise ConfigError(f"--checkpoint-every must be a number of seconds >= 0 (0: no checkpoints), "
                          f"got {value!r}")
    return v


# -- the file -------------------------------------------------------------------------------------------
def _split(state: Any, arrays: dict, prefix: str) -> Any:
    """The JSON tree of ``state`` with every array replaced by ``{"__array__": key}`` (into ``arrays``)."""
    if isinstance(state, np.ndarray):
        key = prefix or "root"
        arrays[key] = state
        return {_ARRAY: key}
    if isinstance(state, Mapping):
        return {str(k): _split(v, arrays, f"{prefix}/{k}" if prefix else str(k)) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return [_split(v, arrays, f"{prefix}/{i}") for i, v in enumerate(state)]
    if isinstance(state, np.generic):
        return state.item()
    if state is None or isinstance(state, (bool, int, float, str)):
        return state
    raise TypeError(f"checkpoint state {prefix!r}: cannot store a {type(state).__name__}")


def _join(tree: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    if isinstance(tree, dict):
        if set(tree) == {_ARRAY}:
            return arrays[tree[_ARRAY]]
        return {k: _join(v, arrays) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_join(v, arrays) for v in tree]
    return tree


def write_checkpoint(path: os.PathLike | str, state: Mapping[str, Any], meta: Mapping[str, Any]) -> int:
    """Write ``state`` (nested dicts and lists of arrays and scalars) and ``meta`` to ``path``
    atomically: a ``.tmp`` file beside it, fsync, ``os.replace``, fsync of the folder. Returns the
    bytes written."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    tree = _split(dict(state), arrays, "")
    payload = {f"a{i}": a for i, a in enumerate(arrays.values())}   # npz member names: plain
    text = json.dumps(dict(meta, format=FORMAT, state=_rename(tree, dict(zip(arrays, payload)))),
                      allow_nan=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **{_META: np.array(text)}, **payload)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # a folder that cannot be opened for fsync (some file systems): the replace stands
        pass
    return path.stat().st_size


def _rename(tree: Any, names: Mapping[str, str]) -> Any:
    if isinstance(tree, dict):
        if set(tree) == {_ARRAY}:
            return {_ARRAY: names[tree[_ARRAY]]}
        return {k: _rename(v, names) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_rename(v, names) for v in tree]
    return tree


class Checkpoint:
    """A checkpoint read from disk: :attr:`meta` (scene, params, t, step, record layout...) and, loaded
    on first use, :attr:`state`."""

    def __init__(self, path: os.PathLike | str, meta: dict) -> None:
        self.path = Path(path)
        self.meta = meta
        self._state = None

    @property
    def state(self) -> dict:
        if self._state is None:
            with np.load(self.path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files if k != _META}
            self._state = _join(self.meta["state"], arrays)
        return self._state

    @property
    def step(self) -> int:
        return int(self.meta.get("step", 0))

    @property
    def t(self) -> float:
        return float(self.meta.get("t", 0.0))

    @property
    def layout(self) -> dict[str, list[int]]:
        return {k: list(v) for k, v in self.meta.get("record", {}).items()}


def read_checkpoint(path: os.PathLike | str) -> Checkpoint:
    """The checkpoint at ``path`` (its meta only; the arrays load on first use). ConfigError when the
    file is not a readable checkpoint."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z[_META][()]))
    except Exception as exc:  # zip, npz or JSON errors alike: one line
        raise ConfigError(f"--resume: {path} is not a readable checkpoint ({type(exc).__name__}: {exc})") \
            from None
    if meta.get("format") != FORMAT:
        raise ConfigError(f"--resume: {path} has checkpoint format {meta.get('format')!r}, this emtaichi "
                          f"reads format {FORMAT}")
    return Checkpoint(path, meta)


# -- the scene's side -----------------------------------------------------------------------------------
class Checkpointer:
    """Saves and restores a scene's state; made by :meth:`emtaichi.run.context.RunContext.checkpoints`.

    Parameters
    ----------
    ctx : RunContext
    parts : mapping name -> object
        Objects with ``state_dict()`` and ``load_state_dict(d)`` (subsystems, the driver).
    buffers : mapping name -> list or dict
        The scene's growing analysis buffers: lists (saved as one array; restored in place as a list of
        its rows, so their element types survive) and JSON-able dicts (restored in place).
    every_s : float
        Wall-clock seconds between checkpoints; 0: none (a resume still restores).
    resume : Checkpoint, optional
        The stopped run's checkpoint, restored by :meth:`restore` (at ``with`` entry).
    last_step : int, optional
        The loop's last step (a checkpoint is written there, so a stop during the analysis that follows
        resumes after the loop).
    """

    def __init__(self, ctx, parts: Mapping[str, Any], buffers: Mapping[str, Any] | None = None,
                 every_s: float = DEFAULT_EVERY_S, resume: Checkpoint | None = None,
                 last_step: int | None = None) -> None:
        self.ctx = ctx
        self.parts = dict(parts)
        self.buffers = dict(buffers or {})
        for name, buf in self.buffers.items():
            if not isinstance(buf, (list, dict)):
                raise TypeError(f"buffer {name!r} must be a list or a dict, got {type(buf).__name__}")
        self.every_s = float(every_s)
        self.resume = resume
        self.last_step = last_step
        self.path = Path(ctx.stage_dir) / f"{ctx.scene.name}{CHECKPOINT_SUFFIX}"
        self.written = 0
        self.wall_s = 0.0
        self.held = False
        self.active = False
        self.restored = False
        self._last = time.monotonic()
        self._saved_step = None

    # -- state --------------------------------------------------------------------------------------
    def state(self) -> dict:
        st: dict[str, Any] = {"parts": {k: p.state_dict() for k, p in self.parts.items()}, "buffers": {}}
        for name, buf in self.buffers.items():
            if isinstance(buf, list):
                arr = np.asarray(buf)
                if arr.dtype == object:
                    raise TypeError(f"buffer {name!r}: a checkpoint keeps lists of numbers or of equal-length "
                                    "rows only")
                st["buffers"][name] = arr
            else:
                st["buffers"][name] = {"json": json.dumps(buf)}
        return st

    def restore(self) -> None:
        """Load the stopped run's state into the parts and buffers (nothing without ``resume``)."""
        if self.resume is None:
            return
        st = self.resume.state
        missing = [k for k in list(self.parts) + list(self.buffers)
                   if k not in st["parts"] and k not in st["buffers"]]
        if missing:
            raise ConfigError(f"--resume: the checkpoint {self.resume.path} has no state for "
                              f"{', '.join(missing)} (written by another version of the scene)")
        for name, part in self.parts.items():
            part.load_state_dict(st["parts"][name])
        for name, buf in self.buffers.items():
            saved = st["buffers"][name]
            if isinstance(buf, list):
                buf[:] = list(np.asarray(saved))
            else:
                buf.clear()
                buf.update(json.loads(saved["json"]))
        self._saved_step = self.resume.step
        self.restored = True
        log.info("resumed from %s: t = %.6g s, step %d, %d frames", self.resume.path, self.resume.t,
                 self.resume.step, self.resume.meta.get("frames", 0))

    # -- writing ------------------------------------------------------------------------------------
    def save(self, t: float, step: int, why: str = "interval") -> None:
        """Write the checkpoint of the state after ``step`` (time ``t``) now."""
        t0 = time.perf_counter()
        rec = self.ctx.record
        rec.flush()                      # the record on disk holds every frame the checkpoint counts
        meta = {"scene": self.ctx.scene.name, "params": self.ctx.params.to_dict(), "t": float(t),
                "step": int(step), "frames": int(rec.frames), "record": rec.layout(), "why": why,
                "written_unix_s": time.time(),
                "resumed_from": self.ctx.summary.get("resumed_from", [])}   # the run's resumes so far
        from emtaichi import __version__

        meta["emtaichi_version"] = __version__
        size = write_checkpoint(self.path, self.state(), meta)
        self.written += 1
        self._last = time.monotonic()
        self._saved_step = int(step)
        dt = time.perf_counter() - t0
        self.wall_s += dt
        log.info("checkpoint (%s) at t = %.6g s, step %d, %d frames: %s, %.1f MB in %.2f s", why, t, step,
                 rec.frames, self.path.name, size / 1e6, dt)

    def poll(self, t: float, step: int) -> None:
        """End of a step: write a checkpoint when one is due, and stop after it when a signal came."""
        sig = self.ctx._stop_signal
        if self.every_s > 0 and not self.held:
            last = self.last_step is not None and step >= self.last_step
            if sig is not None:
                self.save(t, step, "signal")
            elif last or time.monotonic() - self._last >= self.every_s:
                self.save(t, step, "end of the time loop" if last else "interval")
        if sig is not None:
            if self.held:
                log.warning("stopped inside a stretch that a checkpoint cannot hold (%s); %s", self.held,
                            self.kept())
            self.active = False
            self.ctx.raise_if_stopped()

    def kept(self) -> str:
        """What a stop now leaves to ``--resume``, in words: the last checkpoint, or none."""
        if self._saved_step is None:
            return "no checkpoint was written yet, so --resume cannot continue this run"
        return f"the last checkpoint (step {self._saved_step}) is kept for --resume"

    def stop_now(self, where: str) -> None:
        """Stop the run at once where no checkpoint can be written (inside a step: a long start's solve,
        a second signal): the last checkpoint stays. Raises the stop's exception."""
        log.warning("stopped %s; %s", where, self.kept())
        self.active = False
        self.ctx.raise_if_stopped()

    def hold(self, why: str | bool) -> None:
        """No checkpoint until :meth:`release` (state that is not saved is live, e.g. a solver's warm
        start between two related solves); ``why`` is logged if the run stops meanwhile."""
        self.held = why or True

    def release(self) -> None:
        self.held = False

    # -- the with block: signals wait for the end of the step ------------------------------------------
    def __enter__(self) -> "Checkpointer":
        self.restore()
        self.active = self.every_s > 0
        self._last = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        self.active = False
        if exc[0] is None:
            self.ctx.raise_if_stopped()   # a signal after the last poll
