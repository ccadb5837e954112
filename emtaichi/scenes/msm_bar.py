"""msm_bar: Young's modulus, Poisson's ratio and stress-strain curves of the mass-spring lattice.

Seed appendix "Mechanical Properties of the MSM" (its bar: 60 x 6 x 6 nodes, a = 1 cm, k = 5e5 N/m,
E = 125 MPa): equal and opposite displacements along x at the two end faces (rollers), quasi-static
state by dynamic relaxation (:func:`emtaichi.experiments.characterize.bar_tension`), ``E = sigma / eps`` from the
reaction force over the engineering cross-section ``5a x 5a`` and ``nu = -eps_yy / eps_xx`` at the
middle, at 0.1 % and 15 % strain against p/E from 0 to 3 beside the analytic E_v and nu_v; stress-strain
curves for several p/E by continuation in strain. Docs: docs/lattice.md.

NAME.json: ``runs`` (one entry per (p/E, strain): ``p_over_E``, ``strain``, ``youngs_modulus`` (Pa),
``poisson_ratio``, the analytic ``youngs_modulus_analytic`` (Pa) and ``poisson_ratio_analytic``, the
relaxation's ``steps`` and ``residual_rel``), ``curves`` (``p_over_E``, ``strain``, ``stress`` (Pa)),
and the relaxation's convergence figures.
"""

from dataclasses import dataclass
import logging
import re
import time

import numpy as np

from emtaichi.core.config import Config, ConfigError, param
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Params(Config):
    nx: int = param(60, "nodes along the bar (x)", ge=4, le=4096)
    ny: int = param(6, "nodes across (y)", ge=2, le=1024)
    nz: int = param(6, "nodes across (z)", ge=2, le=1024)
    E: float = param(125e6, "Young's modulus without penalty 5k/(2a) (seed bar table)", unit="Pa", gt=0)
    rho: float = param(1000.0, "density", unit="kg/m^3", gt=0)
    a: float = param(0.01, "lattice spacing", unit="m", gt=0)
    p_over_E: tuple[float, ...] = param((0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0),
                                        "penalty pressures p/E of the modulus runs", unit="1")
    strains: tuple[float, ...] = param((0.001, 0.15), "applied engineering strains of the modulus runs",
                                       unit="1")
    curve_p_over_E: tuple[float, ...] = param((0.0, 1.0, 3.0), "p/E of the stress-strain curves",
                                              unit="1")
    curve_max_strain: float = param(0.15, "stress-strain curves run from -this to +this", unit="1",
                                    gt=0, le=0.3)
    curve_points: int = param(15, "curve points per side (tension, compression)", ge=1, le=1000)
    tol_rel: float = param(1e-6, "relaxation stops when the largest free force < tol_rel E_v |eps| a^2",
                           unit="1", gt=0, lt=1)
    precision: str = param("f64", "float precision", choices=("f32", "f64"))

    def check(self):
        for q in self.p_over_E + self.curve_p_over_E:
            if not 0 <= q <= 10:
                raise ConfigError(f"p_over_E must be values in [0, 10], got {q}")
        for s in self.strains:
            if s == 0 or abs(s) > 0.3:
                raise ConfigError(f"strains must be nonzero values in [-0.3, 0.3], got {s}")
        if not self.p_over_E or not self.strains:
            raise ConfigError("p_over_E and strains must each list at least one value")


