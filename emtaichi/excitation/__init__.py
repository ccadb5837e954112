"""The Karma excitation model (Taichi kernels and its numpy reference) and the stimuli that pace it.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``.
"""

MAY_IMPORT = ('core',)
