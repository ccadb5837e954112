"""Running a scene: the runner (run context, outputs, locks, signals), the one time loop
(:class:`~emtaichi.run.driver.Driver`), checkpoints, progress and worker processes.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``, ``analysis``, ``record``.
"""

MAY_IMPORT = ('core', 'analysis', 'record')
