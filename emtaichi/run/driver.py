"""One time loop for every time-stepping scene: a stepper, and handlers on cadences.

The loop is written once here and shared (in the spirit of Dedalus' ``proceed`` / ``step`` loop with
output handlers), instead of a copy in each scene::

    drv = Driver(em.step, dt=em.dt, t_end=p.t_end, t0=em.t)
    drv.before_step(lambda t, step: stimuli.apply(em.ex, t, em.dt))
    drv.every(p.output_dt, record_frame, start=p.t_record)   # fn(t, step)
    drv.at(p.t_mech, start_mechanics)                        # once, before the step that begins there
    drv.every_steps(100, watchdog)                           # fn(t, step)
    drv.run(progress=ctx.progress(p.t_end), stop=ctx.raise_if_stopped)

Times are counted in steps (``t = t0 + step dt``), so cadences do not drift with round-off: a handler
``every(T)`` runs after the steps that are multiples of ``round(T / dt)`` and whose time is at least
``start``. A stepper that keeps its own time (``Excitation.t`` adds ``dt`` at every step) can hand it
over as ``clock``: the cadences are still counted in steps, but the ``t`` the handlers, the progress bar
and the checkpoints see is the stepper's, so a scene moved onto the driver records the times it recorded
before, to the last bit::

    drv = Driver(lambda: ex.step(dt), dt, p.t_end, clock=lambda: ex.t)

The driver measures the wall time of the steps and of each handler (:attr:`timings`), so a
scene can report what its outputs cost beside its physics. Its position (step count, events done) is part
of a checkpoint (:meth:`Driver.state_dict`; :mod:`emtaichi.run.checkpoint` polls through :meth:`after_step`).
"""

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Driver"]


@dataclass
class _Handler:
    fn: Callable[[float, int], None]
    every: int
    start_step: int
    name: str
    wall: float = 0.0
    calls: int = 0


@dataclass
class _Event:
    step: int
    fn: Callable[[float, int], None]
    name: str
    done: bool = False


