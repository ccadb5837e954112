"""Mechanics bridges in a user's tissue: two blocks joined by one kept cube, or only by an edge or a node.

The random masks of tests/test_tissue_mask.py are opened, which removes such bridges, so they are built
here by hand (small boxes, the seed's slab parameters). The references are independent of the masked
code path:

- rigid-body counting: the masked lattice's tangent at rest is singular exactly along the motions that
  cost no energy. One body whose cubes share faces has the 6 rigid modes; two rigid blocks sharing a line
  of nodes (an edge: a hinge) 7, sharing one node (a ball joint) 9, sharing none (joined only by tissue
  too thin for a cube) 12, the two free bodies' 6 each;
- the tangent of the kept cubes is the tangent of one lone cube (a 2 x 2 x 2 lattice, no mask) scattered
  onto each kept cube and summed (docs/lattice.md: the per-cube construction summed over the kept cubes),
  assembled here in a dense loop; for the refused masks this is the only way to see their spectrum;
- a manufactured equilibrium: under a uniform tension with uniform fibers, a lone cube's equilibrium is an
  affine stretch (its symmetry leaves no other shape), each cube of any union of cubes stretched by the
  same map is in that equilibrium by itself, so the nodal forces cancel everywhere. A body that is one
  rigid part has no other equilibrium near rest, so the bridged body's solve must return that affine
  stretch, with the full box's strain.

What a user gets: the one-cube bridge is one body and solves; an edge, a node or no contact at all is
refused before anything runs, by the quasi-static solver and the Taichi lattice alike, in one line that
names the contact and where it is.
"""
import re

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers
from emtaichi.mechanics.assembly import TangentAssembly
from emtaichi.mechanics.geometry import CORNERS, LatticeGeometry, kept_cubes
from emtaichi.mechanics.lattice import Lattice, LatticeParams
from emtaichi.mechanics.quasistatic import QuasiStatic
from emtaichi.mechanics.supports import rigid_modes

P = LatticeParams.seed_slab()
FIB = Fibers.uniform(0.0)


def _blocks(shape, *boxes) -> np.ndarray:
    """A node mask of the union of node boxes, each ``((x0, x1), (y0, y1), (z0, z1))`` inclusive."""
    m = np.zeros(shape, bool)
    for b in boxes:
        m[tuple(slice(lo, hi + 1) for lo, hi in b)] = True
    return m


A = ((0, 3), (0, 3), (0, 3))          # a block of 3 x 3 x 3 cubes at the origin
#: B's x = 4 face overlaps A's x = 3 face in one 2 x 2 node square: exactly one kept cube between them
BRIDGE = _blocks((8, 6, 6), A, ((4, 7), (2, 5), (2, 5)))
#: (mask, zero-energy modes of its kept cubes, the refusal's words)
CONTACTS = {
    "hinge along z": (_blocks((7, 7, 4), A, ((3, 6), (3, 6), (0, 3))), 7,
                      r"edge of 4 lattice nodes, \(3, 3, 0\) to \(3, 3, 3\) \(a hinge"),
    "hinge one cube long": (_blocks((7, 7, 6), A, ((3, 6), (3, 6), (2, 5))), 7,
                            r"edge of 2 lattice nodes, \(3, 3, 2\) to \(3, 3, 3\) \(a hinge"),
    "ball joint": (_blocks((7, 7, 7), A, ((3, 6), (3, 6), (3, 6))), 9,
                   r"only at lattice node \(3, 3, 3\) \(a ball joint"),
    # a sheet one node thick (no cube) joins the blocks: the excitation conducts across it, the
    # mechanics has two free bodies
    "tissue one node thick": (_blocks((9, 4, 4), A, ((5, 8), (0, 3), (0, 3)), ((4, 4), (0, 3), (1, 1))), 12,
                              r"no two share a node \(tissue too thin for a cube"),
}


def _scattered_tangent(cubes: np.ndarray):
    """The tangent at rest of the kept ``cubes`` as one lone cube's tangent summed over them (dense),
    and the dofs of their nodes."""
    lone = TangentAssembly(LatticeGeometry(P, (2, 2, 2), FIB), active=False)
    Ke = lone.evaluate(np.zeros((2, 2, 2, 3)), tangent=True)[1].toarray()   # dofs node-major, CORNERS order
    shape = tuple(n + 1 for n in cubes.shape)
    K = np.zeros((3 * int(np.prod(shape)),) * 2)
    live = np.zeros(shape, bool)
    for Q in np.argwhere(cubes):
        nodes = [np.ravel_multi_index(tuple(Q + c), shape) for c in np.array(CORNERS)]
        dofs = np.array([3 * n + d for n in nodes for d in range(3)])
        K[np.ix_(dofs, dofs)] += Ke
        for c in CORNERS:
            live[tuple(Q + np.array(c))] = True
    return K, np.repeat(live.reshape(-1), 3)


def _zero_modes(K: np.ndarray, dofs: np.ndarray):
    """The number of eigenvalues of ``K``'s symmetric part on ``dofs`` below 1e-9 of the largest, and the
    next one relative to the largest."""
    Kl = K[np.ix_(dofs, dofs)]
    ev = np.sort(np.abs(np.linalg.eigvalsh(0.5 * (Kl + Kl.T)))) / np.abs(Kl).sum(1).max()
    n = int(np.sum(ev < 1e-9))
    return n, ev[n]