def run(ctx):
    p = ctx.params
    ctx.init_taichi(p.precision)
    from emtaichi.experiments.characterize import bar_lattice, bar_tension as _bar_tension
    from emtaichi.core.watchdog import Watchdog
    from emtaichi.mechanics.lattice import LatticeParams, poisson_ratio_v, youngs_modulus_v

    base = LatticeParams.from_moduli(p.E, 0.0, p.rho, p.a, p_over_E=0.0)
    shape = (p.nx, p.ny, p.nz)
    lat = bar_lattice(base, shape, precision=p.precision)
    watchdog = Watchdog({"u": lat.u, "v": lat.v, "acc": lat.acc}, spacing=p.a)

    def bar_tension(lat, s, **kw):
        """The relaxation, its fields checked at the end; a divergence is named by the watchdog."""
        try:
            r = _bar_tension(lat, s, **kw)
        except FloatingPointError as exc:  # relax saw a non-finite residual: name field and node
            m = re.search(r"after (\d+) steps", str(exc))
            watchdog.check_now(lat.t, int(m.group(1)) if m else None)
            raise
        watchdog.check_now(lat.t, r["steps"])
        return r

    runs = []
    t0 = time.perf_counter()
    total = len(p.p_over_E) * len(p.strains) + len(p.curve_p_over_E) * 2 * p.curve_points
    prog = ctx.progress(total=total, unit="runs")
    done = 0
    for q in p.p_over_E:
        P = base.replace(p=q * base.E)
        lat.set_params(P)
        for s in p.strains:
            r = bar_tension(lat, s, tol_rel=p.tol_rel)
            r.update(p_over_E=q, youngs_modulus_analytic=youngs_modulus_v(P.k, P.p, P.a),
                     poisson_ratio_analytic=poisson_ratio_v(P.k, P.p, P.a))
            runs.append(r)
            done += 1
            prog.update(done)
            ctx.result(step=done, youngs_modulus_over_analytic=r["youngs_modulus"] / r["youngs_modulus_analytic"],
                       poisson_ratio=r["poisson_ratio"], poisson_ratio_analytic=r["poisson_ratio_analytic"],
                       p_over_E=q, strain=s)
            log.info("p/E %.2f strain %.4g: E %.4g Pa (analytic %.4g), nu %.4f (analytic %.4f), "
                     "%d steps, residual %.1e", q, s, r["youngs_modulus"],
                     r["youngs_modulus_analytic"], r["poisson_ratio"], r["poisson_ratio_analytic"],
                     r["steps"], r["residual_rel"])
    curves = []
    for q in p.curve_p_over_E:
        P = base.replace(p=q * base.E)
        lat.set_params(P)
        pts = {0.0: 0.0}
        nu_pts = {}
        for sign in (1, -1):
            for i in range(1, p.curve_points + 1):
                s = sign * p.curve_max_strain * i / p.curve_points
                r = bar_tension(lat, s, tol_rel=p.tol_rel, warm=i > 1)
                pts[s] = r["stress"]
                nu_pts[s] = r["poisson_ratio"]
                done += 1
                prog.update(done)
        ss = sorted(pts)
        curves.append({"p_over_E": q, "strain": ss, "stress": [pts[s] for s in ss],
                       "poisson_ratio": [nu_pts.get(s) for s in ss]})
    wall = time.perf_counter() - t0

    steps = [r["steps"] for r in runs]
    ctx.summary["runs"] = [{k: r[k] for k in ("p_over_E", "strain", "youngs_modulus",
                                                "poisson_ratio", "youngs_modulus_analytic",
                                                "poisson_ratio_analytic", "poisson_ratio_z", "stress",
                                                "steps", "residual_rel", "converged")} for r in runs]
    ctx.summary["curves"] = curves
    ctx.summary["reference_E_Pa"] = base.E
    ctx.summary["relaxation"] = {
        "method": "velocity Verlet with mass-proportional drag gamma = 2 C_v / W, dt = 0.9 of the bound",
        "tol_rel": p.tol_rel, "all_converged": all(r["converged"] for r in runs),
        "max_residual_rel": max(r["residual_rel"] for r in runs),
        "steps_min": min(steps), "steps_max": max(steps), "wall_s": wall,
    }
    small = [r for r in runs if abs(r["strain"]) <= 0.01]
    if small:
        ctx.summary["small_strain_max_rel_error"] = {
            "youngs_modulus": max(abs(r["youngs_modulus"] / r["youngs_modulus_analytic"] - 1) for r in small),
            "poisson_ratio": max(abs(r["poisson_ratio"] / r["poisson_ratio_analytic"] - 1) for r in small),
        }
    # the record: one table of runs and the curves
    table = np.array([(r["p_over_E"], r["strain"], r["youngs_modulus"], r["poisson_ratio"],
                       r["youngs_modulus_analytic"], r["poisson_ratio_analytic"], r["residual_rel"])
                      for r in runs],
                     dtype=[("p_over_E", "f8"), ("strain", "f8"), ("youngs_modulus", "f8"),
                            ("poisson_ratio", "f8"), ("youngs_modulus_analytic", "f8"),
                            ("poisson_ratio_analytic", "f8"), ("residual_rel", "f8")])
    ctx.record.write_table("analysis/mech/bar_runs", table,
                           description="bar moduli per (p/E, strain); moduli in Pa",
                           units={"p_over_E": "1", "strain": "1", "youngs_modulus": "Pa",
                                  "poisson_ratio": "1", "youngs_modulus_analytic": "Pa",
                                  "poisson_ratio_analytic": "1", "residual_rel": "1"})
    for c in curves:
        ctx.record.write_dataset(f"analysis/mech/stress_strain/p_over_E_{c['p_over_E']:g}",
                                 np.array([c["strain"], c["stress"]]), units="1, Pa",
                                 description="row 0: engineering strain, row 1: stress (Pa)")
    ctx.save_figure(_figure(p, runs, curves, base))


