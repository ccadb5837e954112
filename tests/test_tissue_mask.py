"""A tissue mask in the excitation (Excitation(mask=...)): no flux through the mask's boundary.

- A mask equal to the box gives the unmasked lattice's states bit for bit (3D, rotating fibers, whose
  cross terms use the mirror neighbours at the mask's edge exactly as at the box's).
- A mask that is a sub-box of the lattice gives the smaller box simulated without a mask, bit for bit:
  the mask's edge is a no-flux boundary exactly like the box's.
- Pure diffusion on a random connected mask conserves sum(U) over the tissue to round-off, and the
  nodes off the tissue stay at 0.
- One-node bridges (which the random masks' opening removes): a chain of single nodes joining two
  blocks conserves sum(U), keeps the maximum principle and conducts.
- A wave started in one arm of an L-shaped mask reaches every tissue node (the mask is connected) and
  no node off it.
- Bad masks (wrong shape, empty, disconnected, values other than 0 and 1) are refused in one line.
"""
import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers

DX, DT = 0.3e-3, 0.1e-3


def _run(ti, shape, mask, steps, fibers=None, precision="f64", stim=None, kinetics=True, U0=None):
    from emtaichi.excitation.karma import Excitation

    ex = Excitation(shape, DX, fibers=fibers or Fibers.rotating(0.0, np.pi / 2), precision=precision,
                    mask=mask, kinetics=kinetics)
    if U0 is not None:
        ex.set_state(U=U0)
    if stim is not None:
        ex.stimulate_box(*stim, 3.0)
    ex.check_dt(DT)
    ex.step(DT, steps)
    return ex.state()


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_a_mask_equal_to_the_box_is_bit_for_bit(precision, request):
    ti = request.getfixturevalue(f"ti_{precision}")
    shape = (14, 12, 5)
    stim = ((0, 0, 0), (3, 12, 5))
    ref = _run(ti, shape, None, 150, precision=precision, stim=stim)
    got = _run(ti, shape, np.ones(shape, bool), 150, precision=precision, stim=stim)
    for k in ("U", "v", "Ta"):
        assert np.array_equal(got[k], ref[k]), k
    assert ref["U"].max() > 1.0   # the wave is under way


def test_a_sub_box_mask_is_the_smaller_box(ti_f64):
    """Tissue in x < 9 of a 14-node lattice: the same as a 9-node lattice (the mask's edge between x = 8
    and 9 is no-flux, its cross terms mirrored), bit for bit."""
    stim = ((0, 0, 0), (3, 12, 5))
    mask = np.zeros((14, 12, 5), bool)
    mask[:9] = True
    got = _run(ti_f64, (14, 12, 5), mask, 200, stim=stim)
    ref = _run(ti_f64, (9, 12, 5), None, 200, stim=stim)
    for k in ("U", "v", "Ta"):
        assert np.array_equal(got[k][:9], ref[k]), k
        assert np.all(got[k][9:] == 0.0), k


def _random_connected_mask(rng, shape):
    from scipy.ndimage import binary_opening, label

    m = rng.random(shape) > 0.35
    m = binary_opening(m, iterations=1) | np.pad(np.ones((shape[0] - 4, 2, shape[2]), bool),
                                                  ((2, 2), (3, shape[1] - 5), (0, 0)))
    lab, n = label(m)
    sizes = np.bincount(lab.ravel())[1:]
    return lab == 1 + int(np.argmax(sizes))


def test_pure_diffusion_conserves_u_on_a_random_mask(ti_f64):
    rng = np.random.default_rng(7)
    shape = (16, 14, 4)
    mask = _random_connected_mask(rng, shape)
    U0 = np.where(mask, rng.random(shape), 0.0)
    got = _run(ti_f64, shape, mask, 300, kinetics=False, U0=U0)
    # 300 steps of sums of ~500 values in f64: round-off well below 1e-12 of the total
    assert abs(got["U"][mask].sum() - U0.sum()) <= 1e-12 * U0.sum()
    assert np.all(got["U"][~mask] == 0.0)
    assert got["U"][mask].std() < 0.5 * U0[mask].std()   # it did diffuse


def _bridged_mask(shape=(13, 6, 3)):
    """Two 4 x 6 x 3 blocks (x < 4 and x > 8) joined by a chain of single nodes (x = 4..8 at y = 2,
    z = 1: each has only its two chain neighbours), and a dangling node (6, 3, 1) on the chain with one
    neighbour only."""
    m = np.zeros(shape, bool)
    m[:4] = True
    m[9:] = True
    m[4:9, 2, 1] = True                       # the one-node bridge
    m[6, 3, 1] = True                         # a dangling node on the bridge: one neighbour only
    return m


