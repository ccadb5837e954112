"""scroll_cube: the seed's 1.2 cm cube, one scroll wave, electrical and mechanical filaments.

Reproduces the seed's figure of electromechanical filaments in a small bulk tissue (section
"Three-dimensional Dynamics" of A. Molavi Tabrizi, A. Mesgarnejad, M. Bazzi, S. Luther, J. Christoph and
A. Karma, "Spatiotemporal Organization of Electromechanical Phase Singularities during High-Frequency
Cardiac Arrhythmias", arXiv:2107.09223; docs/model.md): 40 x 40 x 40 nodes at
a = 0.3 mm, free surfaces, Karma excitation at Re = 0.8 driving the mass-spring lattice one way
(C = 5 m/s, D_e = 11 cm^2/s, p/E = 3), fibers along x or rotating through the wall (x at the bottom,
y at the top). What the seed reports: one straight electrical filament at the centre along z, a
co-located mechanical filament in both fiber cases, and with fibers along x one extra unpaired
mechanical filament attached to the boundary (none with rotating fibers).

Protocol: S1 (a plane wave from the y = 0 face at t = 0), S2 (the half x < L/2 depolarised at
``t_s2``). The seed gives no timing for the cube; at 0.25 s the S1 wave's tail is half way across,
so S2 breaks it into one scroll (at 0.35 s, the slab's timing, the cube has recovered and S2 only
starts a plane wave). The scroll settles by about 0.5 s (period ~70 ms). Mechanics runs only over the
analysis window: the lattice starts at ``t_mech`` from its static equilibrium under the tension of that
moment, with the quasi-static velocity (from a second equilibrium a few steps earlier), so it starts
without a jolt; frames from ``t_analysis`` are analysed. Docs: docs/electromechanics.md.
"""

import logging
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from emtaichi.core import presets
from emtaichi.core import units
from emtaichi.run.checkpoint import resumable
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.fibers import ROTATING_HELP, Fibers
from emtaichi.record.movie_files import FIBER_FIELD_HELP, MASK_HELP, TissueFiles
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)

ARCHS = ("cpu", "cuda", "vulkan", "metal")   # not opengl: its probe crashes on some headless machines


def check_fibers(text):
    err = Fibers.check_text(text)
    if err:
        return err
    if Fibers.parse(text).kind == "iso":
        return "fibers must be uniform or rotating (the active force acts along them)"
    return None


def _check_effects(text):
    from emtaichi.coupled.electromechanics import Effects

    return Effects.check_text(text)


@dataclass(frozen=True)
class Params(Config, TissueFiles):
    nx: int = param(40, "nodes along x", ge=8, le=400)
    ny: int = param(40, "nodes along y", ge=8, le=400)
    nz: int = param(40, "nodes along z (through the wall)", ge=3, le=200)
    preset: str = param("balanced", "numerical preset (docs/accuracy.md): fast, balanced (meets the "
                        "accuracy budget) or seed (the seed's steps, f64); a --set of one of its parameters "
                        "overrides it", choices=presets.NAMES)
    dx: float = param(0.3 * units.MM, "lattice spacing a", unit="m", gt=0.0, le=0.005)
    dt: float = param(0.1 * units.MS, "excitation time step (checked against its stability bound)",
                      unit="s", gt=0.0)
    dt_mech: float = param(0.0, "largest mechanics substep wanted; 0: 0.9 of the lattice's stability "
                           "bound", unit="s", ge=0.0)
    mech_coarsen: int = param(1, "mechanics lattice spacing in excitation spacings (1: the seed's one "
                              "lattice)", unit="1", ge=1, le=4)
    fibers: str = param("x", "fiber architecture; " + ROTATING_HELP, check=check_fibers,
                        allowed="x, y, degrees, rotating[:B:T]")
    Re: float = param(0.8, "restitution parameter (0.8: one stable scroll)", unit="1", gt=0.0, le=20.0)
    protocol: str = param("s1s2", "s1s2 (a scroll wave) or focal (pacing at the top surface's centre: "
                          "target waves, no electrical filament)", choices=("s1s2", "focal"))
    t_s2: float = param(0.25, "S2 time (x < L/2 depolarised)", unit="s", gt=0.0)
    pacing_period: float = param(0.3, "focal pacing period (protocol focal)", unit="s", gt=0.0)
    t_mech: float = param(0.55, "mechanics starts (from its equilibrium under the tension then)",
                          unit="s", ge=0.0)
    t_analysis: float = param(0.6, "first analysed frame; as long before t_end is dropped too (Hilbert "
                              "edge artefacts)", unit="s", ge=0.0)
    t_end: float = param(1.0, "simulated time", unit="s", gt=0.0, le=100.0)
    output_dt: float = param(5 * units.MS, "record cadence", unit="s", gt=0.0)
    mechanics_mode: str = param("auto", "dynamic (inertia and damping, the seed), quasistatic (the "
                                "equilibrium under each frame's tension, no substeps), implicit (the "
                                "dynamics in implicit Newmark steps chosen for accuracy; the whole box "
                                "only) or auto (quasistatic where the modal check finds the load's "
                                "quasi-static error within 5 % of the strain; dynamic otherwise)",
                                choices=("auto", "dynamic", "quasistatic", "implicit"))
    implicit_mode_hz: float = param(50.0, "mechanics_mode implicit: the highest frequency its step "
                                    "resolves; the step is at most 1/20 of its period and half of "
                                    "output_dt (50 Hz: 1 ms, the scroll's third harmonic and the slab's "
                                    "in-plane modes)", unit="Hz", gt=0.0, le=1e5)
    qs_solver: str = param("auto", "linear solver of the quasi-static frames: mg (the Taichi multigrid), "
                           "lu (sparse LU), amg (pyamg, the numpy reference) or auto (the multigrid above 20 000 "
                           "unknowns, the LU below)", choices=("auto", "mg", "lu", "amg"))
    effects: str = param("excitation,tension,mechanics", "simulated effects", check=_check_effects,
                         allowed="a comma-separated subset of excitation, tension, mechanics")
    C: float = param(5.0, "elastic wave speed sqrt(E / rho)", unit="m/s", gt=0.0, le=100.0)
    D_e: float = param(11 * units.CM2_PER_S, "elastic diffusion eta / rho", unit="m^2/s", ge=0.0)
    p_over_E: float = param(3.0, "volumetric penalty p / E", unit="1", ge=0.0, le=10.0)
    active_rule: str = param("seed", "active pair: seed (Ta E a^2) or stress (active stress Ta E)",
                             choices=("seed", "stress"))
    pairing_distance: float = param(2.0 * units.MM, "a mechanical filament (surface singularity) is paired "
                                    "when its median distance to an electrical one is within this",
                                    unit="m", gt=0.0)
    circle_radius: float = param(1.2 * units.MM, "radius of the circle score on the surfaces", unit="m",
                                 gt=0.0)
    precision: str = param("f32", "float precision of the whole state", choices=("f32", "f64"))
    arch: str = param("cpu", "Taichi backend (cpu, or a GPU backend where present)", choices=ARCHS)
    mask: str = param("", MASK_HELP + "; the mechanics keeps the cubes with 8 tissue corners")
    fiber_field: str = param("", FIBER_FIELD_HELP + "; the active force follows it too")

    def check(self):
        if self.t_s2 >= self.t_end:
            raise ConfigError(f"t_s2 must be < t_end = {self.t_end:g} s, got {self.t_s2:g}")
        if not self.t_mech <= self.t_analysis < self.t_end:
            raise ConfigError(f"t_analysis must be in [t_mech, t_end) = [{self.t_mech:g}, {self.t_end:g}) s, "
                              f"got {self.t_analysis:g}")
        from emtaichi.analysis.phase import edge_trimmed_window

        lo, hi = edge_trimmed_window(self.t_mech, self.t_analysis, self.t_end)
        frames = (hi - lo) / self.output_dt
        if frames < 8:
            raise ConfigError(f"t_end must leave at least 8 analysed frames of output_dt = {self.output_dt:g} s "
                              f"between t_analysis and t_end - (t_analysis - t_mech), got {frames:.1f}")
        if self.output_dt < self.dt:
            raise ConfigError(f"output_dt must be >= dt = {self.dt:g} s, got {self.output_dt:g}")
        if self.mechanics_mode == "implicit" and (self.mask or self.fiber_field):
            raise ConfigError("mechanics_mode implicit needs the whole box (its multigrid coarsens the "
                              f"box), got {'mask' if self.mask else 'fiber_field'} = "
                              f"{self.mask or self.fiber_field!r}; use dynamic or quasistatic")
        tissue = self.check_tissue_files()   # read and checked here, before the run writes anything
        if tissue is not None and "mechanics" in self.effects:
            from emtaichi.coupled.electromechanics import check_mechanics_tissue

            check_mechanics_tissue(tissue, (self.nx, self.ny, self.nz), self.mech_coarsen)


