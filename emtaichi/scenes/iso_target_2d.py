"""iso_target_2d: target (focal pacing) waves in isotropic tissue: circular strain rings, no mechanical singularity.

Seed section "Two-dimensional FEM computations with analytically prescribed spiral and target wave
active force fields"; run logic and figure in :mod:`emtaichi.experiments.scenes2d`, docs in docs/eigenstrain2d.md.
"""

from dataclasses import dataclass

from emtaichi.experiments import scenes2d
from emtaichi.run.scene import Scene


@dataclass(frozen=True)
class Params(scenes2d.Params2D):
    pattern: str = scenes2d.pattern_param("target")
    fibers: str = scenes2d.fibers_param("iso")


scene = Scene("iso_target_2d", Params, scenes2d.run, quick={"cells": 64, "frames": 16},
              needs=scenes2d.needs, plot=lambda rec, summary: scenes2d.plot(rec, summary, Params),
              doc="target (focal pacing) waves in isotropic tissue: circular strain rings, no mechanical singularity")

if __name__ == "__main__":
    scene.main()
