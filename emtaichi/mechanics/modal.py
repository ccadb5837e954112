"""Is the tissue quasi-static? The modal check that decides a scene's mechanics mode.

The quasi-static approximation drops inertia and damping. For a load that varies at ``f`` it errs, in a
free-vibration mode at ``f_n``, by the mode's dynamic amplification minus one, about
``(f / f_n)^2 / (1 - (f / f_n)^2)``, times the part of the static response that mode holds (its modal
share; docs/quasistatic.md). The check judges what the **load** drives (:func:`check` with a ``load``):
the shares of the load's first harmonic on the lowest :data:`N_MODES` modes, each weighted by its
amplification, and the rest of the static response bounded by the highest computed mode
(:func:`emtaichi.mechanics.vibration.quasistatic_error`), against :data:`BUDGET`, 5 % of the strain. A
plate mode beside the drive does not matter when the load does not drive it: with fibers uniform
through the wall the scroll's tension is uniform through it too, and by symmetry it leaves every mode
antisymmetric through the wall (the slab's bending and twisting) alone. Without a load model
(``load=None``: a paced beat, a breakup, a user's fiber field, fibers rotating through the wall, where the
filament bends and a real scroll's first harmonic puts 0.006 of its static strain on the slab's lowest
mode, docs/quasistatic.md) the check assumes the worst case, the lowest mode fully driven, which stays
within the budget when ``f_n / f >= sqrt(1 + 1 / 0.05)``, about 4.6: :data:`MODE_RATIO`.

Beside the lattice's verdict the check states the verdict at the seed's estimate of the heart's elastic
wave speed, :data:`C_PHYSICAL` = 353 m/s, against the lattice's reduced 5 m/s (chosen for explicit
stepping): the same modes and shares with every frequency scaled by ``C_PHYSICAL / C`` (exact: the
stiffness scales with ``E = rho C^2`` at a fixed density, the dampers with ``D_e``, which stays).

:func:`lowest_modes` estimates the lowest elastic modes of a free box of tissue on a lattice coarse
enough for a sparse-LU eigensolve in seconds (a few thousand nodes, at least :data:`MIN_CELLS`
cubes through the thinnest side), with the material of the scene's lattice, by the modal analysis of
:mod:`emtaichi.mechanics.vibration`. Measured against the study's finer eigensolves (docs/quasistatic.md):
the 40^3 cube's lowest mode is 134 Hz at 4 a against 126 Hz at 2 a and about 128 Hz extrapolated; the
seed's slab's is 16.3 Hz at 6 a against 16.4 Hz at 3 a. So the estimate is good to about 5 %.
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
#: the scroll's wavelength in the load model: the spiral's along the fibers, 1.39 cm (1D 0.55 cm across;
#: docs/excitation.md), rounded up. An isotropic spiral of the longer wavelength loads lower modes than
#: the real, anisotropic one, so the model errs on the safe side
SCROLL_WAVELENGTH_M = 0.014
#: modes the load-aware check computes: first the fewer (cheap; its bound on the rest is sound at any
#: count), then, if that verdict fails, the more: on the slab's estimate 40 modes reach 7.5x the scroll's
#: frequency, so the bound on the rest of the static response is about 2 % of the strain there
N_MODES = (12, 40)
#: the seed's estimate of the heart's elastic wave speed sqrt(E / rho) (E about 125 MPa, rho 1000 kg/m^3);
#: the seed sets C = 5 m/s instead to make explicit stepping affordable
C_PHYSICAL = 353.0
#: relative round-off allowed at the budget's edge (a mode at exactly MODE_RATIO holds)
EDGE = 1e-9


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
    load : str or None
        The load model judged (None: none, the worst case of the lowest mode fully driven).
    error : float or None
        The load's quasi-static strain error (energy norm, relative; the computed modes' terms and the
        bound on the rest); None without a load model.
    modes_hz : tuple of float
        The computed modes, Hz.
    shares : tuple of float
        The load's share of the static strain (energy norm) in each computed mode.
    rest : float
        The share outside the computed modes.
    wave_speed : float
        The lattice's ``C = sqrt(E / rho)``, m/s.
    physical_wave_speed : float
        The wave speed of the physical verdict, m/s (:data:`C_PHYSICAL`).
    physical_error : float or None
        The load's error at ``physical_wave_speed`` (None without a load model).
    note : str
        Why a load asked for was not modelled ("" otherwise).
    """

    lowest_hz: float
    drive_hz: float
    spacing: float
    shape: tuple
    time_s: float
    load: str | None = None
    error: float | None = None
    modes_hz: tuple = ()
    shares: tuple = ()
    rest: float = 0.0
    wave_speed: float = 0.0
    physical_wave_speed: float = C_PHYSICAL
    physical_error: float | None = None
    note: str = ""

    @property
    def ratio(self) -> float:
        return self.lowest_hz / self.drive_hz

    @property
    def worst_error(self) -> float:
        """The quasi-static strain error if the lowest mode took the whole load (inf at resonance)."""
        return _worst(self.ratio)

    @property
    def strain_error(self) -> float:
        """The error the verdict rests on: the load's, or without a load model the worst case."""
        return self.worst_error if self.error is None else self.error

    @property
    def holds(self) -> bool:
        """True when the quasi-static strain error stays within the budget."""
        return self.strain_error <= BUDGET * (1 + EDGE)

    @property
    def physical_scale(self) -> float:
        """Frequencies at the physical wave speed over the lattice's (1 where the lattice's is unknown)."""
        return self.physical_wave_speed / self.wave_speed if self.wave_speed > 0 else 1.0

    @property
    def physical_lowest_hz(self) -> float:
        return self.lowest_hz * self.physical_scale

    @property
    def physical_strain_error(self) -> float:
        if self.physical_error is not None:
            return self.physical_error
        return _worst(self.ratio * self.physical_scale)

    @property
    def physical_holds(self) -> bool:
        return self.physical_strain_error <= BUDGET * (1 + EDGE)

    @property
    def near_share(self) -> float:
        """The load's share of the static strain in the modes below MODE_RATIO times the drive (the
        ones a full share would put outside the budget), in quadrature."""
        near = [s for f, s in zip(self.modes_hz, self.shares) if f < MODE_RATIO * self.drive_hz]
        return math.sqrt(sum(s * s for s in near))

    def describe(self) -> str:
        low = (f"lowest free mode {self.lowest_hz:.1f} Hz, {self.ratio:.2f} times the drive's "
               f"{self.drive_hz:.1f} Hz")
        phys = (f"at the seed's estimated C = {self.physical_wave_speed:g} m/s (the lattice's "
                f"{self.wave_speed:g} m/s) the lowest mode is {self.physical_lowest_hz:.0f} Hz and the "
                f"error {_pct(self.physical_strain_error)}: "
                f"{'quasi-static' if self.physical_holds else 'dynamic'} there")
        if self.error is None:
            why = f" ({self.note})" if self.note else ""
            return (f"no load model{why}, so the worst case: {low}, quasi-static needs at least "
                    f"{MODE_RATIO:.2f} to keep a fully driven mode within {BUDGET:.0%} of the strain "
                    f"(error {_pct(self.worst_error)}); {phys}")
        return (f"{self.load} at {self.drive_hz:.1f} Hz: quasi-static strain error {_pct(self.error)} "
                f"(budget {BUDGET:.0%}) over the {len(self.modes_hz)} lowest modes "
                f"({self.modes_hz[0]:.1f} to {self.modes_hz[-1]:.0f} Hz) and the bound on the rest "
                f"(share {self.rest:.2f}); the modes below {MODE_RATIO:.1f}x the drive carry a share "
                f"{self.near_share:.2g} of the load, the lowest {self.shares[0]:.1g}; {low}; {phys}")

    def to_dict(self) -> dict:
        fin = lambda x: None if x is None or math.isinf(x) else float(x)   # noqa: E731
        return {"lowest_hz": self.lowest_hz, "drive_hz": self.drive_hz, "ratio": self.ratio,
                "required_ratio": MODE_RATIO, "holds": self.holds, "budget": BUDGET,
                "load": self.load, "load_note": self.note, "strain_error": fin(self.strain_error),
                "worst_case_error": fin(self.worst_error),
                "modes_hz": list(self.modes_hz), "strain_shares": list(self.shares),
                "rest_share": self.rest, "near_share": self.near_share,
                "wave_speed_m_s": self.wave_speed, "physical_wave_speed_m_s": self.physical_wave_speed,
                "physical_lowest_hz": self.physical_lowest_hz,
                "physical_strain_error": fin(self.physical_strain_error),
                "physical_holds": self.physical_holds,
                "estimate_spacing_m": self.spacing, "estimate_shape": list(self.shape),
                "time_s": self.time_s}


