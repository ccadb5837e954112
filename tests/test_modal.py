"""The modal check (emtaichi.mechanics.modal) and the modal analysis under it (emtaichi.mechanics.vibration):
the coarse estimate against a full eigensolve; static responses and quasi-static errors against a single
degree of freedom; the load-aware verdict on a plate strip against Euler-Bernoulli theory and the
symmetry of its modes; the budget's edge; the mask fallback; the mode a scene runs."""

import json
import logging
import math

import numpy as np
import pytest

from emtaichi.core.fibers import Fibers
from emtaichi.mechanics import modal, vibration
from emtaichi.mechanics.kept_tangent import ConvergenceError
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.quasistatic import QuasiStatic

A = 0.5e-3
P = LatticeParams.from_wave_speed(C=5.0, D_e=11e-4, a=A, p_over_E=3.0)
#: no dampers: the single degree of freedom's amplification is then exactly 1 / (1 - r^2)
P_UNDAMPED = LatticeParams.from_wave_speed(C=5.0, D_e=0.0, a=A, p_over_E=3.0)
DRIVE = 1.0 / modal.SCROLL_PERIOD_S


def test_worst_case_error_at_the_required_ratio_is_the_budget():
    """(f / f_n)^2 / (1 - (f / f_n)^2) at f_n / f = MODE_RATIO is the budget, by construction: exactly
    there the check holds, a relative 1e-6 below it not; at resonance the error is unbounded."""
    at = modal.ModalCheck(lowest_hz=modal.MODE_RATIO * 10.0, drive_hz=10.0, spacing=A, shape=(2, 2, 2),
                          time_s=0.0)
    assert at.worst_error == pytest.approx(modal.BUDGET, rel=1e-12)
    assert at.holds
    assert not modal.ModalCheck(modal.MODE_RATIO * 10.0 * (1 - 1e-6), 10.0, A, (2, 2, 2), 0.0).holds
    assert modal.ModalCheck(100.0, 10.0, A, (2, 2, 2), 0.0).holds
    assert math.isinf(modal.ModalCheck(9.0, 10.0, A, (2, 2, 2), 0.0).worst_error)


def test_load_on_one_mode_exactly_at_the_ratio_is_the_budget():
    """The load-aware error of a load wholly on one undamped mode at MODE_RATIO times the drive is the
    budget (the two criteria agree where they must), and a verdict with it holds; 1e-6 closer it fails."""
    w = 2 * math.pi * 10.0
    err, per = vibration.quasistatic_error([1.0], 0.0, [modal.MODE_RATIO * w], [0.0], w)
    assert err == pytest.approx(modal.BUDGET, rel=1e-12) and per[0] == err
    chk = modal.ModalCheck(modal.MODE_RATIO * 10.0, 10.0, A, (2, 2, 2), 0.0, load="one mode", error=err,
                           modes_hz=(modal.MODE_RATIO * 10.0,), shares=(1.0,))
    assert chk.holds and chk.strain_error == err
    err2, _ = vibration.quasistatic_error([1.0], 0.0, [modal.MODE_RATIO * w * (1 - 1e-6)], [0.0], w)
    assert not modal.ModalCheck(10.0, 10.0, A, (2, 2, 2), 0.0, load="one mode", error=err2).holds


def test_rest_factor_bounds_every_mode_above_the_highest_computed():
    """|A_i - 1| of modes above omega_n, with any damping rate up to the Kelvin-Voigt tau w_i^2, never
    exceeds rest_factor(w, omega_n, tau), evaluated from the amplification's definition."""
    w, wn, tau = 2 * math.pi * 16.7, 2 * math.pi * 60.0, 4.4e-5
    wi = wn * np.geomspace(1.0, 1e3, 400)
    for g in (0.0 * wi, 0.5 * tau * wi ** 2, tau * wi ** 2):
        a_minus_1 = np.abs(wi ** 2 / (wi ** 2 - w ** 2 - 1j * w * g) - 1)
        assert a_minus_1.max() <= vibration.rest_factor(w, wn, tau) * (1 + 1e-12)
    q = (w / wn) ** 2
    assert vibration.rest_factor(w, wn) == pytest.approx(q / (1 - q), rel=1e-14)
    assert math.isinf(vibration.rest_factor(w, 0.9 * w))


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


