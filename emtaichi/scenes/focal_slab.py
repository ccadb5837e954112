"""focal_slab: the seed's slab with rotating fibers, paced at the centre of its top surface.

``scroll_slab`` with fibers rotating 90 degrees through the wall (x at the bottom, y at the top) and the
S1-S2 protocol replaced by periodic pacing of a small region (3 dx half-width) at the centre of the top
surface: target waves, no electrical filament. The seed's figure "mechbreakup" e-f shows unpaired
mechanical filaments in this case and gives no period. The default, 0.14 s, paces the slab 1:1 over the
whole analysis window (1.05 to 1.55 s): from rest the second stimulus falls into the long first action
potential and is blocked, after which every stimulus from 120 to 230 ms captures; periods of 100 and
110 ms lock 2:1, and 1:1 from the very first beat needs 240 ms (the measured table in
docs/electromechanics.md, ``python scenes/focal_periods.py``). A shorter period puts more target
wavefronts in the slab at once. The run, records, analysis and figure are ``scroll_slab``'s.
"""

from dataclasses import dataclass

from emtaichi.core.config import param
from emtaichi.run.scene import Scene
from emtaichi.scenes.scroll_cube import needs, plot_for, run
from emtaichi.scenes.scroll_slab import QUICK
from emtaichi.scenes.scroll_slab import ThinCaseParams


@dataclass(frozen=True)
class Params(ThinCaseParams):
    protocol: str = param("focal", "focal (the default here: pacing at the top surface's centre, target "
                          "waves) or s1s2 (a scroll wave)", choices=("s1s2", "focal"))
    pacing_period: float = param(0.14, "focal pacing period: 1:1 over the analysis window from 120 ms on "
                                 "(one start-up block below 240 ms; 2:1 at 100 to 110 ms)", unit="s", gt=0.0)


scene = Scene("focal_slab", Params, run, needs=needs, plot=plot_for(Params), quick=QUICK,
              doc="the seed's slab, rotating fibers, paced at the top's centre: target waves, unpaired "
                  "mechanical filaments, no electrical one")

if __name__ == "__main__":
    scene.main()
