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
- :func:`force_error` and :func:`harmonic_error`: the modes turned into the error of the quasi-static
  approximation for a harmonic force, or a tension pattern rotating at a given frequency (a scroll
  wave's first harmonic);
- :func:`quasistatic_error`: that error from the load's modal shares alone (what the modal check of
  :mod:`emtaichi.mechanics.modal` evaluates, also at another wave speed).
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

__all__ = ["modes", "static_response", "force_error", "harmonic_error", "quasistatic_error",
           "rest_factor"]


def modes(qs, n: int = 8, rtol: float = 1e-8, eig_tol: float = 1e-6, inverse: str = "amg",
          cg_maxiter: int = 2000) -> dict:
    """Lowest ``n`` elastic free-vibration modes at the reference configuration (free boundaries;
    clamped dofs held), with their Kelvin-Voigt damping.

    ``K phi = omega^2 M phi`` by eigsh in shift-invert mode about ``sigma = -omega_g^2`` (``omega_g``
    a guess well below the lowest mode, so ``K - sigma M`` is positive definite); the inverse is
    AMG-preconditioned CG to ``rtol`` (``inverse="amg"``) or a sparse LU of ``K - sigma M``
    (``inverse="lu"``: exact, for small lattices such as the modal check's), with the rigid modes
    projected out M-orthogonally so that they do not appear; ``eig_tol`` is ARPACK's relative
    tolerance on the Ritz values. A CG solve that misses ``rtol`` in ``cg_maxiter`` iterations
    raises :class:`~emtaichi.mechanics.kept_tangent.ConvergenceError`: an inexact inverse would give
    ARPACK wrong Ritz values without a word.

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
            y, info = spla.cg(A, b, rtol=rtol, atol=0.0, maxiter=cg_maxiter, M=Mp,
                              callback=lambda _: its.__setitem__(0, its[0] + 1))
            if info != 0:
                r = float(np.linalg.norm(A @ y - b) / max(np.linalg.norm(b), 1e-300))
                raise ConvergenceError(
                    f"modes: the shift-invert CG reached a relative residual {r:.2g} in {its[0]} "
                    f"iterations, not rtol {rtol:g} (cg_maxiter {cg_maxiter}); the eigenvalues would "
                    f"be wrong: raise cg_maxiter or take inverse='lu' on a small lattice")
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


def rest_factor(w: float, omega_n: float, tau: float = 0.0) -> float:
    """Bound on ``|A_i - 1|`` for every mode above ``omega_n`` driven at ``w`` (rad/s).

    ``A_i = w_i^2 / (w_i^2 - w^2 - i w g_i)`` is mode ``i``'s dynamic amplification. With Kelvin-Voigt
    dampers ``c = tau k`` beside the springs (``tau = c / k``, the lattice's ``eta / E``) and the penalty
    undamped, ``g_i <= tau w_i^2``; then ``|A_i - 1| = |w^2 + i w g_i| / |w_i^2 - w^2 - i w g_i|
    <= (w^2 + w tau w_i^2) / (w_i^2 - w^2)``, which falls with ``w_i``, so its value at ``omega_n``,
    ``(q + w tau) / (1 - q)`` with ``q = (w / omega_n)^2``, bounds them all (inf when ``q >= 1``).
    Without damping it is the undamped ``q / (1 - q)``."""
    q = (float(w) / float(omega_n)) ** 2
    return math.inf if q >= 1.0 else (q + float(w) * float(tau)) / (1.0 - q)


def quasistatic_error(share, rest: float, omega, gamma, w: float, tau: float = 0.0) -> tuple:
    """Relative error of the quasi-static response to a load of modal ``share`` driven at ``w``.

    Mode ``i`` (``omega[i]`` rad/s, damping rate ``gamma[i]`` 1/s) holds the part ``share[i]`` of the
    static response (in the norm the error is wanted in: the mass norm for the displacement, the
    energy norm for the strain; shares are relative to the whole response's norm); its dynamic
    response is ``A_i`` times that, ``A_i = omega_i^2 / (omega_i^2 - w^2 - i w gamma_i)``. The part
    ``rest`` outside the computed modes is bounded by :func:`rest_factor` at the highest computed
    mode. Returns ``(error, per_mode)``: ``sqrt(sum (share_i |A_i - 1|)^2 + (rest * rest_factor)^2)``
    and the terms ``share_i |A_i - 1|`` (a mode at exact resonance without damping: inf)."""
    share, omega, gamma = (np.asarray(x, float) for x in (share, omega, gamma))
    den = omega ** 2 - w ** 2 - 1j * w * gamma
    with np.errstate(divide="ignore", invalid="ignore"):
        per = np.where(share == 0.0, 0.0, share * np.abs((w ** 2 + 1j * w * gamma) / den))
    per = np.where(np.isnan(per), np.inf, per)
    fac = rest_factor(w, omega.max(), tau) if rest > 0 else 0.0
    return math.sqrt(float(np.sum(per ** 2)) + (rest * fac) ** 2), per


def force_error(qs, f1: np.ndarray, freq_hz: float, modes: dict) -> dict:
    """How far from quasi-static the harmonic nodal force ``Re(f1 e^{-i w t})`` drives the lattice.

    ``f1`` (complex, N, ``(nx, ny, nz, 3)``) is self-equilibrated, or held by the clamps. Each mode
    (M-orthonormal, from :func:`modes`) responds with ``c_i / (w_i^2 - w^2 - i w gamma_i)`` instead of
    the quasi-static ``c_i / w_i^2`` (``c_i = phi_i^T f1``). The static response ``u_s`` is solved
    (:func:`static_response`) to give the norms the shares are relative to: the mass norm
    (displacement) and the energy norm ``u_s^H f1`` (strain; it weights mode ``i`` by ``w_i^2``, so it
    sees the low modes less); the error is :func:`quasistatic_error` with the dampers' ``tau = c / k``.

    Returns
    -------
    dict
        ``share_disp``, ``share_strain`` (n,): each mode's part of the static response (M-, K-norm,
        relative); ``amplification`` (n,): ``|A_i|``; ``rest_disp``, ``rest_strain``: the part
        outside the computed modes; ``error_disp``, ``error_strain``: relative error of the
        quasi-static approximation (the rest counted with its bound).
    """
    w = 2 * math.pi * float(freq_hz)
    f1 = np.asarray(f1).reshape(qs.shape + (3,))
    us = (static_response(qs, f1.real) + 1j * static_response(qs, f1.imag)).reshape(-1)
    m = np.repeat(qs.mass.reshape(-1), 3)
    nM = math.sqrt(float(np.sum(m * np.abs(us) ** 2)))
    # u_s^H K u_s = u_s^H f1 over every dof: u_s has no rigid part (or is zero where clamped), so the
    # pins' dofs count too (masking them off under-counted the norm by 1e-4 on a 9 x 7 x 6 box)
    nK = math.sqrt(max(float(np.real(np.vdot(us, f1.reshape(-1)))), 0.0))
    if nM == 0.0 or nK == 0.0:
        raise ConfigError("force_error: the force has no static response (zero, or all on held dofs)")
    phi = modes["vectors"]
    wi, gi = modes["omega"], modes["gamma"]
    st = (phi.T @ f1.reshape(-1)) / wi ** 2
    sM, sK = np.abs(st) / nM, wi * np.abs(st) / nK
    restM = math.sqrt(max(1.0 - float(np.sum(sM ** 2)), 0.0))
    restK = math.sqrt(max(1.0 - float(np.sum(sK ** 2)), 0.0))
    tau = qs.params.c / qs.params.k
    eM, _ = quasistatic_error(sM, restM, wi, gi, w, tau)
    eK, _ = quasistatic_error(sK, restK, wi, gi, w, tau)
    return {"share_disp": sM, "share_strain": sK,
            "amplification": np.abs(wi ** 2 / (wi ** 2 - w ** 2 - 1j * w * gi)),
            "rest_disp": restM, "rest_strain": restK, "error_disp": eM, "error_strain": eK}


def harmonic_error(qs, ta_cos, ta_sin, freq_hz: float, modes: dict) -> dict:
    """How far from quasi-static a tension pattern rotating at ``freq_hz`` drives the lattice.

    The tension ``Ta0 + ta_cos cos(w t) + ta_sin sin(w t)`` (node- or cube-indexed; a rotating
    spiral's first harmonic) exerts, linearised at the reference, the force ``Re(f1 e^{-i w t})``,
    ``f1 = F(ta_cos) + i F(ta_sin)``: :func:`force_error` of that force (its dict)."""
    z = np.zeros(qs.shape + (3,))
    f1 = qs.evaluate(z, qs.tension(ta_cos)) + 1j * qs.evaluate(z, qs.tension(ta_sin))
    return force_error(qs, f1, freq_hz, modes)
