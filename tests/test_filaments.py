"""3D filaments: straight and tilted scroll waves, a scroll ring, orientation."""
import numpy as np

from emtaichi.analysis.filaments import face_windings, filaments_table, find_filaments, pair_filaments

XS = np.linspace(-1.0, 1.0, 21)
YS = np.linspace(-1.0, 1.2, 23)
ZS = np.linspace(0.0, 0.9, 10)
X, Y, Z = np.meshgrid(XS, YS, ZS, indexing="ij")


def test_straight_scroll_one_filament_boundary_to_boundary_along_plus_z():
    x0, y0 = 0.23, -0.17
    ph = np.arctan2(Y - y0, X - x0)[None]          # charge +1 in every z-slice
    fil = find_filaments(ph, coords=(XS, YS, ZS))
    assert len(fil) == 1
    f = fil[0]
    assert not f.closed and f.ends == ("boundary", "boundary")
    assert f.points.shape[0] == ZS.size
    # oriented along +z (right-hand rule: phase increases counter-clockwise looking down -z)
    assert np.all(np.diff(f.points[:, 2]) > 0)
    # a circular vortex in every slice: its four phases fix it exactly (phase-only input)
    assert np.allclose(f.points[:, 0], x0, atol=1e-12) and np.allclose(f.points[:, 1], y0, atol=1e-12)


def test_tilted_scroll_follows_its_axis():
    x0 = -0.27 + 0.5 * Z                             # axis drifts in x with z (off the nodes)
    z = (X - x0) + 1j * (Y - 0.04)                   # linear in x, y and z: linear on every face
    fil = find_filaments(np.angle(z)[None], np.abs(z)[None], coords=(XS, YS, ZS))
    assert len(fil) == 1 and fil[0].ends == ("boundary", "boundary")
    p = fil[0].points
    # with the amplitude every crossing (z-faces and the x-faces where the axis leans) is on the axis
    # to round-off; the x-faces see an elliptic vortex (axis ratio 2), which phases alone cannot fix
    assert np.any(np.abs(p[:, 2] - np.round(p[:, 2] / 0.1) * 0.1) > 1e-3)   # some off the z-slices
    assert np.all(np.abs(p[:, 0] - (-0.27 + 0.5 * p[:, 2])) < 1e-12)
    assert np.all(np.abs(p[:, 1] - 0.04) < 1e-12)
    q = find_filaments(np.angle(z)[None], coords=(XS, YS, ZS))[0].points
    assert np.all(np.abs(q[:, 0] - (-0.27 + 0.5 * q[:, 2])) < 0.5 * 0.1)   # within half a cell


def test_scroll_ring_closes_on_itself():
    R, zc = 0.5, 0.45
    rho = np.hypot(X, Y)
    ph = np.arctan2(Z - zc, rho - R)[None]
    fil = find_filaments(ph, coords=(XS, YS, ZS))
    assert len(fil) == 1 and fil[0].closed and fil[0].ends is None
    p = fil[0].points
    assert np.allclose(np.hypot(p[:, 0], p[:, 1]), R, atol=0.06)
    assert np.allclose(p[:, 2], zc, atol=0.06)
    assert abs(fil[0].length - 2 * np.pi * R) < 0.2 * 2 * np.pi * R


def test_windings_conserved_in_every_cube():
    rng = np.random.default_rng(3)
    ph = rng.uniform(-np.pi, np.pi, size=(2, 6, 7, 5))
    Wx, Wy, Wz = (w.astype(int) for w in face_windings(ph))
    div = (Wx[:, 1:] - Wx[:, :-1]) + (Wy[:, :, 1:] - Wy[:, :, :-1]) + (Wz[..., 1:] - Wz[..., :-1])
    assert np.all(div == 0)
    # every crossing of a random field is used exactly once by the tracer
    fil = find_filaments(ph)
    n_cross = sum(np.abs(w).sum() for w in (Wx, Wy, Wz))
    assert sum(f.points.shape[0] for f in fil) == n_cross


def test_table_and_pairing():
    ph = np.arctan2(Y - 0.12, X - 0.03)[None]
    m = find_filaments(ph, coords=(XS, YS, ZS))
    e = find_filaments(np.arctan2(Y - 0.17, X - 0.03)[None], coords=(XS, YS, ZS))
    assert pair_filaments(m, e, 0.1).tolist() == [True]
    assert pair_filaments(m, e, 0.01).tolist() == [False]
    tab = filaments_table(m)
    assert tab.size == ZS.size and np.all(tab["filament"] == 0)


def test_masked_slab_cuts_the_filament():
    ph = np.arctan2(Y + 0.17, X - 0.23)[None]
    amp = np.where(np.abs(Z - 0.45) < 0.06, 0.0, 1.0)[None] * np.ones_like(ph)  # z = 0.4, 0.5 masked
    fil = find_filaments(ph, amp, coords=(XS, YS, ZS))
    ends = sorted(f.ends for f in fil)
    assert ends == [("boundary", "masked"), ("masked", "boundary")]


def test_subcell_scan_of_a_leaning_linear_scroll_is_exact():
    """A linear field w = (x - x0 - 0.3 z) + i (y - y0 - 0.2 z), its zero a straight line leaning in x and
    y, at 25 x 25 sub-cell starts (x0, y0) inside one plaquette (one frame each): with the amplitude
    every crossing, on z-, x- and y-faces alike, lies on the line to round-off."""
    g = np.arange(6.0)
    gz = np.arange(4.0)
    sub = 2.0 + (np.arange(25) + 0.5) / 25
    x0, y0 = (a.ravel() for a in np.meshgrid(sub, sub, indexing="ij"))
    gx, gy, gzz = np.meshgrid(g, g, gz, indexing="ij")
    w = ((gx[None] - x0[:, None, None, None] - 0.3 * gzz[None])
         + 1j * (gy[None] - y0[:, None, None, None] - 0.2 * gzz[None]))
    fil = find_filaments(np.angle(w), np.abs(w), coords=(g, g, gz))
    assert sorted(f.frame for f in fil) == list(range(x0.size))      # one filament per start
    faces = 0
    for f in fil:
        p = f.points
        assert np.all(np.abs(p[:, 0] - x0[f.frame] - 0.3 * p[:, 2]) < 1e-12)
        assert np.all(np.abs(p[:, 1] - y0[f.frame] - 0.2 * p[:, 2]) < 1e-12)
        faces += np.sum(np.abs(p[:, 2] - np.round(p[:, 2])) > 1e-9)   # crossings between the z-slices
    assert faces > 0
