"""bench_implicit: the implicit (Newmark) lattice against the explicit one, wall per simulated ms and E_f.

Both lattices, in one process, simulate the same window from rest under the same prescribed tension: a
rotating spiral arm (the scroll's first harmonic, ``Ta_max (1 + cos(theta - 2 pi r / L - 2 pi f t)) / 2``
times a ramp ``(1 - cos(pi t / T_r)) / 2`` over the first ``--ramp-ms``), the seed's material, rotating
fibers, free boundaries:

- explicit: :class:`emtaichi.mechanics.lattice.Lattice` (``--precision``, the fast path) at 0.9 of its
  Gershgorin bound, the tension set at every step's end time (a ``from_numpy`` of three arrays' linear
  combination, included in its time);
- implicit: :class:`emtaichi.mechanics.implicit.ImplicitLattice` at
  :func:`~emtaichi.mechanics.implicit.newmark_dt` of the mode to resolve and the output interval, for
  each ``--mode-fraction``; the mode is ``--mode-hz`` or the highest of the ``--modes`` lowest elastic
  modes (``emtaichi.mechanics.modal.lowest_modes``: on the slab the in-plane pair near 50 Hz that a
  scroll drives, above the plate modes it hardly loads); its first output interval (which compiles and
  builds the operator) is reported apart.

Reported per case: wall seconds per simulated ms (the window after the first output), their ratio
(explicit / implicit), chord steps and operator builds, and the fiber strain ``E_f`` (Green-Lagrange,
per cube, along the reference fiber) of the implicit lattice against the explicit one over the outputs
after the ramp: relative L2 of ``E_f`` and of its fluctuation (``E_f`` less its mean over those
outputs), and the worst output. The explicit lattice is the reference: its step is 10 to 100 times
shorter, and both schemes are second order.

    python scenes/bench_implicit.py --shape 50,50,14 --a 0.9e-3 --window-ms 100   # the slab at m = 3
    python scenes/bench_implicit.py --quick                                        # 16 x 16 x 8, 20 ms
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from emtaichi.run.context import OFFLINE_CACHE_BYTES  # noqa: E402  (past Taichi's default 100 MB)


def spiral(shape, tmax):
    """The rotating arm's three node arrays: ``Ta(t) = A0 + A1 cos(w t) + A2 sin(w t)``."""
    X = np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij"), -1)
    cx, cy = (shape[0] - 1) / 2, (shape[1] - 1) / 2
    phi = np.arctan2(X[..., 1] - cy, X[..., 0] - cx) - 2 * math.pi * np.hypot(X[..., 0] - cx,
                                                                              X[..., 1] - cy) / max(shape)
    return 0.5 * tmax * np.ones(shape), 0.5 * tmax * np.cos(phi), 0.5 * tmax * np.sin(phi)


def fiber_strain(u, a, direction):
    """``E_f`` per cube: ``f . E f`` with the Green-Lagrange ``E`` and the layers' reference fibers."""
    from emtaichi.mechanics.lattice_numpy import green_lagrange

    E = green_lagrange(np.asarray(u, np.float64), a)
    return np.einsum("ki,xykij,kj->xyk", direction, E, direction)


