"""The excitation scenes run end to end in their --quick presets and record what they promise."""

import json

import numpy as np
import pytest

from emtaichi.config import ConfigError
from emtaichi.record.hdf5 import open_record
from emtaichi.scene import find_scene


@pytest.fixture(autouse=True)
def _reset_taichi():
    yield
    import taichi as ti

    ti.reset()


def test_pulse_1d_quick(tmp_path):
    res = find_scene("pulse_1d").execute(tmp_path, quick=True, rerun=False)
    s = json.loads(res.json.read_text())
    assert s["complete"]
    # seed settings (dx 0.3 mm, dt 0.2 ms): CV 28.7 cm/s, APD ~208 ms, Ta peak ~0.098 late in the AP
    assert 0.27 < s["conduction_velocity_m_per_s"] < 0.30
    assert 0.19 < s["apd_s"] < 0.22
    assert 0.08 < s["ta_peak"] < 0.12
    assert 0.6 * s["apd_s"] < s["ta_delay_s"] < 1.1 * s["apd_s"]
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
