"""Coupled 3D electromechanics: Karma excitation and tension driving the mass-spring lattice, one way.

:class:`ElectroMechanics` owns an :class:`~emtaichi.excitation.karma.Excitation`, a
:class:`~emtaichi.mechanics.lattice.Lattice` (with its :class:`~emtaichi.mechanics.strain.Strain`) and the coupling between
them, and advances them together. Which of them exist is decided by :class:`Effects`: a field of an
absent effect is never allocated and its code is never compiled.

Time stepping (multirate)
-------------------------
The excitation advances by ``dt`` (forward Euler, stable up to about 40 times the mechanics' step);
the lattice by ``n`` substeps of ``dt_mech = dt / n`` inside each excitation step. The excitation
runs one step ahead: at the first substep of the interval ``[t, t + dt]`` it writes ``U`` and ``Ta`` at
``t + dt`` into its next buffers, and the tension the lattice sees at substep time ``t + s dt_mech`` is
interpolated linearly in time between the two buffers. (A tension held constant over the interval and
then jumping would kick the lattice once per excitation step.)

One kernel launch per mechanics substep. Its passes share what they can:

1. nodes: the excitation's node update (only in the first substep of an interval, a compile-time
   variant of the kernel) fused with the lattice's drift at the same node (``mech_coarsen = 1``;
   on a coarser mechanics lattice the two index spaces differ and run as two loops);
2. cubes: the restriction of the new tension onto the mechanics cubes (first substep only), the
   interpolated ``Ta_bar`` and the cube's penalty and active force;
3. nodes: the lattice's force gather and kick.

With the default ``node_pass="fast"`` pass 2 is the Lattice's fast split pass, pass 3 also drifts the
nodes for the next substep (so pass 1 runs only in the first substep of an excitation step), and the
restriction sums over excitation nodes (see ``node_pass``).

Coarser mechanics lattice
-------------------------
With ``mech_coarsen = m`` the mechanics lattice has spacing ``m a`` and ``Mc = max(1, round((N - 1) /
m))`` cubes per axis, centred on the excitation lattice's ``N - 1`` node cubes (its first node at
``x0 = ((N - 1) - m Mc) a / 2``; exact cover when ``N - 1`` is a multiple of ``m``). The tension of an
excitation cube is the mean of its 8 corner nodes (the seed's rule); a mechanics cube's ``Ta_bar`` is
the overlap-weighted mean of the excitation cubes it covers, where the slivers of excitation cubes
outside the mechanics lattice (less than one mechanics cell in all) are added to the nearest mechanics
cube. So the restriction is conservative: ``sum(Ta_bar) (m a)^3 = sum(Ta_cube) a^3`` exactly, and at
``m = 1`` it is the identity on cubes (the lattice's own 8-corner mean: bit for bit with the ``split``
and ``gather`` node passes, to round-off with ``fast``, which sums the same weights over nodes).

Fields (beyond those of the parts)
----------------------------------
- ``ta_cube``: two ``ti.field`` of shape ``(Mc_x, Mc_y, Mc_z)`` (the mechanics lattice's cubes), the
  precision's dtype, dimensionless (``Ta / E``): ``Ta_bar`` at the start and at the end of the current
  excitation interval (only with ``mechanics``);
- ``rw_idx`` / ``rw_w``: per axis, the restriction's excitation-cube indices (i32) and weights
  (fraction of the mechanics cube's length), shape ``(Mc_d, K)`` with ``K`` the most excitation cubes
  any mechanics cube overlaps along that axis.
"""



import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import taichi as ti

from emtaichi.core import fieldcopy
from emtaichi.core.config import ConfigError
from emtaichi.core.precision import check_precision, dtypes
from emtaichi.excitation.karma import Excitation, KarmaParams
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.validity import FIBER_STRETCH_RANGE, fiber_strain_range
from emtaichi.mechanics.strain import Strain

log = logging.getLogger(__name__)

__all__ = ["Effects", "ElectroMechanics", "restriction_weights", "mechanics_node_index", "check_mechanics_tissue",
           "EFFECTS"]

EFFECTS = ("excitation", "tension", "mechanics")
#: load steps of the mechanics start's equilibrium from rest (:meth:`QuasiStatic.solve`'s ``stages``): on
#: the slab at 3a under a scroll of Ta 0.1 the direct solve built 13 multigrids in 46 chord steps (Newton
#: stalls at a residual of 1e-2 for 30 steps: the free plate bends and twists far), four load steps 5 in 38;
#: the 40^3 cube built 2 either way (18 against 27 steps)
START_LOAD_STAGES = 4

#: the mechanics modes (docs/electromechanics.md)
MECHANICS_MODES = ("dynamic", "quasistatic", "implicit")

#: the highest frequency the implicit step resolves by default (Hz): the scroll's load has harmonics at
#: about 15, 29 and 44 Hz and drives the slab's in-plane modes at 38 to 50 Hz (docs/quasistatic.md); the
#: step is a fraction of its period (NewmarkParams.mode_fraction, 0.05: 1 ms)
IMPLICIT_MODE_HZ = 50.0

#: the implicit mode's step tolerance (largest residual force over the step's force scale), the quasi-static
#: frames' 1e-4: on the accuracy study's quick box it took 132 chord steps where 1e-6 took 240, and its
#: difference from the explicit lattice went from 0.657 % to 0.670 % of E_f's fluctuation
#: (docs/electromechanics.md)
IMPLICIT_TOL = 1e-4

#: the 9 forward neighbour offsets (each unordered spring once) and their per-cube share of k
_FORWARD = ([((1, 0, 0), 0.25), ((0, 1, 0), 0.25), ((0, 0, 1), 0.25)]
            + [((1, sy, 0), 0.5) for sy in (1, -1)] + [((1, 0, sz), 0.5) for sz in (1, -1)]
            + [((0, 1, sz), 0.5) for sz in (1, -1)])


@dataclass(frozen=True)
class Effects:
    """Which physical effects a run simulates (structural: resolved at compile time).

    ``excitation``: Karma U and v; ``tension``: the active tension Ta driven by U; ``mechanics``: the
    mass-spring lattice driven by Ta. ``tension`` needs ``excitation``; ``mechanics`` needs
    ``tension`` or a tension the caller prescribes (:meth:`ElectroMechanics.set_tension`).
    """

    excitation: bool = True
    tension: bool = True
    mechanics: bool = True
    prescribed_tension: bool = False

    def __post_init__(self) -> None:
        if not (self.excitation or self.tension or self.mechanics):
            raise ConfigError("effects must name at least one of excitation, tension, mechanics, got none")
        if self.tension and not self.excitation:
            raise ConfigError("effects: tension needs excitation (the tension is driven by the voltage U), "
                              "got tension without excitation")
        if self.mechanics and not (self.tension or self.prescribed_tension):
            raise ConfigError("effects: mechanics needs tension (or a prescribed tension field), got "
                              "mechanics without tension")
        if self.prescribed_tension and (self.tension or not self.mechanics):
            raise ConfigError("effects: a prescribed tension replaces the tension effect and drives "
                              "mechanics; use it with mechanics and without tension")

    @classmethod
    def parse(cls, text: str, prescribed_tension: bool = False) -> "Effects":
        """From a comma-separated subset of ``excitation, tension, mechanics``."""
        items = [s.strip() for s in str(text).split(",") if s.strip()]
        bad = [s for s in items if s not in EFFECTS]
        if bad or not items:
            raise ConfigError(f"effects must be a comma-separated subset of {', '.join(EFFECTS)}, "
                              f"got {text!r}")
        return cls(*(name in items for name in EFFECTS), prescribed_tension=prescribed_tension)

    @staticmethod
    def check_text(text: str):
        """Validator for a scene parameter (None when ``text`` is a valid effect list)."""
        try:
            Effects.parse(text)
        except ConfigError as exc:
            return str(exc).split(", got")[0].replace("effects: ", "").replace("effects must be ", "")
        return None

    def describe(self) -> str:
        names = [n for n in EFFECTS if getattr(self, n)]
        if self.prescribed_tension:
            names.append("prescribed tension")
        return ", ".join(names)


def mechanics_node_index(shape, m: int) -> list:
    """Per axis, the excitation node at (or, for an offset of half a spacing, just below) each node of
    the mechanics lattice of spacing ``m`` excitation spacings (:func:`restriction_weights`' cover):
    where the mechanics samples a mask or a fiber field of the excitation's nodes. A first mechanics
    node half a spacing outside the box (an odd remainder) takes the face's node."""
    out = []
    for n in shape:
        nc, off, _ = restriction_weights(int(n) - 1, m)
        out.append(np.clip(int(math.floor(off + 1e-9)) + m * np.arange(nc + 1), 0, int(n) - 1))
    return out


