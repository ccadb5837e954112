"""Activation, APD and conduction-velocity maps (emtaichi.analysis.activation).

References: a synthetic plane wave of known speed and direction (its activation map is linear, so the
local fit is exact up to the interpolation between frames); the same wave with noise; a target wave,
whose speed is known away from its centre; action potentials of known duration; and the 1D Karma cable,
whose conduction velocity and APD the excitation measures itself at every time step
(``track_activation``), against the maps from its frames.
"""
import numpy as np
import pytest

from emtaichi.analysis.activation import (activation_maps, activation_times, conduction_velocity,
                                          repolarisation_times)
from emtaichi.core.config import ConfigError

H = 0.25e-3                       # m
XS = np.arange(40) * H
YS = np.arange(32) * H
C = 0.5                           # m/s
W = 0.4e-3                        # upstroke width (m): rise time W / C = 0.8 ms


T0 = 3e-3                         # the front reaches distance 0 at T0 (the movie starts at rest)


def _front(tt, dist, c=C):
    """A voltage front 0 -> 4 arriving at distance ``dist`` at T0 + dist / c (level 2 crossed then)."""
    return 2.0 * (1.0 + np.tanh((c * (tt[:, None, None] - T0) - dist[None]) / W))


def _plane(theta, frames_dt=0.2e-3, t_end=30e-3):
    tt = np.arange(0.0, t_end, frames_dt)
    X, Y = np.meshgrid(XS, YS, indexing="ij")
    dist = X * np.cos(theta) + Y * np.sin(theta)
    dist = dist - dist.min()                            # the first point reached at T0
    return _front(tt, dist), tt, T0 + dist / C


@pytest.mark.parametrize("theta", [0.0, 0.6, 2.0])
def test_plane_wave_speed_and_direction(theta):
    U, tt, exact = _plane(theta)
    ta = activation_times(U, tt, level=2.0)
    assert ta.shape == (1,) + U.shape[1:]
    # linear interpolation between frames of a tanh front: error below (frame interval)^2 curvature,
    # measured 1e-6 s here against frames of 2e-4 s
    np.testing.assert_allclose(ta[0], exact, atol=2e-3 * 0.2e-3 * 10)
    speed, vel = conduction_velocity(ta[0], (XS, YS), radius=2)
    inner = np.isfinite(speed)
    assert inner.mean() > 0.9                           # all but the corners of the block fit
    np.testing.assert_allclose(speed[inner], C, rtol=2e-3)
    ang = np.arctan2(vel[1][inner], vel[0][inner])
    np.testing.assert_allclose(np.angle(np.exp(1j * (ang - theta))), 0.0, atol=2e-3)


def test_plane_wave_with_noise_keeps_its_speed():
    """Noise of 5 % of the upstroke (0.2 on 0 to 4) moves single activation times by about
    0.2 / (4 / 0.8 ms) ~ 0.05 ms; the local fit over 5 x 5 samples averages it: the median speed
    stays within 2 %, and a refractory interval removes the noise's double crossings."""
    rng = np.random.default_rng(3)
    U, tt, _ = _plane(0.3)
    U = U + rng.normal(0.0, 0.2, U.shape)
    raw = activation_times(U, tt, level=2.0)
    assert raw.shape[0] > 1                             # noise crosses twice at some points
    ta = activation_times(U, tt, level=2.0, refractory=5e-3)
    assert ta.shape[0] == 1 and np.isfinite(ta[0]).all()
    speed, _ = conduction_velocity(ta[0], (XS, YS), radius=2)
    assert abs(np.nanmedian(speed) / C - 1.0) < 0.02