Params.PRESETS = presets.CUBE


def _init_arch(ctx, p):
    ti = ctx.init_taichi(p.precision, arch=p.arch)
    if p.arch != "cpu":
        got = ti.lang.impl.current_cfg().arch
        if got != getattr(ti, p.arch):
            raise ConfigError(f"arch must be a backend this machine has (cpu here), got {p.arch!r}")
    return ti


@resumable
def run(ctx):
    p = ctx.params
    ti = _init_arch(ctx, p)
    from emtaichi.analysis import volume
    from emtaichi.analysis.phase import edge_trimmed_window
    from emtaichi.run.driver import Driver
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics
    from emtaichi.excitation.karma import KarmaParams
    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.excitation.stimulus import s1s2
    from emtaichi.core.watchdog import Watchdog

    shape = (p.nx, p.ny, p.nz)
    dx, dt = p.dx, p.dt
    fib = Fibers.parse(p.fibers)
    effects = Effects.parse(p.effects)
    mech = effects.mechanics
    lp = LatticeParams.from_wave_speed(C=p.C, D_e=p.D_e, a=dx, p_over_E=p.p_over_E,
                                       active_rule=p.active_rule)
    mode, modal_check = p.mechanics_mode, None
    tissue = p.tissue()
    if mech and mode == "implicit":
        pass            # the dynamics, in steps chosen for accuracy: valid whatever the modes
    elif mech:
        from emtaichi.mechanics import modal

        drive = 1.0 / modal.SCROLL_PERIOD_S
        if p.protocol == "focal":   # a paced beat's tension rises and falls over about a rotation period
            drive = max(drive, 1.0 / p.pacing_period)
        # the load the check judges: one straight scroll (S1-S2 at Re < 1) with the scene's fibers (the
        # check models it with fibers uniform through the wall only); a paced beat, a breakup (Re 1.0) or
        # a user's fiber field has no load model: the worst case
        scroll = p.protocol == "s1s2" and p.Re < 1.0 and not p.fiber_field
        mode, modal_check = modal.resolve_mode(p.mechanics_mode, lp, shape, dx, drive, tissue,
                                               fibers=fib if scroll else None,
                                               load="scroll" if scroll else None)
    else:
        mode = "dynamic"
    em = ElectroMechanics(shape, dx, dt, effects, karma=KarmaParams(Re=p.Re), lattice=lp, fibers=fib,
                          precision=p.precision, mech_coarsen=p.mech_coarsen,
                          dt_mech=p.dt_mech if p.dt_mech > 0 else None, mechanics_mode=mode,
                          mask=tissue, fiber_angles=p.fiber_angles(tissue))
    em.qs_solver = p.qs_solver
    if mech and mode == "implicit":
        em.set_implicit_step(em.implicit_dt_max(p.implicit_mode_hz, p.output_dt), p.output_dt)
        log.info("mechanics implicit: Newmark steps of %.4g ms (%d excitation steps)", em.implicit_dt * 1e3,
                 round(em.implicit_dt / dt))
    if p.protocol == "s1s2":
        sched = s1s2(shape, dx, t_s2=p.t_s2)
    else:
        from emtaichi.excitation.stimulus import StimulusSchedule, focal_pacing, top_centre

        sched = StimulusSchedule([focal_pacing(top_centre(shape, dx), p.pacing_period,
                                               count=int(p.t_end / p.pacing_period) + 1, radius=3 * dx)])

    # -- record ----------------------------------------------------------------------------------
    rec = ctx.record
    rec.set_grid(*em.coords())
    rec.add_field("U", shape, units="1", description="transmembrane voltage (Karma, dimensionless)")
    if tissue is not None:
        rec.write_dataset("analysis/tissue", tissue.astype(np.uint8), units="1", grid="grid",
                          description="the tissue mask the run used (1: tissue), [x, y, z]")
    if effects.tension:
        rec.add_field("Ta", shape, units="1", description="active tension Ta / E (strain units)")
    if mech:
        rec.set_grid(*em.mech_coords(), name="grid_mech")
        rec.add_field("E_f", em.lat.shape, units="1", grid="grid_mech",
                      description="Green-Lagrange fiber strain f.E f at the mechanics nodes (mean of the "
                                  "adjacent cubes; with a mask, of the kept ones, 0 off the tissue)")
        if tissue is not None:
            rec.write_dataset("analysis/tissue_mech", em.lat.geometry.live_nodes().astype(np.uint8),
                              units="1", grid="grid_mech",
                              description="the mechanics nodes simulated (1: of a kept cube), [x, y, z]")
    times, kinetic = [], []

    def frame(t, step):
        # one grouped copy of the voltage (and tension): one kernel variant for the run
        st = em.ex.state(("U", "Ta") if effects.tension else ("U",))
        if mech:
            if not em.mech_on:
                return
            st["E_f"] = em.fiber_strain_nodes()
            kinetic.append(em.lat.kinetic_energy())
        watchdog.check_now(t, step, **st)
        times.append(t)
        ctx.frame(t, **st)

    watch = {"U": lambda: em.ex.U, "v": em.ex.v}
    if mech:
        watch.update(u=em.lat.u, v_mech=em.lat.v)
    watchdog = Watchdog(watch, spacing=dx, every=200)

    # -- time loop -------------------------------------------------------------------------------
    drv = Driver(em.step, dt, p.t_end)
    t_stim_end = sched.t_end + dt
    drv.before_step(lambda t, s: sched.apply(em.ex, t, dt) if t <= t_stim_end else None)
    start_info = {}
    if mech:
        lead = 20 * dt             # the earlier equilibrium for the start velocity
        prev = {}

        # the start's solves take minutes on the slab: the progress line says what they do, Ctrl-C answers
        start_cb = ctx.solver_callback("mechanics start (equilibrium)")

        def first_equilibrium(t, s):
            prev["u"], _ = em.equilibrium(callback=start_cb)
            prev["t"] = em.t
            ck.hold("between the two equilibria of the mechanics start")   # prev and the solver's warm state

        def start(t, s):
            start_info.update(em.start_mechanics("quasistatic", previous=(prev["u"], prev["t"]),
                                                 callback=start_cb))
            ck.release()

        if p.t_mech - lead > 0 and mode in ("dynamic", "implicit"):
            drv.at(p.t_mech - lead, first_equilibrium, name="equilibrium_s")
            drv.at(p.t_mech, start, name="mechanics_start_s")
        else:
            drv.at(p.t_mech, lambda t, s: start_info.update(em.start_mechanics("quasistatic",
                                                                               callback=start_cb)),
                   name="mechanics_start_s")
    drv.every(p.output_dt, frame, start=p.t_mech, name="frames_s")
    drv.every_steps(watchdog.every, lambda t, s: watchdog.check(t, s), name="watchdog_s")
    ck = ctx.checkpoints(drv, parts={"em": em},
                         buffers={"times": times, "kinetic": kinetic, "start_info": start_info})
    t_run = time.perf_counter()
    with ck:   # resuming: the stopped run's state first; a checkpoint on a wall-clock cadence and at a stop
        # the bar and its ETA count the mechanics phase at its expected cost, not as simulated time
        r = em.mechanics_cost_ratio(p.output_dt)
        timings = drv.run(progress=ctx.progress(p.t_end, work=lambda t: t + r * max(0.0, t - p.t_mech)),
                          stop=ctx.raise_if_stopped)
    wall_run = time.perf_counter() - t_run

    # -- analysis over the window -----------------------------------------------------------------
    t_an = time.perf_counter()
    rec.flush()
    times = np.asarray(times)
    # The Hilbert transform runs over every recorded frame (t_mech to t_end); the frames within
    # t_analysis - t_mech of either end are dropped (its edge artefacts fall there).
    lo, hi = edge_trimmed_window(p.t_mech, p.t_analysis, p.t_end)
    first = int(np.searchsorted(times, lo - 1e-9))
    last = max(first + 1, int(np.searchsorted(times, hi + 1e-9)))
    sl = slice(first, last)
    win = times[sl]
    xe = em.coords()
    eph, eamp = (a[sl] for a in volume.hilbert_chunked(rec.file["fields/U"]))
    elec = volume.filaments_per_frame(eph, eamp, xe)
    summary = {"effects": effects.describe(), "fibers": fib.describe(), "frames_analysed": int(win.size),
               "analysis_window_s": [float(win[0]), float(win[-1])], "mechanics_mode": mode,
               "modal_check": modal_check.to_dict() if modal_check is not None else None}
    if mech:
        summary["accuracy"] = presets.accuracy_note(p.mech_coarsen) or {
            "within_budget": True, "mech_coarsen": 1,
            "text": "the single mechanics lattice: inside the accuracy budget (docs/accuracy.md)"}
    nT = win.size
    rec.write_dataset("analysis/elec/phase", eph, units="rad", grid="grid", axis_order="t,x,y,z",
                      description="Hilbert phase of the mean-subtracted voltage over the analysis window")
    rec.write_dataset("analysis/elec/amplitude", eamp, units="1", grid="grid", axis_order="t,x,y,z",
                      description="Hilbert amplitude of the voltage")
    rec.write_dataset("analysis/time", win, units="s", description="times of the analysed frames")
    elec_table = volume.filament_table_with_pairing(elec)
    rec.write_table("analysis/elec/filaments", elec_table,
                    units={"length": "m", "ends": "1", "filament": "1", "point": "1"},
                    description="electrical filaments: points in /grid coordinates, per frame of "
                                "/analysis/time, oriented; ends: closed, boundary, masked or mixed")
    summary["elec_filaments"] = _straightness(elec, xe, nT)
    summary["elec_filaments"]["bend"] = _bend(elec, nT)
    summary["elec_filaments"]["tracks"], elec_track_of = _filament_tracks(rec, "elec", elec_table, nT, p)
    if mech:
        xm = em.mech_coords()
        mph, mamp = (a[sl] for a in volume.hilbert_chunked(rec.file["fields/E_f"]))
        mfil = volume.filaments_per_frame(mph, mamp, xm)
        dist = volume.median_distances(mfil, elec)
        paired = dist <= p.pairing_distance
        rec.write_dataset("analysis/mech/phase", mph, units="rad", grid="grid_mech", axis_order="t,x,y,z",
                          description="Hilbert phase of the mean-subtracted fiber strain")
        rec.write_dataset("analysis/mech/amplitude", mamp, units="1", grid="grid_mech", axis_order="t,x,y,z",
                          description="Hilbert amplitude of the fiber strain")
        mech_table = volume.filament_table_with_pairing(mfil, paired, dist)
        rec.write_table("analysis/mech/filaments", mech_table,
                        units={"length": "m", "ends": "1", "filament": "1", "point": "1",
                               "paired": "1", "median_distance": "m"},
                        description="mechanical filaments (points in /grid_mech coordinates); paired: "
                                    "median distance to the nearest electrical filament of the frame "
                                    "within the pairing distance")
        fs = volume.filament_stats(elec, mfil, paired, nT)
        fin = dist[np.isfinite(dist)]
        fs["median_distance_quantiles_m"] = (np.quantile(fin, [0, 0.25, 0.5, 0.75, 1]).tolist()
                                             if fin.size else None)
        fs["median_distances_m"] = np.round(fin, 6).tolist()
        # from the electrical side: how many electrical filaments have a mechanical partner
        de = volume.median_distances(elec, mfil)
        fe = de[np.isfinite(de)]
        fs["elec_with_mech_partner_fraction"] = (float(np.mean(de <= p.pairing_distance)) if de.size
                                                 else None)
        fs["elec_to_mech_distance_quantiles_m"] = (np.quantile(fe, [0, 0.25, 0.5, 0.75, 1]).tolist()
                                                   if fe.size else None)
        fs["mech_paired_bend"] = _bend([f for f, q in zip(mfil, paired) if q], nT)
        fs["mech_tracks"], mech_track_of = _filament_tracks(rec, "mech", mech_table, nT, p)
        summary["filaments"] = fs
        ef = np.asarray(rec.file["fields/E_f"][first:last])
        summary["E_f_abs_max"] = float(np.abs(ef).max())
        summary["E_f_fluctuation_abs_max"] = float(np.abs(ef - ef.mean(axis=0)).max())
        # the top and bottom surfaces as 2D records (with a mask: the tissue's, column by column)
        surf_e, surf_m = _surfaces(rec.file, "analysis/tissue"), _surfaces(rec.file, "analysis/tissue_mech")
        for name in ("top", "bottom"):
            sf = volume.analyse_surface(surf_m[name](np.asarray(rec.file["fields/E_f"][:last])), xm[:2],
                                        surf_e[name](np.asarray(rec.file["fields/U"][:last])), xe[:2],
                                        radius=p.circle_radius, distance=p.pairing_distance, lead=first)
            rec.write_table(f"analysis/mech/surface_{name}/singularities", sf["mech"],
                            description=f"{name} surface mechanical singularities (/grid_mech x, y), "
                                        "classified: paired, score (seed), score_r (circle)")
            rec.write_table(f"analysis/elec/surface_{name}/singularities", sf["elec"],
                            description=f"{name} surface electrical singularities (/grid x, y)")
            if name == "top":   # what the figure draws
                rec.write_dataset("analysis/mech/surface_top/phase", sf["mech_phase"], units="rad",
                                  grid="grid_mech", axis_order="t,x,y",
                                  description="Hilbert phase of E_f on the top surface, analysed frames")
                rec.write_dataset("analysis/mech/surface_top/amplitude", sf["mech_amplitude"], units="1",
                                  grid="grid_mech", axis_order="t,x,y",
                                  description="Hilbert amplitude of E_f on the top surface")
            summary[f"surface_{name}"] = sf["summary"]
            summary[f"surface_{name}"]["unpaired_geometry"] = _unpaired_geometry(sf["mech"], sf["elec"], xm)
            summary[f"surface_{name}"]["tracks"], track_of = _surface_tracks(rec, name, sf["mech"], xm, nT, p)
            if name == "top":   # the recording shows the top surface's singularities and their tracks
                ctx.analysis("mech_top", win, phase=sf["mech_phase"], amplitude=sf["mech_amplitude"],
                             singularities=sf["mech"], track_of=track_of, coords=xm[:2], first_frame=first)
        rec.write_dataset("mech/kinetic_energy", np.asarray(kinetic), units="J",
                          description="lattice kinetic energy at each recorded frame (from t_mech)")
        rec.write_dataset("mech/time", times, units="s", description="times of the recorded frames")
        ctx.analysis("mech", win, phase=mph, amplitude=mamp, filaments=mech_table,
                     filament_track_of=mech_track_of, first_frame=first)
    ctx.analysis("elec", win, phase=eph, amplitude=eamp, filaments=elec_table,
                 filament_track_of=elec_track_of, first_frame=first)
    wall_an = time.perf_counter() - t_an

    # -- cost ------------------------------------------------------------------------------------
    cost = {"wall_run_s": wall_run, "wall_analysis_s": wall_an, "steps": drv.n_steps,
            "step_wall_s": timings.get("step_s"), "frames_wall_s": timings.get("frames_s"),
            "watchdog_wall_s": timings.get("watchdog_s")}
    if mech:
        ns = em.mech_substeps_done * em.lat.n_nodes
        cost.update(mech_lattice=list(em.lat.shape), mech_substeps=em.mech_substeps_done,
                    dt_mech_s=em.dt_mech, substeps_per_step=em.n_sub,
                    start=dict(start_info), equilibrium_s=timings.get("equilibrium_s"),
                    mechanics_start_s=timings.get("mechanics_start_s"))
        cost["start"].pop("krylov_iterations", None)
        if kinetic:
            ke = np.asarray(kinetic)
            cost["kinetic_energy_first_last_J"] = [float(ke[0]), float(ke[-1])]
        summary["node_substeps"] = ns
        if mode == "quasistatic":
            qs = em.quasistatic_solver()
            cost.update(quasistatic_solves=em.qs_solves, quasistatic_wall_s=em.qs_wall_s,
                        quasistatic_steps=em.qs_steps, quasistatic_solver=qs.linear_solver)
            if qs.linear_solver == "mg" and qs.multigrid_levels is not None:
                cost["multigrid_levels"] = qs.multigrid_levels
        elif mode == "implicit":
            cost.update(implicit_dt_s=em.implicit_dt, implicit_steps=em.implicit_steps,
                        implicit_chord_steps=em.implicit_iterations, implicit_builds=em.implicit_builds,
                        implicit_wall_s=em.implicit_wall_s)
            if em.implicit is not None and em.implicit.mg is not None:
                cost["multigrid_levels"] = [list(s) for s in em.implicit.mg.level_shapes]
    summary["cost"] = cost
    ctx.summary.update(summary)
    # activation, APD and conduction velocity from the recorded voltage, beat by beat
    if em.ex is not None and "fields/U" in rec.file:
        ctx.activation_maps("U", level=em.ex.p.U_v, max_jump="auto")
    log.info("%s: %d frames analysed; run %.1f s, analysis %.1f s", ctx.scene.name, nT, wall_run, wall_an)
    rec.flush()
    ctx.save_figure(_figure(rec.file, ctx.summary, p, ctx.scene.name))


