"""A user's own tissue: the mask that says which nodes of the lattice are tissue (numpy and scipy).

:func:`check_mask` validates a mask for a lattice (its shape, 0 and 1 only, some tissue, one connected
part), :func:`check_fiber_angles` a fiber field (its shape, finite angles in radians on the tissue); the
excitation (:class:`~emtaichi.excitation.karma.Excitation`) takes the result. Reading a mask from a file
is :func:`emtaichi.record.movie_files.load_tissue`.

Fiber angles are radians everywhere: the Python API (``Excitation(fiber_angles=)``,
``ElectroMechanics(fiber_angles=)``) and a scene's ``--set fiber_field=FILE`` alike. A fiber is an axis,
so every direction is an angle in ``[-pi, pi]``; a field with values beyond ``2 pi`` on the tissue
(:data:`MAX_FIBER_ANGLE`) cannot be radians (degrees, most likely) and is refused.
"""
from __future__ import annotations

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["check_mask", "check_fiber_angles", "MAX_FIBER_ANGLE"]

#: The largest magnitude a fiber angle in radians may have: a fiber is an axis, so ``[-pi, pi]`` holds
#: every direction; ``2 pi`` leaves room for a field wound past it (a rotation through the wall from 0 to
#: ``3 pi / 2``, say) and refuses a field in degrees, whose angles beyond 6.3 degrees lie outside.
MAX_FIBER_ANGLE = 2.0 * np.pi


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
    """A fiber angle field of the lattice's ``shape``, or a one-line :class:`ConfigError`.

    Parameters
    ----------
    angles : array-like
        In-plane fiber angle per node, radians from +x, finite and within ``[-2 pi, 2 pi]``
        (:data:`MAX_FIBER_ANGLE`) on the tissue; off it, where a mask says so, any value (unused).
    shape : tuple of int
        The lattice's shape (2D or 3D).
    mask : ndarray of bool, optional
        The tissue (every node when None).

    Returns
    -------
    ndarray of float64
        The angles on the tissue, 0 off it.
    """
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
    big = where & (np.abs(a) > MAX_FIBER_ANGLE)
    if big.any():
        worst = float(a[big][np.argmax(np.abs(a[big]))])
        raise ConfigError(f"fiber_angles must be radians within [-2 pi, 2 pi], got {int(big.sum())} values "
                          f"beyond on the tissue (up to {worst:g}, first at node "
                          f"{tuple(int(v) for v in np.argwhere(big)[0])}); degrees? multiply by pi/180 "
                          f"({worst:g} degrees is {np.radians(worst):.4g} rad)")
    return np.where(where, a, 0.0)