def test_target_wave_speed_away_from_its_centre():
    tt = np.arange(0.0, 40e-3, 0.2e-3)
    X, Y = np.meshgrid(XS, YS, indexing="ij")
    r = np.hypot(X - XS[5], Y - YS[16])
    U = _front(tt, r)
    ta = activation_times(U, tt, level=2.0)[0]
    speed, vel = conduction_velocity(ta, (XS, YS), radius=1)
    far = (r > 10 * H) & np.isfinite(speed)
    # the plane fit across curved isochrones overestimates |grad t| by O((radius h / r)^2): below 1 %
    np.testing.assert_allclose(speed[far], C, rtol=1e-2)
    radial = np.sum(np.stack(vel)[:, far] * np.stack([X - XS[5], Y - YS[16]])[:, far], axis=0) / r[far]
    np.testing.assert_allclose(radial, speed[far], rtol=1e-3)     # outward along the radius


def test_action_potential_duration_of_each_beat():
    """Beats at period 0.3 s, each lasting D = 0.2 s above the level: APD = D for each (the up and down
    edges are mirror images, so their interpolation errors cancel), two beats, none lost."""
    tt = np.arange(0.0, 0.7, 1e-3)
    D, P = 0.2, 0.3
    t0 = np.array([0.01, 0.02, 0.035])[:, None]          # three points, delayed
    u = sum(np.tanh((tt - t0 - k * P) / 2e-3) - np.tanh((tt - t0 - k * P - D) / 2e-3) for k in range(2))
    U = np.transpose(2.0 * u)[:, :, None]                # [t, 3, 1]
    m = activation_maps(U, tt, (np.arange(3.0), np.zeros(1)), level=2.0)
    assert m.n_beats == 2
    np.testing.assert_allclose(m.t_act[:, :, 0], (t0[:, 0][None] + np.array([[0.0], [P]])), atol=1e-6)
    np.testing.assert_allclose(m.apd, D, atol=1e-6)
    # a movie that ends during the second beat's plateau: its repolarisation is missing, not invented
    cut = tt < 0.5
    t_act = activation_times(U[cut], tt[cut], 2.0)
    t_rep = repolarisation_times(U[cut], tt[cut], t_act, 2.0)
    assert np.isfinite(t_rep[0]).all() and np.isnan(t_rep[1]).all()


def test_refusals():
    with pytest.raises(ConfigError, match="one value per frame"):
        activation_times(np.zeros((5, 3)), np.arange(4.0), 1.0)
    with pytest.raises(ConfigError, match="increase strictly"):
        activation_times(np.zeros((3, 3)), np.array([0.0, 1.0, 1.0]), 1.0)
    with pytest.raises(ConfigError, match="radius"):
        conduction_velocity(np.zeros((4, 4)), (np.arange(4.0), np.arange(4.0)), radius=0)


def test_the_cables_conduction_velocity_and_apd_from_its_frames(ti_f32):
    """The maps from the 1D cable's frames (every 1 ms) against what the excitation measures at every
    step: its conduction velocity (the least-squares slope of its per-step activation times over the
    middle half) within 1 %, and the APD at the probe (steps with U >= U_v) within one frame interval.
    The frames' linear interpolation errs by the same amount at every node (the pulse's shape is
    stationary), so the slope keeps well under that."""
    from emtaichi.experiments.cable import run_cable

    frames = []
    res = run_cable(cells=200, dx=0.3e-3, dt=0.2e-3, t_end=0.32, frame_every=5,
                    on_frame=lambda t, U, v, Ta: frames.append((t, np.array(U, dtype=np.float64))))
    tt = np.array([f[0] for f in frames])
    U = np.stack([f[1] for f in frames])
    x = res.x
    m = activation_maps(U, tt, (x,), level=1.0, radius=3)
    mid = (x > x[0] + 0.25 * (x[-1] - x[0])) & (x < x[0] + 0.75 * (x[-1] - x[0]))
    assert m.n_beats == 1
    assert abs(np.median(m.speed[0][mid]) / res.cv - 1.0) < 0.01, (np.median(m.speed[0][mid]), res.cv)
    assert abs(m.apd[0][res.probe] - res.apd) <= tt[1] - tt[0] + 1e-12, (m.apd[0][res.probe], res.apd)


