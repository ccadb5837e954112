"""Tracked singularities and filaments (emtaichi.analysis.tracks), against known trajectories.

- Two counter-rotating phase singularities (a +1 and a -1 circling a common centre, the core of a
  figure-of-eight reentry) in a synthetic phase movie, found by the analysis' own line integral: two
  tracks, one per charge, each following its circle within half a cell.
- Two singularities of one charge on straight lines that cross closer than they move per frame: the
  assignment with predicted positions keeps their IDs (the nearest neighbour would swap them).
- A pair created, drifting apart, and annihilated; one leaving through the boundary; one present from
  the first frame: births and deaths classified as pair, boundary and movie.
- Two drifting straight 3D filaments: two filament tracks.
"""
import numpy as np
import pytest

from emtaichi.analysis.tracks import EVENTS, track_filaments, track_points, track_summary
from emtaichi.core.config import ConfigError

N = 48
XS = np.linspace(-1.0, 1.0, N)
H = float(XS[1] - XS[0])
SING = [("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i4")]


def _rotating_pair(frames=24, radius=0.45, omega=2 * np.pi / 24):
    X, Y = np.meshgrid(XS, XS, indexing="ij")
    phase, truth = [], []
    for f in range(frames):
        a = omega * f
        p1 = (radius * np.cos(a), radius * np.sin(a))          # +1
        p2 = (-radius * np.cos(a), -radius * np.sin(a))        # -1
        z = ((X - p1[0]) + 1j * (Y - p1[1])) * np.conj((X - p2[0]) + 1j * (Y - p2[1]))
        phase.append(np.angle(z))
        truth.append((p1, p2))
    return np.array(phase), truth


def test_counter_rotating_singularities_keep_their_tracks():
    from emtaichi.analysis.singularities import find_singularities

    phase, truth = _rotating_pair()
    sing = find_singularities(phase, np.ones_like(phase), coords=(XS, XS))
    assert np.array_equal(np.bincount(sing["frame"]), np.full(len(truth), 2))
    # the circle moves 2 pi 0.45 / 24 = 0.12 per frame, about 3 cells
    track_of, tracks = track_points(sing, max_step=6 * H)
    assert tracks.size == 2 and sorted(tracks["charge"]) == [-1, 1]
    for tr in tracks:
        rows = np.nonzero(track_of == tr["track"])[0]
        assert tr["frames"] == len(truth) and tr["birth"] == EVENTS.index("movie") == tr["death"]
        k = 0 if tr["charge"] == 1 else 1
        expect = np.array([truth[f][k] for f in sing["frame"][rows]])
        assert np.all(np.abs(np.stack([sing["x"][rows], sing["y"][rows]], 1) - expect) <= 0.5 * H + 1e-12)
        # its path is the circle's arc: 23 chords of 2 r sin(omega / 2), within the cell-size jitter
        assert tr["path_length"] == pytest.approx(23 * 2 * 0.45 * np.sin(np.pi / 24), rel=0.15)


def test_crossing_tracks_keep_their_ids():
    """A moves +x, B moves -x, one row 0.1 apart in y; per frame each moves 0.3, so at the crossing
    each is nearer the other's last position than its own: only the prediction keeps them apart."""
    rows = []
    for f in range(10):
        rows.append((f, -1.35 + 0.3 * f, 0.0, 1))   # A
        rows.append((f, 1.35 - 0.3 * f, 0.1, 1))    # B
    tab = np.array(rows, dtype=SING)
    track_of, tracks = track_points(tab, max_step=0.5)
    assert tracks.size == 2
    a, b = track_of[0::2], track_of[1::2]
    assert len(set(a)) == 1 and len(set(b)) == 1 and a[0] != b[0]
    np.testing.assert_allclose(tracks["displacement"], 2.7)