def _worst(ratio: float) -> float:
    r2 = (1.0 / ratio) ** 2
    return math.inf if r2 >= 1.0 else r2 / (1.0 - r2)


def _pct(x: float) -> str:
    return "unbounded (resonance)" if math.isinf(x) else f"{100 * x:.2g} %"


def _uniform_in_z(mask) -> bool:
    import numpy as np

    m = np.asarray(mask, bool)
    return bool((m == m[:, :, :1]).all())


def scroll_harmonic(wavelength: float = SCROLL_WAVELENGTH_M):
    """The load model of one straight scroll: the first harmonic of its tension, a one-armed spiral
    ``exp(i (theta - 2 pi r / wavelength))`` about the z axis through the box's centre, uniform in z (a
    straight filament through the wall, as the S1-S2 protocol makes it with fibers uniform through the
    wall: the excitation is then uniform in z exactly). Returns the load function :func:`check` takes:
    ``(X, Y, Z, extent) -> complex Ta`` at the cube centres (m, from the box's corner)."""
    def load(X, Y, Z, extent):
        import numpy as np

        x, y = X - extent[0] / 2, Y - extent[1] / 2
        return np.exp(1j * (np.arctan2(y, x) - 2 * math.pi * np.hypot(x, y) / wavelength))

    load.__name__ = f"one straight scroll's first harmonic (wavelength {wavelength * 1e3:g} mm)"
    return load


