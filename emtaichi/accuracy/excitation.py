"""Excitation knobs of the accuracy/cost study: dx, dt, f32 against f64, the h(U) table.

Every setting runs up to four problems of the Karma model (:class:`~emtaichi.excitation.karma.Excitation`,
forward Euler, the seed's parameters with Re = 0.8), each on the setting's lattice:

- **cables** (1D, as :func:`emtaichi.experiments.cable.run_cable`: stimulated at the left end, ``x < 0.9 mm`` for
  2 ms): along the fibers (``D_par``, 8.4 mm) and across (``D_perp``, 4.8 mm), the conduction velocity
  from :func:`~emtaichi.experiments.cable.conduction_velocity`; on the long run of the along cable (0.26 s) the APD
  at its middle node (from the activation to the downward crossing of ``U_v``, both interpolated);
- **activation map** (2D): a square of 10.8 mm, fibers at 30 deg from x, stimulated on the central
  1.2 mm box for 2 ms; ``t_act`` at every node until all have activated. The box's edges are on cell
  faces of every spacing studied (multiples of 1.2 mm), so every lattice stimulates the same tissue;
- **spiral** (2D): the S1-S2 protocol of ``spiral_2d`` in a 2.4 cm square with fibers along x for 1 s;
  the rotation period (mean interval of the activation times at four probes after 0.6 s) and the
  tips (phase singularities of ep_measure's state-space phase, located within their plaquette) every
  5 ms after 0.6 s.

Lengths are compared in tissue coordinates: node ``i`` is the centre of the cell ``[i dx, (i + 1) dx]``,
so a square of side L is the same tissue at every spacing.

Knobs (quick: the smallest runs that still exercise every setting, cables of 4.8 and 3.6 mm, a 6 mm
map, no APD run and no spiral):

- ``dx``: 0.4, 0.3, 0.2, 0.1, 0.05 mm (quick 0.4 to 0.1), ``dt = 0.1 ms (dx / 0.3 mm)^2`` (fixed
  diffusion number, docs/excitation.md). Reference: the Richardson limit (order 2, docs/excitation.md)
  of the two finest spacings for CV, APD and the activation map (the 0.05 mm map interpolated
  bilinearly onto the 0.1 mm nodes; the limit interpolated onto each lattice's nodes); the CV ratio's
  reference is exact, ``sqrt(D_par / D_perp) = sqrt 5``. The spiral runs at 0.4, 0.3 and 0.2 mm against
  a 0.15 mm spiral (0.1 mm would cost about 3 min more). This is the knob that fixes the CV-ratio bias.
- ``dt``: 0.025, 0.05, 0.1, 0.2 (the seed's) ms and 0.99 of the tightest stability bound of the
  problems (the map's, 2D at 30 deg) at dx = 0.3 mm. Reference: the Richardson limit (order 1:
  forward Euler) of 0.025 and 0.0125 ms; tips against the 0.0125 ms spiral.
- ``precision``: f32 against f64 (reference), dx 0.3 mm, dt 0.2 ms, the h table.
- ``h_table``: the 8192-interval table of h(U) against the exact function (reference), f64, dx 0.3 mm,
  dt 0.2 ms.

Errors (relative unless the name ends in a unit): ``cv_along``, ``cv_across``; ``cv_ratio`` the
along/across ratio against sqrt 5; ``apd``; ``act_l2`` (relative L2 of ``t_act`` over the map's nodes)
and ``act_max_ms``; ``period``; ``tip_mean_mm`` (distance of the time-averaged tip positions),
``tip_frame_mm`` (mean distance of the tips of frames where both have one) and ``tip_count_agreement``
(fraction of frames whose tip count equals the reference's).

Wall time: the sum of the setting's runs (cables, map, spiral) timed after a warm-up step of each
lattice (Taichi compiles at the first step of every Excitation, and this excludes it); for dx without
the spiral, which only the coarse spacings run. The note gives the parts. The 1D cables' time is mostly
the per-step kernel launch (about 0.1 ms), the 2D runs' the lattice updates.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from emtaichi.core import units
from emtaichi.accuracy import Knob, Row, Stopwatch, init_taichi, relative_l2

log = logging.getLogger(__name__)

__all__ = ["KNOBS", "Problems", "cable", "activation_map", "spiral", "richardson", "dt_fixed_diffusion"]

GROUP = "excitation"
SQRT5 = math.sqrt(5.0)
DX_SEED = 0.3 * units.MM
DT_SEED = 0.2 * units.MS
DT_AT_SEED_DX = 0.1 * units.MS        # the fixed diffusion number of docs/excitation.md's table
STIM_WIDTH = 0.9 * units.MM
STIM_DURATION = 2.0 * units.MS
MAP_ANGLE = math.radians(30.0)


def dt_fixed_diffusion(dx: float) -> float:
    """``0.1 ms (dx / 0.3 mm)^2``: the fixed diffusion number of the convergence table."""
    return DT_AT_SEED_DX * (dx / DX_SEED) ** 2


@dataclass(frozen=True)
class Problems:
    """Which runs a setting makes and their sizes (metres, seconds)."""

    cables: bool = True
    map: bool = True
    cable_along: float = 8.4 * units.MM
    cable_across: float = 4.8 * units.MM
    apd: bool = True
    apd_t_end: float = 0.26
    map_L: float = 10.8 * units.MM
    map_box: tuple = (4.8 * units.MM, 6.0 * units.MM)
    map_t_max: float = 0.15
    spiral: bool = True
    spiral_L: float = 2.4 * units.CM
    spiral_t_end: float = 1.0
    spiral_t_s2: float = 0.35
    spiral_t_analysis: float = 0.6
    spiral_frame_dt: float = 5.0 * units.MS


FULL = Problems()
QUICK = Problems(cable_along=4.8 * units.MM, cable_across=3.6 * units.MM, apd=False, map_L=6.0 * units.MM,
                 map_box=(2.4 * units.MM, 3.6 * units.MM), spiral=False)


def _problems(quick: bool, knob: str) -> Problems:
    """The runs of a knob's settings. Quick keeps what the knob's primary error needs, on the small
    sizes (every Excitation costs about half a second of kernel compilation even from the cache):
    the cables for dx, the cables and the map for dt, the map for precision and the h table."""
    if not quick:
        return FULL
    if knob == "dx":
        return replace(QUICK, map=False)
    if knob == "dt":
        return QUICK
    return replace(QUICK, cables=False)


def _nodes(length: float, dx: float) -> int:
    n = int(round(length / dx))
    if abs(n * dx - length) > 1e-6 * length:
        raise ValueError(f"length {length} m is not a whole number of cells of {dx} m")
    return n


def _excitation(shape, dx, fibers, precision="f64", h_table=True, dt=None, kind="cable"):
    """An :class:`~emtaichi.excitation.karma.Excitation` with activation tracking and without the tension
    (it does not act back on U and v), its kernels compiled by a warm-up (two steps, one per buffer
    order, the stimulus kernel on both buffers and the reads ``kind`` makes), then reset."""
    from emtaichi.excitation.karma import Excitation

    ex = Excitation(shape, dx, fibers=fibers, precision=precision, tension=False, track_activation=True,
                    h_table=h_table)
    dt = dt if dt is not None else 0.5 * ex.dt_max
    for _ in range(2):
        ex.stimulate_box((0,) * ex.dim, (1,) * ex.dim, 0.0)
        ex.step(dt)
    ex.t_act.to_numpy()
    if kind == "cable":
        float(ex.U[0])
        float(ex.t_act[0])
    elif kind == "spiral":
        ex.U.to_numpy()
        ex.v.to_numpy()
    ex.reset()
    return ex


# ------------------------------------------------------------------------------------------------
# the runs
# ------------------------------------------------------------------------------------------------
def cable(ex, dt: float, t_end: float, apd: bool = False) -> dict:
    """One pulse down a cable (the :func:`~emtaichi.experiments.cable.run_cable` protocol) on a reset Excitation.

    The CV comes from the activation map; with ``apd`` the probe (middle node) is sampled every
    0.05 ms (or every step when ``dt`` is longer) and the APD runs from its activation (interpolated
    within the step) to the downward crossing of ``U_v`` (interpolated between samples). The run stops
    once the far end has activated (CV only) or at ``t_end``. Returns ``cv``, ``apd``, ``wall``.
    """
    from emtaichi.experiments.cable import conduction_velocity
    from emtaichi.excitation.stimulus import Stimulus, StimulusSchedule

    ex.reset()
    n = ex.shape[0]
    probe = n // 2
    sched = StimulusSchedule([Stimulus(0.0, (None,), (STIM_WIDTH,), STIM_DURATION, 3.0, label="cable end")])
    every = max(1, int(round(0.05 * units.MS / dt)))
    nsteps = int(round(t_end / dt))
    n_stim = int(math.ceil(STIM_DURATION / dt)) + 1
    ts, us = [], []
    check = max(1, int(round(1.0 * units.MS / dt)))
    s = 0
    with Stopwatch() as sw:
        while s < n_stim:
            sched.apply(ex, ex.t, dt)
            ex.step(dt)
            s += 1
        while s < nsteps:
            k = min(every if apd else check, nsteps - s)
            ex.step(dt, k)
            s += k
            if apd:
                ts.append(ex.t)
                us.append(float(ex.U[probe]))
            elif ex.t_act[n - 1] >= 0:          # the far end has activated: the CV's nodes are done
                break
        t_act = ex.t_act.to_numpy().astype(np.float64)
    x = np.arange(n) * ex.dx
    out = {"cv": conduction_velocity(x, t_act), "wall": sw.wall, "apd": math.nan}
    if apd and t_act[probe] >= 0:
        ts, us = np.array(ts), np.array(us)
        uv = ex.p.U_v
        down = np.nonzero((us[:-1] >= uv) & (us[1:] < uv) & (ts[:-1] > t_act[probe]))[0]
        if down.size:
            k = down[0]
            t_down = ts[k] + (ts[k + 1] - ts[k]) * (us[k] - uv) / (us[k] - us[k + 1])
            out["apd"] = float(t_down - t_act[probe])
    return out


def activation_map(ex, dt: float, box: tuple, t_max: float) -> dict:
    """A point-stimulus wave on a reset 2D Excitation: the box ``box = (lo, hi)`` (m, tissue
    coordinates, both axes) held at U >= 3 for 2 ms; runs until every node has activated (checked every
    millisecond) or ``t_max``. Returns ``t_act`` (s, -1 where never activated; 0 in the box, which is
    depolarised from the start and so never crosses U_v) and ``wall``."""
    ex.reset()
    lo, hi = (int(round(b / ex.dx)) for b in box)
    n_stim = int(math.ceil(STIM_DURATION / dt))
    check = max(1, int(round(1.0 * units.MS / dt)))
    nsteps = int(round(t_max / dt))
    s = 0
    with Stopwatch() as sw:
        while s < n_stim:
            ex.stimulate_box((lo, lo), (hi, hi), 3.0)
            ex.step(dt)
            s += 1
        while s < nsteps:
            ex.step(dt, check)
            s += check
            t_act = ex.t_act.to_numpy()
            t_act[lo:hi, lo:hi] = 0.0
            if np.all(t_act >= 0):
                break
        t_act = ex.t_act.to_numpy().astype(np.float64)
    t_act[lo:hi, lo:hi] = 0.0
    return {"t_act": t_act, "wall": sw.wall}


def spiral(ex, dt: float, pb: Problems) -> dict:
    """The S1-S2 spiral of ``spiral_2d`` on a reset 2D Excitation (fibers along x).

    Returns ``period`` (s: the mean interval between activations at four probes after
    ``spiral_t_analysis``, each activation time interpolated within its step), ``tips`` (list per frame
    of the phase singularities of the state-space phase ``atan2(v - <v>, U - <U>)`` of
    :mod:`emtaichi.analysis.ep_measure`, located inside their plaquette by
    :func:`~emtaichi.analysis.singularities.find_singularities`, tissue coordinates in m), ``times``
    and ``wall``.
    """
    from emtaichi.analysis.singularities import find_singularities
    from emtaichi.excitation.stimulus import s1s2

    ex.reset()
    n = ex.shape[0]
    xs = (np.arange(n) + 0.5) * ex.dx                           # tissue coordinates of the nodes
    sched = s1s2(ex.shape, ex.dx, t_s2=pb.spiral_t_s2)
    t_stim_end = sched.t_end + dt
    probes = [(n // 4, n // 4), (3 * n // 4, n // 4), (n // 4, 3 * n // 4), (3 * n // 4, 3 * n // 4)]
    pi, pj = np.array(probes).T
    nsteps = int(round(pb.spiral_t_end / dt))
    k_start = int(math.ceil(pb.spiral_t_analysis / dt))
    frame_steps = pb.spiral_frame_dt / dt
    next_frame = k_start
    acts = [set() for _ in probes]
    tips, times = [], []
    s = 0
    with Stopwatch() as sw:
        while s < nsteps:
            if ex.t <= t_stim_end:
                sched.apply(ex, ex.t, dt)
                ex.step(dt)
                s += 1
                continue
            k = min(max(1, next_frame - s), nsteps - s)
            ex.step(dt, k)
            s += k
            if s >= next_frame:
                U, v = ex.U.to_numpy(), ex.v.to_numpy()
                ta = ex.t_act.to_numpy()[pi, pj]
                for a, t in zip(acts, ta):
                    if t >= pb.spiral_t_analysis:
                        a.add(float(t))
                U, v = U.astype(np.float64), v.astype(np.float64)
                ph = np.arctan2(v - v.mean(), U - U.mean())      # ep_measure's state-space phase
                sing = find_singularities(ph[None], coords=(xs, xs))
                tips.append(np.stack([sing["x"], sing["y"]], axis=-1))
                times.append(ex.t)
                next_frame = k_start + int(round(len(times) * frame_steps))
    # the mean interval (first to last activation at each probe, pooled): unlike a median it does not
    # jump when an activation at the window's start comes or goes (f32 against f64 moved a median of
    # about 24 meandering intervals by 0.7 %)
    span = sum(max(a) - min(a) for a in acts if len(a) > 1)
    count = sum(len(a) - 1 for a in acts if len(a) > 1)
    period = float(span / count) if count else math.nan
    return {"period": period, "tips": tips, "times": np.array(times), "wall": sw.wall}


# ------------------------------------------------------------------------------------------------
# metrics
# ------------------------------------------------------------------------------------------------
def richardson(fine, coarse, ratio: float, order: float):
    """Richardson limit ``fine + (fine - coarse) / (ratio^order - 1)`` (scalars or arrays)."""
    return fine + (fine - coarse) / (ratio ** order - 1.0)


def _interp_map(t_act: np.ndarray, dx: float, dx_to: float, n_to: int) -> np.ndarray:
    """A map on the nodes of spacing ``dx`` (tissue coordinates (i + 1/2) dx) at the nodes of another
    spacing, bilinear (the interpolation error, ~h^2/8 |t''|, is microseconds here)."""
    from scipy.interpolate import RegularGridInterpolator

    xs = (np.arange(t_act.shape[0]) + 0.5) * dx
    xt = (np.arange(n_to) + 0.5) * dx_to
    X, Y = np.meshgrid(xt, xt, indexing="ij")
    f = RegularGridInterpolator((xs, xs), t_act, method="linear", bounds_error=False, fill_value=None)
    return f(np.stack([X, Y], -1))


def _tip_errors(tips, ref_tips) -> dict:
    """Tip positions against the reference's, frame by frame (frames at equal times)."""
    nf = min(len(tips), len(ref_tips))
    if nf == 0:
        return {}
    same = [len(tips[k]) == len(ref_tips[k]) for k in range(nf)]
    d = [float(np.hypot(*(tips[k][0] - ref_tips[k][0]))) for k in range(nf)
         if len(tips[k]) == 1 and len(ref_tips[k]) == 1]
    a = [t[0] for t in tips[:nf] if len(t) == 1]
    b = [t[0] for t in ref_tips[:nf] if len(t) == 1]
    out = {"tip_count_agreement": float(np.mean(same))}
    if d:
        out["tip_frame_mm"] = float(np.mean(d)) / units.MM
    if a and b:
        out["tip_mean_mm"] = float(np.hypot(*(np.mean(a, 0) - np.mean(b, 0)))) / units.MM
    return out


