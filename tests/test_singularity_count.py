"""singularity_count_2d --quick: the seed's small-size counts (1 at L = 1, 2; 5 at L = 3)."""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
from singularity_count_2d import _parse_ls, scene  # noqa: E402

from emtaichi.core.config import ConfigError  # noqa: E402
from emtaichi.record.rerun_log import read_rrd_summary  # noqa: E402


def test_quick_sweep_reproduces_seed_small_sizes(tmp_path):
    res = scene.execute(out_dir=tmp_path, quick=True)
    data = json.loads(res.json.read_text())
    sizes = {r["L_over_lambda"]: r for r in data["sizes"]}
    # seed: "for L/lambda_s = 1, 2 the only mechanical phase singularity appears at the core";
    # "at L/lambda_s = 3 the number jumps to 5" (1 paired + 2 opposite-charge unpaired pairs)
    assert sizes[1.0]["count_hist"] == {"1": 16} and sizes[2.0]["count_hist"] == {"1": 16}
    assert sizes[1.0]["paired_mean"] == 1.0
    assert sizes[3.0]["count_mean"] >= 5.0 and sizes[3.0]["count_hist"].get("5", 0) >= 12
    assert sizes[3.0]["paired_mean"] == 1.0
    import h5py
    with h5py.File(res.h5) as f:
        assert f["analysis/mech/count_per_frame"].shape == (3, 16)
        assert set(f["analysis/mech/L03/singularities"].dtype.names) >= {"frame", "x", "y", "charge", "paired"}
    assert res.png.exists()
    info = read_rrd_summary(res.rrd)
    assert info["/analysis/mech_L03/phase"]["frames"] == list(range(16))


def test_sizes_parsing_and_refusal():
    assert _parse_ls("1:3") == [1.0, 2.0, 3.0]
    assert _parse_ls("1,2.5") == [1.0, 2.5]
    try:
        scene.resolve(overrides={"Ls": "0:3"})
    except ConfigError as exc:
        assert "Ls" in str(exc)
    else:
        raise AssertionError("Ls = 0:3 accepted")
    try:
        scene.resolve(overrides={"cells_per_lambda": "8"})
    except ConfigError as exc:
        assert "cells_per_lambda" in str(exc)
    else:
        raise AssertionError("unresolved sigma accepted")