LOADS = {"scroll": scroll_harmonic}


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


def check(params, shape, a: float, drive_hz: float, mask=None, fibers=None, load=None,
          n_modes=N_MODES, physical_wave_speed: float = C_PHYSICAL) -> ModalCheck:
    """The modal check of the box ``shape`` x ``a`` (or the tissue ``mask`` in it) driven at ``drive_hz``.

    Parameters
    ----------
    params : LatticeParams
        The scene's material (its spacing is replaced by the estimate's).
    mask : bool array, optional
        The tissue, node-indexed; sampled at the estimate's nodes.
    fibers : Fibers, optional
        The fibers the active force follows (needed with a load).
    load : None, "scroll" or callable
        What drives the tissue: ``"scroll"`` (:func:`scroll_harmonic`; with fibers, and a tissue,
        uniform through the wall, else no load model, said in :attr:`ModalCheck.note`), a function
        ``(X, Y, Z, extent) -> complex`` giving the first harmonic of the tension at the cube centres,
        or None: the worst case, the lowest mode fully driven.
    n_modes : int or tuple of int
        Modes computed for a load, tried in turn until the verdict holds (a larger count tightens the
        bound on the rest; fewer where the estimate's lattice has fewer).
    physical_wave_speed : float
        The wave speed of the physical verdict, m/s.

    Returns
    -------
    ModalCheck
    """
    import numpy as np

    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.mechanics.quasistatic import QuasiStatic
    from emtaichi.mechanics.vibration import harmonic_error, modes, quasistatic_error

    t0 = time.perf_counter()
    if load is not None:
        if isinstance(load, str) and load not in LOADS:
            raise ConfigError(f"load must be one of {', '.join(LOADS)} or a function, got {load!r}")
        if fibers is None:
            raise ConfigError("fibers must be given with a load (the active force follows them), got None")
    note = ""
    if load == "scroll" and fibers.kind != "uniform":
        # the straight, z-uniform model would zero the shares a bent filament puts on the plate modes
        note = (f"the straight scroll's model needs fibers uniform through the wall, got {fibers.kind}: "
                f"with rotating fibers the filament bends and loads the plate modes")
        load = None
    elif load == "scroll" and mask is not None and not _uniform_in_z(mask):
        # a real scroll is uniform through the wall only in a tissue that is
        note = "the straight scroll's model needs a tissue uniform through the wall, and this mask is not"
        load = None
    if isinstance(load, str):
        load = LOADS[load]()
    if load is None:
        f, h, nodes = lowest_modes(params, shape, a, n=1, mask=mask)
        res = ModalCheck(float(f[0]), float(drive_hz), float(h), tuple(nodes), time.perf_counter() - t0,
                         wave_speed=params.C, physical_wave_speed=physical_wave_speed, note=note)
    else:
        h, nodes = estimate_lattice(shape, a)
        lp = LatticeParams.from_moduli(params.E, params.eta, params.rho, h, params.p_bar,
                                       active_rule=params.active_rule, ta_max=params.ta_max)
        m = None if mask is None else sample_mask(mask, a, h, nodes)
        qs = QuasiStatic(lp, nodes, fibers, active=True, mask=m)
        ext = [(k - 1) * h for k in nodes]
        X, Y, Z = np.meshgrid(*[(np.arange(k - 1) + 0.5) * h for k in nodes], indexing="ij")
        ta1 = np.asarray(load(X, Y, Z, ext), complex)
        for n in (n_modes,) if isinstance(n_modes, int) else tuple(n_modes):
            n = int(min(n, max(1, 3 * math.prod(nodes) // 4)))
            md = modes(qs, n=n, inverse="lu")
            he = harmonic_error(qs, ta1.real, ta1.imag, drive_hz, md)
            if he["error_strain"] <= BUDGET * (1 + EDGE):
                break
        # at the physical wave speed: every frequency times s, the dampers' tau = c / k = D_e / C^2
        # divided by s^2 (the damping rates gamma, set by D_e, stay)
        s = physical_wave_speed / params.C
        w = 2 * math.pi * float(drive_hz)
        phys, _ = quasistatic_error(he["share_strain"], he["rest_strain"], md["omega"] * s, md["gamma"],
                                    w, (lp.c / lp.k) / s ** 2)
        res = ModalCheck(float(md["freq_hz"][0]), float(drive_hz), float(h), tuple(nodes),
                         time.perf_counter() - t0, load=getattr(load, "__name__", "the load"),
                         error=float(he["error_strain"]), modes_hz=tuple(float(x) for x in md["freq_hz"]),
                         shares=tuple(float(x) for x in he["share_strain"]), rest=float(he["rest_strain"]),
                         wave_speed=params.C, physical_wave_speed=physical_wave_speed,
                         physical_error=float(phys))
    log.debug("modal check: %s (estimate on %s nodes %.2f mm apart, %.1f s)", res.describe(), res.shape,
              res.spacing * 1e3, res.time_s)
    return res


def resolve_mode(mode: str, params, shape, a: float, drive_hz: float, mask=None, fibers=None, load=None):
    """The mechanics mode a scene runs for the requested ``mode`` (``auto``, ``quasistatic`` or
    ``dynamic``), and the :class:`ModalCheck` behind it (None for ``dynamic``, or where the tissue is
    too thin for the estimate). ``mask``, ``fibers`` and ``load`` as :func:`check`'s.

    ``auto`` is quasi-static where :attr:`ModalCheck.holds`, dynamic otherwise, said in one log line
    with the reason; an explicit ``quasistatic`` is kept: said in one info line where the check holds at
    the physical wave speed (the limit the seed intends, whatever the lattice's reduced C drives), with a
    warning where it fails there too."""
    if mode == "dynamic":
        return mode, None
    try:
        chk = check(params, shape, a, drive_hz, mask, fibers=fibers, load=load)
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
    elif chk.holds:
        log.info("mechanics quasistatic: %s", chk.describe())
    elif chk.physical_holds:
        # the seed lowered C to 5 m/s only to make explicit steps affordable: what that lattice's
        # dynamics adds is the shortcut's error, not the quasi-static limit's
        log.info("mechanics quasistatic: the limit the seed intends, quasi-static at C = %g m/s (error %s); "
                 "the lattice's C = %g m/s dynamics, the seed's shortcut, may differ from it by %s: %s",
                 chk.physical_wave_speed, _pct(chk.physical_strain_error), chk.wave_speed,
                 _pct(chk.strain_error), chk.describe())
    else:
        log.warning("mechanics quasistatic as asked, although the check finds the strain may be off by "
                    "%s, even at C = %g m/s: %s", _pct(chk.strain_error), chk.physical_wave_speed,
                    chk.describe())
    return mode, chk
