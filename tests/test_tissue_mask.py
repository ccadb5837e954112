"""A tissue mask in the excitation (Excitation(mask=...)): no flux through the mask's boundary.

- A mask equal to the box gives the unmasked lattice's states bit for bit (3D, rotating fibers, whose
  cross terms use the mirror neighbours at the mask's edge exactly as at the box's).
- A mask that is a sub-box of the lattice gives the smaller box simulated without a mask, bit for bit:
  the mask's edge is a no-flux boundary exactly like the box's.
- Pure diffusion on a random connected mask conserves sum(U) over the tissue to round-off, and the
  nodes off the tissue stay at 0.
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


def test_scroll_3d_ep_in_the_example_wedge(tmp_path, capsys):
    """scroll_3d_ep --quick in the example tissue (scenes/make_wedge_tissue.py: a curved wall tapering
    from 6 to 3 layers): the box's S1-S2 scroll forms there too (one phase singularity on the tissue's
    top and on its bottom in every late sample), no node off the tissue ever leaves rest, the record
    keeps the mask, and emtaichi plot redraws the figure pixel for pixel. A mask of another shape is
    refused in one line before anything is written."""
    import importlib.util
    import json
    from pathlib import Path

    import h5py
    import matplotlib.image as mpimg

    from emtaichi.apps.cli import main as cli_main
    from emtaichi.apps.registry import find_scene

    spec = importlib.util.spec_from_file_location(
        "_wedge", Path(__file__).resolve().parents[1] / "scenes" / "make_wedge_tissue.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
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