class Driver:
    """Advance a stepper from ``t0`` to ``t_end`` and call handlers on their cadences.

    Parameters
    ----------
    step : callable
        ``step()`` advances the state by one step of ``dt`` (e.g. :meth:`ElectroMechanics.step`).
    dt : float
        Step (s).
    t_end : float
        End time (s); the run takes ``round((t_end - t0) / dt)`` steps.
    t0 : float
        Start time (s).
    clock : callable, optional
        ``clock()`` is the time (s) after the steps taken so far as the stepper counts it (e.g.
        ``lambda: ex.t``); it is the ``t`` handed to the handlers, the progress bar and the
        checkpointer. Default: ``t0 + step dt``. The cadences are counted in steps either way.
    """

    def __init__(self, step: Callable[[], None], dt: float, t_end: float, t0: float = 0.0,
                 clock: Optional[Callable[[], float]] = None) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt must be a number > 0 s, got {dt!r}")
        if not t_end >= t0:
            raise ConfigError(f"t_end must be >= t0 = {t0:g} s, got {t_end!r}")
        self._step = step
        self._clock = clock
        self.dt = float(dt)
        self.t0 = float(t0)
        self.n_steps = int(round((t_end - t0) / dt))
        self.step_count = 0
        self._before: list[Callable[[float, int], None]] = []
        self._handlers: list[_Handler] = []
        self._events: list[_Event] = []
        self._after: list[Callable[[float, int], None]] = []
        self._step_wall0 = self._step_wall = 0.0
        self.timings: dict[str, float] = {}

    @property
    def t(self) -> float:
        """Time after the steps taken so far (s): the stepper's ``clock()`` when one was given, else
        ``t0 + step dt``."""
        if self._clock is not None:
            return self._clock()
        return self.t0 + self.step_count * self.dt

    def _step_of(self, t: float) -> int:
        return int(math.ceil((t - self.t0) / self.dt - 1e-6))

    def before_step(self, fn: Callable[[float, int], None]) -> None:
        """``fn(t, step)`` before every step (``t`` its start time), e.g. stimuli."""
        self._before.append(fn)

    def every(self, interval: float, fn: Callable[[float, int], None], start: Optional[float] = None,
              name: str = "") -> None:
        """``fn(t, step)`` after every step whose number is a multiple of ``round(interval / dt)`` and
        whose time is at least ``start`` (default ``t0``)."""
        n = int(round(interval / self.dt))
        if n < 1:
            raise ConfigError(f"cadence must be >= the step {self.dt:g} s, got {interval!r}")
        self.every_steps(n, fn, start, name)

    def every_steps(self, n: int, fn: Callable[[float, int], None], start: Optional[float] = None,
                    name: str = "") -> None:
        """``fn(t, step)`` after every ``n``-th step from ``start``."""
        if not (isinstance(n, int) and n >= 1):
            raise ConfigError(f"cadence in steps must be an integer >= 1, got {n!r}")
        s0 = 0 if start is None else max(0, self._step_of(start))
        self._handlers.append(_Handler(fn, n, s0, name or getattr(fn, "__name__", "handler")))

    def at(self, t: float, fn: Callable[[float, int], None], name: str = "") -> None:
        """``fn(t, step)`` once, before the first step that starts at or after ``t``."""
        self._events.append(_Event(max(0, self._step_of(t)), fn, name or getattr(fn, "__name__", "event")))

    def after_step(self, fn: Callable[[float, int], None]) -> None:
        """``fn(t, step)`` after every step, after its handlers (checkpoints: the state is whole)."""
        self._after.append(fn)

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The loop's position: the step count (so the time and every cadence's next call), which
        events are done, and the wall-time counters."""
        return {"step_count": self.step_count, "t0": self.t0, "dt": self.dt, "n_steps": self.n_steps,
                "events": [[ev.name, ev.step, ev.done] for ev in self._events],
                "handlers": [[h.name, h.calls, h.wall] for h in self._handlers],
                "timings": dict(self.timings), "step_wall": self._step_wall}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict` of a driver set up the same way (same step, cadences and
        events: refused otherwise)."""
        if (float(d["t0"]), float(d["dt"]), int(d["n_steps"])) != (self.t0, self.dt, self.n_steps):
            raise ConfigError(f"checkpoint of a driver with t0, dt, steps = {d['t0']:g}, {d['dt']:g}, "
                              f"{d['n_steps']}, this one has {self.t0:g}, {self.dt:g}, {self.n_steps}")
        names = [[ev.name, ev.step] for ev in self._events]
        if [e[:2] for e in d["events"]] != names:
            raise ConfigError(f"checkpoint events {[e[:2] for e in d['events']]} differ from the run's {names}")
        for ev, (_, _, done) in zip(self._events, d["events"]):
            ev.done = bool(done)
        for h, (name, calls, wall) in zip(self._handlers, d["handlers"]):
            if h.name == name:
                h.calls, h.wall = int(calls), float(wall)
        self.timings = {k: float(v) for k, v in d["timings"].items()}
        self._step_wall0 = self._step_wall = float(d["step_wall"])
        self.step_count = int(d["step_count"])

    def run(self, progress=None, stop: Optional[Callable[[], None]] = None) -> dict:
        """Take the steps; returns :attr:`timings` (``step_s``, one entry per handler, ``total_s``).

        ``progress.update(t)`` is called after every step with a progress bar, ``stop()`` (which may
        raise to end the run, e.g. on a remembered signal) every 64 steps and before each handler.
        """
        wall0 = time.perf_counter()
        step_wall = self._step_wall0     # of the run's earlier segments (resumed)
        first = True
        while self.step_count < self.n_steps:
            s = self.step_count
            # the first step of a segment, and the first after an event (a new phase: mechanics on),
            # run kernels not yet compiled: Taichi compiles them then (a minute on a fresh machine)
            fresh = first
            first = False
            for ev in self._events:
                if not ev.done and ev.step <= s:
                    fresh = True
                    ev.done = True
                    if progress is not None and hasattr(progress, "note"):   # before it, not after
                        progress.note(f"{ev.name.removesuffix('_s').replace('_', ' ')} (may compile kernels)")
                    t_ev = time.perf_counter()
                    ev.fn(self.t, s)
                    self.timings[ev.name] = self.timings.get(ev.name, 0.0) + time.perf_counter() - t_ev
            for fn in self._before:
                fn(self.t, s)
            if fresh and progress is not None and hasattr(progress, "note"):
                progress.note("compiling kernels")
            t_s = time.perf_counter()
            self._step()
            step_wall += time.perf_counter() - t_s
            self._step_wall = step_wall
            self.step_count = s + 1
            done = self.step_count
            for h in self._handlers:
                if done >= h.start_step and done % h.every == 0:
                    if stop is not None:
                        stop()
                    t_h = time.perf_counter()
                    h.fn(self.t, done)
                    h.wall += time.perf_counter() - t_h
                    h.calls += 1
            for fn in self._after:
                fn(self.t, done)
            if stop is not None and done % 64 == 0:
                stop()
            if progress is not None:
                progress.update(self.t)
        self.timings["step_s"] = step_wall
        for h in self._handlers:
            self.timings[h.name] = self.timings.get(h.name, 0.0) + h.wall
        self.timings["total_s"] = time.perf_counter() - wall0   # of this segment
        return self.timings
