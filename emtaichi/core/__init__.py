"""The ground floor: parameter dataclasses and their validation, units, fibers, presets, precision,
machine facts (memory, disk), the field-state helpers every subsystem's ``state_dict`` uses and the
non-finite watchdog over Taichi fields.

Layer rule (checked by tests/test_layers.py): It may import nothing of emtaichi but the package root (``__version__``).
"""

MAY_IMPORT = ()
