"""Implicit dynamics of the mass-spring lattice: Newmark's average acceleration on the Taichi multigrid.

The explicit :class:`~emtaichi.mechanics.lattice.Lattice` is stable only below ``dt_max = 2 / (G + sqrt(G^2
+ W^2))`` (Gershgorin rates of the stiffest and most damped node: 8 us on the seed's slab), whatever the
motion. :class:`ImplicitLattice` integrates the same lattice (its exact forces: springs, volumetric
penalty, active pair, Kelvin-Voigt dampers) with a step chosen for accuracy instead: a stated fraction
of the period of the driven mode to resolve (the highest the load drives with a share that matters) and
of the output interval (:func:`newmark_dt`).

The scheme
----------
Newmark with ``beta = 1/4``, ``gamma = 1/2`` (the average-acceleration or trapezoidal rule)::

    u_{n+1} = u_n + dt v_n + dt^2 ((1/2 - beta) a_n + beta a_{n+1})
    v_{n+1} = v_n + dt ((1 - gamma) a_n + gamma a_{n+1})
    M a_{n+1} = F(u_{n+1}, v_{n+1}; Ta_{n+1})

``F`` the lattice's internal force (with the dampers' ``c_s (n . dv) n``), ``M`` its lumped masses. For a
linear mode ``x'' + g x' + w^2 x = 0`` it is unconditionally stable and second order; undamped
(``g = 0``) it has no numerical damping (the amplification has modulus 1 and the quadratic energy is
conserved exactly) and lengthens the period: ``tan(w_num dt / 2) = w dt / 2``. So the lattice's own
Kelvin-Voigt dampers are all the damping there is. Why not generalized-alpha: its high-frequency
dissipation is what a stiff problem with a rough load needs, but here the question the implicit
lattice answers is how the slab's nearly undamped plate modes (damping ratios 0.002 to 0.008) ring;
any numerical damping at the resolved frequencies would be mistaken for the tissue's, and for modes
the step does not resolve (``w dt >> 1``) the trapezoidal rule keeps their displacement amplitude at
the exact solution's ``|v| / w`` (the homogeneous solution's ``x = dt/2 cot(theta/2) v``, ``tan(theta/2)
= w dt / 2``), which vanishes as the wave speed grows, so the quasi-static limit is reached without
numerical dissipation (tested).

Each step solves ``R(u) = F(u, v(u)) - M a(u) = 0`` for ``u = u_{n+1}`` (``a`` and ``v`` the Newmark
formulas above) from the predictor ``u_n + dt v_n + dt^2 a_n / 2``, by chord steps ``u += A^-1 R`` with
Anderson mixing (as the quasi-static solver's, :mod:`emtaichi.mechanics.quasistatic`), where::

    A = K + (gamma / (beta dt)) C + M / (beta dt^2)

is ``-dR/du`` without the dampers' geometric stiffness (the dependence of ``n`` on ``u``, which the true
residual keeps): ``K`` the tangent stiffness (:class:`~emtaichi.mechanics.tangent.LatticeTangent`), ``C`` the
dampers' Jacobian ``-dF/dv`` at the current positions. ``A^-1`` is one or more V-cycles of the
geometric multigrid (:class:`~emtaichi.mechanics.multigrid.LatticeMultigrid`) on the stencil probed from
:class:`NewmarkOperator`; the mass term makes ``A`` positive definite, so no rigid mode is pinned on any
level (``pin_coarsest=False``). The residual is the f64 Taichi lattice's force (the quasi-static solver's
twin, here with dampers and velocities), so the stencil may be f32: it only proposes steps. The
operator is kept across steps and rebuilt when the step changes, when a chord step made no progress
with it, or by a ski-rental rule: once the chord steps the later steps took beyond what the first step's
contraction per chord step would have needed (a stale operator contracts less) add up to
``rebuild_steps``, about what a build costs.

Convergence: the largest residual component below ``tol`` times the step's force scale, the largest of
the active pair force ``max(Ta_bar scale) E a^2``, the inertial force ``max m |a_n|`` and ``max 2 m |v_n| /
dt`` (the force that turns the velocity over half a step); a step that does not converge in
``max_iter`` chord steps raises :class:`~emtaichi.mechanics.kept_tangent.ConvergenceError`.

The split follows Warp's: the model (:class:`ImplicitLattice`: parameters, the f64 lattice, the
operator and its multigrid), a state (:class:`NewmarkState`: ``u``, ``v``, ``a``, ``t``, numpy f64), and
``step(state_in, state_out, dt, ta)``. Free boundaries only: no clamps, masks or fiber fields (the
multigrid coarsens the whole box).
"""

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.kept_tangent import ConvergenceError
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.tangent import LatticeTangent

