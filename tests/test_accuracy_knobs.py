"""The 2D-solver and excitation knobs of the accuracy/cost study (emtaichi.accuracy.solver2d, .excitation).

Every knob runs once, quick, for the whole module (about 15 s together); the tests check the physics
the rows must show (the row contract, every knob's settings once with one reference, is
tests/test_accuracy_cost.py's, on the whole study): the 2D strain converges at the Q1 scheme's second order,
the conduction velocity at second order in dx (dt ~ dx^2) and first order in dt, the along/across speed
ratio tends to sqrt(D_par / D_perp) = sqrt 5, and f32 and the h(U) table change the activation times by
far less than a time step.
"""

import math

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest

from emtaichi import accuracy
from emtaichi.accuracy import excitation, solver2d


@pytest.fixture(scope="module")
def rows():
    import taichi as ti

    accuracy.set_initialiser(_init_taichi)     # the fixtures' initialisation
    try:
        out = {k.key: k.run(True) for k in solver2d.KNOBS + excitation.KNOBS}
    finally:
        accuracy.set_initialiser(None)
        ti.reset()
    return out


def _by_value(rs):
    return {r.value: r for r in rs if not r.reference}


def test_2d_strain_converges_at_second_order(rows):
    """Q1 strains at cell centres converge as h^2 (docs/eigenstrain2d.md). Against the finest grid
    h_f = h / 4 (here 32, 64 against 128 cells) e(h) = C h_f^p (4^p - 1) and e(h/2) = C h_f^p (2^p - 1),
    so e(h) / e(h/2) = 2^p + 1 and p = log2(ratio - 1), whatever the reference's own error. Measured
    outside the spiral's core (the pattern's centre is a bounded point discontinuity of Ta, an O(h) part
    of the global norm that shows only on fine grids). The band 1.7 - 2.3 admits the pre-asymptotic
    terms at 32 cells (sigma = 1.6 cells); order 1 gives 1.0. The global error must shrink too."""
    by = _by_value(rows["solver2d.cells"])
    e32, e64 = (by[n].errors["strain_l2_outside_core"] for n in (32, 64))
    p = math.log2(e32 / e64 - 1.0)
    assert 1.7 < p < 2.3, (e32, e64, p)
    assert by[32].errors["strain_l2"] > by[64].errors["strain_l2"] > 0.0


def test_2d_amg_error_follows_the_tolerance(rows):
    """The AMG-CG solution approaches the direct solve as rtol falls: the strain error shrinks with the
    residual and at rtol 1e-8 is below 1e-6 (the strain error is bounded by the condition number times
    the residual; the CG iterates converge in energy norm much faster than that bound)."""
    by = _by_value(rows["solver2d.rtol"])
    errs = [by[t].errors["strain_l2"] for t in (1e-2, 1e-4, 1e-6, 1e-8)]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-6, errs


def test_cv_converges_at_second_order_in_dx(rows):
    """With dt ~ dx^2 both the 3-point stencil's and forward Euler's errors are O(dx^2): successive
    differences of the along-fiber CV at 0.4, 0.2, 0.1 mm shrink by 4 (2^2). The errors are relative to
    one reference, so their differences do not depend on it. Band 3 - 6 (observed order 1.6 - 2.6):
    at 0.4 mm the front spans two cells and the next terms of the expansion are tens of percent."""
    by = _by_value(rows["excitation.dx"])
    e = {d: by[d].errors["cv_along"] for d in (0.4, 0.2, 0.1)}
    ratio = (e[0.2] - e[0.4]) / (e[0.1] - e[0.2])
    assert 3.0 < ratio < 6.0, (e, ratio)


def test_cv_ratio_tends_to_sqrt5(rows):
    """Continuum CV scales as sqrt(D), so along/across -> sqrt(D_par / D_perp) = sqrt 5 as dx -> 0: the
    ratio's error falls monotonically with dx, is under 3 % at 0.1 mm, and the Richardson limit of the
    two CVs is within 1.5 % of sqrt 5 (the quick cables fit the CV over only 1.2 - 2.4 mm of the front,
    a bias of about 1 % across; the default's 8.4 / 4.8 mm cables give 3e-6)."""
    rs = rows["excitation.dx"]
    by = _by_value(rs)
    errs = [abs(by[d].errors["cv_ratio"]) for d in (0.4, 0.3, 0.2, 0.1)]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 0.03, errs
    ref = next(r for r in rs if r.reference)
    assert abs(ref.errors["cv_ratio"]) < 0.015, ref.errors


def test_cv_first_order_in_dt(rows):
    """Forward Euler: at dx 0.3 mm the CV's successive differences at dt 0.1, 0.05, 0.025 ms shrink by
    2 (order 1; band 1.6 - 2.5, order 0.7 - 1.3)."""
    by = _by_value(rows["excitation.dt"])
    e = {dt: by[dt].errors["cv_along"] for dt in (0.1, 0.05, 0.025)}
    ratio = (e[0.05] - e[0.1]) / (e[0.025] - e[0.05])
    assert 1.6 < ratio < 2.5, (e, ratio)


def test_f32_and_h_table_move_activation_by_far_less_than_a_step(rows):
    """f32 round-off (6e-8 relative per step) and the h table (interpolation error below 2e-6 of max h)
    perturb the front by far less than the activation map resolves: every node's activation time agrees
    with f64 / the exact h within dt / 100 = 2 us (dt = 0.2 ms)."""
    for key in ("excitation.precision", "excitation.h_table"):
        (r,) = [r for r in rows[key] if not r.reference]
        assert r.errors["act_max_ms"] < 0.002, (key, r.errors)
        assert np.isfinite(r.errors["act_l2"]) and r.errors["act_l2"] < 1e-5, (key, r.errors)
