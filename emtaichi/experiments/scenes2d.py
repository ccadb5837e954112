"""Shared logic of the 2D quasi-static eigenstrain scenes (seed section "Two-dimensional FEM computations").

Every 2D scene (``emtaichi/scenes/iso_spiral_2d.py`` ...) subclasses :class:`Params2D` to change defaults
and hands :func:`run` to its :class:`~emtaichi.run.scene.Scene`. A run

1. evaluates the analytic active tension ``Ta`` (:mod:`emtaichi.plane2d.patterns`) at the cell centres for
   ``frames`` frames over one period, frame ``f`` at ``t = f / frames`` periods;
2. solves the plane-stress equilibrium of each frame (:class:`~emtaichi.plane2d.eigenstrain.PlaneStressSolver`);
3. writes per frame ``/fields/Ta`` and ``/fields/strain`` (``tr eps`` for iso tissue, the fiber strain
   ``eps_ff`` otherwise) and, when ``record_fields`` asks for them, ``eps_xx``, ``eps_yy``,
   ``eps_xy``, ``ux``, ``uy``, all at the cell centres in ``/grid/x``, ``/grid/y`` (lambda_s units);
   ``/time`` is in periods (units ``T``);
4. calls :func:`analyse` with the in-memory ``Ta`` and ``strain`` arrays: Hilbert phase and amplitude,
   singularities of the strain (mech) and of Ta (elec), contour tips, classification and pairing,
   written to ``/analysis/mech/...`` and ``/analysis/elec/...`` and to ``NAME.json`` (``analysis``);
5. writes the summary (``NAME.json``) and the figure (``NAME.png``: Ta, strain, phase and amplitude
   with the singularities marked by class, time series and phase portraits at a point near an
   unpaired singularity and one far from it, counts per frame, and for the plane wave the strain in
   deformed coordinates).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from emtaichi.plane2d import patterns
from emtaichi.analysis.singularities import (ABS_FLOOR_REL, DEFAULT_FLOOR, DEFAULT_RADIUS,
                                             DEFAULT_THRESHOLD_R, SEED_THRESHOLD)
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.plane2d.eigenstrain import SOLVERS, PlaneStressSolver, choose_solver, lu_memory_estimate_mb
from emtaichi.core.fibers import Fibers
from emtaichi.run.outputs import Needs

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
    return param(default, "activation pattern (docs/model.md, section 3)", unit="-",
                 choices=patterns.PATTERNS)


#: Fields a 2D scene can record; the first two are always recorded (what the analysis reads).
RECORD_FIELDS = ("Ta", "strain", "eps_xx", "eps_yy", "eps_xy", "ux", "uy")


def _check_record_fields(text: str) -> str | None:
    items = [s.strip() for s in text.split(",") if s.strip()]
    if text.strip() == "all" or (items and all(s in RECORD_FIELDS for s in items)):
        return None
    return f"choose from {', '.join(RECORD_FIELDS)}"


def record_fields(text: str) -> list[str]:
    """The recorded fields of ``record_fields`` (Ta and strain always, in the order of RECORD_FIELDS)."""
    items = set(RECORD_FIELDS) if text.strip() == "all" else {s.strip() for s in text.split(",")}
    return [f for f in RECORD_FIELDS if f in items or f in ("Ta", "strain")]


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
    cells: int = param(320, "cells per side", unit="-", ge=8, le=4096)
    frames: int = param(64, "frames per period", unit="-", ge=4, le=4096)
    rtol: float = param(1e-8, "required true relative residual of each solve", unit="1",
                        gt=0.0, lt=1.0)
    solver: str = param("auto", "linear solver: auto (by grid size), amg (pyamg CG) or lu (sparse LU)",
                        unit="-", choices=SOLVERS)
    floor: float = param(DEFAULT_FLOOR, "relative amplitude noise floor of the phase analysis",
                         unit="1", ge=0.0, lt=1.0)
    score_radius: float = param(DEFAULT_RADIUS, "radius of the circle score (classification)",
                                unit="lambda_s", gt=0.0)
    score_threshold: float = param(DEFAULT_THRESHOLD_R, "circle score above which a singularity is "
                                   "classified paired", unit="1", gt=0.0, lt=1.0)
    seed_threshold: float = param(SEED_THRESHOLD, "the seed's 4-corner score threshold", unit="1",
                                  gt=0.0, lt=4.0)
    pair_distance: float = param(0.3, "ground truth: paired when a singularity of Ta is this close",
                                 unit="lambda_s", gt=0.0)
    record_fields: str = param("Ta,strain", "fields in the record besides the analysis: Ta and strain "
                               "always; add eps_xx, eps_yy, eps_xy, ux, uy, or all (each field adds "
                               "about a sixth to the record)", check=_check_record_fields,
                               allowed="all or a comma-separated subset of " + ", ".join(RECORD_FIELDS))

    def check(self) -> None:
        h = self.L / self.cells
        if self.sigma < 1.5 * h:
            raise ConfigError(
                f"sigma must be >= 1.5 cell widths (L/cells = {h:.4g} lambda_s) to be resolved, "
                f"got {self.sigma!r}")


def needs(p) -> "Needs":
    """Memory and disk of a 2D scene run, estimated before it starts (refused when they do not fit).

    Memory: the solver (LU: the fit of :func:`lu_memory_estimate_mb`; AMG: 1.1 kB per unknown, both
    measured in docs/eigenstrain2d_bench.md), Ta and the strain signal of every frame (float32), and
    the phase analysis of both (per signal and sample a float64 copy, the complex analytic signal, phase
    and amplitude: 48 B). Disk: the recorded fields and 4 analysis arrays in float32, uncompressed.
    """
    n, F = p.cells, p.frames
    method = choose_solver(n, F) if p.solver == "auto" else p.solver
    unknowns = 2.0 * (n + 1) ** 2
    solver = lu_memory_estimate_mb(n) * 1e6 if method == "lu" else 1.1e3 * unknowns
    samples = float(F) * n * n
    memory = solver + 2 * 4.0 * samples + 2 * 48.0 * samples + 200e6
    nfields = len(record_fields(p.record_fields))
    return Needs(memory=memory, disk=(nfields + 4) * 4.0 * samples, what=f"cells={n}, frames={F}, solver={method}")


def _signal_description(fibers: Fibers) -> str:
    if fibers.kind == "iso":
        return "trace of the strain tr(eps) = eps_xx + eps_yy (isotropic tissue)"
    return f"fiber strain eps_ff = f . eps f, fibers {fibers.describe()}"




def analyse(ctx, times: np.ndarray, xs: np.ndarray, Ta: np.ndarray,
            strain: np.ndarray) -> dict[str, Any] | None:
    """Phase and singularity analysis of the strain (mech) and of Ta (elec), into record and summary.

    Runs :func:`emtaichi.analysis.pipeline.analyse` (Hilbert phase and amplitude over the whole
    period, line-integral singularities above the noise floor, contour tips, the seed's score and the
    circle score, pairing against the singularities of Ta within ``pair_distance``), writes
    ``/analysis/mech/...`` and ``/analysis/elec/...`` into the record, adds counts, classes and
    precision/recall to ``NAME.json`` (key ``analysis``) and hands both to the rerun recorder.

    Parameters
    ----------
    ctx : RunContext
        The running scene (``ctx.params``, ``ctx.record``, ``ctx.summary``, ``ctx.analysis``).
    times : ndarray, shape (T,)
        Frame times in periods (one exact period: frame f at f / T).
    xs : ndarray, shape (cells,)
        Cell-centre coordinates in lambda_s, the same for x and y (``/grid/x``, ``/grid/y``).
    Ta, strain : ndarray, shape (T, cells, cells), float32
        Active tension and the analysed strain signal, ``[t, x, y]``.

    Returns
    -------
    dict
        ``{"result": Analysis, "xs": xs}`` for :func:`make_figure`.
    """
    from emtaichi.analysis.pipeline import analyse as run_analysis
    from emtaichi.analysis.pipeline import write_analysis

    p = ctx.params
    t0 = time.perf_counter()
    abs_floor = ABS_FLOOR_REL * p.amplitude
    res = run_analysis(strain, (xs, xs), times, elec_signal=Ta, floor=p.floor, abs_floor=abs_floor,
                       elec_abs_floor=abs_floor, radius=p.score_radius, distance=p.pair_distance,
                       threshold_seed=p.seed_threshold, threshold_r=p.score_threshold)
    wall = time.perf_counter() - t0
    write_analysis(ctx.record, res)
    track_of = _tracks(ctx, res, xs)
    summ = dict(res.summary)
    summ["analysis_s"] = wall
    summ["analysis_parts_s"] = res.timings
    summ["tracks"] = res.mech["tracks_summary"]
    ctx.summary["analysis"] = summ
    m = res.mech["singularities"]
    log.info("%s: mechanical singularities per frame %s (paired %.2f, unpaired %.2f per frame), "
             "Ta singularities %s; circle-score classifier precision %s recall %s; %.1f s",
             ctx.scene.name, summ["mech_count_hist"], summ["mech_paired_per_frame_mean"],
             summ["mech_unpaired_per_frame_mean"], summ["elec_count_hist"],
             _fmt(summ["classifier_r"]["precision"]), _fmt(summ["classifier_r"]["recall"]), wall)
    ctx.analysis("mech", times, phase=res.mech["phase"], amplitude=res.mech["amplitude"],
                 singularities=m, tips=res.mech["tips"], first_frame=0, track_of=track_of)
    ctx.analysis("elec", times, phase=res.elec["phase"], amplitude=res.elec["amplitude"],
                 singularities=res.elec["singularities"], first_frame=0)
    return {"result": res, "xs": xs}


def _tracks(ctx, res, xs):
    """The mechanical singularities followed through the period (the movie is one exact period, so the
    last frame leads into the first): ``analysis/mech/tracks`` (one row per track) and
    ``analysis/mech/track_of`` (the track of every singularity row); the summary's ``tracks``: lifetimes
    of paired and unpaired tracks, how far they travel, births and deaths by kind. A link is at most
    the pairing distance per frame (the patterns' singularities move a small fraction of a wavelength
    per frame); births and deaths within it of an opposite charge are a pair's, within the circle
    score's radius of the edge the boundary's."""
    from emtaichi.analysis.tracks import EVENTS, bounds_of, track_points, track_summary, track_units

    p = ctx.params
    m = res.mech["singularities"]
    track_of, tracks = track_points(m, n_frames=p.frames, max_step=p.pair_distance, max_gap=1,
                                    pair_distance=p.pair_distance, periodic=True, edge=p.score_radius,
                                    bounds=bounds_of((xs, xs)))
    ctx.record.write_table("analysis/mech/tracks", tracks, units=track_units("lambda_s"),
                           description="mechanical singularities followed through the period: birth and "
                                       f"death kinds index {list(EVENTS)}; closed: a loop over the period "
                                       "(never born, never dying); paired_fraction: frames paired")
    ctx.record.write_dataset("analysis/mech/track_of", track_of.astype(np.int32), units="1",
                             description="the track (row of analysis/mech/tracks) of every row of "
                                         "analysis/mech/singularities")
    summ = track_summary(tracks, dt=1.0 / p.frames)
    summ["closed_tracks"] = int(tracks["closed"].sum())
    summ["unpaired_closed_tracks"] = int((tracks["closed"] & (tracks["paired_fraction"] < 0.5)).sum())
    summ["time_units"] = "T"
    res.mech["track_of"] = track_of
    res.mech["tracks_summary"] = summ
    return track_of


def _draw_tracks(ax, table, track_of):
    """Each track's path over the period: solid where paired, dashed where not (by its majority)."""
    if track_of is None or table is None or not table.size:
        return
    from emtaichi.analysis.tracks import track_paths

    for _, rows in track_paths(table, track_of):
        paired = bool(np.mean(table["paired"][rows]) >= 0.5) if "paired" in table.dtype.names else True
        ax.plot(table["x"][rows], table["y"][rows], "-" if paired else "--", color="black", lw=1.1,
                zorder=3)


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2f}"