log = logging.getLogger(__name__)

__all__ = ["NewmarkParams", "NewmarkState", "NewmarkOperator", "ImplicitLattice", "StepInfo",
           "newmark_dt", "newmark_frequency", "BETA", "GAMMA"]

#: Newmark's parameters of the average-acceleration rule
BETA = 0.25
GAMMA = 0.5

_AXIAL = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
_DIAG = ([(sx, sy, 0) for sx in (1, -1) for sy in (1, -1)]
         + [(sx, 0, sz) for sx in (1, -1) for sz in (1, -1)]
         + [(0, sy, sz) for sy in (1, -1) for sz in (1, -1)])
_NEIGHBOURS = [(o, 0.25) for o in _AXIAL] + [(o, 0.5) for o in _DIAG]


def newmark_frequency(omega: float, dt: float) -> float:
    """The average-acceleration rule's frequency (rad/s) of an undamped mode ``omega`` at step ``dt``:
    ``tan(w_num dt / 2) = omega dt / 2`` (the period lengthens; no amplitude is lost)."""
    return 2.0 * math.atan(0.5 * omega * dt) / dt


@dataclass(frozen=True)
class NewmarkParams(Config):
    """The implicit lattice's time step rule and solver settings.

    The step (:func:`newmark_dt`) is at most ``mode_fraction`` of the highest driven mode's period and
    ``output_fraction`` of the output interval. At ``mode_fraction = 0.05`` (``w dt = 0.31``) the rule
    lengthens that mode's period by 0.8 % (``w / w_num - 1``); the error falls as ``dt^2``.
    """

    mode_fraction: float = param(0.05, "largest step as a fraction of the highest driven mode's period",
                                 unit="1", gt=0.0, le=0.25)
    output_fraction: float = param(0.5, "largest step as a fraction of the output interval", unit="1",
                                   gt=0.0, le=1.0)
    tol: float = param(1e-6, "convergence: largest residual force over the step's force scale", unit="1",
                       gt=0.0, lt=1.0)
    max_iter: int = param(40, "chord steps allowed per time step", ge=1)
    cycles: int = param(1, "multigrid V-cycles per chord step", ge=1)
    anderson: int = param(6, "Anderson history depth of the chord steps (0: plain chord steps)", ge=0)
    rebuild_steps: int = param(20, "rebuild the kept operator once the chord steps beyond what its "
                               "first step's contraction would need add up to this", ge=1)
    mg_precision: str = param("f32", "precision of the multigrid's stencils and cycles",
                              choices=("f32", "f64"))
    mg_coarse_dofs: int = param(5_000, "coarsen until a level has at most this many unknowns (5000: "
                                "the slab at m = 3 took the same chord steps as with the quasi-static "
                                "20000, a third faster)", ge=3)
    mg_degree: int = param(4, "Chebyshev degree of the multigrid's smoothing sweeps", ge=1)


def newmark_dt(mode_hz: float, output_interval: float, params: NewmarkParams | None = None) -> float:
    """The implicit step (s): the output interval divided into the fewest equal steps that are at most
    ``mode_fraction / mode_hz`` and ``output_fraction * output_interval``.

    Parameters
    ----------
    mode_hz : float
        The driven mode the step must resolve, Hz: the highest mode the load drives with a share that
        matters (on the seed's slab the in-plane pair at 38 to 50 Hz, not the 16 Hz plate mode the
        scroll hardly loads), or the load's own highest frequency when it drives no mode.
    output_interval : float
        Time between outputs, s; every output then falls on a step.
    """
    p = NewmarkParams() if params is None else params
    for name, val, unit in (("mode_hz", mode_hz, "Hz"), ("output_interval", output_interval, "s")):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ConfigError(f"{name} must be a positive finite number ({unit}), got {val!r}")
    dt_max = min(p.mode_fraction / mode_hz, p.output_fraction * output_interval)
    n = math.ceil(output_interval / dt_max * (1.0 - 1e-12))
    return output_interval / n


