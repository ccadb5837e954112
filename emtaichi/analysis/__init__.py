"""Phase and singularity analysis on numpy arrays (no taichi): see the module docstrings.

- :mod:`emtaichi.analysis.phase`: Hilbert phase and amplitude, analysis windows, streaming.
- :mod:`emtaichi.analysis.singularities`: line-integral singularities, contour tips, classification,
  pairing, precision/recall.
- :mod:`emtaichi.analysis.pipeline`: the whole analysis of one record (mech and elec) in one call.
- :mod:`emtaichi.analysis.movie`: the analysis of any strain movie (``emtaichi analyse``) on arrays.
- :mod:`emtaichi.analysis.ep_measure`: conduction velocity, action potential duration, rotation period.

Arrays in, arrays out: no files. Layer rule (checked by tests/test_layers.py): it may import from
emtaichi only: ``core``.
"""
MAY_IMPORT = ('core',)

from emtaichi.analysis.phase import hilbert_phase  # noqa: F401
from emtaichi.analysis.singularities import find_singularities, find_tips  # noqa: F401