def test_analyse_a_users_voltage_movie(tmp_path, capsys):
    """``emtaichi analyse movie.npy --activation LEVEL``: the maps in the record, the summary's median
    speed the plane wave's, a third figure row that ``emtaichi plot`` redraws pixel for pixel; an
    activation option without --activation is refused in one line before anything is written."""
    import json

    import h5py
    import matplotlib.image as mpimg

    from emtaichi.apps.analyse import main
    from emtaichi.apps.cli import main as cli_main

    U, tt, exact = _plane(0.6)
    np.save(tmp_path / "vm.npy", U)
    out = tmp_path / "o"
    assert main([str(tmp_path / "vm.npy"), "--dx", repr(H), "--dt", repr(float(tt[1] - tt[0])),
                 "--activation", "2", "--out", str(out), "--no-rerun", "--log-level", "WARNING"]) == 0
    report = capsys.readouterr().out
    assert "activation at 2: 1 beat(s)" in report
    s = json.loads((out / "vm_analysis.json").read_text())["activation"]
    assert abs(s["beats"][0]["cv_median"] / C - 1.0) < 2e-3 and s["cv_units"] == "m/s"
    with h5py.File(out / "vm_analysis.h5") as f:
        np.testing.assert_allclose(f["analysis/activation/t_act"][0], exact, atol=4e-6)
        assert f["analysis/activation/velocity"].shape == (1, XS.size, YS.size, 2)
        assert f["analysis/activation/speed"].attrs["units"] == "m/s"
    png = out / "vm_analysis.png"
    assert cli_main(["plot", str(out / "vm_analysis.h5"), "--out", str(tmp_path / "again.png")]) == 0
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "again.png"), mpimg.imread(png))
    assert mpimg.imread(png).shape[0] > 1.4 * mpimg.imread(png).shape[1] * 9 / 15   # three rows
    capsys.readouterr()
    assert main([str(tmp_path / "vm.npy"), "--cv-radius", "3", "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["emtaichi analyse: --cv-radius needs --activation LEVEL (the activation maps' level)"]
    assert not (tmp_path / "never").exists()


# ----------------------------------------------------------------------- beats as waves, hard cases
P_BEAT, D_AP = 12e-3, 6e-3          # pacing period and action potential duration (s)


def _paced(n_beats=3, blocked=None, tt=None):
    """Plane waves along x at period P_BEAT, each an action potential of duration D_AP (0 -> 4 -> 0),
    beat k reaching x at T0 + k P_BEAT + x / C; ``blocked`` (beat, mask): that beat skips those points."""
    tt = np.arange(0.0, T0 + n_beats * P_BEAT + XS[-1] / C + 2e-3, 0.1e-3) if tt is None else tt
    X, _ = np.meshgrid(XS, YS, indexing="ij")
    arrive = T0 + X / C
    U = np.zeros((tt.size,) + X.shape)
    exact = []
    for k in range(n_beats):
        s = (tt[:, None, None] - arrive[None] - k * P_BEAT) * C / W
        ap = (np.tanh(s) - np.tanh(s - D_AP * C / W)) * 2.0
        ex = arrive + k * P_BEAT
        if blocked is not None and blocked[0] == k:
            ap[:, blocked[1]] = 0.0
            ex = np.where(blocked[1], np.nan, ex)
        U += ap
        exact.append(ex)
    return U, tt, np.array(exact)


def test_a_missed_beat_keeps_the_later_beats_index():
    # a region the second wave does not reach (a block): its points have two activations, but the
    # third beat is still beat 3 there, and beat 2 is missing there, as the waves are
    X, Y = np.meshgrid(XS, YS, indexing="ij")
    block = (X > 20 * H) & (Y < 10 * H)
    U, tt, exact = _paced(blocked=(1, block))
    ta = activation_times(U, tt, level=2.0)
    assert ta.shape[0] == 3
    np.testing.assert_array_equal(np.isnan(ta), np.isnan(exact))
    # linear interpolation of the tanh upstroke between frames of 0.1 ms: (dt^2 / 8) max|U''| / U' =
    # dt^2 / 8 * (C / W) * 0.77 = 1.2e-6 s
    np.testing.assert_allclose(ta[np.isfinite(exact)], exact[np.isfinite(exact)], atol=1.5e-6)


def test_a_short_bump_is_not_a_beat():
    # 12 points cross the level for 0.3 ms between two beats (a sub-threshold bump at a wave's edge,
    # 1/20 of the APD): with the half-median-APD minimum it is no beat, the beats keep their maps
    U, tt, exact = _paced()
    bump = np.exp(-0.5 * ((tt - (T0 + P_BEAT - 1.5e-3)) / 0.15e-3) ** 2)   # at rest between beats 1 and 2
    U[:, 3:6, 7:11] += 2.5 * bump[:, None, None]
    ta = activation_times(U, tt, level=2.0)
    assert ta.shape[0] == 3
    np.testing.assert_allclose(ta, exact, atol=1.5e-6)
    assert activation_times(U, tt, level=2.0, min_apd=None).shape[0] == 4   # the bump, unfiltered


def test_a_nan_sample_is_skipped_not_read_as_no_crossing():
    # the frame right after each crossing is NaN at a quarter of the points: the crossing is still
    # found, interpolated between the finite samples two intervals apart: error below
    # (2 dt)^2 / 8 * (C / W) * 0.77 = 1.9e-5 s for frames of 0.2 ms (the tanh front's curvature)
    U, tt, exact = _plane(0.6)
    rng = np.random.default_rng(5)
    hole = rng.random(exact.shape) < 0.25
    k = np.searchsorted(tt, exact)                       # first frame at or past the crossing
    ii, jj = np.nonzero(hole)
    U[k[ii, jj], ii, jj] = np.nan
    ta = activation_times(U, tt, level=2.0)
    assert ta.shape[0] == 1 and np.isfinite(ta[0]).all()
    np.testing.assert_allclose(ta[0], exact, atol=1.9e-5)


def test_non_uniform_coordinates_give_the_exact_speed():
    # a plane activation map t = d / C sampled on a stretched grid: the local plane fit is exact on
    # any grid when each neighbour's own offset is used (with the mean spacing it errs by ~30 %)
    xs = H * (np.arange(40) + 0.45 * np.sin(np.arange(40) / 3.0))
    ys = H * (np.arange(32) ** 1.3)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    theta = 0.7
    ta = (X * np.cos(theta) + Y * np.sin(theta)) / C
    speed, vel = conduction_velocity(ta, (xs, ys), radius=2)
    assert np.isfinite(speed).mean() > 0.9
    np.testing.assert_allclose(speed[np.isfinite(speed)], C, rtol=1e-9)
    ang = np.arctan2(vel[1], vel[0])[np.isfinite(speed)]
    np.testing.assert_allclose(ang, theta, atol=1e-9)


def test_an_oblique_plane_wave_in_3d():
    # 3D: direction (0.48, 0.6, 0.64) (unit), speed C: the maps from the movie as in 2D
    zs = np.arange(12) * H
    n = np.array([0.48, 0.6, 0.64])
    X, Y, Z = np.meshgrid(XS[:20], YS[:16], zs, indexing="ij")
    dist = n[0] * X + n[1] * Y + n[2] * Z
    tt = np.arange(0.0, 20e-3, 0.2e-3)
    U = 2.0 * (1.0 + np.tanh((C * (tt[:, None, None, None] - T0) - dist[None]) / W))
    m = activation_maps(U, tt, (XS[:20], YS[:16], zs), level=2.0)
    assert m.n_beats == 1
    # frames of 0.2 ms: (dt^2 / 8) (C / W) 0.77 = 4.8e-6 s
    np.testing.assert_allclose(m.t_act[0], T0 + dist / C, atol=4.8e-6)
    ok = np.isfinite(m.speed[0])
    assert ok.mean() > 0.5
    np.testing.assert_allclose(m.speed[0][ok], C, rtol=2e-3)
    np.testing.assert_allclose(m.velocity[0][:, ok] / m.speed[0][ok], n[:, None] * np.ones(ok.sum()),
                               atol=2e-3)


def test_masked_activation_maps():
    # an L-shaped tissue (NaN off it, as analyse passes a user's mask): no activation off the tissue,
    # the exact times on it, and the speed of every fitted point on it the wave's (the fit uses only
    # tissue neighbours), including those at the L's inner corner
    U, tt, exact = _plane(0.6)
    X, Y = np.meshgrid(XS, YS, indexing="ij")
    tissue = (X < 20 * H) | (Y < 12 * H)
    U = np.where(tissue[None], U, np.nan)
    m = activation_maps(U, tt, (XS, YS), level=2.0)
    assert m.n_beats == 1
    assert np.all(np.isnan(m.t_act[0][~tissue])) and np.all(np.isnan(m.speed[0][~tissue]))
    np.testing.assert_allclose(m.t_act[0][tissue], exact[tissue], atol=4e-6)
    fitted = np.isfinite(m.speed[0])
    corner = tissue & (np.abs(X - 20 * H) < 2.5 * H) & (np.abs(Y - 12 * H) < 2.5 * H)
    assert fitted[tissue].mean() > 0.9 and fitted[corner].all()
    np.testing.assert_allclose(m.speed[0][fitted], C, rtol=2e-3)


def test_a_rotors_flickering_core_is_no_beat():
    """How it was found: ``emtaichi analyse`` of the default cube's voltage (``--activation 1``) gave
    10 to 11 "beats", 4 to 5 of them the 40 nodes of the scroll's filament, which hover within 1e-3
    of the level and cross it between frames with an APD of a frame or less (the cube's core column:
    measured). Here a rigidly rotating wave, ``U = 1 + A(r) cos(w t - theta)`` with A growing from 0
    at the core node, three periods, and the core node flickering around the level every 3 frames:
    three beats, each every other node's crossing at ``((theta - pi / 2) mod 2 pi) / w + k T`` (the
    cosine's upward zero), the core in none."""
    T, n_per = 1.0, 3
    tt = np.arange(0.0, n_per * T, T / 40)
    w = 2 * np.pi / T
    g = np.arange(21.0)
    X, Y = np.meshgrid(g, g, indexing="ij")
    theta = np.arctan2(Y - 10, X - 10)
    amp = np.minimum(np.hypot(X - 10, Y - 10) / 3.0, 1.0)
    U = 1.0 + amp[None] * np.cos(w * tt[:, None, None] - theta[None])
    U[:, 10, 10] = 1.0 + 1e-3 * np.sin(2 * np.pi * np.arange(tt.size) / 3 + 0.5)   # the flickering core
    ta = activation_times(U, tt, level=1.0)
    assert ta.shape[0] == n_per
    first = np.mod(theta - np.pi / 2, 2 * np.pi) / w        # w t - theta = -pi/2 (mod 2 pi), upward
    core = np.zeros(theta.shape, bool)
    core[10, 10] = True
    assert np.all(np.isnan(ta[:, core]))
    # linear interpolation at the cosine's zero: (dt^2 / 8) max|U''| / |U'| = dt^2 w / 8 = 4.9e-4 T
    # (nodes crossing at the first frame itself, theta = pi / 2, are not seen to cross: their passages
    # start a period later, on the seam every rotor's beat-by-beat map has; they are left out)
    seen = ~core & (first > tt[1])
    for k in range(n_per):
        got = ta[k][seen]
        want = first[seen] + k * T
        ok = want < tt[-1]                                   # the last period's latest ones fall off
        np.testing.assert_allclose(got[ok], want[ok], atol=4.9e-4)
    assert activation_times(U, tt, level=1.0, min_apd=None).shape[0] > n_per   # the flicker, unfiltered
