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


def test_spiral_2d_quick(tmp_path):
    res = find_scene("spiral_2d").execute(tmp_path, quick=True, rerun=True)
    s = json.loads(res.json.read_text())
    assert 0.06 < s["rotation_period_s"] < 0.08
    # one electrical singularity of charge -1 (counter-clockwise with y up) in every analysed frame
    assert s["singularities_per_frame_min"] == s["singularities_per_frame_max"] == 1
    assert s["singularity_charges"] == [-1]
    # fibers along x: the spiral is stretched along them (~ the CV ratio, 2.6 at 0.3 mm)
    assert 2.0 < s["wavelength_ratio"] < 3.2
    with open_record(res.h5) as rec:
        assert rec.fields["U"].shape[1:] == (80, 80)
        assert "analysis/elec/singularities" in rec
        ph = rec["analysis/elec/phase"]
        assert ph.shape[1:] == (80, 80)
        n_frames = rec.time.size
    # the recording streamed the phase of U window by window while the run went on: every recorded
    # frame got a live phase map (the windows cover the whole run, the tail when it closed)
    from emtaichi.record.rerun_log import read_rrd_summary

    info = read_rrd_summary(res.rrd)
    assert info["/analysis/elec_live/phase"]["frames"] == list(range(n_frames))
    assert info["/fields/U"]["frames"] == list(range(n_frames))


def test_scroll_3d_ep_quick(tmp_path):
    res = find_scene("scroll_3d_ep").execute(tmp_path, quick=True, rerun=False)
    s = json.loads(res.json.read_text())
    assert s["tips_top_min"] == s["tips_top_max"] == 1
    assert s["tips_bottom_min"] == s["tips_bottom_max"] == 1
    assert 0.06 < s["rotation_period_top_s"] < 0.08
    with open_record(res.h5) as rec:
        assert rec.fields["U"].shape[1:] == (50, 50, 6)
        assert set(rec.fields) == {"U", "Ta"}
