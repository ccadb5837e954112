"""Write an example of a user's own tissue: a curved wedge of ventricular wall, as a mask for
``scroll_3d_ep`` (``--set mask=FILE.npy``).

    python scenes/make_wedge_tissue.py OUT.npy [--nx 50] [--ny 50] [--nz 6]

The wall covers the lattice's width in x and is cut in y by a curved edge (a dome: 0.55 of the height
at the sides, 0.95 in the middle); its thickness through z tapers from all ``nz`` layers at x = 0 to
half of them at the far end (a wedge). The scene's S1-S2 protocol (a plane wave in +y from y = 0, then
x < L/2 depolarised) makes its scroll there as in the box. Fibers rotating through the wall come from
the scene's ``fibers=rotating`` (by layer). The mask is one connected part, boolean, shaped
``(nx, ny, nz)``; the scene checks that it matches its lattice.
"""

import argparse
import sys

import numpy as np


def wedge(nx: int, ny: int, nz: int) -> np.ndarray:
    x = np.arange(nx)[:, None, None] / max(nx - 1, 1)
    y = np.arange(ny)[None, :, None] / max(ny - 1, 1)
    z = np.arange(nz)[None, None, :]
    wall = y <= 0.55 + 0.4 * np.sin(np.pi * x)   # the curved edge
    layers = np.ceil(nz - 0.5 * nz * x)          # all layers at x = 0, half of them at x = 1
    return wall & (z < layers)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the mask file to write (.npy)")
    ap.add_argument("--nx", type=int, default=50)
    ap.add_argument("--ny", type=int, default=50)
    ap.add_argument("--nz", type=int, default=6)
    args = ap.parse_args(argv)
    if min(args.nx, args.ny, args.nz) < 3:
        print("make_wedge_tissue: --nx, --ny and --nz must be >= 3", file=sys.stderr)
        return 2
    m = wedge(args.nx, args.ny, args.nz)
    np.save(args.out, m)
    print(f"wrote {args.out}: {int(m.sum())} tissue nodes of {m.size} ({m.mean():.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
