"""The classifier treats fibers along y as it treats fibers along x.

The slab with rotating fibers classifies its top surface (fibers y) worse than its bottom (fibers x);
docs/analysis.md ("The slab's classifier, surface by surface") traces that to the scroll's geometry on
the top, not to the classifier. This file rules out the other reading, that the pipeline (the 2D solve,
the Hilbert phase, the singularities, both scores, the pairing) is not symmetric in x and y: on a square
free tissue the anisotropic spiral with fibers y is exactly the spiral with fibers x turned by 90 degrees,
so every singularity, charge, score and class must turn with it. A swap of axes in the fiber strain, the
bilinear interpolation or the plaquette corners breaks the rotation.
"""
import numpy as np
import pytest

from emtaichi.analysis.phase import analytic_signal
from emtaichi.analysis.singularities import (ABS_FLOOR_REL, DEFAULT_RADIUS, classify,
                                             find_singularities, precision_recall)
from emtaichi.core.fibers import Fibers
from emtaichi.plane2d import patterns
from emtaichi.plane2d.eigenstrain import PlaneStressSolver

CELLS, FRAMES, L = 64, 16, 3.0        # the 2D scenes' quick preset (tests/test_scenes2d_analysis.py)
AMPLITUDE = 0.15                       # patterns.Ta's default peak
PAIR_DISTANCE = 0.3                    # the 2D scenes' pairing distance, 2 sigma_s (docs/analysis.md)


def _classified(fibers):
    fib = Fibers.parse(fibers)
    xs = patterns.cell_centres(CELLS, L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    solver = PlaneStressSolver(CELLS, L, 0.4, fib, "free", "lu", 1e-10)
    Ta = np.stack([patterns.Ta(X, Y, f / FRAMES, "spiral", fib, L=L) for f in range(FRAMES)])
    strain = np.stack([solver.fiber_strain(solver.solve(t)) for t in Ta])
    abs_floor = ABS_FLOOR_REL * AMPLITUDE
    zm, ze = analytic_signal(strain), analytic_signal(Ta)
    mech = find_singularities(np.angle(zm), np.abs(zm), (xs, xs), abs_floor=abs_floor)
    elec = find_singularities(np.angle(ze), np.abs(ze), (xs, xs), abs_floor=abs_floor)
    return classify(mech, np.abs(zm), (xs, xs), radius=DEFAULT_RADIUS, elec=elec, distance=PAIR_DISTANCE)


@pytest.fixture(scope="module")
def both():
    return _classified("x"), _classified("y")


def test_fibers_y_keep_the_seeds_classes(both):
    _, cy = both
    # the seed's anisotropic spiral: one paired singularity at the core and unpaired ones in
    # opposite-charge pairs beside it, in every frame
    per_frame = np.bincount(cy["frame"], minlength=FRAMES)
    paired = np.bincount(cy["frame"][cy["paired"]], minlength=FRAMES)
    assert np.all(paired == 1)
    assert np.all(per_frame >= 3)
    core = cy[cy["paired"]]
    assert np.all(np.hypot(core["x"], core["y"]) < 0.1)   # within 2 cells (L / 64 = 0.047) of the centre
    pr = precision_recall(cy["pred_r"], cy["paired"])
    assert pr["precision"] == 1.0 and pr["recall"] == 1.0


def test_fibers_y_are_fibers_x_turned_by_90_degrees(both):
    cx, cy = both
    # Ta_y(x, y) = Ta_x(y, -x) (patterns.Ta's rotated coordinates), so a singularity of the fibers-x
    # tissue at (a, b) sits at (-b, a) with fibers y, with the same charge (a rotation keeps orientation)
    assert cx.size == cy.size
    rx = np.zeros_like(cx)
    rx[:] = cx
    rx["x"], rx["y"] = -cx["y"], cx["x"]
    kx = np.lexsort((np.round(rx["y"], 6), np.round(rx["x"], 6), rx["frame"]))
    ky = np.lexsort((np.round(cy["y"], 6), np.round(cy["x"], 6), cy["frame"]))
    a, b = rx[kx], cy[ky]
    assert np.array_equal(a["frame"], b["frame"])
    # the two LU solves differ by round-off (rtol 1e-10 on a strain of 1e-2): positions and scores
    # agree far below 1e-6 (lambda_s; the cell is 0.047)
    np.testing.assert_allclose(a["x"], b["x"], atol=1e-6)
    np.testing.assert_allclose(a["y"], b["y"], atol=1e-6)
    assert np.array_equal(a["charge"], b["charge"])
    assert np.array_equal(a["paired"], b["paired"])
    np.testing.assert_allclose(a["score_r"], b["score_r"], atol=1e-6)
    np.testing.assert_allclose(a["score"], b["score"], atol=1e-6)
    assert np.array_equal(a["pred_r"], b["pred_r"]) and np.array_equal(a["pred_seed"], b["pred_seed"])
