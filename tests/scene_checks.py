"""Checks the 3D scenes' tests share (a helper module, not a test file)."""

import numpy as np


def assert_largest_beat_starts_at_the_paced_top_centre(t_act, grid, cfg):
    """The record's largest beat (the activation map of the beat that reaches most nodes) starts within a
    frame and the 2 ms stimulus of a pacing time, within 3 cells of the top surface's centre, where the
    focal protocol paces (so a run without a wave, which has no filament either, fails)."""
    beat = t_act[int(np.argmax(np.isfinite(t_act).sum(axis=(1, 2, 3))))]
    first = float(np.nanmin(beat))
    lag = first - round(first / cfg["pacing_period"]) * cfg["pacing_period"]
    assert 0.0 <= lag <= 2e-3 + cfg["output_dt"], first
    where = np.unravel_index(int(np.nanargmin(beat)), beat.shape)
    centre = (grid[0].mean(), grid[1].mean(), grid[2].max())
    for g, i, c in zip(grid, where, centre):
        assert abs(g[i] - c) <= 3 * cfg["dx"] * (1 + 1e-9), (where, first)
