"""The excitation scenes run end to end in their --quick presets and record what they promise."""

import json

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.record.hdf5 import open_record
from emtaichi.apps.registry import find_scene


@pytest.fixture(autouse=True)
def _reset_taichi():
    yield
    import taichi as ti

    ti.reset()


def _numpy_pulse(cells, dx, dt, t_end, probe):
    """The same cable run by the independent numpy implementation (f64, exact h(U)): the stimulus
    (U >= 3 on x < 0.9 mm for the steps that start within the first 2 ms), activation times by
    linear interpolation of the upward crossing of U_v, APD = time with U >= U_v at the probe."""
    from emtaichi.experiments.cable import conduction_velocity
    from emtaichi.excitation.karma import KarmaParams, NumpyKarma

    kp = KarmaParams()
    nk = NumpyKarma((cells,), dx, kp, dtype=np.float64)
    x = np.arange(cells) * dx
    box = x < 0.9e-3
    t_act = np.full(cells, -1.0)
    Up, Tp = [], []
    n = int(round(t_end / dt))
    for s in range(n):
        t = s * dt
        if t < 2e-3:
            nk.U[box] = np.maximum(nk.U[box], 3.0)
        U0 = nk.U.copy()
        nk.step(dt)
        up = (U0 < kp.U_v) & (nk.U >= kp.U_v)
        t_act[up] = t + dt * (kp.U_v - U0[up]) / (nk.U[up] - U0[up])
        Up.append(nk.U[probe])
        Tp.append(nk.Ta[probe])
    Up, Tp = np.array(Up), np.array(Tp)
    k = int(np.argmax(Tp))
    return {"cv": conduction_velocity(x, t_act), "apd": float(np.sum(Up >= kp.U_v) * dt),
            "ta_peak": float(Tp[k]), "ta_delay": (k + 1) * dt - t_act[probe]}


def test_pulse_1d_quick(tmp_path):
    """The scene (f32, tabulated h(U), Taichi kernels) against the independent numpy implementation of
    the same cable (f64, exact h): CV and the Ta peak within 1e-4 (f32 rounding and the table's
    ~1e-7 error in h), APD and the Ta delay to the step."""
    res = find_scene("pulse_1d").execute(tmp_path, quick=True, rerun=False)
    s = json.loads(res.json.read_text())
    assert s["complete"]
    p = res.params
    probe = int(round(p.probe * (p.cells - 1)))
    ref = _numpy_pulse(p.cells, p.dx, p.dt, p.t_end, probe)
    assert s["conduction_velocity_m_per_s"] == pytest.approx(ref["cv"], rel=1e-4)
    assert s["apd_s"] == pytest.approx(ref["apd"], abs=1.01 * p.dt)
    assert s["ta_peak"] == pytest.approx(ref["ta_peak"], rel=1e-4)
    assert s["ta_delay_s"] == pytest.approx(ref["ta_delay"], abs=1.01 * p.dt)
    # the tension peaks late in the action potential (the seed's pulse figure), not at the upstroke
    assert 0.5 * s["apd_s"] < s["ta_delay_s"]
    with open_record(res.h5) as rec:
        assert rec.complete
        for k in ("U", "v", "Ta"):
            assert rec.fields[k].shape == (len(rec.time), 60)
    assert res.png.exists()


def test_pulse_1d_refuses_unstable_dt(tmp_path):
    with pytest.raises(ConfigError, match="stability bound"):
        find_scene("pulse_1d").execute(tmp_path, quick=True, overrides={"dt": "0.5e-3"}, rerun=False)
    assert not (tmp_path / "pulse_1d.h5").exists()


