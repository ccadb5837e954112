"""A non-finite watchdog for time-stepping runs.

A blown-up run (a step above the stability limit, a parameter far outside the model's range) fills its
fields with ``inf`` and ``nan`` within a few steps, and without a check it would go on writing them to
the record for hours. :class:`Watchdog` looks at a set of fields every ``every`` steps with one cheap
reduction per field (a Taichi kernel that counts entries whose exponent bits are all ones, which is
exact for ``inf`` and ``nan`` in f32 and f64 whatever the fast-math setting, or ``numpy.isfinite`` for
arrays) and, on the first non-finite value, raises :class:`NonFiniteError` with one line naming the
field, the node index and position, the value, the simulated time and the step::

    wd = Watchdog({"U": lambda: ex.U, "v": ex.v}, spacing=dx, every=100)
    for s in range(nsteps):
        ex.step(dt)
        wd.check(ex.t, s + 1)          # a reduction on steps 100, 200, ...; free otherwise
    wd.check_now(ex.t, nsteps)         # and once at the end

or, in a scene built on the shared time loop, as a handler of :class:`emtaichi.run.driver.Driver`::

    drv.every_steps(wd.every, wd, name="watchdog_s")   # wd(t, step) checks at once

:class:`NonFiniteError` is a :class:`~emtaichi.core.config.ConfigError`, so the scene runner reports it as
one line (exit status 2) and closes the record with ``complete = false``; frames written before the
check that failed are finite and stay readable. Check before writing a frame, so that no non-finite
frame reaches the record.

The cost (``scenes/bench_watchdog.py``, ``docs/hard_cases.md``) is one pass over the checked fields,
measured at under 1 % of the step time at the cadences the scenes use.
"""

# no "from __future__ import annotations": Taichi reads the kernel annotations as objects

import logging
import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Watchdog", "NonFiniteError", "first_nonfinite"]


class NonFiniteError(ConfigError):
    """A field holds a non-finite value (the message is one line: field, node, position, time, step).

    Attributes
    ----------
    field : str
    index : tuple of int
        Node index of the first non-finite entry (C order).
    component : int or None
        Vector component of that entry (None for scalar fields).
    position : tuple of float
        ``origin + index * spacing`` (m).
    value : float
    t : float
        Simulated time of the check (s).
    step : int or None
    """

    def __init__(self, message: str, *, field: str, index: tuple, component, position: tuple,
                 value: float, t: float, step) -> None:
        super().__init__(message)
        self.field = field
        self.index = index
        self.component = component
        self.position = position
        self.value = value
        self.t = t
        self.step = step


def first_nonfinite(arr: np.ndarray, node_ndim: int | None = None):
    """The first non-finite entry of ``arr`` in C order, or None.

    Parameters
    ----------
    arr : ndarray
        Shape ``node_shape`` or ``node_shape + (components,)``.
    node_ndim : int, optional
        Number of leading node axes (default: all axes).

    Returns
    -------
    (index, component, value) or None
        ``index`` the node index (tuple), ``component`` the flattened trailing index (None when there
        are no trailing axes), ``value`` the entry as a float.
    """
    a = np.asarray(arr)
    nd = a.ndim if node_ndim is None else node_ndim
    bad = ~np.isfinite(a)
    if not bad.any():
        return None
    flat = int(np.argmax(bad.reshape(-1)))
    full = np.unravel_index(flat, a.shape)
    index = tuple(int(i) for i in full[:nd])
    comp = None
    if a.ndim > nd:
        comp = int(np.ravel_multi_index(full[nd:], a.shape[nd:]))
    return index, comp, float(a.reshape(-1)[flat])


