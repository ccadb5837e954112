"""Rigid-body modes of a lattice and the statically determinate support that removes them (numpy).

A free lattice's stiffness is singular along its 6 rigid-body modes (3 translations, 3 rotations); clamps
remove some of them. :func:`choose_pins` picks, among the degrees of freedom the clamps leave free, a
3-2-1 support (all of a centre node A, across the line of a node B on A's x line, out of the plane of a
node C on A's y line, then the same on the far side and along z where clamps took some of these) that
pins exactly the rigid modes left free. Each pin is one that a rigid motion can meet for any deformation
(B only has to stay on a line through A, C in a plane through that line), so at equilibrium the pins carry
no reaction and never force a finite rotation. Used by the quasi-static solver at its lattice and by the
multigrid at its coarsest level. (Pins that a deformation cannot meet, such as two components of a
corner, force a finite rotation and slowed Newton down several-fold.) :class:`Supports` gathers the
boundary conditions of a quasi-static lattice: its clamps with their prescribed values and the support of
the rigid modes they leave free. :func:`remove_rigid` takes the rigid motion out of a displacement (the
gauge of a free lattice's equilibrium).
"""

import numpy as np

from emtaichi.core.config import ConfigError

__all__ = ["rigid_modes", "choose_pins", "remove_rigid", "Supports"]


def rigid_modes(x: np.ndarray) -> np.ndarray:
    """The 6 rigid-body modes (translations, rotations about the centroid) at node positions ``x``
    ``(nx, ny, nz, 3)``, as columns of a ``(3 n_nodes, 6)`` array (dof order: node-major, xyz)."""
    xc = (x - x.reshape(-1, 3).mean(0)).reshape(-1, 3)
    R = np.zeros((xc.shape[0], 3, 6))
    for d in range(3):
        R[:, d, d] = 1.0
        e = np.zeros(3)
        e[d] = 1.0
        R[:, :, 3 + d] = np.cross(e, xc)
    return R.reshape(-1, 6)


def _nearest_live(node, live, anchor=None, axis=None):
    """``node`` if it is live, else the live node nearest to it, preferring those on the line through
    ``anchor`` along ``axis`` (the 3-2-1 pattern's line) when there are some."""
    if live is None or live[node]:
        return node
    cand = np.argwhere(live)
    if anchor is not None and axis is not None:
        on = np.all(np.delete(cand, axis, axis=1) == np.delete(np.array(anchor), axis), axis=1)
        on &= np.any(cand != np.array(anchor), axis=1)
        if on.any():
            cand = cand[on]
    d = np.sum((cand - np.array(node)) ** 2, axis=1)
    return tuple(int(v) for v in cand[int(np.argmin(d))])