def test_modes_refuse_an_unconverged_inverse():
    """The shift-invert CG's convergence flag is read: one iteration cannot reach rtol 1e-12 on a
    lattice whose AMG has two levels, and modes says so instead of handing ARPACK a wrong inverse."""
    qs = QuasiStatic(P, (9, 7, 6), active=False)
    with pytest.raises(ConvergenceError, match="shift-invert CG reached a relative residual .* not rtol 1e-12"):
        vibration.modes(qs, n=2, rtol=1e-12, cg_maxiter=1)


@pytest.fixture(scope="module")
def box_modes():
    """A free 9 x 7 x 6 box without dampers, its 10 lowest modes to ARPACK's tolerance 1e-12."""
    qs = QuasiStatic(P_UNDAMPED, (9, 7, 6), active=False)
    return qs, vibration.modes(qs, n=10, inverse="lu", eig_tol=1e-12)


def test_static_response_and_error_of_a_load_on_one_mode(box_modes):
    """A force M phi_k (self-equilibrated: M-orthogonal to the rigid modes) has the static response
    phi_k / w_k^2 (K phi_k = w_k^2 M phi_k) and drives only mode k: its quasi-static error at w is the
    single degree of freedom's 1 / (1 - (w / w_k)^2) - 1, in displacement and in strain."""
    qs, md = box_modes
    k = 3
    phi, wk = md["vectors"][:, k], md["omega"][k]
    m = np.repeat(qs.mass.reshape(-1), 3)
    f = (m * phi).reshape(qs.shape + (3,))
    u = qs.static_response(f).reshape(-1)
    assert np.abs(u - phi / wk ** 2).max() <= 1e-7 * np.abs(phi / wk ** 2).max()
    for r in (0.3, 0.5, 0.9):
        he = vibration.force_error(qs, f + 0j, r * wk / (2 * math.pi), md)
        sdof = 1 / (1 - r * r) - 1
        assert he["share_strain"][k] == pytest.approx(1.0, abs=1e-9)
        assert np.delete(he["share_strain"], k).max() < 1e-7
        assert he["error_strain"] == pytest.approx(sdof, rel=1e-5)
        assert he["error_disp"] == pytest.approx(sdof, rel=1e-5)
        assert he["amplification"][k] == pytest.approx(1 / (1 - r * r), rel=1e-12)


def test_error_bound_of_a_load_beyond_the_computed_modes(box_modes):
    """A load on mode 8 judged with only the 6 lowest modes: all of it is the rest, whose error the
    bound at mode 6 gives, and that bound is above the true single-mode error."""
    qs, md = box_modes
    m = np.repeat(qs.mass.reshape(-1), 3)
    f = (m * md["vectors"][:, 8]).reshape(qs.shape + (3,)) + 0j
    low = {key: (v[:, :6] if key == "vectors" else v[:6]) for key, v in md.items()
           if isinstance(v, np.ndarray)}
    w = 0.5 * md["omega"][5]
    he = vibration.force_error(qs, f, w / (2 * math.pi), low)
    assert he["rest_strain"] == pytest.approx(1.0, abs=1e-7)
    assert he["error_strain"] == pytest.approx(vibration.rest_factor(w, md["omega"][5]), rel=1e-6)
    r2 = (w / md["omega"][8]) ** 2
    assert r2 / (1 - r2) < he["error_strain"]


# -- the load-aware check on a plate strip --------------------------------------------------------

#: a free plate strip 20 x 4 x 1.5 mm (3 cubes through the thickness), fibers along x
STRIP = (41, 9, 4)
L_STRIP, H_STRIP = 40 * A, 3 * A
FIB = Fibers.uniform(0.0)
BETA1 = 4.730040745     # the free-free beam's first root of cos(b) cosh(b) = 1


def euler_bernoulli_hz(E):
    """First free-free bending frequency of the strip through its thickness, modulus E."""
    return BETA1 ** 2 / (2 * math.pi * L_STRIP ** 2) * H_STRIP * math.sqrt(E / (12 * P.rho))


#: the strip's lowest bending mode lies between the narrow beam (E_v) and the cylindrically bent plate
#: (E_v / (1 - nu_v^2)), each within the 3 % the lattice's bending keeps with 3 cubes through
#: (docs/quasistatic.md: the free bar's bending pair against Euler-Bernoulli)
F_LOW, F_HIGH = 0.97 * euler_bernoulli_hz(P.E_v), 1.03 * euler_bernoulli_hz(P.E_v / (1 - P.nu_v ** 2))
#: the drive: the bending mode 2.5 times above it, far inside the worst case's MODE_RATIO
STRIP_DRIVE = euler_bernoulli_hz(P.E_v) / 2.5


