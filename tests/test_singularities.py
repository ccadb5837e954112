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
    # a circular vortex from its phases alone: the four phases fix it exactly (to round-off)
    assert np.all(np.hypot(s["x"] - X0, s["y"] - Y0) < 1e-12)


def test_axis_order_and_orientation_on_asymmetric_grid():
    # clockwise phase -> charge -1, and transposing x and y (a reflection) flips the charge and swaps
    # the coordinates: guards against an [t, y, x] mix-up
    s = find_singularities(vortex_phase(sign=-1), coords=(XS, YS))
    assert np.all(s["charge"] == -1)
    ph_t = np.swapaxes(vortex_phase(), 1, 2)        # now indexed [t, y, x]
    st = find_singularities(ph_t, coords=(YS, XS))
    assert np.all(st["charge"] == -1)
    assert np.allclose(st["x"], Y0, atol=0.02) and np.allclose(st["y"], X0, atol=0.02)


# ----------------------------------------------------------------------- positions inside the plaquette
# A 6 x 6 grid of unit cells, the vortex in plaquette (2, 2) at every one of 25 x 25 sub-cell positions
# (cell centres of a 25 x 25 subdivision, so none on an edge), one position per frame.
_N_SUB = 25
_G = np.arange(6.0)
_SUB = 2.0 + (np.arange(_N_SUB) + 0.5) / _N_SUB
_U0, _V0 = (a.ravel() for a in np.meshgrid(_SUB, _SUB, indexing="ij"))
_GX, _GY = np.meshgrid(_G, _G, indexing="ij")
_W = (_GX[None] - _U0[:, None, None]) + 1j * (_GY[None] - _V0[:, None, None])   # [frame, x, y]


def _scan_errors(z, amplitude=True, coords=(_G, _G)):
    """Position errors (coordinate units) of the scan's singularities, one per frame, from a complex
    field z [frame, x, y] with its zero at (_U0, _V0) * spacing."""
    s = find_singularities(np.angle(z), np.abs(z) if amplitude else None, coords=coords)
    assert np.array_equal(s["frame"], np.arange(_U0.size))     # one per frame, in the right plaquette
    hx, hy = coords[0][1] - coords[0][0], coords[1][1] - coords[1][0]
    return np.hypot(s["x"] - _U0 * hx, s["y"] - _V0 * hy), s


def test_linear_vortex_subcell_scan_is_exact():
    # the complex signal's bilinear zero is exact for any linear field: the circular vortex, an
    # anisotropic one (z = a dx + b dy), and on a non-square grid (dy = 0.6 dx)
    err, s = _scan_errors(_W)
    assert err.max() < 1e-12 and np.all(s["charge"] == 1)
    dx, dy = np.real(_W), np.imag(_W)
    err, s = _scan_errors((0.7 - 0.2j) * dx + (0.9 + 1.6j) * dy)
    assert err.max() < 1e-12 and np.all(s["charge"] == 1)
    err, _ = _scan_errors(np.conj(_W))                                   # charge -1
    assert err.max() < 1e-12
    xs, ys = 0.1 * _G, 0.06 * _G
    zr = (xs[:, None] - 0.1 * _U0[:, None, None]) + 1j * (ys[None, :] - 0.06 * _V0[:, None, None])
    err, _ = _scan_errors(zr, coords=(xs, ys))
    assert err.max() < 1e-13


def test_phase_only_subcell_scan_of_a_circular_vortex_is_exact():
    # four phases fix a circular vortex's three unknowns (angle, x0, y0): exact without the amplitude,
    # where the zero of the unit phasors errs by up to 0.46 cells
    err, _ = _scan_errors(_W, amplitude=False)
    assert err.max() < 1e-10
    unit, _ = _scan_errors(_W / np.abs(_W))          # the unit phasors as the complex signal
    assert unit.max() > 0.4


