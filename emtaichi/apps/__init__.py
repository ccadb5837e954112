"""The command line: ``emtaichi run/list/info/plot`` (:mod:`~emtaichi.apps.cli`), ``emtaichi analyse``,
``emtaichi sweep`` and the registry of scenes by name.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``, ``excitation``, ``mechanics``, ``plane2d``, ``coupled``, ``analysis``, ``record``, ``run``, ``experiments``, ``accuracy``, ``scenes``.
"""

MAY_IMPORT = ('core', 'excitation', 'mechanics', 'plane2d', 'coupled', 'analysis', 'record', 'run', 'experiments', 'accuracy', 'scenes')
