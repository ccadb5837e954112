"""Shared logic of the 2D quasi-static eigenstrain scenes (seed section "Two-dimensional FEM computations").

Every 2D scene script (``scenes/iso_spiral_2d.py`` ...) subclasses :class:`Params2D` to change defaults
and hands :func:`run` to its :class:`~emtaichi.scene.Scene`. A run

1. evaluates the analytic active tension ``Ta`` (:mod:`emtaichi.patterns`) at the cell centres for
   ``frames`` frames over one period, frame ``f`` at ``t = f / frames`` periods;
2. solves the plane-stress equilibrium of each frame (:class:`~emtaichi.eigenstrain2d.PlaneStressSolver`);
3. writes per frame ``/fields/Ta``, ``/fields/strain`` (``tr eps`` for iso tissue, the fiber strain
   ``eps_ff`` otherwise), ``eps_xx``, ``eps_yy``, ``eps_xy``, ``ux``, ``uy``, all at the cell centres in
   ``/grid/x``, ``/grid/y`` (lambda_s units); ``/time`` is in periods (units ``T``);
4. calls :func:`analyse` with the in-memory ``Ta`` and ``strain`` arrays (the phase and singularity
   analysis step; see its docstring);
5. writes the summary (``NAME.json``) and the figure (``NAME.png``: Ta and strain at one frame, plus
   the strain in deformed coordinates for the plane wave).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from emtaichi import patterns
from emtaichi.config import Config, ConfigError, param
from emtaichi.eigenstrain2d import SOLVERS, PlaneStressSolver, choose_solver
from emtaichi.fibers import Fibers

log = logging.getLogger(__name__)

__all__ = ["Params2D", "run", "analyse", "make_figure", "pattern_param", "fibers_param", "bc_param"]


def _check_fibers_2d(text: str) -> str | None:
    reason = Fibers.check_text(text)
    if reason:
        return reason
    if Fibers.parse(text).kind == "rotating":
        return "2D scenes take iso or one uniform angle"
    return None


def pattern_param(default: str = "spiral"):
    return param(default, "activation pattern (CONVENTIONS section 3)", unit="-",
                 choices=patterns.PATTERNS)


def fibers_param(default: str = "x"):
    return param(default, "fiber direction: iso, x, y or an angle in degrees from +x", unit="-",
                 check=_check_fibers_2d, allowed="iso, x, y or an angle in degrees")


def bc_param(default: str = "free"):
    return param(default, "mechanical boundary: free (traction-free) or fixed (u = 0 on the edges)",
                 unit="-", choices=("free", "fixed"))


@dataclass(frozen=True)
class Params2D(Config):
    """Parameters of the 2D eigenstrain scenes (lengths in units of the spiral wavelength lambda_s)."""

    pattern: str = pattern_param("spiral")
    fibers: str = fibers_param("x")
    bc: str = bc_param("free")
    L: float = param(3.0, "domain side (domain [-L/2, L/2]^2)", unit="lambda_s", gt=0.0)
    sigma: float = param(0.15, "arm / ring thickness sigma_s", unit="lambda_s", gt=0.0)
    amplitude: float = param(0.15, "peak active tension Ta / E", unit="1", ge=0.0, le=1.0)
    nu: float = param(0.4, "Poisson's ratio (plane stress)", unit="1", ge=0.0, lt=0.5)
    cells: int = param(320, "cells per side", unit="-", ge=8)
    frames: int = param(64, "frames per period", unit="-", ge=4)
    rtol: float = param(1e-8, "required true relative residual of each solve", unit="1",
                        gt=0.0, lt=1.0)
    solver: str = param("auto", "linear solver: auto (by grid size), amg (pyamg CG) or lu (sparse LU)",
                        unit="-", choices=SOLVERS)

    def check(self) -> None:
        h = self.L / self.cells
        if self.sigma < 1.5 * h:
            raise ConfigError(
                f"sigma must be >= 1.5 cell widths (L/cells = {h:.4g} lambda_s) to be resolved, "
                f"got {self.sigma!r}")


def _signal_description(fibers: Fibers) -> str:
    if fibers.kind == "iso":
        return "trace of the strain tr(eps) = eps_xx + eps_yy (isotropic tissue)"
    return f"fiber strain eps_ff = f . eps f, fibers {fibers.describe()}"


def analyse(ctx, times: np.ndarray, xs: np.ndarray, Ta: np.ndarray,
            strain: np.ndarray) -> dict[str, Any] | None:
    """Analysis step after the frame loop (phase and singularities); a no-op until it is filled in.

    Parameters
    ----------
    ctx : RunContext
        The running scene (``ctx.params``, ``ctx.record``, ``ctx.summary``, ``ctx.analysis``).
    times : ndarray, shape (T,)
        Frame times in periods (one exact period: frame f at f / T).
    xs : ndarray, shape (cells,)
        Cell-centre coordinates in lambda_s, the same for x and y (``/grid/x``, ``/grid/y``).
    Ta, strain : ndarray, shape (T, cells, cells), float32
        Active tension and the analysed strain signal, ``[t, x, y]`` at the cell centres of
        ``/grid``.

    Returns
    -------
    dict or None
        Anything :func:`make_figure` should draw (passed as its ``analysis`` argument).
    """
    return None


def make_figure(ctx, xs: np.ndarray, Ta: np.ndarray, strain: np.ndarray, frame: int,
                nodal: tuple[np.ndarray, np.ndarray] | None, signal_label: str,
                analysis: dict[str, Any] | None = None):
    """The scene figure: Ta and strain at ``frame``; for the plane wave also the deformed strain map."""
    import matplotlib
    import matplotlib.pyplot as plt

    p = ctx.params
    deformed = p.pattern == "plane" and nodal is not None
    ncol = 3 if deformed else 2
    fig, axes = plt.subplots(1, ncol, figsize=(4.6 * ncol, 4.2), constrained_layout=True)
    half = 0.5 * p.L
    ext = (-half, half, -half, half)
    t = frame / p.frames
    im = axes[0].imshow(Ta[frame].T, origin="lower", extent=ext, cmap="viridis", vmin=0.0,
                        vmax=max(p.amplitude, 1e-12))
    axes[0].set_title(f"active tension Ta, t = {t:.3f} T")
    fig.colorbar(im, ax=axes[0], shrink=0.85)
    s = strain[frame]
    lim = float(np.max(np.abs(strain))) or 1e-12
    norm = matplotlib.colors.TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim)
    im = axes[1].imshow(s.T, origin="lower", extent=ext, cmap="RdBu_r", norm=norm)
    axes[1].set_title(f"{signal_label} ({p.bc})")
    fig.colorbar(im, ax=axes[1], shrink=0.85)
    if deformed:
        ux, uy = nodal
        xn = np.linspace(-half, half, p.cells + 1)
        X, Y = np.meshgrid(xn, xn, indexing="ij")
        umax = float(np.max(np.hypot(ux, uy)))
        # magnify so the largest displacement is 4 % of the side (visible, no mesh folding)
        mag = 0.04 * p.L / umax if umax > 0 else 1.0
        mag = max(1.0, mag)
        axes[2].pcolormesh(X + mag * ux, Y + mag * uy, s, cmap="RdBu_r", norm=norm, shading="flat")
        axes[2].set_aspect("equal")
        axes[2].set_title(f"{signal_label}, deformed (u x {mag:.1f})")
    for ax in axes:
        ax.set_xlabel("x / lambda_s")
        ax.set_ylabel("y / lambda_s")
    fig.suptitle(f"{ctx.scene.name}: {p.pattern}, fibers {p.fibers}, bc {p.bc}, "
                 f"{p.cells}x{p.cells} cells, nu = {p.nu:g}")
    return fig


def run(ctx) -> None:
    """Run a 2D eigenstrain scene (see the module docstring)."""
    p = ctx.params
    fibers = Fibers.parse(p.fibers)
    n = p.cells
    xs = patterns.cell_centres(n, p.L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    method = choose_solver(n, p.frames) if p.solver == "auto" else p.solver
    solver = PlaneStressSolver(n, p.L, p.nu, fibers, p.bc, method, p.rtol)
    signal_label = "tr(eps)" if fibers.kind == "iso" else "eps_ff"

    rec = ctx.record
    rec.set_grid(x=xs, y=xs, units="lambda_s")
    rec.set_time_units("T")
    shape = (n, n)
    rec.add_field("Ta", shape, units="1", description="active tension Ta / E (analytic pattern)")
    rec.add_field("strain", shape, units="1", description=_signal_description(fibers))
    rec.add_field("eps_xx", shape, units="1", description="linear strain eps_xx at cell centres")
    rec.add_field("eps_yy", shape, units="1", description="linear strain eps_yy at cell centres")
    rec.add_field("eps_xy", shape, units="1", description="linear strain eps_xy (tensor shear)")
    rec.add_field("ux", shape, units="lambda_s", description="displacement x (cell-centre mean)")
    rec.add_field("uy", shape, units="lambda_s", description="displacement y (cell-centre mean)")

    F = p.frames
    times = np.arange(F) / F
    Ta_all = np.empty((F, n, n), dtype=np.float32)
    strain_all = np.empty((F, n, n), dtype=np.float32)
    fig_frame = 0
    nodal_fig = None
    iterations, residuals, solve_s = [], [], []
    prog = ctx.progress(total=F, unit="frames")
    t_loop = time.perf_counter()
    for f in range(F):
        Ta = patterns.Ta(X, Y, times[f], p.pattern, fibers, L=p.L, amplitude=p.amplitude,
                         sigma=p.sigma)
        s = solver.solve(Ta)
        sig = solver.fiber_strain(s)
        iterations.append(solver.last.iterations)
        residuals.append(solver.last.residual)
        solve_s.append(solver.last.seconds)
        Ta_all[f] = Ta
        strain_all[f] = sig
        if f == fig_frame:
            nodal_fig = solver.nodal
        ctx.frame(times[f], Ta=Ta_all[f], strain=strain_all[f], eps_xx=s.eps_xx, eps_yy=s.eps_yy,
                  eps_xy=s.eps_xy, ux=s.ux, uy=s.uy)
        prog.update(f + 1)
    loop_s = time.perf_counter() - t_loop
    if hasattr(prog, "close"):
        prog.close()

    ctx.summary.update({
        "solver": method,
        "unknowns": solver.unknowns,
        "assembly_s": solver.timings["assembly_s"],
        "setup_s": solver.timings["setup_s"],
        "solve_s_per_frame": float(np.mean(solve_s)),
        "frame_loop_s": loop_s,
        "iterations_per_frame_mean": float(np.mean(iterations)),
        "iterations_per_frame_max": int(np.max(iterations)),
        "residual_max": float(np.max(residuals)),
        "strain_signal": signal_label,
        "strain_min": float(strain_all.min()),
        "strain_max": float(strain_all.max()),
        "strain_abs_max": float(np.max(np.abs(strain_all))),
        "Ta_max": float(Ta_all.max()),
    })
    log.info("%s: %d frames, %s, %.2f s per solve, %.1f iterations per frame", ctx.scene.name, F,
             method, np.mean(solve_s), np.mean(iterations))

    analysis = analyse(ctx, times, xs, Ta_all, strain_all)

    fig = make_figure(ctx, xs, Ta_all, strain_all, fig_frame, nodal_fig, signal_label, analysis)
    ctx.save_figure(fig)