def _figure(p, runs, curves, base):
    import matplotlib.pyplot as plt

    from emtaichi.mechanics.lattice import poisson_ratio_v, youngs_modulus_v

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    qq = np.linspace(0, max(max(p.p_over_E), 1e-9), 100)
    Ev = np.array([youngs_modulus_v(base.k, q * base.E, base.a) for q in qq]) / base.E
    nuv = np.array([poisson_ratio_v(base.k, q * base.E, base.a) for q in qq])
    ax[0].plot(qq, Ev, "k-", label=r"analytic $\bar E_v = k(3ap+5k)/(a(ap+2k))$")
    ax[1].plot(qq, nuv, "k-", label=r"analytic $\nu_v = (ap+k)/(2ap+4k)$")
    for s, mk in zip(sorted(set(r["strain"] for r in runs)), "osd^v<>"):
        sel = [r for r in runs if r["strain"] == s]
        ax[0].plot([r["p_over_E"] for r in sel], [r["youngs_modulus"] / base.E for r in sel], mk,
                   mfc="none", label=f"MSM, strain {100 * s:g} %")
        ax[1].plot([r["p_over_E"] for r in sel], [r["poisson_ratio"] for r in sel], mk, mfc="none",
                   label=f"MSM, strain {100 * s:g} %")
    ax[0].set(xlabel=r"$\bar p = p/E$", ylabel=r"$E_{MSM} / E$", title="Young's modulus")
    ax[1].set(xlabel=r"$\bar p = p/E$", ylabel=r"$\nu$", title="Poisson's ratio")
    for c in curves:
        ax[2].plot(c["strain"], np.array(c["stress"]) / base.E, ".-", label=rf"$\bar p$ = {c['p_over_E']:g}")
    ax[2].axhline(0, color="0.8", lw=0.5)
    ax[2].axvline(0, color="0.8", lw=0.5)
    ax[2].set(xlabel=r"engineering strain $u_x / L$", ylabel=r"$\sigma_{xx} / E$",
              title="stress-strain (hyperelastic)")
    for a_ in ax:
        a_.legend(fontsize=8)
        a_.grid(alpha=0.3)
    fig.suptitle(f"msm_bar: {p.nx} x {p.ny} x {p.nz} nodes, a = {p.a:g} m, E = {p.E:g} Pa, roller ends")
    fig.tight_layout()
    return fig


def plot(rec, summary):
    """The figure from a finished record (``emtaichi plot``): the moduli from ``/analysis/mech/bar_runs``,
    the curves from ``/analysis/mech/stress_strain``."""
    from emtaichi.mechanics.lattice import LatticeParams

    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    base = LatticeParams.from_moduli(p.E, 0.0, p.rho, p.a, p_over_E=0.0)
    table = rec["analysis/mech/bar_runs"][()]
    runs = [{name: float(row[name]) for name in table.dtype.names} for row in table]
    curves = []
    for name, ds in sorted(rec["analysis/mech/stress_strain"].items(),
                           key=lambda kv: float(kv[0].rsplit("_", 1)[1])):
        data = ds[()]
        curves.append({"p_over_E": float(name.rsplit("_", 1)[1]), "strain": data[0], "stress": data[1]})
    return _figure(p, runs, curves, base)


def needs(p) -> Needs:
    """Memory and disk before the run: the lattice's Taichi state (displacement, velocity, force, mass,
    per-cube data: about 400 B per node in f64) and a small record of tables."""
    nodes = float(p.nx) * p.ny * p.nz
    return Needs(memory=400.0 * nodes + 200e6, disk=1e6 + 100.0 * nodes,
                 what=f"{p.nx} x {p.ny} x {p.nz} nodes")


scene = Scene("msm_bar", Params, run, needs=needs, plot=plot,
              quick={"nx": 16, "ny": 4, "nz": 4, "p_over_E": "0,1,3", "curve_p_over_E": "0,3",
                     "curve_points": 3},
              doc="MSM bar: E and nu vs p/E at 0.1 % and 15 % strain beside the analytic E_v, nu_v; "
                  "stress-strain curves")

if __name__ == "__main__":
    scene.main()
