"""The shared logic of scene families: the 2D eigenstrain scenes, the 1D cable, the bar
characterisation of the lattice, focal pacing.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``, ``excitation``, ``mechanics``, ``plane2d``, ``coupled``, ``analysis``, ``record``, ``run``.
"""

MAY_IMPORT = ('core', 'excitation', 'mechanics', 'plane2d', 'coupled', 'analysis', 'record', 'run')
