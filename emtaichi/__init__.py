"""emtaichi: a Taichi lattice simulator of cardiac electromechanics.

Folders by domain (docs/architecture.md; each one's ``__init__`` states what it may import). Data flows
one way: parameters -> physics -> analysis -> records.

- :mod:`emtaichi.core`: parameters and their validation, units, fibers, presets, machine facts
- :mod:`emtaichi.excitation`, :mod:`emtaichi.mechanics`, :mod:`emtaichi.plane2d`: the physics
- :mod:`emtaichi.coupled`: excitation and mechanics stepped together
- :mod:`emtaichi.analysis`: phase, singularities, filaments, classification (arrays only)
- :mod:`emtaichi.record`: the HDF5 record of truth, rerun recordings, observers
- :mod:`emtaichi.run`: the scene runner, the one time loop, checkpoints
- :mod:`emtaichi.experiments`, :mod:`emtaichi.accuracy`, :mod:`emtaichi.scenes`: scene families, the
  accuracy study, the scenes
- :mod:`emtaichi.apps`: the command line and the Python API

The Python API: ``emtaichi.run(NAME, out=..., quick=..., **params)`` runs a scene as ``emtaichi run``
does and returns its record's path and summary (:func:`emtaichi.apps.api.run`);
``emtaichi.open(path)`` gives a record's fields, grids, tables and summary as arrays
(:func:`emtaichi.record.arrays.open_arrays`)::

    import emtaichi
    path, summary = emtaichi.run("scroll_cube", preset="fast", quick=True, out="fields/api")
    rec = emtaichi.open(path)
"""

import importlib
import sys
import types

__version__ = "0.1.0"

import emtaichi.run  # noqa: E402  (the package, its __init__ only: made callable below)


class _CallableRun(types.ModuleType):
    """The package ``emtaichi.run``, which is also the function ``emtaichi.run(NAME, ...)``: Python sets
    the attribute ``emtaichi.run`` to the package when any of its modules is imported, so the function
    is the package's ``__call__`` (:func:`emtaichi.apps.api.run`)."""

    def __call__(self, scene, *args, **kwargs):
        # imported on first use (PEP 562 style) so ``import emtaichi`` stays light
        return importlib.import_module("emtaichi.apps.api").run(scene, *args, **kwargs)


sys.modules["emtaichi.run"].__class__ = _CallableRun


def __getattr__(name):
    if name == "open":   # emtaichi.open(path): a record as arrays
        return importlib.import_module("emtaichi.record.arrays").open_arrays
    raise AttributeError(f"module 'emtaichi' has no attribute {name!r}")
