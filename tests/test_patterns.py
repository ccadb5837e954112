"""Analytic Ta patterns (docs/model.md, section 3): shape, range, periodicity, motion, anisotropy."""

import math

import numpy as np
import pytest

from emtaichi.plane2d import patterns
from emtaichi.core.fibers import Fibers


def grid(n=96, L=3.0):
    x = patterns.cell_centres(n, L)
    return np.meshgrid(x, x, indexing="ij")


def test_cell_centres():
    x = patterns.cell_centres(4, 2.0)
    np.testing.assert_allclose(x, [-0.75, -0.25, 0.25, 0.75])


@pytest.mark.parametrize("pattern", patterns.PATTERNS)
@pytest.mark.parametrize("fibers", [None, "x", "30"])
def test_range_and_period(pattern, fibers):
    X, Y = grid()
    Ta0 = patterns.Ta(X, Y, 0.0, pattern, fibers)
    Ta1 = patterns.Ta(X, Y, 1.0, pattern, fibers)
    # arms are lambda_s = 1 apart with sigma = 0.15: neighbouring tails overlap by exp(-44) ~ 1e-19
    assert Ta0.min() >= 0.0 and Ta0.max() <= 0.15 * (1 + 1e-12)
    # some cell centre lies within h/2 = 0.016 of a crest: exp(-(0.016/0.15)^2) = 0.989
    assert Ta0.max() > 0.148
    # one exact period: frame t = T equals frame t = 0 (the Hilbert transform sees one period)
    np.testing.assert_allclose(Ta1, Ta0, atol=1e-12)


def test_target_rings_move_outward_at_lambda_per_period():
    for t in (0.0, 0.25, 0.6):
        for k in range(3):
            r = t + k
            assert patterns.target(r, 0.0, t) == pytest.approx(0.15, rel=1e-12)
            assert patterns.target(0.0, -r, t) == pytest.approx(0.15, rel=1e-12)   # radial symmetry
        assert patterns.target(t + 0.5, 0.0, t) < 1e-5


def test_plane_wave_fronts_and_x_independence():
    X, Y = grid()
    Ta = patterns.Ta(X, Y, 0.3, "plane", None, L=3.0)
    np.testing.assert_allclose(Ta, Ta[:1, :].repeat(Ta.shape[0], 0), atol=0)
    for k in range(3):
        y = -1.5 + 0.3 + k
        assert patterns.plane_wave(0.0, y, 0.3, L=3.0) == pytest.approx(0.15, rel=1e-12)


def test_spiral_arms_and_motion():
    # arms at r_i = theta / 2pi + i with theta = (-phi + 2 pi t) mod 2 pi
    t = 0.2
    phi = -1.0
    theta = (-phi + 2 * math.pi * t) % (2 * math.pi)
    for i in range(3):
        r = theta / (2 * math.pi) + i
        assert patterns.spiral(r * math.cos(phi), r * math.sin(phi), t) == pytest.approx(0.15, rel=1e-9)
    # along a fixed ray the crest moves outward at lambda_s per period: sampled from the pattern
    # itself, the crest nearest r = 1.3 is 0.05 lambda_s further out 0.05 periods later
    rr = np.linspace(1.0, 1.6, 60001)
    crest_r = [rr[np.argmax(patterns.spiral(rr * math.cos(phi), rr * math.sin(phi), tt))]
               for tt in (0.2, 0.25)]
    assert crest_r[1] - crest_r[0] == pytest.approx(0.05, abs=1e-4)
    # the pattern turns with +phi in the (x, y) plane (y up): the crest on a circle advances by
    # 2 pi dt. (The paper calls this clockwise, drawn with y down; docs/model.md, section 3.)
    ph = np.linspace(-math.pi, math.pi, 7201)[:-1]
    crest = [ph[np.argmax(patterns.spiral(1.3 * np.cos(ph), 1.3 * np.sin(ph), tt))] for tt in (0.0, 0.05)]
    assert (crest[1] - crest[0]) == pytest.approx(2 * math.pi * 0.05, abs=2e-3)


def test_anisotropy_fibers_x_is_x_over_sqrt5():
    X, Y = grid()
    for pattern in ("spiral", "target"):
        aniso = patterns.Ta(X, Y, 0.37, pattern, Fibers.uniform(0.0))
        iso = patterns.Ta(X / math.sqrt(5), Y, 0.37, pattern, None)
        np.testing.assert_allclose(aniso, iso, atol=1e-14)
    # a plane wave along y with fibers along x travels across the fibers: unchanged
    np.testing.assert_allclose(patterns.Ta(X, Y, 0.37, "plane", "x"), patterns.Ta(X, Y, 0.37, "plane"),
                               atol=0)


def test_anisotropy_general_angle_stretches_along_the_fiber():
    # target rings become ellipses whose long axis (sqrt(5) times the short one) is the fiber
    a = math.radians(30)
    f = np.array([math.cos(a), math.sin(a)])
    fp = np.array([-math.sin(a), math.cos(a)])
    for rad in (0.5, 1.2):
        along = patterns.Ta(*(math.sqrt(5) * rad * f), 0.0, "target", Fibers.uniform(a))
        across = patterns.Ta(*(rad * fp), 0.0, "target", Fibers.uniform(a))
        ring = patterns.target(rad, 0.0, 0.0)
        assert along == pytest.approx(ring, rel=1e-12) and across == pytest.approx(ring, rel=1e-12)
    # plane wave with fibers along y (its direction of travel): wavelength sqrt(5) lambda_s
    w = math.sqrt(5)
    assert patterns.Ta(0.0, -1.5 + 0.3 * w, 0.3, "plane", "y") == pytest.approx(0.15, rel=1e-12)


def test_bad_pattern_and_rotating_fibers_refused():
    with pytest.raises(ValueError, match="pattern must be one of"):
        patterns.Ta(0.0, 0.0, 0.0, "scroll")
    with pytest.raises(ValueError, match="rotating"):
        patterns.Ta(0.0, 0.0, 0.0, "spiral", "rotating")


def test_spiral_continuous_across_theta_wrap():
    # just above and below the positive x axis near the centre theta jumps by 2 pi; Ta must not
    for r in (0.05, 0.2, 0.4, 1.1):
        above = patterns.spiral(r, 1e-9, 0.0)
        below = patterns.spiral(r, -1e-9, 0.0)
        assert above == pytest.approx(below, abs=1e-8)
