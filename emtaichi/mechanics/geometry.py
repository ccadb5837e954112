"""The description of one mass-spring lattice, shared by the dynamic stepper and the quasi-static solver.

:class:`LatticeGeometry` is what :class:`~emtaichi.mechanics.lattice.Lattice` (the Taichi stepper) and
:class:`~emtaichi.mechanics.quasistatic.QuasiStatic` (the static solve) both build from their arguments, so a
lattice is described once: its parameters (the spacing ``a`` and the density ``rho`` are theirs), the node
counts ``(nx, ny, nz)`` (each >= 2), the fibers, and the clamped faces (a face of :data:`FACES` with the
components it prescribes), all validated here; and what follows from them: the cube shape, the reference
node positions ``X = (i a, j a, k a)``, each node's number of adjacent cubes and lumped mass
``rho a^3 (adjacent cubes) / 8``, the face slices and the clamped degrees of freedom, and the fiber
layers (per cube layer: the reference fiber direction, the cube coordinates of the active pair's points,
the pair's force scale and its corner weights). numpy only (no Taichi): the stepper copies these arrays
into its fields, the solver uses them as they are.

A user's own tissue
-------------------
``mask`` (node-indexed, True: tissue) keeps only the cubes whose 8 corners are tissue. A bond's
multiplicity is then the number of *kept* cubes that contain it, a node's mass ``rho a^3`` times its kept
adjacent cubes over 8, and a node of no kept cube is *frozen*: no force reaches it, it has no mass and it
stays at rest (not simulated). Free surfaces follow wherever the kept cubes end, as at the box's faces. The
kept cubes must form one part through shared faces: parts that touch only along an edge (a hinge, one
zero-energy mode more than one rigid body), only at a node (a ball joint, three more) or nowhere (joined by
tissue too thin for a cube: two free bodies, 12 zero-energy modes) are refused in one line that says which
and where (tests/test_mask_bridges.py). One kept cube between two blocks joins them rigidly (6 modes).
``fiber_angles`` (node-indexed, radians in the x-y plane) replaces the fiber layers by one fiber per cube:
the direction of the mean of its 8 corners' fiber tensors ``f f^T``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers

__all__ = ["FACES", "CORNERS", "LatticeGeometry", "FiberLayers", "fiber_layers", "corner_weight_diff",
           "axis_cube_counts", "cube_counts", "node_masses", "kept_cubes", "bond_counts", "fiber_points"]

#: face names of the lattice, in order, with (axis, side) (side 0: index 0, side 1: index n-1)
FACES = {"x-": (0, 0), "x+": (0, 1), "y-": (1, 0), "y+": (1, 1), "z-": (2, 0), "z+": (2, 1)}
#: the 8 corners of a cube as offsets from its first node, (sx, sy, sz) binary, x major
CORNERS = [(sx, sy, sz) for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)]


def fiber_layers(fibers: Fibers | None, nz: int, rule: str = "seed"):
    """Per cube layer: reference fiber direction, cube coordinates of the "+" point, force scale.

    The fiber axis through the cube centre along ``f = (cos a, sin a, 0)`` leaves the cube at
    ``xi = 1/2 + f / (2 max(|cos a|, |sin a|))`` (on an x face when ``|cos a| >= |sin a|``, else on a y
    face) and at ``1 - xi``. ``rule="stress"`` scales the pair by ``max(|cos|, |sin|)`` so that the active
    stress (pair force times chord length over cube volume) is ``Ta E`` for every angle.

    Returns
    -------
    direction, xi : ndarray (nz - 1, 3)
    scale : ndarray (nz - 1,)
    """
    if fibers is None or fibers.kind == "iso":
        raise ConfigError("the active fiber force needs fibers of kind uniform or rotating, got "
                          f"{'none' if fibers is None else fibers.kind!r}")
    return fiber_points(fibers.layer_angles(nz, cubes=True), rule)


def fiber_points(ang, rule: str = "seed"):
    """:func:`fiber_layers` for fiber angles ``ang`` (radians, any shape ``S``): the direction
    ``(S, 3)``, the "+" point's cube coordinates ``(S, 3)`` and the force scale ``S``."""
    ang = np.asarray(ang, np.float64)
    f = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1)
    mx = np.maximum(np.abs(f[..., 0]), np.abs(f[..., 1]))
    xi = 0.5 + f / (2 * mx[..., None])
    xi[..., 2] = 0.5
    xi = np.clip(xi, 0.0, 1.0)
    scale = np.ones_like(mx) if rule == "seed" else mx
    return f, xi, scale


