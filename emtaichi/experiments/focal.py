"""Focal pacing from rest: does every stimulus produce one wave that crosses the whole slab?

:func:`pace` paces a small box at the centre of the top surface of a resting slab every ``period``
(the stimulus of ``scroll_cube``'s ``protocol = "focal"``: :func:`emtaichi.excitation.stimulus.focal_pacing` at
:func:`emtaichi.excitation.stimulus.top_centre`, half-width ``radius``), records the voltage at a few probe nodes
every step, and returns the upward crossings of ``U = 1`` (``U_v``, the gate switch; linear
interpolation within the sampling interval, as :func:`emtaichi.analysis.ep_measure.rotation_period`) with a
verdict.

Default probes (node indices; ``top`` is layer ``nz - 1``):

- ``near``: on the top surface, 5 nodes beyond the edge of the stimulated box along +x (capture at the
  pacing site, past the reach of the stimulus' electrotonic spread);
- ``centre_mid``: below the pacing site at mid-depth (transmural conduction);
- ``top_corner``, ``top_corner_y``: the top corners ``(0, 0)`` and ``(0, ny - 1)``;
- ``bottom_corner``, ``bottom_corner_y``: the same corners on the bottom surface. The two corners of a
  surface are not equivalent: the rotating fibers map onto themselves under the half turn about z, not
  under a mirror in y.

Verdict (per probe, with ``d`` its first-beat delay, the first crossing after the first stimulus at
``t = 0``; stimuli at ``s_k = k period``):

- a stimulus *had time to arrive* when ``s_k + d + slack <= t_end``, with ``slack = max(0.5 d, 20 ms)``:
  later beats meet partly recovered tissue and conduct more slowly than the first (CV restitution);
- the activations counted are those before ``min(t_end, s_N + 0.95 d)``, with ``s_N`` the first
  delivered stimulus that had no time to arrive: no wave can reach the probe sooner after its stimulus
  than the first one, which started in fully recovered tissue (no supernormal conduction: in every
  run of docs/electromechanics.md later beats were as fast as the first or slower), so the wave of
  ``s_N`` is never counted;
- ``ratio`` = activations counted / stimuli that had time to arrive, at the *far* probe (the one the
  first wave reaches last); 1.0 is 1:1, 0.5 is 2:1, above 1 means extra waves (e.g. re-entry);
- ``one_to_one``: every probe counts exactly its expected activations (at least two).

The response period is the median interval between successive activations at the far probe (the
pacing period in 1:1, twice it in 2:1); the conduction delay is ``d`` of the far probe.
"""

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Mapping, Sequence

import numpy as np
import taichi as ti

from emtaichi.core import units
from emtaichi.core.config import ConfigError
from emtaichi.excitation.karma import Excitation, KarmaParams
from emtaichi.core.fibers import Fibers
from emtaichi.excitation.stimulus import StimulusSchedule, focal_pacing, top_centre

log = logging.getLogger(__name__)

__all__ = ["PacingResult", "pace", "default_probes", "upward_crossings", "verdict"]

LEVEL = 1.0                      #: activation level (``U_v``)
SLACK_FRACTION = 0.5             #: later beats may arrive up to this fraction of ``d`` late ...
SLACK_MIN = 20.0 * units.MS      #: ... or this much, whichever is larger
EARLY_FRACTION = 0.95            #: no wave arrives sooner than this fraction of the first-beat delay


