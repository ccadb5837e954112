"""Mechanical characterization of the mass-spring lattice (seed appendix "Mechanical Properties of the MSM").

Two loadings of a long bar along x (the seed's Fig. "bar"):

- :func:`bar_tension`: equal and opposite displacements ``-+ eps L / 2`` of the two end faces along x
  (rollers: the end faces' y and z motion is free, so the bar is in force and moment equilibrium and
  the lateral faces are traction free). The quasi-static state is found by dynamic relaxation
  (:meth:`emtaichi.mechanics.lattice.Lattice.relax`: velocity Verlet with a mass-proportional drag, which damps
  the slow modes far faster than the seed's large Kelvin-Voigt damping at its tiny step), down to a
  stated residual force. Stress: sum of the reaction forces on the ``x+`` face over the engineering
  cross-section ``(ny-1)(nz-1) a^2``; ``E = sigma / eps``; ``nu = -eps_yy / eps_xx`` from the width
  change of the middle cross-section.
- :func:`bar_oscillation`: ``x-`` face fixed (along x), ``x+`` face displaced ``A sin(omega t)``; the
  complex modulus ``E* = sigma~ / eps~`` at ``omega`` from the Fourier coefficients of stress and strain
  over whole periods after a transient; storage ``E_s = Re E*``, loss ``E_l = Im E*``.

Analytic references: the analytic E_v, nu_v (:func:`emtaichi.mechanics.lattice.youngs_modulus_v`) and, for the
quasi-static Kelvin-Voigt bar, the complex Lame constants ``lambda* = k/a + p + i omega c/a``,
``mu* = k/a + i omega c/a`` giving ``E* = mu* (3 lambda* + 2 mu*) / (lambda* + mu*)``; without penalty
``E_l / E_s = eta omega / E = delta`` exactly (the seed's 1D cable, Eq. delta).
"""

import logging
import math

import numpy as np

from emtaichi.mechanics.lattice import Lattice, LatticeParams

log = logging.getLogger(__name__)

__all__ = ["bar_lattice", "bar_tension", "bar_oscillation", "complex_modulus", "cable_modulus"]


def complex_modulus(params: LatticeParams, omega: float) -> complex:
    """Quasi-static complex Young's modulus of the Kelvin-Voigt lattice with penalty (Pa)."""
    k, c, p, a = params.k, params.c, params.p, params.a
    mu = k / a + 1j * omega * c / a
    lam = k / a + p + 1j * omega * c / a
    return mu * (3 * lam + 2 * mu) / (lam + mu)


def bar_lattice(params: LatticeParams, shape, *, damping=False, drag=True,
                precision=None) -> Lattice:
    """A bar along x with roller ends (x clamped on the ``x-`` and ``x+`` faces)."""
    return Lattice(params, shape, precision=precision, damping=damping, penalty=True, drag=drag,
                   clamp={"x-": "x", "x+": "x"})


def _width_strain(u: np.ndarray, a: float, axis: int, ix: int) -> float:
    """Engineering strain of the cross-section ``x = ix`` along ``axis`` (1: y, 2: z)."""
    n = u.shape[axis]
    sec = u[ix]
    lo = np.take(sec, 0, axis=axis - 1)[..., axis].mean()
    hi = np.take(sec, n - 1, axis=axis - 1)[..., axis].mean()
    return float((hi - lo) / ((n - 1) * a))