def _rel(a, b) -> float:
    return float(a / b - 1.0) if (np.isfinite(a) and np.isfinite(b) and b) else math.nan


def _errors(res: dict, ref: dict) -> dict:
    """The errors of one setting's results against the reference's (absent metrics are skipped)."""
    e = {}
    for key in ("cv_along", "cv_across", "apd", "period"):
        if key in res and key in ref:
            e[key] = _rel(res[key], ref[key])
    if "cv_along" in res and "cv_across" in res:
        e["cv_ratio"] = _rel(res["cv_along"] / res["cv_across"], SQRT5)
    if "t_act" in res and "t_act" in ref:
        a, b = res["t_act"], ref["t_act"]
        ok = (a >= 0) & (b >= 0)
        # a node one run never activated is a failure, not a small error
        e["act_l2"] = relative_l2(a, b) if ok.all() else math.nan
        e["act_max_ms"] = float(np.max(np.abs(a[ok] - b[ok]))) / units.MS if ok.any() else math.nan
    if "tips" in res and "tips" in ref:
        e.update(_tip_errors(res["tips"], ref["tips"]))
    return e


def _reference_errors(keys) -> dict:
    """The reference row's errors: 0, and 1 for the agreement fractions."""
    return {k: (1.0 if k.endswith("agreement") else 0.0) for k in keys}


