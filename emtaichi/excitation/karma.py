"""Karma two-variable excitation with active tension, on the node lattice (1D, 2D or 3D).

The model (seed section "Reaction diffusion model for cardiac excitation", appendix "Reaction-Diffusion
Model", docs/model.md, section 4)::

    dU/dt  = div(D grad U) + f(U, v) / tau_U
    dv/dt  = g(U, v) / tau_v
    dTa/dt = chi(U) (K_t U - Ta)

    f(U, v) = -U + (U* - v^M) h(U),      h(U) = (1 - tanh(U - U_h)) U^2 / 2 = U^2 / (1 + exp(2 (U - U_h)))
    g(U, v) = R(v) Theta(U - U_v) - (1 - Theta(U - U_v)) v,   R(v) = (1 - (1 - e^-Re) v) / (1 - e^-Re)
            = Theta(U - U_v) v_max - v,                        v_max = 1 / (1 - e^-Re)
    chi(U)  = chi_high (5 1/s) where U >= U_h, chi_low (20 1/s) elsewhere

    D = D_perp I + (D_par - D_perp) f f,   f = (cos a, sin a, 0), a = fiber angle of the node layer

Discretisation
--------------
Node ``[i, j, k]`` sits at ``(i a, j a, k a)`` and is the centre of a finite-volume cell of size
``a^d``; the cells tile ``[-a/2, (n - 1/2) a]`` per axis, so a 150-node side is 4.5 cm long at
a = 0.3 mm. ``div(D grad U)`` is the sum of face fluxes divided by ``a``. The flux through the face
between nodes ``i`` and ``i + 1`` is::

    F_x = D11 (U[i+1] - U[i]) / a + D12 (U[i, j+] + U[i+1, j+] - U[i, j-] - U[i+1, j-]) / (4 a)

with ``j+ = min(j + 1, ny - 1)``, ``j- = max(j - 1, 0)`` (the tangential derivative averaged onto the
face, a mirror ghost where the face touches a boundary row), and likewise for ``F_y`` (``D22``, ``D12``);
``F_z = D_perp (U[k+1] - U[k]) / a`` (fibers have no z component, so ``D13 = D23 = 0`` and the 3D
stencil is 11-point: the 9-point in-plane stencil plus two z neighbours). Fluxes through boundary
faces are zero (no-flux). Each face flux is added to one cell and subtracted from the other, so pure
diffusion conserves ``sum(U) a^d`` to round-off; the mirror choice also makes the discrete operator
symmetric (a real spectrum), which the stability bound relies on. In the interior the face sums
collapse algebraically to the usual 9-point stencil, which the kernels use there (the
"interior/boundary split"); the boundary ring of columns goes through the face-flux form.

Time stepping is forward Euler for U, v and Ta (the seed's scheme). :meth:`Excitation.check_dt` refuses a
step above ``2 / (rho_D + r_f)``, where ``rho_D`` is the Gershgorin bound of the discrete diffusion
operator (assembled from the actual stencil, boundary rows included) and ``r_f`` the largest
``-d(f/tau_U)/dU`` over the states an action potential visits.

Fields (all on the node lattice, shape ``(nx,)``, ``(nx, ny)`` or ``(nx, ny, nz)``, dtype f32 or f64):

- ``U``: transmembrane voltage, dimensionless (Karma units), double-buffered (``U`` is the current
  buffer; neighbours are read from it while the next buffer is written);
- ``v``: slow gate, dimensionless, updated in place (only read at its own node);
- ``Ta``: active tension (strain units, ``Ta / E``), double-buffered so that a fused mechanics pass can
  read neighbouring Ta of the previous step while the next one is written; absent when ``tension=False``;
- ``t_act``: time (s) of the latest upward crossing of ``U_act`` (linear interpolation within the step),
  ``-1`` before the first; only when ``track_activation=True``.

The properties :attr:`Excitation.U` and :attr:`Excitation.Ta` always name the current buffer; pass them
to other subsystems' kernels as ``ti.template()`` arguments (same ``[i, j, k]`` indexing).
"""



import functools
import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import taichi as ti

from emtaichi.core import fieldcopy, units
from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.tissue import check_fiber_angles, check_mask
from emtaichi.core.precision import check_precision, dtypes
from emtaichi.core.fibers import Fibers

log = logging.getLogger(__name__)

__all__ = ["KarmaParams", "Excitation", "NumpyKarma", "diffusion_coefficients", "diffusion_numpy",
           "gershgorin_bound", "reaction_bound", "stable_dt", "check_time_step", "point_model_rhs"]


@dataclass(frozen=True)
class KarmaParams(Config):
    """Karma two-variable model and active-tension parameters (the seed's table, in SI)."""

    U_h: float = param(3.0, "excitation threshold of h(U) and of the tension rate switch", unit="1",
                       gt=0.0)
    U_v: float = param(1.0, "gate switch voltage (Heaviside in g)", unit="1", gt=0.0)
    U_star: float = param(1.5415, "U* of the dispersion term", unit="1", gt=0.0)
    K_t: float = param(0.0415, "tension coupling: Ta relaxes to K_t U", unit="1", ge=0.0)
    tau_U: float = param(2.5 * units.MS, "voltage time scale", unit="s", gt=0.0)
    tau_v: float = param(250.0 * units.MS, "gate time scale", unit="s", gt=0.0)
    Re: float = param(0.8, "restitution parameter (0.8 stable spiral, 1.0 breakup)", unit="1",
                      gt=0.0, le=20.0)
    M: int = param(10, "dispersion exponent (v^M)", unit="1", ge=1, le=64)
    D_par: float = param(1.1 * units.CM2_PER_S, "voltage diffusivity along fibers", unit="m^2/s",
                         gt=0.0)
    D_perp: float = param(0.22 * units.CM2_PER_S, "voltage diffusivity across fibers", unit="m^2/s",
                          gt=0.0)
    chi_high: float = param(5.0, "tension rate where U >= U_h", unit="1/s", gt=0.0)
    chi_low: float = param(20.0, "tension rate where U < U_h", unit="1/s", gt=0.0)

    @property
    def v_max(self) -> float:
        """Fixed point of v while ``U > U_v``: ``1 / (1 - exp(-Re))``."""
        return 1.0 / (1.0 - math.exp(-self.Re))


