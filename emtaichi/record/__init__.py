"""Recording: the HDF5 record of truth, rerun recordings for headless review, the observers that
record a run's state on a cadence, the JSON summary and a movie analysis's files.

Layer rule (checked by tests/test_layers.py): it may import from emtaichi only: ``core``, ``analysis``.
"""

MAY_IMPORT = ('core', 'analysis')
