"""Line-integral singularities, contour tips, classification and pairing on analytic fields."""
import numpy as np
import pytest

from emtaichi.analysis.phase import hilbert_phase
from emtaichi.analysis.singularities import (
    circle_score, classify, find_singularities, find_tips, masked_counts, normalise_amplitude, pair,
    precision_recall, seed_score, sing_dtype)

# an asymmetric, non-square grid: x is the first axis (41 nodes), y the second (29 nodes)
XS = np.linspace(-2.0, 2.0, 41)       # dx = 0.1
YS = np.linspace(-1.0, 1.8, 29)       # dy = 0.1
X, Y = np.meshgrid(XS, YS, indexing="ij")
X0, Y0 = 0.537, -0.213                 # off-centre, off the nodes
NT = 16
T = np.arange(NT)
W = 2 * np.pi / NT


def vortex_phase(x0=X0, y0=Y0, sign=1):
    """phase of exp(i(sign * atan2(y - y0, x - x0) - w t)), shape [t, x, y]."""
    th = np.arctan2(Y - y0, X - x0)
    return np.angle(np.exp(1j * (sign * th[None] - W * T[:, None, None])))


def test_rotating_vortex_one_per_frame_charge_and_position():
    s = find_singularities(vortex_phase(), coords=(XS, YS))
    assert np.array_equal(s["frame"], T)  # exactly one per frame
    # docs/model.md, section 7: phase increasing counter-clockwise in (x, y), x the first axis -> +1
    assert np.all(s["charge"] == 1)
    # within half a cell of (x0, y0) (the brief's tolerance); the bilinear zero of exp(i phi) does better
    assert np.all(np.abs(s["x"] - X0) < 0.05) and np.all(np.abs(s["y"] - Y0) < 0.05)
    assert np.all(np.hypot(s["x"] - X0, s["y"] - Y0) < 0.02)


def test_axis_order_and_orientation_on_asymmetric_grid():
    # clockwise phase -> charge -1, and transposing x and y (a reflection) flips the charge and swaps
    # the coordinates: guards against an [t, y, x] mix-up
    s = find_singularities(vortex_phase(sign=-1), coords=(XS, YS))
    assert np.all(s["charge"] == -1)
    ph_t = np.swapaxes(vortex_phase(), 1, 2)        # now indexed [t, y, x]
    st = find_singularities(ph_t, coords=(YS, XS))
    assert np.all(st["charge"] == -1)
    assert np.allclose(st["x"], Y0, atol=0.02) and np.allclose(st["y"], X0, atol=0.02)


def test_linear_vortex_position_is_exact():
    # a vortex at a plaquette centre: the four corner phasors are symmetric about it, so the zero of
    # their bilinear interpolant is exactly the centre (to rounding)
    x0, y0 = 0.55, -0.25      # the centre of a plaquette
    s = find_singularities(vortex_phase(x0, y0), coords=(XS, YS))
    assert np.allclose(s["x"], x0, atol=1e-9) and np.allclose(s["y"], y0, atol=1e-9)


def test_vortex_pair_of_opposite_charges():
    th1 = np.arctan2(Y - 0.3, X + 1.0)
    th2 = np.arctan2(Y - 0.3, X - 1.0)
    ph = np.angle(np.exp(1j * ((th1 - th2)[None] - W * T[:, None, None])))
    s = find_singularities(ph, coords=(XS, YS))
    assert np.array_equal(np.bincount(s["frame"]), np.full(NT, 2))
    for f in range(NT):
        r = s[s["frame"] == f]
        plus, minus = r[r["charge"] == 1], r[r["charge"] == -1]
        assert plus.size == 1 and minus.size == 1
        assert abs(plus["x"][0] + 1.0) < 0.05 and abs(minus["x"][0] - 1.0) < 0.05
        assert abs(plus["y"][0] - 0.3) < 0.05 and abs(minus["y"][0] - 0.3) < 0.05


def test_hilbert_of_rotating_wave_gives_the_vortex():
    # s = cos(w t - atan2): Hilbert phase = w t - theta... for s = cos(theta + w t) the Hilbert phase is
    # theta + w t, increasing counter-clockwise: charge +1; 16 frames = one exact period
    th = np.arctan2(Y - Y0, X - X0)
    sig = np.cos(th[None] + W * T[:, None, None])
    ph, amp = hilbert_phase(sig)
    s = find_singularities(ph, amp, coords=(XS, YS))
    assert np.array_equal(s["frame"], T) and np.all(s["charge"] == 1)
    assert np.all(np.hypot(s["x"] - X0, s["y"] - Y0) < 0.05)


def test_zero_and_below_floor_amplitude_gives_none():
    ph, amp = hilbert_phase(np.zeros((NT, XS.size, YS.size)))
    assert find_singularities(ph, amp, coords=(XS, YS)).size == 0
    rng = np.random.default_rng(0)
    noise = 1e-9 * rng.normal(size=(NT, XS.size, YS.size))
    ph, amp = hilbert_phase(noise)
    assert find_singularities(ph, amp, coords=(XS, YS)).size > 0   # noise has random windings...
    assert find_singularities(ph, amp, coords=(XS, YS), abs_floor=1e-6).size == 0  # ...all below floor