def through_thickness(X, Y, Z, ext):
    """A wave travelling along x, uniform through the thickness (and across the strip)."""
    return np.exp(2j * math.pi * X / ext[0])


def bending(X, Y, Z, ext):
    """Contraction below the mid-plane, extension above: a uniform bending moment."""
    return np.sign(Z - ext[2] / 2) + 0j


def beam_share():
    """The energy-norm share of the free-free beam's first mode in the static response to a uniform
    moment (a constant curvature kappa): int phi1'' / sqrt(L int phi1''^2), analytic mode shape."""
    s = (math.cosh(BETA1) - math.cos(BETA1)) / (math.sinh(BETA1) - math.sin(BETA1))
    x = np.linspace(0.0, 1.0, 20001)
    d2 = np.cosh(BETA1 * x) - np.cos(BETA1 * x) - s * (np.sinh(BETA1 * x) - np.sin(BETA1 * x))
    return abs(np.trapezoid(d2, x)) / math.sqrt(np.trapezoid(d2 ** 2, x))


@pytest.fixture(scope="module")
def strip():
    """The strip's 12 lowest modes and each one's parity under the mirror z -> -z (+1: symmetric
    through the thickness, -1: antisymmetric)."""
    qs = QuasiStatic(P, STRIP, FIB, active=True)
    md = qs.modes(n=12, inverse="lu", eig_tol=1e-12)
    v = md["vectors"].reshape(STRIP + (3, -1))
    mirror = v[:, :, ::-1].copy()
    mirror[..., 2, :] *= -1
    m = np.repeat(qs.mass.reshape(-1), 3)
    parity = np.einsum("ij,i,ij->j", md["vectors"], m, mirror.reshape(md["vectors"].shape))
    assert np.allclose(np.abs(parity), 1.0, atol=1e-6)     # no mode mixes the two classes
    return qs, md, np.sign(parity)


def _cube_load(qs, load):
    X, Y, Z = np.meshgrid(*[(np.arange(n - 1) + 0.5) * A for n in STRIP], indexing="ij")
    return load(X, Y, Z, [(n - 1) * A for n in STRIP])


def test_strip_bends_as_thin_plate_theory_says(strip):
    """The lowest mode is antisymmetric through the thickness (bending) and lies in the beam-to-plate
    bracket; every symmetric mode lies above MODE_RATIO times the drive, the bending mode below."""
    _, md, parity = strip
    f = md["freq_hz"]
    assert parity[0] == -1 and F_LOW <= f[0] <= F_HIGH
    assert f[0] < modal.MODE_RATIO * STRIP_DRIVE
    assert f[parity > 0].min() > modal.MODE_RATIO * STRIP_DRIVE


@pytest.mark.parametrize("load, parity_driven", [(through_thickness, 1), (bending, -1)])
def test_a_symmetric_load_has_no_share_on_an_antisymmetric_mode(strip, load, parity_driven):
    """A load symmetric (antisymmetric) through the thickness has a zero share, analytically, on every
    mode of the other parity (round-off: 1e-12); the bending load's share on the first bending mode is
    the Euler-Bernoulli beam's, within the 3 % of the lattice's bending."""
    qs, md, parity = strip
    ta = _cube_load(qs, load)
    he = vibration.harmonic_error(qs, ta.real, ta.imag, STRIP_DRIVE, md)
    share = he["share_strain"]
    assert share[parity != parity_driven].max() < 1e-12
    assert share[parity == parity_driven].max() > 0.1
    if load is bending:
        assert share[0] == pytest.approx(beam_share(), rel=0.03)


def test_load_aware_check_keeps_a_uniform_load_quasistatic_and_a_bending_one_not(strip):
    """On the strip driven at a 2.5th of its bending frequency the worst case (the lowest mode fully
    driven) refuses the quasi-static limit; the through-thickness-uniform load drives only symmetric
    modes, all above MODE_RATIO times the drive, so it keeps it; the bending load drives the bending
    mode, by at least the beam's share times the amplification at the bracket's top, and loses it."""
    worst = modal.check(P, STRIP, A, STRIP_DRIVE)
    assert worst.load is None and not worst.holds
    uniform = modal.check(P, STRIP, A, STRIP_DRIVE, fibers=FIB, load=through_thickness, n_modes=12)
    assert uniform.holds and uniform.error <= modal.BUDGET
    assert uniform.lowest_hz == pytest.approx(worst.lowest_hz, rel=1e-6)
    bent = modal.check(P, STRIP, A, STRIP_DRIVE, fibers=FIB, load=bending, n_modes=12)
    r2 = (STRIP_DRIVE / F_HIGH) ** 2
    assert not bent.holds
    assert bent.error >= 0.97 * beam_share() * (1 / (1 - r2) - 1) > modal.BUDGET


