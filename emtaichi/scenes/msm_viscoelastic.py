"""msm_viscoelastic: storage and loss moduli of the Kelvin-Voigt mass-spring lattice at 1 Hz.

Seed appendix "Mechanical Properties of the MSM" (last paragraph, Fig. "MSMloss") and appendix "Analysis
of 1D cable": a bar fixed along x at ``x-`` and displaced ``A sin(omega t)`` along x at ``x+``
(rollers), strain amplitude 0.1 %; the complex modulus ``E* = sigma~ / eps~`` from the Fourier
coefficients at omega of the stress (reaction force at ``x+`` over the cross-section, elastic plus
damping forces) and of the strain, over whole periods after one period of transient
(:func:`emtaichi.experiments.characterize.bar_oscillation`). ``E_s = Re E*``, ``E_l = Im E*``; ``E_l / E_s`` against
the dimensionless damping ``delta = eta omega / E`` (= ``D_e omega / C^2``), beside the seed's
``delta`` (quasi-static 1D cable), the quasi-static lattice's complex Lame constants (penalty
included) and the 1D cable with inertia.

Mass scaling: the quasi-static response depends on ``delta`` only; inertia enters through
``Pi = omega L / C`` (the seed's bar: 0.0105, which at its stiffness needs ~1e8 explicit steps per
period). The density is chosen so that ``Pi`` is the parameter ``inertia`` (default 0.2, a 1.3 %
inertial correction, reported and compared with the exact 1D cable), keeping the seed's E, a and 1 Hz.
Docs: docs/lattice.md.
"""

from dataclasses import dataclass
import logging
import math
import time

import numpy as np

from emtaichi.core.config import Config, ConfigError, param
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Params(Config):
    nx: int = param(12, "nodes along the bar (x)", ge=3, le=4096)
    ny: int = param(6, "nodes across (y)", ge=2, le=1024)
    nz: int = param(6, "nodes across (z)", ge=2, le=1024)
    E: float = param(125e6, "Young's modulus without penalty 5k/(2a) (seed bar table)", unit="Pa", gt=0)
    a: float = param(0.01, "lattice spacing", unit="m", gt=0)
    frequency: float = param(1.0, "frequency of the applied displacement", unit="Hz", gt=0)
    strain: float = param(1e-3, "strain amplitude A / L", unit="1", gt=0, le=0.05)
    inertia: float = param(0.2, "omega L / C (sets the density by mass scaling)", unit="1", gt=0, le=1)
    deltas: tuple[float, ...] = param((0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5),
                                      "dimensionless damping eta omega / E of the runs", unit="1")
    p_over_E: tuple[float, ...] = param((0.0, 3.0), "penalty pressures p/E", unit="1")
    samples: int = param(128, "stress samples per period", ge=16, le=100000)
    precision: str = param("f64", "float precision", choices=("f32", "f64"))

    def check(self):
        if not self.deltas or any(not 0 <= d <= 2 for d in self.deltas):
            raise ConfigError(f"deltas must be values in [0, 2], got {self.deltas}")
        if not self.p_over_E or any(not 0 <= q <= 10 for q in self.p_over_E):
            raise ConfigError(f"p_over_E must be values in [0, 10], got {self.p_over_E}")