def test_one_node_bridges_conserve_u_and_conduct(ti_f64):
    """The random masks' opening removes one-node bridges; here a chain of single nodes joins two
    blocks and a node dangles from it. Pure diffusion (fibers along x: no cross terms, so the explicit
    scheme is monotone): sum(U) over the tissue is conserved to round-off, U stays within its initial
    range [0, 1] (the maximum principle), nothing leaves the tissue, and block B, at 0 at first, gains
    U through the bridge, block A losing as much."""
    mask = _bridged_mask()
    U0 = np.zeros(mask.shape)
    U0[:4] = 1.0
    got = _run(ti_f64, mask.shape, mask, 400, fibers=Fibers.uniform(0.0), kinetics=False, U0=U0)
    U = got["U"]
    assert abs(U[mask].sum() - U0.sum()) <= 1e-12 * U0.sum()
    assert np.all(U[~mask] == 0.0)
    assert U[mask].min() >= -1e-15 and U[mask].max() <= 1.0 + 1e-15
    gained = U[9:].sum()
    assert gained > 1e-6 and U[:4].sum() < U0.sum() - gained + 1e-9
    assert 0.0 < U[6, 3, 1] < 1.0                              # the dangling node takes part
    # with rotating fibers (cross terms mirrored at every edge of the chain) the sum is still conserved
    rot = _run(ti_f64, mask.shape, mask, 400, kinetics=False, U0=U0)
    assert abs(rot["U"][mask].sum() - U0.sum()) <= 1e-12 * U0.sum() and np.all(rot["U"][~mask] == 0.0)


def test_a_wave_fills_an_l_shaped_tissue_and_nothing_else(ti_f32):
    shape = (30, 30, 3)
    mask = np.zeros(shape, bool)
    mask[:10] = True              # the L: a column of the lattice and a row
    mask[:, :10] = True
    from emtaichi.excitation.karma import Excitation

    ex = Excitation(shape, DX, fibers=Fibers.uniform(0.3), precision="f32", mask=mask,
                    track_activation=True)
    ex.stimulate_box((0, 25, 0), (10, 30, 3), 3.0)   # the far end of one arm
    ex.check_dt(DT)
    ex.step(DT, 1500)
    t_act = ex.t_act.to_numpy()
    stimulated = np.zeros(shape, bool)   # set above threshold by the stimulus: no crossing in a step
    stimulated[:10, 25:] = True
    assert np.all(t_act[mask & ~stimulated] >= 0) and np.all(t_act[~mask] < 0)
    assert np.all(ex.U.to_numpy()[~mask] == 0.0)


def test_bad_masks_are_refused_in_one_line(ti_f32):
    from emtaichi.excitation.karma import Excitation

    shape = (10, 10, 3)
    cases = [(np.ones((10, 9, 3), bool), "mask must have the lattice's shape (10, 10, 3), got (10, 9, 3)"),
             (np.zeros(shape, bool), "mask has no tissue"),
             (np.pad(np.ones((2, 10, 3), bool), ((0, 8), (0, 0), (0, 0))) | np.pad(
                 np.ones((2, 10, 3), bool), ((8, 0), (0, 0), (0, 0))), "mask has 2 disconnected parts"),
             (np.full(shape, 0.5), "mask must hold 0 and 1 (or booleans, True: tissue), got 0.5")]
    for mask, msg in cases:
        with pytest.raises(ConfigError) as e:
            Excitation(shape, DX, precision="f32", mask=mask)
        assert msg in str(e.value) and "\n" not in str(e.value)


