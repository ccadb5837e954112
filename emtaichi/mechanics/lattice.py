"""Three-dimensional lattice mass-spring model (MSM) of the tissue mechanics, in Taichi.

The model (seed section "Three-dimensional lattice mass-spring model", appendix "Mechanical Properties
of the MSM", docs/model.md, section 5) on a cubic lattice of ``nx x ny x nz`` nodes with spacing ``a``;
node ``[i, j, k]`` sits at ``X = (i a, j a, k a)`` in the reference configuration. Every cube (between
nodes ``q`` and ``q + (1, 1, 1)``) carries

- 12 edge springs of stiffness ``k/4`` and 12 face-diagonal springs of ``k/2`` (rest lengths ``a`` and
  ``a sqrt 2``; no body-diagonal springs), so a bulk edge or face diagonal, shared by 4 or 2 cubes,
  sums to ``k``. A spring of stiffness ``k_s`` between nodes ``i`` and ``j`` pushes with
  ``k_s (l - L) n`` along the current unit vector ``n`` from ``i`` to ``j`` (``l`` current, ``L`` rest
  length);
- Kelvin-Voigt dampers ``c/4`` and ``c/2`` beside those springs: ``c_s (n . (v_j - v_i)) n``;
- a volumetric penalty: on each of the 4 pairs of diagonally opposite corners a pair of forces of
  magnitude ``f_v = (sqrt(3) p a^2 / 4) (1 - V / V0)`` along the current line joining them, pushing
  them apart when the cube is compressed. ``V`` is the exact volume of the trilinear (hexahedral) cube;
- an active force (optional): a pair of opposite forces of magnitude ``Ta_bar E a^2`` (``Ta_bar`` the
  mean of the 8 corner values of the tension field, ``E = 5 k / (2 a)``) along the fiber axis through
  the cube centre, applied at the two material points where the reference fiber axis leaves the cube
  and shared among that face's corners by bilinear weights (the trilinear weights of those points). The
  pair pulls the two points together along the current line joining them (contraction).

All forces are internal and come in equal and opposite pairs along the lines joining their points of
application, so the total force and torque vanish and free boundaries need no special treatment.

The lattice's description (parameters, node counts, fibers, clamped faces; reference positions, node
masses, fiber layers) is a :class:`~emtaichi.mechanics.geometry.LatticeGeometry`, ``Lattice.geometry``: the
quasi-static solver builds the same one, so both validate and derive them in one place.

Gather, not scatter
-------------------
Forces are gathered per node: a node sums what acts on it, so no float atomics are needed and a step is
bit-deterministic on the CPU backend. Springs and dampers: a node visits its 6 axial and 12
face-diagonal neighbours; the spring to a neighbour carries ``k/4`` (or ``k/2``) times the number of
existing cubes that contain both nodes (the per-cube construction summed exactly, fewer at faces,
edges and corners). Penalty and active forces: a node visits its up to 8 adjacent cubes and adds that
cube's contribution to this corner, from per-cube quantities (``pen``, ``act``) computed in a cube
pass earlier in the step.

Integrator
----------
Velocity Verlet with a predicted velocity for the velocity-dependent forces::

    u_{n+1}  = u_n + dt v_n + dt^2 / 2 a_n
    v*       = v_n + dt a_n                                  (predicted velocity, Euler, O(dt^2))
    a_{n+1}  = F(u_{n+1}, v*) / m
    v_{n+1}  = v_n + dt / 2 (a_n + a_{n+1})

One force evaluation per step. The predictor's O(dt^2) error enters ``v_{n+1}`` multiplied by
``dt c / m``, so the scheme stays second order with damping (tested by step halving), and it is the
plain, symplectic velocity Verlet when ``c = 0``. For one mode ``x'' = -w^2 x - g x'`` the scheme is
stable iff ``(dt w)^2 / 4 + dt g < 1`` (derived from its 3x3 amplification matrix; ``dt w < 2``
undamped, ``dt g < 1`` for pure damping), i.e. ``dt < 2 / (g + sqrt(g^2 + w^2))``.

A step is three passes, each reading only what no other thread writes in that pass:
``drift`` (own node: ``u``, ``vp = v*``, prescribed boundary values), ``cubes`` (per-cube penalty and
active force from ``u`` and ``Ta``), ``kick`` (per node: gathers ``u`` and ``vp`` of neighbours, writes its
own ``acc`` and ``v``). ``vp`` is the buffer neighbours read for damping while ``v`` is written, so
velocities are never updated in place under a neighbour's read.

That is the reference step (``fast=False``). The default fast path computes each bond and each penalty
diagonal once: a split pass (the 9 forward bonds of every node into ``sf``, and per cube its penalty,
active pair and 4 penalty diagonals into ``pd``) and a kick that gathers them with signs. The kick
reads no neighbour's ``u`` or ``vp``, so it also performs the next step's drift in place: after the
first drift a step is two parallel loops. Nodes off the faces skip the index tests (every bond exists at
full multiplicity there), and the cube's signed corner sums are taken by butterflies. Same forces as
the reference up to the order of summation.

Stability bound
---------------
:meth:`Lattice.stability` bounds the largest eigenvalue of ``M^-1 K`` (springs, penalty and the active
pair's geometric stiffness at ``ta_max``) and of ``M^-1 C`` (dampers, plus a drag) by Gershgorin row
sums of the linearised operators at the reference configuration, boundary rows included, and returns
``dt_max = 2 / (G + sqrt(G^2 + W^2))``. :meth:`Lattice.check_dt` refuses a larger step with a
:class:`StabilityError` that states the bound.

Fields (``nx, ny, nz`` nodes; ``dtype`` f32 or f64)
-------------------------------------------------
- ``u``   (nx, ny, nz) vec3, m: displacement from the reference position (displacements, not
  positions, are stored so that f32 keeps the digits of small strains);
- ``v``   (nx, ny, nz) vec3, m/s: velocity;
- ``vp``  (nx, ny, nz) vec3, m/s: predicted velocity ``v*`` read by neighbours' dampers;
- ``acc`` (nx, ny, nz) vec3, m/s^2: acceleration ``F/m`` of the last force evaluation;
- ``mass`` (nx, ny, nz), kg: ``rho a^3`` times (adjacent cubes) / 8;
- ``pen`` (nx-1, ny-1, nz-1), N: penalty force magnitude ``f_v`` per cube (only with ``penalty``);
- ``act`` (nx-1, ny-1, nz-1) vec3, N: active pair ``T d`` per cube, ``d`` the current unit vector from
  the "-" to the "+" point (only with ``active``);
- ``fiber_dir`` (nz-1,) vec3: reference fiber direction of each cube layer (only with fibers);
- ``fiber_xi`` (nz-1,) vec3: cube coordinates in [0, 1]^3 of the "+" point (the "-" point is
  ``1 - xi``); ``fiber_scale`` (nz-1,): factor on ``Ta_bar E a^2`` (1 for the seed's rule);
  ``fiber_w`` (nz-1,) 8-vector: ``w+ - w-`` of the 8 corners (order ``(sx, sy, sz)`` binary, x major).
  With a fiber field (``fiber_angles``) these four are cube-indexed, ``(nx-1, ny-1, nz-1)``; kernels read
  them through :meth:`Lattice.fiber_of` (cube ``Q``).
- ``cube_on`` (nx-1, ny-1, nz-1) i8 and ``full`` (nx, ny, nz) i8 (only with a ``mask``): 1 for a kept cube,
  and for a node all of whose 8 adjacent cubes are kept (the fast path's nodes without index tests).

A user's own tissue (``mask``)
------------------------------
Only the cubes whose 8 corners are tissue are kept (:class:`~emtaichi.mechanics.geometry.LatticeGeometry`): a
bond carries ``k/4`` (``k/2``) times the number of kept cubes containing it, counted on the fly from
``cube_on`` at nodes that are not ``full``; a node gathers only its kept cubes' penalty and active forces.
A node of no kept cube (frozen) feels no force and stays at rest (its mass, zero in the geometry, is
``rho a^3 / 8`` here only so that ``F / m`` is defined). Without a mask none of this is compiled: the
box's kernels are the same code as before.

The tension field ``Ta`` (dimensionless, node-indexed ``[i, j, k]``, owned by the excitation subsystem)
is passed to :meth:`Lattice.step` as a field and read by the kernels as ``ti.template()``.
"""



