"""2D quasi-static solver knobs of the accuracy/cost study: cells, solver tolerance, frames per period.

One problem for every knob: the anisotropic spiral of ``aniso_spiral_2d`` (fibers along x, free edges,
L = 3 lambda_s, sigma = amplitude = 0.15, nu = 0.4; :mod:`emtaichi.experiments.scenes2d`), the fiber strain
``eps_ff`` solved at ``frames`` frames of one period by
:class:`~emtaichi.plane2d.eigenstrain.PlaneStressSolver`, and the scene's analysis
(:func:`emtaichi.analysis.pipeline.analyse` with the scene's floors, circle radius, pairing distance and
thresholds, without the contour tips, which the metrics do not use).

Knobs (``quick`` in brackets: the smallest grids that still show the order):

- ``cells``: 80, 160, 320 against 640 [40, 80 against 160], 32 [8] frames, LU. The reference is the
  finest grid; its own error is a quarter of 320's (second order), so the 320 row's error is
  understated by about a quarter (docs/accuracy.md gives the order, which does not depend on it);
- ``rtol``: the AMG-preconditioned CG's relative residual 1e-2, 1e-4, 1e-6, 1e-8 (the scenes' default)
  at 160 [40] cells, 16 [8] frames, against the direct LU solve (rtol -> 0) of the same grid (AMG is
  what ``solver=auto`` picks above 640 cells; here it is 10-20x slower than LU per frame);
- ``frames``: frames per period 8, 16, 32, 64 against 128 [4, 8 against 16] at 160 [40] cells, LU. The
  strain of a frame does not depend on the frame count (quasi-static); the Hilbert phase does, so this
  knob's errors are those of the singularities.

Errors, against the knob's reference, over frames at equal times ``t / T``:

- ``strain_l2``: relative L2 of ``eps_ff`` over all frames, every grid brought to the coarsest grid's
  cell centres by a bicubic interpolating spline (error O(h^4), far below the O(h^2) being measured);
  ``strain_l2_outside_core`` the same outside the disk of radius 0.3 lambda_s around the spiral's centre
  (:data:`CORE_RADIUS`: the centre is a bounded point discontinuity of Ta, which adds an O(h) part to the
  global norm that shows between 320 and 640 cells);
- ``count_agreement``: fraction of frames whose mechanical singularity count equals the reference's;
- ``position_lambda_s``: mean distance of matched singularities (same frame and charge, greedy nearest
  first, within the pairing distance 0.3 lambda_s), in lambda_s; ``unmatched`` the fraction of the
  setting's and the reference's singularities left without a partner;
- ``classification_agreement``: fraction of matched singularities whose circle-score class (paired /
  unpaired, ``pred_r``) equals the reference's; ``paired_agreement`` the same for the ground truth
  (a Ta singularity within the pairing distance).

Wall time (s, this process): ``cells`` the solver setup (assembly and LU factorization), the frame solves
and the analysis; ``rtol`` the frame solves alone (the AMG hierarchy is the same for every tolerance;
its setup time is in the note); ``frames`` the frame solves and the analysis (one LU factorization serves
every frame count). No Taichi: nothing to compile.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from emtaichi.accuracy import Knob, Row, Stopwatch, relative_l2

log = logging.getLogger(__name__)

__all__ = ["KNOBS", "Problem", "solve_frames", "analyse_frames", "compare", "match_singularities",
           "to_common_grid"]

GROUP = "solver2d"


@dataclass(frozen=True)
class Problem:
    """The pattern, material and analysis settings every setting shares (``aniso_spiral_2d``'s)."""

    pattern: str = "spiral"
    fibers: str = "x"
    bc: str = "free"
    L: float = 3.0
    sigma: float = 0.15
    amplitude: float = 0.15
    nu: float = 0.4

    def params(self, cells: int, frames: int):
        """The scene's parameter set for this grid (its analysis defaults, validated)."""
        from emtaichi.experiments.scenes2d import Params2D

        return Params2D(pattern=self.pattern, fibers=self.fibers, bc=self.bc, L=self.L, sigma=self.sigma,
                        amplitude=self.amplitude, nu=self.nu, cells=cells, frames=frames)


PROBLEM = Problem()


@dataclass
class Frames:
    """One setting's frames: cell centres, Ta and eps_ff ``[t, x, y]`` (float32, as the scene keeps
    them), and the wall time of the setup and of the frame solves."""

    xs: np.ndarray
    Ta: np.ndarray
    strain: np.ndarray
    setup_s: float
    solve_s: float
    iterations: float = 0.0


def make_solver(cells: int, method: str, rtol: float, problem: Problem = PROBLEM):
    """A :class:`~emtaichi.plane2d.eigenstrain.PlaneStressSolver` for the problem; returns ``(solver, s)``."""
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver
    from emtaichi.core.fibers import Fibers

    with Stopwatch() as sw:
        solver = PlaneStressSolver(cells, problem.L, problem.nu, Fibers.parse(problem.fibers), problem.bc,
                                   method, rtol)
    return solver, sw.wall


def solve_frames(solver, frames: int, problem: Problem = PROBLEM, setup_s: float = 0.0) -> Frames:
    """Ta of the pattern and the solved ``eps_ff`` at ``t = f / frames``, f = 0 .. frames - 1 (the scene's
    frame loop, :func:`emtaichi.experiments.scenes2d.run`, without the record)."""
    from emtaichi.plane2d import patterns
    from emtaichi.core.fibers import Fibers

    n = solver.cells
    fibers = Fibers.parse(problem.fibers)
    xs = patterns.cell_centres(n, problem.L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    Ta = np.empty((frames, n, n), np.float32)
    strain = np.empty((frames, n, n), np.float32)
    its = []
    solver.forget_warm_start()           # every setting starts cold (AMG warm start within the run only)
    with Stopwatch() as sw:
        for f in range(frames):
            ta = patterns.Ta(X, Y, f / frames, problem.pattern, fibers, L=problem.L,
                             amplitude=problem.amplitude, sigma=problem.sigma)
            Ta[f] = ta
            strain[f] = solver.fiber_strain(solver.solve(ta))
            its.append(solver.last.iterations)
    return Frames(xs, Ta, strain, setup_s, sw.wall, float(np.mean(its)))


def analyse_frames(fr: Frames, problem: Problem = PROBLEM):
    """The scene's singularity analysis (:func:`emtaichi.scenes2d.analyse`'s call, no contour tips);
    returns ``(mechanical table with classes, wall s)``."""
    from emtaichi.analysis.pipeline import analyse
    from emtaichi.analysis.singularities import ABS_FLOOR_REL

    p = problem.params(len(fr.xs), fr.strain.shape[0])
    abs_floor = ABS_FLOOR_REL * p.amplitude
    times = np.arange(fr.strain.shape[0]) / fr.strain.shape[0]
    with Stopwatch() as sw:
        res = analyse(fr.strain, (fr.xs, fr.xs), times, elec_signal=fr.Ta, floor=p.floor,
                      abs_floor=abs_floor, elec_abs_floor=abs_floor, radius=p.score_radius,
                      distance=p.pair_distance, threshold_seed=p.seed_threshold,
                      threshold_r=p.score_threshold, tips=False)
    return res.mech["singularities"], sw.wall


def to_common_grid(xs: np.ndarray, field: np.ndarray, xc: np.ndarray) -> np.ndarray:
    """``field[t, x, y]`` on cell centres ``xs`` at the points ``xc`` x ``xc`` (bicubic interpolating
    spline per frame; the identity when the grids agree)."""
    if len(xs) == len(xc) and np.allclose(xs, xc):
        return np.asarray(field, dtype=np.float64)
    from scipy.interpolate import RectBivariateSpline

    return np.stack([RectBivariateSpline(xs, xs, np.asarray(f, np.float64), kx=3, ky=3)(xc, xc)
                     for f in field])


def match_singularities(a, b, cutoff: float):
    """Pairs of singularities of two tables in the same frame with the same charge, nearest first
    (greedy), at most ``cutoff`` apart. Returns ``(index into a, index into b, distance)`` arrays."""
    ia, ib, dd = [], [], []
    for f in np.intersect1d(np.unique(a["frame"]), np.unique(b["frame"])):
        ai = np.nonzero(a["frame"] == f)[0]
        bi = np.nonzero(b["frame"] == f)[0]
        d = np.hypot(a["x"][ai, None] - b["x"][None, bi], a["y"][ai, None] - b["y"][None, bi])
        d = np.where(a["charge"][ai, None] == b["charge"][None, bi], d, np.inf)
        d = np.where(d <= cutoff, d, np.inf)
        while np.isfinite(d).any():
            r, c = np.unravel_index(np.argmin(d), d.shape)
            ia.append(ai[r])
            ib.append(bi[c])
            dd.append(d[r, c])
            d[r, :] = np.inf
            d[:, c] = np.inf
    return np.array(ia, dtype=int), np.array(ib, dtype=int), np.array(dd, dtype=float)


def compare(sing, frames: int, ref_sing, ref_frames: int, cutoff: float) -> dict:
    """Singularity errors of a setting against the reference at the setting's frame times."""
    from emtaichi.analysis.singularities import counts_per_frame

    step = ref_frames // frames
    ref = ref_sing[(ref_sing["frame"] % step) == 0]
    ref = ref.copy()
    ref["frame"] //= step
    cs = counts_per_frame(sing, frames)
    cr = counts_per_frame(ref, frames)
    ia, ib, d = match_singularities(sing, ref, cutoff)
    n_all = sing.size + ref.size
    out = {
        "count_agreement": float(np.mean(cs == cr)),
        "position_lambda_s": float(d.mean()) if d.size else math.nan,
        "unmatched": float((n_all - 2 * d.size) / n_all) if n_all else 0.0,
        "classification_agreement": (float(np.mean(sing["pred_r"][ia] == ref["pred_r"][ib]))
                                     if d.size else math.nan),
        "paired_agreement": (float(np.mean(sing["paired"][ia] == ref["paired"][ib]))
                             if d.size else math.nan),
        "count_mean": float(cs.mean()),
    }
    return out


#: Radius (lambda_s) of the spiral's core left out of ``strain_l2_outside_core``: the pattern's centre is
#: a point where Ta's limit depends on the direction (a bounded point discontinuity), whose cells carry an
#: O(1) strain error over an area of order h^2 (an O(h) contribution to the L2 norm); outside it the
#: strain is smooth and converges at the scheme's O(h^2).
CORE_RADIUS = 0.3


def _strain_errors(fr: Frames, ref: Frames, xc: np.ndarray) -> dict:
    a = to_common_grid(fr.xs, fr.strain, xc)
    b = to_common_grid(ref.xs, ref.strain, xc)
    X, Y = np.meshgrid(xc, xc, indexing="ij")
    out = np.broadcast_to(np.hypot(X, Y) > CORE_RADIUS, a.shape)
    return {"strain_l2": relative_l2(a, b), "strain_l2_outside_core": relative_l2(a[out], b[out])}


def _cutoff(problem: Problem = PROBLEM) -> float:
    return problem.params(80, 8).pair_distance


# ------------------------------------------------------------------------------------------------
# the knobs
# ------------------------------------------------------------------------------------------------
def run_cells(quick: bool) -> list[Row]:
    """Cells per side against the finest grid (module docstring)."""
    settings, ref_cells, frames = ((32, 64), 128, 8) if quick else ((80, 160, 320), 640, 32)
    runs = {}
    for n in settings + (ref_cells,):
        solver, setup_s = make_solver(n, "lu", 1e-8)
        fr = solve_frames(solver, frames, setup_s=setup_s)
        del solver                                       # the 640 factors hold ~5 GB
        sing, an_s = analyse_frames(fr)
        runs[n] = (fr, sing, setup_s + fr.solve_s + an_s)
        log.info("solver2d.cells %d: setup %.2f s, %d frames %.2f s, analysis %.2f s", n, setup_s, frames,
                 fr.solve_s, an_s)
    xc = runs[settings[0]][0].xs
    ref_fr, ref_sing, ref_wall = runs[ref_cells]
    rows = []
    for n in settings:
        fr, sing, wall = runs[n]
        errs = _strain_errors(fr, ref_fr, xc)
        errs.update(compare(sing, frames, ref_sing, frames, _cutoff()))
        rows.append(Row(f"{GROUP}.cells", n, wall, errs["strain_l2"], "eps_ff relative L2", errs,
                        note=f"{frames} frames, LU; against {ref_cells} cells on the {settings[0]}-cell "
                             f"centres"))
    errs = {"strain_l2": 0.0, "strain_l2_outside_core": 0.0,
            **compare(ref_sing, frames, ref_sing, frames, _cutoff())}
    rows.append(Row(f"{GROUP}.cells", ref_cells, ref_wall, 0.0, "eps_ff relative L2", errs, reference=True,
                    note=f"reference: the finest grid, {frames} frames, LU"))
    return rows


def run_rtol(quick: bool) -> list[Row]:
    """AMG-CG tolerance against the direct LU solve of the same grid."""
    cells, frames = (40, 8) if quick else (160, 16)
    settings = (1e-2, 1e-4, 1e-6, 1e-8)
    lu, lu_setup = make_solver(cells, "lu", 1e-8)
    ref = solve_frames(lu, frames, setup_s=lu_setup)
    ref_sing, _ = analyse_frames(ref)
    rows = []
    amg, amg_setup = make_solver(cells, "amg", settings[0])     # one hierarchy serves every tolerance
    for rtol in settings:
        amg.rtol = rtol
        fr = solve_frames(amg, frames, setup_s=amg_setup)
        sing, _ = analyse_frames(fr)
        errs = _strain_errors(fr, ref, fr.xs)
        errs.update(compare(sing, frames, ref_sing, frames, _cutoff()))
        rows.append(Row(f"{GROUP}.rtol", rtol, fr.solve_s, errs["strain_l2"], "eps_ff relative L2", errs,
                        note=f"{cells} cells, {frames} frames, AMG-CG warm-started, {fr.iterations:.1f} "
                             f"iterations per frame; AMG setup {amg_setup:.2f} s not included"))
    errs = {"strain_l2": 0.0, "strain_l2_outside_core": 0.0,
            **compare(ref_sing, frames, ref_sing, frames, _cutoff())}
    rows.append(Row(f"{GROUP}.rtol", 0.0, ref.solve_s, 0.0, "eps_ff relative L2", errs, reference=True,
                    note=f"reference: direct sparse LU (rtol -> 0), {cells} cells, {frames} frames; its "
                         f"factorization {lu_setup:.2f} s not included"))
    return rows


def run_frames(quick: bool) -> list[Row]:
    """Frames per period against the finest sampling (same grid, same LU factors)."""
    cells, settings, ref_frames = (40, (4, 8), 16) if quick else (160, (8, 16, 32, 64), 128)
    solver, setup_s = make_solver(cells, "lu", 1e-8)
    out = {}
    for F in settings + (ref_frames,):
        fr = solve_frames(solver, F, setup_s=setup_s)
        sing, an_s = analyse_frames(fr)
        out[F] = (sing, fr.solve_s + an_s)
    ref_sing, ref_wall = out[ref_frames]
    rows = []
    for F in settings:
        sing, wall = out[F]
        errs = compare(sing, F, ref_sing, ref_frames, _cutoff())
        rows.append(Row(f"{GROUP}.frames", F, wall, errs["position_lambda_s"],
                        "singularity position / lambda_s", errs,
                        note=f"{cells} cells, LU (factorization {setup_s:.2f} s shared, not included); "
                             f"compared at the setting's frame times"))
    errs = compare(ref_sing, ref_frames, ref_sing, ref_frames, _cutoff())
    rows.append(Row(f"{GROUP}.frames", ref_frames, ref_wall, 0.0, "singularity position / lambda_s", errs,
                    reference=True, note=f"reference: {ref_frames} frames per period, {cells} cells"))
    return rows


KNOBS = [
    Knob("cells", GROUP, run_cells, reference="640 cells per side (quick: 160)"),
    Knob("rtol", GROUP, run_rtol, reference="direct LU of the same grid (rtol -> 0)"),
    Knob("frames", GROUP, run_frames, reference="128 frames per period (quick: 16)"),
]
