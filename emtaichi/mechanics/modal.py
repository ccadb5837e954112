"""Is the tissue quasi-static? The modal check that decides a scene's mechanics mode.

The quasi-static approximation drops inertia and damping. For a load that varies at ``f`` it errs, in a
free-vibration mode at ``f_n`` that the load drives, by the mode's dynamic amplification minus one,
``(f / f_n)^2 / (1 - (f / f_n)^2)`` (docs/quasistatic.md). The worst case (the lowest mode fully driven)
stays within the accuracy budget's 5 % of the strain fluctuation when ``f_n / f >= sqrt(1 + 1 / 0.05)``,
about 4.6: :data:`MODE_RATIO`.

:func:`lowest_modes` estimates the lowest elastic modes of a free box of tissue on a lattice coarse
enough for a sparse-LU eigensolve in a second or two (a few thousand nodes, at least :data:`MIN_CELLS`
cubes through the thinnest side), with the material of the scene's lattice, by the modal analysis of
:mod:`emtaichi.mechanics.vibration`. Measured against the study's finer eigensolves (docs/quasistatic.md):
the 40^3 cube's lowest mode is 134 Hz at 4 a against 126 Hz at 2 a and about 128 Hz extrapolated; the
seed's slab's is 16.3 Hz at 6 a against 16.4 Hz at 3 a. So the estimate is good to about 5 %, far inside
the factor the check asks for.
"""

import logging
import math
import time
from dataclasses import dataclass

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

#: the budget's largest quasi-static error in the strain fluctuation
BUDGET = 0.05
#: the smallest ratio of the lowest free mode to the drive frequency that keeps a fully driven mode's
#: quasi-static error within BUDGET: (f / f_n)^2 / (1 - (f / f_n)^2) <= BUDGET
MODE_RATIO = math.sqrt(1.0 + 1.0 / BUDGET)
#: cubes through the thinnest side of the estimate's lattice (bending needs a few through the thickness)
MIN_CELLS = 6
#: node budget of the estimate's lattice
MAX_NODES = 6000
#: the drive of a scroll wave: the shortest rotation period measured in 3D (62 ms on the slab's top
#: surface at dt 0.1 ms, docs/excitation.md), rounded down
SCROLL_PERIOD_S = 0.060


@dataclass(frozen=True)
class ModalCheck:
    """The verdict of :func:`check`.

    Attributes
    ----------
    lowest_hz : float
        The lowest elastic free-vibration mode's estimated frequency, Hz.
    drive_hz : float
        The frequency of the load (the scroll's rotation or the pacing), Hz.
    spacing : float
        Lattice spacing of the estimate, m.
    shape : tuple of int
        Node counts of the estimate's lattice.
    time_s : float
        Wall time of the estimate.
    """

    lowest_hz: float
    drive_hz: float
    spacing: float
    shape: tuple
    time_s: float

    @property
    def ratio(self) -> float:
        return self.lowest_hz / self.drive_hz

    @property
    def holds(self) -> bool:
        """True when the quasi-static error stays within the budget even if the lowest mode is driven."""
        return self.ratio >= MODE_RATIO

    @property
    def worst_error(self) -> float:
        """The quasi-static strain error if the lowest mode took the whole load (inf at resonance)."""
        r2 = (1.0 / self.ratio) ** 2
        return math.inf if r2 >= 1.0 else r2 / (1.0 - r2)

    def describe(self) -> str:
        return (f"lowest free mode about {self.lowest_hz:.0f} Hz, {self.ratio:.1f} times the drive's "
                f"{self.drive_hz:.1f} Hz (quasi-static needs at least {MODE_RATIO:.1f} to stay within "
                f"{BUDGET:.0%} of the strain)")

    def to_dict(self) -> dict:
        return {"lowest_hz": self.lowest_hz, "drive_hz": self.drive_hz, "ratio": self.ratio,
                "required_ratio": MODE_RATIO, "holds": self.holds,
                "worst_case_error": None if math.isinf(self.worst_error) else self.worst_error,
                "estimate_spacing_m": self.spacing, "estimate_shape": list(self.shape),
                "time_s": self.time_s}


