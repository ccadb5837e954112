"""breakup_slab: the seed's slab with rotating fibers at Re 1.0: scroll-wave breakup.

``scroll_slab`` with fibers rotating 90 degrees through the wall (x at the bottom, y at the top) and the
steeper restitution Re = 1.0, under which the scroll breaks up into many filaments: the seed's figure
"mechbreakup" c-d and "elimination" c. The seed reports many electrical filaments, less tightly
co-located with mechanical ones than for the single scroll but many still paired, and a classifier that
still selects the paired surface singularities "reasonably". The run, records, analysis and figure are
``scroll_slab``'s (docs/electromechanics.md); only the defaults differ.
"""

from dataclasses import dataclass

from emtaichi.core.config import param
from emtaichi.run.scene import Scene
from emtaichi.scenes.scroll_cube import needs, plot_for, run
from emtaichi.scenes.scroll_slab import QUICK
from emtaichi.scenes.scroll_slab import ThinCaseParams


@dataclass(frozen=True)
class Params(ThinCaseParams):
    Re: float = param(1.0, "restitution parameter (1.0: breakup; 0.8: one stable scroll)", unit="1", gt=0.0,
                      le=20.0)


scene = Scene("breakup_slab", Params, run, needs=needs, plot=plot_for(Params), quick=QUICK,
              doc="the seed's slab, rotating fibers, Re 1.0: scroll-wave breakup into many electrical and mechanical filaments")

if __name__ == "__main__":
    scene.main()