class _Counter:
    """The Taichi reduction: number of entries of a field whose exponent bits are all ones."""

    _instance = None

    def __init__(self) -> None:
        import taichi as ti

        self.ti = ti
        self.out = ti.field(ti.i32, shape=())

        @ti.func
        def bad_entries(x, bits: ti.template(), shift: ti.template(), emask: ti.template(),
                        n: ti.template(), m: ti.template()):
            bad = 0
            if ti.static(n == 0):
                b = ti.bit_cast(x, bits)
                bad += ti.select(((b >> shift) & emask) == emask, 1, 0)
            else:
                for r in ti.static(range(n)):
                    for c in ti.static(range(m)):
                        if ti.static(m > 1):
                            b = ti.bit_cast(x[r, c], bits)
                            bad += ti.select(((b >> shift) & emask) == emask, 1, 0)
                        else:
                            b = ti.bit_cast(x[r], bits)
                            bad += ti.select(((b >> shift) & emask) == emask, 1, 0)
            return bad

        # The last axis runs serially inside each thread, accumulating in a register: 8x faster
        # than a flat ti.grouped loop on the CPU (measured on 150 x 150 x 40 f32).
        @ti.kernel
        def count(f: ti.template(), out: ti.template(), bits: ti.template(), shift: ti.template(),
                  emask: ti.template(), n: ti.template(), m: ti.template()) -> ti.i32:
            out[None] = 0
            if ti.static(len(f.shape) == 1):
                for i in range(f.shape[0]):
                    c = bad_entries(f[i], bits, shift, emask, n, m)
                    if c:
                        out[None] += c
            elif ti.static(len(f.shape) == 2):
                for i in range(f.shape[0]):
                    c = 0
                    for j in range(f.shape[1]):
                        c += bad_entries(f[i, j], bits, shift, emask, n, m)
                    if c:
                        out[None] += c
            elif ti.static(len(f.shape) == 3):
                for i, j in ti.ndrange(f.shape[0], f.shape[1]):
                    c = 0
                    for k in range(f.shape[2]):
                        c += bad_entries(f[i, j, k], bits, shift, emask, n, m)
                    if c:
                        out[None] += c
            else:
                for I in ti.grouped(f):
                    c = bad_entries(f[I], bits, shift, emask, n, m)
                    if c:
                        out[None] += c
            return out[None]

        self._kernel = count

    def count(self, f, *layout) -> int:
        # one launch: the kernel zeroes the counter, counts and returns it
        return int(self._kernel(f, self.out, *layout))

    @classmethod
    def get(cls) -> "_Counter":
        # one kernel object per Taichi runtime (a ti.reset() invalidates compiled kernels)
        import taichi as ti

        runtime = ti.lang.impl.get_runtime().prog
        if cls._instance is None or cls._instance._prog is not runtime:
            inst = cls()
            inst._prog = runtime
            cls._instance = inst
        return cls._instance


def _is_taichi_field(obj: Any) -> bool:
    try:
        from taichi.lang.field import Field
    except ImportError:  # pragma: no cover - taichi is a dependency
        return False
    return isinstance(obj, Field)


def _field_layout(f) -> tuple:
    """``(bits dtype, shift, exponent mask, n, m)`` of a Taichi field for the counting kernel."""
    import taichi as ti
    from taichi.lang.matrix import MatrixField

    dtype = f.dtype
    if dtype == ti.f64:
        bits, shift, emask = ti.i64, 52, 0x7FF
    elif dtype == ti.f32:
        bits, shift, emask = ti.i32, 23, 0xFF
    elif dtype in (ti.f16,):
        return "numpy"  # no integer of its width to cast to here: check a numpy copy
    else:
        return None  # integer fields are always finite
    if isinstance(f, MatrixField):
        n, m = f.n, f.m
        if getattr(f, "ndim", 2) == 1:
            m = 1
        return bits, shift, emask, n, m
    return bits, shift, emask, 0, 1