def _probe_points(res, xs, frame):
    """Grid indices of a point near an unpaired singularity (else near any singularity, else the
    amplitude minimum) and of a point far from every singularity (the amplitude maximum)."""
    amp = res.mech["amplitude"]
    m = res.mech["singularities"]
    mean_amp = amp.mean(axis=0)
    rows = m[(m["frame"] == frame) & ~m["paired"]]
    label = "near an unpaired singularity"
    if rows.size == 0:
        rows = m[m["frame"] == frame]
        label = "near a paired singularity"
    if rows.size:
        i = int(np.argmin(np.abs(xs - rows["x"][0])))
        j = int(np.argmin(np.abs(xs - rows["y"][0])))
    else:
        i, j = np.unravel_index(int(np.argmin(mean_amp)), mean_amp.shape)
        label = "at the amplitude minimum"
    far = np.unravel_index(int(np.argmax(mean_amp)), mean_amp.shape)
    return (int(i), int(j), label), (int(far[0]), int(far[1]), "far (amplitude maximum)")


def _mark(ax, table, frame, tips=None):
    """Singularities of one frame: circles paired, crosses unpaired; red +1, blue -1; tips as stars."""
    if table is None:
        return
    r = table[table["frame"] == frame]
    names = r.dtype.names or ()
    paired = r["paired"] if "paired" in names else np.ones(r.size, bool)
    for sel, marker in ((paired, "o"), (~paired, "X")):
        for q, col in ((1, "red"), (-1, "blue")):
            k = sel & (r["charge"] == q)
            if k.any():
                ax.scatter(r["x"][k], r["y"][k], marker=marker, s=46, c=col, edgecolors="white",
                           linewidths=0.8, zorder=4)
    if tips is not None:
        tt = tips[tips["frame"] == frame]
        if tt.size:
            ax.scatter(tt["x"], tt["y"], marker="*", s=40, c="black", edgecolors="white",
                       linewidths=0.5, zorder=5)