def check_mechanics_tissue(mask, shape, m: int) -> None:
    """Refuse, in one line, a tissue mask of the excitation's nodes that the mechanics lattice of
    spacing ``m`` cannot simulate (no cube with 8 tissue corners, or cubes in parts joined by no face):
    what a scene checks before its run writes anything."""
    from emtaichi.mechanics.geometry import LatticeGeometry

    mm = np.asarray(mask, bool)[np.ix_(*mechanics_node_index(shape, m))]
    LatticeGeometry(LatticeParams.seed_slab(), mm.shape, Fibers.uniform(0.0), mask=mm)


def restriction_weights(n_fine_cubes: int, m: int):
    """1D restriction from ``n_fine_cubes`` excitation cubes onto mechanics cubes of ``m`` of them.

    Returns
    -------
    n_coarse : int
        Mechanics cubes along the axis, ``max(1, round(n_fine_cubes / m))``.
    offset : float
        Position of the first mechanics node in excitation spacings (``(n_fine - m n_coarse) / 2``).
    W : ndarray (n_coarse, n_fine_cubes)
        ``W[Q, i]``: the share of excitation cube ``i`` in mechanics cube ``Q``, as a fraction of the
        mechanics cube's length (the part of ``i`` outside the mechanics lattice goes to the nearest end
        cube). Each column sums to ``1 / m`` (so the restriction conserves ``sum Ta V``), each row to 1
        when the cover is exact.
    """
    if m < 1:
        raise ConfigError(f"mech_coarsen must be an integer >= 1, got {m}")
    nc = max(1, int(round(n_fine_cubes / m)))
    off = 0.5 * (n_fine_cubes - m * nc)
    W = np.zeros((nc, n_fine_cubes))
    for i in range(n_fine_cubes):
        lo, hi = float(i), float(i + 1)
        for Q in range(nc):
            clo, chi = off + m * Q, off + m * (Q + 1)
            if Q == 0:
                clo = -math.inf
            if Q == nc - 1:
                chi = math.inf
            ov = min(hi, chi) - max(lo, clo)
            if ov > 0:
                W[Q, i] = ov / m
    return nc, off, W


def _packed(W: np.ndarray):
    """Rows of ``W`` as (index, weight) pairs padded to the longest row: ``(idx (n, K), w (n, K))``."""
    rows = [np.nonzero(r)[0] for r in W]
    K = max(len(r) for r in rows)
    idx = np.zeros((W.shape[0], K), np.int32)
    w = np.zeros((W.shape[0], K))
    for Q, r in enumerate(rows):
        idx[Q, :len(r)] = r
        w[Q, :len(r)] = W[Q, r]
    return idx, w