def corner_weight_diff(xi: np.ndarray) -> np.ndarray:
    """``w+ - w-`` of the 8 cube corners (order :data:`CORNERS`) per layer, ``(nz-1, 8)``: the
    trilinear weights of the "+" point ``xi`` minus those of the "-" point ``1 - xi``."""
    out = np.zeros(xi.shape[:-1] + (8,))
    for n, s in enumerate(CORNERS):
        wp = np.ones(xi.shape[:-1])
        wm = np.ones(xi.shape[:-1])
        for d in range(3):
            wp = wp * (xi[..., d] if s[d] else 1 - xi[..., d])
            wm = wm * ((1 - xi[..., d]) if s[d] else xi[..., d])
        out[..., n] = wp - wm
    return out


def axis_cube_counts(shape) -> list:
    """Per axis, the number of cubes (1 or 2) on either side of each node index: 3 float arrays."""
    return [((np.arange(n) >= 1).astype(float) + (np.arange(n) <= n - 2)) for n in shape]


def cube_counts(shape, cube_mask=None) -> np.ndarray:
    """Number of cubes adjacent to each node (1 to 8; with ``cube_mask``, of the kept ones, 0 to 8),
    float ``(nx, ny, nz)``."""
    if cube_mask is not None:
        return _corner_sum(cube_mask)
    cnt = axis_cube_counts(shape)
    return cnt[0][:, None, None] * cnt[1][None, :, None] * cnt[2][None, None, :]


def node_masses(params, shape, cube_mask=None) -> np.ndarray:
    """Lumped node masses (kg), ``rho a^3`` times the (kept) adjacent cubes over 8, f64 ``(nx, ny, nz)``."""
    return params.rho * params.a ** 3 * cube_counts(shape, cube_mask) / 8.0


def kept_cubes(mask) -> np.ndarray:
    """The cubes whose 8 corners are tissue, bool ``(nx-1, ny-1, nz-1)``, of a node mask."""
    m = np.asarray(mask, bool)
    out = np.ones(tuple(n - 1 for n in m.shape), bool)
    for c in CORNERS:
        out &= m[tuple(slice(s, n - 1 + s) for s, n in zip(c, m.shape))]
    return out


def _corner_sum(cube_mask) -> np.ndarray:
    """Per node, the number of kept cubes of which it is a corner, float ``(nx, ny, nz)``."""
    cm = np.asarray(cube_mask, float)
    shape = tuple(n + 1 for n in cm.shape)
    out = np.zeros(shape)
    for c in CORNERS:
        out[tuple(slice(s, n - 1 + s) for s, n in zip(c, shape))] += cm
    return out


def _part_contact(labels) -> str:
    """How the kept cubes' parts (``labels``: cube-indexed part numbers from 1, 0 for a removed cube)
    touch, for the refusal of a mask: along an edge (a hinge: one more zero-energy mode than a rigid
    body), at a node (a ball joint: three more) or nowhere (tissue without a cube between them: each part
    a free body). Reports the pair of parts sharing the most nodes; part numbers are ``labels``'."""
    lab = np.pad(np.asarray(labels), 1)                   # cube Q at lab[Q + 1]; outside: no part
    shape = tuple(n - 1 for n in lab.shape)               # node counts
    # per node, the part numbers of its 8 cubes (a node of two parts is where they touch)
    around = np.stack([lab[tuple(slice(1 - s, 1 - s + n) for s, n in zip(c, shape))] for c in CORNERS])
    hi = around.max(0)
    lo = np.where(around > 0, around, np.iinfo(around.dtype).max).min(0)
    touch = (hi > 0) & (lo < hi)
    if not touch.any():
        return ("no two share a node (tissue too thin for a cube, under 2 nodes thick, lies between them: "
                "free bodies)")
    pairs, counts = np.unique(np.stack([lo[touch], hi[touch]], 1), axis=0, return_counts=True)
    p, q = pairs[int(np.argmax(counts))]
    nodes = np.argwhere(touch & (lo == p) & (hi == q))
    first = tuple(int(v) for v in nodes[0])
    if len(nodes) > 1 and (np.abs(nodes[:, None, :] - nodes[None, :, :]).sum(-1) == 1).any():
        last = tuple(int(v) for v in nodes[-1])
        return (f"two touch only along an edge of {len(nodes)} lattice nodes, {first} to {last} (a hinge: "
                f"one zero-energy mode more than one body)")
    where = (f"lattice node {first}" if len(nodes) == 1
             else f"{len(nodes)} separate lattice nodes, the first {first}")
    return f"two touch only at {where} (a ball joint: three zero-energy modes more than one body)"