def _numpy_spiral_period(nx, ny, dx, dt, t_end, t_s2, t_min, Re, fibers):
    """Rotation period of the S1-S2 spiral run by the independent numpy implementation (f64, exact h)
    on the scene's nx x ny lattice: S1 raises U to >= 3 on the rows y < 0.9 mm and S2 on the first half
    of the nodes in x (x < L/2), each for the steps that start within its 2 ms; the upward crossings of
    U_v at the scene's four probes (n/4 and 3n/4 along each axis), interpolated within the step; the
    median of the pooled intervals between crossings after ``t_min``."""
    from emtaichi.excitation.karma import KarmaParams, NumpyKarma

    kp = KarmaParams(Re=Re)
    nk = NumpyKarma((nx, ny), dx, kp, fibers=fibers, dtype=np.float64)
    pi = np.array([nx // 4, 3 * nx // 4, nx // 4, 3 * nx // 4])
    pj = np.array([ny // 4, ny // 4, 3 * ny // 4, 3 * ny // 4])
    s1_rows = int(round(0.9e-3 / dx))
    n_on = int(round(2e-3 / dt))
    k_s2 = int(round(t_s2 / dt))
    crossings = [[] for _ in pi]
    for s in range(int(round(t_end / dt))):
        if s < n_on:
            nk.U[:, :s1_rows] = np.maximum(nk.U[:, :s1_rows], 3.0)
        if k_s2 <= s < k_s2 + n_on:
            nk.U[:nx // 2] = np.maximum(nk.U[:nx // 2], 3.0)
        a = nk.U[pi, pj]
        nk.step(dt)
        b = nk.U[pi, pj]
        for k in np.nonzero((a < kp.U_v) & (b >= kp.U_v))[0]:
            crossings[k].append((s + (kp.U_v - a[k]) / (b[k] - a[k])) * dt)
    iv = [d for c in crossings for d in np.diff([t for t in c if t >= t_min])]
    return float(np.median(iv))


def _numpy_cv(angle, dx, dt, cells=80):
    """Planar conduction velocity of one pulse on a resting cable of the independent numpy
    implementation (f64, exact h), fibers at ``angle`` to the cable: U >= 3 on x < 0.9 mm for the
    first 2 ms, the activation times interpolated within the step, their inverse slope over the
    middle half (``cable.conduction_velocity``)."""
    from emtaichi.experiments.cable import conduction_velocity
    from emtaichi.excitation.karma import KarmaParams, NumpyKarma
    from emtaichi.core.fibers import Fibers

    kp = KarmaParams()
    nk = NumpyKarma((cells,), dx, kp, fibers=Fibers.uniform(angle), dtype=np.float64)
    t_act = np.full(cells, -1.0)
    box, n_on = int(round(0.9e-3 / dx)), int(round(2e-3 / dt))
    for s in range(int(round(1.0 / dt))):
        if t_act[-1] >= 0:
            break
        if s < n_on:
            nk.U[:box] = np.maximum(nk.U[:box], 3.0)
        U0 = nk.U.copy()
        nk.step(dt)
        up = (U0 < kp.U_v) & (nk.U >= kp.U_v)
        t_act[up] = (s + (kp.U_v - U0[up]) / (nk.U[up] - U0[up])) * dt
    return conduction_velocity(np.arange(cells) * dx, t_act)


def test_spiral_2d_quick(tmp_path):
    """The rotation period against the independent numpy run of the same S1-S2 spiral, and the
    along/across wavelength ratio against the ratio of planar conduction velocities of the numpy
    cable at the same dx and dt (the discretisation's along/across speed ratio)."""
    import math

    from emtaichi.core.fibers import Fibers

    res = find_scene("spiral_2d").execute(tmp_path, quick=True, rerun=True)
    s = json.loads(res.json.read_text())
    p = res.params
    with open_record(res.h5) as rec:
        assert rec.fields["U"].shape[1:] == (80, 80)
        assert "analysis/elec/singularities" in rec
        ph = rec["analysis/elec/phase"]
        assert ph.shape[1:] == (80, 80)
        n_frames = rec.time.size
        frame_dt = float(rec.time[1] - rec.time[0])
    # The scene takes the period from its four probes sampled on the record's frames (frame_dt apart),
    # the reference from the same probes every step, in f64 with the exact h (the scene: f32, the h
    # table). A crossing interpolated between frames is off by less than one frame and an interval by
    # less than two, with errors of either sign from crossing to crossing (the period is no multiple of
    # the frame), so the median of the ~20 pooled intervals is off by well under half a frame; the
    # round-off differences shift the meandering tip by about a cell (docs/excitation.md: 0.27 mm,
    # f32 against f64), moving a probe's crossings by about dx / CV ~ 1 ms, alike in consecutive
    # crossings, so that it cancels in an interval to first order. Half a frame is 3.6 % of the
    # period, the old band 0.06-0.08 s was +-14 %.
    ref = _numpy_spiral_period(p.cells, p.cells, p.dx, p.dt, p.t_end, p.t_s2, p.t_analysis, p.Re,
                               Fibers.parse(p.fibers))
    assert s["rotation_period_s"] == pytest.approx(ref, abs=0.5 * frame_dt)
    # one electrical singularity of charge -1 (counter-clockwise with y up) in every analysed frame
    assert s["singularities_per_frame_min"] == s["singularities_per_frame_max"] == 1
    assert s["singularity_charges"] == [-1]
    # Fibers along x: the spiral is the affine stretch of an isotropic one, so in the continuum the
    # along/across wavelength ratio is the speed ratio sqrt(D_par / D_perp) = sqrt 5 at any period and
    # front curvature. On the 0.3 mm lattice the transverse front spans less than a cell and the
    # discrete speed ratio is 15.5 % above sqrt 5 (docs/excitation.md); the reference is that ratio,
    # planar pulses on the independent numpy cable at the scene's dx and dt. It hardly depends on the
    # state the fronts run into (2.583 in resting tissue, 2.590 with v held at 0.89 ahead of the front,
    # the spiral's recovery level). Tolerance 4 %: the estimator reads the activation map along rays
    # through the mean tip, which is resolved to about a cell (singularities sit at plaquette
    # centres), and moving the rays by one cell moves the ratio by up to 3.2 % on the numpy run of this
    # spiral (the along-fiber rays pass within a few cells of the core, where they cut the fronts
    # obliquely); f32 and the h table change speeds by < 1e-4. The continuum sqrt 5 is 13 % below the
    # reference, so a lost anisotropy, swapped axes or a 10 % error in D_perp (5 % in the ratio) fail.
    cv_ratio = _numpy_cv(0.0, p.dx, p.dt) / _numpy_cv(math.pi / 2, p.dx, p.dt)
    assert s["wavelength_ratio"] == pytest.approx(cv_ratio, rel=0.04)
    # The activation maps from the record's frames: far from the core a rigidly rotating spiral's
    # fronts advance one wavelength per period, so where the wave runs across the fibers (velocity
    # within 20 degrees of +-y, beyond 0.5 cm of the tip) the local speed is lambda_across / T times
    # the cosine of the front's angle to the radius (>= 0.94), with the wavelength's own 4 % and the
    # quick box's arms still curving there: 15 %. Measured 1.08.
    with open_record(res.h5) as rec:
        b = int(np.argmax([r["activated_points"] for r in s["activation"]["beats"]][::-1]))
        b = len(s["activation"]["beats"]) - 1 - b
        g = rec["analysis/activation"]
        assert g["t_act"].shape[1:] == (80, 80) and g["velocity"].shape[-1] == 2
        speed, vel = g["speed"][b], g["velocity"][b]
        x = rec.grid["x"]
    X, Y = np.meshgrid(x, x, indexing="ij")
    r = np.hypot(X - s["tip_mean_xy_m"][0], Y - s["tip_mean_xy_m"][1])
    across = (r > 0.5e-2) & np.isfinite(speed) & (np.abs(vel[..., 0]) < np.sin(np.radians(20)) * speed)
    assert across.sum() > 1000
    c_across = s["wavelength_across_fibers_m"] / s["rotation_period_s"]
    assert np.median(speed[across]) == pytest.approx(c_across, rel=0.15)
    # emtaichi plot redraws the figure, its activation row included, pixel for pixel
    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main as cli_main

    assert cli_main(["plot", str(res.h5), "--out", str(tmp_path / "again.png")]) == 0
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "again.png"), mpimg.imread(res.png))
    # the recording streamed the phase of U window by window while the run went on: every recorded
    # frame got a live phase map (the windows cover the whole run, the tail when it closed)
    from emtaichi.record.rerun_log import read_rrd_summary

    info = read_rrd_summary(res.rrd)
    assert info["/analysis/elec_live/phase"]["frames"] == list(range(n_frames))
    assert info["/fields/U"]["frames"] == list(range(n_frames))


def test_scroll_3d_ep_quick(tmp_path):
    """Fibers along x and a z-uniform S1-S2 protocol with no-flux faces: the scroll stays z-uniform
    (its filament straight), so each layer is the 2D spiral of the same lattice, whose period the
    independent numpy run gives. The probes and the record are sampled every 5 ms, as spiral_2d's
    (at the quick preset's 20 ms, half a frame would be 10 ms, 15 % of the period); the steps, which
    cost the run, are unchanged."""
    from emtaichi.core.fibers import Fibers

    res = find_scene("scroll_3d_ep").execute(tmp_path, quick=True, rerun=False,
                                             overrides={"output_dt": "0.005"})
    s = json.loads(res.json.read_text())
    p = res.params
    assert Fibers.parse(p.fibers).kind == "uniform"
    assert s["tips_top_min"] == s["tips_top_max"] == 1
    assert s["tips_bottom_min"] == s["tips_bottom_max"] == 1
    with open_record(res.h5) as rec:
        U = rec.fields["U"][()]
        assert U.shape[1:] == (50, 50, 6)
        assert set(rec.fields) == {"U", "Ta"}
        frame_dt = float(rec.time[1] - rec.time[0])
    # z-uniform: the z fluxes of a z-uniform state vanish and every layer computes the same in-plane
    # step (the same fiber angle), so the layers agree to round-off; an error in the z coupling or in
    # the boundary layers would show as O(1) differences in U
    assert np.abs(U - U[..., :1]).max() < 1e-3
    # the period on the top surface against the numpy 2D spiral (tolerance: test_spiral_2d_quick)
    ref = _numpy_spiral_period(p.nx, p.ny, p.dx, p.dt, p.t_end, p.t_s2, s["tips_counted_from_s"], p.Re,
                               Fibers.parse(p.fibers))
    assert s["rotation_period_top_s"] == pytest.approx(ref, abs=0.5 * frame_dt)
