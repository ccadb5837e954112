"""spiral_2d: an S1-S2 spiral of the Karma model in the seed's 4.5 cm square with fibers along x.

Seed section "Reaction diffusion model for cardiac excitation" and the S1-S2 protocol of section
"Three-dimensional lattice mass-spring model" (a plane wave from y = 0, then x < L/2 depolarised at
t = 0.35 s), here in 2D. The record holds U, v and Ta on the output cadence and the electrical phase
(Hilbert transform of U over the analysis window) with its singularities; NAME.json gives the rotation
period, the wavelength along and across the fibers and the singularity statistics. Docs:
docs/excitation.md.
"""

import logging
import math
from dataclasses import dataclass

import numpy as np

from emtaichi.core import units
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.fibers import Fibers
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Params(Config):
    cells: int = param(150, "nodes per side", ge=20, le=8192)
    dx: float = param(0.3 * units.MM, "lattice spacing", unit="m", gt=0.0)
    dt: float = param(0.2 * units.MS, "time step (checked against the stability bound)", unit="s",
                      gt=0.0)
    t_end: float = param(2.0, "simulated time", unit="s", gt=0.0, le=100.0)
    t_s2: float = param(0.35, "S2 time (x < L/2 depolarised)", unit="s", gt=0.0)
    Re: float = param(0.8, "restitution parameter (0.8 stable, 1.0 breakup)", unit="1", gt=0.0)
    fibers: str = param("x", "fiber direction: iso, x, y or degrees", check=Fibers.check_text,
                        allowed="iso, x, y or an angle in degrees")
    output_dt: float = param(5.0 * units.MS, "record cadence", unit="s", gt=0.0)
    t_analysis: float = param(1.0, "start of the analysis window (Hilbert phase, period)", unit="s",
                              ge=0.0)
    precision: str = param("f32", "float precision", choices=("f32", "f64"))

    def check(self):
        if Fibers.parse(self.fibers).kind == "rotating":
            raise ConfigError(f"fibers must be iso, x, y or an angle in 2D, got {self.fibers!r}")
        if self.t_analysis >= self.t_end:
            raise ConfigError(f"t_analysis must be < t_end = {self.t_end:g} s, got {self.t_analysis:g}")


