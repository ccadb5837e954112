"""emtaichi: a Taichi lattice simulator of cardiac electromechanics.

Subpackages and modules (data flows one way: parameters -> physics -> analysis -> records):

- :mod:`emtaichi.core.config`  frozen, validated parameter dataclasses
- :mod:`emtaichi.core.fibers`  the one fiber description shared by excitation and mechanics
- :mod:`emtaichi.run.scene`   the scene runner (CLI options, records, figure, summary)
- :mod:`emtaichi.record`  HDF5 record of truth and the rerun streaming layer
- :mod:`emtaichi.analysis` Hilbert phase, singularities, classification (numpy only)
"""

__version__ = "0.1.0"
