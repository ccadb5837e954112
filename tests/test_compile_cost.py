"""The compile cost of a run: kernel variants, counted by Taichi's own kernel objects (issue 31, item 12).

Every kernel variant a process builds costs its Python front end again in every process, and a load
from the offline cache (emtaichi.apps.kernel_census, docs/hard_cases.md). Taichi's field.to_numpy(),
from_numpy() and fill() build one variant per field; emtaichi.core.fieldcopy copies a group of fields
with one. These tests count variants (KernelCensus wraps the Kernel method that builds them) and
assert the bound the design guarantees: the copies of a subsystem do not grow with its fields. No
timing is asserted.
"""

import numpy as np
import pytest

from emtaichi.core.fibers import Fibers
from emtaichi.apps.kernel_census import KernelCensus


def _fields(ti):
    """Fields of every kind fieldcopy handles: scalar, vector, matrix; f32, f64, i8, i32; 1 to 4 axes."""
    return [ti.field(ti.f32, shape=(3, 4, 5)), ti.Vector.field(3, ti.f32, shape=(3, 4, 5, 9)),
            ti.field(ti.i8, shape=(2, 3)), ti.Matrix.field(2, 3, ti.f64, shape=7),
            ti.Vector.field(8, ti.f64, shape=4), ti.field(ti.i32, shape=(6,)),
            ti.Vector.field(2, ti.f32, shape=(2, 2)), ti.field(ti.f64, shape=(2, 3, 2))]


def _values(fields, seed):
    """Random values exact in each field's dtype (integers within int8)."""
    from taichi.lang.util import to_numpy_type

    from emtaichi.core.fieldcopy import numpy_shape

    rng = np.random.default_rng(seed)
    out = []
    for f in fields:
        shape, dt = numpy_shape(f), np.dtype(to_numpy_type(f.dtype))
        out.append(rng.integers(-100, 100, shape).astype(dt) if dt.kind == "i" else rng.random(shape).astype(dt))
    return out


def test_a_group_copy_is_taichis_copy_bit_for_bit(ti_f32):
    """to_numpy / from_numpy / fill of a group of mixed fields (None entries skipped) give what Taichi's
    own per-field copies give, dtype, shape and bits (the independent reference)."""
    from emtaichi.core import fieldcopy

    ti = ti_f32
    fields = _fields(ti)
    vals = _values(fields, 1)
    group = fields[:3] + [None] + fields[3:]
    fieldcopy.from_numpy(group, vals[:3] + [None] + vals[3:])
    for f, v in zip(fields, vals):
        got = f.to_numpy()
        assert got.dtype == v.dtype and np.array_equal(got, v)
    for f, v in zip(fields, _values(fields, 2)):
        f.from_numpy(v)
    out = fieldcopy.to_numpy(group)
    assert out[3] is None
    for f, a in zip(fields, out[:3] + out[4:]):
        ref = f.to_numpy()
        assert a.dtype == ref.dtype and a.shape == ref.shape and np.array_equal(a, ref)
    fieldcopy.fill(group, [1.5, -2, 7, 0, 3, 0.25, -9, 4, 2.5])
    for f, val in zip(fields, [1.5, -2, 7, 3, 0.25, -9, 4, 2.5]):
        ref = np.full(f.to_numpy().shape, val, f.to_numpy().dtype)
        assert np.array_equal(f.to_numpy(), ref)
    with pytest.raises(ValueError, match=r"shape \(2, 2\).*field of shape \(3, 4, 5\)"):
        fieldcopy.from_numpy(fields[:1], [np.zeros((2, 2), np.float32)])


def test_a_group_is_one_variant_however_many_fields(ti_f32):
    """Copying 1, 3 or 8 fields is one kernel variant each way (Taichi's own: one per field); copying
    the same group again builds none."""
    from emtaichi.core import fieldcopy

    fields = _fields(ti_f32)
    for n in (1, 3, 8):
        group, vals = fields[:n], _values(fields[:n], n)
        with KernelCensus() as census:
            fieldcopy.from_numpy(group, vals)
            fieldcopy.to_numpy(group)
            fieldcopy.fill(group, [0] * n)
        assert census.count() == 3, census.table()
        with KernelCensus() as again:
            fieldcopy.to_numpy(group)
        assert again.count() == 0
    with KernelCensus() as taichi_own:
        for f in fields:
            f.to_numpy()
    assert taichi_own.count(copies=True) == len(fields)   # what the group replaces


def _copies(census):
    """Variants of Taichi's copies and of fieldcopy's kernels (the copies), by count."""
    return census.count(copies=True) + sum(census.count(name=k) for k in ("_k_to_flat", "_k_from_flat",
                                                                          "_k_fill"))


