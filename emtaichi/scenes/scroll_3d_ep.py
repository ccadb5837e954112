"""scroll_3d_ep: the seed's 3D slab (150 x 150 x 40 nodes, a = 0.3 mm), excitation and tension only.

Seed sections "Three-dimensional lattice mass-spring model" (slab, S1-S2 protocol) and "Three-dimensional
Dynamics": one scroll wave at Re = 0.8, breakup at Re = 1.0 with rotating fibers. Fibers are uniform
(``x``) or rotating about z (``rotating``: x at the bottom, y at the top). The record holds U and Ta
(optionally v) on the output cadence from ``t_record``; NAME.json gives the rotation period on the top
surface and the number of phase singularities on the top and bottom surfaces over time (state-space
phase), one each for a single scroll. No mechanics here (that is the coupled scene). Docs:
docs/excitation.md.
"""

import logging
import os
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

_FIELDS = ("U", "v", "Ta")


def _check_fields(text):
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items or any(s not in _FIELDS for s in items):
        return f"choose from {', '.join(_FIELDS)}"
    return None


@dataclass(frozen=True)
class Params(Config, TissueFiles):
    preset: str = param("balanced", "numerical preset (docs/accuracy.md): fast (the seed's 0.2 ms), "
                        "balanced or seed (0.2 ms in f64); a --set of dt or precision overrides it",
                        choices=("fast", "balanced", "seed"))
    nx: int = param(150, "nodes along x", ge=10, le=2048)
    ny: int = param(150, "nodes along y", ge=10, le=2048)
    nz: int = param(40, "nodes through the thickness (z)", ge=3, le=1024)
    dx: float = param(0.3 * units.MM, "lattice spacing a", unit="m", gt=0.0)
    dt: float = param(0.1 * units.MS, "time step (checked against the stability bound)", unit="s",
                      gt=0.0)
    t_end: float = param(1.5, "simulated time", unit="s", gt=0.0, le=100.0)
    t_s2: float = param(0.35, "S2 time (x < L/2 depolarised)", unit="s", gt=0.0)
    Re: float = param(0.8, "restitution parameter (0.8 one scroll, 1.0 breakup)", unit="1", gt=0.0)
    fibers: str = param("x", "fiber direction; " + ROTATING_HELP,
                        check=Fibers.check_text, allowed="iso, x, y, degrees, rotating[:B:T]")
    output_dt: float = param(10.0 * units.MS, "record cadence", unit="s", gt=0.0)
    t_record: float = param(1.0, "first recorded time", unit="s", ge=0.0)
    record_fields: str = param("U,Ta", "fields to record (comma-separated from U, v, Ta)",
                               check=_check_fields, allowed="a comma-separated subset of U, v, Ta")
    precision: str = param("f32", "float precision", choices=("f32", "f64"))
    mask: str = param("", MASK_HELP)
    fiber_field: str = param("", FIBER_FIELD_HELP)

    def check(self):
        if self.t_s2 >= self.t_end:
            raise ConfigError(f"t_s2 must be < t_end = {self.t_end:g} s, got {self.t_s2:g}")
        self.check_tissue_files()   # read and checked here, before the run writes anything


