"""The mass-spring lattice: its description (geometry), its model parameters and the dynamic stepper
(lattice) with its numpy reference, the fiber strain, the quasi-static solver (quasistatic: the solve;
assembly: the sparse tangent; kept_tangent: the linear solves; twin: the Taichi forces; tangent and
multigrid: the matrix-free product and the multigrid; supports: rigid modes and supports), the modal
analysis (vibration) and the modal check (modal).

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``.
"""

MAY_IMPORT = ('core',)