def _subsystem_copies(ti, masked: bool) -> tuple:
    """Copy variants built by an Excitation and a Lattice through construction, reset, set_state (the
    excitation's: the lattice's would compile its step), a checkpoint's state_dict and
    load_state_dict, the frames' state() and the energies: a plain box, or a masked one with a fiber
    field (three more constant fields in the lattice, three in the excitation)."""
    from emtaichi.excitation.karma import Excitation
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    shape = (6, 5, 4)
    mask = ang = None
    if masked:
        mask = np.ones(shape, bool)
        mask[4:, 3:, :] = False
        ang = np.broadcast_to(np.linspace(-1.0, 1.0, shape[2]), shape).copy()
    counts = []
    with KernelCensus() as census:
        ex = Excitation(shape, 3e-4, fibers=Fibers.rotating(), precision="f64", track_activation=True,
                        mask=mask, fiber_angles=ang)
        ex.set_state(np.ones(shape), np.zeros(shape), np.zeros(shape))
        ex.load_state_dict(ex.state_dict())
        ex.state()
        ex.reset()
    counts.append(_copies(census))
    with KernelCensus() as census:
        lat = Lattice(LatticeParams.seed_slab(), shape, Fibers.rotating(), precision="f64", active=True,
                      mask=mask, fiber_angles=ang, clamp={"x-": "xyz"})
        lat.set_boundary("x-", (1e-6, 0.0, 0.0))
        lat.load_state_dict(lat.state_dict())
        lat.kinetic_energy()
        lat.energy()
        lat.internal_force()
    counts.append(_copies(census))
    return tuple(counts), census


def test_a_subsystems_copies_do_not_grow_with_its_fields(ti_f64):
    """The Excitation's copy variants (6: its constants, the rest state, set_state, a checkpoint out
    and in, the frames' state()) and the Lattice's (7: its constants, the boundary values, a
    checkpoint out and in, each energy, the internal force) are as many with a mask and a fiber field
    (six more constant fields between them) as without, one per operation, and none is Taichi's
    per-field copy."""
    plain, census = _subsystem_copies(ti_f64, masked=False)
    masked, census_masked = _subsystem_copies(ti_f64, masked=True)
    assert plain == masked == (6, 7), (plain, masked, census_masked.table())
    assert census.count(copies=True) == census_masked.count(copies=True) == 0, census_masked.sites()


def test_the_memoised_source_positions_are_taichis_own(ti_f32):
    """emtaichi.run.taichi_frontend memoises Taichi's per-node source-position message (about half of a
    kernel's front end): every message it returns while a kernel with a ti.func at three call sites,
    blocks and multi-line statements is transformed equals the one Taichi formats itself, so the IR
    and its offline-cache key are unchanged; most come from the memo; installing twice is one install."""
    from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext as Ctx

    from emtaichi.run import taichi_frontend

    ti = ti_f32
    assert taichi_frontend.install() and taichi_frontend.install() and taichi_frontend.installed()
    memoised = Ctx.get_pos_info
    original = memoised._emtaichi_original
    assert not getattr(original, "_emtaichi_memo", False)
    seen = {"calls": 0, "differ": 0}
    positions = set()

    def checked(ctx, node):
        got = memoised(ctx, node)
        positions.add(taichi_frontend._key(ctx, node))
        seen["calls"] += 1
        seen["differ"] += got != original(ctx, node)
        return got

    x = ti.field(ti.f32, shape=(5, 4))

    @ti.func
    def bump(i, j, w):
        s = 0.0
        if i > j:
            s = (w * i
                 + j)
        else:
            for k in range(j):
                s += w
        return s

    @ti.kernel
    def k3(w: ti.f32):
        for i, j in x:
            x[i, j] = bump(i, j, w) + bump(j, i, w) \
                + bump(i, i, 2 * w)

    Ctx.get_pos_info = checked
    try:
        k3(0.5)
    finally:
        Ctx.get_pos_info = memoised
    assert seen["calls"] > 50 and seen["differ"] == 0, seen
    assert len(positions) < 0.6 * seen["calls"]   # the ti.func's positions recur at each call site
    ref = np.zeros((5, 4), np.float32)
    for i in range(5):
        for j in range(4):
            def b(i, j, w):
                return np.float32(w * i + j) if i > j else np.float32(w * j)
            ref[i, j] = b(i, j, 0.5) + b(j, i, 0.5) + b(i, i, 1.0)
    assert np.array_equal(x.to_numpy(), ref)