def bond_counts(cube_mask, o) -> np.ndarray:
    """Per node ``I``, the number of kept cubes that contain both ``I`` and ``I + o`` (``o`` in
    ``{-1, 0, 1}^3``, not zero; 0 where ``I + o`` is outside), float ``(nx, ny, nz)``.

    A cube ``Q`` contains both when, on every axis, ``Q_d`` is ``I_d - 1`` or ``I_d`` (``o_d = 0``),
    ``I_d`` (``o_d = 1``) or ``I_d - 1`` (``o_d = -1``)."""
    cm = np.pad(np.asarray(cube_mask, float), 1)     # cube Q at cm[Q + 1]; outside: not kept
    shape = tuple(n - 1 for n in cm.shape)           # node counts
    choices = [(-1, 0) if od == 0 else ((0,) if od == 1 else (-1,)) for od in o]
    out = np.zeros(shape)
    for c in np.ndindex(*(len(ch) for ch in choices)):
        sh = [choices[d][c[d]] for d in range(3)]
        out += cm[tuple(slice(1 + sh[d], 1 + sh[d] + shape[d]) for d in range(3))]
    return out


class FiberLayers(NamedTuple):
    """The fiber of each cube layer (``nz - 1`` rows), as :func:`fiber_layers` samples it."""

    direction: np.ndarray   #: (nz-1, 3) reference fiber direction
    xi: np.ndarray          #: (nz-1, 3) cube coordinates of the active pair's "+" point ("-": 1 - xi)
    scale: np.ndarray       #: (nz-1,) factor on the pair's magnitude Ta_bar E a^2
    w: np.ndarray           #: (nz-1, 8) corner weights w+ - w- of the two points