# ------------------------------------------------------------------------------------------------
# numpy references (also the benchmark's baseline and the stability analysis)
# ------------------------------------------------------------------------------------------------
def diffusion_coefficients(params: KarmaParams, fibers: Fibers, nz: int) -> np.ndarray:
    """Per-layer in-plane tensor entries ``(D11, D22, D12)`` in m^2/s, shape ``(nz, 3)``.

    Layer ``k`` has fractional height ``zeta = k / (nz - 1)`` (0 for a single layer). For ``iso`` fibers
    the in-plane tensor is ``D_par I`` (isotropic conduction at the longitudinal speed, as the seed's 1D
    pulse with D = 1.1 cm^2/s); ``D33`` is ``D_perp`` in every case.
    """
    if fibers.kind == "iso":
        out = np.zeros((nz, 3))
        out[:, 0] = out[:, 1] = params.D_par
        return out
    a = fibers.layer_angles(nz)
    c, s = np.cos(a), np.sin(a)
    dp, dt_ = params.D_par, params.D_perp
    out = np.stack([dp * c * c + dt_ * s * s, dp * s * s + dt_ * c * c, (dp - dt_) * c * s], axis=-1)
    out[np.abs(out) < 1e-12 * dp] = 0.0          # fibers along x or y: no cross terms (cos(pi/2) != 0)
    return out


def _fluxdiv_plane(U: np.ndarray, c: np.ndarray, h: float) -> np.ndarray:
    """In-plane face-flux divergence for arrays ``(nx, ny, ...)`` with coefficients broadcast on axis 2."""
    d11 = c[..., 0] / (h * h)
    d22 = c[..., 1] / (h * h)
    d12 = c[..., 2] / (4.0 * h * h)
    P = np.pad(U, [(1, 1), (1, 1)] + [(0, 0)] * (U.ndim - 2), mode="edge")   # mirror ghosts
    # x faces between i and i+1, i = 0..nx-2, at rows j
    Fx = d11 * (U[1:] - U[:-1]) + d12 * (P[1:-2, 2:] + P[2:-1, 2:] - P[1:-2, :-2] - P[2:-1, :-2])
    Fy = d22 * (U[:, 1:] - U[:, :-1]) + d12 * (P[2:, 1:-2] + P[2:, 2:-1] - P[:-2, 1:-2] - P[:-2, 2:-1])
    out = np.zeros_like(U)
    out[:-1] += Fx
    out[1:] -= Fx
    out[:, :-1] += Fy
    out[:, 1:] -= Fy
    return out


def diffusion_numpy(U: np.ndarray, coef: np.ndarray, h: float, d_z: float | None = None) -> np.ndarray:
    """``div(D grad U)`` (1/s times U) in the face-flux form, no-flux boundaries, numpy.

    Parameters
    ----------
    U : ndarray, shape (nx,), (nx, ny) or (nx, ny, nz)
    coef : ndarray, shape (nz, 3)
        ``(D11, D22, D12)`` per layer (m^2/s); 1D uses ``coef[0, 0]``, 2D ``coef[0]``.
    h : float
        Lattice spacing (m).
    d_z : float, optional
        ``D33`` (m^2/s), 3D only.
    """
    if U.ndim == 1:
        P = np.pad(U, 1, mode="edge")
        return coef[0, 0] / (h * h) * (P[2:] + P[:-2] - 2.0 * U)
    if U.ndim == 2:
        return _fluxdiv_plane(U, coef[0], h)
    out = _fluxdiv_plane(U, coef.astype(U.dtype), h)
    Fz = (d_z / (h * h)) * (U[:, :, 1:] - U[:, :, :-1])
    out[:, :, :-1] += Fz
    out[:, :, 1:] -= Fz
    return out


def gershgorin_bound(coef: np.ndarray, h: float, ndim: int, d_z: float = 0.0) -> float:
    """Gershgorin bound ``max_i sum_j |A_ij|`` (1/s) of the discrete diffusion operator.

    The operator is assembled column by column from :func:`diffusion_numpy` on a 5-node-per-side
    grid with each layer's coefficients: every row type of the full lattice (corner, edge, face,
    interior; each distinct layer) occurs there, so the bound equals the full lattice's. The z
    coupling of a layer adds at most ``4 D_perp / h^2``.
    """
    n = 5
    best = 0.0
    layers = np.unique(np.round(coef, 15), axis=0) if ndim == 3 else coef[:1]
    for c in layers:
        shape = (n,) * min(ndim, 2)
        N = int(np.prod(shape))
        A = np.empty((N, N))
        for col in range(N):
            e = np.zeros(N)
            e[col] = 1.0
            A[:, col] = diffusion_numpy(e.reshape(shape), c[None, :], h).ravel()
        best = max(best, float(np.abs(A).sum(axis=1).max()))
    if ndim == 3:
        best += 4.0 * d_z / (h * h)
    return best


def point_model_rhs(U, v, Ta, p: KarmaParams):
    """Reaction right-hand sides ``(dU/dt, dv/dt, dTa/dt)`` (numpy, vectorised; 1/s)."""
    e = np.exp(2.0 * (U - p.U_h))
    h = U * U / (1.0 + e)
    fu = (-U + (p.U_star - v ** p.M) * h) / p.tau_U
    gv = (np.where(U >= p.U_v, p.v_max, 0.0) - v) / p.tau_v
    chi = np.where(U >= p.U_h, p.chi_high, p.chi_low)
    return fu, gv, chi * (p.K_t * U - Ta)


@functools.lru_cache(maxsize=64)
def _action_potential_range(p: KarmaParams) -> tuple[float, float]:
    """Peak U and peak v of one point-model action potential (fine forward Euler, Python floats)."""
    dt = p.tau_U / 20.0
    U, v = 3.0, 0.0
    umax, vmax = U, v
    vm_fix = p.v_max
    for _ in range(int(8.0 * p.tau_v / dt) + 1):
        h = U * U / (1.0 + math.exp(min(2.0 * (U - p.U_h), 700.0)))
        du = (-U + (p.U_star - v ** p.M) * h) / p.tau_U
        dv = ((vm_fix if U >= p.U_v else 0.0) - v) / p.tau_v
        U, v = U + dt * du, v + dt * dv
        umax, vmax = max(umax, U), max(vmax, v)
        if U < 0.05 and v < 0.05:
            break
    return float(umax), float(vmax)


