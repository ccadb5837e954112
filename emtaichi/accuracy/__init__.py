"""What accuracy costs in time: the knobs of the study ``accuracy_cost``.

Each knob is a numerical choice a user makes (a grid spacing, a time step, a precision, a model
shortcut). A knob's function runs the same small problem at each of its settings and at a reference
setting, and returns one :class:`Row` per setting: the wall time of the part of the run the knob changes,
and the errors against the reference. The knob modules are

- :mod:`emtaichi.accuracy.solver2d`: the 2D quasi-static solver (cells, tolerance, frames per period);
- :mod:`emtaichi.accuracy.excitation`: the Karma excitation (dx, dt, f32, the tabulated h(U));
- :mod:`emtaichi.accuracy.mechanics`: the 3D lattice (dt, coarse lattice, C, D_e, f32, quasi-static).

The scene ``accuracy_cost`` gathers every knob's rows into one table, a Pareto figure (the primary error
against wall time, one curve per knob) and the presets' accuracy budget (docs/accuracy.md).

Layer rule (checked by tests/test_layers.py): it may import from emtaichi only: ``core``, ``excitation``, ``mechanics``, ``plane2d``, ``coupled``, ``analysis``, ``record``, ``run``, ``experiments``.
"""

MAY_IMPORT = ('core', 'excitation', 'mechanics', 'plane2d', 'coupled', 'analysis', 'record', 'run', 'experiments')

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable


_initialiser: "Callable[[str], Any] | None" = None


def set_initialiser(fn: "Callable[[str], Any] | None") -> None:
    """Set how knobs initialise Taichi: ``fn(precision)`` returns the ``taichi`` module, initialised.

    The scene passes its runner's ``ctx.init_taichi`` (the one place a scene calls ``ti.init``), the
    tests a fixture's. Knobs that compare precisions re-initialise between settings through it.
    """
    global _initialiser
    _initialiser = fn


def init_taichi(precision: str = "f64"):
    """Initialise Taichi for a knob's setting (see :func:`set_initialiser`); returns ``taichi``."""
    if _initialiser is None:
        raise RuntimeError("emtaichi.accuracy knobs need an initialiser: run them from the accuracy_cost "
                           "scene, or call emtaichi.accuracy.set_initialiser(fn) first")
    return _initialiser(precision)


@dataclass
class Row:
    """One setting of one knob.

    Attributes
    ----------
    knob : str
        ``group.name``, for example ``"mechanics.mech_coarsen"``.
    value : float or str
        The knob's setting (a number where the knob is numeric: the Pareto figure orders by it).
    wall_s : float
        Wall time of the work this setting changes (s), measured in this process.
    error : float
        The knob's primary error against its reference (relative, 1 = 100 %); 0 for the reference.
    metric : str
        What ``error`` measures, in words ("E_f relative L2", "CV along fibers, relative").
    errors : dict
        Every error measured for this setting, by name (relative unless the name ends in a unit,
        e.g. ``"position_mm"``, ``"count_agreement"`` as a fraction of frames).
    reference : bool
        True for the reference setting the others are compared with.
    note : str
        Anything a reader needs (what the reference is, a failure such as "no propagation").
    cost : dict
        Where the time went, by name (nodes, steps, a start-up wall time excluded from ``wall_s``).
    """

    knob: str
    value: Any
    wall_s: float
    error: float
    metric: str
    errors: dict = field(default_factory=dict)
    reference: bool = False
    note: str = ""
    cost: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["errors"] = {k: (float(v) if isinstance(v, (int, float)) else v) for k, v in self.errors.items()}
        return d


@dataclass(frozen=True)
class Knob:
    """A knob of the study: its name, its group and the function that measures it.

    ``run(quick)`` returns the rows (reference included). ``quick`` asks for the smallest problem that
    still exercises every setting (the tests use it).
    """

    name: str
    group: str
    run: Callable[[bool], list]
    reference: str = ""

    @property
    def key(self) -> str:
        return f"{self.group}.{self.name}"


class Stopwatch:
    """``with Stopwatch() as sw: ...`` then ``sw.wall``: wall seconds of the block."""

    def __enter__(self):
        self._t0 = time.perf_counter()
        self.wall = math.nan
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self._t0
        return False


def relative_l2(a, b) -> float:
    """``||a - b|| / ||b||`` over all entries (b the reference); nan when the reference is zero."""
    import numpy as np

    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    nb = float(np.linalg.norm(b))
    return float(np.linalg.norm(a - b) / nb) if nb > 0 else math.nan
