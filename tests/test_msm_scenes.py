"""The MSM characterization scenes (quick presets) reproduce the seed's analytic moduli."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _load_scene(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "scenes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.scene


def test_msm_bar_quick(tmp_path):
    """Small strain: E and nu within 2 % of the analytic E_v, nu_v for every p/E; at 15 % strain
    the seed's trend (stiffer, lower nu); the stress-strain curves pass through 0 and are monotonic."""
    res = _load_scene("msm_bar").execute(out_dir=tmp_path, quick=True, rerun=False)
    data = json.loads(res.json.read_text())
    assert data["complete"] and res.png.exists() and res.h5.exists()
    runs = data["runs"]
    assert {"p_over_E", "strain", "youngs_modulus", "poisson_ratio"} <= set(runs[0])
    for r in runs:
        assert r["converged"]
        if r["strain"] == 0.001:
            assert r["youngs_modulus"] == pytest.approx(r["youngs_modulus_analytic"], rel=0.02)
            assert r["poisson_ratio"] == pytest.approx(r["poisson_ratio_analytic"], rel=0.02)
        else:
            assert r["youngs_modulus"] > r["youngs_modulus_analytic"]
            assert r["poisson_ratio"] < r["poisson_ratio_analytic"] + 1e-3
    from emtaichi.mechanics.lattice import youngs_modulus_v

    E = data["reference_E_Pa"]
    a = data["config"]["a"]
    for c in data["curves"]:
        s, e = c["stress"], c["strain"]
        assert all(b > a_ for a_, b in zip(s, s[1:]))
        # the curves are independent relaxations: their slope through the origin (central difference
        # of the +-5 % points, where the quadratic term of the hyperelastic response cancels) is
        # the analytic E_v within 1 % (the cubic term, O(eps^2))
        i = e.index(0.0)
        slope = (s[i + 1] - s[i - 1]) / (e[i + 1] - e[i - 1])
        k = 2 * E * a / 5
        assert slope == pytest.approx(youngs_modulus_v(k, c["p_over_E"] * E, a), rel=0.01)
        # and they are not linear: tension stiffens, compression softens (the seed's large-strain
        # trend), by more than the 1 % above
        assert s[i + 1] / e[i + 1] > 1.02 * slope and s[i - 1] / e[i - 1] < 0.98 * slope


def test_msm_viscoelastic_quick(tmp_path):
    """E_l/E_s: zero without damping; within 2 % of the seed's delta = eta omega / E at p = 0 (the
    2 % allows the 1.3 % inertial correction at omega L / C = 0.2); within 1 % of the 1D cable with
    inertia and the lattice's complex modulus at every p/E."""
    res = _load_scene("msm_viscoelastic").execute(out_dir=tmp_path, quick=True, rerun=False)
    data = json.loads(res.json.read_text())
    assert data["complete"]
    for r in data["runs"]:
        if r["delta"] == 0:
            assert abs(r["loss_ratio"]) < 1e-3
            continue
        assert r["loss_ratio"] == pytest.approx(r["loss_ratio_cable_inertia"], rel=0.01)
        if r["p_over_E"] == 0:
            assert r["loss_ratio"] == pytest.approx(r["delta"], rel=0.02)
        else:  # penalty lowers the ratio slightly (the seed's observation)
            assert r["loss_ratio"] < r["delta"]


@pytest.mark.slow
def test_bench_lattice_quick_smoke(tmp_path):
    """The benchmark's --quick mode runs and writes its JSON (speed itself is not tested)."""
    subprocess.run([sys.executable, str(REPO / "scenes" / "bench_lattice.py"), "--quick", "--out",
                    str(tmp_path)], check=True, cwd=REPO, capture_output=True)
    data = json.loads((tmp_path / "bench_lattice.json").read_text())
    assert len(data["rows"]) == 4
    assert all(math.isfinite(r["taichi_node_substeps_per_s"]) for r in data["rows"])
