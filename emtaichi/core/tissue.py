"""A user's own tissue: the mask that says which nodes of the lattice are tissue (numpy and scipy).

:func:`check_mask` validates a mask for a lattice (its shape, 0 and 1 only, some tissue, one connected
part), :func:`check_fiber_angles` a fiber field (its shape, finite angles on the tissue); the excitation (:class:`~emtaichi.excitation.karma.Excitation`) takes the result. Reading a mask
from a file is :func:`emtaichi.record.movie_files.load_tissue`.
"""
from __future__ import annotations

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["check_mask", "check_fiber_angles"]


def check_mask(mask, shape) -> np.ndarray:
    """A tissue mask as a boolean array of the lattice's ``shape`` (2D or 3D), one connected part (face
    neighbours), or a one-line :class:`ConfigError`."""
    from scipy.ndimage import label

    m = np.asarray(mask)
    if len(shape) < 2:
        raise ConfigError(f"mask needs a 2D or 3D lattice, got shape {tuple(shape)}")
    if m.shape != tuple(shape):
        raise ConfigError(f"mask must have the lattice's shape {tuple(shape)}, got {m.shape}")
    if m.dtype != bool:
        if m.dtype.kind not in "biuf" or not np.all((m == 0) | (m == 1)):
            bad = m.flat[int(np.argmax(~((m == 0) | (m == 1))))] if m.dtype.kind in "biuf" else m.dtype
            raise ConfigError(f"mask must hold 0 and 1 (or booleans, True: tissue), got {bad}")
        m = m.astype(bool)
    n_tissue = int(m.sum())
    if n_tissue == 0:
        raise ConfigError("mask has no tissue (every value 0)")
    lab, n = label(m)
    if n > 1:
        sizes = np.sort(np.bincount(lab.ravel())[1:])[::-1]
        raise ConfigError(f"mask has {n} disconnected parts (of {', '.join(map(str, sizes[:4]))}"
                          f"{', ...' if n > 4 else ''} nodes); a wave cannot cross between them: keep one")
    return m


def check_fiber_angles(angles, shape, mask=None) -> np.ndarray:
    """A fiber angle field (radians, float) of the lattice's ``shape``, finite on the tissue (off it,
    where a mask says so, any value; it is not used), or a one-line :class:`ConfigError`."""
    a = np.asarray(angles)
    if len(shape) < 2:
        raise ConfigError(f"fiber_angles needs a 2D or 3D lattice, got shape {tuple(shape)}")
    if a.shape != tuple(shape):
        raise ConfigError(f"fiber_angles must have the lattice's shape {tuple(shape)}, got {a.shape}")
    if a.dtype.kind not in "iuf":
        raise ConfigError(f"fiber_angles must be numbers (radians), got dtype {a.dtype}")
    a = a.astype(np.float64)
    where = np.ones(shape, bool) if mask is None else mask
    bad = where & ~np.isfinite(a)
    if bad.any():
        raise ConfigError(f"fiber_angles has {int(bad.sum())} non-finite values on the tissue, the first at "
                          f"node {tuple(int(v) for v in np.argwhere(bad)[0])}")
    return np.where(where, a, 0.0)
