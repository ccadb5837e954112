"""The mass-spring lattice: its model parameters and geometry, the dynamic stepper and its numpy
reference, the fiber strain, the quasi-static solver (sparse tangent, multigrid, supports) and
the modal analysis.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``.
"""

MAY_IMPORT = ('core',)
