"""2D quasi-static mechanics: plane-stress elasticity with an eigenstrain and the analytic
active-tension patterns that drive it.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``.
"""

MAY_IMPORT = ('core',)