def test_vortex_with_curvature_within_its_taylor_bound():
    # z = w + a w^2 (cell units, w measured from the zero): the bilinear interpolant I errs by at most
    # (|z_xx| + |z_yy|) / 8 = |a| / 2 on a unit cell; at the estimate, |z| = |z - I| <= |a| / 2, and
    # |z(w)| = |w| |1 + a w| >= |w| (1 - sqrt(2) |a|) for |w| <= sqrt(2): error <= |a| / 2 / (1 - sqrt(2) |a|)
    for a in (0.05 * np.exp(0.7j), 0.15 * np.exp(-2.1j)):
        bound = abs(a) / 2 / (1 - np.sqrt(2) * abs(a))
        err, _ = _scan_errors(_W + a * _W ** 2)
        assert err.max() <= bound
        # the bound is not loose by orders of magnitude: the error is of the Taylor term's size
        assert err.max() > 0.05 * bound


def test_moving_vortex_tracked_along_a_straight_line():
    # a vortex moving at constant velocity (0.37, -0.23) cells per frame across 40 frames and many
    # plaquettes, found frame by frame and tracked: its positions lie on the straight line exactly
    from emtaichi.analysis.tracks import track_points

    g = np.arange(20.0)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    t = np.arange(40.0)
    x0, y0 = 2.3 + 0.37 * t, 15.1 - 0.23 * t
    z = (gx[None] - x0[:, None, None]) + 1j * (gy[None] - y0[:, None, None])
    z = z * np.exp(-0.9j * t)[:, None, None]                        # the phase rotates too
    s = find_singularities(np.angle(z), np.abs(z), coords=(g, g))
    track_of, tracks = track_points(s, n_frames=t.size, max_step=1.0, max_gap=1)
    assert tracks.size == 1 and np.array_equal(s["frame"], np.arange(t.size))
    for col, truth in (("x", x0), ("y", y0)):
        coef, res, *_ = np.polyfit(s["frame"].astype(float), s[col], 1, full=True)
        assert np.sqrt(res[0] / t.size) < 1e-12                     # rms residual from a straight line
        assert coef[0] == pytest.approx(truth[1] - truth[0], abs=1e-12)


def test_analytic_signal_of_a_linear_rotor_gives_its_exact_core():
    # s = Re(w exp(i W t)) over whole periods: the FFT analytic signal is w exp(i W t) itself, a linear
    # field with its zero at the core, so the 2D scenes' estimator (analytic signal) is exact there
    w = (X - X0) + 1j * (Y - Y0)
    sig = np.real(w[None] * np.exp(1j * W * T)[:, None, None])
    ph, amp = hilbert_phase(sig)
    s = find_singularities(ph, amp, coords=(XS, YS))
    assert np.array_equal(s["frame"], T) and np.all(s["charge"] == 1)
    assert np.all(np.hypot(s["x"] - X0, s["y"] - Y0) < 1e-9)


def test_nan_corners_are_masked_not_singular():
    # a NaN sample (a dropped pixel, off a user's tissue) leaves its plaquettes' windings undefined: the
    # vortex in a plaquette with a NaN corner is neither reported nor counted (without the guard the
    # NaN winding cast to int8 is arbitrary); elsewhere nothing changes
    ph = vortex_phase()
    amp = np.abs((X - X0) + 1j * (Y - Y0))[None] * np.ones_like(ph)
    i, j = int(np.searchsorted(XS, X0)), int(np.searchsorted(YS, Y0))   # the core plaquette's far corner
    ph[:, i, j] = np.nan
    s, nmask = find_singularities(ph, amp, coords=(XS, YS), return_masked=True)
    assert s.size == 0 and np.all(nmask == 0)
    amp[:, 0, 0] = np.nan                                # a NaN amplitude far off masks only itself
    ph2 = vortex_phase()
    s2 = find_singularities(ph2, amp, coords=(XS, YS))
    assert np.array_equal(s2["frame"], T) and np.all(np.hypot(s2["x"] - X0, s2["y"] - Y0) < 1e-12)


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