def _values_note(res: dict) -> str:
    parts = []
    if "cv_along" in res:
        parts.append(f"CV along {res['cv_along']:.4f} m/s, across {res['cv_across']:.4f} m/s, ratio "
                     f"{res['cv_along'] / res['cv_across']:.3f}")
    if np.isfinite(res.get("apd", math.nan)):
        parts.append(f"APD {res['apd'] / units.MS:.2f} ms")
    if np.isfinite(res.get("period", math.nan)):
        parts.append(f"period {res['period'] / units.MS:.2f} ms")
    w = res.get("walls", {})
    if w:
        parts.append("wall " + ", ".join(f"{k} {v:.2f} s" for k, v in w.items()))
    return "; ".join(parts)


def _setting(dx: float, dt: float, pb: Problems, precision: str = "f64", h_table: bool = True,
             spiral_run: bool = False, cache: dict | None = None) -> dict:
    """All the problems of one setting. ``cache`` keeps the compiled Excitations by lattice, so a
    knob that only changes dt reuses them (dt is a kernel argument)."""
    from emtaichi.core.fibers import Fibers

    cache = {} if cache is None else cache

    def get(key, shape, fibers, kind):
        k = (key, shape, dx, precision, h_table)
        if k not in cache:
            cache[k] = _excitation(shape, dx, fibers, precision, h_table, dt=dt, kind=kind)
        return cache[k]

    res, walls = {}, {}
    if pb.cables:
        along = get("along", (_nodes(pb.cable_along, dx),), Fibers.uniform(0.0), "cable")
        r = cable(along, dt, pb.apd_t_end if pb.apd else 0.8 * pb.cable_along / 0.25 + 0.01, apd=pb.apd)
        res["cv_along"], walls["along"] = r["cv"], r["wall"]
        if pb.apd:
            res["apd"] = r["apd"]
        across = get("across", (_nodes(pb.cable_across, dx),), Fibers.uniform(math.pi / 2), "cable")
        r = cable(across, dt, 0.8 * pb.cable_across / 0.09 + 0.01)
        res["cv_across"], walls["across"] = r["cv"], r["wall"]
    if pb.map:
        n = _nodes(pb.map_L, dx)
        m = activation_map(get("map", (n, n), Fibers.uniform(MAP_ANGLE), "map"), dt, pb.map_box, pb.map_t_max)
        res["t_act"], walls["map"] = m["t_act"], m["wall"]
    if spiral_run:
        n = _nodes(pb.spiral_L, dx)
        sp = spiral(get("spiral", (n, n), Fibers.uniform(0.0), "spiral"), dt, pb)
        res.update(period=sp["period"], tips=sp["tips"])
        walls["spiral"] = sp["wall"]
    res["walls"] = walls
    res["wall"] = float(sum(walls.values()))
    log.info("excitation dx %.3g mm dt %.4g ms %s table=%s: %s", dx / units.MM, dt / units.MS, precision,
             h_table, _values_note(res))
    return res