@resumable
def run(ctx):
    p = ctx.params
    ctx.init_taichi(p.precision)
    from emtaichi.analysis.ep_measure import rotation_period, state_phase_tips
    from emtaichi.excitation.karma import Excitation, KarmaParams
    from emtaichi.excitation.stimulus import s1s2
    from emtaichi.core.watchdog import Watchdog
    from emtaichi.run.driver import Driver

    shape = (p.nx, p.ny, p.nz)
    dx, dt = p.dx, p.dt
    fib = Fibers.parse(p.fibers)
    tissue = p.tissue()
    angles = p.fiber_angles(tissue)
    ex = Excitation(shape, dx, params=KarmaParams(Re=p.Re), fibers=fib, precision=p.precision, mask=tissue,
                    fiber_angles=angles)
    # the file's name, not its path: the text goes into the figure's titles
    fibers_text = fib.describe() if angles is None else f"field {os.path.basename(p.fiber_field.split(':')[0])}"
    ex.check_dt(dt)
    sched = s1s2(shape, dx, t_s2=p.t_s2)
    rec_fields = [s.strip() for s in p.record_fields.split(",") if s.strip()]
    ctx.record.set_grid(x=np.arange(p.nx) * dx, y=np.arange(p.ny) * dx, z=np.arange(p.nz) * dx)
    if tissue is not None:
        ctx.record.write_dataset("analysis/tissue", tissue.astype(np.uint8), units="1", grid="grid",
                                 description="the tissue mask the run used (1: tissue), [x, y, z]")
    # a mask's "top surface" is the top of the tissue: its highest layer in each column (a wedge's slope)
    top_t = None if tissue is None else tissue.any(axis=2)
    bot_t = None if tissue is None else tissue[:, :, 0]
    k_top = None if tissue is None else (p.nz - 1 - np.argmax(tissue[:, :, ::-1], axis=2))[:, :, None]

    def top_of(a):
        return a[:, :, -1] if k_top is None else np.take_along_axis(a, k_top, axis=2)[:, :, 0]
    desc = {"U": "transmembrane voltage (Karma, dimensionless)",
            "v": "slow gate variable (Karma, dimensionless)", "Ta": "active tension Ta/E (strain units)"}
    for name in rec_fields:
        ctx.record.add_field(name, shape, units="1", description=desc[name])
    every = max(1, int(round(p.output_dt / dt)))
    probes = [(p.nx // 4, p.ny // 4), (3 * p.nx // 4, p.ny // 4), (p.nx // 4, 3 * p.ny // 4),
              (3 * p.nx // 4, 3 * p.ny // 4)]
    if top_t is not None:   # each probe at the nearest node of the top surface's tissue
        cand = np.argwhere(top_t)
        probes = [tuple(int(v) for v in cand[np.argmin(np.hypot(*(cand - np.array(q)).T))]) for q in probes] \
            if cand.size else probes
    times, probe_U, tips_top, tips_bottom = [], [], [], []
    prog = ctx.progress(total=p.t_end, unit="s")
    t_stim_end = sched.t_end + dt

    def sample(t, step):
        """A sample: the top surface's probes and both surfaces' tips; from t_record a frame too."""
        st = ex.state()
        top_U, top_v = top_of(st["U"]), top_of(st["v"])
        times.append(t)
        probe_U.append([top_U[i, j] for i, j in probes])
        tips_top.append(len(state_phase_tips(top_U, top_v, dx, top_t)[1]))
        tips_bottom.append(len(state_phase_tips(st["U"][:, :, 0], st["v"][:, :, 0], dx, bot_t)[1]))
        if t >= p.t_record - 1e-12:
            ctx.frame(t, **{k: st[k] for k in rec_fields})

    # every 100 steps and before every frame: under 1 % of the step time (docs/hard_cases.md)
    watchdog = Watchdog({"U": lambda: ex.U, "v": ex.v, "Ta": lambda: ex.Ta}, spacing=dx, every=100)

    # -- time loop: the excitation keeps its own time (ex.t += dt), which the samples record ----------
    drv = Driver(lambda: ex.step(dt), dt, p.t_end, clock=lambda: ex.t)
    nsteps = drv.n_steps
    drv.before_step(lambda t, step: sched.apply(ex, t, dt) if t <= t_stim_end else None)
    # the watchdog asked after every step: it checks 100 steps after its last check, and before every
    # sample and at the end (forced); otherwise the call is free
    drv.every_steps(1, lambda t, step: watchdog.check(t, step, force=step % every == 0 or step == nsteps),
                    name="watchdog_s")
    drv.every_steps(every, sample, name="samples_s")
    drv.every_steps(every, lambda t, step: prog.update(t), name="progress_s")
    # the driver's position is saved with the state; the checkpointer polls after every step
    ck = ctx.checkpoints(drv, parts={"ex": ex},
                         buffers={"times": times, "probe_U": probe_U, "tips_top": tips_top,
                                  "tips_bottom": tips_bottom})
    with ck:   # resuming: the stopped run's state first; a checkpoint on a wall-clock cadence and at a stop
        timings = drv.run(stop=ctx.raise_if_stopped)
    step_wall = timings["step_s"]
    import taichi as ti

    ti.sync()
    times = np.array(times)
    tips_top, tips_bottom = np.array(tips_top), np.array(tips_bottom)
    t_settle = min(p.t_s2 + 0.4, 0.5 * (p.t_s2 + p.t_end))
    late = times >= t_settle
    period = rotation_period(times, np.array(probe_U), level=ex.p.U_v, t_min=t_settle)
    ctx.record.write_dataset("analysis/elec/tips_top", tips_top, units="1",
                             description="state-space phase singularities on the top surface per sample")
    ctx.record.write_dataset("analysis/elec/tips_bottom", tips_bottom, units="1",
                             description="state-space phase singularities on the bottom surface")
    ctx.record.write_dataset("analysis/elec/tips_time", times, units="s",
                             description="sample times of tips_top / tips_bottom")
    ncell = float(np.prod(shape))
    ctx.summary.update({
        "rotation_period_top_s": period,
        "tips_top_min": int(tips_top[late].min()) if late.any() else None,
        "tips_top_max": int(tips_top[late].max()) if late.any() else None,
        "tips_bottom_min": int(tips_bottom[late].min()) if late.any() else None,
        "tips_bottom_max": int(tips_bottom[late].max()) if late.any() else None,
        "tips_counted_from_s": t_settle,
        "fibers": fibers_text,
        "dt_max_s": ex.dt_max,
        "step_wall_s": step_wall / max(nsteps, 1),
        "cell_updates_per_s": ncell * nsteps / step_wall if step_wall > 0 else None,
    })
    log.info("scroll_3d_ep: period %.1f ms; tips top %s-%s, bottom %s-%s; %.2f ms per step",
             period * 1e3, ctx.summary["tips_top_min"], ctx.summary["tips_top_max"],
             ctx.summary["tips_bottom_min"], ctx.summary["tips_bottom_max"], step_wall / nsteps * 1e3)

    if tissue is not None:
        ctx.summary["tissue_nodes"] = int(tissue.sum())
        ctx.summary["tissue_fraction"] = float(tissue.mean())
    st = ex.state()
    fig = _figure(p, st["U"], st["Ta"], ex.t, times, tips_top, tips_bottom, fibers_text, period, tissue)
    ctx.save_figure(fig)


def _figure(p, U, Ta, t, times, tips_top, tips_bottom, fibers_text, period, tissue=None):
    """U on the top and bottom surfaces and Ta on the top at time ``t`` (off the tissue: blank); tip
    counts against time."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    top_label = f"U top surface (z = {(p.nz - 1) * p.dx * 1e3:g} mm), t = {t:.2f} s"
    if tissue is not None:   # the top of the tissue: its highest layer in each column (a wedge's slope)
        k_top = (tissue.shape[2] - 1 - np.argmax(tissue[:, :, ::-1], axis=2))[:, :, None]
        has = tissue.any(axis=2)
        U = np.where(tissue, U, np.nan)
        Ta = np.where(tissue, Ta, np.nan)
        U_top = np.where(has, np.take_along_axis(U, k_top, axis=2)[:, :, 0], np.nan)
        Ta_top = np.where(has, np.take_along_axis(Ta, k_top, axis=2)[:, :, 0], np.nan)
        U = np.concatenate([U[:, :, :1], U_top[:, :, None]], axis=2)   # [bottom, top of the tissue]
        Ta = np.concatenate([Ta[:, :, :1], Ta_top[:, :, None]], axis=2)
        top_label = f"U on the tissue's top, t = {t:.2f} s"

    dx = p.dx
    fig, axs = plt.subplots(1, 4, figsize=(17, 4.3), layout="constrained")
    ext = [-dx / 2 * 100, (p.nx - 0.5) * dx * 100, -dx / 2 * 100, (p.ny - 0.5) * dx * 100]
    # every panel shows one time: each title says it
    panels = [(U[:, :, -1], 4.0, top_label, "U (1)"),
              (U[:, :, 0], 4.0, f"U bottom surface (z = 0), t = {t:.2f} s", "U (1)"),
              (Ta[:, :, -1], 0.1, ("Ta top surface" if tissue is None else "Ta on the tissue's top")
               + f", t = {t:.2f} s", "Ta / E (1)")]
    for ax, (img, vmax, title, lab) in zip(axs[:3], panels):
        im = ax.imshow(np.asarray(img).T, origin="lower", extent=ext, vmin=0, vmax=vmax)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (cm)")
        ax.set_ylabel("y (cm)")
        fig.colorbar(im, ax=ax, shrink=0.8, label=lab)
    axs[3].plot(times, tips_top, label="top")
    axs[3].plot(times, tips_bottom, label="bottom", ls="--")
    axs[3].set_xlabel("t (s)")
    axs[3].set_ylabel("phase singularities on the surface")
    axs[3].yaxis.set_major_locator(MaxNLocator(integer=True))   # counts: whole numbers
    axs[3].legend()
    axs[3].set_title(f"{fibers_text}, Re = {p.Re:g}")
    fig.suptitle(f"scroll_3d_ep: {p.nx} x {p.ny} x {p.nz} nodes at {dx * 1e3:g} mm, dt {p.dt * 1e3:g} ms, "
                 f"fibers {fibers_text}, Re {p.Re:g}; rotation period on top {period * 1e3:.0f} ms")
    return fig


def plot(rec, summary):
    """The figure from a finished record (``emtaichi plot``): needs U and Ta among ``record_fields``."""
    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    missing = [k for k in ("U", "Ta") if k not in rec.fields]
    if missing:
        raise ValueError(f"the record has no {', '.join(missing)} (record_fields={p.record_fields}); the "
                         "figure needs U and Ta")
    a = rec["analysis/elec"]
    tissue = rec["analysis/tissue"][()].astype(bool) if "analysis/tissue" in rec else None
    return _figure(p, rec.fields["U"][-1], rec.fields["Ta"][-1], float(rec.time[-1]), a["tips_time"][()],
                   a["tips_top"][()], a["tips_bottom"][()], summary.get("fibers", p.fibers),
                   summary.get("rotation_period_top_s") or float("nan"), tissue)


def needs(p) -> Needs:
    """Memory and disk before the run: ~160 B per node of Taichi state, scratch and the fiber
    diffusion tensor (f64 worst case) plus the state copies of one frame; on disk the recorded fields
    of every frame after t_record, float32, uncompressed."""
    nodes = float(p.nx) * p.ny * p.nz
    nrec = len([s for s in p.record_fields.split(",") if s.strip()])
    frames = int(max(0.0, p.t_end - p.t_record) / max(p.output_dt, p.dt)) + 2
    return Needs(memory=160.0 * nodes + 3 * 8.0 * nodes + 200e6, disk=nrec * 4.0 * nodes * frames,
                 what=f"{p.nx} x {p.ny} x {p.nz} nodes, {frames} frames")


Params.PRESETS = presets.EXCITATION

scene = Scene("scroll_3d_ep", Params, run, needs=needs, plot=plot,
              quick={"nx": 50, "ny": 50, "nz": 6, "t_end": 0.8, "t_s2": 0.28, "t_record": 0.6,
                     "output_dt": 0.02},
              doc="the seed's 3D slab, excitation and tension only: one scroll (Re 0.8) or breakup (Re 1.0)")

if __name__ == "__main__":
    scene.main()
