"""bench_watchdog: cost of the non-finite watchdog against the step it guards.

For the excitation step on a 1D cable (200 nodes; the numpy arrays of a frame checked, as pulse_1d
does), a 2D square (150 x 150), the quick and the seed's 3D slab (50 x 50 x 6, 150 x 150 x 40,
rotating fibers; U, v and Ta checked by the Taichi reduction), and the lattice step of a 6^3 lattice and
of the seed's slab (dampers, penalty, active force; u and v checked), in one process and one precision: the median wall time of one step and of one :meth:`Watchdog.check_now`
(one counting reduction per field), and the fraction ``t_check / (every t_step)`` at the cadences the
scenes use. Prints the table and writes ``OUT/bench_watchdog.json``. ``--quick``: small sizes.

    python scenes/bench_watchdog.py [--quick] [--out DIR] [--precision f32|f64]
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

#: the cadences of the scenes (steps between checks): 2D/3D excitation, lattice, pulse_1d's frames
CADENCE = {"excitation": 100, "lattice": 100, "frame_1d": 50}


def _median(fn, reps):
    fn()  # warm-up (compilation)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="fields")
    ap.add_argument("--precision", default="f32", choices=("f32", "f64"))
    args = ap.parse_args(argv)
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=getattr(ti, args.precision), offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES,
            log_level=ti.WARN)
    from emtaichi.excitation.karma import Excitation
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import Lattice, LatticeParams
    from emtaichi.core.watchdog import Watchdog

    shape = (40, 40, 10) if args.quick else (150, 150, 40)
    reps = 5 if args.quick else 15
    rows = []
    dx = 3e-4
    cases = [("excitation 1D", (200,), 0.2e-3), ("excitation 2D", (150, 150), 0.2e-3),
             ("excitation 3D", (50, 50, 6), 0.1e-3), ("excitation 3D", shape, 0.1e-3)]
    for name, shp, dt_e in cases:
        fib = Fibers.rotating() if len(shp) == 3 else Fibers.uniform(0.0)
        ex = Excitation(shp, dx, fibers=fib, precision=args.precision)
        ex.stimulate_box((0,) * len(shp), (5,) + shp[1:], 3.0)
        if len(shp) == 1:
            # pulse_1d checks the numpy arrays its frames copy anyway, every 5th frame (50 steps)
            st = ex.state()
            wd = Watchdog(st, spacing=dx)
        else:
            wd = Watchdog({"U": lambda: ex.U, "v": ex.v, "Ta": lambda: ex.Ta}, spacing=dx)

        def ex_step():
            ex.step(dt_e)
            ti.sync()

        def ex_check():
            wd.check_now(ex.t, 0)
            ti.sync()

        every = CADENCE["frame_1d"] if len(shp) == 1 else CADENCE["excitation"]
        rows.append((name, shp, _median(ex_step, reps), _median(ex_check, reps), every))

    for shp in ((6, 6, 6), shape):
        P = LatticeParams.seed_slab()
        lat = Lattice(P, shp, Fibers.rotating(), active=True)
        ta = ti.field(ti.f32 if args.precision == "f32" else ti.f64, shape=shp)
        rng = np.random.default_rng(0)
        lat.set_state(1e-3 * P.a * rng.standard_normal(shp + (3,)), None, ta)
        dt_l = 0.9 * lat.stability()["dt_max"]
        wl = Watchdog({"u": lat.u, "v": lat.v}, spacing=P.a)

        def lat_step():
            lat.step(dt_l, ta=ta)
            ti.sync()

        def lat_check():
            wl.check_now(lat.t, 0)
            ti.sync()

        rows.append(("lattice", shp, _median(lat_step, reps), _median(lat_check, reps),
                     CADENCE["lattice"]))
    out = []
    print(f"{args.precision}, {platform.node()}, {len(os.sched_getaffinity(0))} cores")
    print(f"{'step':<14} {'shape':<16} {'t_step ms':>10} {'t_check ms':>11} {'every':>6} {'cost %':>7}")
    for name, shp, ts, tc, every in rows:
        frac = tc / (every * ts)
        out.append({"subsystem": name, "shape": list(shp), "precision": args.precision,
                    "step_s": ts, "check_s": tc, "every": every, "cost_fraction": frac,
                    "check_over_step": tc / ts})
        print(f"{name:<14} {str(shp):<16} {ts * 1e3:>10.3f} {tc * 1e3:>11.3f} {every:>6d} "
              f"{100 * frac:>7.3f}")
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "bench_watchdog.json").write_text(json.dumps({"rows": out}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