class NewmarkState:
    """A state of the implicit lattice: ``u`` (m), ``v`` (m/s), ``a`` (m/s^2), node-shaped ``(nx, ny, nz,
    3)`` f64 arrays, and the time ``t`` (s). ``a`` must be the acceleration ``F(u, v) / m`` of the state
    (:meth:`ImplicitLattice.state` makes it so)."""

    def __init__(self, u: np.ndarray, v: np.ndarray, a: np.ndarray, t: float = 0.0) -> None:
        self.u = np.array(u, np.float64)
        self.v = np.array(v, np.float64)
        self.a = np.array(a, np.float64)
        self.t = float(t)

    def copy(self) -> "NewmarkState":
        return NewmarkState(self.u, self.v, self.a, self.t)


@dataclass(frozen=True)
class StepInfo:
    """What one :meth:`ImplicitLattice.step` did.

    Attributes
    ----------
    iterations : int
        Chord steps (each one multigrid solve and one force evaluation).
    residual : float
        Largest residual force over the force scale at the end.
    force_scale : float
        N.
    builds : int
        Operators built (probed stencil, coarse levels, LU) in this step.
    time_s : float
    """

    iterations: int
    residual: float
    force_scale: float
    builds: int
    time_s: float


@ti.data_oriented
class NewmarkOperator:
    """``A = K + c1 C + c0 M`` of a lattice at its current state as a product for the multigrid's probing:
    :meth:`apply` writes ``-A du`` (the sign of a Jacobian-vector product, as
    :class:`~emtaichi.mechanics.tangent.LatticeTangent`'s ``(dF/du) du = -K du``).

    ``K du`` is :class:`~emtaichi.mechanics.tangent.LatticeTangent`'s; ``C du`` is minus the dampers' force
    for the velocity field ``du`` at the current positions, ``-sum_j c_s (n . (du_j - du_i)) n`` with the
    lattice's bond multiplicities; ``M`` the lattice's lumped masses. ``c0 = 1 / (beta dt^2)`` and ``c1 =
    gamma / (beta dt)`` are set by :meth:`set_step`. The state is the lattice's (``u`` and the ``pen``,
    ``act`` of its last ``prime``).
    """

    def __init__(self, lattice: Lattice) -> None:
        self.lat = lattice
        self.dtype = lattice.dtype
        self.shape = tuple(lattice.shape)
        self.tangent = LatticeTangent(lattice)
        self.c0 = 0.0
        self.c1 = 0.0

    def set_step(self, dt: float) -> None:
        """The coefficients of the step ``dt`` (s)."""
        self.c0 = 1.0 / (BETA * dt * dt)
        self.c1 = GAMMA / (BETA * dt)

    @ti.func
    def _node(self, I, du: ti.template(), cs, a, c0, c1):
        """``c1 D(du)_I - c0 m_I du_I``, ``D(du)`` the dampers' force for the velocity field ``du``."""
        lat = self.lat
        dui = du[I]
        f = ti.Vector.zero(self.dtype, 3)
        if ti.static(lat.damping):
            ui = lat.u[I]
            for nb in ti.static(_NEIGHBOURS):
                o = ti.static(nb[0])
                mult = lat.bond_multiplicity(I, o)
                if mult > 0:
                    dd, l, s, q = lat.bond_geometry(I, o, ui, a)
                    L0 = ti.static(math.sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2)) * a
                    il = (l + L0) * q                            # 1 / l
                    f += ((nb[1] * mult) * cs * il * il * dd.dot(du[I + ti.Vector(o)] - dui)) * dd
        return c1 * f - (c0 * lat.mass[I]) * dui

    @ti.kernel
    def _k_damp_mass(self, du: ti.template(), out: ti.template(), cs: ti.f64, a: ti.f64, c0: ti.f64,
                     c1: ti.f64):
        for i, j in ti.ndrange(self.shape[0], self.shape[1]):
            for k in range(self.shape[2]):
                I = ti.Vector([i, j, k])
                out[I] += self._node(I, du, ti.cast(cs, self.dtype), ti.cast(a, self.dtype),
                                     ti.cast(c0, self.dtype), ti.cast(c1, self.dtype))

    def apply(self, du, out) -> None:
        """``out = -A du`` (N per the unit of ``du``; node-shaped vec3 fields of the lattice's dtype)."""
        self.tangent.apply(du, out)
        P = self.lat.params
        self._k_damp_mass(du, out, P.c if self.lat.damping else 0.0, P.a, self.c0, self.c1)