class Watchdog:
    """Stops a time-stepping run at the first non-finite value of its fields.

    Parameters
    ----------
    fields : mapping name -> field, array, callable or None
        Taichi fields, numpy arrays, or zero-argument callables returning either (for double-buffered
        fields whose current buffer changes every step, e.g. ``lambda: ex.U``); None for an array
        handed to every :meth:`check` (``check(t, step, U=U)``). The leading axes of
        each are node axes (as many as ``spacing`` has entries); trailing axes are components.
    spacing : float or sequence of float
        Node spacing per axis (m); one number for a cubic lattice. Sets the number of node axes when
        a sequence is given (default: the number of axes of the first field's shape).
    every : int
        Cadence in steps of :meth:`check` (>= 1).
    origin : float or sequence of float
        Position of node ``(0, 0, ...)`` (m).
    cells : sequence of str
        Names of fields sampled at cube (cell) centres, whose positions are ``origin + (index + 1/2)
        spacing``.

    Attributes
    ----------
    checks : int
        Reductions run so far.
    last_step : int or None
        Step of the latest passing check.
    """

    def __init__(self, fields: Mapping[str, Any], spacing: float | Sequence[float] = 1.0, *,
                 every: int = 100, origin: float | Sequence[float] = 0.0,
                 cells: Sequence[str] = ()) -> None:
        if not fields:
            raise ConfigError("fields must name at least one field to watch, got none")
        if not (isinstance(every, (int, np.integer)) and not isinstance(every, bool) and every >= 1):
            raise ConfigError(f"every must be an integer >= 1, got {every!r}")
        sp = np.atleast_1d(np.asarray(spacing, dtype=float))
        if sp.size == 0 or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise ConfigError(f"spacing must be numbers > 0 (finite), got {spacing!r}")
        self.fields = dict(fields)
        self.every = int(every)
        self._spacing = sp
        self._node_ndim = sp.size if np.ndim(spacing) > 0 else None
        self._origin = np.atleast_1d(np.asarray(origin, dtype=float))
        self.cells = set(cells)
        unknown = self.cells - set(self.fields)
        if unknown:
            raise ConfigError(f"cells must name watched fields ({', '.join(self.fields)}), got "
                              f"{', '.join(sorted(unknown))}")
        self.checks = 0
        self.last_step: int | None = None
        self.last_t: float | None = None
        self._next_due = self.every

    # -- the check --------------------------------------------------------------------------------
    def due(self, step: int) -> bool:
        """Whether :meth:`check` at ``step`` runs a reduction: ``every`` steps or more after the
        previous check (the first at step ``every``), so callers on any cadence are served."""
        return step >= self._next_due

    def check(self, t: float, step: int, force: bool = False, **arrays: Any) -> bool:
        """Check the fields if ``step`` is on the cadence (or ``force``); raises :class:`NonFiniteError`.

        ``arrays`` (name=array) are checked in place of the watched values of those names (a scene
        that copies a frame anyway hands the copies over). Returns True when a check ran (and passed).
        """
        if not (force or self.due(step)):
            return False
        self.check_now(t, step, **arrays)
        return True

    def __call__(self, t: float, step: int) -> None:
        """Check now: the watchdog as a handler of :class:`emtaichi.run.driver.Driver`, whose cadence
        decides when it runs (``drv.every_steps(wd.every, wd, name="watchdog_s")``)."""
        self.check_now(t, step)

    def check_now(self, t: float, step: int | None = None, **arrays: Any) -> None:
        """Check every field now; raises :class:`NonFiniteError` naming the first non-finite entry."""
        for name, obj in {**self.fields, **arrays}.items():
            if obj is None:
                raise ConfigError(f"field {name!r} has no value to check: pass {name}=array")
            f = obj() if callable(obj) and not _is_taichi_field(obj) else obj
            if _is_taichi_field(f):
                layout = _field_layout(f)
                if layout is None:
                    continue
                if layout == "numpy":
                    a = f.to_numpy()
                    if not np.isfinite(a).all():
                        self._raise(name, a, t, step, len(f.shape))
                    continue
                bad = _Counter.get().count(f, *layout)
                if bad:
                    self._raise(name, f.to_numpy(), t, step, len(f.shape))
            else:
                a = np.asarray(f)
                if a.dtype.kind in "fc" and not np.isfinite(a).all():
                    self._raise(name, a, t, step, None)
        self.checks += 1
        self.last_step = step
        self.last_t = float(t)
        if step is not None:
            self._next_due = step + self.every

    # -- the message ------------------------------------------------------------------------------
    def position(self, name: str, index: Sequence[int]) -> tuple:
        """Position (m) of node ``index`` of field ``name``."""
        idx = np.asarray(index, dtype=float)
        if name in self.cells:
            idx = idx + 0.5
        sp = np.broadcast_to(self._spacing, idx.shape) if self._spacing.size == 1 else \
            self._spacing[:idx.size]
        org = np.broadcast_to(self._origin, idx.shape) if self._origin.size == 1 else \
            self._origin[:idx.size]
        return tuple(float(v) for v in org + idx * sp)

    def _raise(self, name: str, arr: np.ndarray, t: float, step, field_ndim) -> None:
        nd = field_ndim if field_ndim is not None else (self._node_ndim or arr.ndim)
        nd = min(nd, arr.ndim)
        hit = first_nonfinite(arr, nd)
        if hit is None:  # the kernel saw what numpy does not: cannot happen for IEEE floats
            return
        index, comp, value = hit
        pos = self.position(name, index)
        n_bad = int((~np.isfinite(arr)).sum())
        where = f"{name}[{', '.join(str(i) for i in index)}]"
        if comp is not None:
            where += f" component {'xyz'[comp] if arr.shape[nd:] == (3,) else comp}"
        axes = "xyz" if len(pos) <= 3 else [f"x{i}" for i in range(len(pos))]
        at = ", ".join(f"{ax} = {_fmt_len(v)}" for ax, v in zip(axes, pos))
        since = ("" if self.last_step is None else
                 f"; last finite check at step {self.last_step}, t = {self.last_t:.6g} s")
        step_txt = "" if step is None else f", step {step}"
        msg = (f"non-finite value {value} in field {where} ({at}) at t = {t:.6g} s{step_txt} "
               f"({n_bad} of {arr.size} entries non-finite{since}): the run became unstable; "
               f"lower dt or check the parameters")
        log.debug("%s", msg)
        raise NonFiniteError(msg, field=name, index=index, component=comp, position=pos,
                             value=value, t=float(t), step=step)


def _fmt_len(x: float) -> str:
    """A length in m with a readable unit (mm below 1 m)."""
    if not math.isfinite(x):
        return str(x)
    if abs(x) < 1.0:
        return f"{x * 1e3:.4g} mm"
    return f"{x:.6g} m"