def _straightness(elec, xe, nT):
    """Electrical filaments per frame; of the longest: span in z, lateral wander, distance to the sides."""
    from emtaichi.analysis.pipeline import count_histogram

    cnt = np.bincount([f.frame for f in elec], minlength=nT)[:nT]
    Lz = xe[2][-1] - xe[2][0]
    spans, wander, side = [], [], []
    for t in range(nT):
        fs = [f for f in elec if f.frame == t]
        if not fs:
            continue
        f = max(fs, key=lambda g: g.length)
        P = f.points
        spans.append(float(np.ptp(P[:, 2]) / Lz) if Lz > 0 else 1.0)
        wander.append(float(np.max(np.hypot(P[:, 0] - P[:, 0].mean(), P[:, 1] - P[:, 1].mean()))))
        side.append(float(min(P[:, 0].min() - xe[0][0], xe[0][-1] - P[:, 0].max(),
                              P[:, 1].min() - xe[1][0], xe[1][-1] - P[:, 1].max())))
    return {
        "count_per_frame": cnt.tolist(),
        "count_hist": count_histogram(cnt),
        "longest_z_span_fraction_min": min(spans) if spans else None,
        "longest_lateral_wander_max_m": max(wander) if wander else None,
        "longest_distance_to_side_min_m": min(side) if side else None,
    }


