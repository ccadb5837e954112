"""The linear solves of the quasi-static solver: the tangent it keeps, and how it solves ``K du = b``.

:class:`KeptTangent` holds the tangent a :class:`~emtaichi.mechanics.quasistatic.QuasiStatic` built last, at the
state it was built at, in the form its ``linear_solver`` asks for:

- ``lu``: the constrained tangent (:class:`~emtaichi.mechanics.assembly.TangentAssembly`) factorised by SuperLU
  (in ``lu_precision``; its solves only propose steps, the residual is always the f64 force): exact solves;
- ``amg``: the constrained tangent with a pyamg smoothed-aggregation hierarchy built from its symmetric
  part ``(K + K^T) / 2`` (the 6 rigid-body modes at the current positions as near-null space, nodal 3x3
  blocks). The hierarchy is reused while the tangent's relative Frobenius change since it was built stays
  below ``amg_reuse_tol``, and rebuilt when a Krylov solve with one built for another tangent fails. A
  Newton step solves by GMRES (restarted; CG when the penalty is off, the tangent then symmetric) to the
  solver's tolerance; a chord step applies ``chord_cycles`` V-cycles;
- ``mg``: the geometric multigrid in Taichi (:class:`~emtaichi.mechanics.multigrid.LatticeMultigrid`) on the
  stencil probed from the exact Jacobian-vector product (:class:`~emtaichi.mechanics.tangent.LatticeTangent`)
  of the solver's f64 Taichi twin of the lattice: its cycles (W on four levels or more, V below) on the
  consistent right-hand side for a chord step, GMRES on the pinned stencil preconditioned by one cycle
  for a Newton step.

The settings are read from the solver at each call, so a setting changed between solves applies from the
next build. The solver builds when a step makes no progress, after ``max_chord`` steps, and when the
kept tangent has gone stale by the rebuild rule counted here (:meth:`KeptTangent.charge`, a ski-rental
rule: once the steps the solves took beyond those of the first solve after its build add up to more than
``rebuild_steps``). Where each operator was built is kept (:attr:`KeptTangent.built_at`,
:attr:`KeptTangent.ml_at`), so that a loaded state rebuilds them at the same states
(:meth:`KeptTangent.load`, :meth:`KeptTangent.restore`) and the solves continue bit for bit.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from emtaichi.mechanics.supports import rigid_modes

log = logging.getLogger(__name__)

__all__ = ["KeptTangent", "ConvergenceError", "AMG_OPTS", "amg_hierarchy", "taichi_ready"]

# point Gauss-Seidel, one forward sweep before and one backward after (a symmetric V-cycle): pyamg's
# block smoothers rebuild their 3x3 inverses at every call (a V-cycle 6x slower at 40^3), and the
# candidate improvement sweeps cost more than the rest of the setup
# coarse_solver: the default "pinv" forms a dense pseudo-inverse of the coarsest level at the first
# V-cycle; with 6 rigid modes per aggregate that level keeps thousands of unknowns (2058 for 21^3 nodes),
# and its SVD took 30 to 100 s; a sparse LU of it takes well under a second.
#: pyamg's options for the lattice's tangent (the quasi-static solves and the free-vibration inverse)
AMG_OPTS = dict(symmetry="hermitian", max_coarse=500, improve_candidates=None, coarse_solver="splu",
                presmoother=("gauss_seidel", {"sweep": "forward"}),
                postsmoother=("gauss_seidel", {"sweep": "backward"}))


class ConvergenceError(RuntimeError):
    """A quasi-static solve did not reach its tolerance (the message says by how much)."""


def taichi_ready() -> bool:
    """Whether ``ti.init`` has run in this process (the multigrid needs a Taichi runtime)."""
    import sys

    ti = sys.modules.get("taichi")
    if ti is None:
        return False
    try:
        return ti.lang.impl.get_runtime().prog is not None
    except AttributeError as err:
        # Taichi's internals moved (another version): the numpy paths still work, but say why the
        # multigrid is not used rather than skip it silently
        log.warning("cannot tell whether Taichi is initialised (%s): the quasi-static solver uses "
                    "the LU or pyamg, not the Taichi multigrid", err)
        return False


def amg_hierarchy(assembly, K: sp.bsr_matrix, x: np.ndarray, free: np.ndarray):
    """pyamg hierarchy for the tangent ``K`` (pattern of ``assembly``) at node positions ``x``: built from
    its symmetric part, with the rigid modes (zero on the dofs not ``free``) as near-null space."""
    import pyamg

    Ks = assembly.symmetric_part(K)
    Bn = rigid_modes(x)
    Bn[~free] = 0.0
    ml = pyamg.smoothed_aggregation_solver(Ks, B=Bn, **AMG_OPTS)
    log.debug("AMG hierarchy: %s", ml)
    return ml


class KeptTangent:
    """The tangent operator a quasi-static solver keeps across steps and solves.

    Parameters
    ----------
    solver : QuasiStatic
        Its settings (``linear_solver``, ``lu_precision``, ``amg_reuse_tol``, ``krylov``,
        ``krylov_maxiter``, ``chord_cycles``, ``mg_precision``, ``mg_degree``, ``mg_cycles``,
        ``mg_coarse_dofs``) and, for the multigrid, its Taichi twin (``solver.taichi_twin()``).
    assembly : TangentAssembly
    supports : Supports
        The clamps and the 3-2-1 support (:class:`emtaichi.mechanics.supports.Supports`).
    """

    def __init__(self, solver, assembly, supports) -> None:
        self.solver = solver
        self.assembly = assembly
        self.supports = supports
        self.free = supports.free
        self.op = None           # the tangent last built: (Kc, LU or None), or ("mg", None)
        self.ml = None           # the AMG hierarchy, the tangent data it was built for, that tangent
        self.ml_data = None
        self.ml_src = None
        self.mg = None           # the multigrid (linear_solver mg), built on first use
        #: where the kept operator and the AMG hierarchy were built: (u, tabar)
        self.built_at = None
        self.ml_at = None
        self.pending = None      # (built_at, ml_at) of a loaded state, rebuilt by restore()
        #: the rebuild rule's counters since the last build (:meth:`charge`)
        self.cost = {"base_steps": None, "excess_steps": 0, "stale": False}

    # -- building -----------------------------------------------------------------------------------
    def build(self, u, tabar, X):
        """Build the operator at displacement ``u`` (reference positions ``X``). Returns
        ``(factorisations/hierarchies built, F)``, ``F`` the numpy force the assembly gave with the
        tangent (None with the multigrid, which reads the twin's state)."""
        self.built_at = (u.copy(), np.array(tabar, np.float64, copy=True) if tabar is not None else None)
        if self.solver.linear_solver == "mg":
            n, F = self._build_mg(u, tabar), None
        else:
            F, K = self.assembly.evaluate(u, tabar, tangent=True)
            n = self._build_operator(K, X + u)
        self.cost = {"base_steps": None, "excess_steps": 0, "stale": False}
        return n, F

    def charge(self, steps: int, rebuild_steps: int) -> None:
        """Count a solve's ``steps`` with the kept tangent: the first solve after a build sets the base,
        later ones add what they took beyond it; the tangent is stale (rebuilt at the next solve) once
        that exceeds ``rebuild_steps`` (steps, not seconds: every solve, and so a resumed run, is
        reproducible bit for bit)."""
        c = self.cost
        if c["base_steps"] is None:
            c["base_steps"] = steps
        else:
            c["excess_steps"] += max(0, steps - c["base_steps"])
        c["stale"] = c["excess_steps"] > rebuild_steps

    def load(self, built_at, ml_at, cost: dict) -> None:
        """Take the build states and the rule's counters of a loaded checkpoint; the operators are
        rebuilt by :meth:`restore`."""
        self.built_at, self.ml_at = built_at, ml_at
        self.op, self.ml, self.ml_data = None, None, None
        self.cost = {"base_steps": cost["base_steps"], "excess_steps": int(cost["excess_steps"]),
                     "stale": bool(cost["stale"])}
        if self.cost["base_steps"] is not None:
            self.cost["base_steps"] = int(self.cost["base_steps"])
        self.pending = (self.built_at, self.ml_at) if self.built_at is not None else None

    def restore(self) -> int:
        """Rebuild the loaded state's AMG hierarchy and kept operator where they were built."""
        built_at, ml_at = self.pending
        self.pending = None
        X = self.assembly.geometry.reference_positions()
        n = 0
        same = ml_at is not None and all(
            (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
            for a, b in zip(ml_at, built_at))
        if self.solver.linear_solver == "amg" and ml_at is not None and not same:
            # a hierarchy kept from an earlier tangent (reused while the tangent changed little)
            _, K = self.assembly.evaluate(ml_at[0], ml_at[1], tangent=True)
            self.built_at = ml_at
            self._amg_for(self.assembly.constrain(K, self.free), X + ml_at[0])
            n += 1
        self.built_at = built_at
        if self.solver.linear_solver == "mg":
            return n + self._build_mg(built_at[0], built_at[1])
        _, K = self.assembly.evaluate(built_at[0], built_at[1], tangent=True)
        return n + self._build_operator(K, X + built_at[0])

    def _build_operator(self, K, x) -> int:
        """Keep the tangent ``K`` (built at positions ``x``) as the Newton/chord operator: constrained,
        and factorised (LU) or given an AMG hierarchy (rebuilt only when the tangent changed by more
        than ``amg_reuse_tol`` since the last one). Returns the factorisations/hierarchies built."""
        s = self.solver
        Kc = self.assembly.constrain(K, self.free)
        if s.linear_solver == "lu":
            A = Kc.tocsc()
            lu = spla.splu(A.astype(np.float32) if s.lu_precision == "f32" else A,
                           permc_spec="MMD_AT_PLUS_A")
            self.op = (Kc, lu)
            return 1
        self.op = (Kc, None)
        change = (math.inf if self.ml is None or self.ml_data.shape != Kc.data.shape else
                  float(np.linalg.norm(Kc.data - self.ml_data) / np.linalg.norm(self.ml_data)))
        if change > s.amg_reuse_tol:
            self._amg_for(Kc, x)
            return 1
        return 0

    def _amg_for(self, Kc, x):
        self.ml_at = self.built_at        # the hierarchy is built for the kept tangent's state
        self.ml = amg_hierarchy(self.assembly, Kc, x, self.free)
        self.ml_data = Kc.data.copy()
        self.ml_src = Kc

    def _build_mg(self, u, tabar) -> int:
        """Set the multigrid up for the tangent at ``u``: the twin put at ``u`` (at rest) and primed,
        the fine stencil probed from its Jacobian-vector product, the coarse levels and the LU."""
        from emtaichi.mechanics.multigrid import LatticeMultigrid
        from emtaichi.mechanics.tangent import LatticeTangent

        s = self.solver
        twin = s.taichi_twin()
        lat, ta_f = twin.lattice, twin.ta_f
        if self.mg is None:
            self.mg = LatticeMultigrid(LatticeTangent(lat), clamped=self.supports.clamped,
                                       pins=self.supports.pins, rigid_basis=self.supports.rigid_basis,
                                       precision=s.mg_precision,
                                       smoother="chebyshev", degree=s.mg_degree,
                                       coarse_dofs=s.mg_coarse_dofs)
            log.debug("quasi-static multigrid levels %s", self.mg.level_shapes)
        if ta_f is not None:
            ta_f.from_numpy(np.ascontiguousarray(tabar, np.float64))
        lat.u.from_numpy(np.asarray(u, np.float64))
        lat.v.fill(0)
        lat.prime(ta_f)
        self.mg.build(self.assembly.geometry.reference_positions() + u)
        self.op = ("mg", None)
        return 1

    # -- solving ------------------------------------------------------------------------------------
    def solve(self, b, eta, x, fresh, newton_step=False, F=None):
        """``K du = b`` with the kept operator: exact by LU, by the multigrid, or by Krylov to ``eta``
        (the hierarchy rebuilt and the solve retried once when a hierarchy built for another tangent
        fails). ``F`` (the force, node-shaped) is the multigrid's consistent right-hand side.
        Returns ``(du, krylov iterations, hierarchies built)``."""
        s = self.solver
        if s.linear_solver == "mg":
            return self._mg_solve(b, eta, F, newton_step)
        Kc, lu = self.op
        if lu is not None:
            # (the factor's dtype from the solver's setting: SuperLU's .L property copies the factor)
            dt = np.float32 if s.lu_precision == "f32" else np.float64
            return lu.solve(b.astype(dt)).astype(np.float64), 0, 0
        if not newton_step and s.chord_cycles:
            # a chord step with AMG: V-cycles of the kept hierarchy (Anderson is the outer Krylov method)
            M = self.ml.aspreconditioner(cycle="V")
            x = M @ b
            for _ in range(s.chord_cycles - 1):
                x = x + M @ (b - Kc @ x)
            return x, s.chord_cycles, 0
        du, ok, nk = self._krylov(Kc, b, self.ml.aspreconditioner(cycle="V"), eta)
        setups = 0
        if not ok and self.ml_src is not Kc:
            self._amg_for(Kc, x)
            setups = 1
            du, ok, nk2 = self._krylov(Kc, b, self.ml.aspreconditioner(cycle="V"), eta)
            nk += nk2
        if not ok:
            log.debug("linear solve missed rtol %g after %d iterations", eta, nk)
        return du, nk, setups

    def _krylov(self, K, b, M, rtol):
        s = self.solver
        its = [0]

        def cb(_):
            its[0] += 1

        if s.krylov == "cg":
            x, info = spla.cg(K, b, rtol=rtol, atol=0.0, maxiter=s.krylov_maxiter, M=M, callback=cb)
        else:
            restart = 40
            x, info = spla.gmres(K, b, rtol=rtol, atol=0.0, restart=restart,
                                 maxiter=max(1, s.krylov_maxiter // restart), M=M, callback=cb,
                                 callback_type="pr_norm")
        return x, info == 0, its[0]

    def _mg_solve(self, b, eta, F, newton_step):
        """``K du = b`` with the multigrid: V-cycles on the consistent right-hand side ``F`` (the
        force with its clamped components dropped, not its pinned ones: the multigrid's fine levels are
        not pinned, and ``F`` has zero resultant and moment) for a chord step; GMRES on the pinned
        stencil preconditioned by one V-cycle for a Newton step."""
        s = self.solver
        mg = self.mg
        if not newton_step:
            return mg.solve(F.reshape(-1), s.mg_cycles), s.mg_cycles, 0
        pins = np.asarray(self.supports.pins, np.int64)
        ds = mg.levels[0].dscale
        ndof = self.assembly.ndof

        def matvec(x):
            x = np.asarray(x, np.float64).reshape(-1)
            xp = x.copy()
            xp[pins] = 0.0
            y = mg.apply(xp)
            y[pins] = ds * x[pins]
            return y

        A = spla.LinearOperator((ndof, ndof), matvec=matvec, dtype=np.float64)
        M = spla.LinearOperator((ndof, ndof), matvec=lambda r: mg.solve(r, 1), dtype=np.float64)
        its = [0]

        def cb(_):
            its[0] += 1

        restart = 30
        du, info = spla.gmres(A, b, rtol=eta, atol=0.0, restart=restart,
                              maxiter=max(1, s.krylov_maxiter // restart), M=M, callback=cb,
                              callback_type="pr_norm")
        if info != 0:
            log.debug("multigrid GMRES missed rtol %g after %d iterations", eta, its[0])
        return du, its[0], 0
