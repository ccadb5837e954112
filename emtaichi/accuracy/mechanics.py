"""Mechanics knobs of the accuracy/cost study: what the 3D lattice's numerical choices cost and change.

One excitation run (f64) of a small cube with one scroll wave records the active tension at every
excitation step over a window; every mechanics setting then replays exactly that tension into the
lattice (``Effects`` with a prescribed tension, the same linear-in-time interpolation between steps as
the coupled stepper), so the settings differ only in the mechanics, and the wall time measured is the
mechanics' own. Each run starts at ``t_mech`` from the static equilibrium with the quasi-static start
velocity, as ``scroll_cube`` does.

The box is the seed's 1.2 cm cube at a = 0.5 mm (25^3 nodes, 24 cubes a side so that every coarse
lattice m = 1 to 4 covers it exactly; the seed's 0.3 mm would make the study's reference runs cost half
an hour): the knobs' errors are those of this box, at its spacing, and the
stability-bound fractions carry over to other spacings (``dt_frac`` is the mechanics substep as a
fraction of the lattice's Gershgorin bound; the seed's 3.27 us is 0.41 of its slab lattice's 8.04 us).

Knobs (the others at the base setting: ``mech_coarsen = 1``, ``dt_frac = 0.9``, f32, dynamic, C = 5 m/s,
D_e = 11 cm^2/s, the seed's):

- ``dt_frac``: 0.41 (the seed's fraction; reference), 0.7, 0.9, 1.0;
- ``mech_coarsen``: 1 (reference), 2, 3, 4;
- ``C``: 2, 5, 10, 20 m/s (reference 20 m/s: the stiffest, closest to the quasi-static limit the seed's
  argument L << C T appeals to);
- ``D_e``: 2.75, 5.5, 11 (reference, the seed's), 22 cm^2/s;
- ``precision``: f64 (reference), f32;
- ``mode``: dynamic (reference), quasistatic, implicit (Newmark steps of 1 ms, at most half a frame).

Errors against the knob's reference, over the analysed frames (the window less its Hilbert edges):
the relative L2 of ``E_f``'s fluctuation (each node's time mean removed, the signal the phase analysis
transforms; the primary error), also at the setting's own nodes; ``E_f``'s own relative L2 and the
worst frame's (dominated by the static contraction, about ten times the fluctuation); a coarse
lattice's ``E_f`` is interpolated trilinearly onto the reference's nodes. Mechanical filament counts
(fraction of frames whose count equals the reference's) and positions (median over filaments of the
median distance of a filament's points to the nearest reference filament of the frame, in mm and in
excitation cells); the top surface's mechanical singularity counts, paired and unpaired, per frame
(fractions of frames equal).
"""

import logging
import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from emtaichi.core import units
from emtaichi.accuracy import Knob, Row, Stopwatch, init_taichi, relative_l2

log = logging.getLogger(__name__)

SEED_BOUND = 8.04e-6                  # Gershgorin bound of the seed's slab lattice (s)
SEED_DT_FRAC = 3.27e-6 / SEED_BOUND   # the seed's substep as a fraction of it (0.41)


@dataclass(frozen=True)
class Box:
    """The study's problem: geometry, protocol, window and analysis radii."""

    shape: tuple = (25, 25, 25)
    dx: float = 0.5 * units.MM
    dt: float = 0.1 * units.MS
    Re: float = 0.8
    fibers: str = "x"
    t_s2: float = 0.25
    t_mech: float = 0.5
    t_end: float = 0.64
    output_dt: float = 2.5 * units.MS
    edge: float = 0.02          # Hilbert edge dropped at each end of the window (s)
    p_over_E: float = 3.0
    pairing_distance: float = 2.0 * units.MM
    circle_radius: float = 1.2 * units.MM

    @property
    def steps_per_frame(self) -> int:
        return int(round(self.output_dt / self.dt))

    @property
    def n_frames(self) -> int:
        return int(round((self.t_end - self.t_mech) / self.output_dt)) + 1


QUICK_BOX = Box(shape=(25, 25, 5), t_end=0.53, edge=0.005)


