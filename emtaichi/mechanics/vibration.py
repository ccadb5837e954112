"""Free vibration of the lattice at its reference configuration: modes, damping, the quasi-static error.

The modal analysis behind the modal check (:mod:`emtaichi.mechanics.modal`) and the study of
docs/quasistatic.md, on the assembled operators of a :class:`~emtaichi.mechanics.quasistatic.QuasiStatic`
(its :class:`~emtaichi.mechanics.assembly.TangentAssembly`, masses, clamps and supports); each function takes
the solver as its first argument (``QuasiStatic.modes``, ``static_response`` and ``harmonic_error`` call
them).

- :func:`modes`: the lowest eigenpairs of ``K phi = omega^2 M phi`` (lumped masses) by
  ``scipy.sparse.linalg.eigsh`` in shift-invert mode, the inverse applied by AMG-preconditioned CG (or a
  sparse LU on small lattices) with the rigid modes projected out, and each mode's Kelvin-Voigt damping
  rate ``gamma = phi^T C phi / phi^T M phi`` (``C`` the springs' pattern with ``c`` for ``k``; the penalty
  has no damper);
- :func:`static_response`: the linear static displacement under a self-equilibrated force;
- :func:`harmonic_error`: the modes turned into the error of the quasi-static approximation for a
  tension pattern rotating at a given frequency (a scroll wave's first harmonic).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from emtaichi.core.config import ConfigError
from emtaichi.mechanics.kept_tangent import AMG_OPTS, ConvergenceError, amg_hierarchy
from emtaichi.mechanics.supports import rigid_modes

__all__ = ["modes", "static_response", "harmonic_error"]


def modes(qs, n: int = 8, rtol: float = 1e-8, eig_tol: float = 1e-6, inverse: str = "amg") -> dict:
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

    if qs.clamp and qs.supports.pins:
        raise ConfigError(f"modes need free boundaries or clamps that hold every rigid mode; clamp "
                          f"{qs.clamp} leaves {len(qs.supports.pins)} free")
    t0 = time.perf_counter()
    _, K = qs.assembly.evaluate(np.zeros(qs.shape + (3,)),
                                np.zeros(qs.cshape) if qs.active else None, tangent=True)
    frozen = qs.supports.frozen       # a masked lattice's nodes of no kept cube: held like clamps
    live = np.ones(qs.ndof, bool) if frozen is None else np.repeat(~frozen.reshape(-1), 3)
    free = (qs.supports.clamped.reshape(-1) == 0) & live
    K = qs.assembly.constrain(K, free) if qs.clamp or frozen is not None else K
    # clamped dofs: unit-scaled stiffness over a tiny mass, so they sit far above the modes sought
    mdiag = np.repeat(qs.mass.reshape(-1), 3) * free + (~free) * 1e-8 * float(qs.mass[qs.mass > 0].mean())
    M = sp.diags(mdiag)
    C = qs.assembly.damping_matrix()
    P = qs.params
    # sigma: well below the lowest mode (a guess from the longest wave along the largest extent)
    Lmax = (max(qs.shape) - 1) * P.a
    wg = 0.05 * math.pi * math.sqrt(P.E / P.rho) / Lmax
    sigma = -wg * wg
    A = (K - sigma * M).tobsr(blocksize=(3, 3))
    R = rigid_modes(qs.reference_positions()) * live[:, None] if not qs.clamp else np.zeros((qs.ndof, 0))
    if R.shape[1]:
        MR = mdiag[:, None] * R
        G = np.linalg.inv(R.T @ MR)
    if inverse not in ("amg", "lu"):
        raise ConfigError(f"inverse must be amg or lu, got {inverse!r}")
    if inverse == "lu":
        lu = spla.splu(A.tocsc())
    else:
        ml = pyamg.smoothed_aggregation_solver(A, B=rigid_modes(qs.reference_positions()) * live[:, None],
                                               **AMG_OPTS)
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


def static_response(qs, f: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Linear static displacement (m) ``K0 u = f`` at the reference configuration for a
    self-equilibrated nodal force ``f`` (N, ``(nx, ny, nz, 3)``), rigid part removed M-orthogonally
    (free boundaries) or clamped dofs held at zero. AMG-preconditioned CG."""
    _, K = qs.assembly.evaluate(np.zeros(qs.shape + (3,)),
                                np.zeros(qs.cshape) if qs.active else None, tangent=True)
    Kc = qs.assembly.constrain(K, qs.supports.free)
    ml = amg_hierarchy(qs.assembly, Kc, qs.reference_positions(), qs.supports.free)
    b = np.asarray(f, float).reshape(-1) * qs.supports.free
    u, info = spla.cg(Kc, b, rtol=rtol, atol=0.0, maxiter=5000, M=ml.aspreconditioner())
    if info != 0:
        raise ConvergenceError(f"static_response: CG did not reach rtol {rtol:g} in 5000 iterations")
    if not qs.clamp:
        R = rigid_modes(qs.reference_positions())
        m = np.repeat(qs.mass.reshape(-1), 3)
        u = u - R @ np.linalg.solve(R.T @ (m[:, None] * R), R.T @ (m * u))
    return u.reshape(qs.shape + (3,))


def harmonic_error(qs, ta_cos, ta_sin, freq_hz: float, modes: dict) -> dict:
    """How far from quasi-static a tension pattern rotating at ``freq_hz`` drives the lattice.

    The tension ``Ta0 + ta_cos cos(w t) + ta_sin sin(w t)`` (node- or cube-indexed; a rotating
    spiral's first harmonic) exerts, linearised at the reference, the force ``Re(f1 e^{-i w t})``,
    ``f1 = F(ta_cos) + i F(ta_sin)``. Each mode (M-orthonormal, from :func:`modes`) responds with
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
    z = np.zeros(qs.shape + (3,))
    f1 = (qs.evaluate(z, qs.tension(ta_cos)) + 1j * qs.evaluate(z, qs.tension(ta_sin)))
    us = (static_response(qs, f1.real) + 1j * static_response(qs, f1.imag)).reshape(-1)
    m = np.repeat(qs.mass.reshape(-1), 3)
    nM = math.sqrt(float(np.sum(m * np.abs(us) ** 2)))
    nK = math.sqrt(float(np.real(np.vdot(us, f1.reshape(-1) * qs.supports.free))))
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