def run(ctx):
    p = ctx.params
    ctx.init_taichi(p.precision)
    from emtaichi.experiments.characterize import bar_lattice, bar_oscillation, cable_modulus, complex_modulus
    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.core.watchdog import Watchdog

    shape = (p.nx, p.ny, p.nz)
    L = (p.nx - 1) * p.a
    omega = 2 * math.pi * p.frequency
    rho = p.E * p.inertia ** 2 / (omega * L) ** 2
    C = math.sqrt(p.E / rho)
    lat = None
    runs = []
    prog = ctx.progress(total=len(p.deltas) * len(p.p_over_E), unit="runs")
    t0 = time.perf_counter()
    for q in p.p_over_E:
        for d in p.deltas:
            eta = d * p.E / omega
            P = LatticeParams.from_moduli(p.E, eta, rho, p.a, p_over_E=q)
            if lat is None:
                lat = bar_lattice(P, shape, damping=True, drag=False, precision=p.precision)
            else:
                lat.set_params(P)
            r = bar_oscillation(lat, p.strain, omega, periods=1, skip=1, samples=p.samples)
            # one check per run (a run is seconds): no non-finite modulus reaches the record
            Watchdog({"u": lat.u, "v": lat.v}, spacing=p.a).check_now(lat.t, r["steps"])
            Eq = complex_modulus(P, omega)
            Ec = cable_modulus(P, omega, L)
            runs.append({
                "p_over_E": q, "delta": d, "D_e_over_CL": P.D_e / (C * L), "D_e_over_Ca": P.D_e / (C * p.a),
                "E_storage": r["E_storage"], "E_loss": r["E_loss"], "loss_ratio": r["loss_ratio"],
                "loss_ratio_seed": d, "loss_ratio_lattice_quasistatic": Eq.imag / Eq.real,
                "loss_ratio_cable_inertia": Ec.imag / Ec.real,
                "E_storage_lattice_quasistatic": Eq.real, "E_storage_cable_inertia": Ec.real,
                "steps": r["steps"], "dt_s": r["dt"],
            })
            prog.update(len(runs))
            ctx.result(step=len(runs), loss_ratio=r["loss_ratio"], loss_ratio_seed=d,
                       loss_ratio_cable_inertia=Ec.imag / Ec.real, p_over_E=q, delta=d)
            log.info("p/E %g delta %.3f: E_l/E_s %.5f (seed delta %.5f, lattice %.5f, cable+inertia "
                     "%.5f), %d steps", q, d, r["loss_ratio"], d, Eq.imag / Eq.real,
                     Ec.imag / Ec.real, r["steps"])
    ctx.summary["runs"] = runs
    ctx.summary["omega_rad_per_s"] = omega
    ctx.summary["density_kg_per_m3"] = rho
    ctx.summary["wave_speed_m_per_s"] = C
    ctx.summary["inertia_omega_L_over_C"] = p.inertia
    ctx.summary["wall_s"] = time.perf_counter() - t0
    damped = [r for r in runs if r["delta"] > 0]
    if damped:
        ctx.summary["max_rel_dev_from_cable_inertia"] = max(
            abs(r["loss_ratio"] / r["loss_ratio_cable_inertia"] - 1) for r in damped)
        ctx.summary["max_rel_dev_from_seed_delta_p0"] = max(
            [abs(r["loss_ratio"] / r["delta"] - 1) for r in damped if r["p_over_E"] == 0] or [None])
    ctx.summary["undamped_loss_ratio_max_abs"] = max(
        [abs(r["loss_ratio"]) for r in runs if r["delta"] == 0] or [None])
    table = np.array([(r["p_over_E"], r["delta"], r["E_storage"], r["E_loss"], r["loss_ratio"],
                       r["loss_ratio_lattice_quasistatic"], r["loss_ratio_cable_inertia"]) for r in runs],
                     dtype=[("p_over_E", "f8"), ("delta", "f8"), ("E_storage", "f8"), ("E_loss", "f8"),
                            ("loss_ratio", "f8"), ("loss_ratio_lattice_quasistatic", "f8"),
                            ("loss_ratio_cable_inertia", "f8")])
    ctx.record.write_table("analysis/mech/viscoelastic", table,
                           description="complex modulus at omega per (p/E, delta); moduli in Pa",
                           units={"p_over_E": "1", "delta": "1", "E_storage": "Pa", "E_loss": "Pa",
                                  "loss_ratio": "1", "loss_ratio_lattice_quasistatic": "1",
                                  "loss_ratio_cable_inertia": "1"})
    ctx.save_figure(_figure(p, runs, omega))