@dataclass(frozen=True)
class Setting:
    """The mechanics choices one run makes."""

    mech_coarsen: int = 1
    dt_frac: float = 0.9
    C: float = 5.0
    D_e: float = 11 * units.CM2_PER_S
    precision: str = "f32"
    mode: str = "dynamic"


BASE = Setting()
_STARTS: dict = {}          # (quick, m, C) -> the start equilibria (u at t_mech - 20 dt, u at t_mech)
EQ_LEAD_STEPS = 20          # the earlier equilibrium for the start velocity, as scroll_cube


def box_for(quick: bool) -> Box:
    return QUICK_BOX if quick else Box()


@lru_cache(maxsize=2)
def excitation_record(quick: bool) -> dict:
    """The excitation run every setting replays: ``Ta`` at every step from ``t_mech - 20 dt`` to
    ``t_end`` (float32, node-indexed), ``U`` at every frame, and the excitation grid."""
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics
    from emtaichi.excitation.karma import KarmaParams
    from emtaichi.core.fibers import Fibers
    from emtaichi.excitation.stimulus import s1s2

    b = box_for(quick)
    init_taichi("f64")
    em = ElectroMechanics(b.shape, b.dx, b.dt, Effects(True, True, False), karma=KarmaParams(Re=b.Re),
                          fibers=Fibers.parse(b.fibers), precision="f64")
    sched = s1s2(b.shape, b.dx, t_s2=b.t_s2)
    k_mech = int(round(b.t_mech / b.dt))
    k_first = k_mech - EQ_LEAD_STEPS
    k_end = k_mech + (b.n_frames - 1) * b.steps_per_frame
    t_stim_end = sched.t_end + b.dt
    k = 0
    with Stopwatch() as sw:
        while k < k_first:
            t = k * b.dt
            if t <= t_stim_end:
                sched.apply(em.ex, t, b.dt)
                em.step(1)
                k += 1
            else:
                em.step(k_first - k)
                k = k_first
        ta = np.empty((k_end - k_first + 1,) + tuple(b.shape), np.float32)
        U = np.empty((b.n_frames,) + tuple(b.shape), np.float32)
        for j in range(k_end - k_first + 1):
            kk = k_first + j
            ta[j] = em.ex.Ta.to_numpy()
            if kk >= k_mech and (kk - k_mech) % b.steps_per_frame == 0:
                U[(kk - k_mech) // b.steps_per_frame] = em.ex.U.to_numpy()
            if kk < k_end:
                em.step(1)
    if not np.all(np.isfinite(ta)):
        raise RuntimeError("accuracy mechanics: the excitation run produced non-finite tension")
    log.info("accuracy mechanics: excitation record %s, %d tension steps, %.1f s", b.shape, ta.shape[0],
             sw.wall)
    return {"ta": ta, "U": U, "coords": em.coords(), "k_first": k_first, "k_mech": k_mech, "wall_s": sw.wall}


@lru_cache(maxsize=32)
def mechanics_run(quick: bool, s: Setting) -> dict:
    """Run the lattice of setting ``s`` over the window on the recorded tension: ``E_f`` per frame at the
    mechanics nodes, the mechanics grid, and the wall time of the window (the start separately)."""
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import LatticeParams

    b = box_for(quick)
    rec = excitation_record(quick)
    init_taichi(s.precision)
    lp = LatticeParams.from_wave_speed(C=s.C, D_e=s.D_e, a=b.dx, p_over_E=b.p_over_E)
    eff = Effects(excitation=False, tension=False, mechanics=True, prescribed_tension=True)
    em = ElectroMechanics(b.shape, b.dx, b.dt, eff, lattice=lp, fibers=Fibers.parse(b.fibers),
                          precision=s.precision, mech_coarsen=s.mech_coarsen, mechanics_mode=s.mode)
    bound = em.lat.stability(0.0)["dt_max"]
    em.set_time_step(b.dt, s.dt_frac * bound)
    if s.mode == "implicit":       # the scenes' rule: 1/20 of a 50 Hz period, at most half a frame
        em.set_implicit_step(em.implicit_dt_max(output_dt=b.output_dt), b.output_dt)
    ta = rec["ta"]
    j0 = rec["k_mech"] - rec["k_first"]        # index of t_mech in ta
    t_mech = rec["k_mech"] * b.dt
    t_prev = t_mech - EQ_LEAD_STEPS * b.dt
    with Stopwatch() as start:
        # The start (two equilibria) depends only on the lattice's elastic constants: computed once
        # per (m, C) and shared by the settings that differ in dt, D_e, precision or mode.
        # (The quasi-static mode computes its own: its solver then warm-starts from them.)
        key = (quick, s.mech_coarsen, s.C)
        if key not in _STARTS or s.mode == "quasistatic":
            em.t = t_prev
            em.set_tension(ta[0])
            u_prev, _ = em.equilibrium()
            em.t = t_mech
            em.set_tension(ta[j0])
            u0, _ = em.equilibrium()
            _STARTS[key] = (u_prev, u0)
        u_prev, u0 = _STARTS[key]
        em.t = t_mech
        em.set_tension(ta[j0])
        em.start_mechanics("rest")
        em.set_mechanics_state(u0, (u0 - u_prev) / (t_mech - t_prev))
    spf = b.steps_per_frame
    frames = [em.fiber_strain_nodes()]
    n_steps = (b.n_frames - 1) * spf
    if s.mode in ("dynamic", "implicit"):
        # the first excitation interval (implicit: the first mechanics step, its multigrid's first
        # build) compiles the kernels: it runs outside the stopwatch, and the window's wall time is the
        # rest scaled by n / (n - n0)
        n0 = round(em.implicit_dt / b.dt) if s.mode == "implicit" else 1
        for j in range(n0):
            em.set_tension(ta[j0 + j], ta[j0 + j + 1])
            em.step(1)
            if (j + 1) % spf == 0:
                frames.append(em.fiber_strain_nodes())
        with Stopwatch() as sw:
            for j in range(n0, n_steps):
                em.set_tension(ta[j0 + j], ta[j0 + j + 1])
                em.step(1)
                if (j + 1) % spf == 0:
                    frames.append(em.fiber_strain_nodes())
        wall = sw.wall * n_steps / (n_steps - n0)
    else:
        with Stopwatch() as sw:
            for f in range(1, b.n_frames):
                em.t = t_mech + f * b.output_dt
                em.set_tension(ta[j0 + f * spf])
                frames.append(em.fiber_strain_nodes())
        wall = sw.wall
    E = np.stack(frames).astype(np.float64)
    if not np.all(np.isfinite(E)):
        raise RuntimeError(f"accuracy mechanics: setting {s} produced a non-finite fiber strain")
    return {"E_f": E, "coords": em.mech_coords(), "wall_s": wall, "start_s": start.wall,
            "dt_mech_s": em.dt_mech if s.mode == "dynamic" else None,
            "implicit_dt_s": em.implicit_dt if s.mode == "implicit" else None,
            "implicit_chord_steps": em.implicit_iterations, "implicit_builds": em.implicit_builds,
            "substeps": em.mech_substeps_done, "nodes": int(np.prod(em.lat.shape))}


def _on_grid(E, src, dst):
    """``E[t, x, y, z]`` on grid ``src`` (per-axis coordinates) trilinearly at grid ``dst`` (outside
    ``src``'s span: its nearest boundary value)."""
    if all(len(a) == len(b) and np.allclose(a, b) for a, b in zip(src, dst)):
        return E
    from scipy.interpolate import RegularGridInterpolator

    pts = np.stack(np.meshgrid(*[np.clip(d, s[0], s[-1]) for s, d in zip(src, dst)], indexing="ij"), -1)
    out = np.empty((E.shape[0],) + pts.shape[:-1])
    for t in range(E.shape[0]):
        out[t] = RegularGridInterpolator(tuple(src), E[t])(pts)
    return out


@lru_cache(maxsize=32)
def analysed(quick: bool, s: Setting) -> dict:
    """The run's analysed frames: ``E_f``, mechanical filaments and the top surface's singularities."""
    from emtaichi.analysis import volume

    b = box_for(quick)
    r = mechanics_run(quick, s)
    rec = excitation_record(quick)
    E = r["E_f"]
    first = int(round(b.edge / b.output_dt))
    last = E.shape[0] - first
    ph, amp = volume.hilbert_chunked(E)
    fil = volume.filaments_per_frame(ph[first:last], amp[first:last], r["coords"])
    xm, xe = r["coords"], rec["coords"]
    sf = volume.analyse_surface(E[:last][..., -1], xm[:2], rec["U"][:last][..., -1], xe[:2],
                                radius=b.circle_radius, distance=b.pairing_distance, lead=first)
    return {"E_f": E[first:last], "coords": xm, "filaments": fil, "n_frames": last - first,
            "surface": sf["summary"]}


def compare(quick: bool, s: Setting, ref: Setting) -> dict:
    """Errors of setting ``s`` against ``ref`` (see the module docstring)."""
    from emtaichi.analysis.filaments import median_distances

    b = box_for(quick)
    a, r = analysed(quick, s), analysed(quick, ref)
    E = _on_grid(a["E_f"], a["coords"], r["coords"])
    per_frame = [relative_l2(E[t], r["E_f"][t]) for t in range(E.shape[0])]
    nT = r["n_frames"]
    cnt = np.bincount([f.frame for f in a["filaments"]], minlength=nT)[:nT]
    cnt_ref = np.bincount([f.frame for f in r["filaments"]], minlength=nT)[:nT]
    d = median_distances(a["filaments"], r["filaments"]) if a["filaments"] else np.array([])
    d = d[np.isfinite(d)]
    sa, sr = a["surface"], r["surface"]

    def agree(key):
        return float(np.mean(np.asarray(sa[key]) == np.asarray(sr[key])))

    # The analysis sees the strain's fluctuation (the Hilbert transform of the time-mean-subtracted
    # E_f): its error is the primary one. The static part (the mean contraction, ~10x larger) would
    # hide it in a relative L2 of E_f itself.
    def fl(X):
        return X - X.mean(axis=0)

    # on a coarser lattice, also against the reference sampled at its own nodes: the error of what
    # the coarse lattice can represent at all
    E_ref_here = _on_grid(r["E_f"], r["coords"], a["coords"])
    return {
        "E_f_fluct_rel_l2": relative_l2(fl(E), fl(r["E_f"])),
        "E_f_fluct_rel_l2_at_own_nodes": relative_l2(fl(a["E_f"]), fl(E_ref_here)),
        "E_f_rel_l2": relative_l2(E, r["E_f"]),
        "E_f_worst_frame_rel_l2": float(np.max(per_frame)),
        "filament_count_agreement": float(np.mean(cnt == cnt_ref)),
        "filaments_per_frame_mean": float(cnt.mean()),
        "filament_position_median_mm": float(np.median(d) / units.MM) if d.size else math.nan,
        "filament_position_median_cells": float(np.median(d) / b.dx) if d.size else math.nan,
        "surface_count_agreement": agree("mech_per_frame"),
        "surface_paired_agreement": agree("mech_paired_per_frame"),
        "surface_unpaired_agreement": agree("mech_unpaired_per_frame"),
    }


METRIC = "E_f fluctuation relative L2"


def _rows(quick: bool, name: str, values, ref_value, to_setting, note: str = "") -> list:
    ref = to_setting(ref_value)
    rows = []
    for v in values:
        s = to_setting(v)
        run = mechanics_run(quick, s)
        is_ref = v == ref_value
        if is_ref:
            a = analysed(quick, s)
            errs = {"filaments_per_frame_mean": len(a["filaments"]) / max(a["n_frames"], 1)}
        else:
            errs = compare(quick, s, ref)
        cost = {"start_s": run["start_s"], "nodes": run["nodes"], "substeps": run["substeps"],
                "dt_mech_s": run["dt_mech_s"]}
        if s.mode == "implicit":
            cost.update(implicit_dt_s=run["implicit_dt_s"], implicit_chord_steps=run["implicit_chord_steps"],
                        implicit_builds=run["implicit_builds"])
        rows.append(Row(knob=f"mechanics.{name}", value=v, wall_s=run["wall_s"],
                        error=0.0 if is_ref else errs["E_f_fluct_rel_l2"], metric=METRIC, errors=errs,
                        reference=is_ref, note=note, cost=cost))
    return rows


def _knob(name, values, quick_values, ref, to_setting, reference, note=""):
    return Knob(name=name, group="mechanics", reference=reference,
                run=lambda quick: _rows(quick, name, quick_values if quick else values, ref, to_setting,
                                        note=note))


def preset_setting(name: str) -> Setting:
    """The mechanics of the cube's preset ``name`` (emtaichi.core.presets) as a setting of this box: the
    substep as a fraction of the bound (0: 0.9; the seed's 3.27 us: its 0.41), the lattice, the
    precision and the mode (``auto`` resolved by the modal check on the full box, as the scenes do)."""
    from emtaichi.core.presets import CUBE

    from emtaichi.mechanics import modal
    from emtaichi.mechanics.lattice import LatticeParams

    p = CUBE[name]
    frac = 0.9 if p["dt_mech"] == 0 else p["dt_mech"] / SEED_BOUND
    mode = p["mechanics_mode"]
    if mode == "auto":                 # as the scene resolves it: the modal check on this box
        b = box_for(False)
        lp = LatticeParams.from_wave_speed(C=BASE.C, D_e=BASE.D_e, a=b.dx, p_over_E=b.p_over_E)
        from emtaichi.core.fibers import Fibers

        mode, _ = modal.resolve_mode(mode, lp, b.shape, b.dx, 1.0 / modal.SCROLL_PERIOD_S,
                                     fibers=Fibers.parse(b.fibers), load="scroll")
    return replace(BASE, dt_frac=frac, mech_coarsen=p["mech_coarsen"], precision=p["precision"], mode=mode)


CM2 = units.CM2_PER_S
KNOBS = [
    _knob("dt_frac", (SEED_DT_FRAC, 0.7, 0.9, 1.0), (SEED_DT_FRAC, 0.9), SEED_DT_FRAC,
          lambda v: replace(BASE, dt_frac=v), "the seed's substep, 0.41 of the Gershgorin bound",
          note="mechanics substep as a fraction of the lattice's Gershgorin stability bound"),
    _knob("mech_coarsen", (1, 2, 3, 4), (1, 2), 1, lambda v: replace(BASE, mech_coarsen=v),
          "the seed's single lattice (m = 1)",
          note="mechanics lattice spacing m a; its E_f interpolated onto the fine nodes"),
    _knob("C", (2.0, 5.0, 10.0, 20.0), (5.0, 20.0), 20.0, lambda v: replace(BASE, C=v),
          "C = 20 m/s, the stiffest (closest to the quasi-static limit)",
          note="elastic wave speed sqrt(E / rho), m/s; the seed's 5 m/s"),
    _knob("D_e", (2.75 * CM2, 5.5 * CM2, 11 * CM2, 22 * CM2), (5.5 * CM2, 11 * CM2), 11 * CM2,
          lambda v: replace(BASE, D_e=v), "the seed's D_e = 11 cm^2/s",
          note="elastic diffusion eta / rho, m^2/s"),
    _knob("precision", ("f64", "f32"), ("f64", "f32"), "f64", lambda v: replace(BASE, precision=v), "f64"),
    _knob("mode", ("dynamic", "quasistatic", "implicit"), ("dynamic", "quasistatic", "implicit"), "dynamic",
          lambda v: replace(BASE, mode=v), "dynamic (inertia and damping, the seed)",
          note="quasistatic: the lattice's equilibrium at each frame, no substeps; implicit: the same "
               "dynamics in Newmark steps of 1/20 of a 50 Hz period (1 ms; at most half a frame)"),
    _knob("preset", ("seed", "balanced", "fast"), ("seed", "balanced", "fast"), "seed", preset_setting,
          "the seed preset (the seed's substep, one lattice, f64)",
          note="the mechanics of the 3D scenes' presets (emtaichi.core.presets); their excitation steps are the "
               "excitation dt knob's rows"),
]