def run(args) -> dict:
    from emtaichi.accuracy import relative_l2
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.implicit import ImplicitLattice, NewmarkParams, newmark_dt
    from emtaichi.mechanics.lattice import Lattice, LatticeParams
    from emtaichi.mechanics.modal import lowest_modes
    import taichi as ti

    shape = tuple(int(s) for s in args.shape.split(","))
    P = LatticeParams.from_wave_speed(C=args.C, D_e=args.D_e, a=args.a)
    fib = Fibers.rotating()
    A0, A1, A2 = spiral(shape, args.ta_max)
    w = 2 * math.pi * args.drive_hz
    Tr, out = args.ramp_ms * 1e-3, args.out_ms * 1e-3
    nout = int(round(args.window_ms / args.out_ms))

    def ta(t):
        ramp = 0.5 * (1 - math.cos(math.pi * min(t, Tr) / Tr))
        return ramp * (A0 + math.cos(w * t) * A1 + math.sin(w * t) * A2)

    lat = Lattice(P, shape, fib, precision=args.precision, active=True)
    npdt = np.float32 if args.precision == "f32" else np.float64
    direction = lat.geometry.fiber_layers().direction
    taf = ti.field(lat.dtype, shape=shape)
    taf.from_numpy(ta(0.0).astype(npdt))
    lat.set_state(None, None, taf)
    ne = math.ceil(out / (0.9 * lat.stability()["dt_max"]))
    dte = out / ne
    ef_ex, walls = [], []
    for k in range(nout):
        t0 = time.perf_counter()
        for _ in range(ne):
            taf.from_numpy(ta(lat.t + dte).astype(npdt))
            lat.step(dte, taf)
        walls.append(time.perf_counter() - t0)
        ef_ex.append(fiber_strain(lat.u.to_numpy(), P.a, direction))
    ex_ms = sum(walls[1:]) / ((nout - 1) * args.out_ms)
    freqs = [float(f) for f in lowest_modes(P, shape, P.a, n=args.modes)[0]]
    f1 = args.mode_hz or max(freqs)
    rows = []
    after = [k for k in range(nout) if (k + 1) * out > Tr]
    for frac in args.mode_fraction:
        nm = NewmarkParams(mode_fraction=frac, tol=args.tol, rebuild_steps=args.rebuild_steps)
        dt = newmark_dt(f1, out, nm)
        im = ImplicitLattice.from_lattice(lat, nm)
        st = im.state(ta=ta(0.0))
        ef, walls = [], []
        for k in range(nout):
            t0 = time.perf_counter()
            im.run(st, dt, int(round(out / dt)), ta)
            walls.append(time.perf_counter() - t0)
            ef.append(fiber_strain(st.u, P.a, direction))
        im_ms = sum(walls[1:]) / ((nout - 1) * args.out_ms)
        a_ = np.array([ef[k] for k in after])
        b_ = np.array([ef_ex[k] for k in after])
        rows.append({
            "mode_fraction": frac, "dt_us": dt * 1e6, "steps_per_ms": 1e-3 / dt,
            "wall_per_ms_s": im_ms, "first_output_s": walls[0], "explicit_over_implicit": ex_ms / im_ms,
            "chord_steps_per_step": im.counts["iterations"] / max(im.counts["steps"], 1),
            "builds": im.counts["builds"], "build_s": im.counts["build_s"],
            "wall_s": sum(walls),
            "ef_rel_l2": relative_l2(a_, b_),
            "ef_fluct_rel_l2": relative_l2(a_ - a_.mean(0), b_ - b_.mean(0)),
            "ef_worst_output": max(relative_l2(x, y) for x, y in zip(a_, b_)),
        })
        print(json.dumps(rows[-1]), flush=True)
    return {"shape": shape, "a_m": P.a, "C": args.C, "D_e": args.D_e, "lowest_modes_hz": freqs,
            "resolved_mode_hz": f1, "tol": args.tol,
            "explicit_dt_us": dte * 1e6, "explicit_wall_per_ms_s": ex_ms,
            "explicit_precision": args.precision,
            "drive_hz": args.drive_hz, "window_ms": args.window_ms, "out_ms": args.out_ms, "rows": rows}


def newmark_default(name):
    from emtaichi.mechanics.implicit import NewmarkParams

    return getattr(NewmarkParams(), name)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="24,24,12", help="nodes nx,ny,nz")
    ap.add_argument("--a", type=float, default=3e-4, help="lattice spacing, m")
    ap.add_argument("--C", type=float, default=5.0, help="wave speed, m/s")
    ap.add_argument("--D_e", type=float, default=11e-4, help="elastic diffusion eta/rho, m^2/s")
    ap.add_argument("--ta-max", type=float, default=0.1, help="largest tension")
    ap.add_argument("--drive-hz", type=float, default=15.0, help="the arm's rotation frequency, Hz")
    ap.add_argument("--ramp-ms", type=float, default=20.0)
    ap.add_argument("--window-ms", type=float, default=60.0)
    ap.add_argument("--out-ms", type=float, default=5.0, help="output interval, ms")
    ap.add_argument("--mode-fraction", type=float, nargs="+", default=[0.05, 0.025])
    ap.add_argument("--tol", type=float, default=1e-4, help="implicit solve tolerance")
    ap.add_argument("--rebuild-steps", type=int, default=newmark_default("rebuild_steps"),
                    help="the implicit lattice's rebuild rule (NewmarkParams.rebuild_steps)")
    ap.add_argument("--modes", type=int, default=6, help="resolve the highest of this many lowest modes")
    ap.add_argument("--mode-hz", type=float, default=None, help="the mode to resolve, Hz (default: --modes)")
    ap.add_argument("--precision", default="f32", choices=("f32", "f64"), help="the explicit lattice's")
    ap.add_argument("--quick", action="store_true", help="16 x 16 x 8, a 20 ms window")
    ap.add_argument("--out", default="fields", help="folder of the JSON")
    args = ap.parse_args(argv)
    if args.quick:
        args.shape, args.window_ms, args.ramp_ms = "16,16,8", 20.0, 10.0
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=ti.f64, offline_cache=True, log_level=ti.ERROR,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES)
    load0 = os.getloadavg()[0]
    res = run(args)
    res["load_average_1min"] = [load0, os.getloadavg()[0]]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"bench_implicit_{'x'.join(str(n) for n in res['shape'])}.json"
    (out / name).write_text(json.dumps(res, indent=2) + "\n")
    print(f"explicit {res['explicit_wall_per_ms_s']:.3f} s per simulated ms at dt "
          f"{res['explicit_dt_us']:.2f} us; resolved mode {res['resolved_mode_hz']:.1f} Hz; load average "
          f"{load0:.1f} -> {os.getloadavg()[0]:.1f}; wrote {out / name}")


if __name__ == "__main__":
    main()
