"""Electromechanics: the excitation and the lattice stepped together by one fused kernel (or the
lattice solved quasi-statically at output frames), the restriction of the tension onto a coarse
mechanics lattice and the start of the mechanics.

Layer rule (checked by tests/test_layers.py): It may import from emtaichi only: ``core``, ``excitation``, ``mechanics``.
"""

MAY_IMPORT = ('core', 'excitation', 'mechanics')
