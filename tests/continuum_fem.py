"""An independent continuum reference for the mechanics tests: linear elasticity on voxels, by Q1 FEM.

Trilinear hexahedra on the kept cubes of a node grid of spacing ``a``, isotropic moduli ``lam``, ``mu``;
selectively reduced integration (the shear part with 2 x 2 x 2 Gauss points, the volumetric part at the
centre, the standard cure of volumetric locking at the lattice's Poisson ratio 0.45); an active stress
``s f f^T`` (``s`` per element, ``f`` the fiber direction) as a load ``-int B^T sigma_a``; clamped faces.
Written from the textbook formulation only (no emtaichi code), so it checks the lattice from outside.
"""
import itertools

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

_CORNERS = list(itertools.product((0, 1), repeat=3))   # local node n = 4 sx + 2 sy + sz


def _grad_n(xi):
    """Gradients (8, 3) of the trilinear shape functions on [0, 1]^3 at ``xi`` (unit cube)."""
    g = np.zeros((8, 3))
    for n, s in enumerate(_CORNERS):
        w = [x if si else 1 - x for si, x in zip(s, xi)]
        dw = [1.0 if si else -1.0 for si in s]
        g[n] = [dw[0] * w[1] * w[2], w[0] * dw[1] * w[2], w[0] * w[1] * dw[2]]
    return g


def _bmat(g):
    """Strain-displacement matrix (6, 24), Voigt order xx, yy, zz, yz, xz, xy (engineering shear)."""
    B = np.zeros((6, 24))
    for n in range(8):
        gx, gy, gz = g[n]
        c = 3 * n
        B[0, c], B[1, c + 1], B[2, c + 2] = gx, gy, gz
        B[3, c + 1], B[3, c + 2] = gz, gy
        B[4, c], B[4, c + 2] = gz, gx
        B[5, c], B[5, c + 1] = gy, gx
    return B


def element_matrices(a, lam, mu):
    """Stiffness (24, 24) of one cube of side ``a`` and the load per unit active stress component."""
    Dmu = mu * np.diag([2, 2, 2, 1, 1, 1.0])
    Dlam = np.zeros((6, 6))
    Dlam[:3, :3] = lam
    gp = [0.5 - 0.5 / np.sqrt(3), 0.5 + 0.5 / np.sqrt(3)]
    K = np.zeros((24, 24))
    for xi in itertools.product(gp, repeat=3):
        B = _bmat(_grad_n(xi) / a)
        K += B.T @ Dmu @ B * (a ** 3 / 8)
    Bc = _bmat(_grad_n((0.5, 0.5, 0.5)) / a)
    K += Bc.T @ Dlam @ Bc * a ** 3
    return K, Bc


def solve(cubes, a, lam, mu, stress, fiber_angle=0.0, clamp_x0=True):
    """Displacement (nx, ny, nz, 3) of the voxel body ``cubes`` (bool, cube-indexed) under the active
    stress ``stress`` (cube-indexed, Pa, along ``(cos t, sin t, 0)``), clamped on the x = 0 nodes."""
    cubes = np.asarray(cubes, bool)
    shape = tuple(n + 1 for n in cubes.shape)
    nid = np.arange(np.prod(shape)).reshape(shape)
    Ke, Bc = element_matrices(a, lam, mu)
    f = np.array([np.cos(fiber_angle), np.sin(fiber_angle), 0.0])
    sig = np.array([f[0] ** 2, f[1] ** 2, f[2] ** 2, f[1] * f[2], f[0] * f[2], f[0] * f[1]])
    fe_unit = -Bc.T @ sig * a ** 3           # the active stress is constant over a cube
    Q = np.argwhere(cubes)
    dofs = np.zeros((len(Q), 24), np.int64)
    for n, s in enumerate(_CORNERS):
        nodes = nid[Q[:, 0] + s[0], Q[:, 1] + s[1], Q[:, 2] + s[2]]
        dofs[:, 3 * n:3 * n + 3] = 3 * nodes[:, None] + np.arange(3)
    ndof = 3 * nid.size
    rows = np.repeat(dofs, 24, axis=1).ravel()
    cols = np.tile(dofs, (1, 24)).ravel()
    K = sp.csr_matrix((np.tile(Ke.ravel(), len(Q)), (rows, cols)), shape=(ndof, ndof))
    F = np.zeros(ndof)
    np.add.at(F, dofs.ravel(), (stress[cubes][:, None] * fe_unit[None, :]).ravel())
    used = np.zeros(ndof, bool)
    used[dofs.ravel()] = True
    fixed = np.zeros(shape + (3,), bool)
    if clamp_x0:
        fixed[0] = True
    free = used & ~fixed.reshape(-1)
    u = np.zeros(ndof)
    u[free] = spla.spsolve(K[free][:, free].tocsc(), F[free])
    return u.reshape(shape + (3,))
