"""Quasi-static mechanics of the mass-spring lattice: static equilibrium by Newton-Krylov with AMG.

The coupling of excitation to mechanics is one-way, so the strain at an output frame can be computed as
the static equilibrium of :class:`emtaichi.mechanics.lattice.Lattice` under that frame's tension, skipping the
dynamic substeps in between. :class:`QuasiStatic` finds ``F_int(u; Ta) = 0`` for the lattice's exact
internal forces (the model of :mod:`emtaichi.mechanics.lattice`: springs ``k/4``, ``k/2`` per cube, the
volumetric penalty on the 4 body diagonals with the exact trilinear volume, the active fiber pair of
magnitude ``Ta_bar E a^2 fiber_scale`` between the two material points with bilinear corner weights;
dampers and drag do not act at rest). The outer iteration and the reference linear solvers (sparse LU,
pyamg) are numpy/scipy; with ``linear_solver="mg"`` (the default above 20 000 unknowns once ``ti.init``
has run) the tangent is never assembled in numpy: :class:`~emtaichi.mechanics.multigrid.LatticeMultigrid` reads it
off the exact Jacobian-vector product of an f64 Taichi twin of the lattice and solves with it in Taichi
(see that module), and the twin evaluates the residual forces.

Method
------
Newton's method on ``F(u) = 0`` with the assembled tangent stiffness ``K = -dF/du`` (exact, including
the geometric stiffness of springs, penalty and active pairs). Each step solves ``K du = F`` with a Krylov
method preconditioned by pyamg smoothed aggregation (the 6 rigid-body modes at the current positions as
near-null space, nodal 3x3 blocks). The Krylov method follows the tangent's symmetry:

- springs: ``K_s = k_s [(1 - L/l) I + (L/l) n n^T]`` per pair, symmetric;
- active pair (a fixed force ``T`` along the current chord ``d``, the gradient of ``T |d|``):
  ``K_nm = w_n w_m (T / |d|)(I - d d^T / |d|^2)``, symmetric positive semi-definite (a taut string);
- penalty: ``K_nm = (sqrt 3 p / 4 a) rho_n (dV/dx_m)^T - f_v G_n (delta_nm - delta_opp(n),m)`` with
  ``rho_n`` the unit body diagonal at corner ``n``: the rank-one part pairs ``rho_n`` with ``dV/dx_m``,
  which are parallel only in the undeformed cube, so the tangent is *not* symmetric at finite strain
  (the seed's penalty force has no potential there).

By default (``reuse_tangent``) the tangent, factorised by a sparse LU on small lattices or given an AMG
hierarchy on large ones, is kept across steps and solves: each step is a chord step ``K_kept^-1 F(u)`` on
the true residual, accelerated by Anderson mixing, and the tangent is rebuilt only when a step makes no
progress or when the extra steps it costs have added up to its build time; the first step after a build
is an inexact Newton step. ``reuse_tangent=False`` is Newton's method as described next.

Hence GMRES (restarted) when the penalty is on, CG when it is off (then ``K`` is symmetric, positive
definite on the constrained space away from buckling). The AMG hierarchy is built from the symmetric
part ``(K + K^T) / 2`` and reused, across Newton steps and across solves (frames), while the relative
Frobenius change of the tangent stays below ``amg_reuse_tol``, or rebuilt when a Krylov solve with the
old one fails. The Krylov tolerance follows the residual (``eta_k = max(r_k, tol / r_k) / 10``, capped at
0.1), which keeps Newton's quadratic convergence. A backtracking line search on ``|F|_2`` guards the
first steps of a cold start. A solve starts from the previous solution or, after two solves, from the
linear extrapolation ``2 u_n - u_n-1`` when its residual is the smaller (successive frames).

Rigid modes and boundaries
--------------------------
Free boundaries: the tangent is singular along the 6 rigid-body modes. They are removed by pinning 6
degrees of freedom in a 3-2-1 pattern (all of the centre node A; across the line of a node B on A's x
line; out of the plane of a node C on A's y line), a statically determinate support that any deformed
shape can meet by a rigid motion (pins that a deformation cannot meet, such as two components of a
corner, force a finite rotation and slow Newton down several-fold): internal forces have zero resultant and
moment, so at equilibrium the pins carry no reaction (tested). After convergence the rigid motion is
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

Assembly
--------
Structured: the tangent's nonzero pattern is the 27-point nodal stencil, stored as a block array
``(nx, ny, nz, 27, 3, 3)`` filled by slice additions (9 spring directions with their cube multiplicities,
64 corner pairs of the per-cube penalty and active terms), then compressed to a BSR matrix (blocksize 3)
whose column order is the stencil order. No Python loop runs per cube or per node.

Free vibration
--------------
:meth:`QuasiStatic.modes` computes the lowest eigenpairs of ``K phi = omega^2 M phi`` (lumped masses) at
the reference configuration by ``scipy.sparse.linalg.eigsh`` in shift-invert mode, the inverse applied by
AMG-preconditioned CG with the rigid modes projected out, and each mode's Kelvin-Voigt damping rate
``gamma = phi^T C phi / phi^T M phi`` (``C`` the springs' pattern with ``c`` for ``k``; the penalty has no
damper). :meth:`QuasiStatic.harmonic_error` turns the modes into the error of the quasi-static
approximation for a tension pattern rotating at a given frequency (a scroll wave's first harmonic).
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import FACES, LatticeParams, corner_weight_diff, fiber_layers
from emtaichi.mechanics.supports import choose_pins, rigid_modes

log = logging.getLogger(__name__)

__all__ = ["QuasiStatic", "SolveInfo", "ConvergenceError", "coarse_shape"]

_CORNERS = list(itertools.product((0, 1), repeat=3))
#: the 27-point stencil, lexicographic (this is also the BSR column order of every block row)
_STENCIL = list(itertools.product((-1, 0, 1), repeat=3))
_SIDX = {o: n for n, o in enumerate(_STENCIL)}
_CENTRE = _SIDX[(0, 0, 0)]
#: the 9 spring directions (each node pair once) with their per-cube share of k
_SPRINGS = [((1, 0, 0), 0.25), ((0, 1, 0), 0.25), ((0, 0, 1), 0.25),
            ((1, 1, 0), 0.5), ((1, -1, 0), 0.5), ((1, 0, 1), 0.5), ((1, 0, -1), 0.5),
            ((0, 1, 1), 0.5), ((0, 1, -1), 0.5)]

# point Gauss-Seidel, one forward sweep before and one backward after (a symmetric V-cycle): pyamg's
# block smoothers rebuild their 3x3 inverses at every call (a V-cycle 6x slower at 40^3), and the
# candidate improvement sweeps cost more than the rest of the setup
# coarse_solver: the default "pinv" forms a dense pseudo-inverse of the coarsest level at the first
# V-cycle; with 6 rigid modes per aggregate that level keeps thousands of unknowns (2058 for 21^3 nodes),
# and its SVD took 30 to 100 s; a sparse LU of it takes well under a second.
_AMG_OPTS = dict(symmetry="hermitian", max_coarse=500, improve_candidates=None, coarse_solver="splu",
                 presmoother=("gauss_seidel", {"sweep": "forward"}),
                 postsmoother=("gauss_seidel", {"sweep": "backward"}))


def _taichi_ready() -> bool:
    """Whether ``ti.init`` has run in this process (the multigrid needs a Taichi runtime)."""
    import sys

    ti = sys.modules.get("taichi")
    if ti is None:
        return False
    try:
        return ti.lang.impl.get_runtime().prog is not None
    except Exception:  # an API change: treat as not initialised (the numpy paths still work)
        return False


class ConvergenceError(RuntimeError):
    """A quasi-static solve did not reach its tolerance (the message says by how much)."""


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
    newton_iterations : int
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
    newton_iterations: int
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
        Precision of the multigrid's stencils and V-cycles (its solves only propose steps: the residual
        is always the f64 force).
    mg_degree : int
        Chebyshev degree of the multigrid's smoothing sweeps (4: the best contraction per unit of
        work measured, docs/quasistatic.md).
    mg_cycles : int
        V-cycles per chord step with the multigrid (1: Anderson mixing over single cycles converged in
        as many steps as 2 cycles per step took, at half the cost).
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
                 rebuild_steps: int = 20) -> None:
        shape = tuple(int(s) for s in shape)
        if len(shape) != 3 or min(shape) < 2:
            raise ConfigError(f"shape must be three node counts >= 2, got {shape}")
        clamp = dict(clamp or {})
        for face, comps in clamp.items():
            if face not in FACES:
                raise ConfigError(f"clamp face must be one of {', '.join(FACES)}, got {face!r}")
            if not comps or any(ch not in "xyz" for ch in comps):
                raise ConfigError(f"clamp components of {face} must be letters of 'xyz', got {comps!r}")
        if not (isinstance(tol, (int, float)) and 0 < tol < 1):
            raise ConfigError(f"tol must be in (0, 1), got {tol!r}")
        if not (isinstance(max_newton, int) and max_newton >= 1):
            raise ConfigError(f"max_newton must be an integer >= 1, got {max_newton!r}")
        if not (isinstance(amg_reuse_tol, (int, float)) and amg_reuse_tol >= 0):
            raise ConfigError(f"amg_reuse_tol must be >= 0, got {amg_reuse_tol!r}")
        if krylov not in ("auto", "gmres", "cg"):
            raise ConfigError(f"krylov must be one of auto, gmres, cg, got {krylov!r}")
        if linear_solver not in ("auto", "mg", "lu", "amg"):
            raise ConfigError(f"linear_solver must be one of auto, mg, lu, amg, got {linear_solver!r}")
        if mg_precision not in ("f32", "f64"):
            raise ConfigError(f"mg_precision must be one of f32, f64, got {mg_precision!r}")
        if not (isinstance(mg_degree, int) and mg_degree >= 1):
            raise ConfigError(f"mg_degree must be an integer >= 1, got {mg_degree!r}")
        if linear_solver == "mg" and not _taichi_ready():
            raise ConfigError("linear_solver mg runs in Taichi: call ti.init first (or choose lu, amg)")
        if not (isinstance(mg_coarse_dofs, int) and mg_coarse_dofs >= 3):
            raise ConfigError(f"mg_coarse_dofs must be an integer >= 3, got {mg_coarse_dofs!r}")
        if not (isinstance(mg_cycles, int) and mg_cycles >= 1):
            raise ConfigError(f"mg_cycles must be an integer >= 1, got {mg_cycles!r}")
        self.mg_precision = mg_precision
        self.mg_cycles = mg_cycles
        self.mg_degree = mg_degree
        self.mg_coarse_dofs = mg_coarse_dofs
        if not (isinstance(lu_max_dofs, int) and lu_max_dofs >= 0):
            raise ConfigError(f"lu_max_dofs must be an integer >= 0, got {lu_max_dofs!r}")
        if not (isinstance(anderson, int) and anderson >= 0):
            raise ConfigError(f"anderson must be an integer >= 0, got {anderson!r}")
        if not (isinstance(max_chord, int) and max_chord >= 1):
            raise ConfigError(f"max_chord must be an integer >= 1, got {max_chord!r}")
        if not (isinstance(chord_eta, (int, float)) and 0 < chord_eta < 1):
            raise ConfigError(f"chord_eta must be in (0, 1), got {chord_eta!r}")
        if lu_precision not in ("f32", "f64"):
            raise ConfigError(f"lu_precision must be one of f32, f64, got {lu_precision!r}")
        self.lu_precision = lu_precision
        if not (isinstance(chord_cycles, int) and chord_cycles >= 0):
            raise ConfigError(f"chord_cycles must be an integer >= 0, got {chord_cycles!r}")
        self.chord_cycles = chord_cycles
        if not (isinstance(rebuild_steps, int) and rebuild_steps >= 1):
            raise ConfigError(f"rebuild_steps must be an integer >= 1, got {rebuild_steps!r}")
        self.rebuild_steps = rebuild_steps
        self._force_fn = None
        self.params = params
        self.shape = shape
        self.fibers = fibers
        self.penalty = bool(penalty)
        self.active = bool(active)
        self.clamp = clamp
        self.tol = float(tol)
        self.max_newton = int(max_newton)
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ConfigError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        self.max_steps = int(max_steps)
        self.amg_reuse_tol = float(amg_reuse_tol)
        self.krylov = ("gmres" if self.penalty else "cg") if krylov == "auto" else krylov
        self.krylov_maxiter = int(krylov_maxiter)
        self.reuse_tangent = bool(reuse_tangent)
        self.anderson = int(anderson)
        self.max_chord = int(max_chord)
        self.chord_eta = float(chord_eta)
        nx, ny, nz = shape
        self.cshape = (nx - 1, ny - 1, nz - 1)
        self.n_nodes = nx * ny * nz
        self.ndof = 3 * self.n_nodes
        #: ``lu``: sparse LU of the tangent (exact solves; small lattices), ``amg``: GMRES/CG with AMG
        if linear_solver == "auto":
            if self.ndof > mg_coarse_dofs and _taichi_ready():
                linear_solver = "mg"
            else:
                linear_solver = "lu" if self.ndof <= lu_max_dofs else "amg"
        self.linear_solver = linear_solver
        self._mg = None           # the multigrid (linear_solver mg), built on first use
        self._twin = None         # (f64 Taichi lattice, its cube tension field) for forces and the tangent
        if self.active:
            _, xi, scale = fiber_layers(fibers, nz, params.active_rule)
            self.fiber_xi = xi
            self.fiber_scale = scale
            self.fiber_w = corner_weight_diff(xi)
        cnt = [((np.arange(n) >= 1).astype(float) + (np.arange(n) <= n - 2)) for n in shape]
        self._cnt = cnt
        #: node masses (kg): rho a^3 times the number of adjacent cubes over 8, as the Lattice's
        self.mass = (params.rho * params.a ** 3 / 8.0 * cnt[0][:, None, None] * cnt[1][None, :, None]
                     * cnt[2][None, None, :])
        self._build_pattern()
        self._bc = {f: np.zeros(3) for f in clamp}
        self._clamped = np.zeros(shape + (3,), bool)
        for face, comps in clamp.items():
            for ch in comps:
                self._clamped[self._face_slice(face) + ("xyz".index(ch),)] = True
        self._pins = self._choose_pins()
        self.constrained = self._clamped.copy()
        for dof in self._pins:
            self.constrained.reshape(-1)[dof] = True
        self._free = ~self.constrained.reshape(-1)
        self.u = np.zeros(shape + (3,))
        self._u_prev = None
        self._ml = None
        self._ml_data = None
        self._op = None          # the tangent last built: (Kc, LU or None), reused across solves
        # ski rental: the kept tangent is rebuilt once the steps it costs beyond those of its first
        # solve add up to rebuild_steps
        self._op_cost = {"base_steps": None, "excess_steps": 0, "stale": False}
        # where the kept operator (and the AMG hierarchy) were built: (u, tabar), for state_dict
        self._built_at = None
        self._ml_at = None
        self._restore = None     # (built_at, ml_at) of a loaded state, rebuilt at the next solve
        log.debug("quasistatic %s: penalty=%s active=%s clamp=%s pins=%s krylov=%s", shape,
                  penalty, active, clamp, self._pins, self.krylov)

    @classmethod
    def from_lattice(cls, lattice, **kw) -> "QuasiStatic":
        """The quasi-static solver of a :class:`~emtaichi.mechanics.lattice.Lattice` (its params, shape, fibers,
        penalty, active and clamp switches; dampers and drag do not act at rest)."""
        return cls(lattice.params, lattice.shape, lattice.fibers, penalty=lattice.penalty,
                   active=lattice.active, clamp=lattice.clamp, **kw)

    def use_lattice_forces(self, lattice) -> None:
        """Evaluate the forces of every residual with a Taichi :class:`~emtaichi.mechanics.lattice.Lattice` (the
        same model, one parallel pass instead of numpy's temporaries: 20x faster at 21^3 nodes); the
        tangent stays numpy. The lattice must be this one's twin in f64 with cube-indexed tension
        (its forces equal the numpy ones to round-off, tests/test_quasistatic.py); its state is
        overwritten at each evaluation (``u`` set, ``v`` zero). ``None`` goes back to numpy."""
        if lattice is None:
            self._force_fn = None
            self._twin = None
            self._mg = None
            return
        import taichi as ti

        bad = [name for name, ok in (
            ("shape", tuple(lattice.shape) == self.shape), ("precision f64", lattice.precision == "f64"),
            ("cube_tension", lattice.cube_tension or not self.active), ("penalty", lattice.penalty == self.penalty),
            ("active", lattice.active == self.active), ("params", lattice.params == self.params),
            ("no clamp", not self.clamp and not lattice.clamp)) if not ok]
        if bad:
            raise ConfigError(f"lattice for the quasi-static forces must match the solver in "
                              f"{', '.join(bad)}")
        ta_f = ti.field(ti.f64, shape=self.cshape) if self.active else None
        mass = self.mass[..., None]
        zero = np.zeros(self.shape + (3,))

        def forces(u, tabar):
            if ta_f is not None:
                ta_f.from_numpy(np.ascontiguousarray(tabar, np.float64))
            lattice.u.from_numpy(u)
            lattice.v.from_numpy(zero)
            lattice.prime(ta_f)
            return lattice.acc.to_numpy() * mass

        self._force_fn = forces
        self._twin = (lattice, ta_f)

    # -- structure ----------------------------------------------------------------------------------
    def _face_slice(self, face):
        axis, side = FACES[face]
        sl = [slice(None)] * 3
        sl[axis] = 0 if side == 0 else self.shape[axis] - 1
        return tuple(sl)

    def _pair_slices(self, o):
        """Slices of the nodes ``i`` and ``j = i + o`` over all pairs that exist."""
        si = tuple(slice(max(0, -d), n - max(0, d)) for d, n in zip(o, self.shape))
        sj = tuple(slice(max(0, -d) + d, n - max(0, d) + d) for d, n in zip(o, self.shape))
        return si, sj

    def _build_pattern(self):
        """BSR pattern of the 27-point stencil, the transpose permutation, and spring multiplicities."""
        nx, ny, nz = self.shape
        idx = np.arange(self.n_nodes).reshape(self.shape)
        valid = np.zeros(self.shape + (27,), bool)
        cols = np.zeros(self.shape + (27,), np.int64)
        for n, o in enumerate(_STENCIL):
            si, sj = self._pair_slices(o)
            valid[si + (n,)] = True
            cols[si + (n,)] = idx[sj]
        self._valid = valid.reshape(-1)
        self._indices = cols.reshape(-1)[self._valid].astype(np.int32)
        self._indptr = np.concatenate([[0], np.cumsum(valid.reshape(self.n_nodes, 27).sum(1))]
                                      ).astype(np.int32)
        # position of each block in the compressed data, and of its transpose (block (m, n))
        pos = np.full(self.n_nodes * 27, -1, np.int64)
        pos[self._valid] = np.arange(self._valid.sum())
        pos = pos.reshape(self.shape + (27,))
        tperm = np.zeros(self.shape + (27,), np.int64)
        for n, o in enumerate(_STENCIL):
            si, sj = self._pair_slices(o)
            tperm[si + (n,)] = pos[sj + (_SIDX[tuple(-d for d in o)],)]
        self._tperm = tperm.reshape(-1)[self._valid]
        self._rownode = np.repeat(np.arange(self.n_nodes), np.diff(self._indptr))
        self._diagpos = pos[..., _CENTRE].reshape(-1)
        self._mult = {}
        for o, share in _SPRINGS:
            si, _ = self._pair_slices(o)
            m = np.ones(tuple(s.stop - s.start for s in si))
            for d in range(3):
                if o[d] == 0:
                    m = m * self._cnt[d][si[d]].reshape([-1 if e == d else 1 for e in range(3)])
            self._mult[o] = share * m

    def _rigid_modes(self, x: np.ndarray) -> np.ndarray:
        """The 6 rigid-body modes (translations, rotations about the centroid) at positions ``x``,
        ``(ndof, 6)``."""
        return rigid_modes(x)

    def _choose_pins(self) -> list:
        """Degrees of freedom to pin so that, with the clamps, no rigid mode is left free (a 3-2-1
        support, :func:`emtaichi.mechanics.supports.choose_pins`)."""
        pins, self._rigid_basis = choose_pins(self.reference_positions(), self._clamped, self.clamp)
        return pins

    # -- public helpers -----------------------------------------------------------------------------
    def reference_positions(self) -> np.ndarray:
        """Reference node positions ``(nx, ny, nz, 3)``, m."""
        g = np.meshgrid(*[np.arange(n) * self.params.a for n in self.shape], indexing="ij")
        return np.stack(g, axis=-1)

    def set_boundary(self, face: str, u0=(0.0, 0.0, 0.0)) -> None:
        """Prescribed displacement ``u0`` (m) on a clamped face (only its clamped components are used)."""
        if face not in self.clamp:
            raise ConfigError(f"face {face!r} is not clamped; clamped faces: {', '.join(self.clamp) or 'none'}")
        u0 = np.asarray(u0, float)
        if u0.shape != (3,) or not np.all(np.isfinite(u0)):
            raise ConfigError(f"u0 of face {face} must be 3 finite numbers (m), got {u0!r}")
        self._bc[face] = u0

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the reference configuration)."""
        self.u = np.zeros(self.shape + (3,))
        self._u_prev = None

    def tension(self, ta) -> np.ndarray:
        """Cube-indexed ``Ta_bar`` ``(nx-1, ny-1, nz-1)`` from a node-indexed ``Ta`` (mean of 8 corners)
        or a cube-indexed ``Ta_bar`` (returned as is)."""
        if not self.active:
            if ta is not None:
                raise ConfigError("Ta given to a quasi-static lattice built with active=False")
            return None
        if ta is None:
            raise ConfigError("an active lattice needs the tension Ta (node- or cube-indexed)")
        if hasattr(ta, "to_numpy"):
            ta = ta.to_numpy()
        ta = np.asarray(ta, np.float64)
        if ta.shape == self.shape:
            tab = sum(ta[tuple(slice(s, n - 1 + s) for s, n in zip(c, self.shape))]
                      for c in _CORNERS) / 8.0
        elif ta.shape == self.cshape:
            tab = ta
        else:
            raise ConfigError(f"Ta must be node-indexed {self.shape} or cube-indexed {self.cshape}, "
                              f"got {ta.shape}")
        if not np.all(np.isfinite(tab)):
            raise ConfigError("Ta must be finite everywhere")
        return tab

    # -- forces and tangent -------------------------------------------------------------------------
    def _cube_corner(self, arr, s):
        return arr[tuple(slice(si, n - 1 + si) for si, n in zip(s, self.shape))]

    def evaluate(self, u: np.ndarray, tabar=None, tangent: bool = False):
        """Internal forces (N) ``(nx, ny, nz, 3)`` at displacement ``u`` (m) and, with ``tangent``,
        the tangent stiffness ``K = -dF/du`` as a BSR matrix (blocksize 3, unconstrained).

        ``tabar`` is cube-indexed (see :meth:`tension`)."""
        if self._force_fn is not None and not tangent:
            return self._force_fn(np.asarray(u, np.float64), tabar)
        P = self.params
        a = P.a
        u = np.asarray(u, np.float64)
        F = np.zeros(self.shape + (3,))
        B = np.zeros(self.shape + (27, 3, 3)) if tangent else None
        eye = np.eye(3)
        for o, _share in _SPRINGS:
            si, sj = self._pair_slices(o)
            D = np.array(o, float) * a
            L = float(np.linalg.norm(D))
            du = u[sj] - u[si]
            dd = du + D
            l = np.sqrt(np.einsum("...i,...i->...", dd, dd))
            q = 1.0 / (l * (l + L))
            ext = (2.0 * (du @ D) + np.einsum("...i,...i->...", du, du)) * q    # (l - L) / l
            ksm = P.k * self._mult[o]
            fv = (ksm * ext)[..., None] * dd
            F[si] += fv
            F[sj] -= fv
            if tangent:
                S = (ksm * ext)[..., None, None] * eye + (ksm * L / l ** 3)[..., None, None] * (
                    dd[..., :, None] * dd[..., None, :])
                B[si + (_CENTRE,)] += S
                B[sj + (_CENTRE,)] += S
                B[si + (_SIDX[o],)] -= S
                B[sj + (_SIDX[tuple(-d for d in o)],)] -= S
        if not (self.penalty or self.active):
            return (F, self._to_bsr(B)) if tangent else F
        uc = [self._cube_corner(u, s) for s in _CORNERS]
        Fc = [np.zeros(uc[0].shape) for _ in range(8)]
        sig = [np.array([2 * s[0] - 1, 2 * s[1] - 1, 2 * s[2] - 1], float) for s in _CORNERS]
        opp = [_CORNERS.index(tuple(1 - x for x in s)) for s in _CORNERS]
        if self.penalty:
            H = [sum(sg[d] * uu for sg, uu in zip(sig, uc)) * (0.25 / a) for d in range(3)]
            tr = H[0][..., 0] + H[1][..., 1] + H[2][..., 2]
            tr2 = (H[0][..., 0] ** 2 + H[1][..., 1] ** 2 + H[2][..., 2] ** 2
                   + 2.0 * (H[1][..., 0] * H[0][..., 1] + H[2][..., 0] * H[0][..., 2]
                            + H[2][..., 1] * H[1][..., 2]))

            def trip(p_, q_, r_):
                return np.einsum("...i,...i->...", p_, np.cross(q_, r_))

            det = trip(H[0], H[1], H[2])
            j1 = tr + 0.5 * (tr * tr - tr2) + det
            b, c, d = (H[i] + eye[i] for i in range(3))
            e = sum(sg[0] * sg[1] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            f = sum(sg[1] * sg[2] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            g = sum(sg[0] * sg[2] * uu for sg, uu in zip(sig, uc)) * (0.5 / a)
            corr = (trip(b, e, g) + trip(e, c, f) + trip(g, f, d)) / 12.0
            pen = math.sqrt(3.0) / 4.0 * P.p * a * a * (-(j1 + corr))
            rho, rlen = [], []
            for n, s in enumerate(_CORNERS):
                r = sig[n] * a + (uc[n] - uc[opp[n]])          # x_n - x_opp(n)
                rl = np.sqrt(np.einsum("...i,...i->...", r, r))
                rho.append(r / rl[..., None])
                rlen.append(rl)
                Fc[n] += pen[..., None] * rho[n]
            if tangent:
                # dV/dx_n = a^2 sum_v alpha_v(n) dV/dv (dimensionless b..g, V / a^3)
                cr = np.cross
                gb = cr(c, d) + cr(e, g) / 12.0
                gc = cr(d, b) + cr(f, e) / 12.0
                gd = cr(b, c) + cr(g, f) / 12.0
                ge = (cr(g, b) + cr(c, f)) / 12.0
                gf = (cr(d, g) + cr(e, c)) / 12.0
                gg = (cr(b, e) + cr(f, d)) / 12.0
                gV = [a * a * (sg[0] / 4 * gb + sg[1] / 4 * gc + sg[2] / 4 * gd + sg[0] * sg[1] / 2 * ge
                               + sg[1] * sg[2] / 2 * gf + sg[0] * sg[2] / 2 * gg) for sg in sig]
                cpen = math.sqrt(3.0) / 4.0 * P.p / a
                Gp = [(pen / rlen[n])[..., None, None] * (eye - rho[n][..., :, None] * rho[n][..., None, :])
                      for n in range(8)]
        if self.active:
            tab = np.asarray(tabar, np.float64)
            w = self.fiber_w                                # (nz-1, 8)
            xi = self.fiber_xi
            dvec = a * (2.0 * xi - 1.0)[None, None, :, :] + sum(
                w[None, None, :, n, None] * uc[n] for n in range(8))
            T = tab * P.E * a * a * self.fiber_scale[None, None, :]
            dl = np.sqrt(np.einsum("...i,...i->...", dvec, dvec))
            act = (T / dl)[..., None] * dvec
            for n in range(8):
                Fc[n] -= w[None, None, :, n, None] * act
            if tangent:
                dh = dvec / dl[..., None]
                Pact = (T / dl)[..., None, None] * (eye - dh[..., :, None] * dh[..., None, :])
        for n, s in enumerate(_CORNERS):
            F[tuple(slice(si, nn - 1 + si) for si, nn in zip(s, self.shape))] += Fc[n]
        if tangent:
            for n, s in enumerate(_CORNERS):
                sln = tuple(slice(si, nn - 1 + si) for si, nn in zip(s, self.shape))
                for m, t in enumerate(_CORNERS):
                    Kc = 0.0
                    if self.penalty:
                        Kc = cpen * (rho[n][..., :, None] * gV[m][..., None, :])
                        if m == n:
                            Kc = Kc - Gp[n]
                        elif m == opp[n]:
                            Kc = Kc + Gp[n]
                    if self.active:
                        Kc = Kc + (w[:, n] * w[:, m])[None, None, :, None, None] * Pact
                    B[sln + (_SIDX[tuple(tt - ss for tt, ss in zip(t, s))],)] += Kc
            return F, self._to_bsr(B)
        return F

    def _to_bsr(self, B) -> sp.bsr_matrix:
        data = B.reshape(-1, 3, 3)[self._valid]
        return sp.bsr_matrix((data, self._indices, self._indptr), shape=(self.ndof, self.ndof))

    def forces(self, u: np.ndarray, ta=None) -> np.ndarray:
        """Internal forces (N) at displacement ``u`` under the tension ``ta`` (node- or cube-indexed)."""
        return self.evaluate(u, self.tension(ta))

    def damping_matrix(self) -> sp.bsr_matrix:
        """Kelvin-Voigt damping matrix at the reference (the springs' pattern with ``c`` for ``k``)."""
        B = np.zeros(self.shape + (27, 3, 3))
        for o, _share in _SPRINGS:
            si, sj = self._pair_slices(o)
            n = np.array(o, float) / np.linalg.norm(o)
            S = self.params.c * self._mult[o][..., None, None] * np.outer(n, n)
            B[si + (_CENTRE,)] += S
            B[sj + (_CENTRE,)] += S
            B[si + (_SIDX[o],)] -= S
            B[sj + (_SIDX[tuple(-d for d in o)],)] -= S
        return self._to_bsr(B)

    # -- the linear algebra -------------------------------------------------------------------------
    def _constrain(self, K: sp.bsr_matrix) -> sp.bsr_matrix:
        """Zero the rows and columns of constrained dofs, unit-scaled diagonal there."""
        free = self._free.reshape(-1, 3).astype(float)
        data = K.data * free[self._rownode][:, :, None] * free[K.indices][:, None, :]
        dscale = float(np.mean(K.diagonal()))
        con = 1.0 - free
        for r in range(3):
            data[self._diagpos, r, r] += dscale * con[:, r]
        return sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)

    def _amg(self, K: sp.bsr_matrix, x: np.ndarray):
        import pyamg

        data = 0.5 * (K.data + K.data[self._tperm].transpose(0, 2, 1))
        Ks = sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)
        Bn = self._rigid_modes(x)
        Bn[~self._free] = 0.0
        ml = pyamg.smoothed_aggregation_solver(Ks, B=Bn, **_AMG_OPTS)
        log.debug("AMG hierarchy: %s", ml)
        return ml

    def _krylov(self, K, b, M, rtol):
        its = [0]

        def cb(_):
            its[0] += 1

        if self.krylov == "cg":
            x, info = spla.cg(K, b, rtol=rtol, atol=0.0, maxiter=self.krylov_maxiter, M=M, callback=cb)
        else:
            restart = 40
            x, info = spla.gmres(K, b, rtol=rtol, atol=0.0, restart=restart,
                                 maxiter=max(1, self.krylov_maxiter // restart), M=M, callback=cb,
                                 callback_type="pr_norm")
        return x, info == 0, its[0]

    # -- the solve ----------------------------------------------------------------------------------
    def _apply_bc(self, u):
        for face, comps in self.clamp.items():
            sl = self._face_slice(face)
            for ch in comps:
                d = "xyz".index(ch)
                u[sl + (d,)] = self._bc[face][d]
        return u

    def force_scale(self, tabar) -> float:
        """Force (N) the residual is relative to: the largest active pair force; without tension
        ``E a^2`` times the largest prescribed displacement over the lattice's largest extent."""
        P = self.params
        s = 0.0
        if self.active and tabar is not None:
            s = float(np.max(np.abs(tabar) * self.fiber_scale[None, None, :])) * P.E * P.a ** 2
        if s == 0.0 and self.clamp:
            umax = max(float(np.max(np.abs(v))) for v in self._bc.values())
            s = P.E * P.a ** 2 * umax / ((max(self.shape) - 1) * P.a)
        return s

    def residual(self, F) -> float:
        """Largest force (N) on a free degree of freedom (inf where a force is not finite: a state past
        the lattice's range, e.g. an inverted cube, is never taken for progress)."""
        r = float(np.max(np.abs(F.reshape(-1)[self._free])))
        return r if math.isfinite(r) else math.inf

    def _fnorm(self, F) -> float:
        """``|F|_2`` over the free degrees of freedom, inf where not finite."""
        n = float(np.linalg.norm(F.reshape(-1) * self._free))
        return n if math.isfinite(n) else math.inf

    def solve(self, ta=None, u0: np.ndarray | None = None, tol: float | None = None) -> SolveInfo:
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

        Returns
        -------
        SolveInfo

        Raises
        ------
        ConvergenceError
            When the residual is still above ``tol`` after ``max_newton`` Newton steps
            (``reuse_tangent=False``) or ``max_steps`` steps with kept tangents.
        """
        t0 = time.perf_counter()
        tol = self.tol if tol is None else float(tol)
        tabar = self.tension(ta)
        u = np.array(self.u if u0 is None else u0, np.float64)
        if u.shape != self.shape + (3,) or not np.all(np.isfinite(u)):
            raise ConfigError(f"u0 must be finite with shape {self.shape + (3,)}, got {u.shape}")
        u = self._apply_bc(u)
        scale = self.force_scale(tabar)
        X = self.reference_positions()
        if scale == 0.0:                    # no load: the reference is the equilibrium
            self._u_prev = self.u
            self.u = self._apply_bc(np.zeros(self.shape + (3,)))
            return SolveInfo(True, 0.0, 0.0, 0, [], [0.0], 0, time.perf_counter() - t0)
        F = self.evaluate(u, tabar)
        nforce = 1
        if u0 is None and self._u_prev is not None:
            u_ex = self._apply_bc(2.0 * self.u - self._u_prev)
            F_ex = self.evaluate(u_ex, tabar)
            nforce += 1
            if self.residual(F_ex) < self.residual(F):
                u, F = u_ex, F_ex
        r = self.residual(F) / scale
        residuals, kits, setups, builds = [r], [], 0, 0
        it = 0
        newton = not self.reuse_tangent
        if self._restore is not None:
            setups += self._restore_operator()
        rebuild = newton or self._op is None or self._op_cost["stale"]
        hist_u, hist_g = [], []             # Anderson: the last steps and preconditioned residuals
        g_prev = None
        since_build = 0 if rebuild else 1   # steps with the tangent; 0: it was built at this u
        limit = self.max_newton if newton else self.max_steps
        while r > tol and it < limit:
            if rebuild:
                self._built_at = (u.copy(), np.array(tabar, np.float64, copy=True) if tabar is not None else None)
                if self.linear_solver == "mg":
                    setups += self._build_mg(u, tabar)        # F is already the force at u
                else:
                    F, K = self.evaluate(u, tabar, tangent=True)
                    setups += self._build_operator(K, X + u)
                builds += 1
                self._op_cost = {"base_steps": None, "excess_steps": 0, "stale": False}
                rebuild, since_build = False, 0
                hist_u, hist_g, g_prev = [], [], None
            b = F.reshape(-1) * self._free
            first = since_build == 0         # a Newton step: the tangent was built at this u
            eta = min(0.1, max(0.1 * r, 0.1 * tol / r)) if (newton or first) else self.chord_eta
            g, nk, s2 = self._linear_solve(b, eta, X + u, first, newton or first, F=F)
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
                f"quasi-static solve did not converge in {it} Newton iterations: largest free force "
                f"{r * scale:.3e} N = {r:.3e} of the force scale {scale:.3e} N, {r / tol:.3g} times the "
                f"tolerance {tol:g}")
        if not self.clamp:
            u = self._remove_rigid(u)
        if not newton and it:
            c = self._op_cost
            steps = since_build
            if c["base_steps"] is None:
                c["base_steps"] = steps
            else:
                c["excess_steps"] += max(0, steps - c["base_steps"])
            c["stale"] = c["excess_steps"] > self.rebuild_steps
        self._u_prev = self.u if u0 is None else None
        self.u = u
        return SolveInfo(True, r, scale, it, kits, residuals, setups, elapsed, builds, nforce)

    def state_dict(self) -> dict:
        """What the next solves depend on: the last two solutions (warm start, extrapolation), where
        the kept operator and the AMG hierarchy were built, and the rebuild rule's counters. Loaded
        into a solver of the same parameters (:meth:`load_state_dict`), the operators are rebuilt at
        the same states, so the solves continue bit for bit."""
        def cp(at):
            return None if at is None else [np.array(a, copy=True) if a is not None else None for a in at]
        return {"u": self.u.copy(), "u_prev": None if self._u_prev is None else self._u_prev.copy(),
                "built_at": cp(self._built_at), "ml_at": cp(self._ml_at), "op_cost": dict(self._op_cost)}

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict`; the operators are rebuilt at their states at the next solve."""
        self.u = np.array(d["u"], np.float64)
        self._u_prev = None if d.get("u_prev") is None else np.array(d["u_prev"], np.float64)
        if "op_cost" not in d:           # a checkpoint of an earlier version: warm start only
            return
        tup = lambda at: None if at is None else tuple(at)   # noqa: E731
        self._built_at, self._ml_at = tup(d["built_at"]), tup(d["ml_at"])
        self._op, self._ml, self._ml_data = None, None, None
        self._op_cost = {"base_steps": d["op_cost"]["base_steps"],
                         "excess_steps": int(d["op_cost"]["excess_steps"]), "stale": bool(d["op_cost"]["stale"])}
        if self._op_cost["base_steps"] is not None:
            self._op_cost["base_steps"] = int(self._op_cost["base_steps"])
        self._restore = (self._built_at, self._ml_at) if self._built_at is not None else None

    def _restore_operator(self) -> int:
        """Rebuild the loaded state's AMG hierarchy and kept operator where they were built."""
        built_at, ml_at = self._restore
        self._restore = None
        X = self.reference_positions()
        n = 0
        same = ml_at is not None and all(
            (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
            for a, b in zip(ml_at, built_at))
        if self.linear_solver == "amg" and ml_at is not None and not same:
            # a hierarchy kept from an earlier tangent (reused while the tangent changed little)
            _, K = self.evaluate(ml_at[0], ml_at[1], tangent=True)
            self._built_at = ml_at
            self._amg_for(self._constrain(K), X + ml_at[0])
            n += 1
        self._built_at = built_at
        if self.linear_solver == "mg":
            return n + self._build_mg(built_at[0], built_at[1])
        _, K = self.evaluate(built_at[0], built_at[1], tangent=True)
        return n + self._build_operator(K, X + built_at[0])

    def _build_operator(self, K, x) -> int:
        """Keep the tangent ``K`` (built at positions ``x``) as the Newton/chord operator: constrained,
        and factorised (LU) or given an AMG hierarchy (rebuilt only when the tangent changed by more
        than ``amg_reuse_tol`` since the last one). Returns the factorisations/hierarchies built."""
        Kc = self._constrain(K)
        if self.linear_solver == "lu":
            A = Kc.tocsc()
            lu = spla.splu(A.astype(np.float32) if self.lu_precision == "f32" else A,
                           permc_spec="MMD_AT_PLUS_A")
            self._op = (Kc, lu)
            return 1
        self._op = (Kc, None)
        change = (math.inf if self._ml is None or self._ml_data.shape != Kc.data.shape else
                  float(np.linalg.norm(Kc.data - self._ml_data) / np.linalg.norm(self._ml_data)))
        if change > self.amg_reuse_tol:
            self._amg_for(Kc, x)
            return 1
        return 0

    def _amg_for(self, Kc, x):
        self._ml_at = self._built_at       # the hierarchy is built for the kept tangent's state
        self._ml = self._amg(Kc, x)
        self._ml_data = Kc.data.copy()
        self._ml_src = Kc

    # -- the multigrid path -------------------------------------------------------------------------
    def _mg_twin(self):
        """The f64 Taichi twin of the lattice and its cube tension field (the one given to
        :meth:`use_lattice_forces`, else one made here; clamps are not the twin's business: the
        tangent is that of the unconstrained lattice, the solver applies them)."""
        if self._twin is None:
            import taichi as ti

            from emtaichi.mechanics.lattice import Lattice

            lat = Lattice(self.params, self.shape, self.fibers, precision="f64", damping=False,
                          penalty=self.penalty, active=self.active, cube_tension=True, serial=False)
            if self.clamp:
                ta_f = ti.field(ti.f64, shape=self.cshape) if self.active else None
                self._twin = (lat, ta_f)
            else:
                self.use_lattice_forces(lat)      # its residual forces too: one parallel pass
        return self._twin

    def _build_mg(self, u, tabar) -> int:
        """Set the multigrid up for the tangent at ``u``: the twin put at ``u`` (at rest) and primed,
        the fine stencil probed from its Jacobian-vector product, the coarse levels and the LU."""
        from emtaichi.mechanics.multigrid import LatticeMultigrid
        from emtaichi.mechanics.tangent import LatticeTangent

        lat, ta_f = self._mg_twin()
        if self._mg is None:
            self._mg = LatticeMultigrid(LatticeTangent(lat), clamped=self._clamped, pins=self._pins,
                                        rigid_basis=self._rigid_basis, precision=self.mg_precision,
                                        smoother="chebyshev", degree=self.mg_degree,
                                        coarse_dofs=self.mg_coarse_dofs)
            log.debug("quasi-static multigrid levels %s", self._mg.level_shapes)
        if ta_f is not None:
            ta_f.from_numpy(np.ascontiguousarray(tabar, np.float64))
        lat.u.from_numpy(np.asarray(u, np.float64))
        lat.v.fill(0)
        lat.prime(ta_f)
        self._mg.build(self.reference_positions() + u)
        self._op = ("mg", None)
        return 1

    def _mg_solve(self, b, eta, F, newton_step):
        """``K du = b`` with the multigrid: V-cycles on the consistent right-hand side ``F`` (the
        force with its clamped components dropped, not its pinned ones: the multigrid's fine levels are
        not pinned, and ``F`` has zero resultant and moment) for a chord step; GMRES on the pinned
        stencil preconditioned by one V-cycle for a Newton step."""
        mg = self._mg
        if not newton_step:
            return mg.solve(F.reshape(-1), self.mg_cycles), self.mg_cycles, 0
        pins = np.asarray(self._pins, np.int64)
        ds = mg.levels[0].dscale

        def matvec(x):
            x = np.asarray(x, np.float64).reshape(-1)
            xp = x.copy()
            xp[pins] = 0.0
            y = mg.apply(xp)
            y[pins] = ds * x[pins]
            return y

        A = spla.LinearOperator((self.ndof, self.ndof), matvec=matvec, dtype=np.float64)
        M = spla.LinearOperator((self.ndof, self.ndof), matvec=lambda r: mg.solve(r, 1), dtype=np.float64)
        its = [0]

        def cb(_):
            its[0] += 1

        restart = 30
        du, info = spla.gmres(A, b, rtol=eta, atol=0.0, restart=restart,
                              maxiter=max(1, self.krylov_maxiter // restart), M=M, callback=cb,
                              callback_type="pr_norm")
        if info != 0:
            log.debug("multigrid GMRES missed rtol %g after %d iterations", eta, its[0])
        return du, its[0], 0

    def _linear_solve(self, b, eta, x, fresh, newton_step=False, F=None):
        """``K du = b`` with the kept operator: exact by LU, by the multigrid, or by Krylov to ``eta``
        (the hierarchy rebuilt and the solve retried once when a hierarchy built for another tangent
        fails). ``F`` (the force, node-shaped) is the multigrid's consistent right-hand side.
        Returns ``(du, krylov iterations, hierarchies built)``."""
        if self.linear_solver == "mg":
            return self._mg_solve(b, eta, F, newton_step)
        Kc, lu = self._op
        if lu is not None:
            # (the factor's dtype from the solver's setting: SuperLU's .L property copies the factor)
            dt = np.float32 if self.lu_precision == "f32" else np.float64
            return lu.solve(b.astype(dt)).astype(np.float64), 0, 0
        if not newton_step and self.chord_cycles:
            # a chord step with AMG: V-cycles of the kept hierarchy (Anderson is the outer Krylov method)
            M = self._ml.aspreconditioner(cycle="V")
            x = M @ b
            for _ in range(self.chord_cycles - 1):
                x = x + M @ (b - Kc @ x)
            return x, self.chord_cycles, 0
        du, ok, nk = self._krylov(Kc, b, self._ml.aspreconditioner(cycle="V"), eta)
        setups = 0
        if not ok and getattr(self, "_ml_src", None) is not Kc:
            self._amg_for(Kc, x)
            setups = 1
            du, ok, nk2 = self._krylov(Kc, b, self._ml.aspreconditioner(cycle="V"), eta)
            nk += nk2
        if not ok:
            log.debug("linear solve missed rtol %g after %d iterations", eta, nk)
        return du, nk, setups

    def _remove_rigid(self, u):
        """``u`` with the rigid motion removed: centre of mass at the reference one, best-fit
        (mass-weighted Kabsch) rotation undone. Internal forces are objective, so equilibrium holds."""
        X = self.reference_positions().reshape(-1, 3)
        x = X + u.reshape(-1, 3)
        m = self.mass.reshape(-1, 1)
        cX = (m * X).sum(0) / m.sum()
        cx = (m * x).sum(0) / m.sum()
        Hm = ((x - cx) * m).T @ (X - cX)
        U, _, Vt = np.linalg.svd(Hm)
        dsign = np.sign(np.linalg.det(Vt.T @ U.T))
        R = Vt.T @ np.diag([1.0, 1.0, dsign]) @ U.T       # rotation taking x - cx onto X - cX
        return ((x - cx) @ R.T + cX - X).reshape(u.shape)

    def reactions(self, ta=None, u: np.ndarray | None = None) -> np.ndarray:
        """Forces (N) the supports exert on the constrained dofs at ``u`` (default: the solution),
        ``(nx, ny, nz, 3)``, zero elsewhere: minus the internal force there."""
        F = self.forces(self.u if u is None else u, ta)
        return np.where(self.constrained, -F, 0.0)

    # -- free vibration -----------------------------------------------------------------------------
    def modes(self, n: int = 8, rtol: float = 1e-8, eig_tol: float = 1e-6, inverse: str = "amg") -> dict:
        """Lowest ``n`` elastic free-vibration modes at the reference configuration (free boundaries;
        clamped dofs held), with their Kelvin-Voigt damping.

        ``K phi = omega^2 M phi`` by eigsh in shift-invert mode about ``sigma = -omega_g^2`` (``omega_g``
        a guess well below the lowest mode, so ``K - sigma M`` is positive definite); the inverse is
        AMG-preconditioned CG to ``rtol`` (``inverse="amg"``) or a sparse LU of ``K - sigma M``
        (``inverse="lu"``: exact, for small lattices such as the modal check's), with the rigid modes
        projected out M-orthogonally so that they do not appear; ``eig_tol`` is ARPACK's relative
        tolerance on the Ritz values.

        Returns
        -------
        dict
            ``freq_hz`` (n,), ``omega`` (rad/s), ``gamma`` (damping rate phi^T C phi / phi^T M phi,
            1/s), ``zeta`` (damping ratio gamma / (2 omega)), ``vectors`` (ndof, n), ``applies`` (inverse
            applications), ``cg_iterations`` (total), ``time_s``.
        """
        import pyamg

        if self.clamp and self._pins:
            raise ConfigError(f"modes need free boundaries or clamps that hold every rigid mode; clamp "
                              f"{self.clamp} leaves {len(self._pins)} free")
        t0 = time.perf_counter()
        _, K = self.evaluate(np.zeros(self.shape + (3,)),
                             np.zeros(self.cshape) if self.active else None, tangent=True)
        K = self._constrain(K) if self.clamp else K
        free = self._clamped.reshape(-1) == 0
        # clamped dofs: unit-scaled stiffness over a tiny mass, so they sit far above the modes sought
        mdiag = np.repeat(self.mass.reshape(-1), 3) * free + (~free) * 1e-8 * float(self.mass.mean())
        M = sp.diags(mdiag)
        C = self.damping_matrix()
        P = self.params
        # sigma: well below the lowest mode (a guess from the longest wave along the largest extent)
        Lmax = (max(self.shape) - 1) * P.a
        wg = 0.05 * math.pi * math.sqrt(P.E / P.rho) / Lmax
        sigma = -wg * wg
        A = (K - sigma * M).tobsr(blocksize=(3, 3))
        R = self._rigid_modes(self.reference_positions()) if not self.clamp else np.zeros((self.ndof, 0))
        if R.shape[1]:
            MR = mdiag[:, None] * R
            G = np.linalg.inv(R.T @ MR)
        if inverse not in ("amg", "lu"):
            raise ConfigError(f"inverse must be amg or lu, got {inverse!r}")
        if inverse == "lu":
            lu = spla.splu(A.tocsc())
        else:
            ml = pyamg.smoothed_aggregation_solver(A, B=self._rigid_modes(self.reference_positions()),
                                                   **_AMG_OPTS)
            Mp = ml.aspreconditioner(cycle="V")
        stats = {"applies": 0, "cg": 0}

        def proj(y):              # remove the M-orthogonal rigid component (y - R G R^T M y)
            return y - R @ (G @ (MR.T @ y)) if R.shape[1] else y

        def op(x):
            x = np.asarray(x).ravel()
            b = x - MR @ (G @ (R.T @ x)) if R.shape[1] else x      # P^T x
            its = [0]
            if inverse == "lu":
                y = lu.solve(b)
            else:
                y, info = spla.cg(A, b, rtol=rtol, atol=0.0, maxiter=2000, M=Mp,
                                  callback=lambda _: its.__setitem__(0, its[0] + 1))
            stats["applies"] += 1
            stats["cg"] += its[0]
            return proj(y)

        Op = spla.LinearOperator(A.shape, matvec=op, dtype=float)
        vals, vecs = spla.eigsh(K, k=n, M=M, sigma=sigma, OPinv=Op, which="LM", tol=eig_tol)
        order = np.argsort(vals)
        vals, vecs = vals[order], vecs[:, order]
        omega = np.sqrt(np.maximum(vals, 0.0))
        mm = np.einsum("ij,i,ij->j", vecs, mdiag, vecs)
        gamma = np.einsum("ij,ij->j", vecs, C @ vecs) / mm
        return {"freq_hz": omega / (2 * math.pi), "omega": omega, "gamma": gamma,
                "zeta": gamma / (2 * omega), "vectors": vecs, "applies": stats["applies"],
                "cg_iterations": stats["cg"], "time_s": time.perf_counter() - t0}

    def static_response(self, f: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
        """Linear static displacement (m) ``K0 u = f`` at the reference configuration for a
        self-equilibrated nodal force ``f`` (N, ``(nx, ny, nz, 3)``), rigid part removed M-orthogonally
        (free boundaries) or clamped dofs held at zero. AMG-preconditioned CG."""
        _, K = self.evaluate(np.zeros(self.shape + (3,)),
                             np.zeros(self.cshape) if self.active else None, tangent=True)
        Kc = self._constrain(K)
        ml = self._amg(Kc, self.reference_positions())
        b = np.asarray(f, float).reshape(-1) * self._free
        u, info = spla.cg(Kc, b, rtol=rtol, atol=0.0, maxiter=5000, M=ml.aspreconditioner())
        if info != 0:
            raise ConvergenceError(f"static_response: CG did not reach rtol {rtol:g} in 5000 iterations")
        if not self.clamp:
            R = self._rigid_modes(self.reference_positions())
            m = np.repeat(self.mass.reshape(-1), 3)
            u = u - R @ np.linalg.solve(R.T @ (m[:, None] * R), R.T @ (m * u))
        return u.reshape(self.shape + (3,))

    def harmonic_error(self, ta_cos, ta_sin, freq_hz: float, modes: dict) -> dict:
        """How far from quasi-static a tension pattern rotating at ``freq_hz`` drives the lattice.

        The tension ``Ta0 + ta_cos cos(w t) + ta_sin sin(w t)`` (node- or cube-indexed; a rotating
        spiral's first harmonic) exerts, linearised at the reference, the force ``Re(f1 e^{-i w t})``,
        ``f1 = F(ta_cos) + i F(ta_sin)``. Each mode (M-orthonormal, from :meth:`modes`) responds with
        ``c_i / (w_i^2 - w^2 - i w gamma_i)`` instead of the quasi-static ``c_i / w_i^2``
        (``c_i = phi_i^T f1``). The error of the quasi-static response is measured in two norms: the
        mass norm (displacement) and the energy norm ``u^H K u`` (strain; it weights mode ``i`` by
        ``w_i^2``, so it sees the low modes less). The part of the static response outside the computed
        modes is bounded by ``(w / w_n)^2 / (1 - (w / w_n)^2)`` times its norm (``w_n`` the highest mode
        computed).

        Returns
        -------
        dict
            ``share_disp``, ``share_strain`` (n,): each mode's part of the static response (M-, K-norm,
            relative); ``amplification`` (n,): ``|w_i^2 / (w_i^2 - w^2 - i w gamma_i)|``;
            ``rest_disp``, ``rest_strain``: the part outside the computed modes; ``error_disp``,
            ``error_strain``: relative error of the quasi-static approximation.
        """
        w = 2 * math.pi * float(freq_hz)
        z = np.zeros(self.shape + (3,))
        f1 = (self.evaluate(z, self.tension(ta_cos)) + 1j * self.evaluate(z, self.tension(ta_sin)))
        us = (self.static_response(f1.real) + 1j * self.static_response(f1.imag)).reshape(-1)
        m = np.repeat(self.mass.reshape(-1), 3)
        nM = math.sqrt(float(np.sum(m * np.abs(us) ** 2)))
        nK = math.sqrt(float(np.real(np.vdot(us, f1.reshape(-1) * self._free))))
        phi = modes["vectors"]
        wi, gi = modes["omega"], modes["gamma"]
        c = phi.T @ f1.reshape(-1)
        st = c / wi ** 2
        err = np.abs(c / (wi ** 2 - w ** 2 - 1j * w * gi) - st)
        restM = math.sqrt(max(nM ** 2 - float(np.sum(np.abs(st) ** 2)), 0.0))
        restK = math.sqrt(max(nK ** 2 - float(np.sum(wi ** 2 * np.abs(st) ** 2)), 0.0))
        q = (w / wi.max()) ** 2
        fac = q / (1 - q) if q < 1 else math.inf
        eM = math.sqrt(float(np.sum(err ** 2)) + (restM * fac) ** 2) / nM
        eK = math.sqrt(float(np.sum(wi ** 2 * err ** 2)) + (restK * fac) ** 2) / nK
        return {"share_disp": np.abs(st) / nM, "share_strain": wi * np.abs(st) / nK,
                "amplification": np.abs(wi ** 2 / (wi ** 2 - w ** 2 - 1j * w * gi)),
                "rest_disp": restM / nM, "rest_strain": restK / nK,
                "error_disp": eM, "error_strain": eK}
