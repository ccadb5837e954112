"""The one fiber description shared by excitation, mechanics and the 2D solver.

Fibers lie in the (x, y) plane. Their angle ``alpha`` is measured from +x, counter-clockwise about +z,
so the fiber direction is ``f = (cos alpha, sin alpha, 0)``. Three kinds exist, and the kind is a
structural (compile-time) choice for the Taichi subsystems:

- ``iso``: no preferred direction (isotropic conduction and contraction);
- ``uniform``: one angle everywhere;
- ``rotating``: the angle varies linearly through the thickness, from ``bottom`` at z = 0 to ``top`` at
  the top surface (the seed: x at the bottom, y at the top, 90 degrees in all).

Heights are given as the fraction ``zeta`` of the thickness: node layer ``k`` of ``nz`` layers has
``zeta = k / (nz - 1)``; a cube between layers ``k`` and ``k + 1`` has ``zeta = (k + 0.5) / (nz - 1)``.
Subsystems sample :meth:`Fibers.angle_at` into fields they own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["Fibers", "ROTATING_HELP"]

# the one explanation of the text form that every scene's --help gives
ROTATING_HELP = ("rotating:B:T turns the fibers about z, linearly from B degrees (from +x) at the bottom to T "
                 "at the top; rotating alone is rotating:0:90")

KINDS = ("iso", "uniform", "rotating")


@dataclass(frozen=True)
class Fibers:
    """Fiber architecture.

    Parameters
    ----------
    kind : {"iso", "uniform", "rotating"}
    angle : float
        Uniform fiber angle in radians (``kind="uniform"``).
    bottom, top : float
        Angles in radians at z = 0 and at the top surface (``kind="rotating"``).
    """

    kind: str = "iso"
    angle: float = 0.0
    bottom: float = 0.0
    top: float = math.pi / 2

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"fibers kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        for name in ("angle", "bottom", "top"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"fibers {name} must be a finite angle in radians, got {value!r}")

    # -- constructors -----------------------------------------------------------------------------
    @classmethod
    def iso(cls) -> "Fibers":
        return cls("iso")

    @classmethod
    def uniform(cls, angle: float = 0.0) -> "Fibers":
        """Fibers at ``angle`` radians from +x everywhere."""
        return cls("uniform", angle=float(angle))

    @classmethod
    def rotating(cls, bottom: float = 0.0, top: float = math.pi / 2) -> "Fibers":
        """Fibers rotating linearly about z from ``bottom`` (z = 0) to ``top`` radians."""
        return cls("rotating", bottom=float(bottom), top=float(top))

    @classmethod
    def parse(cls, text: str) -> "Fibers":
        """Parse the command-line form.

        ``iso``; ``x`` (0 degrees); ``y`` (90 degrees); a number of degrees such as ``30``;
        ``rotating`` (0 to 90 degrees) or ``rotating:B:T`` with B and T in degrees.
        """
        t = str(text).strip().lower()
        if t == "iso":
            return cls.iso()
        if t == "x":
            return cls.uniform(0.0)
        if t == "y":
            return cls.uniform(math.pi / 2)
        if t.startswith("rotating"):
            parts = t.split(":")
            if len(parts) == 1:
                return cls.rotating()
            if len(parts) == 3:
                try:
                    b, tp = float(parts[1]), float(parts[2])
                except ValueError:
                    pass
                else:
                    if math.isfinite(b) and math.isfinite(tp):
                        return cls.rotating(math.radians(b), math.radians(tp))
        else:
            try:
                deg = float(t)
            except ValueError:
                pass
            else:
                if math.isfinite(deg):
                    return cls.uniform(math.radians(deg))
        raise ConfigError(
            f"fibers must be iso, x, y, an angle in degrees, rotating or rotating:B:T, got {text!r}")

    @staticmethod
    def check_text(text: str) -> str | None:
        """For :func:`emtaichi.core.config.param` ``check=``: None when ``text`` parses, else the reason."""
        try:
            Fibers.parse(text)
        except ConfigError as exc:
            return str(exc)
        return None

    # -- sampling ---------------------------------------------------------------------------------
    @property
    def is_iso(self) -> bool:
        return self.kind == "iso"

    def angle_at(self, zeta) -> np.ndarray:
        """Fiber angle in radians at fractional height ``zeta`` (array-like, 0 at the bottom, 1 at top).

        For ``iso`` the angle is 0 by convention (callers must not use it as a preferred direction).
        """
        z = np.asarray(zeta, dtype=np.float64)
        if self.kind == "rotating":
            return self.bottom + (self.top - self.bottom) * z
        a = self.angle if self.kind == "uniform" else 0.0
        return np.full_like(z, a)

    def direction_at(self, zeta) -> np.ndarray:
        """Unit fiber vectors, shape ``zeta.shape + (3,)``: ``(cos a, sin a, 0)``."""
        a = self.angle_at(zeta)
        return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)

    def layer_angles(self, nz: int, cubes: bool = False) -> np.ndarray:
        """Angles of the ``nz`` node layers, or of the ``nz - 1`` cube layers when ``cubes``."""
        if nz < 1:
            raise ConfigError(f"nz must be an integer >= 1, got {nz}")
        denom = max(nz - 1, 1)
        k = np.arange(nz - 1 if cubes else nz, dtype=np.float64)
        return self.angle_at((k + (0.5 if cubes else 0.0)) / denom)

    def describe(self) -> str:
        if self.kind == "iso":
            return "iso"
        if self.kind == "uniform":
            return f"uniform {math.degrees(self.angle):g} deg"
        return f"rotating {math.degrees(self.bottom):g} -> {math.degrees(self.top):g} deg"