import logging
import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import taichi as ti

from emtaichi.core import fieldcopy, units
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.precision import check_precision, dtypes
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.geometry import (CORNERS, FACES, LatticeGeometry, bond_counts, corner_weight_diff,
                                         cube_counts, fiber_layers, node_masses)

log = logging.getLogger(__name__)

# FACES, fiber_layers and corner_weight_diff are the lattice description's (geometry.py), named here too
__all__ = ["LatticeParams", "Lattice", "StabilityError", "stable_dt", "FACES", "fiber_layers",
           "corner_weight_diff", "gershgorin_rates", "youngs_modulus_v", "poisson_ratio_v"]

# 6 axial and 12 face-diagonal neighbour offsets of a node
_AXIAL = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
_DIAG = ([(sx, sy, 0) for sx in (1, -1) for sy in (1, -1)]
         + [(sx, 0, sz) for sx in (1, -1) for sz in (1, -1)]
         + [(0, sy, sz) for sy in (1, -1) for sz in (1, -1)])
_NEIGHBOURS = [(o, 0.25) for o in _AXIAL] + [(o, 0.5) for o in _DIAG]  # (offset, per-cube share of k)
_CORNERS = CORNERS  # the 8 cube corners, (sx, sy, sz) binary, x major
#: the 9 forward neighbour offsets (each unordered bond once, at its end with the lower index) and
#: their per-cube share of k: the split pass's bonds
_FORWARD = ([((1, 0, 0), 0.25), ((0, 1, 0), 0.25), ((0, 0, 1), 0.25)]
            + [((1, sy, 0), 0.5) for sy in (1, -1)] + [((1, 0, sz), 0.5) for sz in (1, -1)]
            + [((0, 1, sz), 0.5) for sz in (1, -1)])



def _bond_cubes(o) -> list:
    """Offsets ``Q - I`` of the cubes that can contain the bond from node ``I`` to ``I + o``."""
    ch = [(-1, 0) if od == 0 else ((0,) if od == 1 else (-1,)) for od in o]
    return [(x, y, z) for x in ch[0] for y in ch[1] for z in ch[2]]


SEED_SLAB_A = 0.03 * units.CM       #: the seed's 3D lattice spacing, m
SEED_SLAB_C = 500 * units.CM_PER_S  #: the seed's elastic wave speed, m/s
SEED_SLAB_DE = 11 * units.CM2_PER_S  #: the seed's elastic diffusion eta/rho, m^2/s
SEED_SLAB_DT = 3.27 * units.US      #: the seed's mechanics time step, s


class StabilityError(ConfigError):
    """The time step is above the lattice's stability bound (the message states the bound)."""


def youngs_modulus_v(k: float, p: float, a: float) -> float:
    """Seed the analytic E_v: Young's modulus with penalty, ``k (3 a p + 5 k) / (a (a p + 2 k))`` (Pa)."""
    return k * (3 * a * p + 5 * k) / (a * (a * p + 2 * k))


def poisson_ratio_v(k: float, p: float, a: float) -> float:
    """Seed the analytic nu_v: Poisson's ratio with penalty, ``(a p + k) / (2 a p + 4 k)``."""
    return (a * p + k) / (2 * a * p + 4 * k)


@dataclass(frozen=True)
class LatticeParams(Config):
    """Material and lattice parameters of the MSM, SI. Defaults: the seed's 3D slab.

    ``E = 5 k / (2 a)`` (Young's modulus without penalty, the reference modulus of the active force),
    ``eta = 5 c / (2 a)``, ``p_bar = p / E``; the seed's slab has C = sqrt(E/rho) = 5 m/s,
    D_e = eta / rho = 11 cm^2/s, a = 0.3 mm, p = 15 k / (2 a) (p_bar = 3).
    """

    k: float = param(3.0, "spring constant of a bulk edge (per cube k/4 edges, k/2 face diagonals)",
                     unit="N/m", gt=0.0)
    c: float = param(1.32e-4, "damping constant of a bulk edge (per cube c/4, c/2)", unit="N s/m",
                     ge=0.0)
    p: float = param(7.5e4, "volumetric penalty pressure", unit="Pa", ge=0.0)
    rho: float = param(1000.0, "density (node mass rho a^3 x adjacent cubes / 8)", unit="kg/m^3",
                       gt=0.0)
    a: float = param(3e-4, "lattice spacing", unit="m", gt=0.0)
    ta_max: float = param(0.15, "largest active tension the stability bound allows for", unit="1",
                          ge=0.0, le=1.0)
    active_rule: str = param("seed", "active pair magnitude: seed = Ta E a^2 (stress Ta E / max(|cos|,"
                             "|sin|)); stress = scaled so the active stress is Ta E along any fiber",
                             choices=("seed", "stress"))

    # -- constructors -----------------------------------------------------------------------------
    @classmethod
    def from_moduli(cls, E: float, eta: float = 0.0, rho: float = 1000.0, a: float = 3e-4,
                    p_over_E: float = 3.0, **kw) -> "LatticeParams":
        """From Young's modulus without penalty ``E`` (Pa), damping ``eta`` (Pa s), ``p / E``."""
        return cls(k=2 * E * a / 5, c=2 * eta * a / 5, p=p_over_E * E, rho=rho, a=a, **kw)

    @classmethod
    def from_wave_speed(cls, C: float = SEED_SLAB_C, D_e: float = SEED_SLAB_DE, rho: float = 1000.0,
                        a: float = SEED_SLAB_A, p_over_E: float = 3.0, **kw) -> "LatticeParams":
        """From the wave speed ``C = sqrt(E / rho)`` (m/s) and elastic diffusion ``D_e = eta / rho``
        (m^2/s), the way the seed's table gives them."""
        return cls.from_moduli(rho * C * C, rho * D_e, rho, a, p_over_E, **kw)

    @classmethod
    def seed_slab(cls, **kw) -> "LatticeParams":
        """The seed's 3D slab: C 5 m/s, D_e 11 cm^2/s, a 0.3 mm, rho 1000, p_bar 3."""
        return cls.from_wave_speed(**kw)

    @classmethod
    def seed_bar(cls, p_over_E: float = 3.0, **kw) -> "LatticeParams":
        """The seed's characterization bar (table "Parameters for MSM model used in Appendix"):
        k = 5e5 N/m, c = 1414.212 N s/m, a = 1 cm, rho = 1000 (E = 125 MPa, eta = 353553 Pa s)."""
        E = 5 * 5e5 / (2 * 0.01)
        return cls(k=5e5, c=1414.212, p=p_over_E * E, rho=1000.0, a=0.01, **kw)

    # -- derived quantities -------------------------------------------------------------------------
    @property
    def E(self) -> float:
        """Young's modulus without penalty ``5 k / (2 a)``, Pa."""
        return 2.5 * self.k / self.a

    @property
    def eta(self) -> float:
        """Kelvin-Voigt damping modulus ``5 c / (2 a)``, Pa s."""
        return 2.5 * self.c / self.a

    @property
    def p_bar(self) -> float:
        return self.p / self.E

    @property
    def E_v(self) -> float:
        """Young's modulus with penalty, the analytic E_v, Pa."""
        return youngs_modulus_v(self.k, self.p, self.a)

    @property
    def nu_v(self) -> float:
        """Poisson's ratio with penalty, the analytic nu_v."""
        return poisson_ratio_v(self.k, self.p, self.a)

    @property
    def C(self) -> float:
        """Wave speed ``sqrt(E / rho)``, m/s."""
        return math.sqrt(self.E / self.rho)

    @property
    def D_e(self) -> float:
        """Elastic diffusion ``eta / rho``, m^2/s."""
        return self.eta / self.rho

    @property
    def node_mass(self) -> float:
        """Mass of a bulk node ``rho a^3``, kg."""
        return self.rho * self.a ** 3