@dataclass(frozen=True)
class LatticeGeometry:
    """One lattice: parameters, node counts, fibers, clamped faces (validated on construction).

    Parameters
    ----------
    params : LatticeParams
    shape : (nx, ny, nz)
        Nodes per axis, each >= 2 (stored as a tuple of ints).
    fibers : Fibers, optional
    clamp : mapping face -> components, optional
        Prescribed displacement components on faces, e.g. ``{"x-": "x", "x+": "x"}`` (rollers) or
        ``"xyz"`` (clamped); stored as a tuple of ``(face, components)`` pairs in the given order
        (``dict(geometry.clamp)`` is the mapping).
    mask : array of bool ``(nx, ny, nz)``, optional
        The tissue (True) of a user's own geometry: only cubes with 8 tissue corners are kept (see the
        module docstring). None: the whole box.
    fiber_angles : array of float ``(nx, ny, nz)``, optional
        Fiber angle per node (radians from +x in the x-y plane): one fiber per cube instead of the
        ``fibers``' layers (which must still be given, uniform or rotating, for their kind).
    """

    params: object          # a LatticeParams (lattice.py, which imports this module)
    shape: tuple
    fibers: Fibers | None = None
    clamp: tuple = ()
    mask: np.ndarray | None = field(default=None, compare=False, repr=False)
    fiber_angles: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        shape = tuple(int(s) for s in self.shape)
        if len(shape) != 3 or min(shape) < 2:
            raise ConfigError(f"shape must be three node counts >= 2, got {shape}")
        clamp = dict(self.clamp or {})       # a mapping or (face, components) pairs
        for face, comps in clamp.items():
            if face not in FACES:
                raise ConfigError(f"clamp face must be one of {', '.join(FACES)}, got {face!r}")
            if not comps or any(ch not in "xyz" for ch in comps):
                raise ConfigError(f"clamp components of {face} must be letters of 'xyz', got {comps!r}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "clamp", tuple(clamp.items()))
        if self.mask is not None:
            from scipy.ndimage import label

            from emtaichi.core.tissue import check_mask

            m = check_mask(self.mask, shape)
            cubes = kept_cubes(m)
            if not cubes.any():
                raise ConfigError("mask keeps no cube of the mechanics lattice (a cube is kept when its 8 "
                                  "corners are tissue): the tissue must be at least 2 nodes thick everywhere")
            lab, n = label(cubes)
            if n > 1:
                sizes = np.sort(np.bincount(lab.ravel())[1:])[::-1]
                raise ConfigError(
                    f"mask's cubes (those with 8 tissue corners) form {n} parts joined by no face (of "
                    f"{', '.join(map(str, sizes[:4]))}{', ...' if n > 4 else ''} cubes); "
                    f"{_part_contact(lab)}; the mechanics needs one body: thicken the tissue there")
            object.__setattr__(self, "mask", m)
            object.__setattr__(self, "_cubes", cubes)
        if self.fiber_angles is not None:
            from emtaichi.core.tissue import check_fiber_angles

            if not self.has_fibers:
                raise ConfigError("fiber_angles needs fibers of kind uniform or rotating (the active force "
                                  "acts along them)")
            object.__setattr__(self, "fiber_angles", check_fiber_angles(self.fiber_angles, shape, self.mask))

    def with_params(self, params) -> "LatticeGeometry":
        """The same lattice with other parameter values."""
        return replace(self, params=params)

    # -- the nodes ----------------------------------------------------------------------------------
    @property
    def a(self) -> float:
        """Lattice spacing, m."""
        return self.params.a

    @property
    def cshape(self) -> tuple:
        """Cubes per axis ``(nx-1, ny-1, nz-1)``."""
        return tuple(n - 1 for n in self.shape)

    @property
    def n_nodes(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    def reference_positions(self) -> np.ndarray:
        """Reference node positions ``(nx, ny, nz, 3)``, m."""
        g = np.meshgrid(*[np.arange(n) * self.params.a for n in self.shape], indexing="ij")
        return np.stack(g, axis=-1)

    def axis_cube_counts(self) -> list:
        """:func:`axis_cube_counts` of this lattice."""
        return axis_cube_counts(self.shape)

    def node_masses(self) -> np.ndarray:
        """:func:`node_masses` of this lattice (kg, f64; zero at a frozen node)."""
        return node_masses(self.params, self.shape, self.cube_mask() if self.masked else None)

    # -- a user's own tissue ------------------------------------------------------------------------
    @property
    def masked(self) -> bool:
        """Whether a tissue mask removes cubes (the structural switch of the masked kernels)."""
        return self.mask is not None

    @property
    def cube_fibers(self) -> bool:
        """Whether the fibers are one per cube (a fiber field) instead of one per cube layer."""
        return self.fiber_angles is not None

    def cube_mask(self) -> np.ndarray:
        """The kept cubes, bool ``(nx-1, ny-1, nz-1)`` (all of them without a mask)."""
        return self._cubes if self.masked else np.ones(self.cshape, bool)

    def live_nodes(self) -> np.ndarray:
        """Nodes of at least one kept cube, bool ``(nx, ny, nz)`` (the others are frozen)."""
        return _corner_sum(self.cube_mask()) > 0

    def bond_counts(self, o) -> np.ndarray:
        """:func:`bond_counts` of this lattice's kept cubes (float ``(nx, ny, nz)``)."""
        return bond_counts(self.cube_mask(), o)

    def cube_tension(self, ta) -> np.ndarray:
        """Cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)``, f64, from a node-indexed ``Ta`` (the mean of
        each cube's 8 corners, as the Lattice's kernels take it) or a cube-indexed one (as it is)."""
        ta = np.asarray(ta, np.float64)
        if ta.shape == self.shape:
            return sum(ta[tuple(slice(s, n - 1 + s) for s, n in zip(c, self.shape))] for c in CORNERS) / 8.0
        if ta.shape == self.cshape:
            return ta
        raise ConfigError(f"Ta must be node-indexed {self.shape} or cube-indexed {self.cshape}, "
                          f"got {ta.shape}")

    def active_tension(self, ta, active: bool, who: str) -> np.ndarray | None:
        """:meth:`cube_tension` of ``ta`` (an ndarray or anything with ``to_numpy()``) for a solver built
        with or without the active force (``who`` names it in the refusals): None without it; a missing,
        mis-shaped or non-finite ``Ta`` is refused in one line."""
        if not active:
            if ta is not None:
                raise ConfigError(f"Ta given to {who} built with active=False")
            return None
        if ta is None:
            raise ConfigError("an active lattice needs the tension Ta (node- or cube-indexed)")
        tab = self.cube_tension(ta.to_numpy() if hasattr(ta, "to_numpy") else ta)
        if not np.all(np.isfinite(tab)):
            raise ConfigError("Ta must be finite everywhere")
        return tab

    # -- faces and clamps -----------------------------------------------------------------------------
    def face_slice(self, face: str) -> tuple:
        """Index of the nodes of ``face`` into a node-shaped array (3 entries, one an int)."""
        axis, side = FACES[face]
        sl = [slice(None)] * 3
        sl[axis] = 0 if side == 0 else self.shape[axis] - 1
        return tuple(sl)

    def check_clamped(self, face: str) -> None:
        """Refuse a face that is not clamped (setting a boundary value there would do nothing)."""
        names = [f for f, _ in self.clamp]
        if face not in names:
            raise ConfigError(f"face {face!r} is not clamped; clamped faces: {', '.join(names) or 'none'}")

    def clamped_mask(self) -> np.ndarray:
        """Degrees of freedom the clamps prescribe, bool ``(nx, ny, nz, 3)``."""
        mask = np.zeros(self.shape + (3,), bool)
        for face, comps in self.clamp:
            for ch in comps:
                mask[self.face_slice(face) + ("xyz".index(ch),)] = True
        return mask

    def clamp_table(self) -> tuple:
        """The clamps as a static table for kernels: ``((axis, node index, (mask x, y, z)), ...)``."""
        return tuple((FACES[f][0], 0 if FACES[f][1] == 0 else self.shape[FACES[f][0]] - 1,
                      tuple(int(ch in comps) for ch in "xyz")) for f, comps in self.clamp)

    # -- fibers ---------------------------------------------------------------------------------------
    @property
    def has_fibers(self) -> bool:
        """Whether the fibers have a direction (kind uniform or rotating)."""
        return self.fibers is not None and self.fibers.kind != "iso"

    def fiber_layers(self) -> FiberLayers:
        """The fiber of each cube layer under the parameters' ``active_rule`` (:func:`fiber_layers`;
        a ConfigError without directed fibers), or with a fiber field the fiber of each cube (arrays
        ``(nx-1, ny-1, nz-1, ...)`` instead of ``(nz-1, ...)``)."""
        if self.cube_fibers:
            fdir, xi, scale = fiber_points(self.cube_fiber_angles(), self.params.active_rule)
        else:
            fdir, xi, scale = fiber_layers(self.fibers, self.shape[2], self.params.active_rule)
        return FiberLayers(fdir, xi, scale, corner_weight_diff(xi))

    def cube_fiber_angles(self) -> np.ndarray:
        """Per cube, the angle (radians) of the mean of its 8 corners' fiber tensors ``f f^T`` (the
        axis, so 0 and 180 degrees are one fiber), ``(nx-1, ny-1, nz-1)``; needs ``fiber_angles``."""
        th = self.fiber_angles
        c2 = sum(np.cos(2 * th[tuple(slice(s, n - 1 + s) for s, n in zip(c, self.shape))]) for c in CORNERS)
        s2 = sum(np.sin(2 * th[tuple(slice(s, n - 1 + s) for s, n in zip(c, self.shape))]) for c in CORNERS)
        return 0.5 * np.arctan2(s2, c2)
