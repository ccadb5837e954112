"""Analytic active-tension patterns for the 2D quasi-static problems (docs/model.md, section 3).

All lengths are in units of the spiral wavelength ``lambda_s`` (default 1), time enters only as the
phase ``t_over_T`` = t / T of the period. The domain is ``[-L/2, L/2]^2``; the pattern is centred at the
origin. Every function is pure numpy and broadcasts over ``x`` and ``y``.

Patterns
--------
spiral
    ``theta = (-phi + 2 pi t/T) mod 2 pi`` with ``phi`` the polar angle of the point, arm radii
    ``r_i = lambda_s (theta / 2 pi + i)``, ``i = -1, 0, 1, ...``, and
    ``Ta = amp * sum_i exp(-(r - r_i)^2 / sigma^2)``: a rotating Archimedean spiral whose
    waves move outward (the seed's Eq. (spiralequation)). The term ``i = -1`` (absent in the seed's
    sum) makes Ta continuous across the wrap of theta; only the centre is singular. In the (x, y)
    plane with y up this formula turns counter-clockwise (phi of a crest grows with t); the paper
    calls it clockwise, as seen in its figures drawn with y down (docs/model.md, section 3).
target
    Periodic pacing at the centre in steady state: rings ``r_k = lambda_s (t/T + k)``, ``k = 0, 1, ...``,
    ``Ta = amp * sum_k exp(-((r - r_k) / sigma)^2)``.
plane
    A wave train travelling in +y from the lower edge: fronts ``y_k = -L/2 + lambda_s (t/T + k)``,
    ``Ta = amp * sum_k exp(-((y - y_k) / sigma)^2)``.

Anisotropy
----------
With fibers at angle ``alpha`` (radians from +x) conduction is ``sqrt(5)`` times faster along the fiber
(``sqrt(D_par / D_perp)``). Point-source patterns (spiral, target) are the isotropic formula evaluated in
coordinates rotated so that the fiber lies along the first axis and then compressed along it:
``x' = (x cos a + y sin a) / sqrt(5)``, ``y' = -x sin a + y cos a``; for fibers along x this is exactly the
seed's ``x -> x / sqrt(5)``. A plane wave paced along the lower edge keeps horizontal fronts; its
wavelength grows by the normal speed factor ``sqrt(1 + 4 sin^2 a)`` (the eikonal solution of a line source
with the same anisotropic metric), so fibers along x leave it unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from emtaichi.core.fibers import Fibers

__all__ = ["PATTERNS", "ANISOTROPY", "Ta", "spiral", "target", "plane_wave", "cell_centres"]

PATTERNS = ("spiral", "target", "plane")

#: Conduction speed ratio along / across fibers, ``sqrt(D_par / D_perp) = sqrt(5)``.
ANISOTROPY = math.sqrt(5.0)


def cell_centres(cells: int, L: float) -> np.ndarray:
    """Coordinates of the ``cells`` cell centres of ``[-L/2, L/2]``: ``-L/2 + (i + 1/2) L / cells``."""
    h = L / cells
    return -0.5 * L + (np.arange(cells) + 0.5) * h


def _n_terms(rmax: float, wavelength: float, sigma: float) -> int:
    """How many arms/rings reach beyond ``rmax`` by 6 sigma (farther terms are below 1e-15)."""
    return int(math.ceil((rmax + 6.0 * sigma) / wavelength)) + 1


def spiral(x, y, t_over_T, amplitude=0.15, sigma=0.15, wavelength=1.0):
    """Isotropic clockwise Archimedean spiral (see module docstring). Returns float64 array."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    theta = np.mod(-phi + 2.0 * math.pi * float(t_over_T), 2.0 * math.pi)
    base = wavelength * theta / (2.0 * math.pi)
    rmax = float(np.max(r)) if r.size else 0.0
    out = np.zeros(np.broadcast(x, y).shape)
    # i = -1 continues the innermost arm across the wrap of theta (r_i(2 pi) = r_(i+1)(0)); the seed's
    # sum from i = 0 cuts that arm along a ray from the centre, a jump of Ta that strains the tissue.
    for i in range(-1, _n_terms(rmax, wavelength, sigma)):
        out += np.exp(-((r - base - i * wavelength) / sigma) ** 2)
    return amplitude * out


