"""The seed's 2D results, reproduced by the 2D scenes' analysis (--quick: 64 x 64 cells, 16 frames)."""
import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _scene(name):
    spec = importlib.util.spec_from_file_location(f"_t_{name}", SCENES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.scene


def _run(name, tmp_path, **overrides):
    res = _scene(name).execute(out_dir=tmp_path, quick=True, overrides=overrides, rerun=False)
    return res, json.loads(res.json.read_text())["analysis"]


def test_iso_spiral_one_paired_at_the_core(tmp_path):
    res, a = _run("iso_spiral_2d", tmp_path)
    # seed: "the only mechanical phase singularity that we observe is due to the existing phase
    # singularity of the prescribed active contraction force field"
    assert a["mech_count_hist"] == {"1": 16}
    assert a["mech_paired_total"] == 16 and a["mech_unpaired_total"] == 0
    with h5py.File(res.h5) as f:
        m = f["analysis/mech/singularities"][()]
        e = f["analysis/elec/singularities"][()]
        assert f["analysis/mech/phase"].shape == f["fields/strain"].shape
    # at the core (within 2 cells of L / 64 = 0.047) and with the charge of the Ta rotor
    assert np.all(np.hypot(m["x"], m["y"]) < 0.1)
    assert np.all(m["charge"] == e["charge"])
    assert a["classifier_r"]["recall"] == 1.0


def test_iso_target_none(tmp_path):
    _, a = _run("iso_target_2d", tmp_path)
    assert a["mech_count_hist"] == {"0": 16} and a["elec_count_hist"] == {"0": 16}


def test_aniso_spiral_paired_core_plus_unpaired_pairs(tmp_path):
    _, a = _run("aniso_spiral_2d", tmp_path)
    # seed (L = 3): 5 in all = 1 paired near the core + two opposite-charge unpaired pairs
    assert a["mech_count_hist"].get("5", 0) >= 12
    assert a["mech_paired_per_frame_mean"] == 1.0
    # unpaired ones come in opposite-charge pairs: net charge = the one paired rotor's charge
    assert a["mech_charge_sum_per_frame_range"] in ([-1.0, -1.0], [1.0, 1.0])
    assert a["classifier_r"]["precision"] == 1.0 and a["classifier_r"]["recall"] == 1.0


def test_aniso_target_four_unpaired(tmp_path):
    res, a = _run("aniso_target_2d", tmp_path)
    assert a["mech_count_hist"] == {"4": 16}
    assert a["mech_paired_total"] == 0 and a["elec_count_hist"] == {"0": 16}
    assert a["classifier_r"]["fp"] == 0   # none classified paired
    # seed: the four unpaired singularities "travel along a confined closed loop": followed through the
    # period, each is one track that comes back to where it started (never born, never dying), and
    # its loop stays within the pairing distance (0.3 lambda_s) of its centre; the four lie in the
    # pattern's mirror symmetry (x -> -x, y -> -y), so their loops have one length (to a cell)
    tr = a["tracks"]
    assert tr["unpaired"]["tracks"] == 4 and tr["unpaired_closed_tracks"] == 4 and tr["paired"]["tracks"] == 0
    with h5py.File(res.h5) as f:
        m = f["analysis/mech/singularities"][()]
        track_of = f["analysis/mech/track_of"][()]
        tracks = f["analysis/mech/tracks"][()]
    assert np.all(tracks["frames"] == 16) and np.all(tracks["closed"])
    for t in range(4):
        pts = np.stack([m["x"][track_of == t], m["y"][track_of == t]], 1)
        assert np.max(np.linalg.norm(pts - pts.mean(axis=0), axis=1)) < 0.3
        assert len(np.unique(m["charge"][track_of == t])) == 1
    h = 3.0 / 64
    assert np.ptp(tracks["path_length"]) <= 2 * h


@pytest.mark.parametrize("bc", ["free", "fixed"])
def test_plane_wave_breaks_only_with_free_edges(tmp_path, bc):
    _, a = _run("plane_wave_2d", tmp_path, bc=bc)
    if bc == "free":
        # README: 4 unpaired, two of opposite charge at each break of each front, in every frame
        assert a["mech_count_hist"] == {"4": 16}
        assert a["mech_paired_total"] == 0 and a["mech_unpaired_total"] == 64
        assert a["mech_charge_sum_per_frame_range"] == [0.0, 0.0]
    else:
        # eps_ff vanishes identically: everything is below the floor, nothing is reported
        assert a["mech_count_hist"] == {"0": 16}
