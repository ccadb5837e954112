"""pulse_1d: the seed's pulse figure: one action potential and its delayed active tension on a 1D cable.

Seed appendix "Reaction-Diffusion Model" (pulse figure: D = 1.1 cm^2/s, Re = 0.8, dx = 0.3 mm,
dt = 0.2 ms, forward Euler). The cable is stimulated at its left end; the figure shows U and v (left
axis) and Ta (right axis) against time at the probe node; NAME.json holds the conduction velocity, the
APD (time with U >= U_v), the delay from activation to the Ta peak and the Ta peak. Docs:
docs/excitation.md.
"""

import logging
from dataclasses import dataclass

import numpy as np

from emtaichi.core import units
from emtaichi.core.config import Config, param
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Params(Config):
    cells: int = param(200, "cable nodes", ge=10, le=10_000_000)
    dx: float = param(0.3 * units.MM, "lattice spacing", unit="m", gt=0.0)
    dt: float = param(0.2 * units.MS, "time step (checked against the stability bound)", unit="s",
                      gt=0.0)
    t_end: float = param(0.5, "simulated time", unit="s", gt=0.0, le=100.0)
    Re: float = param(0.8, "restitution parameter", unit="1", gt=0.0)
    D: float = param(1.1 * units.CM2_PER_S, "cable diffusivity (D_par, fibers along the cable)",
                     unit="m^2/s", gt=0.0)
    probe: float = param(0.5, "probe position as a fraction of the cable length", unit="1", ge=0.0,
                         le=1.0)
    output_dt: float = param(2.0 * units.MS, "record cadence", unit="s", gt=0.0)
    h_table: bool = param(True, "tabulated h(U) (false: exact exp)")
    precision: str = param("f32", "float precision", choices=("f32", "f64"))


def run(ctx):
    p = ctx.params
    ctx.init_taichi(p.precision)
    from emtaichi.experiments.cable import Cable
    from emtaichi.excitation.karma import KarmaParams, check_time_step
    from emtaichi.core.fibers import Fibers
    from emtaichi.core.watchdog import Watchdog

    kp = KarmaParams(Re=p.Re, D_par=p.D)
    check_time_step(p.dt, p.dx, 1, kp)          # refuse before the record is opened
    probe = min(p.cells - 1, int(round(p.probe * (p.cells - 1))))
    every = max(1, int(round(p.output_dt / p.dt)))
    x = np.arange(p.cells) * p.dx
    ctx.record.set_grid(x=x)
    for name, unit, desc in (("U", "1", "transmembrane voltage (Karma, dimensionless)"),
                             ("v", "1", "slow gate variable (Karma, dimensionless)"),
                             ("Ta", "1", "active tension Ta/E (strain units)")):
        ctx.record.add_field(name, (p.cells,), units=unit, description=desc)
    prog = ctx.progress(total=p.t_end, unit="s")

    # the time loop (a Driver): the cable's stimulus and probe, and this scene's frames and progress
    cable = Cable(p.cells, p.dx, p.dt, p.t_end, params=kp, fibers=Fibers.uniform(0.0),
                  precision=p.precision, probe=probe, h_table=p.h_table)
    drv = cable.driver
    # checks the frame's copies every 50 steps and at the end, before they are written: 0.4 % of
    # the step time (docs/hard_cases.md)
    watchdog = Watchdog({"U": None, "v": None, "Ta": None}, spacing=p.dx, every=50)

    def frame(t, step):
        st = cable.ex.state()
        U, v, Ta = st["U"], st["v"], st["Ta"]
        watchdog.check(t, step, force=step >= drv.n_steps, U=U, v=v, Ta=Ta)
        ctx.frame(t, U=U, v=v, Ta=Ta)

    drv.at(0.0, frame, name="frames_s")               # the initial state
    drv.every_steps(every, frame, name="frames_s")
    drv.every_steps(500, lambda t, step: prog.update(t), name="progress_s")
    res = cable.run(stop=ctx.raise_if_stopped)
    prog.update(p.t_end)
    ctx.result(**{   # NAME.json, and points under /results/ in the recording
        "conduction_velocity_m_per_s": res.cv,
        "apd_s": res.apd,
        "ta_peak": res.ta_peak,
        "ta_delay_s": res.ta_delay,
        "u_peak": res.u_peak,
        "v_peak": res.v_peak,
        "probe_x_m": float(x[probe]),
        "activation_time_at_probe_s": float(res.t_act[probe]),
    })
    log.info("pulse_1d: CV %.4f m/s, APD %.1f ms, Ta peak %.4f at %.1f ms after activation",
             res.cv, res.apd * 1e3, res.ta_peak, res.ta_delay * 1e3)

    ctx.save_figure(_figure(res.times, res.U, res.v, res.Ta, float(x[probe]), ctx.summary, kp.U_v, p))


def _figure(times, U, v, Ta, x_probe, summary, U_v, p):
    """U and v (left axis) and Ta (right axis) against time at the probe, with the measured figures."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    tm = np.asarray(times) * 1e3
    ax.plot(tm, U, label="U", color="tab:blue")
    ax.plot(tm, v, label="v", color="tab:green")
    ax.axhline(U_v, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("U, v (1)")
    ax2 = ax.twinx()
    ax2.plot(tm, Ta, label="Ta", color="tab:red")
    ax2.set_ylabel("Ta / E (1)", color="tab:red")
    lines = ax.get_lines()[:2] + ax2.get_lines()
    ax.legend(lines, [l.get_label() for l in lines], loc="upper right")
    cv, apd = summary["conduction_velocity_m_per_s"], summary["apd_s"]
    ax.set_title(f"pulse_1d: {p.cells} nodes, dx {p.dx * 1e3:g} mm, dt {p.dt * 1e3:g} ms, Re {p.Re:g}; at "
                 f"x = {x_probe * 100:.2f} cm: CV {cv * 100:.1f} cm/s, APD {apd * 1e3:.0f} ms, Ta peak "
                 f"{summary['ta_peak']:.3f} (+{summary['ta_delay_s'] * 1e3:.0f} ms)", fontsize=8)
    return fig


def plot(rec, summary):
    """The figure from a finished record: the probe's time series of U, v and Ta (``emtaichi plot``)."""
    from emtaichi.excitation.karma import KarmaParams

    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    x = np.asarray(rec.grid["x"])
    i = int(np.argmin(np.abs(x - summary["probe_x_m"])))
    f = rec.fields
    return _figure(rec.time, f["U"][:, i], f["v"][:, i], f["Ta"][:, i], float(x[i]), summary,
                   KarmaParams().U_v, p)


def needs(p) -> Needs:
    """Memory and disk before the run: ~160 B per node of Taichi state and scratch (f64 worst case), the
    three recorded fields per frame in float32, kept in memory by the cable runner and written to disk."""
    cadence = max(p.output_dt, p.dt)   # a frame every max(1, round(output_dt / dt)) steps
    frames = int(p.t_end / cadence) + 2
    recorded = 3 * 4.0 * p.cells * frames
    return Needs(memory=160.0 * p.cells + 2 * recorded + 100e6, disk=recorded,
                 what=f"cells={p.cells}, t_end={p.t_end:g} s, output_dt={p.output_dt:g} s")


scene = Scene("pulse_1d", Params, run, quick={"cells": 60, "t_end": 0.3}, needs=needs, plot=plot,
              doc="the seed's pulse figure: U, v and the delayed active tension Ta at a point of a 1D cable")

if __name__ == "__main__":
    scene.main()