def _bend(fils, nT):
    """The filaments' bend: per filament, the largest horizontal distance of a point from the filament's
    mean (x, y) (a straight filament along z has 0); the median and largest over all, m."""
    w = [float(np.max(np.hypot(f.points[:, 0] - f.points[:, 0].mean(), f.points[:, 1] - f.points[:, 1].mean())))
         for f in fils]
    return {"lateral_wander_median_m": float(np.median(w)) if w else None,
            "lateral_wander_max_m": max(w) if w else None, "filaments": len(w)}


def _unpaired_geometry(mech, elec, xm):
    """Where the unpaired mechanical surface singularities sit: each one's distance to the nearest free
    edge of the surface and to the nearest electrical singularity of its frame (the core), m.

    "The far ones preferentially near the free surfaces" is tested against a uniform scatter: the median
    edge distance of the unpaired ones farther from the core than their median, against that of points
    spread uniformly over the surface (a fine grid)."""
    x0, x1, y0, y1 = xm[0][0], xm[0][-1], xm[1][0], xm[1][-1]
    un = mech[~mech["paired"]]
    if not un.size:
        return {"unpaired": 0}
    edge = np.minimum.reduce([un["x"] - x0, x1 - un["x"], un["y"] - y0, y1 - un["y"]])
    core = np.full(un.size, np.inf)
    for n, r in enumerate(un):
        e = elec[elec["frame"] == r["frame"]]
        if e.size:
            core[n] = float(np.min(np.hypot(e["x"] - r["x"], e["y"] - r["y"])))
    gx, gy = np.meshgrid(np.linspace(x0, x1, 201), np.linspace(y0, y1, 201), indexing="ij")
    uniform = float(np.median(np.minimum.reduce([gx - x0, x1 - gx, gy - y0, y1 - gy])))
    fin = np.isfinite(core)
    far = fin & (core > np.median(core[fin])) if fin.any() else fin
    near = fin & ~far
    med = lambda a: float(np.median(a)) if a.size else None   # noqa: E731
    return {"unpaired": int(un.size), "edge_distance_median_m": med(edge),
            "core_distance_median_m": med(core[fin]),
            "far_half_edge_distance_median_m": med(edge[far]),
            "near_half_edge_distance_median_m": med(edge[near]),
            "uniform_edge_distance_median_m": uniform,
            "no_core_in_frame": int((~fin).sum())}