def _stability_bound(dx: float) -> float:
    """The tightest forward-Euler bound of the problems at ``dx`` (the map's: 2D, fibers at 30 deg)."""
    from emtaichi.excitation.karma import KarmaParams, diffusion_coefficients, stable_dt
    from emtaichi.core.fibers import Fibers

    p = KarmaParams()
    bounds = [stable_dt(diffusion_coefficients(p, f, 1), dx, nd, p)["dt_max"]
              for f, nd in ((Fibers.uniform(0.0), 1), (Fibers.uniform(MAP_ANGLE), 2), (Fibers.uniform(0.0), 2))]
    return min(bounds)


# ------------------------------------------------------------------------------------------------
# the knobs
# ------------------------------------------------------------------------------------------------
def run_dx(quick: bool) -> list[Row]:
    """Lattice spacing at a fixed diffusion number, against the Richardson limit (module docstring)."""
    pb = _problems(quick, "dx")
    settings = (0.4, 0.3, 0.2, 0.1) if quick else (0.4, 0.3, 0.2, 0.1, 0.05)
    spiral_dx = () if quick else (0.4, 0.3, 0.2)
    spiral_ref_dx = 0.15
    init_taichi("f64")
    res = {}
    for d in settings:
        dx = d * units.MM
        res[d] = _setting(dx, dt_fixed_diffusion(dx), pb, spiral_run=d in spiral_dx)
    fine, coarse = settings[-1], settings[-2]
    ratio = coarse / fine
    ref = {k: richardson(res[fine][k], res[coarse][k], ratio, 2.0) for k in ("cv_along", "cv_across")}
    if pb.apd:
        ref["apd"] = richardson(res[fine]["apd"], res[coarse]["apd"], ratio, 2.0)
    ref_map = None
    if pb.map:
        n_c = res[coarse]["t_act"].shape[0]
        fine_on_coarse = _interp_map(res[fine]["t_act"], fine * units.MM, coarse * units.MM, n_c)
        ref_map = richardson(fine_on_coarse, res[coarse]["t_act"], ratio, 2.0)
    ref_wall = 0.0
    ref_spiral = None
    if spiral_dx:
        dx = spiral_ref_dx * units.MM
        n = _nodes(pb.spiral_L, dx)
        from emtaichi.core.fibers import Fibers

        ex = _excitation((n, n), dx, Fibers.uniform(0.0), dt=dt_fixed_diffusion(dx), kind="spiral")
        ref_spiral = spiral(ex, dt_fixed_diffusion(dx), pb)
        ref_wall = ref_spiral["wall"]
        del ex
        log.info("excitation dx %.3g mm spiral (reference): period %.2f ms, %.1f s", spiral_ref_dx,
                 ref_spiral["period"] / units.MS, ref_wall)
    rows = []
    for d in settings:
        r = res[d]
        rr = dict(ref)
        if ref_map is not None:
            rr["t_act"] = _interp_map(ref_map, coarse * units.MM, d * units.MM, r["t_act"].shape[0])
        if ref_spiral is not None and d in spiral_dx:
            rr.update(period=ref_spiral["period"], tips=ref_spiral["tips"])
        e = _errors(r, rr)
        # the runs every spacing makes (the spiral only at the coarse ones: its time is in the note)
        wall = sum(w for k, w in r["walls"].items() if k != "spiral")
        rows.append(Row(f"{GROUP}.dx", d, wall, abs(e["cv_ratio"]), "CV ratio along/across vs sqrt 5",
                        e, note=f"dt {dt_fixed_diffusion(d * units.MM) / units.MS:.4g} ms; " + _values_note(r)
                        + ("; wall_s without the spiral" if "spiral" in r["walls"] else "")))
    cv_r = ref["cv_along"] / ref["cv_across"]
    note = (f"reference: dx -> 0, Richardson limit (order 2) of {coarse:g} and {fine:g} mm for CV, APD and the "
            f"activation map (CV along {ref['cv_along']:.4f}, across {ref['cv_across']:.4f} m/s, ratio "
            f"{cv_r:.4f} against sqrt 5 = {SQRT5:.4f}); the CV ratio's own reference is sqrt 5")
    if ref_spiral is not None:
        note += (f"; spiral against {spiral_ref_dx:g} mm (period {ref_spiral['period'] / units.MS:.2f} ms), "
                 f"whose run is this row's wall time")
    if 0.3 in res and 0.1 in res:
        w3, w1 = (rows[settings.index(d)].wall_s for d in (0.3, 0.1))
        note += (f". What fixes the CV-ratio bias: a finer dx (the error falls as dx^2: "
                 f"{rows[settings.index(0.3)].errors['cv_ratio']:+.1%} at 0.3 mm, "
                 f"{rows[settings.index(0.1)].errors['cv_ratio']:+.1%} at 0.1 mm, at {w1 / w3:.0f}x the 0.3 mm "
                 f"wall time here; in tissue the cost grows as dx^-(d + 2) at a fixed diffusion number); "
                 f"a smaller dt does not (knob dt)")
    e_ref = _reference_errors(k for k in rows[-1].errors if not k.startswith(("period", "tip")))
    e_ref["cv_ratio"] = _rel(cv_r, SQRT5)
    # the limit costs the two runs it extrapolates (and the reference spiral, where there is one)
    ref_wall += sum(rows[settings.index(d)].wall_s for d in (coarse, fine))
    note += f"; wall_s: the {coarse:g} and {fine:g} mm runs" + (" and the spiral" if ref_spiral is not None else "")
    rows.append(Row(f"{GROUP}.dx", 0.0, ref_wall, 0.0, "CV ratio along/across vs sqrt 5", e_ref,
                    reference=True, note=note))
    return rows