def bar_tension(lat: Lattice, strain: float, *, tol_rel: float = 1e-6, gamma: float | None = None,
                warm: bool = False, max_steps: int = 400_000) -> dict:
    """Quasi-static response of the bar at the applied engineering strain ``strain``.

    Parameters
    ----------
    lat : Lattice
        From :func:`bar_lattice` (its current params are used).
    tol_rel : float
        Convergence: largest free force below ``tol_rel * E_v |strain| a^2`` (N).
    gamma : float, optional
        Drag rate (1/s); default ``2 C_v / W`` with ``W`` the bar's width (the lateral relaxation mode).
    warm : bool
        Start from the lattice's current displacement, rescaled along x to the new strain
        (continuation along a stress-strain curve); otherwise from ``u_x = strain (X - L/2)``.

    Returns
    -------
    dict
        ``strain``, ``stress`` (Pa), ``youngs_modulus`` (Pa), ``poisson_ratio``, ``poisson_ratio_z``,
        ``steps``, ``residual`` (N), ``residual_rel``, ``converged``.
    """
    P = lat.params
    nx, ny, nz = lat.shape
    a = P.a
    L = (nx - 1) * a
    X = lat.reference_positions()
    if warm:
        u = lat.u.to_numpy().astype(np.float64)
        u[..., 0] = strain * (X[..., 0] - L / 2)
    else:
        u = np.zeros(lat.shape + (3,))
        u[..., 0] = strain * (X[..., 0] - L / 2)
    lat.set_boundary("x-", u0=(-strain * L / 2, 0, 0))
    lat.set_boundary("x+", u0=(strain * L / 2, 0, 0))
    lat.set_state(u, None)
    Cv = math.sqrt(P.E_v / P.rho)
    W = min(ny - 1, nz - 1) * a
    if gamma is None:
        gamma = 2.0 * Cv / W
    scale = P.E_v * abs(strain) * a * a
    res = lat.relax(tol_rel * scale, gamma, max_steps=max_steps)
    uf = lat.u.to_numpy().astype(np.float64)
    area = (ny - 1) * (nz - 1) * a * a
    sigma = -lat.face_force("x+")[0] / area
    mid = nx // 2
    eyy = _width_strain(uf, a, 1, mid)
    ezz = _width_strain(uf, a, 2, mid)
    out = {
        "strain": float(strain),
        "stress": float(sigma),
        "youngs_modulus": float(sigma / strain),
        "poisson_ratio": float(-eyy / strain),
        "poisson_ratio_z": float(-ezz / strain),
        "steps": res["steps"],
        "residual": res["residual"],
        "residual_rel": res["residual"] / scale,
        "converged": res["converged"],
    }
    log.debug("bar strain %g: %s", strain, out)
    return out


def cable_modulus(params: LatticeParams, omega: float, length: float) -> complex:
    """Apparent complex modulus ``sigma(L) / eps0`` of a 1D Kelvin-Voigt cable of ``length`` with
    inertia, fixed at 0 and driven at L: ``E* q cot q``, ``q = omega L sqrt(rho / E*)``, with ``E*`` of
    :func:`complex_modulus` (tends to ``E*`` when ``omega L / C -> 0``)."""
    Ec = complex_modulus(params, omega)
    q = omega * length * np.sqrt(params.rho / Ec)
    return complex(Ec * q / np.tan(q))


def bar_oscillation(lat: Lattice, amplitude_strain: float, omega: float, *, periods: int = 2,
                    skip: int = 1, samples: int = 128, dt: float | None = None) -> dict:
    """Sinusoidal strain ``eps0 sin(omega t)`` applied at ``x+`` with ``x-`` fixed; complex modulus.

    The bar starts in the quasi-static linear state of ``t = 0`` (zero displacement, velocity
    ``eps0 omega X``), runs ``skip`` periods of transient and ``periods`` periods of analysis, sampled
    ``samples`` times per period; stress is minus the internal force on ``x+`` over the cross-section.

    Returns
    -------
    dict
        ``E_storage``, ``E_loss`` (Pa), ``loss_ratio`` (E_l / E_s), ``steps``, ``dt`` (s).
    """
    P = lat.params
    nx, ny, nz = lat.shape
    a = P.a
    L = (nx - 1) * a
    area = (ny - 1) * (nz - 1) * a * a
    A = amplitude_strain * L
    lat.set_boundary("x-", u0=(0, 0, 0), u1=(0, 0, 0), omega=omega)
    lat.set_boundary("x+", u0=(0, 0, 0), u1=(A, 0, 0), omega=omega)
    X = lat.reference_positions()
    rate = amplitude_strain * omega
    v0 = np.zeros(lat.shape + (3,))
    v0[..., 0] = rate * X[..., 0]
    nu = P.nu_v
    for d in (1, 2):  # the quasi-static lateral contraction rate, so few transverse waves start
        v0[..., d] = -nu * rate * (X[..., d] - X[..., d].mean())
    lat.set_state(None, v0)
    T = 2 * math.pi / omega
    dt_max = lat.stability()["dt_max"]
    per_sample = max(1, math.ceil((T / samples) / (0.9 * dt_max if dt is None else dt)))
    h = T / samples / per_sample
    lat.check_dt(h)
    sig, eps, ts = [], [], []
    total = (skip + periods) * samples
    for s in range(total):
        lat.step(h, n=per_sample)
        if s >= skip * samples:
            ts.append(lat.t)
            sig.append(-lat.face_force("x+")[0] / area)
            eps.append(amplitude_strain * math.sin(omega * lat.t))
    ts = np.asarray(ts)
    ph = np.exp(-1j * omega * ts)
    s_hat = np.sum(np.asarray(sig) * ph)
    e_hat = np.sum(np.asarray(eps) * ph)
    Ec = s_hat / e_hat
    return {"E_storage": float(Ec.real), "E_loss": float(Ec.imag),
            "loss_ratio": float(Ec.imag / Ec.real), "steps": total * per_sample, "dt": h}
