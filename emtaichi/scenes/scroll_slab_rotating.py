"""scroll_slab_rotating: the seed's slab with fibers rotating through the wall, one scroll wave (Re 0.8).

``scroll_slab`` with the fibers turning 90 degrees from the bottom (x) to the top (y) surface: the seed's
figure of bent electromechanical filaments ("mechbreakup" a-b) and of the classified surface singularities
with rotating fibers ("elimination" b). The seed reports one central paired filament pair, bent by the
rotating anisotropy, surrounded by unpaired mechanical filaments. The run, records, analysis and figure
are ``scroll_slab``'s (docs/electromechanics.md); only the defaults differ.
"""

from dataclasses import dataclass

from emtaichi.core.config import param
from emtaichi.core.fibers import ROTATING_HELP
from emtaichi.run.scene import Scene
from emtaichi.scenes.scroll_cube import check_fibers
from emtaichi.scenes.scroll_cube import needs, plot_for, run
from emtaichi.scenes.scroll_slab import QUICK
from emtaichi.scenes.scroll_slab import Params as SlabParams
from emtaichi.scenes.scroll_slab import thin_case_mech_coarsen, thin_case_mechanics_mode, thin_case_preset


@dataclass(frozen=True)
class Params(SlabParams):
    preset: str = thin_case_preset()
    mech_coarsen: int = thin_case_mech_coarsen()
    mechanics_mode: str = thin_case_mechanics_mode()
    fibers: str = param("rotating", "fiber architecture; " + ROTATING_HELP, check=check_fibers,
                        allowed="x, y, degrees, rotating[:B:T]")


scene = Scene("scroll_slab_rotating", Params, run, needs=needs, plot=plot_for(Params), quick=QUICK,
              doc="the seed's slab, fibers rotating through the wall: one bent scroll (Re 0.8), paired and unpaired filaments")

if __name__ == "__main__":
    scene.main()
