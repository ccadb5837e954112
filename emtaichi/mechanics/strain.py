"""Green-Lagrange strain and fiber strain of the mass-spring lattice, per cube.

``F = I + H`` with ``H = du/dX`` the displacement gradient of a cube at its centre (the mean of the four
edge differences along each axis, divided by ``a``; exact for an affine displacement), ``E = (F^T F - I)/2
= (H + H^T + H^T H) / 2`` and the fiber strain ``E_f = f . E f`` with the cube layer's reference fiber
direction ``f`` (docs/model.md, section 5; the seed writes du/dX and calls it F). Computed from the stored
displacements, so f32 resolves small strains (a 1e-6 strain keeps about 6 digits).

Fields (cube-indexed ``[i, j, k]`` for the cube between nodes ``[i..i+1, j..j+1, k..k+1]``, shape
``(nx-1, ny-1, nz-1)``, the lattice's float type, dimensionless):

- ``E``: 3x3 matrix field, the Green-Lagrange strain tensor;
- ``Ef``: fiber strain (only when the lattice has fibers).

:meth:`Strain.node_average` gives node-indexed values (mean of the adjacent cubes) for records on the
node grid.
"""

import logging

import numpy as np
import taichi as ti

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Strain"]


@ti.data_oriented
class Strain:
    """Green-Lagrange and fiber strain per cube of a :class:`emtaichi.mechanics.lattice.Lattice`.

    Parameters
    ----------
    lattice : Lattice
        Its ``u`` and fiber fields are read (as ``ti.template()``), never copied.
    fiber : bool
        Allocate and compute ``Ef`` (needs a lattice with fibers).
    """

    def __init__(self, lattice, fiber: bool = True) -> None:
        self.lattice = lattice
        nx, ny, nz = lattice.shape
        self.cshape = (nx - 1, ny - 1, nz - 1)
        self.fiber = bool(fiber) and lattice.fiber_dir is not None
        if fiber and lattice.fiber_dir is None:
            log.debug("lattice has no fibers: Ef not computed")
        self.E = ti.Matrix.field(3, 3, lattice.dtype, shape=self.cshape)
        self.Ef = ti.field(lattice.dtype, shape=self.cshape) if self.fiber else None

    @ti.func
    def gradient(self, u: ti.template(), Q, a):
        """``H = du/dX`` (3x3, ``H[i, j] = d u_i / d X_j``) of cube ``Q``."""
        H = ti.Matrix.zero(self.lattice.dtype, 3, 3)
        for sx, sy, sz in ti.static(ti.ndrange(2, 2, 2)):
            uu = u[Q + ti.Vector([sx, sy, sz])]
            sg = ti.static((2 * sx - 1, 2 * sy - 1, 2 * sz - 1))
            for i in ti.static(range(3)):
                for j in ti.static(range(3)):
                    H[i, j] += sg[j] * uu[i]
        return H * (0.25 / a)

    @ti.kernel
    def _compute(self, u: ti.template(), a: float):
        for Q in ti.grouped(self.E):
            H = self.gradient(u, Q, a)
            E = 0.5 * (H + H.transpose() + H.transpose() @ H)
            self.E[Q] = E
            if ti.static(self.fiber):
                f = self.lattice.fiber_of(self.lattice.fiber_dir, Q)
                self.Ef[Q] = f.dot(E @ f)

    def compute(self) -> None:
        """Update ``E`` (and ``Ef``) from the lattice's current displacement."""
        self._compute(self.lattice.u, self.lattice.params.a)

    def tensor(self) -> np.ndarray:
        """``E`` as numpy ``(nx-1, ny-1, nz-1, 3, 3)`` (call :meth:`compute` first)."""
        return self.E.to_numpy()

    def fiber_strain(self) -> np.ndarray:
        """``E_f`` as numpy ``(nx-1, ny-1, nz-1)``."""
        if self.Ef is None:
            raise ConfigError("fiber strain needs a lattice with fibers (uniform or rotating)")
        return self.Ef.to_numpy()

    @staticmethod
    def node_average(cube_values: np.ndarray, cube_mask=None) -> np.ndarray:
        """Node-indexed mean of the adjacent cubes' values, ``(nx, ny, nz, ...)`` (numpy); with
        ``cube_mask`` (bool, cube-indexed) of the adjacent kept cubes only, 0 at a node of none."""
        c = np.asarray(cube_values)
        nx, ny, nz = (s + 1 for s in c.shape[:3])
        out = np.zeros((nx, ny, nz) + c.shape[3:], dtype=np.float64)
        cnt = np.zeros((nx, ny, nz) + (1,) * (c.ndim - 3))
        if cube_mask is None:
            for sx in (0, 1):
                for sy in (0, 1):
                    for sz in (0, 1):
                        sl = (slice(sx, nx - 1 + sx), slice(sy, ny - 1 + sy), slice(sz, nz - 1 + sz))
                        out[sl] += c
                        cnt[sl] += 1
            return out / cnt
        w = np.asarray(cube_mask, float).reshape(c.shape[:3] + (1,) * (c.ndim - 3))
        for sx in (0, 1):
            for sy in (0, 1):
                for sz in (0, 1):
                    sl = (slice(sx, nx - 1 + sx), slice(sy, ny - 1 + sy), slice(sz, nz - 1 + sz))
                    out[sl] += c * w
                    cnt[sl] += w
        return np.divide(out, cnt, out=np.zeros_like(out), where=cnt > 0)