def stable_dt(omega_max: float, gamma_max: float) -> float:
    """Largest stable step of the predicted-velocity Verlet for modes with ``w <= omega_max`` (1/s) and
    damping rates ``g <= gamma_max`` (1/s): ``2 / (G + sqrt(G^2 + W^2))``."""
    if omega_max <= 0 and gamma_max <= 0:
        return math.inf
    return 2.0 / (gamma_max + math.sqrt(gamma_max ** 2 + omega_max ** 2))


def gershgorin_rates(shape, params: LatticeParams, *, damping=True, penalty=True, active=False,
                     drag: float = 0.0, cube_mask=None):
    """Gershgorin bounds ``(W, G)`` of the largest eigenfrequency (rad/s, from ``M^-1 K``) and damping
    rate (1/s, from ``M^-1 C``) of the lattice linearised at the reference configuration.

    Row sums over scalar rows ``(node, component)``: springs ``sum_b |K_ii,ab| + sum_j |K_ij,ab|``
    with ``K_ij = -k_s n n^T``; the penalty per cube is ``(p a / 16) S S^T`` (``S`` the corner
    signs), 1.5 p a per adjacent cube; the active pair's geometric stiffness ``T / l (I - d d^T)`` is
    bounded by ``3 T_max / l0`` per adjacent cube with ``T_max = ta_max E a^2`` and ``l0 = a``
    (compression to half the chord allowed). ``cube_mask``: only those cubes kept (a user's tissue);
    frozen nodes (of no kept cube) have no row.
    """
    cubes = np.ones(tuple(n - 1 for n in shape), bool) if cube_mask is None else cube_mask
    ncubes = cube_counts(shape, cube_mask)
    mass = node_masses(params, shape, cube_mask)
    diag = np.zeros(shape + (3, 3))
    off = np.zeros(shape + (3,))
    for o, share in _NEIGHBOURS:
        mult = bond_counts(cubes, o)
        n = np.array(o, float) / np.linalg.norm(o)
        ks = share * mult
        diag += ks[..., None, None] * np.outer(n, n)
        off += ks[..., None] * (np.abs(n) * np.abs(n).sum())
    row_spring = np.abs(diag).sum(axis=-1) + off          # per unit k (and per unit c)
    row_k = params.k * row_spring
    if penalty:
        row_k = row_k + (1.5 * params.p * params.a * ncubes)[..., None]
    if active:
        tmax = params.ta_max * params.E * params.a ** 2
        row_k = row_k + (3.0 * tmax / params.a * ncubes)[..., None]
    live = mass > 0
    W = math.sqrt(float(np.max(row_k[live] / mass[live][..., None])))
    G = float(np.max(params.c * row_spring[live] / mass[live][..., None])) if damping else 0.0
    return W, G + drag