def _sym(img):
    m = float(np.nanmax(np.abs(img))) or 1.0
    return -m, m


def _surface_tracks(rec, name, table, xm, nT, p):
    """The surface's mechanical singularities followed over the window (``analysis/mech/surface_NAME/
    tracks`` and ``track_of``) and their summary: paired and unpaired lifetimes, how far they travel, the
    share of its life an unpaired one spends within the circle radius of a free edge. A link is at most
    the pairing distance per frame; births and deaths of opposite charges within it are a pair's; a
    singularity born or dying away from pairs and edges is a filament's end reaching or leaving the
    surface ("other"). Returns the summary and the track of every row of ``table``."""
    from emtaichi.analysis.tracks import EVENTS, bounds_of, track_points, track_summary, track_units

    track_of, tracks = track_points(table, n_frames=nT, max_step=p.pairing_distance, max_gap=1,
                                    pair_distance=p.pairing_distance, bounds=bounds_of(xm[:2]),
                                    edge=p.circle_radius)
    rec.write_table(f"analysis/mech/surface_{name}/tracks", tracks, units=track_units("m"),
                    description="the surface's mechanical singularities followed over the analysed window; "
                                f"birth and death kinds index {list(EVENTS)} (other: a filament's end)")
    rec.write_dataset(f"analysis/mech/surface_{name}/track_of", track_of.astype(np.int32), units="1",
                      description=f"the track of every row of analysis/mech/surface_{name}/singularities")
    return track_summary(tracks, dt=p.output_dt), track_of