@dataclass
class PacingResult:
    """What :func:`pace` measured (times in s).

    Attributes
    ----------
    period, t_end, dt, dx, shape, fibers, Re, radius :
        The run's parameters.
    stimulus_times : list of float
        Onsets of the stimuli delivered (``k period < t_end``).
    probes : dict
        Probe name -> node index ``(i, j, k)``.
    crossings : dict
        Probe name -> upward crossing times of ``U = 1``.
    delays : dict
        Probe name -> first-beat delay ``d`` (NaN when the probe never activated).
    expected, counted : dict
        Probe name -> stimuli that had time to arrive, activations counted (see the module docstring).
    far : str
        The probe the first wave reaches last (a probe that never activated counts as farthest).
    ratio : float
        ``counted[far] / expected[far]`` (NaN when no stimulus had time to arrive).
    one_to_one : bool
        Every probe counted exactly its expected activations, at least two each.
    response_period : float
        Median interval between activations at the far probe (NaN with fewer than two).
    delay : float
        ``delays[far]``.
    capture : str
        One character per stimulus delivered, read at the probe the first wave reaches first: ``x`` when
        it activated within ``period`` after the stimulus (the stimulus captured), ``.`` when not,
        ``?`` when the run ended less than ``period`` after it (e.g. ``x.x.xxxx?``: the second and fourth
        stimuli fell into refractory tissue, the later ones captured).
    late_ratio : float
        ``ratio`` over the stimuli of the second half of the run only (with the first beat's delay):
        1.0 when the slab follows 1:1 once a start-up transient (stimuli blocked early on) is over.
    last_delay : float
        In 1:1, the delay of the last counted beat at the far probe (its activation minus its
        stimulus); NaN otherwise. Above ``delay`` when later beats conduct more slowly.
    steps, wall_s, node_steps_per_s :
        Cost of the run.
    """

    period: float
    t_end: float
    dt: float
    dx: float
    shape: tuple
    fibers: str
    Re: float
    radius: float
    stimulus_times: list
    probes: dict
    crossings: dict
    delays: dict
    expected: dict
    counted: dict
    far: str
    ratio: float
    one_to_one: bool
    response_period: float
    delay: float
    last_delay: float
    capture: str = ""
    late_ratio: float = float("nan")
    steps: int = 0
    wall_s: float = 0.0
    node_steps_per_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def stimuli(self) -> int:
        """Number of stimuli delivered."""
        return len(self.stimulus_times)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (arrays as lists, NaN as None)."""
        def clean(x):
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, (list, tuple, np.ndarray)):
                return [clean(v) for v in x]
            if isinstance(x, (float, np.floating)):
                return None if not math.isfinite(float(x)) else float(x)
            if isinstance(x, np.integer):
                return int(x)
            return x

        d = asdict(self)
        d["stimuli"] = self.stimuli
        return clean(d)


def default_probes(shape: Sequence[int], dx: float, radius: float) -> dict:
    """The default probe nodes of a 3D slab (see the module docstring)."""
    nx, ny, nz = (int(s) for s in shape)
    top = nz - 1
    cx, cy, _ = top_centre(shape, dx)
    # last node index inside the stimulated box along x, then 5 nodes beyond
    i_edge = int(math.floor((cx + radius) / dx + 1e-9))
    i_near = min(nx - 1, i_edge + 5)
    jc = int(round(cy / dx))
    ic = int(round(cx / dx))
    return {"near": (i_near, jc, top), "centre_mid": (ic, jc, (nz - 1) // 2),
            "top_corner": (0, 0, top), "top_corner_y": (0, ny - 1, top),
            "bottom_corner": (0, 0, 0), "bottom_corner_y": (0, ny - 1, 0)}


def upward_crossings(times: np.ndarray, series: np.ndarray, level: float = LEVEL) -> np.ndarray:
    """Times of the upward crossings of ``level`` in ``series`` (linear interpolation).

    A crossing is a sample pair ``a < level <= b`` (the rule of :func:`emtaichi.analysis.ep_measure.rotation_period`).
    """
    t = np.asarray(times, dtype=np.float64)
    s = np.asarray(series, dtype=np.float64)
    a, b = s[:-1], s[1:]
    idx = np.nonzero((a < level) & (b >= level))[0]
    return t[idx] + (t[idx + 1] - t[idx]) * (level - a[idx]) / (b[idx] - a[idx])


def verdict(stimulus_times: Sequence[float], t_end: float, crossings: np.ndarray,
            delay: float | None = None) -> dict:
    """Expected and counted activations of one probe (see the module docstring).

    Parameters
    ----------
    stimulus_times : sequence of float
        Onsets of the stimuli considered (s), ascending.
    t_end : float
        End of the run (s).
    crossings : ndarray
        The probe's activation times (s).
    delay : float, optional
        The first-beat delay ``d``; by default the first activation after ``stimulus_times[0]`` minus
        it (pass the whole run's ``d`` to judge a later part of it). Activations before
        ``stimulus_times[0] + 0.95 d`` belong to earlier stimuli and are not counted.

    Returns
    -------
    dict
        ``delay``, ``expected``, ``counted``, ``window_end``.
    """
    s = np.asarray(stimulus_times, dtype=np.float64)
    c = np.asarray(crossings, dtype=np.float64)
    if len(s) == 0:
        return {"delay": float("nan") if delay is None else delay, "expected": 0, "counted": 0,
                "window_end": t_end}
    if delay is None:
        after = c[c >= s[0]]
        if len(after) == 0:
            # never activated: the first stimulus had time to arrive (the run is at least a period)
            return {"delay": float("nan"), "expected": 1, "counted": 0, "window_end": t_end}
        delay = float(after[0] - s[0])
    d = float(delay)
    if not math.isfinite(d):
        return {"delay": d, "expected": 1, "counted": 0, "window_end": t_end}
    slack = max(SLACK_FRACTION * d, SLACK_MIN)
    n = int(np.sum(s + d + slack <= t_end))
    w = t_end
    if n < len(s):
        w = min(t_end, float(s[n]) + EARLY_FRACTION * d)
    counted = int(np.sum((c >= s[0] + EARLY_FRACTION * d) & (c < w)))
    return {"delay": d, "expected": n, "counted": counted, "window_end": w}


@ti.kernel
def _gather(U: ti.template(), idx: ti.template(), out: ti.template(), row: ti.i32):
    for p in range(idx.shape[0]):
        out[row, p] = U[idx[p][0], idx[p][1], idx[p][2]]


def _check(name: str, value, rule: str, ok) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and ok(value)):
        raise ConfigError(f"{name} must be {rule}, got {value!r}")


def pace(shape: Sequence[int], dx: float, dt: float, period: float, t_end: float,
         fibers: str | Fibers = "rotating", Re: float = 0.8, radius: float | None = None,
         precision: str = "f32", probes: Mapping[str, Sequence[int]] | None = None,
         sample_every: int = 1, chunk: int = 2000) -> PacingResult:
    """Pace a resting slab focally at the top surface's centre and judge whether it follows 1:1.

    Taichi must be initialised by the caller (with ``default_fp`` matching ``precision``).

    Parameters
    ----------
    shape : tuple of 3 int
        Nodes ``(nx, ny, nz)``.
    dx : float
        Lattice spacing (m).
    dt : float
        Time step (s); refused above the excitation's forward-Euler bound.
    period : float
        Pacing period (s), > 0.
    t_end : float
        Simulated time (s), >= ``period``.
    fibers : str or Fibers
        Fiber architecture (:meth:`emtaichi.core.fibers.Fibers.parse` text); the seed's ``rotating`` by
        default.
    Re : float
        Karma restitution parameter.
    radius : float, optional
        Half-width of the stimulated box (m); default ``3 dx`` (as ``scroll_cube``).
    precision : {"f32", "f64"}
    probes : mapping, optional
        Probe name -> node index ``(i, j, k)``; default :func:`default_probes`.
    sample_every : int
        Record the probes every this many steps (1: every step; crossings are interpolated within the
        sampling interval).
    chunk : int
        Samples buffered on the Taichi side between copies to numpy.

    Returns
    -------
    PacingResult

    Raises
    ------
    ConfigError
        For a bad parameter (the message names it, its value and what is allowed).
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3:
        raise ConfigError(f"shape must be a 3D slab (nx, ny, nz), got {shape}")
    _check("dx", dx, "a number > 0 (m)", lambda x: x > 0)
    _check("dt", dt, "a number > 0 (s)", lambda x: x > 0)
    _check("period", period, "a number > 0 (s)", lambda x: x > 0)
    _check("t_end", t_end, f"a number >= period ({period:g} s)", lambda x: x >= period)
    if radius is None:
        radius = 3 * dx
    _check("radius", radius, f"a number >= dx / 2 ({0.5 * dx:g} m) so that the box holds a node",
           lambda x: x >= 0.5 * dx)
    if not isinstance(sample_every, int) or sample_every < 1:
        raise ConfigError(f"sample_every must be an integer >= 1, got {sample_every!r}")
    fib = fibers if isinstance(fibers, Fibers) else Fibers.parse(fibers)
    if probes is None:
        probes = default_probes(shape, dx, radius)
    probes = {str(k): tuple(int(x) for x in v) for k, v in probes.items()}
    if not probes:
        raise ConfigError("probes must name at least one node, got none")
    for name, ijk in probes.items():
        if len(ijk) != 3 or any(not 0 <= x < n for x, n in zip(ijk, shape)):
            raise ConfigError(f"probe {name} must be a node index (i, j, k) inside {shape}, got {ijk}")

    ex = Excitation(shape, dx, KarmaParams(Re=Re), fibers=fib, precision=precision, tension=False)
    ex.check_dt(dt)
    n_steps = int(round(t_end / dt))
    sched = StimulusSchedule([focal_pacing(top_centre(shape, dx), period,
                                           count=int(t_end / period) + 1, radius=radius)])
    stim = sched.stimuli[0]
    stimulus_times = [k * period for k in range(stim.count) if k * period < n_steps * dt - 0.5 * dt]

    names = list(probes)
    idx = ti.Vector.field(3, ti.i32, shape=(len(names),))
    idx.from_numpy(np.array([probes[k] for k in names], dtype=np.int32))
    buf = ti.field(ex.dtype, shape=(chunk, len(names)))
    samples = [np.zeros((1, len(names)))]          # the rest state at t = 0, before any stimulus
    times = [0.0]
    row = 0
    t0 = time.perf_counter()
    log.info("pace %s dx=%g mm dt=%g ms period=%g ms t_end=%g s: %d steps, %d stimuli", shape,
             dx / units.MM, dt / units.MS, period / units.MS, t_end, n_steps, len(stimulus_times))
    next_log = 0.1
    for n in range(n_steps):
        t = n * dt
        sched.apply(ex, t, dt)
        ex.step(dt)
        if (n + 1) % sample_every == 0:
            _gather(ex.U, idx, buf, row)
            times.append((n + 1) * dt)
            row += 1
            if row == chunk:
                samples.append(buf.to_numpy().astype(np.float64))
                row = 0
        if (n + 1) / n_steps >= next_log:
            log.info("  t = %.3f s (%.0f %%), %.1f s wall", (n + 1) * dt, 100 * (n + 1) / n_steps,
                     time.perf_counter() - t0)
            next_log += 0.1
    if row:
        samples.append(buf.to_numpy()[:row].astype(np.float64))
    ti.sync()
    wall = time.perf_counter() - t0
    U = np.concatenate(samples, axis=0)
    tt = np.asarray(times)

    crossings = {k: upward_crossings(tt, U[:, p]) for p, k in enumerate(names)}
    v = {k: verdict(stimulus_times, n_steps * dt, crossings[k]) for k in names}
    far = max(names, key=lambda k: math.inf if not math.isfinite(v[k]["delay"]) else v[k]["delay"])
    vf = v[far]
    ratio = vf["counted"] / vf["expected"] if vf["expected"] else float("nan")
    # the second half of the run alone: does the slab follow 1:1 once the start-up transient is over?
    half = [s_k for s_k in stimulus_times if s_k >= 0.5 * n_steps * dt]
    vl = verdict(half, n_steps * dt, crossings[far], delay=vf["delay"])
    late_ratio = vl["counted"] / vl["expected"] if vl["expected"] else float("nan")
    one = all(v[k]["expected"] >= 2 and v[k]["counted"] == v[k]["expected"] for k in names)
    cf = crossings[far]
    resp = float(np.median(np.diff(cf))) if len(cf) >= 2 else float("nan")
    near = min(names, key=lambda k: math.inf if not math.isfinite(v[k]["delay"]) else v[k]["delay"])
    cn = crossings[near]
    cap = []
    for s_k in stimulus_times:
        if s_k + period > n_steps * dt:
            cap.append("?")
        else:
            cap.append("x" if np.any((cn >= s_k) & (cn < s_k + period)) else ".")
    last = float("nan")
    if one:
        m = vf["counted"]
        last = float(cf[m - 1] - stimulus_times[m - 1])
    res = PacingResult(period=float(period), t_end=float(n_steps * dt), dt=float(dt), dx=float(dx),
                       shape=shape, fibers=fib.describe(), Re=float(Re), radius=float(radius),
                       stimulus_times=stimulus_times, probes=probes, crossings=crossings,
                       delays={k: v[k]["delay"] for k in names},
                       expected={k: v[k]["expected"] for k in names},
                       counted={k: v[k]["counted"] for k in names}, far=far, ratio=float(ratio),
                       one_to_one=bool(one), response_period=resp, delay=float(vf["delay"]),
                       last_delay=last, capture="".join(cap),
                       late_ratio=float(late_ratio), steps=n_steps, wall_s=wall,
                       node_steps_per_s=n_steps * int(np.prod(shape)) / wall if wall > 0 else 0.0)
    log.info("pace period=%g ms: far probe %s, %d/%d activations (ratio %.3f), response period %.2f ms, "
             "delay %.1f ms, 1:1 %s, capture %s, late ratio %.3f, %.1f s wall", period / units.MS, far,
             vf["counted"], vf["expected"], ratio, resp / units.MS, vf["delay"] / units.MS, one,
             res.capture, late_ratio, wall)
    return res