def reaction_bound(p: KarmaParams, u_stim: float = 4.0) -> float:
    """Largest ``-d(f/tau_U)/dU`` (1/s) over the states an action potential visits.

    The range is ``U`` in ``[0, 1.05 max(U_peak, u_stim)]`` and ``v`` in ``[0, 1.05 v_peak]``, with the
    peaks of one point-model action potential. (Over all of ``v <= v_max`` the bound would be
    hundreds of times tighter, but ``v`` never gets near ``v_max``: the action potential ends when
    ``v^M`` approaches ``U*``.) Also covers the gate (``2 tau_v``) and tension (``2 / chi``) limits.
    """
    upk, vpk = _action_potential_range(p)
    U = np.linspace(0.0, 1.05 * max(upk, u_stim), 401)[:, None]
    v = np.linspace(0.0, 1.05 * vpk, 201)[None, :]
    e = np.exp(2.0 * (U - p.U_h))
    dh = 2.0 * U / (1.0 + e) - 2.0 * U * U * e / (1.0 + e) ** 2
    neg_fu = 1.0 - (p.U_star - v ** p.M) * dh
    r_u = float(neg_fu.max()) / p.tau_U
    return max(r_u, 1.0 / p.tau_v, max(p.chi_high, p.chi_low))


def stable_dt(coef: np.ndarray, h: float, ndim: int, p: KarmaParams, d_z: float = 0.0) -> dict:
    """Forward-Euler stability bound; returns ``dict(dt_max, rho_diffusion, rate_reaction)``."""
    rho = gershgorin_bound(coef, h, ndim, d_z)
    r = reaction_bound(p)
    return dict(dt_max=2.0 / (rho + r), rho_diffusion=rho, rate_reaction=r)


def angle_coefficients(params: KarmaParams, angles: np.ndarray) -> np.ndarray:
    """In-plane tensor entries ``(D11, D22, D12)`` (m^2/s) per node of an angle field, ``[*shape, 3]``
    (as :func:`diffusion_coefficients` per layer)."""
    c, s = np.cos(angles), np.sin(angles)
    dp, dt_ = params.D_par, params.D_perp
    out = np.stack([dp * c * c + dt_ * s * s, dp * s * s + dt_ * c * c, (dp - dt_) * c * s], axis=-1)
    out[np.abs(out) < 1e-12 * dp] = 0.0
    return out


def _inner_nodes(mask: np.ndarray) -> np.ndarray:
    """Tissue nodes whose 8 in-plane neighbours are tissue inside the box (per layer)."""
    pad = [(1, 1), (1, 1)] + [(0, 0)] * (mask.ndim - 2)
    mp = np.pad(mask, pad, constant_values=False)
    nx, ny = mask.shape[:2]
    inner = mask.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            inner &= mp[1 + di:1 + di + nx, 1 + dj:1 + dj + ny]
    return inner


def check_time_step(dt: float, dx: float, ndim: int, params: KarmaParams | None = None,
                    fibers: Fibers | None = None, nz: int = 1) -> dict:
    """Refuse ``dt`` above the forward-Euler bound of a lattice (before anything is allocated).

    Same bound and message as :meth:`Excitation.check_dt`; returns :func:`stable_dt`'s dict.
    """
    p = params if params is not None else KarmaParams()
    f = fibers if fibers is not None else Fibers.uniform(0.0)
    stab = stable_dt(diffusion_coefficients(p, f, nz if ndim == 3 else 1), dx, ndim, p, p.D_perp)
    _refuse(dt, stab["dt_max"], stab["rho_diffusion"], stab["rate_reaction"], dx, p.tau_U)
    return stab


def _refuse(dt, dt_max, rho, rate, dx, tau_U):
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be a number > 0 (finite), got {dt!r}")
    if dt > dt_max:
        raise ConfigError(
            f"dt must be <= {dt_max:.4g} s (forward-Euler stability bound 2/(rho_D + r_f): "
            f"diffusion Gershgorin rho_D = {rho:.4g} 1/s at dx = {dx:g} m, "
            f"reaction r_f = {rate:.4g} 1/s from tau_U = {tau_U:g} s), got {dt:g}")


class NumpyKarma:
    """Vectorised numpy implementation of the same step (benchmark baseline and test reference).

    Parameters are those of :class:`Excitation`; arrays ``U``, ``v``, ``Ta`` are public.
    """

    def __init__(self, shape: Sequence[int], dx: float, params: KarmaParams | None = None,
                 fibers: Fibers | None = None, dtype=np.float32) -> None:
        self.p = params or KarmaParams()
        self.fibers = fibers or Fibers.uniform(0.0)
        self.shape = tuple(int(s) for s in shape)
        self.dx = float(dx)
        nz = self.shape[2] if len(self.shape) == 3 else 1
        self.dtype = np.dtype(dtype)
        self.coef = diffusion_coefficients(self.p, self.fibers, nz).astype(self.dtype)
        self.U = np.zeros(self.shape, self.dtype)
        self.v = np.zeros(self.shape, self.dtype)
        self.Ta = np.zeros(self.shape, self.dtype)

    def step(self, dt: float) -> None:
        """One forward-Euler step of U, v and Ta (same formulas and precision as the kernels)."""
        p, f = self.p, self.dtype.type
        dt = f(dt)
        U, v, Ta = self.U, self.v, self.Ta
        lap = diffusion_numpy(U, self.coef, self.dx, p.D_perp)
        e = np.exp(f(2.0) * (U - f(p.U_h)))
        h = U * U / (f(1.0) + e)
        vm = None                                   # v^M by repeated squaring
        b = v
        for bit in _bits(p.M):
            if bit:
                vm = b if vm is None else vm * b
            b = b * b
        du = (-U + (f(p.U_star) - vm) * h) * f(1.0 / p.tau_U)
        dv = (np.where(U >= f(p.U_v), f(p.v_max), f(0.0)) - v) * f(1.0 / p.tau_v)
        chi = np.where(U >= f(p.U_h), f(p.chi_high), f(p.chi_low))
        self.Ta = Ta + dt * chi * (f(p.K_t) * U - Ta)
        self.v = v + dt * dv
        self.U = U + dt * (lap + du)


