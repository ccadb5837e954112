"""The modal check (emtaichi.mechanics.modal): the coarse estimate of the lowest free mode against a full
eigensolve, the budget's arithmetic, and the mode a scene runs."""

import json
import logging
import math

import pytest

from emtaichi.mechanics import modal
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.quasistatic import QuasiStatic

A = 0.5e-3
P = LatticeParams.from_wave_speed(C=5.0, D_e=11e-4, a=A, p_over_E=3.0)


def test_worst_case_error_at_the_required_ratio_is_the_budget():
    """(f / f_n)^2 / (1 - (f / f_n)^2) at f_n / f = MODE_RATIO is the budget, by construction; above it
    the check holds, below it not."""
    chk = modal.ModalCheck(lowest_hz=modal.MODE_RATIO * 10.0, drive_hz=10.0, spacing=A, shape=(2, 2, 2),
                           time_s=0.0)
    assert chk.worst_error == pytest.approx(modal.BUDGET, rel=1e-12)
    assert modal.ModalCheck(100.0, 10.0, A, (2, 2, 2), 0.0).holds
    assert not modal.ModalCheck(40.0, 10.0, A, (2, 2, 2), 0.0).holds
    assert math.isinf(modal.ModalCheck(9.0, 10.0, A, (2, 2, 2), 0.0).worst_error)


@pytest.mark.parametrize("shape", [(40, 40, 40), (150, 150, 40), (24, 24, 6)])
def test_estimate_lattice_keeps_the_box(shape):
    """The estimate's lattice: the thinnest side exact, the others within half a cell, within the
    node budget (unless the scene's own lattice is smaller) and never finer than the scene's."""
    h, nodes = modal.estimate_lattice(shape, A)
    ext = [(n - 1) * A for n in shape]
    thin = min(range(3), key=lambda i: ext[i])
    assert (nodes[thin] - 1) * h == pytest.approx(ext[thin], rel=1e-12)
    for e, n in zip(ext, nodes):
        assert abs((n - 1) * h - e) <= 0.5 * h + 1e-15
    assert h >= A * (1 - 1e-12)
    assert math.prod(nodes) <= max(modal.MAX_NODES, math.prod(shape))


def test_coarse_estimate_matches_the_full_eigensolve():
    """A 12 x 12 x 6 mm plate (25 x 25 x 13 nodes): the lowest mode estimated on a lattice of at most
    1 500 nodes (2x coarser) within 5 % of the same plate's full-lattice eigensolve (the accuracy the
    module states for its estimate)."""
    shape = (25, 25, 13)
    full = QuasiStatic(P, shape, active=False).modes(n=1, inverse="lu")["freq_hz"][0]
    f, h, nodes = modal.lowest_modes(P, shape, A, n=1, max_nodes=1500)
    assert math.prod(nodes) <= 1500 and h > 1.9 * A
    assert f[0] == pytest.approx(full, rel=0.05)


def test_lu_and_amg_inverses_give_the_same_modes():
    qs = QuasiStatic(P, (9, 7, 6), active=False)
    a = qs.modes(n=3, inverse="lu")["freq_hz"]
    b = qs.modes(n=3, rtol=1e-12, eig_tol=1e-10)["freq_hz"]
    assert a == pytest.approx(b, rel=1e-7)


def test_resolve_mode_cube_quasistatic_plate_dynamic(caplog):
    """auto: a cube (lowest mode about 7x a scroll's 16.7 Hz at the seed's material) runs quasi-static,
    a thin plate of the same material (bending near the scroll's frequency) dynamic, each said in one
    line; an explicit quasistatic on the plate is kept, with a warning; dynamic needs no check."""
    drive = 1.0 / modal.SCROLL_PERIOD_S
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("auto", P, (25, 25, 25), A, drive)
    assert mode == "quasistatic" and chk.holds and chk.ratio > modal.MODE_RATIO
    assert sum("mechanics quasistatic" in r.message for r in caplog.records) == 1
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("auto", P, (31, 31, 4), A, drive)
    assert mode == "dynamic" and not chk.holds
    assert sum("mechanics dynamic" in r.message for r in caplog.records) == 1
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, _ = modal.resolve_mode("quasistatic", P, (31, 31, 4), A, drive)
    assert mode == "quasistatic"
    assert [r.levelname for r in caplog.records] == ["WARNING"]
    assert modal.resolve_mode("dynamic", P, (31, 31, 4), A, drive) == ("dynamic", None)


def test_scene_records_the_resolved_mode(tmp_path):
    """scroll_cube --quick at its balanced preset (mechanics_mode auto): the 24 x 24 x 6 slab of the
    quick preset fails the check (its plate modes), so it runs dynamic and says why in NAME.json."""
    from emtaichi.apps.registry import find_scene

    res = find_scene("scroll_cube").execute(tmp_path / "q", quick=True, overrides={"t_end": 0.57,
                                                                                  "t_analysis": 0.51})
    s = json.loads(res.json.read_text())
    assert s["config"]["mechanics_mode"] == "auto"
    assert s["mechanics_mode"] == "dynamic"
    chk = s["modal_check"]
    assert chk["holds"] is False and chk["ratio"] < modal.MODE_RATIO
    assert s["cost"]["mech_substeps"] > 0
