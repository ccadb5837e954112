"""The floating-point precision of a subsystem's fields: one name (``"f32"``/``"f64"``), checked once,
and the Taichi and numpy dtypes it stands for."""

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["PRECISIONS", "check_precision", "dtypes"]

PRECISIONS = ("f32", "f64")


def check_precision(precision, name: str = "precision") -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else a one-line ConfigError naming ``name``."""
    if precision not in PRECISIONS:
        raise ConfigError(f"{name} must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return precision


def dtypes(precision: str):
    """``(taichi dtype, numpy dtype)`` of ``precision`` (checked)."""
    import taichi as ti

    check_precision(precision)
    return (ti.f32, np.float32) if precision == "f32" else (ti.f64, np.float64)
