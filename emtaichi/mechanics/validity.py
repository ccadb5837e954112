"""The lattice's validity range: the fiber stretch it was calibrated over, the errors that stop a run
outside it, and the uniaxial state of a free lattice under uniform tension (the hand-derived law the
range and the tension limit come from)."""

import math

from emtaichi.core.config import ConfigError

__all__ = ["FIBER_STRETCH_RANGE", "fiber_strain_range", "StrainRangeError", "TensionRangeError",
           "uniaxial_state", "range_tension"]


#: The lattice's validity range of the fiber stretch ``lambda_f = sqrt(1 + 2 E_f)``: engineering fiber
#: strain within -15 % to +15 %. It is the range over which the seed characterised the lattice
#: (``msm_bar``, docs/lattice.md) and over which its nominal stress in uniaxial stress departs by at most
#: 12 % from the linear law with the analytic E_v (0.878 of it at -15 %, 1.114 at +15 %, p/E 3); the
#: default ``ta_max`` 0.15 contracts a free lattice to 0.853 of its length, just inside. Beyond it the
#: lattice's response is the spring network's own, uncalibrated law, softening on to a collapse near
#: Ta = 0.35 to 0.40 (docs/hard_cases.md, "Large strain").
FIBER_STRETCH_RANGE = (0.85, 1.15)


def fiber_strain_range(stretch_range=FIBER_STRETCH_RANGE) -> tuple:
    """The Green-Lagrange fiber strain ``E_f = (lambda^2 - 1) / 2`` at the ends of a stretch range."""
    lo, hi = stretch_range
    return 0.5 * (lo * lo - 1.0), 0.5 * (hi * hi - 1.0)


class StrainRangeError(ConfigError):
    """The lattice's fiber strain left its validity range (:data:`FIBER_STRETCH_RANGE`); the message is
    one line naming the value, where and when, and what is allowed."""


class TensionRangeError(StrainRangeError):
    """The active tension asked of the lattice exceeds what its stability bound covers (``ta_max``); the
    message is one line naming the parameter, its value and what is allowed."""


def uniaxial_state(stretch: float, p_bar: float) -> tuple:
    """The lattice's homogeneous state under uniaxial stress along a lattice axis (x): the nominal
    stress over ``E`` and the lateral stretch at the axial ``stretch``.

    The affine state ``diag(l1, l2, l2)`` is an exact equilibrium of any free box under a uniform
    tension with fibers along x (every cube is in the same state and balanced on its own). Per unit cell
    (``k = a = 1``, ``E = 5/2``, ``p = p_bar E``) the springs store ``[(l1 - 1)^2 + 2 (l2 - 1)^2 +
    4 (d - sqrt 2)^2 + 2 (sqrt 2 l2 - sqrt 2)^2] / 2`` (``d = sqrt(l1^2 + l2^2)``, the xy and xz face
    diagonals); the penalty pushes the 4 body diagonals ``D = sqrt(l1^2 + 2 l2^2)`` apart with
    ``f_v = (sqrt 3 p / 4)(1 - l1 l2^2)``. The lateral stretch makes the generalized force on ``l2``
    vanish, and the nominal stress is the one on ``l1``; a uniform active tension ``Ta`` (whose pair
    force ``Ta E a^2`` is a nominal stress ``Ta E``) balances ``-Ta E``. Small strain: slope ``E_v``.
    """
    from scipy.optimize import brentq

    E, p, r2 = 2.5, p_bar * 2.5, math.sqrt(2.0)
    l1 = float(stretch)

    def forces(l2):
        d = math.sqrt(l1 * l1 + l2 * l2)
        D = math.sqrt(l1 * l1 + 2 * l2 * l2)
        fv = math.sqrt(3.0) * p / 4.0 * (1.0 - l1 * l2 * l2)
        g1 = (l1 - 1) + 4 * (d - r2) * l1 / d - 4 * fv * l1 / D
        g2 = 2 * (l2 - 1) + 4 * (d - r2) * l2 / d + 4 * (l2 - 1) - 8 * fv * l2 / D
        return g1, g2

    l2 = brentq(lambda x: forces(x)[1], 0.2, 5.0, xtol=1e-14)
    return forces(l2)[0] / E, l2


def range_tension(p_bar: float, stretch: float = FIBER_STRETCH_RANGE[0]) -> float:
    """The uniform active tension ``Ta`` (fibers along a lattice axis) that contracts a free lattice to
    ``stretch`` (default the validity range's lower end): ``-S(stretch) / E`` of
    :func:`uniaxial_state`; 0.1525 at p/E 3, 0.1339 at p/E 0."""
    return -uniaxial_state(stretch, p_bar)[0]


__all__ += ["FIBER_STRETCH_RANGE", "fiber_strain_range", "StrainRangeError", "TensionRangeError",
            "uniaxial_state", "range_tension"]