def test_scroll_3d_ep_in_the_example_wedge(tmp_path, capsys, wedge_tool):
    """scroll_3d_ep --quick in the example tissue (scenes/make_wedge_tissue.py: a curved wall tapering
    from 6 to 3 layers): the box's S1-S2 scroll forms there too (one phase singularity on the tissue's
    top and on its bottom in every late sample), no node off the tissue ever leaves rest, the record
    keeps the mask, and emtaichi plot redraws the figure pixel for pixel. A mask of another shape is
    refused in one line before anything is written."""
    import json

    import h5py
    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main as cli_main
    from emtaichi.apps.registry import find_scene

    mod = wedge_tool
    mask = mod.wedge(50, 50, 6)
    np.save(tmp_path / "wedge.npy", mask)
    scene = find_scene("scroll_3d_ep")
    res = scene.execute(tmp_path / "o", quick=True, rerun=False, overrides={"mask": str(tmp_path / "wedge.npy")})
    s = json.loads(res.json.read_text())
    assert s["tips_top_min"] == s["tips_top_max"] == 1 and s["tips_bottom_min"] == s["tips_bottom_max"] == 1
    assert s["tissue_nodes"] == int(mask.sum()) and np.isfinite(s["rotation_period_top_s"])
    with h5py.File(res.h5) as f:
        assert np.array_equal(f["analysis/tissue"][()].astype(bool), mask)
        U = f["fields/U"][()]
    assert np.all(U[:, ~mask] == 0.0) and U[:, mask].max() > 3.0
    assert cli_main(["plot", str(res.h5), "--out", str(tmp_path / "again.png")]) == 0
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "again.png"), mpimg.imread(res.png))
    np.save(tmp_path / "small.npy", mask[:, :40])
    capsys.readouterr()
    assert scene.main(["--quick", "--set", f"mask={tmp_path / 'small.npy'}", "--out", str(tmp_path / "n")],
                      exit=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("must have the lattice's shape (50, 50, 6), got (50, 40, 6)"), err
    assert not (tmp_path / "n").exists()


# ------------------------------------------------------------------------------- a fiber field
def test_a_fiber_field_equal_to_the_layers_gives_their_states(ti_f64):
    """Per-node angles equal to the rotating layers' angles: the same lattice to round-off (the field
    takes the face sums everywhere, the layers the collapsed stencil inside; pure diffusion, 300 steps,
    f64: within 1e-12 of U's range)."""
    shape = (12, 10, 5)
    fib = Fibers.rotating(0.0, np.pi / 2)
    rng = np.random.default_rng(2)
    U0 = rng.random(shape)
    ref = _run(ti_f64, shape, None, 300, fibers=fib, kinetics=False, U0=U0)
    from emtaichi.excitation.karma import Excitation

    angles = np.broadcast_to(fib.layer_angles(shape[2])[None, None, :], shape).copy()
    ex = Excitation(shape, DX, fibers=fib, precision="f64", kinetics=False, fiber_angles=angles)
    ex.set_state(U=U0)
    ex.check_dt(DT)
    ex.step(DT, 300)
    assert np.abs(ex.U.to_numpy() - ref["U"]).max() <= 1e-12


def test_a_random_fiber_field_conserves_u_on_a_mask(ti_f64):
    """Each face carries the mean of its two nodes' tensors, the same from both sides: pure diffusion
    with random angles on a random mask conserves the tissue's U to round-off."""
    rng = np.random.default_rng(5)
    shape = (16, 14, 4)
    mask = _random_connected_mask(rng, shape)
    from emtaichi.excitation.karma import Excitation

    ex = Excitation(shape, DX, precision="f64", kinetics=False, mask=mask,
                    fiber_angles=rng.uniform(-np.pi, np.pi, shape))
    U0 = np.where(mask, rng.random(shape), 0.0)
    ex.set_state(U=U0)
    ex.check_dt(DT)
    ex.step(DT, 300)
    U = ex.U.to_numpy()
    assert abs(U[mask].sum() - U0.sum()) <= 1e-12 * U0.sum() and np.all(U[~mask] == 0.0)


def test_a_sheet_with_two_fiber_directions_conducts_at_each_ones_speed(ti_f32):
    """A 2D sheet with fibers along x for y < 30 nodes and along y above, a plane wave launched from the
    y = 0 edge: the front stays planar (no x dependence), so away from the interface and the far edge
    each half's front moves at the speed of a uniform sheet with its fibers: across them below, along
    them above: a 1D problem in y, where the interface's mean tensors touch only its own faces. Against
    the uniform sheets' own activation maps within 1e-3 (measured 5e-6)."""
    from emtaichi.analysis.activation import conduction_velocity
    from emtaichi.excitation.karma import Excitation

    shape = (40, 80)
    angles = np.zeros(shape)
    angles[:, 40:] = np.pi / 2

    def t_act(**kw):
        ex = Excitation(shape, DX, precision="f32", track_activation=True, **kw)
        ex.stimulate_box((0, 0), (40, 3), 3.0)
        ex.check_dt(DT)
        ex.step(DT, 2500)
        return ex.t_act.to_numpy().astype(np.float64)

    xs, ys = np.arange(40) * DX, np.arange(80) * DX
    mixed = t_act(fiber_angles=angles)
    across = t_act(fibers=Fibers.uniform(0.0))
    along = t_act(fibers=Fibers.uniform(np.pi / 2))
    cols = slice(5, 35)

    def speed(t, rows):
        sp, _ = conduction_velocity(t, (xs, ys), radius=2)
        return float(np.nanmedian(sp[cols, rows]))

    below, above = slice(10, 32), slice(52, 72)
    assert np.all(mixed[:, 3:] >= 0)   # every node past the stimulated rows activated
    assert speed(mixed, below) == pytest.approx(speed(across, below), rel=1e-3)
    assert speed(mixed, above) == pytest.approx(speed(along, above), rel=1e-3)
    assert speed(along, above) > 1.8 * speed(across, below)   # the anisotropy is there


def test_bad_fiber_fields_are_refused_in_one_line(ti_f32):
    from emtaichi.excitation.karma import Excitation

    shape = (10, 10, 3)
    bad = np.zeros(shape)
    bad[2, 3, 1] = np.nan
    for angles, msg in ((np.zeros((10, 10)), "fiber_angles must have the lattice's shape (10, 10, 3), got (10, 10)"),
                        (bad, "fiber_angles has 1 non-finite values on the tissue, the first at node (2, 3, 1)")):
        with pytest.raises(ConfigError) as e:
            Excitation(shape, DX, precision="f32", fiber_angles=angles)
        assert msg in str(e.value)


def test_a_fiber_field_of_vectors_is_their_angles_and_bad_vectors_are_refused(tmp_path):
    """Fiber vectors (2 or 3 components, any length) read as their in-plane angles; a zero, a
    non-finite or an out-of-plane vector on the tissue is refused in one line naming the node, and off
    the tissue any value is ignored."""
    from emtaichi.record.movie_files import load_fiber_field

    shape = (5, 4, 3)
    rng = np.random.default_rng(8)
    th = rng.uniform(-np.pi, np.pi, shape)
    r = rng.uniform(0.5, 2.0, shape)
    np.save(tmp_path / "v2.npy", np.stack([r * np.cos(th), r * np.sin(th)], -1))
    np.save(tmp_path / "v3.npy", np.stack([r * np.cos(th), r * np.sin(th), np.zeros(shape)], -1))
    for name in ("v2.npy", "v3.npy"):
        got = load_fiber_field(str(tmp_path / name), shape)
        assert np.allclose(np.exp(1j * got), np.exp(1j * th), atol=1e-12)
    mask = np.ones(shape, bool)
    mask[4] = False
    cases = (((1, 2, 0), [0.0, 0.0, 0.0], "1 fiber vectors on the tissue have zero length, the first at node "
              "(1, 2, 0)"),
             ((0, 3, 2), [np.nan, 1.0, 0.0], "1 fiber vectors on the tissue are not finite, the first at node "
              "(0, 3, 2)"),
             ((2, 0, 1), [1.0, 0.0, 0.5], "1 fiber vectors on the tissue leave the (x, y) plane, the first at "
              "node (2, 0, 1)"))
    for node, vec, msg in cases:
        v = np.stack([np.cos(th), np.sin(th), np.zeros(shape)], -1)
        v[4] = 0.0                                    # off the tissue: ignored
        v[node] = vec
        np.save(tmp_path / "bad.npy", v)
        with pytest.raises(ConfigError) as e:
            load_fiber_field(str(tmp_path / "bad.npy"), shape, mask)
        assert str(e.value).startswith("fiber_field ") and msg in str(e.value)


def test_scroll_3d_ep_with_the_wedges_fiber_field(tmp_path, capsys, wedge_tool):
    """scroll_3d_ep --quick in the wedge with its fiber field (angles rotating -60 to 60 degrees through
    the wall's local thickness): the run uses the field (its summary says so), nothing leaves the
    tissue, and its stability bound is the field's largest tensor entries' (no larger than the uniform
    fibers'). A field that is not angles is refused in one line before anything is written."""
    import json

    import h5py

    from emtaichi.apps.registry import find_scene

    mod = wedge_tool
    mask = mod.wedge(50, 50, 6)
    fib = mod.rotating_fibers(mask)
    np.save(tmp_path / "wedge.npy", mask)
    np.save(tmp_path / "fibers.npy", fib)
    scene = find_scene("scroll_3d_ep")
    res = scene.execute(tmp_path / "o", quick=True, rerun=False,
                        overrides={"mask": str(tmp_path / "wedge.npy"), "fiber_field": str(tmp_path / "fibers.npy")})
    s = json.loads(res.json.read_text())
    plain = find_scene("scroll_3d_ep").execute(tmp_path / "p", quick=True, rerun=False)
    assert s["fibers"] == "field fibers.npy" and s["dt_max_s"] <= json.loads(plain.json.read_text())["dt_max_s"]
    with h5py.File(res.h5) as f:
        assert np.all(f["fields/U"][()][:, ~mask] == 0.0)
    capsys.readouterr()
    assert scene.main(["--quick", "--set", f"fiber_field={tmp_path / 'wedge.npy'}", "--out", str(tmp_path / "n")],
                      exit=False) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("must hold angles in radians, got dtype bool")
    assert not (tmp_path / "n").exists()