def _filament_tracks(rec, kind, table, nT, p):
    """The filaments followed over the window (``analysis/KIND/filament_tracks``): links of at most the
    pairing distance (the mean distance between two frames' filaments); their count and lifetimes, and
    the track of every row of ``table``."""
    from emtaichi.analysis.tracks import FILAMENT_TRACK_UNITS, track_filaments

    track_of, tracks = track_filaments(table, n_frames=nT, max_step=p.pairing_distance, max_gap=1)
    col = np.array([track_of[(int(f), int(k))] for f, k in zip(table["frame"], table["filament"])],
                   dtype=np.int32) if table.size else np.zeros(0, np.int32)
    rec.write_table(f"analysis/{kind}/filament_tracks", tracks, units=FILAMENT_TRACK_UNITS,
                    description="filaments followed over the analysed window (links within the pairing "
                                "distance, the symmetric mean distance between the two frames' filaments)")
    rec.write_dataset(f"analysis/{kind}/filament_track_of", col, units="1",
                      description=f"the track of every row (point) of analysis/{kind}/filaments")
    life = tracks["frames"].astype(float)
    return {"tracks": int(tracks.size),
            "lifetime_frames_median": float(np.median(life)) if life.size else None,
            "lifetime_frames_max": int(life.max()) if life.size else None,
            "lifetime_median_s": float(np.median(life) * p.output_dt) if life.size else None,
            "whole_window": int(np.sum(tracks["frames"] == nT))}, col


def _surfaces(f, tissue_path):
    """The top and bottom surfaces of a record's node arrays ``[..., x, y, z]``: ``{"top": fn, "bottom":
    fn, "off": mask}``. Without a mask the box's faces (``off`` None); with the record's tissue at
    ``tissue_path``, per column its highest and lowest tissue node (a wedge's slope), ``off`` the
    columns without tissue (their values are those of a node at rest)."""
    if tissue_path not in f:
        return {"top": lambda a: a[..., -1], "bottom": lambda a: a[..., 0], "off": None}
    tis = np.asarray(f[tissue_path][()], bool)
    nz = tis.shape[2]
    k_top = nz - 1 - np.argmax(tis[:, :, ::-1], axis=2)
    k_bot = np.argmax(tis, axis=2)

    def pick(k):
        def fn(a):
            a = np.asarray(a)
            idx = np.broadcast_to(k[..., None], a.shape[:-1] + (1,))
            return np.take_along_axis(a, idx, axis=-1)[..., 0]
        return fn
    return {"top": pick(k_top), "bottom": pick(k_bot), "off": ~tis.any(axis=2)}


def _blank(img, off):
    """``img`` with the columns without tissue blank (NaN), for drawing."""
    img = np.asarray(img, dtype=np.float64)
    return img if off is None else np.where(off, np.nan, img)