def make_figure(ctx, xs: np.ndarray, Ta: np.ndarray, strain: np.ndarray, frame: int,
                nodal: tuple[np.ndarray, np.ndarray] | None, signal_label: str,
                analysis: dict[str, Any] | None = None):
    """The scene figure, as the seed's 2D figures.

    Top row: Ta (singularities of Ta as black dots), the strain signal, its Hilbert phase and its
    amplitude (normalised per frame), mechanical singularities marked by class (circle paired, cross
    unpaired; red charge +1, blue -1) and contour tips (black stars). Bottom row: the strain time series
    at a point near an unpaired singularity and at one far from it, their Hilbert phase portraits
    (s, H[s]), the number of singularities per frame, and for the plane wave the strain in deformed
    coordinates.
    """
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from emtaichi.analysis.phase import analytic_signal

    p = ctx.params
    deformed = p.pattern == "plane" and nodal is not None
    res = analysis["result"] if analysis else None
    fig, axes = plt.subplots(2, 4, figsize=(19, 8.6), constrained_layout=True)
    half = 0.5 * p.L
    ext = (-half, half, -half, half)
    t = frame / p.frames
    ax = axes[0, 0]
    im = ax.imshow(Ta[frame].T, origin="lower", extent=ext, cmap="viridis", vmin=0.0,
                   vmax=max(p.amplitude, 1e-12))
    ax.set_title(f"active tension Ta, t = {t:.3f} T")
    fig.colorbar(im, ax=ax, shrink=0.8, label="Ta / E (1)")
    if res is not None:
        e = res.elec["singularities"]
        e = e[e["frame"] == frame]
        ax.scatter(e["x"], e["y"], marker="o", s=40, c="black", edgecolors="white", zorder=4)
    s = strain[frame]
    lim = float(np.max(np.abs(strain))) or 1e-12
    norm = matplotlib.colors.TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim)
    ax = axes[0, 1]
    im = ax.imshow(s.T, origin="lower", extent=ext, cmap="RdBu_r", norm=norm)
    ax.set_title(f"{signal_label} ({p.bc})")
    fig.colorbar(im, ax=ax, shrink=0.8, label=f"{signal_label} (1)")
    probes = None
    if res is not None:
        m = res.mech["singularities"]
        _mark(ax, m, frame, res.mech["tips"])
        ph = res.mech["phase"][frame]
        amp = res.mech["amplitude"][frame]
        ax = axes[0, 2]
        im = ax.imshow(ph.T, origin="lower", extent=ext, cmap="twilight", vmin=-np.pi, vmax=np.pi)
        track_of = res.mech.get("track_of")
        ax.set_title(f"phase of {signal_label}" + ("; lines: tracks over the period" if track_of is not None
                                                   else ""))
        fig.colorbar(im, ax=ax, shrink=0.8, label="phase (rad)")
        _draw_tracks(ax, m, track_of)
        _mark(ax, m, frame)
        ax = axes[0, 3]
        mx = float(amp.max()) or 1.0
        im = ax.imshow((amp / mx).T, origin="lower", extent=ext, cmap="magma", vmin=0, vmax=1)
        ax.set_title("amplitude A / max A")
        fig.colorbar(im, ax=ax, shrink=0.8, label="A / max A (1)")
        _mark(ax, m, frame)
        probes = _probe_points(res, xs, frame)
        for k, (i, j, lab) in enumerate(probes):
            for a_ in (axes[0, 1], axes[0, 3]):
                a_.annotate(str(k + 1), (xs[i], xs[j]), xytext=(6, 6), textcoords="offset points",
                            color="lime", fontsize=12, fontweight="bold", zorder=6)
                a_.plot(xs[i], xs[j], "+", color="lime", ms=9, mew=2, zorder=6)
        # time series and phase portraits
        tt = np.arange(p.frames) / p.frames
        ax_ts, ax_pp, ax_ct = axes[1, 0], axes[1, 1], axes[1, 2]
        for k, (i, j, lab) in enumerate(probes):
            series = strain[:, i, j].astype(np.float64)
            ax_ts.plot(tt, series, "-o", ms=2.5, label=f"{k + 1}: ({xs[i]:+.2f}, {xs[j]:+.2f}) {lab}")
            z = analytic_signal(series)
            z = np.append(z, z[:1])  # one period: close the loop
            ax_pp.plot(z.real, z.imag, "-", label=f"{k + 1}")
        ax_ts.set_xlabel("t / T")
        ax_ts.set_ylabel(signal_label)
        ax_ts.set_title("time series at points 1 and 2")
        # below the axes: inside, the two curves cover the whole period and a legend sits on one
        ax_ts.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, frameon=False)
        ax_pp.set_xlabel("s - <s>")
        ax_pp.set_ylabel("H[s]")
        ax_pp.set_aspect("equal", adjustable="datalim")
        ax_pp.xaxis.set_major_locator(MaxNLocator(nbins=4))   # strain values to 3 decimals: few ticks fit
        ax_pp.set_title("phase portraits (Hilbert)")
        ax_pp.legend(fontsize=8)
        from emtaichi.analysis.singularities import counts_per_frame
        # Ta and the paired count often coincide: Ta drawn wide and pale underneath, paired on top
        ax_ct.step(np.arange(p.frames), counts_per_frame(res.elec["singularities"], p.frames),
                   where="mid", lw=8, alpha=0.45, color="tab:orange", label="Ta (electrical)", zorder=2)
        ax_ct.step(np.arange(p.frames), counts_per_frame(m, p.frames), where="mid", color="tab:blue",
                   label="mechanical, all", zorder=3)
        ax_ct.step(np.arange(p.frames), counts_per_frame(m[m["paired"]], p.frames), where="mid",
                   ls="--", marker=".", color="black", label="mechanical, paired", zorder=4)
        ax_ct.set_ylabel("singularities per frame")
        sm = res.summary
        ax_ct.set_title(f"singularities per frame; circle score: precision "
                        f"{_fmt(sm['classifier_r'].get('precision'))}, recall "
                        f"{_fmt(sm['classifier_r'].get('recall'))}", fontsize=9)
        ax_ct.set_xlabel("frame")
        # counts and frames are whole numbers: integer ticks, and room above and below the counts
        ax_ct.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax_ct.yaxis.set_major_locator(MaxNLocator(integer=True))
        top = max(1, int(counts_per_frame(m, p.frames).max(initial=0)),
                  int(counts_per_frame(res.elec["singularities"], p.frames).max(initial=0)))
        ax_ct.set_ylim(-0.5, top + 1.5)
        ax_ct.legend(fontsize=8, loc="upper right")
    else:
        for a_ in list(axes[0, 2:]) + list(axes[1, :3]):
            a_.axis("off")
    ax = axes[1, 3]
    if deformed:
        ux, uy = nodal
        xn = np.linspace(-half, half, p.cells + 1)
        X, Y = np.meshgrid(xn, xn, indexing="ij")
        umax = float(np.max(np.hypot(ux, uy)))
        # magnify so the largest displacement is 4 % of the side (visible, no mesh folding)
        mag = 0.04 * p.L / umax if umax > 0 else 1.0
        mag = max(1.0, mag)
        ax.pcolormesh(X + mag * ux, Y + mag * uy, s, cmap="RdBu_r", norm=norm, shading="flat")
        ax.set_aspect("equal")
        ax.set_title(f"{signal_label}, deformed (u x {mag:.1f})")
    elif res is not None and m.size:
        # the classification: each singularity's circle score against the threshold, by ground truth
        sc = m["score_r"] if "score_r" in (m.dtype.names or ()) else None
        if sc is not None:
            for sel, lab, col in ((m["paired"], "paired (Ta singularity within "
                                   f"{p.pair_distance:g} lambda_s)", "tab:blue"),
                                  (~m["paired"], "unpaired", "tab:red")):
                ax.plot(m["frame"][sel], sc[sel], "o", ms=3, color=col, label=lab)
            ax.axhline(p.score_threshold, color="k", ls=":", lw=1,
                       label=f"threshold {p.score_threshold:g}")
            ax.set_xlabel("frame")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_ylabel("circle score (1)")
            ax.set_title(f"classification: mean A / max A on a circle of radius {p.score_radius:g} lambda_s",
                         fontsize=9)
            ax.legend(fontsize=7)
        else:
            ax.axis("off")
    else:
        ax.axis("off")
    for a_ in (axes[0, 0], axes[0, 1], axes[0, 2], axes[0, 3]) + ((axes[1, 3],) if deformed else ()):
        a_.set_xlabel("x / lambda_s")
        a_.set_ylabel("y / lambda_s")
    fig.suptitle(f"{ctx.scene.name}: {p.pattern}, fibers {p.fibers}, bc {p.bc}, "
                 f"{p.cells}x{p.cells} cells, nu = {p.nu:g}. Markers: o paired, X unpaired "
                 f"(red +1, blue -1), * contour tips, black dots on Ta: its singularities")
    return fig