def estimate_lattice(shape, a: float, max_nodes: int = MAX_NODES, min_cells: int = MIN_CELLS):
    """Spacing and node counts of a lattice covering the box of ``shape`` nodes ``a`` apart: as fine as
    ``max_nodes`` allows, at least ``min_cells`` cubes through the thinnest side, the thinnest side
    exact and the others within half a cell."""
    ext = [(int(n) - 1) * a for n in shape]
    thin = min(ext)
    cells = max(1, min(min_cells, min(int(n) for n in shape) - 1))   # never finer than the scene's
    best = None
    while True:
        h = thin / cells
        nodes = tuple(max(2, round(e / h) + 1) for e in ext)
        if best is not None and math.prod(nodes) > max_nodes:
            break
        best = (h, nodes)
        if h <= a * (1 + 1e-9):
            break
        cells += 1
    return best


def sample_mask(mask, a: float, h: float, nodes):
    """A node mask of spacing ``a`` sampled at the nodes of a lattice of spacing ``h`` (the nearest)."""
    import numpy as np

    m = np.asarray(mask, bool)
    idx = [np.minimum(np.rint(np.arange(n) * h / a).astype(int), s - 1) for n, s in zip(nodes, m.shape)]
    return m[np.ix_(*idx)]


def lowest_modes(params, shape, a: float, n: int = 3, mask=None, **kw) -> tuple:
    """The ``n`` lowest elastic free-vibration frequencies (Hz) of the free box ``shape`` x ``a`` (or of
    the tissue ``mask`` in it, sampled at the estimate's nodes) with the material of ``params`` (a
    :class:`~emtaichi.mechanics.lattice.LatticeParams`), on the estimate's lattice (:func:`estimate_lattice`);
    returns ``(freq_hz, spacing, shape)``. A mask the estimate's spacing cannot resolve (no cube, or
    parts) is a one-line ConfigError."""
    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.mechanics.quasistatic import QuasiStatic
    from emtaichi.mechanics.vibration import modes

    h, nodes = estimate_lattice(shape, a, **kw)
    lp = LatticeParams.from_moduli(params.E, params.eta, params.rho, h, params.p_bar,
                                   active_rule=params.active_rule, ta_max=params.ta_max)
    m = None if mask is None else sample_mask(mask, a, h, nodes)
    qs = QuasiStatic(lp, nodes, active=False, mask=m)
    return modes(qs, n=n, inverse="lu")["freq_hz"], h, nodes


def check(params, shape, a: float, drive_hz: float, mask=None) -> ModalCheck:
    """Estimate the lowest free mode of the box (or the tissue ``mask``) and compare it with the drive
    (:class:`ModalCheck`)."""
    t0 = time.perf_counter()
    f, h, nodes = lowest_modes(params, shape, a, n=1, mask=mask)
    res = ModalCheck(float(f[0]), float(drive_hz), float(h), tuple(nodes), time.perf_counter() - t0)
    log.debug("modal check: %s (estimate on %s nodes %.2f mm apart, %.1f s)", res.describe(), nodes,
              h * 1e3, res.time_s)
    return res


def resolve_mode(mode: str, params, shape, a: float, drive_hz: float, mask=None):
    """The mechanics mode a scene runs for the requested ``mode`` (``auto``, ``quasistatic`` or
    ``dynamic``), and the :class:`ModalCheck` behind it (None for ``dynamic``).

    ``auto`` is quasi-static where :attr:`ModalCheck.holds`, dynamic otherwise, said in one log line;
    an explicit ``quasistatic`` is kept, with a warning where the check fails."""
    if mode == "dynamic":
        return mode, None
    try:
        chk = check(params, shape, a, drive_hz, mask)
    except ConfigError as e:
        if mask is None:
            raise
        # a tissue too thin for the estimate's spacing: no verdict, so the safe mode
        log.warning("mechanics %s: no modal check (the tissue at the estimate's spacing: %s)",
                    "dynamic" if mode == "auto" else mode, e)
        return ("dynamic" if mode == "auto" else mode), None
    if mode == "auto":
        mode = "quasistatic" if chk.holds else "dynamic"
        log.info("mechanics %s: %s", mode, chk.describe())
    elif not chk.holds:
        err = chk.worst_error
        log.warning("mechanics quasistatic as asked, although the %s: the strain may be off by up to %s "
                    "where that mode is driven", chk.describe(),
                    "any amount (resonance)" if math.isinf(err) else f"{err:.0%}")
    return mode, chk