def test_births_and_deaths_by_kind():
    rows = [(f, -0.8, 0.0, 1) for f in range(20)]                       # there from the first frame
    for f in range(5, 16):                                               # a pair: created, apart, back
        d = 0.05 + 0.04 * min(f - 5, 15 - f)
        rows += [(f, 0.2 - d, 0.5, 1), (f, 0.2 + d, 0.5, -1)]
    rows += [(f, 0.5 + 0.1 * f, -0.5, -1) for f in range(3, 8)]         # leaves through x = 1.2
    tab = np.array(rows, dtype=SING)
    _, tracks = track_points(tab, n_frames=20, max_step=0.2, pair_distance=0.15,
                             bounds=[(-1.2, 1.2), (-1.2, 1.2)], edge=0.15)
    kind = lambda v: EVENTS[int(v)]   # noqa: E731
    by_x0 = {round(float(t["x0"]), 2): t for t in tracks}
    assert tracks.size == 4
    assert (kind(by_x0[-0.8]["birth"]), kind(by_x0[-0.8]["death"])) == ("movie", "movie")
    for x0 in (0.15, 0.25):
        assert (kind(by_x0[x0]["birth"]), kind(by_x0[x0]["death"])) == ("pair", "pair")
    leaving = by_x0[0.8]
    assert kind(leaving["birth"]) == "other" and kind(leaving["death"]) == "boundary"
    s = track_summary(tracks, dt=0.01)
    assert s["births"] == {"pair": 2, "boundary": 0, "movie": 1, "other": 1, "none": 0}
    assert s["deaths"] == {"pair": 2, "boundary": 1, "movie": 1, "other": 0, "none": 0}
    assert s["all"]["lifetime_frames_max"] == 20


def test_a_periodic_movie_closes_its_loops():
    """One period of a movie (the 2D scenes' patterns): a singularity going round a closed loop is one
    track that never starts or ends (its path the loop's polygon, all its chords); a track reaching
    the last frame that goes on as another first-frame track is joined to it a period later; two
    singularities that take each other's places over a period are one closed track of two periods."""
    T = 12
    a = 2 * np.pi * np.arange(T) / T
    loop = [(f, 0.3 * np.cos(a[f]), 0.3 * np.sin(a[f]), 1) for f in range(T)]
    # -1 drifting right across the end of the period: frames 8..11 then 0..3, one track
    drift = [(f, -0.9 + 0.05 * ((f - 8) % T), 0.8, -1) for f in list(range(8, T)) + list(range(0, 4))]
    # two +1 on a circle, half a turn apart, turning half a turn per period: they swap
    swap = [(f, 0.7 + 0.1 * np.cos(np.pi * f / T + k * np.pi), -0.7 + 0.1 * np.sin(np.pi * f / T + k * np.pi), 1)
            for f in range(T) for k in (0, 1)]
    tab = np.array(loop + drift + swap, dtype=SING)
    track_of, tracks = track_points(tab, n_frames=T, max_step=0.2, periodic=True)
    assert tracks.size == 3
    t_loop = tracks[track_of[0]]
    assert t_loop["closed"] and EVENTS[t_loop["birth"]] == EVENTS[t_loop["death"]] == "none"
    assert t_loop["frames"] == T and t_loop["path_length"] == pytest.approx(T * 2 * 0.3 * np.sin(np.pi / T))
    t_drift = tracks[track_of[T]]
    assert not t_drift["closed"] and t_drift["frames"] == 8
    assert (t_drift["birth_frame"], t_drift["death_frame"]) == (8, 3)
    assert t_drift["displacement"] == pytest.approx(0.35)
    t_swap = tracks[track_of[-1]]
    assert t_swap["closed"] and t_swap["frames"] == 2 * T and len(set(track_of[T + 8:])) == 1
    # the same movie taken as not periodic: the loop and the drift are cut at its ends
    _, plain = track_points(tab, n_frames=T, max_step=0.2)
    assert plain.size == 5 and not plain["closed"].any()


def test_paired_and_unpaired_tracks_are_summarised_apart():
    dt = [("frame", "i4"), ("x", "f8"), ("y", "f8"), ("charge", "i4"), ("paired", "?")]
    rows = [(f, 0.0, 0.0, 1, True) for f in range(10)] + [(f, 0.5, 0.02 * f, -1, False) for f in range(4)]
    _, tracks = track_points(np.array(rows, dtype=dt), max_step=0.1)
    s = track_summary(tracks, dt=0.5)
    assert s["paired"]["tracks"] == 1 and s["paired"]["lifetime_median"] == 5.0
    assert s["unpaired"]["tracks"] == 1 and s["unpaired"]["path_length_median"] == pytest.approx(0.06)


