"""scroll_slab: the seed's 4.5 x 4.5 x 1.2 cm slab with mechanics: one scroll (Re 0.8) or breakup (Re 1.0).

The slab of the paper's figures of a single scroll wave and of filament breakup ("Three-dimensional
Dynamics", docs/model.md): 150 x 150 x 40 nodes at a = 0.3 mm, the paper's S1-S2 protocol with S2 at
0.35 s, fibers along x or rotating through the wall (x at the bottom, y at the top), Re = 0.8 (one scroll)
or 1.0 (breakup into many). The same run as ``scroll_cube`` (its parameters, records, analysis and figure;
docs/electromechanics.md) with the slab's defaults: the ``balanced`` preset, the paper's single lattice,
quasi-static (19 minutes on 2 cores; ``--set preset=fast`` puts the mechanics lattice 3 a apart, minutes),
over the analysis window 1.1 to 1.5 s. The paper reports for the single scroll a central paired
electromechanical filament pair, with unpaired mechanical filaments around it (more of them, and bent, with
rotating fibers), and for Re = 1.0 a multiplication of electrical filaments with mechanical ones beside them.
The seed's other slab cases are thin presets of this scene: ``scroll_slab_rotating`` (rotating fibers),
``breakup_slab`` (rotating fibers, Re 1.0) and ``focal_slab`` (rotating fibers, focal pacing).
"""

from dataclasses import dataclass

from emtaichi.core import presets
from emtaichi.core import units
from emtaichi.core.config import param
from emtaichi.core.fibers import ROTATING_HELP
from emtaichi.run.scene import Scene
from emtaichi.scenes.scroll_cube import Params as CubeParams
from emtaichi.scenes.scroll_cube import check_fibers
from emtaichi.scenes.scroll_cube import needs, plot_for, run

def _mech_coarsen(default: int):
    return param(default, "mechanics lattice spacing in excitation spacings (1: the seed's one lattice)",
                 unit="1", ge=1, le=4)


def _mechanics_mode(default: str):
    return param(default, "auto (quasistatic where the modal check finds the load's quasi-static error within "
                 "5 % of the strain: one straight scroll with fibers along x, not rotating fibers, breakup or "
                 "pacing; dynamic otherwise), dynamic (inertia and damping, the seed, explicit substeps), "
                 "quasistatic (the equilibrium of each frame: the limit the seed intends) or implicit (the "
                 "dynamics in implicit Newmark steps chosen for accuracy)",
                 choices=("auto", "dynamic", "quasistatic", "implicit"))


@dataclass(frozen=True)
class Params(CubeParams):
    preset: str = param("balanced", "numerical preset (docs/accuracy.md): balanced (the default here: the "
                        "seed's single lattice, quasi-static: the limit the seed intends, 19 min and "
                        "7.3 GB on 2 cores), fast (mechanics at 3a, minutes, outside the accuracy budget: "
                        "E_f's fluctuation 45 % off the single lattice, filaments moved by about 4 cells) or "
                        "seed; a --set of one of its parameters overrides it", choices=presets.NAMES)
    nx: int = param(150, "nodes along x", ge=8, le=400)
    ny: int = param(150, "nodes along y", ge=8, le=400)
    nz: int = param(40, "nodes along z (through the wall)", ge=3, le=200)
    mech_coarsen: int = _mech_coarsen(1)
    t_s2: float = param(0.35, "S2 time (x < L/2 depolarised)", unit="s", gt=0.0)
    t_mech: float = param(1.05, "mechanics starts (from its equilibrium under the tension then)",
                          unit="s", ge=0.0)
    t_analysis: float = param(1.1, "first analysed frame; as long before t_end is dropped too (Hilbert "
                              "edge artefacts)", unit="s", ge=0.0)
    t_end: float = param(1.55, "simulated time", unit="s", gt=0.0, le=100.0)
    mechanics_mode: str = _mechanics_mode("quasistatic")


Params.PRESETS = presets.SLAB


#: the thin cases' balanced run on 2 cores, minutes (one run each, the rotating one on the quiet machine:
#: the README's slab table)
THIN_BALANCED_MIN = "21 to 41"


@dataclass(frozen=True)
class ThinCaseParams(Params):
    """The slab's thin cases (scroll_slab_rotating, breakup_slab, focal_slab): fibers rotating through the
    wall, and ``fast`` by default (with its mechanics lattice 3a apart, dynamic), since their ``balanced``
    (the single lattice, quasi-static) takes longer than the 20 minutes a default run may, where
    ``scroll_slab``'s takes 19."""

    preset: str = param("fast", "numerical preset (docs/accuracy.md): fast (the default here: mechanics at 3a, "
                        "minutes, outside the accuracy budget: E_f's fluctuation 45 % off the single lattice), "
                        f"balanced (the seed's single lattice, quasi-static: the limit the seed intends, "
                        f"{THIN_BALANCED_MIN} min on 2 cores) or seed (dynamic, hours)",
                        choices=presets.NAMES)
    mech_coarsen: int = _mech_coarsen(3)
    mechanics_mode: str = _mechanics_mode("dynamic")
    fibers: str = param("rotating", "fiber architecture; " + ROTATING_HELP, check=check_fibers,
                        allowed="x, y, degrees, rotating[:B:T]")

#: the tests' small slab (every scene of the slab family): 9 nodes through the wall, so the coarse
#: lattice keeps 4 cubes (with 2, rotating fibers curl the thin bilayer so far that the start's
#: equilibrium does not converge)
QUICK = {"nx": 40, "ny": 40, "nz": 9, "dx": 0.5 * units.MM, "mech_coarsen": 2, "t_s2": 0.25,
         "t_mech": 0.5, "t_analysis": 0.52, "t_end": 0.6, "output_dt": 2.5 * units.MS}

scene = Scene("scroll_slab", Params, run, needs=needs, plot=plot_for(Params), quick=QUICK,
              doc="the seed's 4.5 cm slab with mechanics (the seed's single lattice by default): one scroll (Re 0.8) "
                  "or breakup (Re 1.0), fibers x or rotating")

if __name__ == "__main__":
    scene.main()