def run(ctx):
    p = ctx.params
    ctx.init_taichi(p.precision)
    from emtaichi.analysis.ep_measure import rotation_period, state_phase_tips, wavelength_along
    from emtaichi.excitation.karma import Excitation, KarmaParams
    from emtaichi.excitation.stimulus import s1s2
    from emtaichi.core.watchdog import Watchdog
    from emtaichi.run.driver import Driver

    n, dx, dt = p.cells, p.dx, p.dt
    fib = Fibers.parse(p.fibers)
    ex = Excitation((n, n), dx, params=KarmaParams(Re=p.Re), fibers=fib, precision=p.precision,
                    track_activation=True)
    ex.check_dt(dt)
    sched = s1s2((n, n), dx, t_s2=p.t_s2)
    xs = np.arange(n) * dx
    ctx.record.set_grid(x=xs, y=xs)
    for name, desc in (("U", "transmembrane voltage (Karma, dimensionless)"),
                       ("v", "slow gate variable (Karma, dimensionless)"),
                       ("Ta", "active tension Ta/E (strain units)")):
        ctx.record.add_field(name, (n, n), units="1", description=desc)
    every = max(1, int(round(p.output_dt / dt)))
    probes = [(n // 4, n // 4), (3 * n // 4, n // 4), (n // 4, 3 * n // 4), (3 * n // 4, 3 * n // 4)]
    times, U_frames, probe_U, tips_online = [], [], [], []
    prog = ctx.progress(total=p.t_end, unit="s")
    t_stim_end = sched.t_end + dt
    # Review while it runs: the recording shows the phase of U of each 0.32 s window as it completes.
    live_window = max(8, int(round(0.32 / (every * dt))))
    ctx.stream_analysis("elec_live", "U", window=live_window, hop=live_window // 2)

    def frame(t, step):
        """A frame: the record, the probes, the analysis window's U and the state-space tips."""
        st = ex.state()
        ctx.frame(t, **st)
        times.append(t)
        probe_U.append([st["U"][i, j] for i, j in probes])
        if t >= p.t_analysis - 1e-12:
            U_frames.append(st["U"].astype(np.float32))
        pos, q = state_phase_tips(st["U"], st["v"], dx)
        tips_online.append(len(q))

    # every 100 steps and before every frame: under 1 % of the step time (docs/hard_cases.md)
    watchdog = Watchdog({"U": lambda: ex.U, "v": ex.v, "Ta": lambda: ex.Ta}, spacing=dx, every=100)

    # -- time loop: the excitation keeps its own time (ex.t += dt), which the frames record ----------
    drv = Driver(lambda: ex.step(dt), dt, p.t_end, clock=lambda: ex.t)
    nsteps = drv.n_steps
    drv.before_step(lambda t, step: sched.apply(ex, t, dt) if t <= t_stim_end else None)
    # the watchdog asked after every step: it checks 100 steps after its last check, and before every
    # frame and at the end (forced); otherwise the call is free
    drv.every_steps(1, lambda t, step: watchdog.check(t, step, force=step % every == 0 or step == nsteps),
                    name="watchdog_s")
    drv.at(0.0, frame, name="frames_s")                 # the initial state
    drv.every_steps(every, frame, name="frames_s")
    drv.every_steps(every, lambda t, step: prog.update(t), name="progress_s")
    drv.run(stop=ctx.raise_if_stopped)
    times = np.array(times)
    probe_U = np.array(probe_U)
    period = rotation_period(times, probe_U, level=ex.p.U_v, t_min=p.t_analysis)

    # electrical phase singularities over the analysis window (analysis package)
    from emtaichi.analysis.phase import hilbert_phase
    from emtaichi.analysis.singularities import find_singularities

    sig = np.stack(U_frames)
    phase, amp = hilbert_phase(sig)
    sing = find_singularities(phase, amp, coords=(xs, xs))
    t_win = times[times >= p.t_analysis - 1e-12]
    ctx.record.write_dataset("analysis/elec/phase", phase.astype(np.float32), units="rad",
                             description="Hilbert phase of U over the analysis window",
                             t_start=float(t_win[0]))
    ctx.record.write_dataset("analysis/elec/amplitude", amp.astype(np.float32), units="1",
                             description="Hilbert amplitude of U over the analysis window")
    ctx.record.write_dataset("analysis/elec/time", t_win, units="s",
                             description="times of the analysis frames")
    ctx.record.write_table("analysis/elec/singularities", sing,
                           description="phase singularities of U (frame indexes analysis/elec/time)")
    ctx.analysis("elec", t_win, phase=phase, amplitude=amp, singularities=sing)
    nf = len(t_win)
    # the Hilbert phase is unreliable in the first and last ~period of the window (edge effects)
    edge = int(math.ceil(period / (times[1] - times[0]))) if np.isfinite(period) else 0
    inner = (sing["frame"] >= edge) & (sing["frame"] < nf - edge)
    counts = np.bincount(sing["frame"][inner], minlength=nf)[edge:nf - edge] if nf > 2 * edge else \
        np.zeros(0, int)
    tip = (np.array([np.mean(sing["x"][inner]), np.mean(sing["y"][inner])]) if inner.any()
           else np.array([0.5 * (n - 1) * dx] * 2))

    # wavelength along and across the fibers from the activation map, rays from the mean tip
    fa = fib.angle_at(0.0) if fib.kind != "iso" else 0.0
    t_act = ex.t_act.to_numpy().astype(np.float64)
    along = (math.cos(fa), math.sin(fa))
    across = (-math.sin(fa), math.cos(fa))
    lam = {}
    for key, d in (("along", along), ("across", across)):
        vals = [wavelength_along(t_act, dx, tip, sgn * np.array(d), period, 0.2 * units.CM,
                                 2.0 * units.CM) for sgn in (1, -1)]
        vals = [v for v in vals if np.isfinite(v)]
        lam[key] = float(np.median(vals)) if vals else float("nan")

    ctx.summary.update({
        "rotation_period_s": period,
        "wavelength_along_fibers_m": lam["along"],
        "wavelength_across_fibers_m": lam["across"],
        "wavelength_ratio": lam["along"] / lam["across"] if lam["across"] else float("nan"),
        "singularities_per_frame_min": int(counts.min()) if counts.size else None,
        "singularities_per_frame_max": int(counts.max()) if counts.size else None,
        "singularities_per_frame_mean": float(counts.mean()) if counts.size else None,
        "singularity_charges": sorted(set(int(c) for c in sing["charge"][inner])),
        "tip_mean_xy_m": tip.tolist(),
        "state_phase_tips_last_frame": int(tips_online[-1]),
        "dt_max_s": ex.dt_max,
    })
    log.info("spiral_2d: period %.1f ms, wavelength along %.2f cm, across %.2f cm, singularities "
             "per frame %s", period * 1e3, lam["along"] * 100, lam["across"] * 100,
             ctx.summary["singularities_per_frame_mean"])

    # activation, APD and conduction velocity, beat by beat, from the recorded frames
    # (a beat-by-beat map of a rotating wave has a seam where beats meet: no velocity across it)
    maps = ctx.activation_maps("U", level=ex.p.U_v, max_jump="auto")
    from emtaichi.analysis.activation import beat_shown

    b = beat_shown(maps.t_act)
    if b is not None:
        beat = ctx.summary["activation"]["beats"][b]
        log.info("spiral_2d: %d beats; beat %d: median CV %.3g m/s, median APD %.3g s", maps.n_beats, b + 1,
                 beat["cv_median"] or float("nan"), beat["apd_median"] or float("nan"))

    st = ex.state()
    k_last = max(nf - 1 - edge, 0)
    g = ctx.record.file["analysis/activation"]   # as recorded (float32), as emtaichi plot draws them
    fig = _figure(p, st["U"], st["v"], st["Ta"], ex.t, phase[k_last], sing[sing["frame"] == k_last],
                  float(t_win[k_last]), period, lam, _activation_of(g["t_act"][()], g["speed"][()], g["apd"][()]))
    ctx.save_figure(fig)


def _activation_of(t_act, speed, apd):
    from emtaichi.analysis.activation import beat_shown

    b = beat_shown(t_act)
    if b is None:
        return None
    return {"beat": b, "beats": int(t_act.shape[0]), "t_act": np.asarray(t_act[b], dtype=np.float64),
            "speed": np.asarray(speed[b], dtype=np.float64), "apd": np.asarray(apd[b], dtype=np.float64)}


def _figure(p, U, v, Ta, t, phase, last, t_phase, period, lam, act=None):
    """U, v, Ta at time ``t`` and the Hilbert phase of U at ``t_phase`` with its singularities; below,
    with ``act``, one beat's activation map, conduction velocity and APD."""
    import matplotlib.pyplot as plt

    n, dx = p.cells, p.dx
    rows = 2 if act is not None else 1
    fig, grid = plt.subplots(rows, 4, figsize=(17, 4.4 * rows), constrained_layout=True, squeeze=False)
    axs = grid[0]
    ext = [-dx / 2 * 100, (n - 0.5) * dx * 100] * 2
    if act is not None:
        _activation_row(fig, grid[1], act, ext, n, dx)
    for ax, key, arr, vmax, lab in zip(axs[:3], ("U", "v", "Ta"), (U, v, Ta), (4.0, 1.1, 0.1),
                                       ("U (1)", "v (1)", "Ta / E (1)")):
        im = ax.imshow(np.asarray(arr).T, origin="lower", extent=ext, vmin=0, vmax=vmax, cmap="viridis")
        ax.set_title(f"{key} at t = {t:.2f} s")
        fig.colorbar(im, ax=ax, shrink=0.8, label=lab)
    im = axs[3].imshow(np.asarray(phase).T, origin="lower", extent=ext, cmap="twilight", vmin=-np.pi,
                       vmax=np.pi)
    fig.colorbar(im, ax=axs[3], shrink=0.8, label="phase (rad)")
    for q, col, lab in ((1, "white", "+1"), (-1, "black", "-1")):
        k = last["charge"] == q
        if k.any():
            axs[3].scatter(last["x"][k] * 100, last["y"][k] * 100, c=col, s=36, edgecolors="red",
                           label=f"singularity {lab}")
    if last.size:
        axs[3].legend(fontsize=7, loc="upper right")
    axs[3].set_title(f"Hilbert phase of U at t = {t_phase:.2f} s")
    for ax in list(grid[0]) + (list(grid[1][:3]) if act is not None else []):   # the maps
        ax.set_xlabel("x (cm)")
        ax.set_ylabel("y (cm)")
    fig.suptitle(f"spiral_2d: S1-S2 spiral, {n} x {n} nodes at {dx * 1e3:g} mm, Re {p.Re:g}, fibers "
                 f"{p.fibers}; period {period * 1e3:.0f} ms, wavelength along / across fibers "
                 f"{lam['along'] * 100:.2f} / {lam['across'] * 100:.2f} cm")
    return fig


def _activation_row(fig, axs, act, ext, n, dx):
    """Beat ``act["beat"]``'s activation times with isochrones every 10 ms, its conduction velocity
    (from 0) and its APD; the fourth slot holds the speed's distribution."""
    b = act["beat"]
    ta_ms = act["t_act"] * 1e3
    im = axs[0].imshow(ta_ms.T, origin="lower", extent=ext, cmap="viridis")
    ok = np.isfinite(ta_ms)
    if ok.sum() > 3 and np.nanmax(ta_ms) > np.nanmin(ta_ms):
        xs = np.arange(n) * dx * 100
        lv = np.arange(np.ceil(np.nanmin(ta_ms) / 10) * 10, np.nanmax(ta_ms), 10.0)
        if lv.size:
            axs[0].contour(xs, xs, ta_ms.T, levels=lv, colors="w", linewidths=0.6)
    axs[0].set_title(f"activation, beat {b + 1} of {act['beats']}")
    fig.colorbar(im, ax=axs[0], shrink=0.8, label="activation time (ms), isochrones 10 ms")
    for ax, img, cmap, title, label in ((axs[1], act["speed"] * 100, "plasma", "conduction velocity",
                                         "speed (cm/s)"),
                                        (axs[2], act["apd"] * 1e3, "cividis", "action potential duration",
                                         "APD (ms)")):
        fin = np.isfinite(img)
        ax.set_title(f"{title}, beat {b + 1}")
        if not fin.any():
            ax.text(0.5, 0.5, "none in the record", transform=ax.transAxes, ha="center", va="center")
            continue
        hi = float(np.percentile(img[fin], 98))   # a few fits across a wave's collision: not the range
        im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, vmin=0.0, vmax=hi if hi > 0 else 1.0)
        fig.colorbar(im, ax=ax, shrink=0.8, label=label)
    sp = act["speed"][np.isfinite(act["speed"])] * 100
    ax = axs[3]
    if sp.size:
        ax.hist(sp, bins=40, range=(0, float(np.percentile(sp, 99.5))), color="tab:purple")
        ax.axvline(float(np.median(sp)), color="k", ls="--", lw=1, label=f"median {np.median(sp):.1f} cm/s")
        ax.legend(fontsize=8)
    ax.set_title(f"conduction velocity, beat {b + 1}")
    ax.set_xlabel("speed (cm/s)")
    ax.set_ylabel("points")


def plot(rec, summary):
    """The figure from a finished record (``emtaichi plot``): the last frame, and the phase of the last
    frame of the analysis window clear of its edge (one period), as the run draws it."""
    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    f, a = rec.fields, rec["analysis/elec"]
    t_win = a["time"][()]
    period = summary.get("rotation_period_s") or float("nan")
    dt_frame = float(t_win[1] - t_win[0]) if t_win.size > 1 else float("nan")
    edge = int(math.ceil(period / dt_frame)) if np.isfinite(period) and np.isfinite(dt_frame) else 0
    k_last = max(t_win.size - 1 - edge, 0)
    sing = a["singularities"][()]
    lam = {"along": summary.get("wavelength_along_fibers_m") or float("nan"),
           "across": summary.get("wavelength_across_fibers_m") or float("nan")}
    act = None
    if "analysis/activation/t_act" in rec:   # records of earlier versions have none
        g = rec["analysis/activation"]
        act = _activation_of(g["t_act"][()], g["speed"][()], g["apd"][()])
    return _figure(p, f["U"][-1], f["v"][-1], f["Ta"][-1], float(rec.time[-1]), a["phase"][k_last],
                   sing[sing["frame"] == k_last], float(t_win[k_last]), period, lam, act)


def needs(p) -> Needs:
    """Memory and disk before the run: ~160 B per node of Taichi state and scratch (f64 worst case);
    U of every frame of the analysis window (float32) and its Hilbert analysis (48 B per sample); on
    disk U, v, Ta per frame, the analysis window's phase and amplitude and the streamed ones."""
    n2 = float(p.cells) ** 2
    cadence = max(p.output_dt, p.dt)   # a frame every max(1, round(output_dt / dt)) steps
    frames = int(p.t_end / cadence) + 2
    window = int((p.t_end - p.t_analysis) / cadence) + 2
    memory = 160.0 * n2 + 52.0 * window * n2 + 200e6
    disk = 4.0 * n2 * (3 * frames + 2 * window + 2 * frames)
    return Needs(memory=memory, disk=disk, what=f"cells={p.cells}, t_end={p.t_end:g} s, "
                 f"output_dt={p.output_dt:g} s")


scene = Scene("spiral_2d", Params, run, needs=needs, plot=plot, quick={"cells": 80, "t_end": 1.0, "t_analysis": 0.6},
              doc="S1-S2 Karma spiral in a 4.5 cm square, fibers along x: period, wavelengths, phase singularities")

if __name__ == "__main__":
    scene.main()