@ti.data_oriented
class ElectroMechanics:
    """Excitation, tension and mass-spring mechanics on a 3D lattice, coupled one way.

    Parameters
    ----------
    shape : (nx, ny, nz)
        Excitation nodes per axis (the tissue's lattice, spacing ``dx``).
    dx : float
        Excitation lattice spacing ``a`` (m).
    dt : float
        Excitation time step (s), checked against the forward-Euler bound.
    effects : Effects
    karma : KarmaParams, optional
    lattice : LatticeParams, optional
        Material of the mechanics (its spacing ``a`` is replaced by ``mech_coarsen * dx``; the material
        moduli ``E = 5 k / (2 a)`` and ``eta`` are kept). Default: the seed's slab material.
    fibers : Fibers, optional
        One fiber architecture for the diffusion tensor and the active force (default along x).
    precision : {"f32", "f64"}
        One precision for the whole state.
    mech_coarsen : int
        ``m``: mechanics lattice spacing ``m dx`` (1: both on one lattice, as the seed).
    dt_mech : float, optional
        Largest mechanics substep wanted (s); the substep is ``dt / n`` with the smallest ``n`` that
        meets it. Default: 0.9 of the lattice's stability bound.
    track_activation : bool
        Keep the excitation's activation times.
    h_table : bool
        The excitation's h(U) lookup table (see :class:`~emtaichi.excitation.karma.Excitation`).
    node_pass : {"fast", "split", "gather"}
        How the lattice forces are summed. ``gather``: every node evaluates its 18 springs and dampers
        and the penalty of its 8 cubes itself (the reference Lattice pass; each spring is computed
        twice, once from each end). ``split``: a pass computes each spring and damper once, at the end
        with the lower index, and each cube's 4 penalty diagonals once, into per-node and per-cube
        force fields that the kick pass then gathers with signs. ``fast`` (default): the split pass
        of the Lattice's fast path (``Lattice(fast=True)``: nodes off the faces without index tests,
        the next substep's drift fused into the kick, two parallel loops per substep instead of
        three) and the tension restricted from nodes (``(K + 1)^3`` reads per mechanics cube instead
        of ``8 K^3``). ``split`` and ``gather`` are kept as references; all three give the same
        forces and tension up to the order of summation.
    mechanics_mode : {"dynamic", "quasistatic", "implicit"}
        ``dynamic``: the lattice is stepped with inertia and damping (the seed), explicitly, in substeps
        below its stability bound. ``quasistatic``: no substeps; whenever the strain is asked for
        (:meth:`fiber_strain_nodes`, output frames) the lattice is put at its static equilibrium under
        the tension of that moment (Newton-Krylov, warm-started from the previous frame). Valid when the
        tissue's lowest free modes are well above the excitation's frequency (docs/quasistatic.md).
        ``implicit``: the same dynamics as ``dynamic`` (inertia, the Kelvin-Voigt dampers) integrated by
        Newmark's average acceleration (:class:`~emtaichi.mechanics.implicit.ImplicitLattice`) in steps
        of :attr:`implicit_dt`, a whole number of excitation steps chosen for accuracy
        (:meth:`set_implicit_step`), not stability; a whole box only (no mask or fiber field).
    mask : array of bool ``shape``, optional
        A user's own tissue (True: tissue) for both subsystems: the excitation simulates only its nodes
        (no flux at its edge); the mechanics lattice keeps the cubes whose 8 corners (the excitation
        nodes at the mechanics nodes) are tissue, and its other nodes are frozen, with zero strain.
        None: the whole box.
    fiber_angles : array of float ``shape``, optional
        A fiber angle per excitation node (radians) for the diffusion and, sampled at the mechanics
        nodes, the active force (one fiber per mechanics cube); ``fibers`` still gives the kind.
    """

    def __init__(self, shape: Sequence[int], dx: float, dt: float, effects: Effects | None = None,
                 karma: KarmaParams | None = None, lattice: LatticeParams | None = None,
                 fibers: Fibers | None = None, precision: str = "f32", mech_coarsen: int = 1,
                 dt_mech: float | None = None, track_activation: bool = False,
                 h_table: bool = True, node_pass: str = "fast", mechanics_mode: str = "dynamic",
                 mask=None, fiber_angles=None) -> None:
        self.effects = effects if effects is not None else Effects()
        shape = tuple(int(s) for s in shape)
        if len(shape) != 3 or min(shape) < 3:
            raise ConfigError(f"shape must be three node counts >= 3, got {shape}")
        if not isinstance(mech_coarsen, int) or not 1 <= mech_coarsen <= 8:
            raise ConfigError(f"mech_coarsen must be an integer in [1, 8], got {mech_coarsen!r}")
        check_precision(precision)
        if node_pass not in ("fast", "split", "gather"):
            raise ConfigError(f"node_pass must be one of fast, split, gather, got {node_pass!r}")
        self.node_pass = node_pass
        if mechanics_mode not in MECHANICS_MODES:
            raise ConfigError(f"mechanics_mode must be one of {', '.join(MECHANICS_MODES)}, got "
                              f"{mechanics_mode!r}")
        if mechanics_mode == "implicit" and (mask is not None or fiber_angles is not None):
            raise ConfigError("mechanics_mode implicit needs the whole box (its multigrid coarsens the box): "
                              f"got {'a tissue mask' if mask is not None else 'a fiber field'}; use dynamic")
        self.mechanics_mode = mechanics_mode
        self._qs_t = None
        self.qs_solves = 0
        self.qs_wall_s = 0.0
        self.qs_steps = 0
        #: residual tolerance of the quasi-static frames (largest free force over the active force
        #: scale; E_f's relative L2 error is below half of it, docs/quasistatic.md)
        self.qs_tol = 1e-4
        #: linear solver of the quasi-static frames (QuasiStatic's linear_solver: auto, mg, lu, amg)
        self.qs_solver = "auto"
        #: implicit mode: the Newmark step rule and solver settings, the model (built at the mechanics
        #: start), its state, the step (s; a whole number of excitation steps) and the counters
        from emtaichi.mechanics.implicit import NewmarkParams

        self.newmark = NewmarkParams(tol=IMPLICIT_TOL)
        self.implicit = None
        self.implicit_state = None
        self.implicit_dt = None
        self._implicit_every = 0          # excitation steps per implicit step
        self._implicit_phase = 0          # excitation steps done since the last implicit step
        self.implicit_steps = 0
        self.implicit_iterations = 0
        self.implicit_builds = 0
        self.implicit_wall_s = 0.0
        self.shape = shape
        self.dx = float(dx)
        self.precision = precision
        self.dtype, self.np_dtype = dtypes(precision)
        self.fibers = fibers if fibers is not None else Fibers.uniform(0.0)
        self.karma = self._checked_karma(karma if karma is not None else KarmaParams(), lattice)
        self.m = int(mech_coarsen)
        self.t = 0.0
        self.steps = 0
        self.mech_on = False
        self.mech_substeps_done = 0
        #: interpolate the tension linearly in time between excitation steps (False: hold it over the
        #: interval, then jump; kept only to show what interpolation removes)
        self.interpolate_tension = True
        E = self.effects
        if E.mechanics and self.fibers.kind == "iso":
            raise ConfigError("fibers must be uniform or rotating when mechanics is simulated (the active "
                              "force acts along the fibers), got iso")

        # -- excitation ---------------------------------------------------------------------------
        self.ex = None
        if E.excitation:
            self.ex = Excitation(shape, dx, params=self.karma, fibers=self.fibers, precision=precision,
                                 tension=E.tension, track_activation=track_activation, h_table=h_table,
                                 mask=mask, fiber_angles=fiber_angles)
            self.ex.check_dt(dt)
        self.dt = float(dt)

        # -- mechanics ----------------------------------------------------------------------------
        self.lat = self.strain = None
        self.n_sub = 0
        self.dt_mech = None
        if E.mechanics:
            base = lattice if lattice is not None else LatticeParams.seed_slab()
            am = self.m * self.dx
            lp = LatticeParams.from_moduli(base.E, base.eta, base.rho, am, base.p_bar, ta_max=base.ta_max,
                                           active_rule=base.active_rule)
            self.mech_params = lp
            geo = [restriction_weights(n - 1, self.m) for n in shape]
            self.mech_cubes = tuple(g[0] for g in geo)
            self.mech_offset = tuple(g[1] * self.dx for g in geo)    # m, first mechanics node
            self._W = [g[2] for g in geo]
            mshape = tuple(c + 1 for c in self.mech_cubes)
            if min(mshape) < 2:
                raise ConfigError(f"mech_coarsen {self.m} leaves fewer than 2 mechanics nodes on an axis "
                                  f"of {shape}")
            mmask, mangles = self._at_mech_nodes(mask, fiber_angles, mshape)
            self.lat = Lattice(lp, mshape, self.fibers, precision=precision, active=True, drag=True,
                               cube_tension=True, serial=False, fast=node_pass == "fast", mask=mmask,
                               fiber_angles=mangles)
            self.strain = Strain(self.lat)
            self._set_substeps(dt_mech)
            cs = self.mech_cubes
            self._tc = [ti.field(self.dtype, shape=cs), ti.field(self.dtype, shape=cs)]
            if node_pass == "split":
                # spring + damper force on node I from its forward neighbour I + o_b (9 per node), and
                # the penalty force on the 4 corners with x index 0 of each cube along their diagonals
                self._sf = ti.Vector.field(3, self.dtype, shape=mshape + (9,))
                self._pd = ti.Vector.field(3, self.dtype, shape=cs + (4,))
            self._tc_cur = 0
            # the restriction tables (12 constant fields) are filled by one grouped copy below: one
            # kernel variant instead of 12 (emtaichi.core.fieldcopy; docs/hard_cases.md)
            tables, table_values = [], []
            self._rw_idx, self._rw_w = [], []
            for d in range(3):
                idx, w = _packed(self._W[d])
                fi = ti.field(ti.i32, shape=idx.shape)
                fw = ti.field(self.dtype, shape=w.shape)
                tables += [fi, fw]
                table_values += [idx, w.astype(self.np_dtype)]
                self._rw_idx.append(fi)
                self._rw_w.append(fw)
            self._K = tuple(int(self._W[d].astype(bool).sum(axis=1).max()) for d in range(3))
            # the same restriction as weights of the excitation nodes (the fast pass's): an excitation
            # cube's tension is the mean of its corners, so node n carries (W[Q, n-1] + W[Q, n]) / 2
            self._rn_idx, self._rn_w = [], []
            for d in range(3):
                Wd = self._W[d]
                Wn = np.zeros((Wd.shape[0], Wd.shape[1] + 1))
                Wn[:, :-1] += 0.5 * Wd
                Wn[:, 1:] += 0.5 * Wd
                idx, w = _packed(Wn)
                fi = ti.field(ti.i32, shape=idx.shape)
                fw = ti.field(self.dtype, shape=w.shape)
                tables += [fi, fw]
                table_values += [idx, w.astype(self.np_dtype)]
                self._rn_idx.append(fi)
                self._rn_w.append(fw)
            fieldcopy.from_numpy(tables, table_values)
            self._Kn = tuple(self._rn_idx[d].shape[1] for d in range(3))
            if E.prescribed_tension:
                self.ta_prescribed = ti.field(self.dtype, shape=shape)
        log.info("electromechanics %s dx=%g m, effects: %s, fibers %s%s, %s%s", shape, self.dx,
                 E.describe(), self.fibers.describe() if fiber_angles is None else "of a field",
                 "" if mask is None else ", a tissue mask", precision,
                 f", mechanics {self.lat.shape} at {self.m} dx, {self.n_sub} substeps of "
                 f"{self.dt_mech:.4g} s" if self.lat is not None else "")

    #: the cost model of :meth:`mechanics_cost_ratio` (2 cores, measured: the fused step's 9 M
    #: node-substeps/s on the slab, the excitation's 115 M node-steps/s on the cube, and a quasi-static
    #: frame of the multigrid at about 200 node-substep equivalents per node, 0.86 s at 40^3)
    MECH_RATE = 9e6
    EXCITATION_RATE = 115e6
    QS_FRAME_SUBSTEPS = 200
    #: an implicit step: about 4 chord steps of one V-cycle (14 force passes) and a force evaluation
    #: (docs/electromechanics.md), in node-substep equivalents per node
    IMPLICIT_STEP_SUBSTEPS = 80

    def mechanics_cost_ratio(self, output_dt: float) -> float:
        """Expected wall time of a step with mechanics over one without, minus 1 (0 without
        mechanics): a progress bar's cost model for the phase after the mechanics start. Quasi-static
        frames every ``output_dt`` (s); a prior, good to about 2x on this machine."""
        if self.lat is None:
            return 0.0
        ex = float(np.prod(self.shape)) / self.EXCITATION_RATE
        if self.mechanics_mode == "quasistatic":
            per_step = self.QS_FRAME_SUBSTEPS * self.lat.n_nodes / self.MECH_RATE * self.dt / output_dt
        elif self.mechanics_mode == "implicit":
            every = self._implicit_every or max(1, round(self.implicit_dt_max() / self.dt))
            per_step = self.IMPLICIT_STEP_SUBSTEPS * self.lat.n_nodes / self.MECH_RATE / every
        else:
            per_step = self.n_sub * self.lat.n_nodes / self.MECH_RATE
        return per_step / ex

    def _set_substeps(self, dt_mech):
        bound = self.lat.stability(0.0)["dt_max"]
        want = 0.9 * bound if dt_mech is None else dt_mech
        if not (isinstance(want, (int, float)) and math.isfinite(want) and want > 0):
            raise ConfigError(f"dt_mech must be a number > 0 s, got {dt_mech!r}")
        self.n_sub = max(1, int(math.ceil(self.dt / want - 1e-9)))
        self.dt_mech = self.dt / self.n_sub
        self.lat.check_dt(self.dt_mech)

    def set_time_step(self, dt: float, dt_mech: float | None = None) -> None:
        """Change the excitation step (and the mechanics substep wanted) without recompiling."""
        if self.ex is not None:
            self.ex.check_dt(dt)
        elif not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt must be a number > 0 s, got {dt!r}")
        self.dt = float(dt)
        if self.lat is not None:
            self._set_substeps(dt_mech)

    def implicit_dt_max(self, mode_hz: float = IMPLICIT_MODE_HZ, output_dt: float | None = None) -> float:
        """The longest implicit step the rule allows (s): ``NewmarkParams.mode_fraction`` of the period of
        ``mode_hz`` and, with ``output_dt``, ``output_fraction`` of it (the argument of
        :meth:`set_implicit_step`)."""
        nm = self.newmark
        bound = nm.mode_fraction / mode_hz
        return bound if output_dt is None else min(bound, nm.output_fraction * output_dt)

    def set_implicit_step(self, dt_max: float, output_dt: float | None = None) -> float:
        """The implicit mode's step: the largest whole number ``k`` of excitation steps with ``k dt <=
        dt_max`` (at least one) that divides ``output_dt`` into whole steps when given, so that every
        output falls on a mechanics step. Returns :attr:`implicit_dt` (s). The default, set at the
        mechanics start when this was not called, is ``NewmarkParams.mode_fraction`` of the period of
        :data:`IMPLICIT_MODE_HZ` (1 ms)."""
        if not (isinstance(dt_max, (int, float)) and math.isfinite(dt_max) and dt_max > 0):
            raise ConfigError(f"dt_max must be a positive finite number of seconds, got {dt_max!r}")
        if self._implicit_phase:
            raise ConfigError("the implicit step can change only on a mechanics step, not "
                              f"{self._implicit_phase} excitation steps after one")
        k = max(1, int(math.floor(dt_max / self.dt * (1 + 1e-9))))
        if output_dt is not None:
            n_out = int(round(output_dt / self.dt))
            if n_out < 1 or abs(n_out * self.dt - output_dt) > 1e-6 * output_dt:
                raise ConfigError(f"output_dt must be a whole number of steps of dt = {self.dt:g} s, "
                                  f"got {output_dt!r}")
            k = max(d for d in range(1, min(k, n_out) + 1) if n_out % d == 0)
        self._implicit_every = k
        self.implicit_dt = k * self.dt
        return self.implicit_dt

    def reset(self) -> None:
        """Back to rest at t = 0: excitation at rest, lattice undeformed and still, no tension."""
        if self.ex is not None:
            self.ex.reset()
        if self.lat is not None:
            for f in self._tc:
                f.fill(0)
            self.lat.gamma = 0.0
            self.lat.t = 0.0
            self.lat.set_state(None, None, self.ta_cube)
        self.t = 0.0
        self.steps = 0
        self.mech_on = False
        self.mech_substeps_done = 0
        self.implicit_state = None
        self._implicit_phase = 0

    # -- checkpoints ----------------------------------------------------------------------------------
    _STATE_FIELDS = ("_tc", "_sf", "_pd", "ta_prescribed")
    _STATE_SCALARS = ("t", "steps", "mech_on", "mech_substeps_done", "dt", "n_sub", "dt_mech",
                      "interpolate_tension", "_qs_t", "qs_solves", "qs_wall_s", "qs_steps")
    #: the implicit mode's (absent from checkpoints written before it: their defaults are kept)
    _IMPLICIT_SCALARS = ("implicit_dt", "_implicit_every", "_implicit_phase", "implicit_steps",
                         "implicit_iterations", "implicit_builds", "implicit_wall_s")

    def state_dict(self) -> dict:
        """Everything a checkpoint needs to continue: the excitation's and the lattice's
        ``state_dict``, the coupling's tension buffers (and which is current), the split pass's force
        fields, the step and substep counters, and the quasi-static solver's state when it was used
        (its last solutions, where its operators were built and its rebuild counters: the operators are
        rebuilt there on load, so quasi-static mechanics continue bit for bit too)."""
        from emtaichi.core.state import fields_state

        d = {k: getattr(self, k) for k in self._STATE_SCALARS + self._IMPLICIT_SCALARS}
        if self.implicit_state is not None:
            st = self.implicit_state
            d["implicit"] = {"u": st.u, "v": st.v, "a": st.a, "t": st.t}
        if self.ex is not None:
            d["ex"] = self.ex.state_dict()
        if self.lat is not None:
            d.update(fields_state(self, self._STATE_FIELDS), lat=self.lat.state_dict(), tc_cur=self._tc_cur)
        qs = getattr(self, "_qs", None)
        if qs is not None:
            d["qs"] = qs.state_dict()
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict` into an ElectroMechanics built with the same parameters."""
        from emtaichi.core.state import load_fields_state

        if "qs_newton" in d:              # a checkpoint from before the steps were called steps
            d = {**d, "qs_steps": d["qs_newton"]}
        for k in self._STATE_SCALARS:
            setattr(self, k, d[k])
        for k in self._IMPLICIT_SCALARS:
            if k in d:
                setattr(self, k, d[k])
        self.t, self.dt = float(self.t), float(self.dt)
        if self.ex is not None:
            self.ex.load_state_dict(d["ex"])
        if self.lat is not None:
            load_fields_state(self, d, self._STATE_FIELDS)
            self.lat.load_state_dict(d["lat"])
            self._tc_cur = int(d["tc_cur"])
        if "qs" in d:
            if "op_cost" not in d["qs"] and self.mechanics_mode == "quasistatic" and self.mech_on:
                log.warning("resumed quasi-static mechanics from a checkpoint of an earlier version: the "
                            "solver's operators are rebuilt where it stands, so the strain continues to "
                            "within the solver's tolerance, not bit for bit")
            self.quasistatic_solver().load_state_dict(d["qs"])
        if "implicit" in d:
            from emtaichi.mechanics.implicit import NewmarkState

            st = d["implicit"]
            self._implicit_model()
            self.implicit_state = NewmarkState(st["u"], st["v"], st["a"], float(st["t"]))
            # the kept Newmark operator is not in the checkpoint: it is built again at the next step,
            # so the motion continues within the step's tolerance, not bit for bit
            log.info("resumed implicit mechanics at t = %.4g s: its operator is rebuilt at the next step",
                     self.implicit_state.t)

    # -- geometry -----------------------------------------------------------------------------------
    def coords(self):
        """Excitation node coordinates ``(x, y, z)`` (m)."""
        return tuple(np.arange(n) * self.dx for n in self.shape)

    def mech_coords(self):
        """Mechanics node coordinates ``(x, y, z)`` (m), in the excitation lattice's frame."""
        if self.lat is None:
            raise ConfigError("mechanics is not among the effects of this run")
        return tuple(self.mech_offset[d] + np.arange(self.lat.shape[d]) * self.m * self.dx
                     for d in range(3))

    def _at_mech_nodes(self, mask, fiber_angles, mshape):
        """The mask and fiber field at the mechanics nodes: the excitation node at (or, for an offset
        of half a spacing, just below) each mechanics node's position."""
        if mask is None and fiber_angles is None:
            return None, None
        from emtaichi.core.tissue import check_fiber_angles, check_mask

        m = None if mask is None else check_mask(mask, self.shape)
        sel = np.ix_(*mechanics_node_index(self.shape, self.m))
        ang = None
        if fiber_angles is not None:
            ang = check_fiber_angles(fiber_angles, self.shape, m)[sel]
        return (None if m is None else m[sel]), ang

    @property
    def ta_cube(self):
        """Current ``Ta_bar`` per mechanics cube (the start of the current excitation interval)."""
        return self._tc[self._tc_cur]

    # -- kernels ------------------------------------------------------------------------------------
    @ti.func
    def _exc_node(self, Us: ti.template(), Ud: ti.template(), Tas: ti.template(), Tad: ti.template(),
                  i, j, k, dt, t):
        # the excitation's own choice of stencil (with a mask or a fiber field too)
        self.ex.step_node(Us, Ud, Tas, Tad, i, j, k, dt, t)

    @ti.func
    def _restrict_cube(self, ta: ti.template(), Q):
        """Overlap-weighted mean of the excitation cubes' 8-corner tension over mechanics cube ``Q``."""
        r = ti.cast(0.0, self.dtype)
        for a in ti.static(range(self._K[0])):
            wa = self._rw_w[0][Q[0], a]
            ia = self._rw_idx[0][Q[0], a]
            for b in ti.static(range(self._K[1])):
                wb = wa * self._rw_w[1][Q[1], b]
                ib = self._rw_idx[1][Q[1], b]
                for c in ti.static(range(self._K[2])):
                    w = wb * self._rw_w[2][Q[2], c]
                    if w != 0.0:
                        F = ti.Vector([ia, ib, self._rw_idx[2][Q[2], c]])
                        s = ti.cast(0.0, self.dtype)
                        for n in ti.static(range(8)):
                            cn = ti.static(((n >> 2) & 1, (n >> 1) & 1, n & 1))
                            s += ta[F + ti.Vector(cn)]
                        r += w * (s / 8.0)
        return r

    @ti.func
    def _restrict_nodes(self, ta: ti.template(), Q):
        """:meth:`_restrict_cube` summed over excitation nodes with the node weights (``(K + 1)^3``
        reads instead of ``8 K^3``; the same sum in another order)."""
        r = ti.cast(0.0, self.dtype)
        for a in ti.static(range(self._Kn[0])):
            wa = self._rn_w[0][Q[0], a]
            ia = self._rn_idx[0][Q[0], a]
            for b in ti.static(range(self._Kn[1])):
                wb = wa * self._rn_w[1][Q[1], b]
                ib = self._rn_idx[1][Q[1], b]
                for c in ti.static(range(self._Kn[2])):
                    r += (wb * self._rn_w[2][Q[2], c]) * ta[ia, ib, self._rn_idx[2][Q[2], c]]
        return r

    @ti.func
    def _restrict_any(self, ta: ti.template(), Q):
        r = ti.cast(0.0, self.dtype)
        if ti.static(self.node_pass == "fast"):
            r = self._restrict_nodes(ta, Q)
        else:
            r = self._restrict_cube(ta, Q)
        return r

    @ti.func
    def _forward_springs(self, I, ks, cs, a):
        """Spring + damper forces on node ``I`` from its 9 forward neighbours into ``_sf[I, b]``."""
        lat = self.lat
        ui = lat.u[I]
        vi = lat.vp[I]
        for b in ti.static(range(9)):
            self._sf[I, b] = lat.spring_force(I, _FORWARD[b][0], _FORWARD[b][1], ui, vi, ks, cs, a)

    @ti.func
    def _penalty_diagonals(self, Q, a):
        """Penalty forces of cube ``Q`` on its corners (0, sy, sz) along their body diagonals (the
        opposite corners get minus these); ``pen[Q]`` must be current."""
        lat = self.lat
        pen = lat.pen[Q]
        for d in ti.static(range(4)):
            s = ti.static((0, d >> 1, d & 1))
            op = ti.static((1, 1 - (d >> 1), 1 - (d & 1)))
            r = ti.Vector([-a, (s[1] - op[1]) * a, (s[2] - op[2]) * a], self.dtype) \
                + (lat.u[Q + ti.Vector(s)] - lat.u[Q + ti.Vector(op)])
            self._pd[Q, d] = (pen / r.norm()) * r

    @ti.func
    def _split_force(self, I):
        """Total force on node ``I`` from the split pass's fields and the cubes' active pairs."""
        lat = self.lat
        N = ti.static(lat.shape)
        f = ti.Vector.zero(self.dtype, 3)
        for b in ti.static(range(9)):
            f += self._sf[I, b]
        for b in ti.static(range(9)):
            o = ti.static(_FORWARD[b][0])
            inside = 1
            for d in ti.static(range(3)):
                if ti.static(o[d] == 1):
                    inside *= ti.select(I[d] >= 1, 1, 0)
                elif ti.static(o[d] == -1):
                    inside *= ti.select(I[d] <= N[d] - 2, 1, 0)
            if inside > 0:
                f -= self._sf[I - ti.Vector(o), b]
        for n8 in ti.static(range(8)):
            s = ti.static(((n8 >> 2) & 1, (n8 >> 1) & 1, n8 & 1))
            if lat.has_cube(I, s) > 0:
                Q = I - ti.Vector(s)
                if ti.static(lat.penalty):
                    if ti.static(s[0] == 0):
                        f += self._pd[Q, ti.static(2 * s[1] + s[2])]
                    else:
                        f -= self._pd[Q, ti.static(3 - 2 * s[1] - s[2])]
                f -= lat.fiber_of(lat.fiber_w, Q)[n8] * lat.act[Q]
        return f

    @ti.func
    def _kick_split(self, I, dt):
        """``acc = F / m``, ``v += dt/2 (acc_old + acc)`` (Lattice.kick_node with the split force)."""
        lat = self.lat
        an = self._split_force(I) / lat.mass[I]
        lat.v[I] = lat.v[I] + (0.5 * dt) * (lat.acc[I] + an)
        lat.acc[I] = an

    @ti.kernel
    def _restrict(self, ta: ti.template(), out: ti.template()):
        for Q in ti.grouped(out):
            out[Q] = self._restrict_any(ta, Q)

    @ti.kernel
    def _copy_cube(self, src: ti.template(), dst: ti.template()):
        for Q in ti.grouped(src):
            dst[Q] = src[Q]

    @ti.kernel
    def _substep(self, with_exc: ti.template(), Us: ti.template(), Ud: ti.template(),
                 Tas: ti.template(), Tad: ti.template(), tc0: ti.template(), tc1: ti.template(),
                 dt_e_: ti.f64, t_e_: ti.f64, w_: ti.f64, dt_m_: ti.f64, t_new_: ti.f64,
                 ks_: ti.f64, cs_: ti.f64, p_: ti.f64, e_act_: ti.f64, a_: ti.f64):
        lat = self.lat
        dt_e = ti.cast(dt_e_, self.dtype)
        t_e = ti.cast(t_e_, self.dtype)
        w = ti.cast(w_, self.dtype)
        dt_m = ti.cast(dt_m_, self.dtype)
        t_new = ti.cast(t_new_, self.dtype)
        ks = ti.cast(ks_, self.dtype)
        cs = ti.cast(cs_, self.dtype)
        p = ti.cast(p_, self.dtype)
        e_act = ti.cast(e_act_, self.dtype)
        a = ti.cast(a_, self.dtype)
        zero = ti.cast(0.0, self.dtype)
        N = ti.static(self.shape)
        M = ti.static(lat.shape)
        # pass 1: excitation (first substep of an interval) and drift
        if ti.static(with_exc and self.m == 1):
            for i, j in ti.ndrange(N[0], N[1]):
                for k in range(N[2]):
                    self._exc_node(Us, Ud, Tas, Tad, i, j, k, dt_e, t_e)
                    lat.drift_node(ti.Vector([i, j, k]), dt_m, zero, t_new)
        else:
            if ti.static(with_exc):
                for i, j in ti.ndrange(N[0], N[1]):
                    for k in range(N[2]):
                        self._exc_node(Us, Ud, Tas, Tad, i, j, k, dt_e, t_e)
            for i, j in ti.ndrange(M[0], M[1]):
                for k in range(M[2]):
                    lat.drift_node(ti.Vector([i, j, k]), dt_m, zero, t_new)
        # pass 2: tension restriction (first substep), interpolation in time, cube forces (and, split,
        # the forward springs of every node)
        if ti.static(self.node_pass == "split"):
            for i, j in ti.ndrange(M[0], M[1]):
                for k in range(M[2]):
                    I = ti.Vector([i, j, k])
                    self._forward_springs(I, ks, cs, a)
                    if i < M[0] - 1 and j < M[1] - 1 and k < M[2] - 1:
                        if ti.static(with_exc):
                            tc1[I] = self._restrict_cube(Tad, I)
                        t0 = tc0[I]
                        lat.cube_forces(I, t0 + w * (tc1[I] - t0), p, e_act, a)
                        if ti.static(lat.penalty):
                            self._penalty_diagonals(I, a)
        else:
            for i, j in ti.ndrange(M[0] - 1, M[1] - 1):
                for k in range(M[2] - 1):
                    Q = ti.Vector([i, j, k])
                    if ti.static(with_exc):
                        tc1[Q] = self._restrict_cube(Tad, Q)
                    t0 = tc0[Q]
                    lat.cube_forces(Q, t0 + w * (tc1[Q] - t0), p, e_act, a)
        # pass 3: force gather and kick
        for i, j in ti.ndrange(M[0], M[1]):
            for k in range(M[2]):
                if ti.static(self.node_pass == "split"):
                    self._kick_split(ti.Vector([i, j, k]), dt_m)
                else:
                    lat.kick_node(ti.Vector([i, j, k]), dt_m, ks, cs, a, zero, zero, t_new)

    @ti.kernel
    def _substep_fast(self, with_exc: ti.template(), first: ti.template(), Us: ti.template(),
                      Ud: ti.template(), Tas: ti.template(), Tad: ti.template(), tc0: ti.template(),
                      tc1: ti.template(), dt_e_: ti.f64, t_e_: ti.f64, w_: ti.f64, dt_m_: ti.f64,
                      t_new_: ti.f64, drift_next: ti.i32, t_next_: ti.f64, ks_: ti.f64, cs_: ti.f64,
                      p_: ti.f64, e_act_: ti.f64, a_: ti.f64):
        # node_pass "fast": the drift pass only in the first substep of a step (later ones were
        # drifted by the previous kick), the Lattice's split pass, the kick with the next drift
        lat = self.lat
        dt_e = ti.cast(dt_e_, self.dtype)
        t_e = ti.cast(t_e_, self.dtype)
        w = ti.cast(w_, self.dtype)
        dt_m = ti.cast(dt_m_, self.dtype)
        t_new = ti.cast(t_new_, self.dtype)
        t_next = ti.cast(t_next_, self.dtype)
        ks = ti.cast(ks_, self.dtype)
        cs = ti.cast(cs_, self.dtype)
        p = ti.cast(p_, self.dtype)
        e_act = ti.cast(e_act_, self.dtype)
        a = ti.cast(a_, self.dtype)
        zero = ti.cast(0.0, self.dtype)
        N = ti.static(self.shape)
        M = ti.static(lat.shape)
        # pass 1: excitation (first substep of an interval) and drift (first substep of a step)
        if ti.static(with_exc and first and self.m == 1):
            for i, j in ti.ndrange(N[0], N[1]):
                for k in range(N[2]):
                    self._exc_node(Us, Ud, Tas, Tad, i, j, k, dt_e, t_e)
                    lat.drift_node(ti.Vector([i, j, k]), dt_m, zero, t_new)
        else:
            if ti.static(with_exc):
                for i, j in ti.ndrange(N[0], N[1]):
                    for k in range(N[2]):
                        self._exc_node(Us, Ud, Tas, Tad, i, j, k, dt_e, t_e)
            if ti.static(first):
                for i, j in ti.ndrange(M[0], M[1]):
                    for k in range(M[2]):
                        lat.drift_node(ti.Vector([i, j, k]), dt_m, zero, t_new)
        # pass 2: each bond once; per cube the restricted tension (first substep), its interpolation
        # in time, the penalty and active force and the penalty diagonals
        for i, j in ti.ndrange(M[0], M[1]):
            for k in range(M[2]):
                I = ti.Vector([i, j, k])
                lat.forward_springs(I, lat.interior(I), ks, cs, a)
                if i < M[0] - 1 and j < M[1] - 1 and k < M[2] - 1:
                    if ti.static(with_exc):
                        tc1[I] = self._restrict_nodes(Tad, I)
                    t0 = tc0[I]
                    lat.cube_forces_split(I, t0 + w * (tc1[I] - t0), p, e_act, a)
        # pass 3: signed gather, kick, and the next substep's drift
        for i, j in ti.ndrange(M[0], M[1]):
            for k in range(M[2]):
                I = ti.Vector([i, j, k])
                lat.kick_split(I, lat.interior(I), dt_m, zero, zero, t_new, drift_next, t_next)

    # -- Python API ---------------------------------------------------------------------------------
    #: the validity range of the fiber stretch ``sqrt(1 + 2 E_f)`` that every strain evaluation checks
    #: (:meth:`check_strain_range`; default :data:`~emtaichi.mechanics.validity.FIBER_STRETCH_RANGE`, 0.85 to 1.15);
    #: None: unchecked (a study of the lattice's own law beyond its calibrated range)
    fiber_stretch_range = FIBER_STRETCH_RANGE
    _prescribed_max = 0.0          # the largest prescribed tension (set_tension)

    def _checked_karma(self, karma: KarmaParams, lattice: LatticeParams | None) -> KarmaParams:
        """``karma``, after refusing (:class:`~emtaichi.mechanics.validity.TensionRangeError`, one line naming
        ``K_t``) a tension whose peak (:func:`peak_tension`) exceeds :func:`tension_limit`. Runs in the
        constructor before anything is allocated."""
        from emtaichi.mechanics.validity import TensionRangeError

        if not (self.effects.mechanics and self.effects.tension):
            return karma
        lp = lattice if lattice is not None else LatticeParams.seed_slab()
        peak = peak_tension(karma)
        limit, why = tension_limit(lp)
        if peak <= limit:
            return karma
        per_kt = peak / karma.K_t
        raise TensionRangeError(
            f"K_t must be <= {limit / per_kt:.4g}, got {karma.K_t:g}: its peak active tension {peak:.4g} "
            f"({per_kt:.4g} K_t, one action potential at Re = {karma.Re:g}) exceeds {limit:.4g}, {why}")

    def _check_prescribed(self) -> None:
        """Refuse a prescribed tension above :func:`tension_limit` (TensionRangeError, one line)."""
        from emtaichi.mechanics.validity import TensionRangeError

        limit, why = tension_limit(self.mech_params)
        if self._prescribed_max > limit:
            raise TensionRangeError(f"Ta must be <= {limit:.4g}, got a prescribed tension of "
                                    f"{self._prescribed_max:.4g}: {why}")

    def set_tension(self, ta: np.ndarray, ta_end: np.ndarray | None = None) -> None:
        """Prescribe the node-indexed tension (``Ta / E``, shape ``shape``; effects with
        ``prescribed_tension``).

        Without ``ta_end`` it is held until set again; with ``ta_end`` the next :meth:`step` goes
        linearly from ``ta`` to ``ta_end`` over its interval and then holds ``ta_end``.
        """
        if not self.effects.prescribed_tension:
            raise ConfigError("set_tension needs effects with a prescribed tension (no tension effect)")
        cur, nxt = self._tc[self._tc_cur], self._tc[1 - self._tc_cur]
        largest = 0.0
        for arr, dst in ((ta, cur), (ta if ta_end is None else ta_end, nxt)):
            arr = np.asarray(arr, self.np_dtype)
            if arr.shape != self.shape:
                raise ConfigError(f"Ta must have the excitation lattice's shape {self.shape}, got {arr.shape}")
            largest = max(largest, float(np.max(np.abs(arr))))
            self.ta_prescribed.from_numpy(arr)
            self._restrict(self.ta_prescribed, dst)
        # a tension above tension_limit is refused where the mechanics use it (start_mechanics, a step,
        # a quasi-static frame), not here: a restriction alone has no range
        self._prescribed_max = largest

    def _restrict_now(self) -> None:
        if self.effects.tension:
            self._restrict(self.ex.Ta, self._tc[self._tc_cur])

    def quasistatic_solver(self, tol: float = 1e-6):
        """The lattice's :class:`~emtaichi.mechanics.quasistatic.QuasiStatic` solver (built on first use)."""
        from emtaichi.mechanics.quasistatic import QuasiStatic

        if self.lat is None:
            raise ConfigError("mechanics is not among the effects of this run")
        if getattr(self, "_qs", None) is None:
            qs = QuasiStatic.from_lattice(self.lat, tol=tol, linear_solver=self.qs_solver)
            # residual forces from a Taichi twin of the lattice in f64: one parallel pass instead of
            # numpy's (which took half of each chord step's time); the tangent stays numpy
            g = self.lat.geometry
            twin = Lattice(self.lat.params, self.lat.shape, self.fibers, precision="f64", active=True,
                           cube_tension=True, serial=False, mask=g.mask, fiber_angles=g.fiber_angles)
            qs.use_lattice_forces(twin)
            self._qs = qs
        return self._qs

    def equilibrium(self, tol: float = 1e-6, callback=None):
        """Static equilibrium displacement (m, ``(nx, ny, nz, 3)`` of the mechanics lattice) under the
        current tension, by Newton-Krylov (:class:`~emtaichi.mechanics.quasistatic.QuasiStatic`, warm-started
        from its previous solve; from rest, in :data:`START_LOAD_STAGES` load steps, on a large box from
        the coarser boxes' equilibria: ``nested``).
        ``callback(step, residual)`` is called between the solver's steps (progress, interrupts).
        Returns ``(u, info)``; the lattice itself is not changed."""
        self._restrict_now()
        qs = self.quasistatic_solver(tol)
        stages = START_LOAD_STAGES if qs.at_rest else 1
        info = qs.solve(self.ta_cube.to_numpy().astype(np.float64), tol=tol, stages=stages,
                        callback=callback, nested=True)
        return qs.u.copy(), info

    def start_mechanics(self, mode: str = "quasistatic", tol: float | None = None, previous=None,
                        max_steps: int = 200_000, callback=None) -> dict:
        """Switch the mechanics on at the current time, without a jolt.

        Parameters
        ----------
        mode : {"quasistatic", "relax", "rest"}
            ``quasistatic``: start from the static equilibrium under the current tension (Newton-Krylov,
            :meth:`equilibrium`); ``relax``: reach it by dynamic relaxation with a drag (the lattice's
            :meth:`~emtaichi.mechanics.lattice.Lattice.relax`, slower on large lattices); ``rest``: undeformed.
        tol : float, optional
            Largest nodal force left, relative to the active force scale ``Ta_max E a_m^2``. By default
            the frames' :attr:`qs_tol` in the quasi-static mode (the start is the first frame's
            equilibrium, no more exact than the others) and 1e-6 otherwise (a dynamic lattice started off
            its equilibrium rings).
        previous : (u, t), optional
            An equilibrium displacement at an earlier time ``t`` (from :meth:`equilibrium`): the start
            velocity is then the quasi-static one, ``(u_now - u) / (t_now - t)``, so the lattice does
            not start at rest while its quasi-static state moves (which would ring at its lowest modes).
        callback : callable, optional
            ``callback(step, residual)`` between the steps of a quasi-static start's solve (a progress
            line, an interrupt: an exception it raises ends the start).

        Returns
        -------
        dict
            What the start did: ``mode``, ``converged``, ``residual``, iterations or steps, ``wall_s``.
        """
        import time

        if self.lat is None:
            raise ConfigError("mechanics is not among the effects of this run")
        if mode not in ("quasistatic", "relax", "rest"):
            raise ConfigError(f"mode must be one of quasistatic, relax, rest, got {mode!r}")
        if tol is None:
            tol = self.qs_tol if self.mechanics_mode == "quasistatic" else 1e-6
        self._check_prescribed()
        self._restrict_now()
        lat = self.lat
        lat.t = self.t
        lat.gamma = 0.0
        t0 = time.perf_counter()
        info: dict = {"mode": mode, "converged": True}
        u = None
        if mode == "quasistatic":
            u, qi = self.equilibrium(tol, callback)
            info.update(residual=qi.residual, steps=qi.steps, tangent_builds=qi.tangent_builds,
                        krylov_iterations=list(qi.krylov_iterations), force_scale_N=qi.force_scale)
        elif mode == "relax":
            lat.set_state(None, None, self.ta_cube)
            P = lat.params
            ta_max = max(float(np.abs(self.ta_cube.to_numpy()).max()), 1e-6)
            scale = ta_max * P.E * P.a ** 2
            Cv = math.sqrt(P.E_v / P.rho)
            # about the critical drag 2 w of the lowest stretching mode of a free block, w = pi C / L_max
            # (a drag far above a mode's critical value relaxes it only at w^2 / gamma)
            gamma = 2.0 * math.pi * Cv / ((max(lat.shape) - 1) * P.a)
            r = lat.relax(tol * scale, gamma=gamma, ta=self.ta_cube, max_steps=max_steps, chunk=500)
            lat.gamma = 0.0
            u = lat.u.to_numpy()
            info.update(r, force_scale_N=scale, residual=r["residual"] / scale)
            if not r["converged"]:
                log.warning("mechanics start: relaxation reached %.3g of the active force scale after "
                            "%d steps, not %.3g", r["residual"] / scale, r["steps"], tol)
        v = None
        if previous is not None and u is not None:
            u_prev, t_prev = previous
            if not self.t > t_prev:
                raise ConfigError(f"previous equilibrium must be earlier than t = {self.t:g} s, got {t_prev!r}")
            v = (u - np.asarray(u_prev)) / (self.t - t_prev)
            info["start_speed_max_m_per_s"] = float(np.abs(v).max())
        lat.set_state(u, v, self.ta_cube, t=self.t)
        if self.mechanics_mode == "implicit":
            self._start_implicit(u, v)
            info["implicit_dt_s"] = self.implicit_dt
        info["wall_s"] = time.perf_counter() - t0
        self.mech_on = True
        self._qs_t = self.t if mode == "quasistatic" else None
        log.info("mechanics on at t = %.4g s (%s start, %.2f s)", self.t, mode, info["wall_s"])
        return info

    # -- implicit mechanics ---------------------------------------------------------------------------
    def _implicit_model(self):
        """The implicit lattice (built once): this lattice's material, shape, fibers and switches."""
        if self.implicit is None:
            from emtaichi.mechanics.implicit import ImplicitLattice

            lat = self.lat
            self.implicit = ImplicitLattice(lat.params, lat.shape, self.fibers, damping=lat.damping,
                                            penalty=lat.penalty, active=True, newmark=self.newmark)
        return self.implicit

    def _start_implicit(self, u, v) -> None:
        """The implicit state at the mechanics start: ``u``, ``v`` (None: zero) with the acceleration of
        the current tension; the quasi-static solver that found ``u`` is released (its multigrid and
        twin are as large as the implicit lattice's)."""
        if self._implicit_every == 0:
            self.set_implicit_step(self.implicit_dt_max())
        im = self._implicit_model()
        self.implicit_state = im.state(u, v, self.ta_cube.to_numpy().astype(np.float64), t=self.t)
        self._implicit_phase = 0
        self._qs = None

    def _implicit_step(self) -> None:
        """One Newmark step of :attr:`implicit_dt` to the current time, under the tension now; the
        explicit lattice's fields then hold its ``u`` and ``v`` (for the strain, the kinetic energy, the
        watchdog)."""
        if self.effects.tension:
            self._restrict_now()
        else:       # a prescribed tension: its end value, held from now on
            self._check_prescribed()
            self._copy_cube(self._tc[1 - self._tc_cur], self._tc[self._tc_cur])
        st = self.implicit_state
        info = self.implicit.step(st, st, self.implicit_dt, ta=self.ta_cube.to_numpy().astype(np.float64))
        if abs(st.t - self.t) > 1e-9 * max(1.0, self.t):
            raise RuntimeError(f"implicit mechanics at t = {st.t!r} s, the excitation at {self.t!r} s")
        st.t = self.t
        self.lat.u.from_numpy(st.u.astype(self.np_dtype))
        self.lat.v.from_numpy(st.v.astype(self.np_dtype))
        self.implicit_steps += 1
        self.implicit_iterations += info.iterations
        self.implicit_builds += info.builds
        self.implicit_wall_s += info.time_s

    def _advance_excitation(self, n: int) -> None:
        """``n`` steps without mechanics substeps: the excitation's own loop (no Python call per step), or
        the clock alone without an excitation."""
        if self.ex is not None:
            self.ex.step(self.dt, n)
            self.t = self.ex.t
        else:
            self.t += n * self.dt
        self.steps += n
        if self.lat is not None:
            self.lat.t = self.t

    def _step_implicit(self, n: int) -> None:
        """``n`` excitation steps, with an implicit mechanics step after every :attr:`implicit_dt`."""
        while n > 0:
            c = min(n, self._implicit_every - self._implicit_phase)
            self._advance_excitation(c)
            n -= c
            self._implicit_phase += c
            if self._implicit_phase == self._implicit_every:
                self._implicit_phase = 0
                self._implicit_step()

    def step(self, n: int = 1, substep_hook=None) -> None:
        """Advance ``n`` excitation steps of ``dt`` (each with its mechanics substeps when mechanics is on;
        in implicit mode, a mechanics step after every :attr:`implicit_dt`).

        ``substep_hook(t)``, if given, is called after every mechanics substep with its time (a
        diagnostic for looking inside an excitation step; it costs a Python call per substep).
        """
        n = int(n)
        if self.lat is not None and self.mech_on and self.mechanics_mode == "implicit":
            self._step_implicit(n)
            return
        if self.ex is not None and not (self.lat is not None and self.mech_on
                                        and self.mechanics_mode == "dynamic"):
            self._advance_excitation(n)
            return
        for _ in range(n):
            self._step_one(substep_hook)

    def _step_one(self, hook=None) -> None:
        ex, lat = self.ex, self.lat
        mech = lat is not None and self.mech_on and self.mechanics_mode == "dynamic"
        if not mech:
            if ex is not None:
                ex.step(self.dt)
            self.t += self.dt
            self.steps += 1
            if lat is not None:
                lat.t = self.t
            return
        if self._prescribed_max:
            self._check_prescribed()
        P = lat.params
        ks, cs, p, e_act, a = P.k, P.c, P.p, P.E, P.a
        tc0 = self._tc[self._tc_cur]
        tc1 = self._tc[1 - self._tc_cur]
        fused = self.effects.tension
        if fused:
            Us, Ud, Tas, Tad = ex.buffers()
        else:       # prescribed tension: both interval ends hold the same restriction
            Us = Ud = Tas = Tad = self.ta_prescribed
            if ex is not None:
                ex.step(self.dt)
        t_e = self.t
        n = self.n_sub
        for s in range(n):
            t_new = t_e + (s + 1) * self.dt_mech
            # the tension at the substep's end time; held at the interval's start without interpolation
            w = (s + 1) / n if self.interpolate_tension else 0.0
            if self.node_pass == "fast":
                # a hook sees every substep's own state: no drift ahead then
                ahead = hook is None and s < n - 1
                self._substep_fast(fused and s == 0, s == 0 or hook is not None, Us, Ud, Tas, Tad, tc0,
                                   tc1, self.dt, t_e, w, self.dt_mech, t_new, int(ahead),
                                   t_e + (s + 2) * self.dt_mech, ks, cs, p, e_act, a)
            else:
                self._substep(fused and s == 0, Us, Ud, Tas, Tad, tc0, tc1, self.dt, t_e, w, self.dt_mech,
                              t_new, ks, cs, p, e_act, a)
            if hook is not None:
                hook(t_new)
        if fused:
            ex.swap()
            ex.t += self.dt
            self._tc_cur = 1 - self._tc_cur
        else:       # a prescribed tension holds its end value until set again
            self._copy_cube(tc1, tc0)
        self.t = t_e + self.dt
        lat.t = self.t
        self.steps += 1
        self.mech_substeps_done += n

    # -- observations ---------------------------------------------------------------------------------
    def _quasistatic_now(self) -> None:
        """In quasi-static mode, put the lattice at its equilibrium under the current tension (once per
        time)."""
        if self.mechanics_mode != "quasistatic" or not self.mech_on or self._qs_t == self.t:
            return
        self._check_prescribed()
        u, info = self.equilibrium(self.qs_tol)
        self.lat.u.from_numpy(u.astype(self.np_dtype))
        self._qs_t = self.t
        self.qs_solves += 1
        self.qs_wall_s += info.time_s
        self.qs_steps += info.steps

    def set_mechanics_state(self, u: np.ndarray, v: np.ndarray | None = None) -> None:
        """Put the running lattice at displacement ``u`` (m) and velocity ``v`` (m/s; None: zero),
        node-shaped ``(nx, ny, nz, 3)`` of the mechanics lattice, after :meth:`start_mechanics` (a start
        computed elsewhere, say). In implicit mode the Newmark state follows, with the acceleration of the
        current tension; in quasi-static mode the state counts as the current time's equilibrium."""
        if not self.mech_on:
            raise ConfigError("set_mechanics_state needs the mechanics on: call start_mechanics first")
        self.lat.set_state(u, v, self.ta_cube, t=self.t)
        if self.mechanics_mode == "implicit":
            self._start_implicit(np.asarray(u, np.float64), None if v is None else np.asarray(v, np.float64))
        self.mark_equilibrium_current()

    def mark_equilibrium_current(self) -> None:
        """In quasi-static mode: the lattice's state, set by the caller, is the equilibrium of the current
        time, so the next strain evaluation does not solve again (no-op in dynamic mode)."""
        self._qs_t = self.t if self.mechanics_mode == "quasistatic" else None

    def fiber_strain_nodes(self) -> np.ndarray:
        """Green-Lagrange fiber strain ``E_f`` at the mechanics nodes (mean of the adjacent cubes; with a
        mask, of the adjacent kept cubes, and 0 at a frozen node).

        Raises :class:`~emtaichi.mechanics.validity.StrainRangeError` when a cube's fiber strain is outside
        :attr:`fiber_stretch_range` (:meth:`check_strain_range`)."""
        ef = self.fiber_strain_cubes()
        if self.lat.masked:
            return Strain.node_average(ef, self.lat.geometry.cube_mask()).astype(self.np_dtype)
        return Strain.node_average(ef).astype(self.np_dtype)

    def fiber_strain_cubes(self) -> np.ndarray:
        """``E_f`` per mechanics cube (range-checked as :meth:`fiber_strain_nodes`; 0 on a cube the mask
        removes: its corners may be frozen and moving ones, no strain of the tissue)."""
        self._quasistatic_now()
        self.strain.compute()
        ef = self.strain.fiber_strain()
        if self.lat.masked:
            ef = np.where(self.lat.geometry.cube_mask(), ef, 0.0).astype(ef.dtype)
        self.check_strain_range(ef)
        return ef

    def check_strain_range(self, ef: np.ndarray | None = None) -> None:
        """Stop a run whose fiber strain has left the lattice's validity range, with one line.

        ``ef``: the cubes' ``E_f`` (default: computed now from the lattice's displacement). Raises
        :class:`~emtaichi.mechanics.validity.StrainRangeError` naming the cube farthest outside
        :attr:`fiber_stretch_range` (fiber stretch ``sqrt(1 + 2 E_f)``, 0.85 to 1.15 by default), its
        centre, the time, the step and how many cubes are outside; a non-finite ``E_f`` raises the
        watchdog's :class:`~emtaichi.core.watchdog.NonFiniteError` (one line too). Every strain evaluation
        (the output frames) calls it; a dynamic run stepped without frames calls it on its own cadence.
        """
        from emtaichi.mechanics.validity import StrainRangeError

        if self.fiber_stretch_range is None:
            return
        if ef is None:
            self.strain.compute()
            ef = self.strain.fiber_strain()
            if self.lat.masked:
                ef = np.where(self.lat.geometry.cube_mask(), ef, 0.0)
        ef = np.asarray(ef, np.float64)
        h = self.m * self.dx
        if not np.isfinite(ef).all():
            from emtaichi.core.watchdog import Watchdog

            Watchdog({"E_f": None}, spacing=(h, h, h), origin=self.mech_offset,
                     cells=("E_f",)).check_now(self.t, self.steps, E_f=ef)
        lo, hi = fiber_strain_range(self.fiber_stretch_range)
        out = (ef < lo) | (ef > hi)
        if not out.any():
            return
        idx = np.unravel_index(int(np.argmax(np.maximum(lo - ef, ef - hi))), ef.shape)
        v = float(ef[idx])
        at = ", ".join(f"{ax} = {(self.mech_offset[d] + (idx[d] + 0.5) * h) * 1e3:.4g} mm"
                       for d, ax in enumerate("xyz"))
        s_lo, s_hi = self.fiber_stretch_range
        raise StrainRangeError(
            f"fiber strain E_f = {v:+.4g} (fiber stretch {math.sqrt(max(0.0, 1.0 + 2.0 * v)):.4g}) in "
            f"mechanics cube [{', '.join(str(int(i)) for i in idx)}] ({at}) at t = {self.t:.6g} s, step "
            f"{self.steps} ({int(out.sum())} of {ef.size} cubes outside): outside the lattice's validity "
            f"range, fiber stretch {s_lo:g} to {s_hi:g} (E_f {lo:+.4g} to {hi:+.4g}; docs/hard_cases.md); "
            f"lower the active tension")

    def net_force_torque(self):
        """Sum of the internal forces (N) and their torque about the centroid (N m), f64 (free body: 0)."""
        f = self.lat.internal_force()
        x = self.lat.reference_positions() + self.lat.u.to_numpy().astype(np.float64)
        xc = x.reshape(-1, 3).mean(axis=0)
        F = f.reshape(-1, 3).sum(axis=0)
        T = np.cross(x.reshape(-1, 3) - xc, f.reshape(-1, 3)).sum(axis=0)
        return F, T


# -- the peak tension and its limit ----------------------------------------------------------------------
#: the tissue's peak tension over the point model's: diffusion lengthens the plateau a little (measured
#: +0.6 % in pulse_1d, +0.8 % in a 12 x 12 x 7 box at 0.5 mm; docs/hard_cases.md); 2 % covers both
TISSUE_PEAK_MARGIN = 1.02

_PEAK_PER_KT: dict = {}
_RANGE_TENSION: dict = {}


def _peak_tension_per_kt(karma: KarmaParams) -> float:
    """Peak of ``Ta / K_t`` over one point-model action potential from rest (forward Euler at
    ``tau_U / 20``, Python floats; about 10 ms, cached per parameter set)."""
    key = karma.replace(K_t=1.0)
    if key in _PEAK_PER_KT:
        return _PEAK_PER_KT[key]
    p = key
    dt = p.tau_U / 20.0
    U, v, ta = 3.0, 0.0, 0.0                # just excited (the stimuli raise U to 3)
    best = 0.0
    for _ in range(int(8.0 * p.tau_v / dt) + 1):
        h = U * U / (1.0 + math.exp(min(2.0 * (U - p.U_h), 700.0)))
        du = (-U + (p.U_star - v ** p.M) * h) / p.tau_U
        dv = ((p.v_max if U >= p.U_v else 0.0) - v) / p.tau_v
        chi = p.chi_high if U >= p.U_h else p.chi_low
        dta = chi * (U - ta)                # K_t = 1
        U, v, ta = U + dt * du, v + dt * dv, ta + dt * dta
        best = max(best, ta)
        if U < 0.1 and ta > U:              # back at rest, the tension relaxing: the peak is behind
            break
    if len(_PEAK_PER_KT) > 64:
        _PEAK_PER_KT.clear()
    _PEAK_PER_KT[key] = best
    return best


def tension_limit(lp: LatticeParams) -> tuple:
    """The largest active tension the coupled model accepts on lattice ``lp``, and why, as
    ``(limit, reason)``: the smaller of ``ta_max`` (the largest tension the lattice's stability bound
    covers) and :func:`~emtaichi.mechanics.validity.range_tension` (the tension that contracts a free lattice to
    the fiber stretch where its validity range ends: 0.1525 at p/E 3)."""
    from emtaichi.mechanics.validity import range_tension

    if lp.p_bar not in _RANGE_TENSION:
        _RANGE_TENSION[lp.p_bar] = range_tension(lp.p_bar)
    t_range = _RANGE_TENSION[lp.p_bar]
    lo = FIBER_STRETCH_RANGE[0]
    if lp.ta_max <= t_range:
        return lp.ta_max, (f"the lattice's ta_max, the largest tension its stability bound covers (a free "
                           f"lattice at p/E = {lp.p_bar:g} reaches the end of its validity range, fiber "
                           f"stretch {lo:g}, at {t_range:.4g}; docs/hard_cases.md)")
    return t_range, (f"the tension that contracts a free lattice at p/E = {lp.p_bar:g} to the fiber stretch "
                     f"{lo:g} where its validity range ends (docs/hard_cases.md)")


def peak_tension(karma: KarmaParams) -> float:
    """The largest active tension (``Ta / E``) the Karma model drives: the peak of one point-model action
    potential from rest (a beat from rest has the longest plateau; 0.0979 with the seed's table at Re 0.8,
    0.1088 at Re 1.0) times :data:`TISSUE_PEAK_MARGIN`. ``Ta`` is linear in ``K_t`` (its equation
    is, and U does not depend on it). The strict bound ``K_t U_peak`` (0.157 for the seed) is never
    approached: the plateau is far shorter than ``1 / chi_high``."""
    if karma.K_t == 0.0:
        return 0.0
    return karma.K_t * _peak_tension_per_kt(karma) * TISSUE_PEAK_MARGIN


__all__ += ["peak_tension", "tension_limit", "TISSUE_PEAK_MARGIN"]