# ------------------------------------------------------------------------------------------------
# Taichi subsystem
# ------------------------------------------------------------------------------------------------
H_TABLE_N = 8192      #: samples of the h(U) table
H_TABLE_LO = -1.0     #: table range (U); outside it h is evaluated exactly
H_TABLE_HI = 9.0


def h_table_values(U_h: float) -> np.ndarray:
    """Rows ``(h(U_i), h(U_{i+1}) - h(U_i))`` of the h table, shape ``(H_TABLE_N, 2)`` (float64)."""
    u = np.linspace(H_TABLE_LO, H_TABLE_HI, H_TABLE_N + 1)
    h = u * u / (1.0 + np.exp(2.0 * (u - U_h)))
    return np.stack([h[:-1], np.diff(h)], axis=-1)


def _bits(m: int) -> list[int]:
    out = []
    while m:
        out.append(m & 1)
        m >>= 1
    return out


@ti.data_oriented
class Excitation:
    """Karma excitation and active tension on a 1D, 2D or 3D node lattice (Taichi fields).

    Parameters
    ----------
    shape : tuple of int
        Nodes per axis, ``(nx,)``, ``(nx, ny)`` or ``(nx, ny, nz)``; at least 3 per axis.
    dx : float
        Lattice spacing ``a`` (m).
    params : KarmaParams, optional
    fibers : Fibers, optional
        Fiber architecture (default: uniform along x). 1D cables conduct with ``D11`` of the angle
        (``D_par`` for fibers along the cable); 2D takes the layer at ``zeta = 0`` and refuses
        ``rotating``.
    precision : {"f32", "f64"}
        Field dtype; initialise Taichi with the same default float (``ctx.init_taichi(precision)``).
    tension : bool
        Allocate and integrate ``Ta`` (structural: ``False`` removes its fields and code).
    track_activation : bool
        Keep ``t_act``, the latest upward crossing time of ``U_act``.
    U_act : float
        Activation threshold for ``t_act`` (default ``U_v``).
    kinetics : bool
        Integrate the Karma kinetics (structural; ``False`` leaves pure diffusion of U, for tests).
    h_table : bool
        Evaluate ``h(U)`` from a lookup table (linear interpolation) instead of ``exp`` and a division:
        about twice as fast a step; its cost in CV and APD is measured in ``docs/excitation.md``.
    fiber_angles : array of float, optional
        A fiber angle (radians, in the (x, y) plane from +x) per node, the lattice's shape (2D or 3D):
        a user's own fiber field, in place of ``fibers``' layers. Each face then carries the mean of
        its two nodes' tensors, and every node takes the face sums (no collapsed stencil: about twice
        the diffusion's cost); the stability bound takes each tensor entry's largest magnitude.
    mask : array of bool, optional
        The tissue (2D or 3D, the lattice's shape; True or 1: tissue), one connected part. Faces between
        a tissue node and a node off it carry no flux, as the box's faces (a cross term's neighbour off
        the tissue is mirrored by the node itself, as at the box's edge); nodes off the tissue stay at
        rest (U = v = Ta = 0) and are not stimulated. None: the whole box (structural: no mask code).

    Fields
    ------
    U, v, Ta, t_act : see the module docstring (shape ``shape``, dtype of ``precision``).
    coef : ti.Vector.field(4), shape (nz,)
        ``(D11, D22, D12 / 4, D33) / dx^2`` per node layer (1/s); values, not compile-time constants,
        so a new spacing or fiber angle reuses the compiled kernels' structure.
    """

    def __init__(self, shape: Sequence[int], dx: float, params: KarmaParams | None = None,
                 fibers: Fibers | None = None, precision: str = "f32", tension: bool = True,
                 track_activation: bool = False, U_act: float | None = None,
                 h_table: bool = True, kinetics: bool = True, mask=None, fiber_angles=None) -> None:
        self.p = params if params is not None else KarmaParams()
        self.fibers = fibers if fibers is not None else Fibers.uniform(0.0)
        shape = tuple(int(s) for s in shape)
        if not 1 <= len(shape) <= 3:
            raise ConfigError(f"shape must have 1, 2 or 3 axes, got {shape}")
        if min(shape) < 3:
            raise ConfigError(f"shape must have at least 3 nodes per axis, got {shape}")
        if not (isinstance(dx, (int, float)) and math.isfinite(dx) and dx > 0):
            raise ConfigError(f"dx must be a number > 0 (finite), got {dx!r}")
        check_precision(precision)
        if len(shape) < 3 and self.fibers.kind == "rotating":
            raise ConfigError("fibers must be iso or uniform in 1D and 2D (rotating needs a 3D slab), "
                              f"got {self.fibers.describe()}")
        self.shape = shape
        self.dim = len(shape)
        self.dx = float(dx)
        self.precision = precision
        self.dtype, self.np_dtype = dtypes(precision)
        self.tension = bool(tension)
        self.h_table = bool(h_table)
        self.kinetics = bool(kinetics)
        self.track_activation = bool(track_activation)
        self.U_act = float(self.p.U_v if U_act is None else U_act)
        self.nz = shape[2] if self.dim == 3 else 1
        self.t = 0.0
        self.mask = check_mask(mask, shape) if mask is not None else None   # core.tissue
        self.masked = self.mask is not None
        self.node_fibers = fiber_angles is not None
        if self.node_fibers:
            fiber_angles = check_fiber_angles(fiber_angles, shape, self.mask)

        self._coef_np = diffusion_coefficients(self.p, self.fibers, self.nz)
        if self.node_fibers:
            node_coef = angle_coefficients(self.p, fiber_angles)            # [*shape, 3]
            self._node_coef_np = node_coef
            # every entry's largest magnitude: a face's mean of two tensors is bounded by it
            self._coef_np = np.abs(node_coef.reshape(-1, 3)).max(axis=0)[None, :].repeat(self.nz, axis=0)
        self.cross = self.dim >= 2 and bool(np.any(np.abs(self._coef_np[:, 2]) > 0.0))
        stab = stable_dt(self._coef_np, self.dx, self.dim, self.p, self.p.D_perp)
        self.rho_diffusion = stab["rho_diffusion"]
        self.rate_reaction = stab["rate_reaction"]
        if not self.kinetics:   # pure diffusion (and tension relaxation, if kept)
            self.rate_reaction = max(self.p.chi_high, self.p.chi_low) if self.tension else 0.0
        self.dt_max = 2.0 / (self.rho_diffusion + self.rate_reaction)
        self._dt_ok: float | None = None

        try:
            from taichi.lang import impl
            if impl.get_runtime().default_fp != self.dtype:
                log.warning("Excitation precision %s differs from Taichi's default_fp %s: literals "
                            "then mix precisions; initialise Taichi with the same precision",
                            precision, impl.get_runtime().default_fp)
        except Exception:  # pragma: no cover - internal API moved
            pass
        dt_ = self.dtype
        self._U = [ti.field(dt_, shape=shape), ti.field(dt_, shape=shape)]
        self.v = ti.field(dt_, shape=shape)
        self._Ta = [ti.field(dt_, shape=shape), ti.field(dt_, shape=shape)] if self.tension else None
        self.t_act = ti.field(dt_, shape=shape) if self.track_activation else None
        self.coef = ti.Vector.field(4, dt_, shape=(self.nz,))
        h2 = self.dx * self.dx
        scaled = np.empty((self.nz, 4))
        scaled[:, :3] = self._coef_np / h2
        scaled[:, 2] *= 0.25
        scaled[:, 3] = self.p.D_perp / h2 if self.dim == 3 else 0.0
        # the constant fields are filled together below (one copy kernel, not one per field)
        constants = [(self.coef, scaled.astype(self.np_dtype))]
        if self.node_fibers:   # (D11, D22, D12 / 4) / dx^2 per node
            self.coef_n = ti.Vector.field(3, dt_, shape=shape)
            nc = self._node_coef_np / h2
            nc[..., 2] *= 0.25
            constants.append((self.coef_n, nc.astype(self.np_dtype)))
        self._cur = 0
        # hoisted model constants (compile-time literals)
        p = self.p
        self._Uh, self._Uv, self._Us, self._Kt = p.U_h, p.U_v, p.U_star, p.K_t
        self._itu, self._itv, self._vmax = 1.0 / p.tau_U, 1.0 / p.tau_v, p.v_max
        self._chh, self._chl = p.chi_high, p.chi_low
        self._mbits = _bits(p.M)
        if self.h_table:
            self._htab = ti.Vector.field(2, dt_, shape=(H_TABLE_N,))
            constants.append((self._htab, h_table_values(p.U_h).astype(self.np_dtype)))
        if self.masked:
            # tissue (1) or not (0); inner: a tissue node whose 8 in-plane neighbours are all tissue,
            # where the collapsed 9-point stencil equals the face sums (the box's interior)
            self.tissue = ti.field(ti.i8, shape=shape)
            self.inner = ti.field(ti.i8, shape=shape)
            constants += [(self.tissue, self.mask.astype(np.int8)),
                          (self.inner, _inner_nodes(self.mask).astype(np.int8))]
        fieldcopy.from_numpy(*zip(*constants))
        self.reset()
        log.debug("Excitation %s dx=%g fibers=%s %s: dt_max=%.4g s (diffusion %.4g 1/s, reaction "
                  "%.4g 1/s)", shape, dx, self.fibers.describe(), precision, self.dt_max,
                  self.rho_diffusion, self.rate_reaction)

    # -- buffers ----------------------------------------------------------------------------------
    @property
    def U(self):
        """Current voltage field (dimensionless)."""
        return self._U[self._cur]

    @property
    def U_next(self):
        return self._U[1 - self._cur]

    @property
    def Ta(self):
        """Current active-tension field (``Ta / E``, dimensionless); None when ``tension=False``."""
        return self._Ta[self._cur] if self.tension else None

    @property
    def Ta_next(self):
        return self._Ta[1 - self._cur] if self.tension else None

    def buffers(self):
        """``(U, U_next, Ta, Ta_next)`` for a fused stepper (Ta entries are U's when tension is off)."""
        if self.tension:
            return self.U, self.U_next, self.Ta, self.Ta_next
        return self.U, self.U_next, self.U, self.U_next

    def swap(self) -> None:
        """Make the next buffers current (after a pass that wrote them)."""
        self._cur = 1 - self._cur

    def reset(self) -> None:
        """Rest state: U = v = Ta = 0, t = 0, no activation."""
        ta = self._Ta if self.tension else [None, None]
        fieldcopy.fill([*self._U, self.v, *ta, self.t_act], [0, 0, 0, 0, 0, -1])
        self.t = 0.0
        self._cur = 0

    def set_state(self, U=None, v=None, Ta=None) -> None:
        """Set the current fields from numpy arrays (shape ``shape``)."""
        pairs = [(f, np.asarray(a, self.np_dtype)) for f, a in ((self.U, U), (self.v, v), (self.Ta, Ta))
                 if a is not None and f is not None]
        if pairs:
            fieldcopy.from_numpy(*zip(*pairs))

    # -- checkpoints ------------------------------------------------------------------------------
    _STATE_FIELDS = ("_U", "v", "_Ta", "t_act")

    def state_dict(self) -> dict:
        """Everything a checkpoint needs to continue bit for bit: numpy copies of both buffers of U
        and Ta, v and the activation times, which buffer is current, and ``t`` (the constant fields,
        coefficients and h table, follow from the parameters)."""
        from emtaichi.core.state import fields_state

        return dict(fields_state(self, self._STATE_FIELDS), t=self.t, cur=self._cur)

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict` into an Excitation built with the same parameters."""
        from emtaichi.core.state import load_fields_state

        load_fields_state(self, d, self._STATE_FIELDS)
        self.t = float(d["t"])
        self._cur = int(d["cur"])

    def state(self, names=("U", "v", "Ta")) -> dict:
        """Current fields as numpy arrays: those of ``names`` among ``U``, ``v``, ``Ta`` (``Ta`` only
        with the tension), copied together. Both buffers of U and Ta are copied, whichever is
        current, so each set of names is one copy kernel for the whole run."""
        bad = set(names) - {"U", "v", "Ta"}
        if bad:
            raise ConfigError(f"names must be among U, v, Ta, got {sorted(bad)}")
        fields = {"U": self._U, "v": [self.v],
                  "Ta": self._Ta if self.tension and "Ta" in names else []}
        wanted = [n for n in ("U", "v", "Ta") if n in names and fields[n]]
        arrays = iter(fieldcopy.to_numpy([f for n in wanted for f in fields[n]]))
        out = {}
        for n in wanted:
            bufs = [next(arrays) for _ in fields[n]]
            out[n] = bufs[self._cur] if len(bufs) == 2 else bufs[0]
        return out

    # -- stability --------------------------------------------------------------------------------
    def check_dt(self, dt: float) -> None:
        """Refuse a time step above the forward-Euler stability bound (:class:`ConfigError`)."""
        _refuse(dt, self.dt_max, self.rho_diffusion, self.rate_reaction, self.dx, self.p.tau_U)
        self._dt_ok = dt

    # -- per-node physics (ti.func, callable from a fused stepper) ---------------------------------
    @ti.func
    def ipow_M(self, x):
        """``x ** M`` by repeated squaring (M is a compile-time constant)."""
        r = ti.cast(1.0, self.dtype)
        b = x
        for s in ti.static(range(len(self._mbits))):
            if ti.static(self._mbits[s]):
                r = r * b
            if ti.static(s + 1 < len(self._mbits)):
                b = b * b
        return r

    @ti.func
    def h_of_u(self, u):
        """``h(U) = (1 - tanh(U - U_h)) U^2 / 2 = U^2 / (1 + exp(2 (U - U_h)))``.

        With ``h_table`` (default) a linear interpolation in a table of ``H_TABLE_N`` samples on
        ``[H_TABLE_LO, H_TABLE_HI]`` (error below 2e-6 of max h; the exact formula outside); else exact.
        """
        r = ti.cast(0.0, self.dtype)
        if ti.static(self.h_table):
            lo, hi = ti.static(H_TABLE_LO, H_TABLE_HI)
            if lo <= u and u < hi:
                t = (u - lo) * ti.static(H_TABLE_N / (H_TABLE_HI - H_TABLE_LO))
                i = ti.min(ti.cast(t, ti.i32), H_TABLE_N - 1)
                hd = self._htab[i]
                r = hd[0] + (t - i) * hd[1]
            else:
                r = u * u / (1.0 + ti.exp(2.0 * (u - self._Uh)))
        else:
            r = u * u / (1.0 + ti.exp(2.0 * (u - self._Uh)))
        return r

    @ti.func
    def reaction(self, u, v):
        """Karma kinetics: returns ``(f(U, v) / tau_U, g(U, v) / tau_v)`` in 1/s."""
        hh = self.h_of_u(u)
        fu = (-u + (self._Us - self.ipow_M(v)) * hh) * self._itu
        gv = (ti.select(u >= self._Uv, self._vmax, 0.0) - v) * self._itv
        return fu, gv

    @ti.func
    def tension_rate(self, u, ta):
        """``chi(U) (K_t U - Ta)`` in 1/s."""
        chi = ti.select(u >= self._Uh, self._chh, self._chl)
        return chi * (self._Kt * u - ta)

    @ti.func
    def _face(self, c, i, j, k, i2, j2):
        """The coefficients of the face between in-plane nodes (i, j) and (i2, j2) of layer k: the
        layer's, or with a node fiber field the mean of the two nodes' (the same from either side)."""
        r = ti.Vector([c[0], c[1], c[2]])
        if ti.static(self.node_fibers):
            r = 0.5 * (self.coef_n[self._idx(i, j, k)] + self.coef_n[self._idx(i2, j2, k)])
        return r

    @ti.func
    def _flux_x(self, Us: ti.template(), i, j, k, c0):
        """Face flux (times 1/dx) between nodes i and i+1 of row j, layer k."""
        ny = ti.static(self.shape[1])
        c = self._face(c0, i, j, k, i + 1, j)
        F = c[0] * (Us[self._idx(i + 1, j, k)] - Us[self._idx(i, j, k)])
        if ti.static(self.cross):
            if ti.static(self.masked):   # a neighbour off the tissue: mirrored by the face's own node
                F += c[2] * (self._mirror(Us, i, j + 1, i, j, k) + self._mirror(Us, i + 1, j + 1, i + 1, j, k)
                             - self._mirror(Us, i, j - 1, i, j, k) - self._mirror(Us, i + 1, j - 1, i + 1, j, k))
            else:
                jp = ti.min(j + 1, ny - 1)
                jm = ti.max(j - 1, 0)
                F += c[2] * (Us[self._idx(i, jp, k)] + Us[self._idx(i + 1, jp, k)]
                             - Us[self._idx(i, jm, k)] - Us[self._idx(i + 1, jm, k)])
        return F

    @ti.func
    def _flux_y(self, Us: ti.template(), i, j, k, c0):
        """Face flux (times 1/dx) between nodes j and j+1 of column i, layer k."""
        nx = ti.static(self.shape[0])
        c = self._face(c0, i, j, k, i, j + 1)
        F = c[1] * (Us[self._idx(i, j + 1, k)] - Us[self._idx(i, j, k)])
        if ti.static(self.cross):
            if ti.static(self.masked):
                F += c[2] * (self._mirror(Us, i + 1, j, i, j, k) + self._mirror(Us, i + 1, j + 1, i, j + 1, k)
                             - self._mirror(Us, i - 1, j, i, j, k) - self._mirror(Us, i - 1, j + 1, i, j + 1, k))
            else:
                ip = ti.min(i + 1, nx - 1)
                im = ti.max(i - 1, 0)
                F += c[2] * (Us[self._idx(ip, j, k)] + Us[self._idx(ip, j + 1, k)]
                             - Us[self._idx(im, j, k)] - Us[self._idx(im, j + 1, k)])
        return F

    @ti.func
    def _mirror(self, Us: ti.template(), a, b, a0, b0, k):
        """U at in-plane node (a, b) of layer k when it is tissue inside the box, else at (a0, b0)
        (the mirror ghost; at the box's edge the same value as the unmasked clamp)."""
        nx, ny = ti.static(self.shape[0], self.shape[1])
        ia, ib = a0, b0
        if 0 <= a < nx and 0 <= b < ny:
            if self.tissue[self._idx(a, b, k)] != 0:
                ia, ib = a, b
        return Us[self._idx(ia, ib, k)]

    @ti.func
    def _is_tissue(self, a, b, k):
        """Whether in-plane node (a, b) of layer k is inside the box and tissue (always, unmasked)."""
        r = True
        if ti.static(self.masked):
            r = self.tissue[self._idx(a, b, k)] != 0
        return r

    @ti.func
    def _idx(self, i, j, k):
        if ti.static(self.dim == 2):
            return ti.Vector([i, j])
        else:
            return ti.Vector([i, j, k])

    @ti.func
    def diffusion_boundary(self, Us: ti.template(), i, j, k):
        """``div(D grad U)`` (1/s) at any node of a 2D/3D lattice, in the face-flux form."""
        nx, ny = ti.static(self.shape[0], self.shape[1])
        c = self.coef[k]
        lap = ti.cast(0.0, self.dtype)
        # a face carries flux only between two nodes of the box (of the tissue, with a mask)
        if i < nx - 1:
            if self._is_tissue(i + 1, j, k):
                lap += self._flux_x(Us, i, j, k, c)
        if i > 0:
            if self._is_tissue(i - 1, j, k):
                lap -= self._flux_x(Us, i - 1, j, k, c)
        if j < ny - 1:
            if self._is_tissue(i, j + 1, k):
                lap += self._flux_y(Us, i, j, k, c)
        if j > 0:
            if self._is_tissue(i, j - 1, k):
                lap -= self._flux_y(Us, i, j - 1, k, c)
        return lap + self._diffusion_z(Us, i, j, k)

    @ti.func
    def diffusion_interior(self, Us: ti.template(), i, j, k):
        """``div(D grad U)`` (1/s) at a node with all in-plane neighbours inside (collapsed stencil)."""
        c = self.coef[k]
        u0 = Us[self._idx(i, j, k)]
        lap = (c[0] * (Us[self._idx(i + 1, j, k)] + Us[self._idx(i - 1, j, k)] - 2.0 * u0)
               + c[1] * (Us[self._idx(i, j + 1, k)] + Us[self._idx(i, j - 1, k)] - 2.0 * u0))
        if ti.static(self.cross):
            lap += 2.0 * c[2] * (Us[self._idx(i + 1, j + 1, k)] - Us[self._idx(i + 1, j - 1, k)]
                                 - Us[self._idx(i - 1, j + 1, k)] + Us[self._idx(i - 1, j - 1, k)])
        return lap + self._diffusion_z(Us, i, j, k)

    @ti.func
    def _diffusion_z(self, Us: ti.template(), i, j, k):
        r = ti.cast(0.0, self.dtype)
        if ti.static(self.dim == 3):
            nz = ti.static(self.shape[2])
            kp = ti.min(k + 1, nz - 1)
            km = ti.max(k - 1, 0)
            if ti.static(self.masked):   # a z neighbour off the tissue: no flux through that face
                if self.tissue[i, j, kp] == 0:
                    kp = k
                if self.tissue[i, j, km] == 0:
                    km = k
            r = self.coef[k][3] * (Us[i, j, kp] + Us[i, j, km] - 2.0 * Us[i, j, k])
        return r

    @ti.func
    def diffusion_1d(self, Us: ti.template(), i):
        n = ti.static(self.shape[0])
        c = self.coef[0]
        return c[0] * (Us[ti.min(i + 1, n - 1)] + Us[ti.max(i - 1, 0)] - 2.0 * Us[i])

    @ti.func
    def update_node(self, Us: ti.template(), Ud: ti.template(), Tas: ti.template(),
                    Tad: ti.template(), I, lap, dt, t):
        """Forward-Euler update of U, v (and Ta, t_act) at node ``I`` given ``lap = div(D grad U)``."""
        u = Us[I]
        un = u + dt * lap
        if ti.static(self.kinetics):
            vv = self.v[I]
            fu, gv = self.reaction(u, vv)
            un += dt * fu
            self.v[I] = vv + dt * gv
        Ud[I] = un
        if ti.static(self.tension):
            ta = Tas[I]
            Tad[I] = ta + dt * self.tension_rate(u, ta)
        if ti.static(self.track_activation):
            thr = ti.static(self.U_act)
            if u < thr and un >= thr:
                self.t_act[I] = t + dt * (thr - u) / (un - u)

    @ti.func
    def step_node(self, Us: ti.template(), Ud: ti.template(), Tas: ti.template(), Tad: ti.template(),
                  i, j, k, dt, t):
        """Node ``(i, j, k)`` (``k = 0`` in 2D) stepped with the stencil :meth:`_step` gives it (the
        mask's, the fiber field's or the box's): :meth:`_step`'s own call, and a fused stepper's that
        owns the loop."""
        nx, ny = ti.static(self.shape[0], self.shape[1])
        I = self._idx(i, j, k)
        if ti.static(self.masked):
            if self.tissue[I] != 0:
                lap = ti.cast(0.0, self.dtype)
                if self.inner[I] != 0 and not ti.static(self.node_fibers):
                    lap = self.diffusion_interior(Us, i, j, k)
                else:
                    lap = self.diffusion_boundary(Us, i, j, k)
                self.update_node(Us, Ud, Tas, Tad, I, lap, dt, t)
            else:   # off the tissue: at rest
                Ud[I] = 0.0
                if ti.static(self.tension):
                    Tad[I] = 0.0
        elif ti.static(self.node_fibers):
            self.update_node(Us, Ud, Tas, Tad, I, self.diffusion_boundary(Us, i, j, k), dt, t)
        else:
            lap = ti.cast(0.0, self.dtype)
            if 0 < i < nx - 1 and 0 < j < ny - 1:
                lap = self.diffusion_interior(Us, i, j, k)
            else:
                lap = self.diffusion_boundary(Us, i, j, k)
            self.update_node(Us, Ud, Tas, Tad, I, lap, dt, t)

    # -- kernels ----------------------------------------------------------------------------------
    @ti.kernel
    def _step(self, Us: ti.template(), Ud: ti.template(), Tas: ti.template(), Tad: ti.template(),
              dt_: ti.f64, t_: ti.f64):
        dt = ti.cast(dt_, self.dtype)
        t = ti.cast(t_, self.dtype)
        if ti.static(self.dim == 1):
            for i in range(self.shape[0]):
                self.update_node(Us, Ud, Tas, Tad, i, self.diffusion_1d(Us, i), dt, t)
        elif ti.static(self.masked or self.node_fibers):   # 2D or 3D with a tissue mask or a fiber field
            nx, ny, nz = ti.static(self.shape[0], self.shape[1], self.nz)
            for i, j in ti.ndrange(nx, ny):
                for k in range(nz):
                    self.step_node(Us, Ud, Tas, Tad, i, j, k, dt, t)
        elif ti.static(self.dim == 2):
            nx, ny = ti.static(self.shape[0], self.shape[1])
            for i, j in ti.ndrange(nx, ny):
                lap = ti.cast(0.0, self.dtype)
                if 0 < i < nx - 1 and 0 < j < ny - 1:
                    lap = self.diffusion_interior(Us, i, j, 0)
                else:
                    lap = self.diffusion_boundary(Us, i, j, 0)
                self.update_node(Us, Ud, Tas, Tad, ti.Vector([i, j]), lap, dt, t)
        else:
            nx, ny, nz = ti.static(self.shape[0], self.shape[1], self.shape[2])
            for i, j in ti.ndrange(nx, ny):
                if 0 < i < nx - 1 and 0 < j < ny - 1:
                    for k in range(nz):
                        self.update_node(Us, Ud, Tas, Tad, ti.Vector([i, j, k]),
                                         self.diffusion_interior(Us, i, j, k), dt, t)
                else:
                    for k in range(nz):
                        self.update_node(Us, Ud, Tas, Tad, ti.Vector([i, j, k]),
                                         self.diffusion_boundary(Us, i, j, k), dt, t)

    @ti.kernel
    def _diffuse_only(self, Us: ti.template(), out: ti.template()):
        if ti.static(self.dim == 1):
            for i in range(self.shape[0]):
                out[i] = self.diffusion_1d(Us, i)
        elif ti.static(self.masked):
            nx, ny, nz = ti.static(self.shape[0], self.shape[1], self.nz)
            for i, j in ti.ndrange(nx, ny):
                for k in range(nz):
                    I = self._idx(i, j, k)
                    r = ti.cast(0.0, self.dtype)
                    if self.tissue[I] != 0:
                        if self.inner[I] != 0 and not ti.static(self.node_fibers):
                            r = self.diffusion_interior(Us, i, j, k)
                        else:
                            r = self.diffusion_boundary(Us, i, j, k)
                    out[I] = r
        elif ti.static(self.node_fibers):
            nx, ny, nz = ti.static(self.shape[0], self.shape[1], self.nz)
            for i, j in ti.ndrange(nx, ny):
                for k in range(nz):
                    out[self._idx(i, j, k)] = self.diffusion_boundary(Us, i, j, k)
        elif ti.static(self.dim == 2):
            nx, ny = ti.static(self.shape[0], self.shape[1])
            for i, j in ti.ndrange(nx, ny):
                if 0 < i < nx - 1 and 0 < j < ny - 1:
                    out[i, j] = self.diffusion_interior(Us, i, j, 0)
                else:
                    out[i, j] = self.diffusion_boundary(Us, i, j, 0)
        else:
            nx, ny, nz = ti.static(self.shape[0], self.shape[1], self.shape[2])
            for i, j in ti.ndrange(nx, ny):
                for k in range(nz):
                    if 0 < i < nx - 1 and 0 < j < ny - 1:
                        out[i, j, k] = self.diffusion_interior(Us, i, j, k)
                    else:
                        out[i, j, k] = self.diffusion_boundary(Us, i, j, k)

    @ti.kernel
    def _stimulate(self, Us: ti.template(), lo0: ti.i32, hi0: ti.i32, lo1: ti.i32, hi1: ti.i32,
                   lo2: ti.i32, hi2: ti.i32, amp_: ti.f64):
        amp = ti.cast(amp_, self.dtype)
        if ti.static(self.dim == 1):
            for i in range(lo0, hi0):
                Us[i] = ti.max(Us[i], amp)
        elif ti.static(self.dim == 2):
            for i, j in ti.ndrange((lo0, hi0), (lo1, hi1)):
                if self._is_tissue(i, j, 0):
                    Us[i, j] = ti.max(Us[i, j], amp)
        else:
            for i, j, k in ti.ndrange((lo0, hi0), (lo1, hi1), (lo2, hi2)):
                if self._is_tissue(i, j, k):
                    Us[i, j, k] = ti.max(Us[i, j, k], amp)

    # -- Python API -------------------------------------------------------------------------------
    def step(self, dt: float, n: int = 1) -> None:
        """Advance ``n`` forward-Euler steps of ``dt`` seconds (``dt`` checked against the bound)."""
        if dt != self._dt_ok:
            self.check_dt(dt)
        for _ in range(int(n)):
            Us, Ud, Tas, Tad = self.buffers()
            self._step(Us, Ud, Tas, Tad, dt, self.t)
            self.swap()
            self.t += dt

    def diffusion(self) -> np.ndarray:
        """``div(D grad U)`` of the current U (1/s), computed by the kernels' stencil (numpy copy)."""
        self._diffuse_only(self.U, self.U_next)
        return self.U_next.to_numpy()

    def stimulate_box(self, lo: Sequence[int], hi: Sequence[int], amplitude: float) -> None:
        """Raise U to at least ``amplitude`` on nodes ``lo[d] <= i_d < hi[d]`` (clipped to the lattice).

        One compiled kernel per buffer serves every region (bounds are kernel arguments).
        """
        b = [0, 1, 0, 1, 0, 1]
        for d in range(self.dim):
            lo_d = max(0, min(int(lo[d]), self.shape[d]))
            hi_d = max(lo_d, min(int(hi[d]), self.shape[d]))
            b[2 * d], b[2 * d + 1] = lo_d, hi_d
        if any(b[2 * d + 1] <= b[2 * d] for d in range(self.dim)):
            return
        self._stimulate(self.U, *b, float(amplitude))

    def total(self) -> float:
        """``sum(U) dx^d`` (m^d): the integral pure diffusion conserves."""
        return float(self.U.to_numpy().astype(np.float64).sum()) * self.dx ** self.dim
