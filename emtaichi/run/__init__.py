"""Running a scene: the runner (run context, outputs, locks, signals), the one time loop
(:class:`~emtaichi.run.driver.Driver`), checkpoints, progress and worker processes.

The package is also callable: ``emtaichi.run("scroll_cube", out=..., **params)`` runs a scene from Python
and returns its record's path and summary (:func:`emtaichi.apps.api.run`, set up by ``emtaichi``'s
``__init__``).

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``, ``analysis``, ``record``.
"""

MAY_IMPORT = ('core', 'analysis', 'record')
