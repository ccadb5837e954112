"""Quasi-static mechanics of the mass-spring lattice: static equilibrium by Newton-Krylov with kept tangents.

The coupling of excitation to mechanics is one-way, so the strain at an output frame can be computed as
the static equilibrium of :class:`emtaichi.mechanics.lattice.Lattice` under that frame's tension, skipping the
dynamic substeps in between. :class:`QuasiStatic` finds ``F_int(u; Ta) = 0`` for the lattice's exact
internal forces (dampers and drag do not act at rest). This module is the solve: the outer iteration, the
boundaries, the supports and the tension input. What it uses lives beside it:

- :mod:`~emtaichi.mechanics.geometry`: the lattice's description (shape, clamps, reference positions, node
  masses, fiber layers), the same one the Lattice builds;
- :mod:`~emtaichi.mechanics.assembly`: the internal forces and the exact sparse tangent, in numpy;
- :mod:`~emtaichi.mechanics.kept_tangent`: the tangent kept across steps and solves and the linear solves
  with it: a sparse LU, pyamg, or (``linear_solver="mg"``, the default above 20 000 unknowns once
  ``ti.init`` has run) the geometric multigrid in Taichi (:mod:`~emtaichi.mechanics.multigrid`), which reads
  the tangent off the exact Jacobian-vector product of an f64 Taichi twin of the lattice; the twin then
  evaluates the residual forces too;
- :mod:`~emtaichi.mechanics.supports`: the rigid modes and the statically determinate support;
- :mod:`~emtaichi.mechanics.vibration`: the free-vibration analysis (:meth:`QuasiStatic.modes`,
  :meth:`QuasiStatic.harmonic_error`).

Method
------
Newton's method on ``F(u) = 0`` with the assembled tangent stiffness ``K = -dF/du`` (exact, including
the geometric stiffness of springs, penalty and active pairs; not symmetric at finite strain when the
penalty is on). ``reuse_tangent=False``: a new tangent at every step, solved by GMRES (CG without the
penalty) preconditioned by pyamg (:mod:`~emtaichi.mechanics.kept_tangent`) to a tolerance that follows the
residual (``eta_k = max(r_k, tol / r_k) / 10``, capped at 0.1, which keeps Newton's quadratic convergence),
with a backtracking line search on ``|F|_2``. By default (``reuse_tangent``) the tangent, factorised by a
sparse LU on small lattices or given an AMG hierarchy or the multigrid on large ones, is kept across steps
and solves: each step is a chord step ``K_kept^-1 F(u)`` on the true residual, accelerated by Anderson
mixing, and the tangent is rebuilt only when a step makes no progress or when the extra steps it costs
have added up to its build time; the first step after a build is an inexact Newton step (backtracked on a
cold start). A solve starts from the previous solution or, after two solves, from the linear
extrapolation ``2 u_n - u_n-1`` when its residual is the smaller (successive frames).

Rigid modes and boundaries
--------------------------
Free boundaries: the tangent is singular along the 6 rigid-body modes. They are removed by pinning 6
degrees of freedom in a 3-2-1 pattern (:func:`~emtaichi.mechanics.supports.choose_pins`), a statically
determinate support that any deformed shape can meet by a rigid motion: internal forces have zero resultant
and moment, so at equilibrium the pins carry no reaction (tested). After convergence the rigid motion is
removed (mass-weighted centre of mass back to the reference, best-fit rotation by the Kabsch method), so
the returned ``u`` has zero mean translation and rotation. With clamped faces (``clamp``, as in
:class:`~emtaichi.mechanics.lattice.Lattice`, prescribed static values ``set_boundary``) only the rigid modes the
clamps leave free are pinned (for rollers ``x-: x, x+: x``: y, z translation and the rotation about x).

Convergence is on the true force residual: the largest force on a free degree of freedom below ``tol``
times the force scale (the largest active pair force ``max Ta_bar fiber_scale E a^2``; with no tension
``E a^2`` times the largest prescribed displacement over the lattice's extent). A solve that does not
converge raises :class:`ConvergenceError` saying by how much.

Tension input
-------------
:meth:`QuasiStatic.solve` accepts either a node-indexed ``Ta`` ``(nx, ny, nz)`` (``Ta_bar`` the mean of
each cube's 8 corners, as the Lattice does) or a cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)`` (read
directly, for coarse mechanics lattices), as an ndarray or anything with ``to_numpy()``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.assembly import TangentAssembly
from emtaichi.mechanics.geometry import LatticeGeometry
from emtaichi.mechanics.kept_tangent import ConvergenceError, KeptTangent, taichi_ready
from emtaichi.mechanics.lattice import LatticeParams
from emtaichi.mechanics.supports import Supports, remove_rigid
from emtaichi.mechanics.twin import TaichiTwin, twin_mismatch

log = logging.getLogger(__name__)

__all__ = ["QuasiStatic", "SolveInfo", "ConvergenceError", "coarse_shape"]


def _check(name: str, value, ok: bool, what: str) -> None:
    """Refuse a setting: ``{name} must be {what}, got {value!r}``."""
    if not ok:
        raise ConfigError(f"{name} must be {what}, got {value!r}")


def _check_int(name: str, value, low: int) -> None:
    _check(name, value, isinstance(value, int) and value >= low, f"an integer >= {low}")


#: a cold solve (:meth:`QuasiStatic.solve` with ``nested``) on a free, whole box of at least this many
#: nodes starts from the equilibrium of the box twice as coarse, interpolated (nested iteration, each
#: level's own cold solve nested again): the load's continuation and the large rotations of a thin
#: plate are found on an eighth of the nodes, and the fine lattice only corrects the discretisation
NESTED_MIN_NODES = 20_000
#: tolerance of the coarse levels' equilibria (their discretisation differs from the fine one's by more)
NESTED_TOL = 1e-3


def coarse_shape(shape, m: int) -> tuple:
    """Node counts of a lattice of spacing ``m a`` covering (at most) the extent of ``shape`` at ``a``."""
    return tuple((int(n) - 1) // int(m) + 1 for n in shape)


@dataclass(frozen=True)
class SolveInfo:
    """What one :meth:`QuasiStatic.solve` did.

    Attributes
    ----------
    converged : bool
    residual : float
        Largest force on a free degree of freedom over the force scale (dimensionless).
    force_scale : float
        N; the scale the residual is relative to.
    steps : int
        Steps taken: Newton steps (``reuse_tangent=False``), else chord steps with a kept tangent
        (a tangent is built where ``tangent_builds`` counts).
    krylov_iterations : list of int
        Inner iterations per Newton step.
    residuals : list of float
        Relative residual before each Newton step and at the end.
    amg_setups : int
        AMG hierarchies or LU factorisations built in this solve (0: the previous one was reused).
    time_s : float
        Wall time of the solve.
    tangent_builds : int
        Tangents assembled (0: every step was a chord step with the tangent kept from earlier solves).
    force_evals : int
        Force evaluations (start, extrapolated start, line-search trials).
    """

    converged: bool
    residual: float
    force_scale: float
    steps: int
    krylov_iterations: list = field(default_factory=list)
    residuals: list = field(default_factory=list)
    amg_setups: int = 0
    time_s: float = 0.0
    tangent_builds: int = 0
    force_evals: int = 0


class QuasiStatic:
    """Static equilibrium of the mass-spring lattice under a given tension (set up once, solve many).

    Parameters
    ----------
    params : LatticeParams
    shape : (nx, ny, nz)
        Nodes per axis, each >= 2.
    fibers : Fibers, optional
        Fiber architecture (needed with ``active``), sampled per cube layer as in the Lattice.
    penalty, active : bool
        The volumetric penalty and the active fiber force (as the Lattice's switches).
    clamp : mapping face -> components, optional
        Prescribed displacement components on faces (``{"x-": "x", "x+": "x"}``: rollers; ``"xyz"``:
        clamped); values from :meth:`set_boundary` (default zero). Free elsewhere.
    tol : float
        Convergence: largest free force below ``tol`` times the force scale.
    max_newton : int
        Newton iterations allowed per solve (``reuse_tangent=False``).
    max_steps : int
        Steps allowed per solve with kept tangents (chord steps converge linearly: 10 to 24 per 5 ms
        frame with AMG on the 40^3 cube, 3 to 8 with an LU).
    amg_reuse_tol : float
        Rebuild the AMG hierarchy when the tangent's relative Frobenius change since the last build
        exceeds this.
    krylov : {"auto", "gmres", "cg"}
        ``auto``: GMRES with penalty (non-symmetric tangent), CG without.
    krylov_maxiter : int
        Inner iterations allowed per linear solve.
    linear_solver : {"auto", "mg", "lu", "amg"}
        How the tangent system is solved: ``mg`` the geometric multigrid in Taichi
        (:class:`~emtaichi.mechanics.multigrid.LatticeMultigrid`: the tangent probed from the exact matrix-free
        Jacobian-vector product of an f64 Taichi twin of the lattice, Galerkin coarse levels, Chebyshev
        smoothing; it needs ``ti.init``), ``lu`` a sparse LU (SuperLU, exact, factorised once per
        tangent), ``amg`` the Krylov method above with pyamg (numpy/scipy only, the reference path).
        ``auto``: ``mg`` when Taichi is initialised and the lattice has more than ``mg_coarse_dofs``
        degrees of freedom, i.e. at least two levels (on the coupled cube's frames it was twice as fast
        as the LU at 21^3 nodes and 4 to 6 times the AMG at 40^3); else ``lu`` up to ``lu_max_dofs``
        degrees of freedom (the LU of a 21^3 lattice: 6 s, 30 M entries, 50 ms per solve; its fill grows
        as ``N^(4/3)`` and its cost as ``N^2`` on a 3D lattice) and ``amg`` above.
    lu_max_dofs : int
        Size limit of ``auto``'s LU.
    mg_precision : {"f32", "f64"}
        Precision of the multigrid's stencils and cycles (its solves only propose steps: the residual
        is always the f64 force).
    mg_degree : int
        Chebyshev degree of the multigrid's smoothing sweeps (4: the best contraction per unit of
        work measured, docs/quasistatic.md).
    mg_cycles : int
        Multigrid cycles per chord step (its ``cycle="auto"``: W on four levels or more, V below; 1:
        Anderson mixing over single cycles converged in as many steps as 2 cycles per step took, at
        half the cost).
    mg_coarse_dofs : int
        The multigrid coarsens until a level has at most this many unknowns (solved by a sparse LU).
    reuse_tangent : bool
        Keep the tangent (and its LU or AMG hierarchy) across steps and solves: each step is then a
        chord step ``K_kept^-1 F(u)`` on the true residual, accelerated by Anderson mixing, and the
        tangent is rebuilt (at the current state) only when a step does not lower the residual or after
        ``max_chord`` steps with it. False: Newton's method, a new tangent at every step (quadratic
        convergence; the cold-start method of the first version).
    anderson : int
        Anderson history depth of the chord steps (0: plain chord iteration).
    max_chord : int
        Chord steps with one tangent before it is rebuilt.
    rebuild_steps : int
        What rebuilding the kept tangent costs, in chord steps (measured: the multigrid's set-up 2.6 s
        against about 0.13 s per chord step at 40^3; the LU's assembly and factorisation a similar
        multiple of its solves): it is rebuilt at the next solve once the steps the solves took beyond
        those of the first solve after its build add up to this (a ski-rental rule). Counting steps,
        not seconds, makes every solve, and so a resumed run, reproducible bit for bit.
    chord_eta : float
        Relative tolerance of the inner Krylov solve of a chord step (``amg``; the LU is exact).
    chord_cycles : int
        With ``amg``, a chord step applies this many V-cycles of the kept hierarchy (Anderson then
        plays the outer Krylov method: at 21^3, 2 cycles per step cost a quarter of an inner GMRES to
        ``chord_eta``); 0: the inner GMRES. Newton steps (``reuse_tangent=False``) always use GMRES.
    lu_precision : {"f32", "f64"}
        Precision of the LU factors. Its solves only propose steps (the residual is always the f64
        force), so f32 costs nothing in accuracy (rounding 1e-7 relative, far below a chord step's
        contraction) and halves the factor's memory and solve time.
    """

    def __init__(self, params: LatticeParams, shape, fibers: Fibers | None = None, *,
                 penalty: bool = True, active: bool = True,
                 clamp: Mapping[str, str] | None = None, tol: float = 1e-6, max_newton: int = 30,
                 max_steps: int = 120,
                 amg_reuse_tol: float = 0.05, krylov: str = "auto", krylov_maxiter: int = 400,
                 linear_solver: str = "auto", lu_max_dofs: int = 60_000, reuse_tangent: bool = True,
                 anderson: int = 8, max_chord: int = 25, chord_eta: float = 1e-2,
                 lu_precision: str = "f32", chord_cycles: int = 2, mg_precision: str = "f32",
                 mg_degree: int = 4, mg_cycles: int = 1, mg_coarse_dofs: int = 20_000,
                 rebuild_steps: int = 20, mask=None, fiber_angles=None) -> None:
        # validates the shape, the clamps, the mask and the fiber field
        geometry = LatticeGeometry(params, shape, fibers, clamp, mask, fiber_angles)
        real = (int, float)
        _check("tol", tol, isinstance(tol, real) and 0 < tol < 1, "in (0, 1)")
        _check_int("max_newton", max_newton, 1)
        _check("amg_reuse_tol", amg_reuse_tol, isinstance(amg_reuse_tol, real) and amg_reuse_tol >= 0, ">= 0")
        _check("krylov", krylov, krylov in ("auto", "gmres", "cg"), "one of auto, gmres, cg")
        _check("linear_solver", linear_solver, linear_solver in ("auto", "mg", "lu", "amg"),
               "one of auto, mg, lu, amg")
        _check("mg_precision", mg_precision, mg_precision in ("f32", "f64"), "one of f32, f64")
        _check_int("mg_degree", mg_degree, 1)
        own = geometry.masked or geometry.cube_fibers
        if linear_solver == "mg" and own:
            raise ConfigError("linear_solver mg coarsens the whole box: a lattice with a mask or a fiber "
                              "field needs lu or amg (auto chooses them)")
        if linear_solver == "mg" and not taichi_ready():
            raise ConfigError("linear_solver mg runs in Taichi: call ti.init first (or choose lu, amg)")
        _check_int("mg_coarse_dofs", mg_coarse_dofs, 3)
        _check_int("mg_cycles", mg_cycles, 1)
        _check_int("lu_max_dofs", lu_max_dofs, 0)
        _check_int("anderson", anderson, 0)
        _check_int("max_chord", max_chord, 1)
        _check("chord_eta", chord_eta, isinstance(chord_eta, real) and 0 < chord_eta < 1, "in (0, 1)")
        _check("lu_precision", lu_precision, lu_precision in ("f32", "f64"), "one of f32, f64")
        _check_int("chord_cycles", chord_cycles, 0)
        _check_int("rebuild_steps", rebuild_steps, 1)
        _check_int("max_steps", max_steps, 1)
        self.mg_precision = mg_precision
        self.mg_cycles = mg_cycles
        self.mg_degree = mg_degree
        self.mg_coarse_dofs = mg_coarse_dofs
        self.lu_precision = lu_precision
        self.chord_cycles = chord_cycles
        self.rebuild_steps = rebuild_steps
        self._force_fn = None
        #: the lattice's description (parameters, node counts, fibers, clamps), as the Lattice's
        self.geometry = geometry
        self.params = params
        self.shape = shape = geometry.shape
        self.fibers = fibers
        self.penalty = bool(penalty)
        self.active = bool(active)
        self.clamp = clamp = dict(geometry.clamp)
        self.tol = float(tol)
        self.max_newton = int(max_newton)
        self.max_steps = int(max_steps)
        self.amg_reuse_tol = float(amg_reuse_tol)
        self.krylov = ("gmres" if self.penalty else "cg") if krylov == "auto" else krylov
        self.krylov_maxiter = int(krylov_maxiter)
        self.reuse_tangent = bool(reuse_tangent)
        self.anderson = int(anderson)
        self.max_chord = int(max_chord)
        self.chord_eta = float(chord_eta)
        self.cshape = geometry.cshape
        self.n_nodes = geometry.n_nodes
        self.ndof = 3 * self.n_nodes
        #: ``lu``: sparse LU of the tangent (exact solves; small lattices), ``amg``: GMRES/CG with AMG
        if linear_solver == "auto":
            if self.ndof > mg_coarse_dofs and taichi_ready() and not own:
                linear_solver = "mg"
            else:
                linear_solver = "lu" if self.ndof <= lu_max_dofs else "amg"
        self.linear_solver = linear_solver
        self._twin = None         # the f64 Taichi lattice (TaichiTwin) for the forces and the multigrid
        #: the forces and the sparse tangent in numpy (with ``active`` it samples the fiber layers)
        self.assembly = TangentAssembly(geometry, penalty=self.penalty, active=self.active)
        #: node masses (kg): rho a^3 times the number of adjacent cubes over 8, as the Lattice's
        self.mass = geometry.node_masses()
        #: the clamps with their values and the 3-2-1 support of the rigid modes they leave free
        self.supports = sup = Supports(geometry)
        self.constrained = sup.constrained            #: clamped or pinned dofs, bool (nx, ny, nz, 3)
        self._clamped, self._pins, self._rigid_basis = sup.clamped, sup.pins, sup.rigid_basis
        self.u = np.zeros(shape + (3,))
        self._u_prev = None
        #: the smallest box a ``nested`` cold solve starts on the coarser one (:data:`NESTED_MIN_NODES`;
        #: the coarse levels inherit it)
        self.nested_min_nodes = NESTED_MIN_NODES
        #: the tangent kept across steps and solves (LU, AMG hierarchy or multigrid) and its solves
        self.kept = KeptTangent(self, self.assembly, sup)
        log.debug("quasistatic %s: penalty=%s active=%s clamp=%s pins=%s krylov=%s", shape,
                  penalty, active, clamp, sup.pins, self.krylov)

    @property
    def _mg(self):
        """The multigrid of ``linear_solver="mg"`` (None before its first build)."""
        return self.kept.mg

    @property
    def multigrid_levels(self) -> list | None:
        """Node shapes of the multigrid's levels, finest first (None unless the multigrid was built)."""
        mg = self.kept.mg
        return None if mg is None else [list(s) for s in mg.level_shapes]

    @classmethod
    def from_lattice(cls, lattice, **kw) -> "QuasiStatic":
        """The quasi-static solver of a :class:`~emtaichi.mechanics.lattice.Lattice` (its params, shape, fibers,
        penalty, active and clamp switches; dampers and drag do not act at rest)."""
        g = lattice.geometry
        return cls(lattice.params, lattice.shape, lattice.fibers, penalty=lattice.penalty,
                   active=lattice.active, clamp=lattice.clamp, mask=g.mask, fiber_angles=g.fiber_angles, **kw)

    def use_lattice_forces(self, lattice) -> None:
        """Evaluate the forces of every residual with a Taichi :class:`~emtaichi.mechanics.lattice.Lattice` (the
        same model, one parallel pass instead of numpy's temporaries: 20x faster at 21^3 nodes); the
        tangent stays numpy. The lattice must be this one's twin in f64 with cube-indexed tension
        (its forces equal the numpy ones to round-off, tests/test_quasistatic.py); its state is
        overwritten at each evaluation (``u`` set, ``v`` zero). ``None`` goes back to numpy."""
        if lattice is None:
            self._force_fn = None
            self._twin = None
            self.kept.mg = None
            return
        bad = twin_mismatch(lattice, self.geometry, penalty=self.penalty, active=self.active)
        if bad:
            raise ConfigError(f"lattice for the quasi-static forces must match the solver in "
                              f"{', '.join(bad)}")
        self._twin = TaichiTwin(lattice, self.mass, self.active, self.cshape)
        self._force_fn = self._twin.forces

    def taichi_twin(self) -> TaichiTwin:
        """The f64 Taichi twin of the lattice (the one given to :meth:`use_lattice_forces`, else one made
        here; clamps are not the twin's business: the tangent is that of the unconstrained lattice, the
        solver applies them)."""
        if self._twin is None:
            lat = TaichiTwin.lattice_for(self.geometry, penalty=self.penalty, active=self.active)
            if self.clamp:
                self._twin = TaichiTwin(lat, self.mass, self.active, self.cshape)
            else:
                self.use_lattice_forces(lat)      # its residual forces too: one parallel pass
        return self._twin

    # -- public helpers -----------------------------------------------------------------------------
    def reference_positions(self) -> np.ndarray:
        """Reference node positions ``(nx, ny, nz, 3)``, m."""
        return self.geometry.reference_positions()

    def set_boundary(self, face: str, u0=(0.0, 0.0, 0.0)) -> None:
        """Prescribed displacement ``u0`` (m) on a clamped face (only its clamped components are used)."""
        self.supports.set_value(face, u0)

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the reference configuration)."""
        self.u = np.zeros(self.shape + (3,))
        self._u_prev = None

    def tension(self, ta) -> np.ndarray:
        """Cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)`` from a node-indexed ``Ta`` (mean of 8 corners)
        or a cube-indexed ``Ta_bar`` (returned as is)."""
        return self.geometry.active_tension(ta, self.active, "a quasi-static lattice")

    # -- forces and tangent (TangentAssembly) ---------------------------------------------------------
    def evaluate(self, u: np.ndarray, tabar=None, tangent: bool = False):
        """Internal forces (N) ``(nx, ny, nz, 3)`` at displacement ``u`` (m) and, with ``tangent``,
        the tangent stiffness ``K = -dF/du`` as a BSR matrix (blocksize 3, unconstrained).

        ``tabar`` is cube-indexed (see :meth:`tension`). The forces alone come from the Taichi twin
        after :meth:`use_lattice_forces`, else (and with the tangent) from the numpy assembly."""
        if self._force_fn is not None and not tangent:
            return self._force_fn(np.asarray(u, np.float64), tabar)
        return self.assembly.evaluate(u, tabar, tangent)

    def forces(self, u: np.ndarray, ta=None) -> np.ndarray:
        """Internal forces (N) at displacement ``u`` under the tension ``ta`` (node- or cube-indexed)."""
        return self.evaluate(u, self.tension(ta))

    def damping_matrix(self):
        """Kelvin-Voigt damping matrix at the reference (the springs' pattern with ``c`` for ``k``)."""
        return self.assembly.damping_matrix()

    # -- the solve ----------------------------------------------------------------------------------
    def force_scale(self, tabar) -> float:
        """Force (N) the residual is relative to: the largest active pair force; without tension
        ``E a^2`` times the largest prescribed displacement over the lattice's largest extent."""
        P = self.params
        s = 0.0
        if self.active and tabar is not None:
            s = float(np.max(np.abs(tabar) * self.assembly.active_scale)) * P.E * P.a ** 2
        if s == 0.0 and self.clamp:
            umax = max(float(np.max(np.abs(v))) for v in self.supports.values.values())
            s = P.E * P.a ** 2 * umax / ((max(self.shape) - 1) * P.a)
        return s

    def residual(self, F) -> float:
        """Largest force (N) on a free degree of freedom (inf where a force is not finite: a state past
        the lattice's range, e.g. an inverted cube, is never taken for progress)."""
        r = float(np.max(np.abs(F.reshape(-1)[self.supports.free])))
        return r if math.isfinite(r) else math.inf

    def _fnorm(self, F) -> float:
        """``|F|_2`` over the free degrees of freedom, inf where not finite."""
        n = float(np.linalg.norm(F.reshape(-1) * self.supports.free))
        return n if math.isfinite(n) else math.inf

    def solve(self, ta=None, u0: np.ndarray | None = None, tol: float | None = None, *,
              stages: int = 1, stage_tol: float = 1e-2, callback=None, nested: bool = False) -> SolveInfo:
        """Static equilibrium under ``ta``; the solution is left in :attr:`u`.

        Parameters
        ----------
        ta : array or field, optional
            Node-indexed ``Ta`` ``(nx, ny, nz)`` or cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)``
            (needed with ``active``).
        u0 : ndarray (nx, ny, nz, 3), optional
            Start (m); default: the previous solution (warm start), the reference on the first solve;
            after two solves, the linear extrapolation ``2 u_n - u_n-1`` of the last two solutions
            when its residual is the smaller (frames of a smoothly varying tension).
        tol : float, optional
            Overrides the solver's ``tol`` for this solve.
        stages : int
            Load steps: the equilibria under ``ta * s`` for ``s = 1/stages, 2/stages, ..., 1``, each
            from the last (a continuation in the load), the intermediate ones to ``stage_tol`` only.
            For a start from rest under a strong tension: Newton's steps then stay in their basin
            (measured on the slab at 3a under a scroll of Ta 0.1: 13 tangent builds and 46 steps from
            rest in one stage, 5 and 38 in four; the 40^3 cube took 2 builds either way).
        stage_tol : float
            Tolerance of the intermediate load steps (the last one takes ``tol``).
        callback : callable, optional
            ``callback(step, residual)`` before every step (the steps done so far, counted over all
            stages, and the relative residual reached): a progress line's and an interrupt's point
            inside a long solve. An exception it raises ends the solve (the solver keeps its last solution).
        nested : bool
            A cold solve (from rest, no ``u0``) of a free whole box of at least :data:`NESTED_MIN_NODES`
            nodes starts from :meth:`coarse_guess`: the ``stages`` then run on the coarse levels, and
            this lattice takes one stage from their interpolated equilibrium.

        Returns
        -------
        SolveInfo
            With ``stages > 1``, the sums over the stages (``residuals`` end with the last stage's).

        Raises
        ------
        ConvergenceError
            When the residual is still above ``tol`` after ``max_newton`` Newton steps
            (``reuse_tangent=False``) or ``max_steps`` steps with kept tangents.
        """
        if not (isinstance(stages, int) and stages >= 1):
            raise ConfigError(f"stages must be an integer >= 1, got {stages!r}")
        if not (isinstance(stage_tol, (int, float)) and stage_tol > 0):
            raise ConfigError(f"stage_tol must be > 0, got {stage_tol!r}")
        if nested and u0 is None and self.at_rest and self.nests:
            t0 = time.perf_counter()
            tabar = self.tension(ta)
            info = self._solve(tabar, self.coarse_guess(tabar, stages, float(stage_tol), callback), tol,
                               callback, 0)
            return replace(info, time_s=time.perf_counter() - t0)   # the coarse levels' too
        if stages > 1:
            return self._solve_stages(ta, u0, tol, stages, float(stage_tol), callback)
        return self._solve(self.tension(ta), u0, tol, callback, 0)

    @property
    def nests(self) -> bool:
        """Whether a ``nested`` cold solve starts on the coarser box: a free whole box (no mask, fiber
        field or clamps) of at least :attr:`nested_min_nodes` nodes and 5 through its thinnest side."""
        g = self.geometry
        return (self.active and not (g.masked or g.cube_fibers or self.clamp)
                and self.n_nodes >= self.nested_min_nodes and min(self.shape) >= 5)

    def coarse_guess(self, tabar, stages: int = 1, stage_tol: float = 1e-2, callback=None) -> np.ndarray:
        """A start for the cold solve under the cube tension ``tabar``: the equilibrium (to
        :data:`NESTED_TOL`) of the box twice as coarse, of the same material and fibers, under the
        means of ``tabar`` over its cubes (each of 2 x 2 x 2 of these; the coarse box covers this one
        but for at most one cube per axis), interpolated trilinearly to these nodes (extrapolated
        linearly beyond the coarse box). Returns the displacement (m, ``(nx, ny, nz, 3)``). The coarse solve
        is itself ``nested`` and takes the ``stages``; it uses a Taichi twin for its forces where this
        solver has one."""
        from scipy.ndimage import map_coordinates

        P = self.params
        shape = coarse_shape(self.shape, 2)
        nc = [n - 1 for n in shape]
        tc = np.asarray(tabar, np.float64)[:2 * nc[0], :2 * nc[1], :2 * nc[2]]
        tc = tc.reshape(nc[0], 2, nc[1], 2, nc[2], 2).mean(axis=(1, 3, 5))
        lp = LatticeParams.from_moduli(P.E, P.eta, P.rho, 2 * P.a, P.p_bar, active_rule=P.active_rule,
                                       ta_max=P.ta_max)
        coarse = QuasiStatic(lp, shape, self.fibers, penalty=self.penalty, active=True, tol=NESTED_TOL,
                             linear_solver="auto" if self.linear_solver == "mg" else self.linear_solver)
        coarse.nested_min_nodes = self.nested_min_nodes
        if self._twin is not None:
            coarse.use_lattice_forces(TaichiTwin.lattice_for(coarse.geometry, penalty=self.penalty,
                                                             active=True))
        info = coarse.solve(tc, tol=NESTED_TOL, stages=stages, stage_tol=max(stage_tol, NESTED_TOL),
                            callback=callback, nested=True)
        log.info("quasi-static cold start: the equilibrium of the %s box at %.3g mm (%d steps, %.1f s) "
                 "starts the %s one", "x".join(map(str, shape)), 2e3 * P.a, info.steps, info.time_s,
                 "x".join(map(str, self.shape)))
        # one layer extrapolated linearly beyond each high face: the fine nodes past the coarse box (at
        # most half a coarse cube) keep the coarse box's bending there, where the nearest value would
        # shear the whole layer (on a bent plate a force far above the others)
        uc = coarse.u
        for ax in range(3):
            hi = np.take(uc, [-1], axis=ax)
            uc = np.concatenate([uc, 2.0 * hi - np.take(uc, [-2], axis=ax)], axis=ax)
        grid = np.meshgrid(*[np.arange(n) / 2.0 for n in self.shape], indexing="ij")
        u = np.stack([map_coordinates(uc[..., k], grid, order=1, mode="nearest") for k in range(3)], axis=-1)
        return self.supports.apply(u)

    def _solve_stages(self, ta, u0, tol, stages, stage_tol, callback) -> SolveInfo:
        """:meth:`solve` along the load path ``ta * k / stages`` (the continuation of ``stages``)."""
        t0 = time.perf_counter()
        tol = self.tol if tol is None else float(tol)
        tabar = self.tension(ta)
        infos = []
        for k in range(1, stages + 1):
            last = k == stages
            # each stage from the last one's solution (no extrapolation across a change of load)
            start = u0 if k == 1 else self.u
            info = self._solve(tabar * (k / stages), start, tol if last else max(tol, stage_tol),
                               callback, sum(i.steps for i in infos))
            infos.append(info)
            log.debug("load step %d/%d: %d steps, %d tangents, residual %.2e", k, stages, info.steps,
                      info.tangent_builds, info.residual)
        end = infos[-1]
        return SolveInfo(True, end.residual, end.force_scale, sum(i.steps for i in infos),
                         [k for i in infos for k in i.krylov_iterations], end.residuals,
                         sum(i.amg_setups for i in infos), time.perf_counter() - t0,
                         sum(i.tangent_builds for i in infos), sum(i.force_evals for i in infos))

    def _solve(self, tabar, u0, tol, callback, step0: int) -> SolveInfo:
        """One equilibrium solve under the cube-indexed ``tabar`` (:meth:`solve`, one stage)."""
        t0 = time.perf_counter()
        tol = self.tol if tol is None else float(tol)
        u = np.array(self.u if u0 is None else u0, np.float64)
        if u.shape != self.shape + (3,) or not np.all(np.isfinite(u)):
            raise ConfigError(f"u0 must be finite with shape {self.shape + (3,)}, got {u.shape}")
        u = self.supports.apply(u)
        scale = self.force_scale(tabar)
        X = self.reference_positions()
        if scale == 0.0:                    # no load: the reference is the equilibrium
            self._u_prev = self.u
            self.u = self.supports.apply(np.zeros(self.shape + (3,)))
            return SolveInfo(True, 0.0, 0.0, 0, [], [0.0], 0, time.perf_counter() - t0)
        F = self.evaluate(u, tabar)
        nforce = 1
        if u0 is None and self._u_prev is not None:
            u_ex = self.supports.apply(2.0 * self.u - self._u_prev)
            F_ex = self.evaluate(u_ex, tabar)
            nforce += 1
            if self.residual(F_ex) < self.residual(F):
                u, F = u_ex, F_ex
        r = self.residual(F) / scale
        residuals, kits, setups, builds = [r], [], 0, 0
        it = 0
        newton = not self.reuse_tangent
        if self.kept.pending is not None:
            setups += self.kept.restore()
        rebuild = newton or self.kept.op is None or self.kept.cost["stale"]
        hist_u, hist_g = [], []             # Anderson: the last steps and preconditioned residuals
        g_prev = None
        since_build = 0 if rebuild else 1   # steps with the tangent; 0: it was built at this u
        limit = self.max_newton if newton else self.max_steps
        while r > tol and it < limit:
            if callback is not None:
                callback(step0 + it, r)
            if rebuild:
                n_built, F_built = self.kept.build(u, tabar, X)
                setups += n_built
                if F_built is not None:          # (the multigrid's: F is already the force at u)
                    F = F_built
                builds += 1
                rebuild, since_build = False, 0
                hist_u, hist_g, g_prev = [], [], None
            b = F.reshape(-1) * self.supports.free
            first = since_build == 0         # a Newton step: the tangent was built at this u
            eta = min(0.1, max(0.1 * r, 0.1 * tol / r)) if (newton or first) else self.chord_eta
            g, nk, s2 = self.kept.solve(b, eta, X + u, first, newton or first, F=F)
            setups += s2
            kits.append(nk)
            it += 1
            since_build += 1
            if newton:
                # backtracking on |F|_2 (a full step whenever it lowers the residual), forces only
                du = g.reshape(u.shape)
                n0 = np.linalg.norm(b)
                step = 1.0
                for _ in range(8):
                    u_try = u + step * du
                    F_try = self.evaluate(u_try, tabar)
                    nforce += 1
                    if self._fnorm(F_try) < n0 or step < 0.01:
                        break
                    step *= 0.5
                u, F = u_try, F_try
                r = self.residual(F) / scale
                residuals.append(r)
                rebuild = True
                log.debug("newton step %d: residual %.3e (krylov %d, step %g)", it, r, nk, step)
                continue
            # chord step g = K_kept^-1 F, accelerated by Anderson mixing over the last steps: the error
            # modes the kept tangent gets wrong (the soft bending modes, whose stiffness the active
            # tension's geometric stiffness changes most) are few, and Anderson removes them as GMRES would
            if g_prev is not None:
                hist_g.append(g - g_prev)
                if len(hist_g) > self.anderson:
                    hist_u.pop(0)
                    hist_g.pop(0)
            g_prev = g
            d = g
            if hist_g:
                G = np.stack(hist_g, axis=1)
                gamma = np.linalg.lstsq(G, g, rcond=None)[0]
                d = g - (np.stack(hist_u, axis=1) + G) @ gamma
            u_try = u + d.reshape(u.shape)
            F_try = self.evaluate(u_try, tabar)
            nforce += 1
            if first:
                # a Newton step far from the solution (cold start) may overshoot: backtrack on |F|_2
                n0, step = np.linalg.norm(b), 1.0
                while self._fnorm(F_try) >= n0 and step > 0.01:
                    step *= 0.5
                    d = 0.5 * d
                    u_try = u + d.reshape(u.shape)
                    F_try = self.evaluate(u_try, tabar)
                    nforce += 1
            r_try = self.residual(F_try) / scale
            if first and not math.isfinite(r_try):
                raise ConvergenceError(
                    f"quasi-static solve: no step from a residual of {r:.3e} of the force scale "
                    f"{scale:.3e} N keeps the lattice's forces finite (a cube inverts: the tension is "
                    "beyond what the lattice can carry)")
            # progress is judged on |F|_2, the norm Anderson's least squares works in (the largest
            # force, which decides convergence, may stall for a step while the rest still falls)
            worse = not first and self._fnorm(F_try) >= np.linalg.norm(b)
            if worse and hist_g:
                # Anderson's step did not lower the residual: restart the history (a plain chord step)
                residuals.append(r)
                hist_u, hist_g, g_prev = [], [], None
                log.debug("chord step %d rejected (residual %.3e -> %.3e): history reset", it, r, r_try)
                continue
            if worse or since_build > self.max_chord:
                # no progress (or too many steps) with the kept tangent: rebuild it at the better state
                rebuild = True
                log.debug("chord step %d (residual %.3e -> %.3e): new tangent", it, r, r_try)
                if worse:
                    residuals.append(r)
                    continue
            hist_u.append(d)
            u, F, r = u_try, F_try, r_try
            residuals.append(r)
            log.debug("chord step %d: residual %.3e (krylov %d, history %d)", it, r, nk, len(hist_g))
        elapsed = time.perf_counter() - t0
        if r > tol:
            raise ConvergenceError(
                f"quasi-static solve did not converge in {it} {'Newton' if newton else 'chord'} steps "
                f"({builds} tangents built): largest free force "
                f"{r * scale:.3e} N = {r:.3e} of the force scale {scale:.3e} N, {r / tol:.3g} times the "
                f"tolerance {tol:g}")
        if not self.clamp:
            u = remove_rigid(u, X, self.mass)
            if self.supports.frozen is not None:
                u[self.supports.frozen] = 0.0
        if not newton and it:
            self.kept.charge(since_build, self.rebuild_steps)
        self._u_prev = self.u if u0 is None else None
        self.u = u
        return SolveInfo(True, r, scale, it, kits, residuals, setups, elapsed, builds, nforce)

    @property
    def at_rest(self) -> bool:
        """Whether the solver's state is the reference (no solve yet, or every one at zero load): a
        solve from here is a cold start."""
        return not np.any(self.u)

    def state_dict(self) -> dict:
        """What the next solves depend on: the last two solutions (warm start, extrapolation), where
        the kept operator and the AMG hierarchy were built, and the rebuild rule's counters. Loaded
        into a solver of the same parameters (:meth:`load_state_dict`), the operators are rebuilt at
        the same states, so the solves continue bit for bit."""
        def cp(at):
            return None if at is None else [np.array(a, copy=True) if a is not None else None for a in at]
        return {"u": self.u.copy(), "u_prev": None if self._u_prev is None else self._u_prev.copy(),
                "built_at": cp(self.kept.built_at), "ml_at": cp(self.kept.ml_at), "op_cost": dict(self.kept.cost)}

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict`; the operators are rebuilt at their states at the next solve."""
        self.u = np.array(d["u"], np.float64)
        self._u_prev = None if d.get("u_prev") is None else np.array(d["u_prev"], np.float64)
        if "op_cost" not in d:           # a checkpoint of an earlier version: warm start only
            return
        tup = lambda at: None if at is None else tuple(at)   # noqa: E731
        self.kept.load(tup(d["built_at"]), tup(d["ml_at"]), d["op_cost"])

    def reactions(self, ta=None, u: np.ndarray | None = None) -> np.ndarray:
        """Forces (N) the supports exert on the constrained dofs at ``u`` (default: the solution),
        ``(nx, ny, nz, 3)``, zero elsewhere: minus the internal force there."""
        F = self.forces(self.u if u is None else u, ta)
        return np.where(self.constrained, -F, 0.0)

    # -- free vibration (emtaichi.mechanics.vibration) -----------------------------------------------
    def modes(self, n: int = 8, rtol: float = 1e-8, eig_tol: float = 1e-6, inverse: str = "amg") -> dict:
        """Lowest ``n`` elastic free-vibration modes at the reference configuration, with their
        Kelvin-Voigt damping: :func:`emtaichi.mechanics.vibration.modes` of this solver."""
        from emtaichi.mechanics.vibration import modes

        return modes(self, n, rtol, eig_tol, inverse)

    def static_response(self, f: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
        """Linear static displacement (m) at the reference under the self-equilibrated force ``f``:
        :func:`emtaichi.mechanics.vibration.static_response` of this solver."""
        from emtaichi.mechanics.vibration import static_response

        return static_response(self, f, rtol)

    def harmonic_error(self, ta_cos, ta_sin, freq_hz: float, modes: dict) -> dict:
        """How far from quasi-static a tension pattern rotating at ``freq_hz`` drives the lattice:
        :func:`emtaichi.mechanics.vibration.harmonic_error` of this solver and its :meth:`modes`."""
        from emtaichi.mechanics.vibration import harmonic_error

        return harmonic_error(self, ta_cos, ta_sin, freq_hz, modes)