def test_one_kept_cube_joins_two_blocks_into_one_rigid_body():
    """The mask is accepted (by a scene's check too); its tangent is the lone cube's summed over the kept
    cubes (to round-off); it has exactly the 6 rigid modes: the bridge's softest bending is 1e-4 of the
    largest eigenvalue, five orders above the rigid modes' round-off (1e-16 relative per entry, sums of
    10^2 entries)."""
    from emtaichi.coupled.electromechanics import check_mechanics_tissue

    cubes = kept_cubes(BRIDGE)
    assert cubes.sum() == 27 + 27 + 1
    g = LatticeGeometry(P, BRIDGE.shape, FIB, mask=BRIDGE)
    check_mechanics_tissue(BRIDGE, BRIDGE.shape, 1)          # a scene's check lets it run
    K = TangentAssembly(g, active=False).evaluate(np.zeros(BRIDGE.shape + (3,)), tangent=True)[1].toarray()
    Ks, dofs = _scattered_tangent(cubes)
    assert np.abs(K - Ks).max() < 1e-12 * np.abs(Ks).max()
    assert np.array_equal(dofs, np.repeat(g.live_nodes().reshape(-1), 3))
    n, next_ev = _zero_modes(K, dofs)
    assert n == 6 and next_ev > 1e-6
    R = rigid_modes(g.reference_positions()) * dofs[:, None]
    assert np.abs(K @ R).max() < 1e-9 * np.abs(K).max() * np.abs(R).max()


@pytest.mark.parametrize("name", list(CONTACTS))
def test_blocks_touching_at_an_edge_a_node_or_not_at_all_are_mechanisms_and_refused(name):
    """The kept cubes' tangent (the lone cube summed) has the hinge's 7, the ball joint's 9 or the two
    free bodies' 12 zero-energy modes, so no static solve is defined: the solver and the Taichi lattice
    (its check runs before any field is made) refuse the mask in one line naming the contact. The
    excitation's tissue is one part (the node mask passes its own check: a wave crosses)."""
    from emtaichi.coupled.electromechanics import check_mechanics_tissue
    from emtaichi.core.tissue import check_mask

    mask, modes, words = CONTACTS[name]
    n, next_ev = _zero_modes(*_scattered_tangent(kept_cubes(mask)))
    assert n == modes and next_ev > 1e-6
    check_mask(mask, mask.shape)
    for build in (lambda: QuasiStatic(P, mask.shape, FIB, mask=mask, linear_solver="lu"),
                  lambda: Lattice(P, mask.shape, FIB, active=True, mask=mask),
                  lambda: check_mechanics_tissue(mask, mask.shape, 1)):
        with pytest.raises(ConfigError, match="form 2 parts joined by no face") as e:
            build()
        msg = str(e.value)
        assert "\n" not in msg and "thicken the tissue there" in msg
        assert re.search(words, msg), msg


def _affine_fit(u, X, live):
    """Least-squares affine map ``u = X G^T + c`` over the live nodes: ``G`` and the largest residual
    relative to the largest displacement."""
    Xl, ul = X.reshape(-1, 3)[live.reshape(-1)], u.reshape(-1, 3)[live.reshape(-1)]
    M = np.c_[Xl, np.ones(len(Xl))]
    coef = np.linalg.lstsq(M, ul, rcond=None)[0]
    return coef[:3].T, np.abs(ul - M @ coef).max() / np.abs(ul).max()


def _solve(shape, mask, ta):
    """The quasi-static solve under the uniform tension ``ta`` (LU, tol 1e-10), its right Cauchy-Green
    tensor and the relative residual of its affine fit."""
    qs = QuasiStatic(P, shape, FIB, mask=mask, linear_solver="lu", tol=1e-10)
    assert qs.solve(np.full(shape, ta)).converged
    G, rel = _affine_fit(qs.u, qs.reference_positions(), qs.geometry.live_nodes())
    F = np.eye(3) + G
    return qs, F.T @ F, rel


TA = 0.05


def test_the_bridged_body_contracts_uniformly_as_the_box_does():
    """Under a uniform tension (fibers x) the quasi-static solve of the bridged blocks is the affine
    stretch (header) to 1e-6 of the displacement: the solve stops at a force residual of 1e-10 of the
    force scale, and the bridge's softest mode (1e-4 of the largest) amplifies that to at most 1e-6
    (measured: 1e-9). Its strain (the right Cauchy-Green tensor, free of the best-fit rotation the solver
    leaves on an asymmetric body) is the full box's."""
    _, C_box, rel_box = _solve((4, 4, 4), None, TA)
    _, C_bridge, rel = _solve(BRIDGE.shape, BRIDGE, TA)
    assert rel_box < 1e-6 and rel < 1e-6
    assert 1 - C_box[0, 0] > 0.05                      # the fibers shorten by some per cent
    assert np.abs(C_bridge - C_box).max() < 1e-6 * np.abs(C_box - np.eye(3)).max()


@pytest.mark.slow     # the masked f64 kernels compile for this mask (7 s from Taichi's cache, loaded)
def test_the_taichi_lattice_holds_the_bridged_body_where_the_solver_does(ti_f64):
    """The Taichi lattice's forces at the solver's bridged equilibrium vanish to the solve's residual
    (1e-10 of the pair force, 1e-8 allowed for f64 sums over a node's bonds), against an unbalanced
    tension at rest: the stepper holds the same equilibrium through the one-cube bridge."""
    qs = _solve(BRIDGE.shape, BRIDGE, TA)[0]
    lat = Lattice(P, BRIDGE.shape, FIB, active=True, mask=BRIDGE, precision="f64")
    taf = ti_f64.field(ti_f64.f64, shape=BRIDGE.shape)
    taf.fill(TA)
    scale = TA * P.E * P.a ** 2                       # the active pair's force
    lat.set_state(None, None, taf)
    assert lat.residual() > 0.1 * scale              # at rest the tension is unbalanced
    lat.set_state(qs.u, None, taf)
    assert lat.residual() < 1e-8 * scale