@ti.data_oriented
class Lattice:
    """The mass-spring lattice: fields and kernels (see the module docstring for the model).

    Parameters
    ----------
    params : LatticeParams
    shape : (nx, ny, nz)
        Nodes per axis, each >= 2.
    fibers : Fibers, optional
        Fiber architecture (needed with ``active``; sampled per cube layer).
    precision : {"f32", "f64"}, optional
        Float type of the fields; default: Taichi's default float.
    damping, penalty, active : bool
        Structural switches (compile time): Kelvin-Voigt dampers, volumetric penalty, active fiber force.
        Fields of a switched-off effect are not allocated.
    drag : bool
        Add a mass-proportional drag ``-gamma m v`` (a numerical device for quasi-static relaxation;
        ``gamma`` is an argument of :meth:`step`).
    clamp : mapping face -> components, optional
        Prescribed displacement on faces, e.g. ``{"x-": "x", "x+": "x"}`` (rollers) or ``"xyz"``
        (clamped). Values are ``u0 + u1 sin(omega t)``, set with :meth:`set_boundary`. Free elsewhere.
    serial : bool, optional
        Default of :meth:`step`'s ``serial``; None: True for lattices of at most 4096 nodes.
    cube_tension : bool
        The tension passed to :meth:`step` is cube-indexed, shape ``(nx-1, ny-1, nz-1)``, and read as
        each cube's ``Ta_bar`` directly (a coarse mechanics lattice fed a restricted tension); default:
        node-indexed, ``Ta_bar`` the mean of the 8 corners.
    fast : bool
        Step (and :meth:`prime`) by the split pass: each bond and each penalty diagonal evaluated
        once into ``sf`` / ``pd`` (27 + 12 floats per node) and gathered with signs, nodes off the
        faces without index tests, the next step's drift fused into the kick; two parallel loops
        per step instead of three. The same forces as the reference gather (``fast=False``: every
        node evaluates its 18 bonds itself) up to the order of summation.
    mask : array of bool (nx, ny, nz), optional
        A user's own tissue (True: tissue): only cubes with 8 tissue corners are kept, nodes of none are
        frozen (see the module docstring). Compile time.
    fiber_angles : array of float (nx, ny, nz), optional
        Fiber angle per node (radians): one fiber per cube, the mean of its corners' fiber tensors,
        instead of ``fibers``' layers. Compile time.
    """

    def __init__(self, params: LatticeParams, shape, fibers: Fibers | None = None, *,
                 precision: str | None = None, damping: bool = True, penalty: bool = True,
                 active: bool = False, drag: bool = False,
                 clamp: Mapping[str, str] | None = None, serial: bool | None = None,
                 cube_tension: bool = False, fast: bool = True, mask=None, fiber_angles=None) -> None:
        # validates the shape, the clamps, the mask and the fiber field
        geometry = LatticeGeometry(params, shape, fibers, clamp, mask, fiber_angles)
        if precision is None:
            precision = "f64" if ti.lang.impl.get_runtime().default_fp == ti.f64 else "f32"
        check_precision(precision)
        #: the lattice's description (parameters, node counts, fibers, clamps), shared with QuasiStatic
        self.geometry = geometry
        self.shape = shape = geometry.shape
        self.fibers = geometry.fibers
        self.precision = precision
        self.dtype, self._np = dtypes(precision)
        self.damping = bool(damping)
        self.penalty = bool(penalty)
        self.active = bool(active)
        self.drag = bool(drag)
        self.cube_tension = bool(cube_tension)
        self.fast = bool(fast)
        self.masked = geometry.masked
        self.cube_fibers = geometry.cube_fibers
        self.clamp = clamp = dict(geometry.clamp)
        # static constraint table: ((axis, index, (component mask x, y, z)), ...)
        self._clamp_static = geometry.clamp_table()
        nx, ny, nz = shape
        cshape = (nx - 1, ny - 1, nz - 1)
        dt = self.dtype
        self.u = ti.Vector.field(3, dt, shape=shape)
        self.v = ti.Vector.field(3, dt, shape=shape)
        self.vp = ti.Vector.field(3, dt, shape=shape)
        self.acc = ti.Vector.field(3, dt, shape=shape)
        self.mass = ti.field(dt, shape=shape)
        self.pen = ti.field(dt, shape=cshape) if self.penalty else None
        self.act = ti.Vector.field(3, dt, shape=cshape) if self.active else None
        # the split pass's per-bond and per-diagonal forces (fast path only; rewritten every step)
        self.sf = ti.Vector.field(3, dt, shape=shape + (9,)) if self.fast else None
        self.pd = ti.Vector.field(3, dt, shape=cshape + (4,)) if self.fast and self.penalty else None
        self.fiber_dir = self.fiber_xi = self.fiber_scale = self.fiber_w = None
        # the constant fields, filled together below (one copy kernel, not one per field)
        constants = []
        if self.active or geometry.has_fibers:
            layers = geometry.fiber_layers()
            fshape = cshape if self.cube_fibers else nz - 1
            self.fiber_dir = ti.Vector.field(3, dt, shape=fshape)
            self.fiber_xi = ti.Vector.field(3, dt, shape=fshape)
            self.fiber_scale = ti.field(dt, shape=fshape)
            self.fiber_w = ti.Vector.field(8, dt, shape=fshape)
            constants += [(self.fiber_w, layers.w), (self.fiber_dir, layers.direction),
                          (self.fiber_xi, layers.xi), (self.fiber_scale, layers.scale)]
        if self.clamp:
            self.bc_u0 = ti.Vector.field(3, dt, shape=6)
            self.bc_u1 = ti.Vector.field(3, dt, shape=6)
        else:
            self.bc_u0 = self.bc_u1 = None
        self._bc0 = np.zeros((6, 3))
        self._bc1 = np.zeros((6, 3))
        self.omega = 0.0
        self.t = 0.0
        self.gamma = 0.0
        self._bound_cache: dict = {}
        #: run steps in one serial kernel launch (default for small lattices, <= 4096 nodes)
        self.serial = self.n_nodes <= 4096 if serial is None else bool(serial)
        self.cube_on = self.full = None
        if self.masked:
            cubes = geometry.cube_mask()
            full = np.zeros(shape, bool)
            full[1:-1, 1:-1, 1:-1] = True
            for c in _CORNERS:
                full[1:-1, 1:-1, 1:-1] &= cubes[tuple(slice(1 - s, n - 1 - s) for s, n in zip(c, shape))]
            self.cube_on = ti.field(ti.i8, shape=cshape)
            self.full = ti.field(ti.i8, shape=shape)
            constants += [(self.cube_on, cubes.astype(np.int8)), (self.full, full.astype(np.int8))]
        constants.append((self.mass, self._masses()))
        fieldcopy.from_numpy([f for f, _ in constants],
                             [a if a.dtype == np.int8 else a.astype(self._np_dtype) for _, a in constants])
        log.debug("lattice %s %s: damping=%s penalty=%s active=%s clamp=%s", shape, precision,
                  damping, penalty, active, clamp)

    # -- helpers ----------------------------------------------------------------------------------
    @property
    def _np_dtype(self):
        return self._np

    def _masses(self) -> np.ndarray:
        """The geometry's node masses, a frozen node's (zero) replaced by ``rho a^3 / 8``: no force
        reaches it, so it stays at rest, and ``F / m`` stays defined."""
        m = self.geometry.node_masses()
        P = self.params
        return np.where(m > 0, m, P.rho * P.a ** 3 / 8.0).astype(self._np_dtype)

    @property
    def params(self) -> LatticeParams:
        """The material and lattice parameters (the geometry's; :meth:`set_params` swaps them)."""
        return self.geometry.params

    @property
    def n_nodes(self) -> int:
        return self.geometry.n_nodes

    def reference_positions(self) -> np.ndarray:
        """Reference node positions ``(nx, ny, nz, 3)``, m."""
        return self.geometry.reference_positions()

    def set_params(self, params: LatticeParams) -> None:
        """Swap in new parameter values (no recompilation; the node masses follow ``rho`` and ``a``)."""
        self.geometry = self.geometry.with_params(params)
        self._bound_cache.clear()
        fieldcopy.from_numpy(
            [self.mass, self.fiber_scale],
            [self._masses(), None if self.fiber_scale is None
             else self.geometry.fiber_layers().scale.astype(self._np_dtype)])

    def set_boundary(self, face: str, u0=(0.0, 0.0, 0.0), u1=(0.0, 0.0, 0.0),
                     omega: float | None = None) -> None:
        """Prescribed displacement ``u0 + u1 sin(omega t)`` (m) on a clamped face (only its clamped
        components are used). ``omega`` (rad/s) is shared by all faces."""
        self.geometry.check_clamped(face)
        i = list(FACES).index(face)
        self._bc0[i] = u0
        self._bc1[i] = u1
        if omega is not None:
            self.omega = float(omega)
        fieldcopy.from_numpy([self.bc_u0, self.bc_u1],
                             [self._bc0.astype(self._np_dtype), self._bc1.astype(self._np_dtype)])

    # -- checkpoints ------------------------------------------------------------------------------
    _STATE_FIELDS = ("u", "v", "vp", "acc", "pen", "act", "mass", "bc_u0", "bc_u1")

    def state_dict(self) -> dict:
        """Everything a checkpoint needs to continue bit for bit: numpy copies of the node and cube
        fields (u, v, the predicted v, acc, the cubes' penalty and active forces, masses, boundary
        values) and the scalars t, gamma, omega (fiber layers follow from the parameters)."""
        from emtaichi.core.state import fields_state

        return dict(fields_state(self, self._STATE_FIELDS), t=self.t, gamma=self.gamma, omega=self.omega,
                    bc0=self._bc0.copy(), bc1=self._bc1.copy())

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict` into a Lattice built with the same parameters."""
        from emtaichi.core.state import load_fields_state

        load_fields_state(self, d, self._STATE_FIELDS)
        self.t, self.gamma, self.omega = float(d["t"]), float(d["gamma"]), float(d["omega"])
        self._bc0, self._bc1 = np.array(d["bc0"]), np.array(d["bc1"])

    def set_state(self, u=None, v=None, ta=None, t: float = 0.0) -> None:
        """Set displacement (m) and velocity (m/s) arrays ``(nx, ny, nz, 3)`` (None: zero), the time,
        and evaluate the forces (``acc``) of that state."""
        z = np.zeros(self.shape + (3,), self._np_dtype)
        # acc zero: prime is a zero-length step, a stale non-finite acc would survive 0 * acc
        fieldcopy.from_numpy([self.u, self.v, self.acc],
                             [z if u is None else np.asarray(u, self._np_dtype),
                              z if v is None else np.asarray(v, self._np_dtype), z])
        self.t = float(t)
        self.prime(ta)

    # -- stability --------------------------------------------------------------------------------
    def stability(self, gamma: float | None = None) -> dict:
        """Gershgorin rates and the largest stable step: ``{"omega_max", "gamma_max", "dt_max"}``."""
        g = self.gamma if gamma is None else gamma
        key = (self.params, g)
        if key not in self._bound_cache:
            W, G = gershgorin_rates(self.shape, self.params, damping=self.damping,
                                    penalty=self.penalty, active=self.active,
                                    drag=g if self.drag else 0.0,
                                    cube_mask=self.geometry.cube_mask() if self.masked else None)
            self._bound_cache[key] = {"omega_max": W, "gamma_max": G, "dt_max": stable_dt(W, G)}
        return self._bound_cache[key]

    def check_dt(self, dt: float, gamma: float | None = None) -> None:
        """Refuse a step above the stability bound (:class:`StabilityError` naming the bound)."""
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise StabilityError(f"dt must be a positive finite number of seconds, got {dt!r}")
        b = self.stability(gamma)
        if dt > b["dt_max"]:
            raise StabilityError(
                f"dt must be <= {b['dt_max']:.6g} s (the lattice's stability bound: Gershgorin "
                f"omega_max {b['omega_max']:.6g} rad/s, damping rate {b['gamma_max']:.6g} 1/s, "
                f"dt_max = 2/(G + sqrt(G^2 + W^2))), got {dt:.6g} s")

    # -- the per-node and per-cube pieces (ti.func, for fused steppers) -----------------------------
    @ti.func
    def fiber_of(self, f: ti.template(), Q):
        """Cube ``Q``'s entry of the fiber field ``f`` (``fiber_w``, ``fiber_xi``, ``fiber_dir`` or
        ``fiber_scale``): its layer's, or its own with a fiber field."""
        if ti.static(self.cube_fibers):
            return f[Q]
        else:
            return f[Q[2]]

    @ti.func
    def corner_weight(self, s: ti.template(), xi):
        """Trilinear weight of cube corner ``s`` (static (0|1, 0|1, 0|1)) at cube coordinates ``xi``."""
        w = 1.0
        for d in ti.static(range(3)):
            if ti.static(s[d] == 1):
                w *= xi[d]
            else:
                w *= 1.0 - xi[d]
        return w

    @ti.func
    def cube_update(self, Q, ta: ti.template(), p, e_act, a):
        """Per-cube penalty magnitude ``pen[Q]`` and active pair ``act[Q]`` from ``u`` and ``Ta``.

        ``Ta_bar`` is the mean of the cube's 8 corner values of the node-indexed ``ta``, or ``ta[Q]``
        itself when the lattice was built with ``cube_tension=True`` (a cube-indexed tension)."""
        self.cube_forces(Q, self.tension_bar(Q, ta), p, e_act, a)

    @ti.func
    def tension_bar(self, Q, ta: ti.template()):
        """``Ta_bar`` of cube ``Q`` (see :meth:`cube_update`; zero without the active force)."""
        tbar = ti.cast(0.0, self.dtype)
        if ti.static(self.active):
            if ti.static(self.cube_tension):
                tbar = ta[Q]
            else:
                tasum = ti.cast(0.0, self.dtype)
                for n in ti.static(range(8)):
                    tasum += ta[Q + ti.Vector(_CORNERS[n])]
                tbar = tasum / 8.0
        return tbar

    @ti.func
    def cube_forces(self, Q, tbar, p, e_act, a):
        """Per-cube ``pen[Q]`` and ``act[Q]`` from ``u`` and the cube's mean tension ``tbar`` (a value:
        fused steppers that interpolate or restrict the tension call this directly)."""
        H0, H1, H2, e_, f_, g_, dvec = self._cube_moments(Q, False)
        self._cube_store(Q, H0, H1, H2, e_, f_, g_, dvec, tbar, p, e_act, a)

    @ti.func
    def cube_forces_split(self, Q, tbar, p, e_act, a):
        """:meth:`cube_forces` with the corner sums taken by butterflies (about half the additions;
        the same sums in another order) and then, with the penalty, :meth:`penalty_diagonals` from
        the magnitude in registers: the fast path's cube work."""
        H0, H1, H2, e_, f_, g_, dvec = self._cube_moments(Q, True)
        pen = self._cube_store(Q, H0, H1, H2, e_, f_, g_, dvec, tbar, p, e_act, a)
        if ti.static(self.penalty):
            self._diagonals(Q, pen, a)

    @ti.func
    def _cube_moments(self, Q, butterfly: ti.template()):
        """Signed corner sums of ``u`` over cube ``Q`` (unscaled): ``H_d = sum s_d u`` (s = +-1 by
        corner), the products ``e = sum s_x s_y u``, ``f = sum s_y s_z u``, ``g = sum s_x s_z u``, and
        the fiber chord ``dvec = sum (w+ - w-) u``. ``butterfly``: by differences and sums along x,
        then y and z (24 vector additions instead of 48)."""
        H0 = ti.Vector.zero(self.dtype, 3)
        H1 = ti.Vector.zero(self.dtype, 3)
        H2 = ti.Vector.zero(self.dtype, 3)
        e_ = ti.Vector.zero(self.dtype, 3)
        f_ = ti.Vector.zero(self.dtype, 3)
        g_ = ti.Vector.zero(self.dtype, 3)
        dvec = ti.Vector.zero(self.dtype, 3)
        if ti.static(butterfly):
            # corners n = 4 sx + 2 sy + sz; x differences dx and sums sx of the 4 (sy, sz) edges
            u0 = self.u[Q]
            u1 = self.u[Q + ti.Vector([0, 0, 1])]
            u2 = self.u[Q + ti.Vector([0, 1, 0])]
            u3 = self.u[Q + ti.Vector([0, 1, 1])]
            u4 = self.u[Q + ti.Vector([1, 0, 0])]
            u5 = self.u[Q + ti.Vector([1, 0, 1])]
            u6 = self.u[Q + ti.Vector([1, 1, 0])]
            u7 = self.u[Q + ti.Vector([1, 1, 1])]
            d0, d1, d2, d3 = u4 - u0, u5 - u1, u6 - u2, u7 - u3
            s0, s1, s2, s3 = u4 + u0, u5 + u1, u6 + u2, u7 + u3
            H0 = (d0 + d1) + (d2 + d3)
            H1 = (s2 - s0) + (s3 - s1)
            s10 = s1 - s0
            s32 = s3 - s2
            H2 = s10 + s32
            if ti.static(self.penalty):
                e_ = (d2 - d0) + (d3 - d1)
                f_ = s32 - s10
                g_ = (d1 - d0) + (d3 - d2)
            if ti.static(self.active):
                w = self.fiber_of(self.fiber_w, Q)
                dvec = (w[0] * u0 + w[1] * u1 + w[2] * u2 + w[3] * u3
                        + w[4] * u4 + w[5] * u5 + w[6] * u6 + w[7] * u7)
        else:
            for n in ti.static(range(8)):
                s = ti.static(_CORNERS[n])
                uu = self.u[Q + ti.Vector(s)]
                sx = ti.static(2 * s[0] - 1)
                sy = ti.static(2 * s[1] - 1)
                sz = ti.static(2 * s[2] - 1)
                H0 += sx * uu
                H1 += sy * uu
                H2 += sz * uu
                if ti.static(self.penalty):
                    e_ += (sx * sy) * uu
                    f_ += (sy * sz) * uu
                    g_ += (sx * sz) * uu
                if ti.static(self.active):
                    dvec += self.fiber_of(self.fiber_w, Q)[n] * uu
        return H0, H1, H2, e_, f_, g_, dvec

    @ti.func
    def _cube_store(self, Q, H0, H1, H2, e_, f_, g_, dvec, tbar, p, e_act, a):
        """``pen[Q]`` and ``act[Q]`` from the corner sums of :meth:`_cube_moments`; returns ``pen``."""
        pen = ti.cast(0.0, self.dtype)
        inv4a = 0.25 / a
        H0 *= inv4a
        H1 *= inv4a
        H2 *= inv4a
        if ti.static(self.penalty):
            # det(I + H) - 1 from the invariants of H (precise for small strains), H columns H0..H2
            tr = H0[0] + H1[1] + H2[2]
            tr2 = (H0[0] * H0[0] + H1[1] * H1[1] + H2[2] * H2[2]
                   + 2.0 * (H1[0] * H0[1] + H2[0] * H0[2] + H2[1] * H1[2]))
            det = H0.dot(H1.cross(H2))
            j1 = tr + 0.5 * (tr * tr - tr2) + det
            b = H0 + ti.Vector([1.0, 0.0, 0.0], self.dtype)
            c = H1 + ti.Vector([0.0, 1.0, 0.0], self.dtype)
            d = H2 + ti.Vector([0.0, 0.0, 1.0], self.dtype)
            inv2a = 0.5 / a
            e_ *= inv2a
            f_ *= inv2a
            g_ *= inv2a
            corr = (b.dot(e_.cross(g_)) + e_.dot(c.cross(f_)) + g_.dot(f_.cross(d))) / 12.0
            pen = ti.static(math.sqrt(3.0) / 4.0) * p * a * a * (-(j1 + corr))
            self.pen[Q] = pen
        if ti.static(self.active):
            xi = self.fiber_of(self.fiber_xi, Q)
            dvec += a * (2.0 * xi - 1.0)
            T = tbar * e_act * a * a * self.fiber_of(self.fiber_scale, Q)
            self.act[Q] = (T / dvec.norm()) * dvec
        return pen

    @ti.func
    def bond_geometry(self, I, o: ti.template(), ui, a):
        """The bond from node ``I`` to ``I + o`` at the current ``u``: ``(dd, l, s, q)`` with ``dd`` the
        bond vector, ``l`` its length, and ``(l - L0) / l = s q`` without cancellation (``s = 2 a o.du +
        du.du``, ``q = 1 / (l (l + L0))``, so ``1 / l = (l + L0) q``). No index checks."""
        J = I + ti.Vector(o)
        L0 = ti.static(math.sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2)) * a
        du = self.u[J] - ui
        odu = ti.cast(0.0, self.dtype)  # o . du (zero components skipped at compile time), in the
        # lattice's precision: a bare 0.0 takes ti.init's default_fp (f32 in the scenes)
        for d in ti.static(range(3)):
            if ti.static(o[d] != 0):
                odu += o[d] * du[d]
        dd = du
        for d in ti.static(range(3)):
            if ti.static(o[d] != 0):
                dd[d] += o[d] * a
        l = ti.sqrt(dd.dot(dd))
        q = 1.0 / (l * (l + L0))                             # the one division
        return dd, l, 2.0 * a * odu + du.dot(du), q

    @ti.func
    def bond_multiplicity(self, I, o: ti.template()):
        """Number of existing cubes that contain node ``I`` and its neighbour ``I + o`` (0 when the
        neighbour is outside)."""
        N = ti.static(self.shape)
        mult = 1
        if ti.static(self.masked):
            # the kept cubes Q containing both: Q_d in {I_d - 1, I_d} (o_d = 0), I_d (1), I_d - 1 (-1)
            mult = 0
            for c in ti.static(_bond_cubes(o)):
                Q = I + ti.Vector(c)
                inside = 1
                for d in ti.static(range(3)):
                    inside *= ti.select(Q[d] >= 0, 1, 0) * ti.select(Q[d] <= N[d] - 2, 1, 0)
                if inside > 0:
                    mult += ti.cast(self.cube_on[Q], ti.i32)
        else:
            for d in ti.static(range(3)):
                if ti.static(o[d] == 0):
                    mult *= ti.select(I[d] >= 1, 1, 0) + ti.select(I[d] <= N[d] - 2, 1, 0)
                elif ti.static(o[d] == 1):
                    mult *= ti.select(I[d] <= N[d] - 2, 1, 0)
                else:
                    mult *= ti.select(I[d] >= 1, 1, 0)
        return mult

    @ti.func
    def _bond(self, I, o: ti.template(), ui, vi, ks, cs, a):
        """Spring and damper force over the current length, and the current bond vector, from node
        ``I`` to ``I + o``: ``(f / l, dd)``, the force on ``I`` being ``(f / l) dd``. No index checks."""
        dd, l, s, q = self.bond_geometry(I, o, ui, a)
        fl = ks * s * q                                      # spring force / l
        if ti.static(self.damping):
            J = I + ti.Vector(o)
            L0 = ti.static(math.sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2)) * a
            il = (l + L0) * q
            fl += cs * il * il * dd.dot(self.vp[J] - vi)     # damper force / l
        return fl, dd

    @ti.func
    def spring_force(self, I, o: ti.template(), share: ti.template(), ui, vi, ks, cs, a):
        """Spring and damper force (N) on node ``I`` from its neighbour ``I + o`` (``o`` a static offset
        of :data:`_NEIGHBOURS`, ``share`` its per-cube share of ``k``), times the number of existing
        cubes that contain both nodes (zero when none). ``ui``, ``vi``: ``u[I]``, ``vp[I]``."""
        mult = self.bond_multiplicity(I, o)
        f = ti.Vector.zero(self.dtype, 3)
        if mult > 0:
            fl, dd = self._bond(I, o, ui, vi, ks, cs, a)
            f = ((share * mult) * fl) * dd
        return f

    @ti.func
    def spring_force_interior(self, I, o: ti.template(), ui, vi, ks, cs, a):
        """:meth:`spring_force` at a node off every face: the bond lies in all the cubes it can (4
        for an edge, 2 for a face diagonal), so its multiplicity times its share is exactly 1 and no
        index is tested. Bit for bit what :meth:`spring_force` gives there."""
        fl, dd = self._bond(I, o, ui, vi, ks, cs, a)
        return fl * dd

    @ti.func
    def has_cube(self, I, s: ti.template()):
        """1 when the cube of which node ``I`` is corner ``s`` (a static 0/1 offset) exists, else 0."""
        N = ti.static(self.shape)
        inside = 1
        for d in ti.static(range(3)):
            if ti.static(s[d] == 1):
                inside *= ti.select(I[d] >= 1, 1, 0)
            else:
                inside *= ti.select(I[d] <= N[d] - 2, 1, 0)
        if ti.static(self.masked):
            if inside > 0:
                inside = ti.cast(self.cube_on[I - ti.Vector(s)], ti.i32)
        return inside

    @ti.func
    def node_force(self, I, ks, cs, a):
        """Total force (N) on node ``I`` from springs, dampers (reads ``u``, ``vp``) and the adjacent
        cubes' ``pen`` and ``act`` (call :meth:`cube_update` for all cubes first)."""
        N = ti.static(self.shape)
        ui = self.u[I]
        vi = self.vp[I]
        f = ti.Vector.zero(self.dtype, 3)
        for nb in ti.static(_NEIGHBOURS):
            f += self.spring_force(I, nb[0], nb[1], ui, vi, ks, cs, a)
        if ti.static(self.penalty or self.active):
            for n8 in ti.static(range(8)):
                s = ti.static(_CORNERS[n8])
                Q = I - ti.Vector(s)
                if self.has_cube(I, s) > 0:
                    if ti.static(self.penalty):
                        op = ti.static((1 - 2 * s[0], 1 - 2 * s[1], 1 - 2 * s[2]))
                        r = ti.Vector([-op[0] * a, -op[1] * a, -op[2] * a], self.dtype) \
                            + (ui - self.u[I + ti.Vector(op)])
                        f += self.pen[Q] / r.norm() * r
                    if ti.static(self.active):
                        f -= self.fiber_of(self.fiber_w, Q)[n8] * self.act[Q]
        return f

    @ti.func
    def _apply_bc(self, I, vec, u_mode: ti.template(), omega, t):
        """Overwrite clamped components of ``vec`` with the prescribed displacement (``u_mode``) or
        velocity at time ``t``."""
        for cl in ti.static(self._clamp_static):
            axis = ti.static(cl[0])
            if I[axis] == ti.static(cl[1]):
                fi = ti.static(2 * cl[0] + (0 if cl[1] == 0 else 1))
                val = ti.Vector.zero(self.dtype, 3)
                if ti.static(u_mode):
                    val = self.bc_u0[fi] + ti.sin(omega * t) * self.bc_u1[fi]
                else:
                    val = (omega * ti.cos(omega * t)) * self.bc_u1[fi]
                for d in ti.static(range(3)):
                    if ti.static(cl[2][d] == 1):
                        vec[d] = val[d]
        return vec

    @ti.func
    def drift_node(self, I, dt, omega, t_new):
        """``u += dt v + dt^2/2 acc``, ``vp = v + dt acc``, prescribed values at ``t_new``."""
        v = self.v[I]
        a_ = self.acc[I]
        un = self.u[I] + dt * v + (0.5 * dt * dt) * a_
        vp = v + dt * a_
        if ti.static(len(self._clamp_static) > 0):
            un = self._apply_bc(I, un, True, omega, t_new)
            vp = self._apply_bc(I, vp, False, omega, t_new)
        self.u[I] = un
        self.vp[I] = vp

    @ti.func
    def kick_node(self, I, dt, ks, cs, a, gamma, omega, t_new):
        """``acc = F / m (- gamma vp)``, ``v += dt/2 (acc_old + acc)``, prescribed velocity."""
        an = self.node_force(I, ks, cs, a) / self.mass[I]
        if ti.static(self.drag):
            an -= gamma * self.vp[I]
        vn = self.v[I] + (0.5 * dt) * (self.acc[I] + an)
        if ti.static(len(self._clamp_static) > 0):
            vn = self._apply_bc(I, vn, False, omega, t_new)
        self.acc[I] = an
        self.v[I] = vn

    # -- the split pass (fast path): each bond and penalty diagonal once --------------------------
    @ti.func
    def interior(self, I):
        """True when node ``I`` lies off every face (all 18 bonds and 8 cubes exist; with a mask: all 8
        adjacent cubes are kept, so every bond has its full multiplicity)."""
        N = ti.static(self.shape)
        r = False
        if ti.static(self.masked):
            r = self.full[I] != 0
        else:
            r = (1 <= I[0] <= N[0] - 2) and (1 <= I[1] <= N[1] - 2) and (1 <= I[2] <= N[2] - 2)
        return r

    @ti.func
    def forward_springs(self, I, inner, ks, cs, a):
        """Spring + damper forces on node ``I`` from its 9 forward neighbours into ``sf[I, b]`` (the
        neighbour gets minus each); ``inner``: :meth:`interior` of ``I`` (no index tests then)."""
        ui = self.u[I]
        vi = self.vp[I]
        if inner:
            for b in ti.static(range(9)):
                self.sf[I, b] = self.spring_force_interior(I, _FORWARD[b][0], ui, vi, ks, cs, a)
        else:
            for b in ti.static(range(9)):
                self.sf[I, b] = self.spring_force(I, _FORWARD[b][0], _FORWARD[b][1], ui, vi, ks, cs, a)

    @ti.func
    def penalty_diagonals(self, Q, a):
        """Penalty forces of cube ``Q`` on its 4 corners ``(0, sy, sz)`` along their body diagonals
        into ``pd[Q, 2 sy + sz]`` (the opposite corners get minus these); ``pen[Q]`` must be current."""
        self._diagonals(Q, self.pen[Q], a)

    @ti.func
    def _diagonals(self, Q, pen, a):
        for d in ti.static(range(4)):
            s = ti.static((0, d >> 1, d & 1))
            op = ti.static((1, 1 - (d >> 1), 1 - (d & 1)))
            r = ti.Vector([-a, (s[1] - op[1]) * a, (s[2] - op[2]) * a], self.dtype) \
                + (self.u[Q + ti.Vector(s)] - self.u[Q + ti.Vector(op)])
            self.pd[Q, d] = (pen / r.norm()) * r

    @ti.func
    def split_force(self, I, inner):
        """Total force on node ``I`` gathered with signs from ``sf``, ``pd`` and the cubes' ``act``
        (the same sum as :meth:`node_force` in another order); ``inner`` skips the index tests."""
        N = ti.static(self.shape)
        f = ti.Vector.zero(self.dtype, 3)
        for b in ti.static(range(9)):
            f += self.sf[I, b]
        if inner:
            for b in ti.static(range(9)):
                f -= self.sf[I - ti.Vector(_FORWARD[b][0]), b]
        else:
            for b in ti.static(range(9)):
                o = ti.static(_FORWARD[b][0])
                inside = 1
                for d in ti.static(range(3)):
                    if ti.static(o[d] == 1):
                        inside *= ti.select(I[d] >= 1, 1, 0)
                    elif ti.static(o[d] == -1):
                        inside *= ti.select(I[d] <= N[d] - 2, 1, 0)
                if inside > 0:
                    f -= self.sf[I - ti.Vector(o), b]
        if ti.static(self.penalty or self.active):
            for n8 in ti.static(range(8)):
                s = ti.static(_CORNERS[n8])
                if inner or self.has_cube(I, s) > 0:
                    Q = I - ti.Vector(s)
                    if ti.static(self.penalty):
                        if ti.static(s[0] == 0):
                            f += self.pd[Q, ti.static(2 * s[1] + s[2])]
                        else:
                            f -= self.pd[Q, ti.static(3 - 2 * s[1] - s[2])]
                    if ti.static(self.active):
                        f -= self.fiber_of(self.fiber_w, Q)[n8] * self.act[Q]
        return f

    @ti.func
    def kick_split(self, I, inner, dt, gamma, omega, t_new, drift_next, t_next):
        """:meth:`kick_node` with the split pass's force, then (``drift_next`` nonzero) the next
        step's :meth:`drift_node` to ``t_next`` from the values in registers: the gather reads no
        neighbour's ``u`` or ``vp``, so both are updated in place in the same pass."""
        an = self.split_force(I, inner) / self.mass[I]
        if ti.static(self.drag):
            an -= gamma * self.vp[I]
        vn = self.v[I] + (0.5 * dt) * (self.acc[I] + an)
        if ti.static(len(self._clamp_static) > 0):
            vn = self._apply_bc(I, vn, False, omega, t_new)
        self.acc[I] = an
        self.v[I] = vn
        if drift_next != 0:
            un = self.u[I] + dt * vn + (0.5 * dt * dt) * an
            vp = vn + dt * an
            if ti.static(len(self._clamp_static) > 0):
                un = self._apply_bc(I, un, True, omega, t_next)
                vp = self._apply_bc(I, vp, False, omega, t_next)
            self.u[I] = un
            self.vp[I] = vp

    @ti.func
    def split_node(self, I, ta: ti.template(), ks, cs, p, e_act, a):
        """The split pass at node ``I``: its forward bonds and, when ``I`` is a cube's first corner,
        that cube's penalty, active pair and penalty diagonals."""
        N = ti.static(self.shape)
        self.forward_springs(I, self.interior(I), ks, cs, a)
        if ti.static(self.penalty or self.active):
            if I[0] < N[0] - 1 and I[1] < N[1] - 1 and I[2] < N[2] - 1:
                self.cube_forces_split(I, self.tension_bar(I, ta), p, e_act, a)

    # -- kernels ----------------------------------------------------------------------------------
    @ti.kernel
    def _k_drift(self, dt: float, omega: float, t_new: float):
        for I in ti.grouped(self.u):
            self.drift_node(I, dt, omega, t_new)

    # the cube and kick passes run over (i, j) columns with a serial k loop (about 10 % faster)

    @ti.kernel
    def _k_cubes(self, ta: ti.template(), p: float, e_act: float, a: float):
        for i, j in ti.ndrange(self.shape[0] - 1, self.shape[1] - 1):
            for k in range(self.shape[2] - 1):
                self.cube_update(ti.Vector([i, j, k]), ta, p, e_act, a)

    @ti.kernel
    def _k_kick(self, dt: float, ks: float, cs: float, a: float, gamma: float, omega: float,
                t_new: float):
        for i, j in ti.ndrange(self.shape[0], self.shape[1]):
            for k in range(self.shape[2]):
                self.kick_node(ti.Vector([i, j, k]), dt, ks, cs, a, gamma, omega, t_new)

    @ti.kernel
    def _k_serial(self, nsteps: int, dt: float, t0: float, ta: ti.template(), ks: float, cs: float,
                  p: float, e_act: float, a: float, gamma: float, omega: float):
        ti.loop_config(serialize=True)
        for s in range(nsteps):
            t_new = t0 + (s + 1) * dt
            for I in ti.grouped(ti.ndrange(self.shape[0], self.shape[1], self.shape[2])):
                self.drift_node(I, dt, omega, t_new)
            if ti.static(self.penalty or self.active):
                for Q in ti.grouped(ti.ndrange(self.shape[0] - 1, self.shape[1] - 1,
                                               self.shape[2] - 1)):
                    self.cube_update(Q, ta, p, e_act, a)
            for I in ti.grouped(ti.ndrange(self.shape[0], self.shape[1], self.shape[2])):
                self.kick_node(I, dt, ks, cs, a, gamma, omega, t_new)

    @ti.kernel
    def _k_split(self, ta: ti.template(), dt: float, ks: float, cs: float, p: float, e_act: float,
                 a: float, gamma: float, omega: float, t_new: float, drift_next: int, t_next: float):
        # the fast path's step after its first drift: bonds and cubes, then gather, kick and the next
        # step's drift; two parallel loops in one launch
        for i, j in ti.ndrange(self.shape[0], self.shape[1]):
            for k in range(self.shape[2]):
                self.split_node(ti.Vector([i, j, k]), ta, ks, cs, p, e_act, a)
        for i, j in ti.ndrange(self.shape[0], self.shape[1]):
            for k in range(self.shape[2]):
                I = ti.Vector([i, j, k])
                self.kick_split(I, self.interior(I), dt, gamma, omega, t_new, drift_next, t_next)

    @ti.kernel
    def _k_split_serial(self, nsteps: int, dt: float, t0: float, ta: ti.template(), ks: float,
                        cs: float, p: float, e_act: float, a: float, gamma: float, omega: float):
        ti.loop_config(serialize=True)
        for s in range(nsteps):
            t_new = t0 + (s + 1) * dt
            if s == 0:
                for I in ti.grouped(ti.ndrange(self.shape[0], self.shape[1], self.shape[2])):
                    self.drift_node(I, dt, omega, t_new)
            for I in ti.grouped(ti.ndrange(self.shape[0], self.shape[1], self.shape[2])):
                self.split_node(I, ta, ks, cs, p, e_act, a)
            nxt = ti.select(s < nsteps - 1, 1, 0)
            for I in ti.grouped(ti.ndrange(self.shape[0], self.shape[1], self.shape[2])):
                self.kick_split(I, self.interior(I), dt, gamma, omega, t_new, nxt, t0 + (s + 2) * dt)

    # -- Python API -------------------------------------------------------------------------------
    def _ta(self, ta):
        if self.active:
            if ta is None:
                raise ConfigError("an active lattice needs the tension field Ta (node-indexed)")
            want = tuple(n - 1 for n in self.shape) if self.cube_tension else self.shape
            if tuple(ta.shape) != want:
                kind = "cube" if self.cube_tension else "node"
                raise ConfigError(f"Ta must have the lattice's {kind} shape {want}, got {tuple(ta.shape)}")
            return ta
        return self.mass  # placeholder, never read

    def _values(self):
        P = self.params
        return (P.k, P.c if self.damping else 0.0, P.p, P.E, P.a)

    def prime(self, ta=None) -> None:
        """Evaluate forces of the current state: ``vp = v``, cube pass, ``acc = F / m`` (a step of
        length zero, so it reuses the step's compiled kernels; prescribed values are applied at ``t``)."""
        ta_f = self._ta(ta)
        ks, cs, p, e, a = self._values()
        if self.fast:
            if self.serial:
                self._k_split_serial(1, 0.0, self.t, ta_f, ks, cs, p, e, a, self.gamma, self.omega)
            else:
                self._k_drift(0.0, self.omega, self.t)
                self._k_split(ta_f, 0.0, ks, cs, p, e, a, self.gamma, self.omega, self.t, 0, self.t)
        elif self.serial:
            self._k_serial(1, 0.0, self.t, ta_f, ks, cs, p, e, a, self.gamma, self.omega)
        else:
            self._k_drift(0.0, self.omega, self.t)
            if self.penalty or self.active:
                self._k_cubes(ta_f, p, e, a)
            self._k_kick(0.0, ks, cs, a, self.gamma, self.omega, self.t)

    def step(self, dt: float, ta=None, n: int = 1, gamma: float | None = None,
             serial: bool | None = None) -> None:
        """Advance ``n`` steps of ``dt`` seconds (checked against :meth:`check_dt` first).

        Parameters
        ----------
        ta : field, optional
            Node-indexed tension field (dimensionless), required with ``active``.
        gamma : float, optional
            Drag rate (1/s) with ``drag=True``.
        serial : bool, optional
            Run all ``n`` steps in one kernel launch on one thread (no launch overhead; faster below
            a few thousand nodes). Default: the lattice's ``serial`` attribute.
        """
        serial = self.serial if serial is None else serial
        if gamma is not None:
            if not self.drag and gamma:
                raise ConfigError("gamma needs a lattice built with drag=True")
            self.gamma = float(gamma)
        self.check_dt(dt)
        ta_f = self._ta(ta)
        ks, cs, p, e, a = self._values()
        n = int(n)
        if n < 1:
            return
        if serial:
            k_serial = self._k_split_serial if self.fast else self._k_serial
            k_serial(n, dt, self.t, ta_f, ks, cs, p, e, a, self.gamma, self.omega)
            self.t += n * dt
            return
        if self.fast:
            self._k_drift(dt, self.omega, self.t + dt)
            for s in range(n):
                t_new = self.t + dt
                self._k_split(ta_f, dt, ks, cs, p, e, a, self.gamma, self.omega, t_new,
                              int(s < n - 1), t_new + dt)
                self.t = t_new
            return
        for _ in range(n):
            t_new = self.t + dt
            self._k_drift(dt, self.omega, t_new)
            if self.penalty or self.active:
                self._k_cubes(ta_f, p, e, a)
            self._k_kick(dt, ks, cs, a, self.gamma, self.omega, t_new)
            self.t = t_new

    def forces(self, ta=None) -> np.ndarray:
        """Forces (N) of the current ``u`` and ``v`` on every node, ``(nx, ny, nz, 3)``, by :meth:`prime`
        (which sets ``vp = v`` and ``acc``; ``u`` and ``v`` are unchanged)."""
        self.prime(ta)
        return self.internal_force()

    def internal_force(self) -> np.ndarray:
        """Internal force (N) of the last force evaluation, ``m (acc + gamma vp)``, (nx, ny, nz, 3)."""
        acc, vp, mass = fieldcopy.to_numpy([self.acc, self.vp, self.mass])
        f = acc.astype(np.float64)
        if self.drag and self.gamma:
            f = f + self.gamma * vp
        return f * mass[..., None]

    def face_force(self, face: str) -> np.ndarray:
        """Sum of the internal forces on the nodes of a face (N, (3,)); minus the reaction the
        prescribed displacement needs."""
        f = self.internal_force()
        return f[self.geometry.face_slice(face)].reshape(-1, 3).sum(axis=0)

    def residual(self, free_only: bool = True) -> float:
        """Largest internal force (N) on a free degree of freedom (the quasi-static residual)."""
        f = self.internal_force()
        if free_only:
            f[self.geometry.clamped_mask()] = 0.0
        return float(np.max(np.abs(f)))

    def kinetic_energy(self) -> float:
        """``sum m |v|^2 / 2`` (J), in f64."""
        v, mass = (a.astype(np.float64) for a in fieldcopy.to_numpy([self.v, self.mass]))
        return float(0.5 * np.sum(mass[..., None] * v * v))

    def energy(self) -> dict:
        """Kinetic, spring and penalty energy (J) of the current state, in f64 (numpy; see
        :func:`emtaichi.mechanics.lattice_numpy.energy`): ``{"kinetic", "spring", "penalty", "total"}``."""
        from emtaichi.mechanics.lattice_numpy import energy

        P = self.params
        u, v, mass = (a.astype(np.float64) for a in fieldcopy.to_numpy([self.u, self.v, self.mass]))
        ek, es, ep = energy(u, v, mass, P.k, P.p, P.a, penalty=self.penalty)
        return {"kinetic": ek, "spring": es, "penalty": ep, "total": ek + es + ep}

    def relax(self, tol: float, gamma: float, dt: float | None = None, max_steps: int = 200_000,
              chunk: int = 200, ta=None) -> dict:
        """Dynamic relaxation to the quasi-static state (needs ``drag=True``).

        Integrates with the drag ``gamma`` (1/s; about the lowest eigenfrequency of the loaded
        structure relaxes fastest) at ``dt`` (default 0.9 of the bound) until the residual
        (:meth:`residual`, N) falls below ``tol`` (N), checking every ``chunk`` steps.

        Returns
        -------
        dict
            ``steps``, ``residual`` (N), ``converged`` (bool).
        """
        if not self.drag:
            raise ConfigError("relax needs a lattice built with drag=True")
        if dt is None:
            dt = 0.9 * self.stability(gamma)["dt_max"]
        steps = 0
        r = math.inf
        while steps < max_steps:
            self.step(dt, ta, n=chunk, gamma=gamma)
            steps += chunk
            r = self.residual()
            if not math.isfinite(r):
                raise FloatingPointError(f"relaxation diverged after {steps} steps (residual {r})")
            if r < tol:
                break
        return {"steps": steps, "residual": r, "converged": bool(r < tol)}