def plot(rec, summary: dict, params_cls=None, scene_name: str | None = None):
    """The scene figure redrawn from a finished record (``emtaichi plot NAME.h5``), without rerunning.

    Reads Ta, the strain signal, the mechanical phase, amplitude, singularities and tips and the
    electrical singularities from the record and the classifier figures from the summary. The plane
    wave's deformed-coordinates panel needs the nodal displacement of the figure's frame; the
    classification panel takes its place unless the record holds ``analysis/mech/figure_displacement``
    (written by plane-wave runs).
    """
    from types import SimpleNamespace

    cfg = {k: v for k, v in rec.config.items() if k != "quick"}
    params = params_cls.from_overrides(cfg) if params_cls is not None else SimpleNamespace(**cfg)
    fibers = Fibers.parse(params.fibers)
    a = rec["analysis"]
    mech = {"singularities": a["mech/singularities"][()], "phase": a["mech/phase"][()],
            "amplitude": a["mech/amplitude"][()]}
    mech["tips"] = a["mech/tips"][()] if "mech/tips" in a else None
    mech["track_of"] = a["mech/track_of"][()] if "mech/track_of" in a else None   # earlier records: none
    elec = {"singularities": a["elec/singularities"][()]}
    res = SimpleNamespace(mech=mech, elec=elec, summary=(summary or {}).get("analysis", {
        "classifier_r": {"precision": None, "recall": None}}))
    ctx = SimpleNamespace(params=params, scene=SimpleNamespace(name=scene_name or rec.scene))
    xs = np.asarray(rec.grid["x"])
    signal_label = "tr(eps)" if fibers.kind == "iso" else "eps_ff"
    nodal = None
    if "mech/figure_displacement" in a:
        u = a["mech/figure_displacement"][()]
        nodal = (u[0], u[1])
    return make_figure(ctx, xs, rec.fields["Ta"][()], rec.fields["strain"][()], 0, nodal, signal_label,
                       {"result": res, "xs": xs})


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
    described = {
        "Ta": ("1", "active tension Ta / E (analytic pattern)"),
        "strain": ("1", _signal_description(fibers)),
        "eps_xx": ("1", "linear strain eps_xx at cell centres"),
        "eps_yy": ("1", "linear strain eps_yy at cell centres"),
        "eps_xy": ("1", "linear strain eps_xy (tensor shear)"),
        "ux": ("lambda_s", "displacement x (cell-centre mean)"),
        "uy": ("lambda_s", "displacement y (cell-centre mean)"),
    }
    recorded = record_fields(p.record_fields)
    for name in recorded:
        rec.add_field(name, shape, units=described[name][0], description=described[name][1])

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
        frame = dict(Ta=Ta_all[f], strain=strain_all[f], eps_xx=s.eps_xx, eps_yy=s.eps_yy,
                     eps_xy=s.eps_xy, ux=s.ux, uy=s.uy)
        ctx.frame(times[f], **{k: frame[k] for k in recorded})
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

    if p.pattern == "plane" and nodal_fig is not None:   # the figure's deformed panel, for emtaichi plot
        rec.write_dataset("analysis/mech/figure_displacement", np.stack(nodal_fig).astype(np.float32),
                          units="lambda_s", frame=fig_frame,
                          description="nodal displacement (ux, uy) at the cell corners, frame `frame`: "
                                      "the figure's panel in deformed coordinates")
    fig = make_figure(ctx, xs, Ta_all, strain_all, fig_frame, nodal_fig, signal_label, analysis)
    ctx.save_figure(fig)
