"""Copies between groups of Taichi fields and numpy arrays in one kernel per group.

Taichi's own ``field.to_numpy()``, ``from_numpy()`` and ``fill()`` take the field as a template: every
distinct field is a kernel variant of its own, whose Python front end (the AST transform into Taichi's
IR) runs again in every process, and whose compiled code is loaded from the offline cache one module at
a time, even when the cache holds it (about 10 ms of front end and 20 to 90 ms of cache load per field
on the 2-core machine: ``docs/hard_cases.md``, "compile cost"). A run that copies 50 distinct fields
pays for 50 variants.

Here a *group* of fields (a tuple, in a fixed order) is copied by one kernel variant of one parallel
loop (one task: the cache's load costs per task, so a task per field would keep most of the cost): the
fields are the kernel's template argument together, and their values pass through one flat numpy buffer (an
ndarray argument, which makes no new variant per array). So the variants grow with the number of
distinct groups a subsystem copies (its state, its parameters), not with its fields. The buffer is the
fields' common numpy dtype, or float64 when they differ (float32, int8 and int32 values are exact in
it), so a copy is exact both ways.

Fields of any shape, scalar or vector/matrix, may be grouped; a ``None`` entry is skipped (a switched-off
effect's field).
"""

# no ``from __future__ import annotations``: Taichi reads the kernels' annotations as objects
import contextlib
import math
import warnings
from typing import Sequence

import numpy as np
import taichi as ti

__all__ = ["to_numpy", "from_numpy", "fill", "numpy_shape"]

#: the flat buffer is indexed with 32-bit integers
_MAX_ITEMS = 2 ** 31 - 1


def numpy_shape(f) -> tuple:
    """Shape of ``f.to_numpy()`` without the copy: the field's shape, then a vector's or matrix's."""
    from taichi.lang.matrix import MatrixField

    if isinstance(f, MatrixField):
        return tuple(f.shape) + ((f.n,) if getattr(f, "ndim", 2) == 1 else (f.n, f.m))
    return tuple(f.shape)


def _layout(fields) -> tuple:
    """Static ``(offset in the flat buffer, components per entry, field shape)`` of each field, and
    the buffer's length."""
    out, off = [], 0
    for f in fields:
        shape = numpy_shape(f)
        out.append((off, math.prod(shape[len(f.shape):]), tuple(f.shape)))
        off += math.prod(shape)
    if off > _MAX_ITEMS:
        raise ValueError(f"a field group of {off} values exceeds the flat buffer's {_MAX_ITEMS}")
    return tuple(out), off


def _flat_dtype(fields) -> np.dtype:
    from taichi.lang.util import to_numpy_type

    kinds = {np.dtype(to_numpy_type(f.dtype)) for f in fields}
    one = kinds.pop() if len(kinds) == 1 else None
    return one if one in _TI_TYPES else np.dtype(np.float64)


def _kind(f) -> int:
    """0: a scalar field, 1: a vector field, 2: a matrix field."""
    return 0 if not hasattr(f, "n") else (1 if getattr(f, "ndim", 2) == 1 else 2)


def _plan(fields) -> tuple:
    """Static per-field plan of a copy kernel: ``(offset in the flat buffer, entries, index terms,
    components)``; an index term ``(stride, size)`` gives one axis' index of row-major entry ``i`` as
    ``i // stride % size``; a component is ``()`` (a scalar), ``(p,)`` or ``(p, q)``."""
    layout, _ = _layout(fields)
    out = []
    for f, (off, ncomp, shape) in zip(fields, layout):
        terms = tuple((math.prod(shape[d + 1:]), shape[d]) for d in range(len(shape)))
        kind = _kind(f)
        comps = ((),) if kind == 0 else (tuple((p,) for p in range(f.n)) if kind == 1
                                        else tuple((p, q) for p in range(f.n) for q in range(f.m)))
        out.append((off, math.prod(shape), terms, comps))
    return tuple(out)


