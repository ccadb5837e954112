"""Numpy copies of a subsystem's Taichi fields and their restore: what every ``state_dict`` is built
from (the checkpoint file itself is :mod:`emtaichi.run.checkpoint`'s)."""

from typing import Any, Iterable, Mapping

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["fields_state", "load_fields_state"]


def fields_state(obj: Any, names: Iterable[str]) -> dict:
    """Numpy copies of the Taichi fields ``obj.NAME`` (a field, a list of fields, or None: skipped)."""
    out = {}
    for name in names:
        f = getattr(obj, name, None)
        if f is None:
            continue
        if isinstance(f, (list, tuple)):
            out[name] = [g.to_numpy() for g in f]
        else:
            out[name] = f.to_numpy()
    return out


def load_fields_state(obj: Any, state: Mapping[str, Any], names: Iterable[str]) -> None:
    """Copy arrays saved by :func:`fields_state` back into ``obj``'s fields, checking their shapes."""
    for name in names:
        f = getattr(obj, name, None)
        if f is None:
            continue
        if name not in state:
            raise ConfigError(f"checkpoint has no field {type(obj).__name__}.{name}")
        fs, arrs = (f, state[name]) if isinstance(f, (list, tuple)) else ([f], [state[name]])
        if len(fs) != len(arrs):
            raise ConfigError(f"checkpoint field {type(obj).__name__}.{name}: {len(arrs)} buffers, "
                              f"the run has {len(fs)}")
        for g, a in zip(fs, arrs):
            a = np.asarray(a)
            want = _numpy_shape(g)
            if a.shape != want:
                raise ConfigError(f"checkpoint field {type(obj).__name__}.{name} has shape {a.shape}, "
                                  f"the run's is {want}")
            g.from_numpy(a)


def _numpy_shape(f) -> tuple:
    """Shape of ``f.to_numpy()`` without the copy: the field's shape, then a vector's or matrix's."""
    from taichi.lang.matrix import MatrixField

    if isinstance(f, MatrixField):
        return tuple(f.shape) + ((f.n,) if getattr(f, "ndim", 2) == 1 else (f.n, f.m))
    return tuple(f.shape)