def run_dt(quick: bool) -> list[Row]:
    """Time step at dx = 0.3 mm up to the stability bound, against the Richardson limit dt -> 0."""
    pb = _problems(quick, "dt")
    dx = DX_SEED
    bound = _stability_bound(dx)
    settings = (0.025 * units.MS, 0.05 * units.MS, 0.1 * units.MS, DT_SEED, 0.99 * bound)
    ref_dts = (0.025 * units.MS, 0.0125 * units.MS)
    init_taichi("f64")
    cache: dict = {}
    res = {dt: _setting(dx, dt, pb, spiral_run=pb.spiral, cache=cache) for dt in settings}
    res[ref_dts[1]] = _setting(dx, ref_dts[1], pb, spiral_run=pb.spiral, cache=cache)
    f, c = res[ref_dts[1]], res[ref_dts[0]]
    ref = {k: richardson(f[k], c[k], 2.0, 1.0) for k in ("cv_along", "cv_across", "apd", "period", "t_act")
           if k in f}
    if "tips" in f:
        ref["tips"] = f["tips"]
    rows = []
    for dt in settings:
        e = _errors(res[dt], ref)
        at_bound = f" (0.99 of the bound {bound / units.MS:.4g} ms)" if dt == settings[-1] else ""
        rows.append(Row(f"{GROUP}.dt", round(dt / units.MS, 6), res[dt]["wall"], abs(e["cv_along"]),
                        "CV along fibers, relative", e, note=f"dx 0.3 mm{at_bound}; " + _values_note(res[dt])))
    e_ref = _reference_errors(_errors(res[settings[0]], ref))
    e_ref["cv_ratio"] = _rel(ref["cv_along"] / ref["cv_across"], SQRT5)
    rows.append(Row(f"{GROUP}.dt", 0.0, f["wall"], 0.0, "CV along fibers, relative", e_ref, reference=True,
                    note=f"reference: dt -> 0 at dx 0.3 mm, Richardson limit (order 1) of 0.025 and 0.0125 ms"
                         f"{'; tips against the 0.0125 ms spiral' if 'tips' in f else ''}; wall time of the "
                         f"0.0125 ms runs; " + _values_note({k: v for k, v in ref.items() if k != 't_act'})))
    return rows