def _entry_index(i, terms):
    """The field index of row-major entry ``i`` (an expression; terms of :func:`_plan`), built when
    the kernel is transformed (a plain function is cheaper to transform than a ``ti.func``)."""
    return ti.Vector([i // stride % size for stride, size in terms])


def _largest(plan) -> int:
    """Entries of the group's largest field: the copy kernels' one loop runs over them."""
    return max(entries for _, entries, _, _ in plan)


# one parallel loop over the entries of the largest field, each field's copy under a static branch:
# a group is one task, whose load from the offline cache costs about as much as one field's (a task
# per field, even in one kernel, costs each its own: 0.41 s against 0.12 s for 8 vector fields). The
# body is kept short: its Python front end runs in every process. ``flat``'s element type is
# ``ftype``; the values are cast exactly to and from it


@ti.kernel
def _k_to_flat(fields: ti.template(), plan: ti.template(), ftype: ti.template(),
               flat: ti.types.ndarray(ndim=1)):
    for i in range(ti.static(_largest(plan))):
        for k in ti.static(range(len(fields))):
            if ti.static(plan[k][1] == _largest(plan)) or i < ti.static(plan[k][1]):
                x = fields[k][_entry_index(i, plan[k][2])]
                base = ti.static(plan[k][0]) + i * ti.static(len(plan[k][3]))
                for c in ti.static(range(len(plan[k][3]))):
                    if ti.static(plan[k][3][c] == ()):
                        flat[base] = ti.cast(x, ftype)
                    else:
                        flat[base + c] = ti.cast(x[ti.static(plan[k][3][c])], ftype)


@ti.kernel
def _k_from_flat(fields: ti.template(), plan: ti.template(), flat: ti.types.ndarray(ndim=1)):
    for i in range(ti.static(_largest(plan))):
        for k in ti.static(range(len(fields))):
            if ti.static(plan[k][1] == _largest(plan)) or i < ti.static(plan[k][1]):
                I = _entry_index(i, plan[k][2])
                base = ti.static(plan[k][0]) + i * ti.static(len(plan[k][3]))
                for c in ti.static(range(len(plan[k][3]))):
                    if ti.static(plan[k][3][c] == ()):
                        fields[k][I] = ti.cast(flat[base], fields[k].dtype)
                    else:
                        fields[k][I][ti.static(plan[k][3][c])] = ti.cast(flat[base + c], fields[k].dtype)


@ti.kernel
def _k_fill(fields: ti.template(), plan: ti.template(), values: ti.template()):
    for i in range(ti.static(_largest(plan))):
        for k in ti.static(range(len(fields))):
            if ti.static(plan[k][1] == _largest(plan)) or i < ti.static(plan[k][1]):
                I = _entry_index(i, plan[k][2])
                for c in ti.static(range(len(plan[k][3]))):
                    if ti.static(plan[k][3][c] == ()):
                        fields[k][I] = ti.cast(values[k], fields[k].dtype)
                    else:
                        fields[k][I][ti.static(plan[k][3][c])] = ti.cast(values[k], fields[k].dtype)


_TI_TYPES = {np.dtype(np.float64): ti.f64, np.dtype(np.float32): ti.f32, np.dtype(np.int32): ti.i32,
             np.dtype(np.int8): ti.i8, np.dtype(np.int64): ti.i64, np.dtype(np.uint8): ti.u8}


@contextlib.contextmanager
def _quiet():
    """Silence Taichi's warning that a kernel calls a plain function (:func:`_entry_index`: meant)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message='.*non-taichi function "_entry_index"',
                                category=SyntaxWarning)
        yield


def _present(fields: Sequence) -> tuple:
    return tuple(f for f in fields if f is not None)


def to_numpy(fields: Sequence) -> list:
    """Numpy copies of ``fields`` (``None`` entries give ``None``), each of the shape and dtype that
    ``field.to_numpy()`` gives, copied by one kernel variant per distinct group."""
    group = _present(fields)
    if not group:
        return [None] * len(fields)
    layout, n = _layout(group)
    flat = np.empty(n, _flat_dtype(group))
    with _quiet():
        _k_to_flat(group, _plan(group), _TI_TYPES[flat.dtype], flat)
    ti.sync()
    from taichi.lang.util import to_numpy_type

    arrays = iter([flat[off:off + math.prod(numpy_shape(f))].reshape(numpy_shape(f))
                   .astype(to_numpy_type(f.dtype), copy=False) for f, (off, _, _) in zip(group, layout)])
    return [None if f is None else next(arrays) for f in fields]


def from_numpy(fields: Sequence, arrays: Sequence) -> None:
    """Copy ``arrays`` into ``fields`` (pairs with a ``None`` field are skipped), as
    ``field.from_numpy(array)`` would, by one kernel variant per distinct group.

    Raises
    ------
    ValueError
        An array whose shape is not its field's (naming both).
    """
    if len(fields) != len(arrays):
        raise ValueError(f"{len(fields)} fields and {len(arrays)} arrays")
    pairs = [(f, np.asarray(a)) for f, a in zip(fields, arrays) if f is not None]
    if not pairs:
        return
    group = tuple(f for f, _ in pairs)
    for f, a in pairs:
        if a.shape != numpy_shape(f):
            raise ValueError(f"an array of shape {a.shape} for a field of shape {numpy_shape(f)}")
    layout, n = _layout(group)
    flat = np.empty(n, _flat_dtype(group))
    for (f, a), (off, _, _) in zip(pairs, layout):
        flat[off:off + a.size] = a.reshape(-1)
    with _quiet():
        _k_from_flat(group, _plan(group), flat)
    ti.sync()


def fill(fields: Sequence, values: Sequence) -> None:
    """Set every entry (every component) of each field to its value, as ``field.fill(value)``
    would, by one kernel variant per distinct group and set of values (``None`` fields skipped)."""
    if len(fields) != len(values):
        raise ValueError(f"{len(fields)} fields and {len(values)} values")
    pairs = [(f, v) for f, v in zip(fields, values) if f is not None]
    if pairs:
        group = tuple(f for f, _ in pairs)
        with _quiet():
            _k_fill(group, _plan(group), tuple(float(v) for _, v in pairs))
