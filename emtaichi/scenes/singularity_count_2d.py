"""singularity_count_2d: number of mechanical phase singularities of an anisotropic spiral vs tissue size.

The seed's figure "number of mechanical phase singularities ... as a function of L / lambda_s": a
spiral (counter-clockwise with y up; docs/model.md, section 3) in tissue with fibers along x, free edges, for each tissue size
``L / lambda_s`` in ``Ls``; per size the distribution of the number of singularities per frame over one
period (circles whose darkness is the share of frames) and its mean (red squares).

Resolution: ``cells_per_lambda`` cells per lambda_s for every L (so L = 15 has 15x the cells per side of
L = 1 and every size resolves the arms equally: sigma_s = 0.15 lambda_s is ~5 cells at the default 32).
The default (32 cells per lambda_s, 32 frames; L = 15 is 480 cells, inside the 2D solver's sparse-LU
range) sweeps L = 1..15 in about 2.5 minutes on the shared 2-core machine (142 s measured); 26 cells per
lambda_s gives the same counts except one frame pair at L = 9 and 11. At L = 3 the counts equal those at
80 to 320 cells (docs/analysis.md).
``--quick``: L = 1, 2, 3 at 16 cells per lambda_s and 16 frames. ``--set workers=N`` computes the sizes in
N Dask worker processes (``emtaichi.apps.sweep.map_in_processes``, docs/sweep.md) while this run records them
in order: the record, summary and figure are the same bit for bit (tests/test_sweep.py); inside a sweep's
point (already a worker) the sizes run in the point's process.

Outputs: ``/analysis/L_over_lambda``, ``/analysis/mech/count_per_frame`` (``[n_L, frames]``),
``/analysis/elec/count_per_frame``, and per size ``/analysis/mech/L03/singularities`` (classified
table; ``L03`` is L = 3) and ``/analysis/elec/L03/singularities``. NAME.json: per L the histogram and
mean of counts, the paired and unpaired means, and a linear fit of the mean against L.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from emtaichi.plane2d import patterns
from emtaichi.experiments import scenes2d
from emtaichi.analysis.pipeline import analyse
from emtaichi.analysis.singularities import DEFAULT_FLOOR, counts_per_frame
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.plane2d.eigenstrain import PlaneStressSolver
from emtaichi.core.fibers import Fibers
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)


def _check_ls(text: str):
    try:
        vals = _parse_ls(text)
    except ValueError as exc:
        return str(exc)
    if not vals:
        return "needs at least one size"
    return None


def _parse_ls(text: str) -> list[float]:
    """``"1:15"`` (integers 1..15), ``"1:15:2"`` or ``"1,2,3.5"``."""
    text = str(text).strip()
    if ":" in text:
        parts = [float(p) for p in text.split(":")]
        if len(parts) not in (2, 3):
            raise ValueError("a range is start:stop or start:stop:step")
        step = parts[2] if len(parts) == 3 else 1.0
        if step <= 0:
            raise ValueError("the step must be > 0")
        vals = list(np.arange(parts[0], parts[1] + 0.5 * step, step))
    else:
        vals = [float(p) for p in text.split(",") if p.strip()]
    if any(not np.isfinite(v) or v <= 0 for v in vals):
        raise ValueError("sizes must be finite and > 0")
    return [float(v) for v in vals]


@dataclass(frozen=True)
class Params(Config):
    Ls: str = param("1:15", "tissue sizes L / lambda_s: start:stop[:step] or a comma list", unit="lambda_s",
                    check=_check_ls, allowed="e.g. 1:15, 1:15:2 or 1,3,5")
    cells_per_lambda: int = param(32, "cells per lambda_s (the same for every L)", unit="1/lambda_s", ge=8,
                                  le=512)
    frames: int = param(32, "frames per period", unit="-", ge=8, le=1024)
    fibers: str = scenes2d.fibers_param("x")
    bc: str = param("free", "mechanical boundary", unit="-", choices=("free", "fixed"))
    sigma: float = param(0.15, "arm thickness sigma_s", unit="lambda_s", gt=0.0)
    nu: float = param(0.4, "Poisson's ratio", unit="1", ge=0.0, lt=0.5)
    amplitude: float = param(0.15, "peak Ta / E", unit="1", gt=0.0, le=1.0)
    floor: float = param(DEFAULT_FLOOR, "relative amplitude noise floor", unit="1", ge=0.0, lt=1.0)
    workers: int = param(1, "worker processes computing the sizes in parallel (emtaichi.apps.sweep; 1: in this "
                            "process)", unit="-", ge=1, le=64)

    def check(self) -> None:
        if self.sigma < 1.5 / self.cells_per_lambda:
            raise ConfigError(f"cells_per_lambda must resolve sigma = {self.sigma} with >= 1.5 cells, "
                              f"got {self.cells_per_lambda}")
        f = Fibers.parse(self.fibers)
        if f.kind == "rotating":
            raise ConfigError(f"fibers must be iso or one uniform angle, got {self.fibers!r}")


def _size(job):
    """One tissue size: the spiral's tension and fiber strain over a period and their analysis; returns
    ``(L, cells, xs, Analysis)``. Module-level and numpy/scipy only, so a worker process can run it."""
    L, p, times = job
    F = len(times)
    fibers = Fibers.parse(p.fibers)
    n = max(8, int(round(L * p.cells_per_lambda)))
    xs = patterns.cell_centres(n, L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    solver = PlaneStressSolver(n, L, p.nu, fibers, p.bc, "auto", 1e-8)
    Ta = np.empty((F, n, n), dtype=np.float32)
    S = np.empty((F, n, n), dtype=np.float32)
    for f in range(F):
        Ta[f] = patterns.Ta(X, Y, times[f], "spiral", fibers, L=L, amplitude=p.amplitude,
                            sigma=p.sigma)
        S[f] = solver.fiber_strain(solver.solve(Ta[f]))
    # absolute floors: 1e-6 of the strain / tension scale (Ta amplitude), above solver (rtol 1e-8)
    # and float32 rounding noise, far below any real amplitude
    a = analyse(S, (xs, xs), times, elec_signal=Ta, floor=p.floor, abs_floor=1e-6 * p.amplitude,
                elec_abs_floor=1e-6 * p.amplitude, tips=False)
    return L, n, xs, a


def run(ctx) -> None:
    p = ctx.params
    Ls = _parse_ls(p.Ls)
    F = p.frames
    times = np.arange(F) / F
    rec = ctx.record
    rec.set_time_units("T")
    total = sum(max(8, int(round(L * p.cells_per_lambda))) ** 2 * F for L in Ls)
    prog = ctx.progress(total=float(total), unit="cell-frames")
    done = 0
    counts, ecounts, rows = [], [], []
    from emtaichi.run.pool import map_in_processes

    # each size is independent: computed in worker processes with workers > 1, recorded here in order
    for L, n, xs, a in map_in_processes(_size, [(L, p, times) for L in Ls], p.workers, label="size"):
        done += n * n * F
        prog.update(float(done))
        m = a.mech["singularities"]
        c = counts_per_frame(m, F)
        ec = counts_per_frame(a.elec["singularities"], F)
        counts.append(c)
        ecounts.append(ec)
        tag = f"L{L:02g}" if float(L).is_integer() else f"L{L:g}".replace(".", "p")
        rec.write_table(f"analysis/mech/{tag}/singularities", m,
                        description=f"classified mechanical singularities at L = {L:g} lambda_s",
                        L=L, cells=n)
        rec.write_table(f"analysis/elec/{tag}/singularities", a.elec["singularities"],
                        description=f"singularities of Ta at L = {L:g} lambda_s", L=L, cells=n)
        vals, k = np.unique(c, return_counts=True)
        rows.append({
            "L_over_lambda": L, "cells": n,
            "count_hist": {str(int(v)): int(kk) for v, kk in zip(vals, k)},
            "count_mean": float(c.mean()),
            "paired_mean": a.summary["mech_paired_per_frame_mean"],
            "unpaired_mean": a.summary["mech_unpaired_per_frame_mean"],
            "elec_count_mean": float(ec.mean()),
            "classifier_r": {k2: a.summary["classifier_r"].get(k2) for k2 in ("precision", "recall")},
        })
        log.info("L = %g lambda_s (%d cells): singularities per frame %s, mean %.2f", L, n,
                 rows[-1]["count_hist"], c.mean())
        # stream to the recorder (phase/amplitude maps and points in pixel units of this size)
        h = xs[1] - xs[0]
        mp = m.copy()
        mp["x"] = (m["x"] - xs[0]) / h
        mp["y"] = (m["y"] - xs[0]) / h
        ctx.analysis(f"mech_{tag}", times, phase=a.mech["phase"], amplitude=a.mech["amplitude"],
                     singularities=mp, first_frame=0)
    prog.close()
    C = np.array(counts)
    rec.write_dataset("analysis/L_over_lambda", np.array(Ls), units="lambda_s",
                      description="tissue sizes of the sweep")
    rec.write_dataset("analysis/mech/count_per_frame", C.astype(np.int32), units="1",
                      description="mechanical singularities per frame, [size, frame]")
    rec.write_dataset("analysis/elec/count_per_frame", np.array(ecounts, dtype=np.int32), units="1",
                      description="singularities of Ta per frame, [size, frame]")
    means = C.mean(axis=1)
    fit = np.polyfit(Ls, means, 1) if len(Ls) >= 2 else [float("nan"), float("nan")]
    ctx.summary.update({
        "cells_per_lambda": p.cells_per_lambda, "frames": F, "fibers": p.fibers, "bc": p.bc,
        "sizes": rows,
        "count_mean_fit_slope_per_lambda": float(fit[0]),
        "count_mean_fit_intercept": float(fit[1]),
    })
    ctx.save_figure(_figure(Ls, C, p))


#: ``(L / lambda_s, count)`` stated in the seed's text for its count figure.
SEED_COUNTS = ((1.0, 1), (2.0, 1), (3.0, 5), (15.0, 17))


def _figure(Ls, C, p):
    import matplotlib.pyplot as plt

    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(7.2, 4.6), constrained_layout=True)
    F = C.shape[1]
    dots = None
    for L, c in zip(Ls, C):
        vals, k = np.unique(c, return_counts=True)
        share = k / F
        # large enough to show around the mean's square and the seed's diamond drawn on top
        dots = ax.scatter(np.full(vals.size, L), vals, s=320, c=share, cmap="Blues", vmin=0.0, vmax=1.0,
                          edgecolors="k", linewidths=0.6, zorder=2)
    if dots is not None:   # the scale the circles' fill is read on
        fig.colorbar(dots, ax=ax, label="share of the period's frames with that count (1)")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xticks(sorted(set(Ls)))
    ax.plot(Ls, C.mean(axis=1), "s", color="red", ms=5, label="mean per period", zorder=3)
    # the counts the paper's text states: 1 at L = 1, 2; 5 at L = 3; mostly 17 (15 to 19) at L = 15
    seed = [(L, n) for L, n in SEED_COUNTS if min(Ls) - 0.5 <= L <= max(Ls) + 0.5]
    if seed:
        ax.plot([L for L, _ in seed], [n for _, n in seed], "D", mfc="none", mec="green", mew=1.8,
                ms=11, label="seed (text): most frequent count", zorder=4)
    if any(L == 15 for L in Ls):
        ax.vlines(15, 15, 19, color="green", lw=1.2, label="seed at L = 15: 15 to 19", zorder=1)
    ax.set_xlabel("L / lambda_s")
    ax.set_ylabel("mechanical phase singularities per frame")
    ax.set_title(f"singularity_count_2d: spiral, fibers {p.fibers}, {p.bc} edges, nu = {p.nu:g}, "
                 f"{p.cells_per_lambda} cells per lambda_s, {F} frames\ncircles: each count seen, filled by "
                 "the share of frames with it", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    return fig


def plot(rec, summary):
    """The figure from a finished record (``emtaichi plot``): the counts per frame of every size."""
    p = Params.from_overrides({k: v for k, v in rec.config.items() if k != "quick"})
    Ls = [float(L) for L in rec["analysis/L_over_lambda"][()]]
    return _figure(Ls, rec["analysis/mech/count_per_frame"][()], p)


def needs(p) -> Needs:
    """Memory before the run: the largest size's 2D problem (see :func:`emtaichi.experiments.scenes2d.needs`: the
    solver, the frames and their phase analysis); the record holds tables and counts only."""
    from emtaichi.plane2d.eigenstrain import choose_solver, lu_memory_estimate_mb

    n = max(max(8, int(round(L * p.cells_per_lambda))) for L in _parse_ls(p.Ls))
    method = choose_solver(n, p.frames)
    solver = lu_memory_estimate_mb(n) * 1e6 if method == "lu" else 1.1e3 * 2.0 * (n + 1) ** 2
    samples = float(p.frames) * n * n
    return Needs(memory=solver + 104.0 * samples + 200e6, disk=64e6,
                 what=f"largest grid {n} x {n} cells, frames={p.frames}")


scene = Scene("singularity_count_2d", Params, run, needs=needs, plot=plot,
              quick={"Ls": "1,2,3", "cells_per_lambda": 16, "frames": 16},
              doc="number of mechanical phase singularities vs tissue size L/lambda_s (anisotropic spiral)")

if __name__ == "__main__":
    scene.main()
