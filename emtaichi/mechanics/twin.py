"""The quasi-static solver's Taichi twin: its lattice in f64, for the residual forces and the multigrid.

A :class:`~emtaichi.mechanics.quasistatic.QuasiStatic` may evaluate the forces of its residuals with an f64
Taichi :class:`~emtaichi.mechanics.lattice.Lattice` of the same model (one parallel pass instead of numpy's
temporaries: 20x faster at 21^3 nodes; its forces equal the numpy ones to round-off,
tests/test_quasistatic.py), and its multigrid probes the tangent from that lattice's Jacobian-vector
product. :class:`TaichiTwin` is that lattice (cube-indexed tension, no dampers, no clamps: the solver
applies those) with its tension field; :func:`twin_mismatch` names where a lattice differs from the
solver's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TaichiTwin", "twin_mismatch"]


def twin_mismatch(lattice, geometry, *, penalty: bool, active: bool) -> list:
    """What keeps ``lattice`` from being the forces' twin of the quasi-static lattice ``geometry`` (with
    the switches ``penalty``, ``active``): names of the properties that differ (empty: none)."""
    return [name for name, ok in (
        ("shape", tuple(lattice.shape) == geometry.shape), ("precision f64", lattice.precision == "f64"),
        ("cube_tension", lattice.cube_tension or not active), ("penalty", lattice.penalty == penalty),
        ("active", lattice.active == active), ("params", lattice.params == geometry.params),
        ("no clamp", not geometry.clamp and not lattice.clamp),
        ("mask", _same(lattice.geometry.mask, geometry.mask)),
        ("fiber field", _same(lattice.geometry.fiber_angles, geometry.fiber_angles))) if not ok]


def _same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


class TaichiTwin:
    """An f64 Taichi lattice and its cube-indexed tension field (``ta_f``, None without ``active``);
    :meth:`forces` overwrites the lattice's state (``u`` set, ``v`` zero) at each evaluation."""

    def __init__(self, lattice, mass: np.ndarray, active: bool, cshape) -> None:
        import taichi as ti

        self.lattice = lattice
        self.ta_f = ti.field(ti.f64, shape=cshape) if active else None
        self._mass = mass[..., None]
        self._zero = np.zeros(tuple(lattice.shape) + (3,))

    @staticmethod
    def lattice_for(geometry, *, penalty: bool, active: bool):
        """A new f64 Lattice of ``geometry``'s parameters, shape and fibers, without dampers or clamps,
        with cube-indexed tension, stepped in parallel."""
        from emtaichi.mechanics.lattice import Lattice

        return Lattice(geometry.params, geometry.shape, geometry.fibers, precision="f64", damping=False,
                       penalty=penalty, active=active, cube_tension=True, serial=False,
                       mask=geometry.mask, fiber_angles=geometry.fiber_angles)

    def forces(self, u, tabar):
        """Internal forces (N) at rest at displacement ``u`` under the cube tension ``tabar``."""
        from emtaichi.core import fieldcopy

        lattice, ta_f = self.lattice, self.ta_f
        # one grouped copy each way: two kernel variants instead of four (docs/hard_cases.md)
        fieldcopy.from_numpy([ta_f, lattice.u, lattice.v],
                             [None if ta_f is None else np.ascontiguousarray(tabar, np.float64),
                              np.asarray(u, np.float64), self._zero])
        lattice.prime(ta_f)
        return fieldcopy.to_numpy([lattice.acc])[0] * self._mass
