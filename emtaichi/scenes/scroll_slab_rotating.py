"""scroll_slab_rotating: the seed's slab with fibers rotating through the wall, one scroll wave (Re 0.8).

``scroll_slab`` with the fibers turning 90 degrees from the bottom (x) to the top (y) surface: the seed's
figure of bent electromechanical filaments ("mechbreakup" a-b) and of the classified surface singularities
with rotating fibers ("elimination" b). The seed reports one central paired filament pair, bent by the
rotating anisotropy, surrounded by unpaired mechanical filaments. The run, records, analysis and figure
are ``scroll_slab``'s (docs/electromechanics.md); only the defaults differ.
"""

from dataclasses import dataclass

from emtaichi.run.scene import Scene
from emtaichi.scenes.scroll_cube import needs, plot_for, run
from emtaichi.scenes.scroll_slab import QUICK
from emtaichi.scenes.scroll_slab import ThinCaseParams


@dataclass(frozen=True)
class Params(ThinCaseParams):
    """scroll_slab's fields with the thin cases' defaults (fibers rotating, fast)."""


scene = Scene("scroll_slab_rotating", Params, run, needs=needs, plot=plot_for(Params), quick=QUICK,
              doc="the seed's slab, fibers rotating through the wall: one bent scroll (Re 0.8), paired and unpaired filaments")

if __name__ == "__main__":
    scene.main()