def _figure(p, runs, omega):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 5.0))
    dmax = max(p.deltas) or 1.0
    dd = np.linspace(0, dmax, 50)
    ax[0].plot(dd, dd, "k-", lw=1, label=r"seed: $\delta = \eta\omega/E$ (quasi-static cable)")
    for q, mk in zip(p.p_over_E, "os^dv"):
        sel = [r for r in runs if r["p_over_E"] == q]
        ax[0].plot([r["delta"] for r in sel], [r["loss_ratio"] for r in sel], mk, mfc="none",
                   label=rf"MSM $\bar p$ = {q:g}")
        ax[0].plot([r["delta"] for r in sel], [r["loss_ratio_cable_inertia"] for r in sel], ":",
                   lw=1, label=rf"1D cable with inertia, lattice $E^*$, $\bar p$ = {q:g}")
        ax[1].plot([r["delta"] for r in sel],
                   [r["loss_ratio"] / r["delta"] if r["delta"] else np.nan for r in sel], mk + "-",
                   mfc="none", label=rf"MSM $\bar p$ = {q:g}")
        ax[1].plot([r["delta"] for r in sel],
                   [r["loss_ratio_lattice_quasistatic"] / r["delta"] if r["delta"] else np.nan
                    for r in sel], "--", lw=1, label=rf"quasi-static lattice $E^*$, $\bar p$ = {q:g}")
        ax[1].plot([r["delta"] for r in sel],
                   [r["loss_ratio_cable_inertia"] / r["delta"] if r["delta"] else np.nan
                    for r in sel], ":", lw=1.5, label=rf"1D cable with inertia, $\bar p$ = {q:g}")
    ax[0].set(xlabel=r"dimensionless damping $\delta = \eta\omega/E = D_e\omega/C^2$",
              ylabel=r"$E_l / E_s$", title=f"loss / storage at {p.frequency:g} Hz")
    ax[1].set(xlabel=r"$\delta$", ylabel=r"$(E_l/E_s) / \delta$", title="relative to the seed's delta")
    sec = ax[0].secondary_xaxis("top", functions=(lambda x: x / p.inertia, lambda y: y * p.inertia))
    sec.set_xlabel(r"$D_e / (C L)$")
    ax[0].grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].grid(alpha=0.3)
    # below the axes: inside, the ratios of the two p/E values fill the panel and a legend sits on them
    ax[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.suptitle(f"msm_viscoelastic: {p.nx} x {p.ny} x {p.nz} bar, strain {p.strain:g}, "
                 rf"$\omega L/C$ = {p.inertia:g}")
    fig.tight_layout()
    return fig


def plot(rec, summary):
    """The figure from a finished record (``emtaichi plot``): the runs of ``/analysis/mech/viscoelastic``."""
    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    table = rec["analysis/mech/viscoelastic"][()]
    runs = [{name: float(row[name]) for name in table.dtype.names} for row in table]
    return _figure(p, runs, 2 * math.pi * p.frequency)


def needs(p) -> Needs:
    """Memory and disk before the run: the lattice's Taichi state (displacement, velocity, force, mass,
    per-cube data: about 400 B per node in f64) and a small record of tables."""
    nodes = float(p.nx) * p.ny * p.nz
    return Needs(memory=400.0 * nodes + 200e6, disk=1e6 + 100.0 * nodes,
                 what=f"{p.nx} x {p.ny} x {p.nz} nodes")


scene = Scene("msm_viscoelastic", Params, run, needs=needs, plot=plot,
              quick={"nx": 8, "ny": 3, "nz": 3, "deltas": "0,0.1,0.3", "samples": 64},
              doc="MSM bar under 1 Hz sinusoidal strain: E_l/E_s vs dimensionless damping beside "
                  "delta = eta omega / E")

if __name__ == "__main__":
    scene.main()