class ImplicitLattice:
    """The mass-spring lattice integrated by Newmark's average-acceleration rule (see the module docstring).

    Parameters
    ----------
    params : LatticeParams
    shape : (nx, ny, nz)
        Nodes per axis, each >= 2.
    fibers : Fibers, optional
        Needed with ``active``.
    damping, penalty, active : bool
        The Kelvin-Voigt dampers, the volumetric penalty and the active pair (as the Lattice's switches).
    newmark : NewmarkParams, optional
        Step rule and solver settings.
    """

    def __init__(self, params: LatticeParams, shape, fibers: Fibers | None = None, *, damping: bool = True,
                 penalty: bool = True, active: bool = False, newmark: NewmarkParams | None = None) -> None:
        self.newmark = NewmarkParams() if newmark is None else newmark
        if not isinstance(self.newmark, NewmarkParams):
            raise ConfigError(f"newmark must be a NewmarkParams, got {type(self.newmark).__name__}")
        # the f64 twin, with dampers: the residual's forces and the operator's state
        self.lattice = Lattice(params, tuple(shape), fibers, precision="f64", damping=damping,
                               penalty=penalty, active=active, cube_tension=True, serial=False)
        self.geometry = self.lattice.geometry
        self.params = params
        self.shape = self.lattice.shape
        self.active = bool(active)
        self.cshape = tuple(n - 1 for n in self.shape)
        self.ta_f = ti.field(ti.f64, shape=self.cshape) if self.active else None
        self.mass = self.geometry.node_masses()
        self._m = self.mass[..., None]
        self._active_scale = (self.geometry.fiber_layers().scale * params.E * params.a ** 2
                              if self.active else None)
        self.operator = NewmarkOperator(self.lattice)
        self.mg = None
        self._built_dt = None       # the step the kept operator was built for (None: none kept)
        self._stale = False
        self._cost = {"base": None, "excess": 0.0}
        #: operators built so far and their wall time (s), force evaluations, chord steps, time steps
        self.counts = {"builds": 0, "build_s": 0.0, "forces": 0, "iterations": 0, "steps": 0}

    @classmethod
    def from_lattice(cls, lat: Lattice, newmark: NewmarkParams | None = None) -> "ImplicitLattice":
        """The implicit twin of an explicit :class:`~emtaichi.mechanics.lattice.Lattice`: its parameters,
        shape, fibers and switches (free boundaries only: no clamp, drag, mask or fiber field)."""
        for name, bad in (("clamp", bool(lat.clamp)), ("drag", lat.drag), ("mask", lat.masked),
                          ("fiber_angles", lat.cube_fibers)):
            if bad:
                raise ConfigError(f"ImplicitLattice supports free boundaries on a box only: the lattice's "
                                  f"{name} is set")
        return cls(lat.params, lat.shape, lat.fibers, damping=lat.damping, penalty=lat.penalty,
                   active=lat.active, newmark=newmark)

    def set_params(self, params: LatticeParams) -> None:
        """Swap in new parameter values (a sweep of the wave speed, say): no recompilation; the kept
        operator is rebuilt at the next step. States keep their meaning (their accelerations are those of
        the old parameters: make a new one with :meth:`state`)."""
        self.lattice.set_params(params)
        self.geometry = self.lattice.geometry
        self.params = params
        self.mass = self.geometry.node_masses()
        self._m = self.mass[..., None]
        if self.active:
            self._active_scale = self.geometry.fiber_layers().scale * params.E * params.a ** 2
        self._built_dt = None

    # -- forces -------------------------------------------------------------------------------------
    def tension(self, ta) -> np.ndarray | None:
        """Cube-indexed ``Ta_bar`` from a node-indexed ``Ta`` (mean of the 8 corners, as the Lattice) or a
        cube-indexed one (ndarray or anything with ``to_numpy()``); None without the active force."""
        return self.geometry.active_tension(ta, self.active, "an implicit lattice")

    def _load(self, tabar) -> None:
        if self.ta_f is not None:
            self.ta_f.from_numpy(np.ascontiguousarray(tabar, np.float64))

    def forces(self, u: np.ndarray, v: np.ndarray, tabar=None) -> np.ndarray:
        """Internal force (N, node-shaped) at displacement ``u`` and velocity ``v`` under the cube tension
        ``tabar`` (already loaded by the caller when None is passed with ``active``); leaves the f64
        lattice primed at that state."""
        if tabar is not None:
            self._load(tabar)
        from emtaichi.core import fieldcopy

        lat = self.lattice
        # grouped copies, as the quasi-static twin's (emtaichi.core.fieldcopy): two kernel variants, not three
        fieldcopy.from_numpy([lat.u, lat.v], [np.asarray(u, np.float64), np.asarray(v, np.float64)])
        lat.prime(self.ta_f)
        self.counts["forces"] += 1
        return fieldcopy.to_numpy([lat.acc])[0] * self._m

    def state(self, u=None, v=None, ta=None, t: float = 0.0) -> NewmarkState:
        """A state at ``u``, ``v`` (None: zero) with its consistent acceleration ``F(u, v; Ta) / m``."""
        z = np.zeros(self.shape + (3,))
        u = z if u is None else np.asarray(u, np.float64)
        v = z if v is None else np.asarray(v, np.float64)
        for name, x in (("u", u), ("v", v)):
            if x.shape != self.shape + (3,) or not np.all(np.isfinite(x)):
                raise ConfigError(f"{name} must be finite with shape {self.shape + (3,)}, got {x.shape}")
        F = self.forces(u, v, self.tension(ta))
        return NewmarkState(u, v, F / self._m, t)

    def energy(self, state: NewmarkState) -> dict:
        """Kinetic, spring and penalty energy (J) of a state
        (:func:`emtaichi.mechanics.lattice_numpy.energy`)."""
        from emtaichi.mechanics.lattice_numpy import energy

        P = self.params
        ek, es, ep = energy(state.u, state.v, self.mass, P.k, P.p, P.a, penalty=self.lattice.penalty)
        return {"kinetic": ek, "spring": es, "penalty": ep, "total": ek + es + ep}

    # -- the step -----------------------------------------------------------------------------------
    def build_operator(self, dt: float) -> None:
        """Probe ``A`` at the lattice's current (primed) state for the step ``dt``."""
        from emtaichi.mechanics.multigrid import LatticeMultigrid

        nm = self.newmark
        self.operator.set_step(dt)
        if self.mg is None:
            self.mg = LatticeMultigrid(self.operator, precision=nm.mg_precision,
                                       coarse_dofs=nm.mg_coarse_dofs, degree=nm.mg_degree,
                                       pin_coarsest=False, cycle="V")
            # (V: the multigrid's W default was measured on the static tangent, not on this
            # mass-shifted operator, whose smoother alone does more)
            log.debug("implicit lattice multigrid levels %s", self.mg.level_shapes)
        self.counts["build_s"] += self.mg.build()
        self._built_dt = dt
        self._stale = False
        self._cost = {"base": None, "excess": 0.0}
        self.counts["builds"] += 1

    def step(self, state_in: NewmarkState, state_out: NewmarkState, dt: float, ta=None) -> StepInfo:
        """Advance ``state_in`` by ``dt`` seconds into ``state_out`` (which may be ``state_in``).

        Parameters
        ----------
        ta : array or field, optional
            The tension at the end of the step, ``t + dt`` (node- or cube-indexed; needed with
            ``active``).

        Raises
        ------
        ConvergenceError
            When the residual is still above ``tol`` after ``max_iter`` chord steps.
        """
        t0 = time.perf_counter()
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt must be a positive finite number of seconds, got {dt!r}")
        nm = self.newmark
        tabar = self.tension(ta)
        self._load(tabar)
        un, vn, an = state_in.u, state_in.v, state_in.a
        c0 = 1.0 / (BETA * dt * dt)
        base_a = un + dt * vn                        # a(u) = c0 (u - base_a) - ka an
        ka = 0.5 / BETA - 1.0
        base_v = vn + dt * (1.0 - GAMMA) * an        # v(u) = base_v + gamma dt a(u)

        def residual(u):
            acc = c0 * (u - base_a) - ka * an
            vel = base_v + (GAMMA * dt) * acc
            return self.forces(u, vel) - self._m * acc, acc, vel

        u = un + dt * vn + (0.5 * dt * dt) * an      # predictor (a_{n+1} = a_n)
        R, acc, vel = residual(u)
        scale = max(float(np.max(np.abs(self._m * an))), float(np.max(np.abs(2.0 * self._m * vn))) / dt)
        if self.active:
            scale = max(scale, float(np.max(np.abs(tabar) * self._active_scale)))
        r = r0 = float(np.max(np.abs(R)))
        builds = self.counts["builds"]
        if scale == 0.0:
            scale = r if r > 0 else 1.0              # at rest without load: R is exactly zero then
        it = 0
        hist_u, hist_g, g_prev = [], [], None
        fails = 0
        nR = float(np.linalg.norm(R))
        while r > nm.tol * scale:
            if it >= nm.max_iter:
                raise ConvergenceError(
                    f"implicit step at t = {state_in.t:.6g} s (dt {dt:.3g} s) did not converge in {it} chord "
                    f"steps: largest residual force {r:.3e} N = {r / scale:.3e} of the force scale "
                    f"{scale:.3e} N, {r / scale / nm.tol:.3g} times the tolerance {nm.tol:g}")
            if self.mg is None or self._built_dt != dt or self._stale:
                self.build_operator(dt)                    # at u: the lattice is primed there
                hist_u, hist_g, g_prev = [], [], None
            g = self.mg.solve(R, nm.cycles).reshape(u.shape)
            it += 1
            if g_prev is not None:
                hist_g.append((g - g_prev).reshape(-1))
                if len(hist_g) > nm.anderson:
                    hist_u.pop(0)
                    hist_g.pop(0)
            d = g.reshape(-1)
            if hist_g and nm.anderson:
                G = np.stack(hist_g, axis=1)
                coef = np.linalg.lstsq(G, d, rcond=None)[0]
                d = d - (np.stack(hist_u, axis=1) + G) @ coef
            u_try = u + d.reshape(u.shape)
            R_try, acc_t, vel_t = residual(u_try)
            n_try = float(np.linalg.norm(R_try))
            if not (n_try < nR):
                fails += 1
                log.debug("implicit chord step %d: |R| %.3e -> %.3e, %s", it, nR, n_try,
                          "history reset" if hist_g and fails == 1 else "new operator")
                if not (hist_g and fails == 1):
                    self.forces(u, vel)              # prime the lattice at u for the build
                    self._stale = True
                hist_u, hist_g, g_prev = [], [], None
                continue
            fails = 0
            g_prev = g
            if nm.anderson:
                hist_u.append(d)
            u, R, acc, vel, nR = u_try, R_try, acc_t, vel_t, n_try
            r = float(np.max(np.abs(R)))
        if it and 0.0 < r < r0:
            # contraction per chord step; the first step with an operator sets what it can do
            rho = (r / r0) ** (1.0 / it)
            c = self._cost
            if c["base"] is None:
                c["base"] = min(max(rho, 1e-3), 0.9)
            else:
                c["excess"] += max(0.0, it - math.ceil(math.log(r / r0) / math.log(c["base"])))
            self._stale = self._stale or c["excess"] > nm.rebuild_steps
        self.counts["iterations"] += it
        self.counts["steps"] += 1
        state_out.u, state_out.v, state_out.a = u, vel, acc
        state_out.t = state_in.t + dt
        return StepInfo(it, float(r / scale), float(scale), self.counts["builds"] - builds,
                        time.perf_counter() - t0)

    def run(self, state: NewmarkState, dt: float, n: int, ta=None) -> list:
        """``n`` steps of ``dt`` in place, ``ta`` a fixed tension or a callable ``ta(t)`` of the step's end
        time. Returns the steps' :class:`StepInfo`."""
        infos = []
        for _ in range(int(n)):
            t_end = state.t + dt
            infos.append(self.step(state, state, dt, ta(t_end) if callable(ta) else ta))
        return infos