def choose_pins(x: np.ndarray, clamped: np.ndarray, clamp_desc=None, live=None):
    """Degrees of freedom to pin so that, with the clamps, no rigid mode is left free.

    Parameters
    ----------
    x : ndarray (nx, ny, nz, 3)
        Node positions (the reference configuration).
    clamped : bool ndarray (nx, ny, nz, 3)
        Degrees of freedom the clamps prescribe.
    clamp_desc : object, optional
        Named in the error message.
    live : bool ndarray (nx, ny, nz), optional
        Nodes that are simulated (a user's tissue): the rigid modes are those of these nodes and the
        pins are chosen among them (each candidate of the pattern replaced by the nearest live node,
        on the pattern's line through the centre node where there is one).

    Returns
    -------
    pins : list of int
        Flat dof indices (``3 node + component``), as many as rigid modes the clamps leave free.
    N : ndarray (6, r)
        Basis of the free rigid modes in the coordinates of :func:`rigid_modes` (``R @ N``).
    """
    shape = x.shape[:3]
    R = rigid_modes(x)
    if live is not None:     # frozen nodes take no part in a rigid motion
        R = R * np.repeat(live.reshape(-1), 3)[:, None]
        clamped = clamped & live[..., None]
    c = clamped.reshape(-1)
    Rc = R[c]
    # rigid modes the clamps leave free: null space of the clamped rows
    if Rc.shape[0]:
        _, s, vt = np.linalg.svd(Rc, full_matrices=True)
    else:
        s, vt = np.zeros(0), np.eye(6)
    rank = int(np.sum(s > 1e-9 * max(s.max() if s.size else 1.0, 1e-300)))
    N = vt[rank:].T
    r = N.shape[1]
    if r == 0:
        return [], N
    RN = R @ N
    nx, ny, nz = shape
    A = _nearest_live((nx // 2, ny // 2, nz // 2), live)
    i0, j0, k0 = A
    # (node, components pinned, the axis of its line through A); on a masked lattice a frozen
    # candidate is replaced by the live node nearest to it on that line
    cands = [((nx - 1, j0, k0), (1, 2), 0), ((i0, ny - 1, k0), (2, 0), 1), ((i0, j0, nz - 1), (0, 1), 2),
             ((0, j0, k0), (1, 2), 0), ((i0, 0, k0), (2, 0), 1), ((i0, j0, 0), (0, 1), 2)]
    cands = [(A, (0, 1, 2))] + [(_nearest_live(nd, live, A, axis), comps) for nd, comps, axis in cands]
    pins, rows = [], []
    for node, comps in cands:
        for d in comps:
            dof = 3 * ((node[0] * ny + node[1]) * nz + node[2]) + d
            if c[dof] or dof in pins:
                continue
            trial = np.array(rows + [RN[dof]])
            if np.linalg.matrix_rank(trial, tol=1e-9 * np.abs(RN).max()) > len(rows):
                pins.append(dof)
                rows.append(RN[dof])
            if len(pins) == r:
                return pins, N
    raise ConfigError(f"could not fix the {r} rigid modes left free by clamp {clamp_desc}")


def remove_rigid(u: np.ndarray, X: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """``u`` with the rigid motion removed: centre of mass (node masses ``mass``) at the reference one
    (positions ``X``), best-fit (mass-weighted Kabsch) rotation undone. Internal forces are objective, so
    an equilibrium stays one."""
    X = X.reshape(-1, 3)
    x = X + u.reshape(-1, 3)
    m = mass.reshape(-1, 1)
    cX = (m * X).sum(0) / m.sum()
    cx = (m * x).sum(0) / m.sum()
    Hm = ((x - cx) * m).T @ (X - cX)
    U, _, Vt = np.linalg.svd(Hm)
    dsign = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, dsign]) @ U.T       # rotation taking x - cx onto X - cX
    return ((x - cx) @ R.T + cX - X).reshape(u.shape)


class Supports:
    """The boundary conditions of a quasi-static lattice (a :class:`~emtaichi.mechanics.geometry.LatticeGeometry`):
    its clamped degrees of freedom with their prescribed values (zero until :meth:`set_value`) and the
    3-2-1 support (:func:`choose_pins`) of the rigid modes the clamps leave free.

    Attributes
    ----------
    clamped : bool ndarray (nx, ny, nz, 3)
        Degrees of freedom the clamps prescribe.
    pins : list of int
        Flat dofs (``3 node + component``) of the support.
    rigid_basis : ndarray (6, r)
        Basis of the free rigid modes (:func:`choose_pins`'s ``N``).
    constrained : bool ndarray (nx, ny, nz, 3)
        Clamped, pinned or frozen.
    free : bool ndarray (3 n_nodes,)
        Neither clamped, pinned nor frozen.
    frozen : bool ndarray (nx, ny, nz) or None
        Nodes of no kept cube of a masked lattice (held at zero).
    values : dict face -> ndarray (3,)
        Prescribed displacement of each clamped face, m (only its clamped components are used).
    """

    def __init__(self, geometry) -> None:
        self.geometry = geometry
        self.clamped = geometry.clamped_mask()
        #: nodes of no kept cube (a user's tissue): held at zero, not simulated
        self.frozen = ~geometry.live_nodes() if geometry.masked else None
        self.pins, self.rigid_basis = choose_pins(geometry.reference_positions(), self.clamped,
                                                  dict(geometry.clamp),
                                                  None if self.frozen is None else ~self.frozen)
        self.constrained = self.clamped.copy()
        if self.frozen is not None:
            self.constrained |= self.frozen[..., None]
        for dof in self.pins:
            self.constrained.reshape(-1)[dof] = True
        self.free = ~self.constrained.reshape(-1)
        self.values = {f: np.zeros(3) for f, _ in geometry.clamp}

    def set_value(self, face: str, u0) -> None:
        """Prescribed displacement ``u0`` (m) of a clamped face."""
        self.geometry.check_clamped(face)
        u0 = np.asarray(u0, float)
        if u0.shape != (3,) or not np.all(np.isfinite(u0)):
            raise ConfigError(f"u0 of face {face} must be 3 finite numbers (m), got {u0!r}")
        self.values[face] = u0

    def apply(self, u: np.ndarray) -> np.ndarray:
        """``u`` (node-shaped, changed in place and returned) with the prescribed values on its clamped
        components and zero at the frozen nodes."""
        for face, comps in self.geometry.clamp:
            sl = self.geometry.face_slice(face)
            for ch in comps:
                d = "xyz".index(ch)
                u[sl + (d,)] = self.values[face][d]
        if self.frozen is not None:
            u[self.frozen] = 0.0
        return u