def test_relative_floor_masks_and_reports():
    # a vortex whose amplitude is 1e-4 of the frame max in a disc around it is masked, and counted
    th = np.arctan2(Y - Y0, X - X0)
    r = np.hypot(X - X0, Y - Y0)
    a = np.where(r < 0.3, 1e-4, 1.0)
    sig = a[None] * np.cos(th[None] + W * T[:, None, None])
    ph, amp = hilbert_phase(sig)
    assert find_singularities(ph, amp, coords=(XS, YS), floor=1e-3).size == 0
    assert np.all(masked_counts(ph, amp, floor=1e-3) == 1)
    assert find_singularities(ph, amp, coords=(XS, YS), floor=1e-5).size == NT


def test_three_d_per_slice():
    ph = np.repeat(vortex_phase()[..., None], 3, axis=3)
    zs = np.array([0.0, 0.5, 1.0])
    s = find_singularities(ph, np.ones_like(ph), coords=(XS, YS, zs))
    assert s.dtype == sing_dtype(True)
    assert s.size == 3 * NT and set(np.unique(s["z"])) == set(zs)
    assert np.all(s["charge"] == 1) and np.allclose(s["x"], X0, atol=0.02)


def test_contour_tips_agree_with_line_integral_on_pinwheel():
    # rotating pinwheel with an amplitude growing away from the core (like a real rotor)
    th = np.arctan2(Y - Y0, X - X0)
    r = np.hypot(X - X0, Y - Y0)
    t = np.arange(32)
    sig = np.tanh(r / 0.4)[None] * np.cos(th[None] + 2 * np.pi * t[:, None, None] / 32) + 0.3
    ph, amp = hilbert_phase(sig)
    s = find_singularities(ph, amp, coords=(XS, YS))
    tips = find_tips(sig, coords=(XS, YS), times=t)
    assert np.array_equal(s["frame"], t) and np.array_equal(tips["frame"], t)
    # the same charge convention and positions within one cell (0.1)
    assert np.all(tips["charge"] == s["charge"])
    assert np.all(np.hypot(tips["x"] - s["x"], tips["y"] - s["y"]) < 0.1)


def test_scores_seed_scales_with_dx_circle_does_not():
    # amplitude growing linearly from a zero at the origin (a paired singularity's neighbourhood)
    res = []
    for n in (41, 81):
        xs = np.linspace(-1, 1, n)
        xx, yy = np.meshgrid(xs, xs, indexing="ij")
        amp = np.hypot(xx - 0.013, yy + 0.007)[None]
        sing = np.zeros(1, dtype=sing_dtype())
        sing["x"], sing["y"] = 0.013, -0.007
        an = normalise_amplitude(amp)
        res.append((seed_score(sing, an, (xs, xs))[0], circle_score(sing, an, (xs, xs), 0.2)[0]))
    (s1, c1), (s2, c2) = res
    # corners ~dx/sqrt(2) away: the seed's sum halves with dx (within 15 %: off-centre position)
    assert 0.4 < s2 / s1 < 0.6
    # the circle score is r / max(A) = 0.2 / sqrt(2) up to the bilinear error (< 1 %)
    assert c1 == pytest.approx(0.2 / np.hypot(1.013, 1.007), rel=0.01)
    assert c2 == pytest.approx(c1, rel=0.01)


def test_pairing_and_precision_recall():
    mech = np.zeros(4, dtype=sing_dtype())
    mech["frame"] = [0, 0, 1, 1]
    mech["x"] = [0.0, 1.0, 0.05, 2.0]
    elec = np.zeros(2, dtype=sing_dtype())
    elec["frame"] = [0, 1]
    elec["x"] = [0.02, 0.0]
    truth = pair(mech, elec, 0.1)
    assert truth.tolist() == [True, False, True, False]
    pr = precision_recall([True, True, False, False], truth)
    assert pr["precision"] == 0.5 and pr["recall"] == 0.5
    c = classify(mech, np.ones((2, 3, 3)), (np.arange(3.0), np.arange(3.0)), radius=0.5, elec=elec,
                 distance=0.1)
    assert c["paired"].tolist() == truth.tolist() and np.allclose(c["score"], 4.0)


def test_tips_at_the_temporal_mean_level_follow_the_hilbert_core():
    # a pinwheel riding on a spatially varying baseline (0.5 x): the seed's frame level s_c (mean of
    # the frame's min and max) cuts the baseline elsewhere and moves the tip, the temporal-mean level
    # (the Hilbert reference) does not
    th = np.arctan2(Y - Y0, X - X0)
    r = np.hypot(X - X0, Y - Y0)
    t = np.arange(32)
    sig = np.tanh(r / 0.4)[None] * np.cos(th[None] + 2 * np.pi * t[:, None, None] / 32) + 0.5 * X[None]
    ph, amp = hilbert_phase(sig)
    s = find_singularities(ph, amp, coords=(XS, YS))
    tips = find_tips(sig, coords=(XS, YS), times=t, level="mean")
    assert np.array_equal(tips["frame"], t)
    assert np.all(np.hypot(tips["x"] - s["x"], tips["y"] - s["y"]) < 0.1)
    with pytest.raises(ValueError, match="level"):
        find_tips(sig, coords=(XS, YS), level="median")