def _figure(f, summary, p, name):
    """The scene's figure from its record ``f`` (an open HDF5 file or group) and summary: the filaments
    in 3D at the middle analysed frame, the top surface at that frame (U, Ta, E_f, the mechanical phase
    and amplitude, singularities by class), filament counts per frame, and the top surface's
    singularities of the whole window ("elimination")."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from emtaichi.analysis.filaments import table_lines

    mm = 1e3
    win = f["analysis/time"][()]
    nT = win.size
    k = nT // 2
    first = int(np.searchsorted(f["time"][()], win[0] - 1e-9))
    xe = [f[f"grid/{a}"][()] for a in "xyz"]
    mech = "fields/E_f" in f
    xm = [f[f"grid_mech/{a}"][()] for a in "xyz"] if mech else None
    mode = summary.get("mechanics_mode", p.mechanics_mode)
    elec_t = f["analysis/elec/filaments"][()]
    mech_t = f["analysis/mech/filaments"][()] if mech else None

    act = "analysis/activation/t_act" in f and f["analysis/activation/t_act"].shape[0] > 0
    fig = plt.figure(figsize=(24, 14.5 if act else 10), layout="constrained")
    gs = fig.add_gridspec(3 if act else 2, 6, height_ratios=[1, 1, 0.9] if act else None)
    if act:   # records of earlier versions have no activation maps
        _activation_row(fig, gs, f, xe, mm)
    # electrical wide and translucent, mechanical narrow and opaque, drawn on top whatever the depth
    # (computed_zorder off): a mechanical filament inside an electrical one stays visible
    ax3 = fig.add_subplot(gs[0:2, 0:2], projection="3d", computed_zorder=False)
    for pts, _ in table_lines(elec_t[elec_t["frame"] == k]):
        ax3.plot(*(pts.T * mm), color="k", lw=6, alpha=0.35, solid_capstyle="round", zorder=1)
    if mech:
        for pts, r in table_lines(mech_t[mech_t["frame"] == k]):
            ax3.plot(*(pts.T * mm), color="r", lw=1.6, ls="-" if r["paired"] else "--", zorder=2)
    ax3.legend([Line2D([], [], color="k", lw=6, alpha=0.35), Line2D([], [], color="r", lw=1.6),
                Line2D([], [], color="r", lw=1.6, ls="--")],
               ["electrical", "mechanical, paired", "mechanical, unpaired"], loc="upper left")
    L = [(x[-1] - x[0]) * mm for x in xe]
    for setl, x in zip((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim), xe):
        setl(x[0] * mm, x[-1] * mm)
    ax3.set_box_aspect(L)
    ax3.set_zticks(np.round(np.linspace(xe[2][0], xe[2][-1], 3) * mm, 1))
    ax3.set_xlabel("x (mm)", labelpad=8)
    ax3.set_ylabel("y (mm)", labelpad=8)
    ax3.set_zlabel("z (mm)", labelpad=2)
    ax3.set_title(f"filaments at t = {win[k]:.3f} s")

    ext_e = [xe[0][0] * mm, xe[0][-1] * mm, xe[1][0] * mm, xe[1][-1] * mm]
    se, sm = _surfaces(f, "analysis/tissue"), _surfaces(f, "analysis/tissue_mech")
    top_e, top_m = se["top"], sm["top"]
    at = f"t = {win[k]:.3f} s"   # every top panel shows the filaments' frame: say its time
    panels = [("U", _blank(top_e(f["fields/U"][first + k]), se["off"]), ext_e, f"U, top, {at}", "voltage U (1)",
               "viridis", None)]
    if "fields/Ta" in f:
        panels.append(("Ta", _blank(top_e(f["fields/Ta"][first + k]), se["off"]), ext_e, f"Ta, top, {at}",
                       "active tension Ta / E (1)", "viridis", None))
    if mech:
        ext_m = [xm[0][0] * mm, xm[0][-1] * mm, xm[1][0] * mm, xm[1][-1] * mm]
        ef = _blank(top_m(f["fields/E_f"][first + k]), sm["off"])
        panels.append(("E_f", ef, ext_m, f"E_f, top, {at}\n(blue: shortening)", "fiber strain E_f (1)", "RdBu_r",
                       _sym(ef)))
        # the surface's own transform; records of earlier versions have only the volume's (its top layer)
        sp = "analysis/mech/surface_top/" if "analysis/mech/surface_top/phase" in f else None
        ph = _blank(f[sp + "phase"][k] if sp else f["analysis/mech/phase"][k][..., -1], sm["off"])
        am = _blank(f[sp + "amplitude"][k] if sp else f["analysis/mech/amplitude"][k][..., -1], sm["off"])
        panels.append(("phase", ph, ext_m, f"mech. phase, top, {at}", "phase of E_f (rad)", "twilight",
                       (-np.pi, np.pi)))
        panels.append(("amp", am, ext_m, f"mech. amplitude, top, {at}", "amplitude of E_f (1)", "magma",
                       None))
        ms = f["analysis/mech/surface_top/singularities"][()]
        es = f["analysis/elec/surface_top/singularities"][()]
    slots = [gs[0, 2], gs[0, 3], gs[0, 4], gs[0, 5], gs[1, 2]]
    for slot, (pn, img, ext, title, cl, cmap, lim) in zip(slots, panels):
        ax = fig.add_subplot(slot)
        kw = {} if lim is None else dict(vmin=lim[0], vmax=lim[1])
        im = ax.imshow(np.asarray(img).T, origin="lower", extent=ext, cmap=cmap, **kw)
        if mech and pn in ("E_f", "phase", "amp"):
            rk = ms[ms["frame"] == k]
            ek = es[es["frame"] == k]
            ax.plot(ek["x"] * mm, ek["y"] * mm, "o", mfc="none", mec="k", ms=11, mew=1.6)
            pr = rk["pred_seed"]
            ax.plot(rk["x"][pr] * mm, rk["y"][pr] * mm, "o", color="tab:blue", ms=5, mec="w", mew=0.6)
            ax.plot(rk["x"][~pr] * mm, rk["y"][~pr] * mm, "x", color="tab:red", ms=7, mew=1.8)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        if slot is slots[3]:
            # the last column's bar went to the figure's right edge, far from its map (the column is as
            # wide as the plane below needs): drawn beside the map itself, nothing lies to its right
            fig.colorbar(im, cax=ax.inset_axes([1.05, 0.1, 0.05, 0.8]), label=cl)
        else:
            fig.colorbar(im, ax=ax, shrink=0.8, label=cl)

    # filament counts per frame
    ax = fig.add_subplot(gs[1, 3])
    cnt = lambda t, sel=None: np.bincount(   # noqa: E731
        [fr for fr, fi in {(int(a), int(b)) for a, b in zip(t["frame"][sel], t["filament"][sel])}],
        minlength=nT)[:nT] if t is not None else np.zeros(nT)
    ax.plot(win, cnt(elec_t, slice(None)), "k-", lw=5, alpha=0.35, label="electrical")
    if mech:
        ax.plot(win, cnt(mech_t, mech_t["paired"]), "r-", lw=1.4, label="mechanical, paired")
        ax.plot(win, cnt(mech_t, ~mech_t["paired"]), "r--", lw=1.4, label="mechanical, unpaired")
    ax.axvline(win[k], color="0.6", lw=0.8)
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("filaments per frame")
    ax.set_title(f"filaments (paired: within {p.pairing_distance * mm:g} mm)")
    # below the axes: inside, the counts fill the panel and a legend sits on them
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)

    # the seed's "elimination": every top-surface singularity of the window in one plane
    if mech:
        ax = fig.add_subplot(gs[1, 4:6])
        if "analysis/mech/surface_top/track_of" in f:   # records of earlier versions have no tracks
            from emtaichi.analysis.tracks import track_paths

            label = "mechanical, tracks"
            for _, rows in track_paths(ms, f["analysis/mech/surface_top/track_of"][()]):
                ax.plot(ms["x"][rows] * mm, ms["y"][rows] * mm, "-", color="0.55", lw=0.8, zorder=1,
                        label=label)
                label = None
        ax.plot(es["x"] * mm, es["y"] * mm, "o", mfc="none", mec="k", ms=7, mew=1.0, label="electrical")
        pr = ms["pred_seed"]
        ax.plot(ms["x"][pr] * mm, ms["y"][pr] * mm, "o", color="tab:blue", ms=4, alpha=0.8,
                label="mechanical, kept as paired")
        ax.plot(ms["x"][~pr] * mm, ms["y"][~pr] * mm, "x", color="tab:red", ms=5, mew=1.2, alpha=0.8,
                label="mechanical, eliminated as unpaired")
        top = summary.get("surface_top", {})
        cs, cr = top.get("classifier_seed", {}), top.get("classifier_r", {})
        def num(v):   # undefined (nothing predicted or nothing paired): NaN in the run, null in NAME.json
            return "n/a" if v is None or v != v else f"{v:.2f}"

        ax.text(1.03, 0.0, f"score > {cs.get('threshold', 0.15):g} (seed):\nprecision "
                f"{num(cs.get('precision'))}, recall {num(cs.get('recall'))}\n\n"
                f"circle score > {cr.get('threshold', 0.14):g}:\nprecision "
                f"{num(cr.get('precision'))}, recall {num(cr.get('recall'))}",
                transform=ax.transAxes, fontsize=9, va="bottom", ha="left").set_in_layout(False)   # in the
        # square plane's free room of its two-column slot: kept out of the layout, which would widen the slot
        ax.set_xlim(ext_m[0], ext_m[1])
        ax.set_ylim(ext_m[2], ext_m[3])
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"top-surface singularities, {win[0]:.2f} to {win[-1]:.2f} s (classified by the seed's score)",
                     pad=22)
        ax.legend(fontsize=8, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, borderaxespad=0.3,
                  frameon=False)
    nodes = " x ".join(str(len(x)) for x in xe)
    # a user's tissue and fibers by their files' names (not paths: the title is the figure's)
    fibers = f"fibers {p.fibers}" if not p.fiber_field else f"fibers {os.path.basename(p.fiber_field.split(':')[0])}"
    if p.mask:
        nodes += f" (tissue {os.path.basename(p.mask.split(':')[0])})"
    fig.suptitle(f"{name}: {nodes} nodes, a = {p.dx * mm:g} mm, {fibers}, Re = {p.Re:g}, "
                 f"{p.protocol}, {mode} mechanics at {p.mech_coarsen} a (top panels: circles electrical, "
                 f"blue dots mechanical paired, red crosses mechanical unpaired, by the seed's score)")
    return fig


def _activation_row(fig, gs, f, xe, mm):
    """The third row: on the top surface, the activation map of the last beat that reached most of the
    tissue (isochrones every 10 ms), its conduction velocity and its APD."""
    from emtaichi.analysis.activation import beat_shown

    g = f["analysis/activation"]
    t_act = g["t_act"]
    b = beat_shown(t_act)
    ext = [xe[0][0] * mm, xe[0][-1] * mm, xe[1][0] * mm, xe[1][-1] * mm]
    top = _surfaces(f, "analysis/tissue")["top"]
    ta = np.asarray(top(t_act[b]), dtype=np.float64) * 1e3
    sp = np.asarray(top(g["speed"][b]), dtype=np.float64) * 100
    apd = np.asarray(top(g["apd"][b]), dtype=np.float64) * 1e3
    ax = fig.add_subplot(gs[2, 0])
    maps = [ax]
    im = ax.imshow(ta.T, origin="lower", extent=ext, cmap="viridis")
    if np.isfinite(ta).sum() > 3 and np.nanmax(ta) > np.nanmin(ta):
        lv = np.arange(np.ceil(np.nanmin(ta) / 10) * 10, np.nanmax(ta), 10.0)
        if lv.size:
            ax.contour(xe[0] * mm, xe[1] * mm, ta.T, levels=lv, colors="w", linewidths=0.6)
    ax.set_title(f"activation, top, beat {b + 1} of {t_act.shape[0]}")
    level = float(t_act.attrs.get("level", 1.0))
    fig.colorbar(im, ax=ax, shrink=0.8, label=f"activation (ms), U up through {level:g}")
    for slot, img, cmap, title, label in ((gs[2, 1], sp, "plasma", "CV, top", "conduction velocity (cm/s)"),
                                          (gs[2, 2], apd, "cividis", "APD, top",
                                           "action potential duration (ms)")):
        ax = fig.add_subplot(slot)
        maps.append(ax)
        fin = np.isfinite(img)
        ax.set_title(f"{title}, beat {b + 1}")
        if fin.any():   # from 0 to the 98th percentile: a few fits at a collision do not set the range
            hi = float(np.percentile(img[fin], 98))
            im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, vmin=0.0, vmax=hi if hi > 0 else 1.0)
            fig.colorbar(im, ax=ax, shrink=0.8, label=label)
        else:
            ax.text(0.5, 0.5, "none in the record", transform=ax.transAxes, ha="center", va="center")
    for ax in maps:
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    # the speed's distribution over the whole volume, this beat
    ax = fig.add_subplot(gs[2, 3])
    allsp = np.asarray(g["speed"][b], dtype=np.float64) * 100
    allsp = allsp[np.isfinite(allsp)]
    if allsp.size:
        ax.hist(allsp, bins=40, range=(0.0, float(np.percentile(allsp, 99.5))), color="tab:purple")
        ax.axvline(float(np.median(allsp)), color="k", ls="--", lw=1, label=f"median {np.median(allsp):.1f} cm/s")
        ax.legend(fontsize=8)
    ax.set_xlabel("speed (cm/s)")
    ax.set_ylabel("nodes")
    ax.set_title(f"CV, whole volume, beat {b + 1}")


def plot_for(params_cls):
    """The ``plot`` of a scene of this family with parameter class ``params_cls`` (``emtaichi plot``
    redraws the figure from a finished record, as the run drew it)."""

    def plot(rec, summary):
        p = params_cls.from_overrides({k: v for k, v in rec.config.items() if k in params_cls.field_names()})
        if "analysis/time" not in rec:
            raise ValueError("the record has no analysis (the run did not finish its analysis window)")
        return _figure(rec.file, summary, p, rec.scene)

    return plot


def needs(p) -> Needs:
    """Memory: ~200 B per excitation node and ~400 B per mechanics node of Taichi state, the
    quasi-static solver's tangent (~3 kB per mechanics node), and the analysis window (signal, phase,
    amplitude of U and E_f in float32 plus complex work), or the activation maps if more (per node and
    beat, a beat at most every 60 ms: the crossings and 7 float64 maps, ~80 B); disk: U, Ta and E_f per
    frame, and the maps (7 float32 per node and beat)."""
    nodes = float(p.nx) * p.ny * p.nz
    mnodes = nodes / p.mech_coarsen ** 3
    frames = int((p.t_end - p.t_mech) / p.output_dt) + 2
    win = int((p.t_end - p.t_analysis) / p.output_dt) + 2
    beats = int((p.t_end - p.t_mech) / 0.06) + 1
    mem = (200 * nodes + 3400 * mnodes + max(win * (nodes + mnodes) * (3 * 4 + 16), 80.0 * beats * nodes)
           + 300e6)
    return Needs(memory=mem, disk=4.0 * frames * (2 * nodes + mnodes) + 28.0 * beats * nodes,
                 what=f"{p.nx} x {p.ny} x {p.nz} nodes, {frames} frames")


scene = Scene("scroll_cube", Params, run, needs=needs, plot=plot_for(Params),
              quick={"nx": 24, "ny": 24, "nz": 6, "dx": 0.5 * units.MM, "mech_coarsen": 2,
                     "t_mech": 0.5, "t_analysis": 0.52, "t_end": 0.6, "output_dt": 2.5 * units.MS},
              doc="the seed's 1.2 cm cube: one scroll wave, electrical and mechanical filaments, "
                  "paired and unpaired")

if __name__ == "__main__":
    scene.main()