def target(x, y, t_over_T, amplitude=0.15, sigma=0.15, wavelength=1.0):
    """Isotropic target wave, steady-state periodic pacing at the origin. Returns float64 array."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = np.hypot(x, y)
    frac = float(t_over_T) % 1.0
    rmax = float(np.max(r)) if r.size else 0.0
    out = np.zeros(np.broadcast(x, y).shape)
    for k in range(_n_terms(rmax, wavelength, sigma)):
        out += np.exp(-((r - wavelength * (frac + k)) / sigma) ** 2)
    return amplitude * out


def plane_wave(x, y, t_over_T, L=3.0, amplitude=0.15, sigma=0.15, wavelength=1.0):
    """Plane wave train moving in +y from the lower edge ``y = -L/2``. Returns float64 array."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    frac = float(t_over_T) % 1.0
    s = y + 0.5 * L                       # distance from the paced edge
    smax = float(np.max(np.abs(s))) if s.size else 0.0
    out = np.zeros(np.broadcast(x, y).shape)
    # k = -1 covers the tail of the front that just left the edge (the train is periodic in steady state)
    for k in range(-1, _n_terms(smax, wavelength, sigma)):
        out += np.exp(-((s - wavelength * (frac + k)) / sigma) ** 2)
    return amplitude * out


def Ta(x, y, t_over_T, pattern="spiral", fibers=None, L=3.0, amplitude=0.15, sigma=0.15,
       wavelength=1.0):
    """Active tension of a named pattern at points ``(x, y)`` and phase ``t_over_T``.

    Parameters
    ----------
    x, y : array_like
        Coordinates in units of lambda_s (broadcast against each other; use ``indexing="ij"``).
    t_over_T : float
        Time as a fraction of the period (frame f of F has ``f / F``).
    pattern : {"spiral", "target", "plane"}
    fibers : Fibers or str or None
        ``None`` / ``"iso"``: isotropic conduction; a :class:`~emtaichi.core.fibers.Fibers` (or its text form)
        of kind ``uniform``: conduction ``sqrt(5)`` times faster along the fiber angle.
    L : float
        Domain side in lambda_s (only the plane wave uses it: its paced edge is ``y = -L/2``).
    amplitude, sigma, wavelength : float
        Peak Ta (dimensionless, Ta / E), arm thickness and spiral wavelength, lengths in lambda_s.

    Returns
    -------
    numpy.ndarray
        Ta, float64, shape of ``broadcast(x, y)``, values in ``[0, amplitude]`` up to overlap of tails.
    """
    if pattern not in PATTERNS:
        raise ValueError(f"pattern must be one of {', '.join(PATTERNS)}, got {pattern!r}")
    if isinstance(fibers, str):
        fibers = Fibers.parse(fibers)
    if fibers is not None and fibers.kind == "rotating":
        raise ValueError("2D patterns take iso or uniform fibers, got rotating")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    kw = dict(amplitude=amplitude, sigma=sigma, wavelength=wavelength)
    aniso = fibers is not None and fibers.kind == "uniform"
    if pattern == "plane":
        if aniso:
            wavelength_eff = wavelength * math.sqrt(1.0 + 4.0 * math.sin(fibers.angle) ** 2)
            kw["wavelength"] = wavelength_eff
            kw["sigma"] = sigma * wavelength_eff / wavelength
        return plane_wave(x, y, t_over_T, L=L, **kw)
    if aniso:
        c, s = math.cos(fibers.angle), math.sin(fibers.angle)
        x, y = (x * c + y * s) / ANISOTROPY, -x * s + y * c
    fn = spiral if pattern == "spiral" else target
    return fn(x, y, t_over_T, **kw)
