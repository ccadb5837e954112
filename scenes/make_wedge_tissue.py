"""Write an example of a user's own tissue: a curved wedge of ventricular wall, as a mask for
``scroll_3d_ep`` and ``scroll_cube`` (``--set mask=FILE.npy``).

    python scenes/make_wedge_tissue.py OUT.npy [--nx 50] [--ny 50] [--nz 6] [--fibers FIBERS.npy]

The wall covers the lattice's width in x and is cut in y by a curved edge (a dome: 0.55 of the height
at the sides, 0.95 in the middle); its thickness through z tapers from all ``nz`` layers at x = 0 to
half of them at the far end (a wedge). The scene's S1-S2 protocol (a plane wave in +y from y = 0, then
x < L/2 depolarised) makes its scroll there as in the box. ``--fibers`` also writes a fiber field for
``--set fiber_field=FIBERS.npy`` (in ``scroll_cube`` for the active force too): angles in radians (the
unit of every fiber angle in emtaichi) rotating through the wall, from -pi/3 (-60 degrees) at its bottom
to +pi/3 at its top in each column (the wall's local thickness, so the rotation follows the taper). The mask is one connected part, boolean, shaped
``(nx, ny, nz)``; the scene checks that both match its lattice.
"""

import argparse
import math
import sys

import numpy as np


def wedge(nx: int, ny: int, nz: int) -> np.ndarray:
    x = np.arange(nx)[:, None, None] / max(nx - 1, 1)
    y = np.arange(ny)[None, :, None] / max(ny - 1, 1)
    z = np.arange(nz)[None, None, :]
    wall = y <= 0.55 + 0.4 * np.sin(np.pi * x)   # the curved edge
    layers = np.ceil(nz - 0.5 * nz * x)          # all layers at x = 0, half of them at x = 1
    return wall & (z < layers)


def rotating_fibers(mask: np.ndarray, bottom: float = -math.pi / 3, top: float = math.pi / 3) -> np.ndarray:
    """Angles (radians) from ``bottom`` at each column's lowest tissue layer to ``top`` at its highest."""
    nz = mask.shape[2]
    k = np.arange(nz)[None, None, :]
    lo = np.argmax(mask, axis=2)[:, :, None]
    hi = (nz - 1 - np.argmax(mask[:, :, ::-1], axis=2))[:, :, None]
    frac = np.where(hi > lo, (k - lo) / np.maximum(hi - lo, 1), 0.5)
    return np.where(mask, bottom + (top - bottom) * np.clip(frac, 0.0, 1.0), 0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the mask file to write (.npy)")
    ap.add_argument("--nx", type=int, default=50, help="lattice nodes along x, the scene's nx (default: %(default)s)")
    ap.add_argument("--ny", type=int, default=50, help="lattice nodes along y, the scene's ny (default: %(default)s)")
    ap.add_argument("--nz", type=int, default=6, help="lattice nodes along z (through the wall), the scene's nz (default: %(default)s)")
    ap.add_argument("--fibers", metavar="FIBERS.npy", default=None,
                    help="also write a fiber field here: radians, rotating from -pi/3 to pi/3 through the wall "
                         "(default: none)")
    args = ap.parse_args(argv)
    if min(args.nx, args.ny, args.nz) < 3:
        print("make_wedge_tissue: --nx, --ny and --nz must be >= 3", file=sys.stderr)
        return 2
    m = wedge(args.nx, args.ny, args.nz)
    np.save(args.out, m)
    print(f"wrote {args.out}: {int(m.sum())} tissue nodes of {m.size} ({m.mean():.0%})")
    if args.fibers:
        np.save(args.fibers, rotating_fibers(m))
        print(f"wrote {args.fibers}: fiber angles in radians rotating from -pi/3 to pi/3 (-60 to 60 degrees) "
              "through the wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
