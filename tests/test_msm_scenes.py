"""The MSM characterization scenes (quick presets) reproduce the seed's analytic moduli."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _load_scene(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "scenes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.scene


def _homogeneous_stretch(strain, k, p, a):
    """Engineering stress (Pa) and Poisson's ratio of the lattice under the homogeneous stretch
    ``diag(1 + strain, lam, lam)`` with the lateral faces traction free, from the independent
    per-cube forces (:func:`emtaichi.mechanics.lattice_numpy.forces`, no Taichi) of one cube: ``lam`` is the root
    (scipy brentq) of the y force on its y = a face, the stress its x force on the x = a face over
    ``a^2``. Also the largest lateral force on any single corner at that root (relative to ``k a``).

    This is the exact equilibrium of the roller-ended bar, not an approximation: every cube has the
    same deformation and so the same 8 corner forces; under a diagonal stretch the cube is mirror
    symmetric, so its 4 corners on a face carry the same normal force, zero at every corner once the
    face's total is; along x a node's forces from the cubes before and after it cancel, except on the
    end faces, whose rollers take them. The test checks the per-corner zero."""
    from scipy.optimize import brentq

    from emtaichi.mechanics.lattice_numpy import forces

    X = np.stack(np.meshgrid(*[np.arange(2) * a] * 3, indexing="ij"), axis=-1)

    def corner_forces(lam):
        u = X * np.array([strain, lam - 1.0, lam - 1.0])
        return forces(u, np.zeros_like(u), k, 0.0, p, a, damping=False, penalty=True)

    lam = brentq(lambda q: corner_forces(q)[:, 1, :, 1].sum(), 0.5, 1.5, xtol=1e-15, rtol=1e-15)
    f = corner_forces(lam)
    return -f[1, :, :, 0].sum() / a ** 2, (1.0 - lam) / strain, np.abs(f[..., 1:]).max() / (k * a)


def test_msm_bar_quick(tmp_path):
    """Every run and every point of the stress-strain curves (tension and compression to 15 %) against
    the exact homogeneous finite-strain response of the lattice, from the independent per-cube
    forces; that reference's small-strain limit is Eqs. (youngvol), (nuvol); the curves' slope through
    the origin is Eq. (youngvol)."""
    res = _load_scene("msm_bar").execute(out_dir=tmp_path, quick=True, rerun=False)
    data = json.loads(res.json.read_text())
    assert data["complete"] and res.png.exists() and res.h5.exists()
    runs = data["runs"]
    assert {"p_over_E", "strain", "youngs_modulus", "poisson_ratio"} <= set(runs[0])
    from emtaichi.mechanics.lattice import poisson_ratio_v, youngs_modulus_v

    cfg = data["config"]
    E, a = data["reference_E_Pa"], cfg["a"]
    k = 2 * E * a / 5
    # The relaxation stops when every free node's force is below R = tol_rel E_v |eps| a^2. Like the
    # spring forces of a chain with one residual per node, the reaction on the x+ face can differ from
    # the balanced one by at most the sum of all residuals, n_nodes R, against sigma (ny-1)(nz-1) a^2:
    # a relative error below tol_rel n_nodes / ((ny-1)(nz-1)) E_v / E(eps), with E_v / E(eps) <= 1.14
    # here (compression softens; 1.2 taken), 3.4e-5 for the quick bar; the width strain at the middle
    # section by as much times eps, so nu by as much absolutely. The reference itself is converged to
    # round-off (brentq to 1e-15 in lam).
    tol = 1.2 * cfg["tol_rel"] * cfg["nx"] * cfg["ny"] * cfg["nz"] / ((cfg["ny"] - 1) * (cfg["nz"] - 1))
    for q in sorted({r["p_over_E"] for r in runs}):
        # the reference's small-strain limit is the seed's analytic moduli (its linearisation):
        # at eps = 1e-6 the finite-strain term (~ eps) is below 1e-5
        s0, nu0, _ = _homogeneous_stretch(1e-6, k, q * E, a)
        assert s0 / 1e-6 == pytest.approx(youngs_modulus_v(k, q * E, a), rel=1e-5)
        assert nu0 == pytest.approx(poisson_ratio_v(k, q * E, a), rel=1e-5)
    for r in runs:
        assert r["converged"]
        sig, nu, lateral = _homogeneous_stretch(r["strain"], k, r["p_over_E"] * E, a)
        assert lateral < 1e-12
        assert r["youngs_modulus"] == pytest.approx(sig / r["strain"], rel=tol)
        assert r["poisson_ratio"] == pytest.approx(nu, abs=tol)
        assert r["poisson_ratio_z"] == pytest.approx(nu, abs=tol)   # ny = nz: the same by symmetry
        # the seed's moduli: Eqs. (youngvol), (nuvol), whose error at 0.1 % strain is the response's
        # first-order finite-strain term, eps times a coefficient of order one (the reference puts it
        # at 0.7 to 0.8 for E); 2 eps
        if r["strain"] == 0.001:
            assert r["youngs_modulus"] == pytest.approx(r["youngs_modulus_analytic"], rel=2 * r["strain"])
            assert r["poisson_ratio"] == pytest.approx(r["poisson_ratio_analytic"], rel=2 * r["strain"])
    for c in data["curves"]:
        s, e = c["stress"], c["strain"]
        for ei, si in zip(e, s):
            if ei != 0.0:
                assert si == pytest.approx(_homogeneous_stretch(ei, k, c["p_over_E"] * E, a)[0], rel=tol)
        # the curves are independent relaxations: their slope through the origin (central difference
        # of the +-5 % points, where the quadratic term of the hyperelastic response cancels) is
        # Eq. (youngvol) within 1 % (the cubic term, O(eps^2))
        i = e.index(0.0)
        slope = (s[i + 1] - s[i - 1]) / (e[i + 1] - e[i - 1])
        assert slope == pytest.approx(youngs_modulus_v(k, c["p_over_E"] * E, a), rel=0.01)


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