def _pair_knob(name: str, setting_kw: dict, ref_kw: dict, value, ref_value, what: str, quick: bool) -> list[Row]:
    pb = _problems(quick, name)
    out = {}
    for key, kw in (("setting", setting_kw), ("reference", ref_kw)):
        init_taichi(kw.get("precision", "f64"))
        out[key] = _setting(DX_SEED, DT_SEED, pb, spiral_run=pb.spiral, **kw)
    e = _errors(out["setting"], out["reference"])
    e_ref = _reference_errors(e)
    if "cv_ratio" in e:
        e_ref["cv_ratio"] = _rel(out["reference"]["cv_along"] / out["reference"]["cv_across"], SQRT5)
    common = "dx 0.3 mm, dt 0.2 ms (the seed's)"
    return [Row(f"{GROUP}.{name}", value, out["setting"]["wall"], e["act_l2"], "activation-time map relative L2",
                e, note=f"{common}; " + _values_note(out["setting"])),
            Row(f"{GROUP}.{name}", ref_value, out["reference"]["wall"], 0.0, "activation-time map relative L2",
                e_ref, reference=True, note=f"reference: {what}; {common}; " + _values_note(out["reference"]))]


def run_precision(quick: bool) -> list[Row]:
    """f32 against f64 (the h table in both)."""
    return _pair_knob("precision", {"precision": "f32"}, {"precision": "f64"}, "f32", "f64", "f64", quick)


def run_h_table(quick: bool) -> list[Row]:
    """The tabulated h(U) against the exact function (f64)."""
    return _pair_knob("h_table", {"h_table": True}, {"h_table": False}, "table", "exact",
                      "the exact h(U) = U^2 / (1 + exp(2 (U - U_h))), f64", quick)


KNOBS = [
    Knob("dx", GROUP, run_dx, reference="dx -> 0: Richardson limit of 0.1 and 0.05 mm (quick: 0.2 and 0.1); "
                                        "the CV ratio against sqrt 5"),
    Knob("dt", GROUP, run_dt, reference="dt -> 0 at 0.3 mm: Richardson limit of 0.025 and 0.0125 ms"),
    Knob("precision", GROUP, run_precision, reference="f64"),
    Knob("h_table", GROUP, run_h_table, reference="the exact h(U)"),
]