def test_drifting_filaments_are_two_tracks():
    dt = [("frame", "i4"), ("filament", "i4"), ("point", "i4"), ("x", "f8"), ("y", "f8"), ("z", "f8")]
    rows = []
    for f in range(8):
        for k, (x, vx) in enumerate(((0.2, 0.02), (0.8, -0.01))):
            for p, z in enumerate(np.linspace(0, 0.3, 5)):
                rows.append((f, k if f % 2 else 1 - k, p, x + vx * f, 0.5, z))   # filament ids swap
    track_of, tracks = track_filaments(np.array(rows, dtype=dt), max_step=0.1)
    assert tracks.size == 2 and np.all(tracks["frames"] == 8)
    first = {track_of[(f, (0 if f % 2 else 1))] for f in range(8)}        # the filament starting at 0.2
    assert len(first) == 1


def test_a_track_missed_for_one_frame_goes_on_with_max_gap_1():
    """A singularity moving 0.1 per frame along x, missing in frame 4 (what max_gap=1, every caller's
    setting, is for): one track of 9 frames whose displacement is the 0.9 it moved; the prediction
    across the gap is the constant-velocity one (0.2 further), so a second singularity of the same
    charge 0.03 from the track's last position (where a predictor without the velocity would link,
    links up to 0.15) starts its own track. Missed for two frames, or with max_gap=0, the track is cut in two."""
    def rows(missing):
        r = [(f, -0.5 + 0.1 * f, 0.0, 1) for f in range(10) if f not in missing]
        return r + [(f, -0.2, 0.03, 1) for f in range(5, 10)]     # where the mover was in frame 3
    tab = np.array(rows({4}), dtype=SING)
    track_of, tracks = track_points(tab, n_frames=10, max_step=0.15, max_gap=1)
    assert tracks.size == 2
    mover = tracks[track_of[0]]
    assert mover["frames"] == 9 and (mover["birth_frame"], mover["death_frame"]) == (0, 9)
    assert mover["displacement"] == pytest.approx(0.9)
    assert len(set(track_of[:9])) == 1 and len(set(track_of[9:])) == 1 and track_of[9] != track_of[0]
    assert track_points(tab, n_frames=10, max_step=0.15, max_gap=0)[1].size == 3
    assert track_points(np.array(rows({4, 5}), dtype=SING), n_frames=10, max_step=0.15,
                        max_gap=1)[1].size == 3


def _line(f, k, x, z0, z1, n=6):
    return [(f, k, p, x, 0.5, z) for p, z in enumerate(np.linspace(z0, z1, n))]


def test_a_filament_that_splits_and_merges():
    """A straight filament (x = 0.5, z from 0 to 0.3) splits in frame 3: its lower half stays, its upper
    half jumps 0.05 in x and drifts on; they merge again in frame 6. The lower half is nearer the whole
    filament (symmetric mean distance 0.03 against 0.07), so it continues the track through the split
    and the merge: one track over all 9 frames, one born at the split (3) that dies at the merge (5)."""
    dt = [("frame", "i4"), ("filament", "i4"), ("point", "i4"), ("x", "f8"), ("y", "f8"), ("z", "f8")]
    rows = []
    for f in range(9):
        if 3 <= f <= 5:
            rows += _line(f, 0, 0.5, 0.0, 0.12, 3) + _line(f, 1, 0.55 + 0.005 * (f - 3), 0.18, 0.3, 3)
        else:
            rows += _line(f, 0, 0.5, 0.0, 0.3)
    track_of, tracks = track_filaments(np.array(rows, dtype=dt), max_step=0.1, max_gap=1)
    assert tracks.size == 2
    whole = tracks[track_of[(0, 0)]]
    assert (whole["birth_frame"], whole["death_frame"], whole["frames"]) == (0, 8, 9)
    assert all(track_of[(f, 0)] == whole["track"] for f in range(9))
    upper = tracks[track_of[(3, 1)]]
    assert (upper["birth_frame"], upper["death_frame"], upper["frames"]) == (3, 5, 3)


def test_refusals():
    with pytest.raises(ConfigError, match="max_step"):
        track_points(np.zeros(0, dtype=SING), max_step=0.0)
    with pytest.raises(ConfigError, match="max_gap"):
        track_points(np.zeros(0, dtype=SING), max_gap=-1)
    with pytest.raises(ConfigError, match="frame, x, y and charge"):
        track_points(np.zeros(2, dtype=[("frame", "i4"), ("x", "f8")]))