def test_physical_wave_speed_verdict_is_the_check_at_that_speed():
    """The verdict at the seed's estimated C = 353 m/s, from the lattice's modes scaled by 353 / 5,
    equals the check run on a lattice of C = 353 m/s (same D_e); there even the bending load is
    quasi-static (its lowest mode 70 times higher)."""
    P353 = LatticeParams.from_wave_speed(C=modal.C_PHYSICAL, D_e=11e-4, a=A, p_over_E=3.0)
    for load in (through_thickness, bending):
        chk = modal.check(P, STRIP, A, STRIP_DRIVE, fibers=FIB, load=load, n_modes=12)
        direct = modal.check(P353, STRIP, A, STRIP_DRIVE, fibers=FIB, load=load, n_modes=12)
        assert chk.physical_lowest_hz == pytest.approx(direct.lowest_hz, rel=1e-8)
        assert chk.physical_error == pytest.approx(direct.error, rel=1e-6)
        assert chk.physical_holds
    assert chk.physical_lowest_hz == pytest.approx(chk.lowest_hz * modal.C_PHYSICAL / 5.0, rel=1e-12)


def test_straight_scroll_model_is_not_applied_with_fibers_rotating_through_the_wall(caplog):
    """With rotating fibers the scroll's filament bends, and the z-uniform model would zero the shares it
    puts on the bending modes: the check keeps the worst case and says why in its one line."""
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("auto", P, STRIP, A, STRIP_DRIVE, fibers=Fibers.rotating(),
                                       load="scroll")
    assert mode == "dynamic" and chk.load is None and chk.error is None
    assert chk.strain_error == chk.worst_error
    assert [r.message for r in caplog.records][0].startswith(
        "mechanics dynamic: no load model (the straight scroll's model needs fibers uniform through the wall")


def test_straight_scroll_model_is_not_applied_in_a_tissue_not_uniform_through_the_wall():
    """A strip whose top layer is cut back at one end: a real scroll there is not uniform through the
    wall, so the z-uniform model is not applied (worst case, with the reason); the uncut strip's mask,
    uniform through the wall, keeps the model."""
    cut = np.ones(STRIP, bool)
    cut[:10, :, -1] = False
    chk = modal.check(P, STRIP, A, STRIP_DRIVE, mask=cut, fibers=FIB, load="scroll")
    assert chk.load is None and "tissue uniform through the wall" in chk.note
    whole = modal.check(P, STRIP, A, STRIP_DRIVE, mask=np.ones(STRIP, bool), fibers=FIB, load="scroll",
                        n_modes=12)
    assert whole.load.startswith("one straight scroll") and whole.note == ""


def test_check_refuses_a_load_without_fibers_or_an_unknown_one():
    with pytest.raises(modal.ConfigError, match="fibers must be given with a load"):
        modal.check(P, STRIP, A, STRIP_DRIVE, load="scroll")
    with pytest.raises(modal.ConfigError, match="load must be one of scroll or a function, got 'spiral'"):
        modal.check(P, STRIP, A, STRIP_DRIVE, fibers=FIB, load="spiral")


@pytest.mark.slow
def test_seed_slab_scroll_leaves_its_plate_modes_alone():
    """The seed's slab (150 x 150 x 40 at 0.3 mm, fibers along x) on the check's 24 x 24 x 7 lattice: its
    three lowest modes within the estimate's stated 5 % of the 3a lattice's eigensolve (16.4, 24.4,
    32.7 Hz, docs/quasistatic.md), the lowest beside the scroll's drive; the z-uniform scroll has no share
    on the lowest (antisymmetric through the wall: zero by symmetry, round-off 1e-12), so the check keeps
    the quasi-static limit that the worst case refuses. About 15 s."""
    lp = LatticeParams.from_wave_speed(C=5.0, D_e=11e-4, a=3e-4, p_over_E=3.0)
    chk = modal.check(lp, (150, 150, 40), 3e-4, DRIVE, fibers=FIB, load="scroll")
    assert chk.modes_hz[:3] == pytest.approx([16.4, 24.4, 32.7], rel=0.05)
    assert chk.ratio < 1.1 and chk.shares[0] < 1e-12
    assert chk.holds and not modal.ModalCheck(chk.lowest_hz, DRIVE, chk.spacing, chk.shape, 0.0).holds


