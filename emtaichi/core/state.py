"""Numpy copies of a subsystem's Taichi fields and their restore: what every ``state_dict`` is built
from (the checkpoint file itself is :mod:`emtaichi.run.checkpoint`'s).

All the fields of one call are copied together, by one kernel variant for the group
(:mod:`emtaichi.core.fieldcopy`): a checkpoint of a subsystem costs one variant each way, however
many fields it holds, where Taichi's ``to_numpy``/``from_numpy`` would build one per field.
"""

from typing import Any, Iterable, Mapping

import numpy as np

from emtaichi.core import fieldcopy
from emtaichi.core.config import ConfigError

__all__ = ["fields_state", "load_fields_state"]


def _named_fields(obj: Any, names: Iterable[str]) -> list:
    """``[(name, fields or field)]`` of the ``obj.NAME`` that are not None."""
    return [(name, f) for name in names if (f := getattr(obj, name, None)) is not None]


def fields_state(obj: Any, names: Iterable[str]) -> dict:
    """Numpy copies of the Taichi fields ``obj.NAME`` (a field, a list of fields, or None: skipped)."""
    named = _named_fields(obj, names)
    flat = [g for _, f in named for g in (f if isinstance(f, (list, tuple)) else [f])]
    arrays = iter(fieldcopy.to_numpy(flat))
    return {name: ([next(arrays) for _ in f] if isinstance(f, (list, tuple)) else next(arrays))
            for name, f in named}


def load_fields_state(obj: Any, state: Mapping[str, Any], names: Iterable[str]) -> None:
    """Copy arrays saved by :func:`fields_state` back into ``obj``'s fields, checking their shapes
    (all of them before any is copied)."""
    fields, arrays = [], []
    for name, f in _named_fields(obj, names):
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
            fields.append(g)
            arrays.append(a)
    fieldcopy.from_numpy(fields, arrays)


_numpy_shape = fieldcopy.numpy_shape
