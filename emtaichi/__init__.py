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
- :mod:`emtaichi.apps`: the command line
"""

__version__ = "0.1.0"