# -- the mode a scene runs -------------------------------------------------------------------------

def test_resolve_mode_cube_quasistatic_plate_dynamic(caplog):
    """auto without a load model: a cube (lowest mode about 7x a scroll's 16.7 Hz at the seed's
    material) runs quasi-static, a thin plate of the same material (bending near the scroll's
    frequency) dynamic, each said in one line; an explicit quasistatic on the plate is kept, said in one
    info line (quasi-static at the seed's estimated C = 353 m/s: the limit the seed intends), with a
    warning where even that fails (a drive of 100 kHz, above the plate's lowest mode at 353 m/s);
    dynamic needs no check."""
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("auto", P, (25, 25, 25), A, DRIVE)
    assert mode == "quasistatic" and chk.holds and chk.ratio > modal.MODE_RATIO
    assert sum("mechanics quasistatic" in r.message for r in caplog.records) == 1
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("auto", P, (31, 31, 4), A, DRIVE)
    assert mode == "dynamic" and not chk.holds
    assert [r.message.startswith("mechanics dynamic: no load model") for r in caplog.records] == [True]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("quasistatic", P, (31, 31, 4), A, DRIVE)
    assert mode == "quasistatic" and not chk.holds and chk.physical_holds
    assert [r.levelname for r in caplog.records] == ["INFO"]
    assert "the limit the seed intends" in caplog.records[0].message
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        mode, chk = modal.resolve_mode("quasistatic", P, (31, 31, 4), A, 1e5)
    assert mode == "quasistatic" and not chk.physical_holds
    assert [r.levelname for r in caplog.records] == ["WARNING"]
    assert modal.resolve_mode("dynamic", P, (31, 31, 4), A, DRIVE) == ("dynamic", None)


def test_resolve_mode_falls_back_on_a_tissue_too_thin_for_the_estimate(caplog):
    """A sheet one cube thick in a 40^3 box: the estimate's lattice (2.3 cells apart) samples one node
    layer of it, no cube, so there is no verdict: auto takes the safe dynamic mode and an explicit
    quasistatic is kept, each with one warning naming the reason; without a mask the error is raised."""
    mask = np.zeros((40, 40, 40), bool)
    mask[:, :, :2] = True
    for asked, got in (("auto", "dynamic"), ("quasistatic", "quasistatic")):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
            res = modal.resolve_mode(asked, P, mask.shape, A, DRIVE, mask, fibers=FIB, load="scroll")
        assert res == (got, None)
        assert [r.levelname for r in caplog.records] == ["WARNING"]
        assert f"mechanics {got}: no modal check" in caplog.records[0].message


def test_scene_records_the_resolved_mode(tmp_path, caplog):
    """scroll_cube --quick at its balanced preset (mechanics_mode auto): the 24 x 24 x 6 plate's lowest
    mode is 3.3 times the scroll's frequency, so the worst case would refuse the quasi-static limit, but
    its straight scroll with fibers along x is symmetric through the thickness and leaves the bending
    modes alone: quasi-static, no substep, said in one line and in NAME.json."""
    from emtaichi.apps.registry import find_scene

    with caplog.at_level(logging.INFO, logger="emtaichi.mechanics.modal"):
        res = find_scene("scroll_cube").execute(tmp_path / "q", quick=True,
                                                overrides={"t_end": 0.57, "t_analysis": 0.51})
    s = json.loads(res.json.read_text())
    assert s["config"]["mechanics_mode"] == "auto"
    assert s["mechanics_mode"] == "quasistatic"
    chk = s["modal_check"]
    assert chk["load"].startswith("one straight scroll") and chk["holds"] is True
    assert chk["ratio"] < modal.MODE_RATIO and chk["strain_error"] <= modal.BUDGET
    assert chk["strain_shares"][0] < 1e-9 and chk["physical_holds"] is True
    assert s["cost"]["mech_substeps"] == 0
    lines = [r.message for r in caplog.records if r.message.startswith("mechanics ")]
    assert len(lines) == 1 and lines[0].startswith("mechanics quasistatic: one straight scroll")
