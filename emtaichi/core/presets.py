"""The numerical presets of the 3D scenes: ``--set preset=fast|balanced|seed``.

Each preset is a bundle of numerical knobs (the time steps, the mechanics lattice, the precision, the
mechanics mode), never of tissue parameters. What each costs and changes was measured by the scene
``accuracy_cost`` (docs/accuracy.md); ``balanced`` meets the accuracy budget stated there:

- ``seed``: the seed's own steps, excitation 0.2 ms and mechanics 3.27 us, on one lattice, in f64 (the
  study's reference for the mechanics);
- ``balanced``: excitation 0.1 ms, the single lattice in f32. On the cube quasi-static (the multigrid's
  equilibrium at each frame) where the modal check finds the load's quasi-static error within 5 % of the
  strain, dynamic at 0.9 of its stability bound where it does not (emtaichi.mechanics.modal); on the
  slab quasi-static in every case: the limit the seed intends (at its estimated C = 353 m/s every slab
  case is quasi-static), against which the C = 5 m/s lattice's plate ringing is the seed's shortcut's
  error, not balanced's (docs/accuracy.md);
- ``fast``: as balanced with the mechanics on a lattice 2a (the cube) or 3a (the slab) apart: several
  times cheaper, outside the budget (the mechanical filaments move by one to four cells).
"""

from emtaichi.core import units

NAMES = ("fast", "balanced", "seed")

#: the coupled scenes (scroll_cube)
CUBE = {
    "fast": {"dt": 0.1 * units.MS, "dt_mech": 0.0, "mech_coarsen": 2, "precision": "f32",
             "mechanics_mode": "dynamic"},
    "balanced": {"dt": 0.1 * units.MS, "dt_mech": 0.0, "mech_coarsen": 1, "precision": "f32",
                 "mechanics_mode": "auto"},
    "seed": {"dt": 0.2 * units.MS, "dt_mech": 3.27e-6, "mech_coarsen": 1, "precision": "f64",
             "mechanics_mode": "dynamic"},
}

#: the slab (scroll_slab): fast puts the mechanics 3a apart (minutes; the thin cases' default); balanced,
#: the single lattice, is quasi-static in every case (scroll_slab's default: 19 min and 7.3 GB on the quiet
#: 2-core machine; the thin cases 21 to 41 min, where the dynamic lattice would take hours)
SLAB = {**CUBE, "fast": {**CUBE["fast"], "mech_coarsen": 3},
        "balanced": {**CUBE["balanced"], "mechanics_mode": "quasistatic"}}

#: excitation only (scroll_3d_ep): the time step and the precision
EXCITATION = {"fast": {"dt": 0.2 * units.MS, "precision": "f32"},
              "balanced": {"dt": 0.1 * units.MS, "precision": "f32"},
              "seed": {"dt": 0.2 * units.MS, "precision": "f64"}}

#: what the mechanics lattice m a costs in accuracy against the single lattice, as accuracy_cost measured
#: it (docs/accuracy.md, the study's cube at 0.5 mm; the slab's lattice at 3 a is 0.9 mm apart, near the
#: box's 2a): E_f's fluctuation error, the fraction of frames whose mechanical filament count is the
#: single lattice's, and the filaments' median displacement in excitation cells
COARSEN_COST = {2: {"E_f_fluctuation_error": 0.25, "filament_counts_equal": 0.34, "position_cells": 1.7},
                3: {"E_f_fluctuation_error": 0.45, "filament_counts_equal": 0.10, "position_cells": 3.7},
                4: {"E_f_fluctuation_error": 0.59, "filament_counts_equal": 0.05, "position_cells": 4.4}}


def accuracy_note(mech_coarsen: int) -> dict | None:
    """What a run's mechanics lattice costs in accuracy (None on the single lattice, inside the budget)."""
    c = COARSEN_COST.get(int(mech_coarsen))
    if c is None:
        return None
    return {"within_budget": False, "mech_coarsen": int(mech_coarsen), **c,
            "text": (f"mechanics at {mech_coarsen} a: outside the accuracy budget; against the single "
                     f"lattice E_f's fluctuation is {c['E_f_fluctuation_error']:.0%} off, the mechanical "
                     f"filament count equal in {c['filament_counts_equal']:.0%} of frames and filaments "
                     f"moved by {c['position_cells']:g} cells (accuracy_cost, docs/accuracy.md)")}
