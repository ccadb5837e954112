"""Benchmark of the coupled electromechanics step (a plain script, not a scene).

Node-substeps per second of the fused step (``ElectroMechanics.step``, split and gather node passes)
against the separate ``Excitation.step`` + ``Lattice.step`` it replaces, in one process, interleaved
and best of ``--repeat``, in f32 and f64 at 40^3 and at the seed's slab 150 x 150 x 40. Also an
excitation-only run of the coupled stepper against ``Excitation.step`` alone (same kernel: the ratio
should be 1). Prints a table and writes it as JSON (``--out``)::

    python scenes/bench_coupled.py [--sizes 40x40x40,150x150x40] [--precisions f32,f64] [--repeat 3]

Ratios are what hold on a shared machine; the load average at the start and end is recorded.
"""

import argparse
import json
import os
import sys
import time


def _one(prec, shape, repeat, steps):
    import numpy as np
    import taichi as ti

    from emtaichi.run.context import OFFLINE_CACHE_BYTES

    ti.init(arch=ti.cpu, default_fp=getattr(ti, prec), offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics
    from emtaichi.excitation.karma import Excitation
    from emtaichi.core.fibers import Fibers

    fib = Fibers.rotating()
    ems = {}
    for mode in ("split", "gather"):
        em = ElectroMechanics(shape, 3e-4, 1e-4, precision=prec, fibers=fib, node_pass=mode)
        em.ex.stimulate_box((0, 0, 0), (5, shape[1], shape[2]), 3.0)
        em.start_mechanics("rest")
        em.step(1)
        ems[mode] = em
    ref = ems["gather"]
    n_sub, dt_m = ref.n_sub, ref.dt_mech
    ex = Excitation(shape, 3e-4, params=ref.karma, fibers=fib, precision=prec)
    ex.stimulate_box((0, 0, 0), (5, shape[1], shape[2]), 3.0)
    lat, tc = ref.lat, ref.ta_cube
    eo = ElectroMechanics(shape, 3e-4, 1e-4, effects=Effects.parse("excitation,tension"), precision=prec,
                          fibers=fib)
    eo.ex.stimulate_box((0, 0, 0), (5, shape[1], shape[2]), 3.0)
    ex.step(1e-4, 2)
    lat.step(dt_m, ta=tc, n=2)
    eo.step(2)
    nodes = lat.n_nodes
    best = {k: 0.0 for k in ("fused_split", "fused_gather", "separate", "excitation_alone",
                             "coupled_excitation_only")}
    for _ in range(repeat):
        for mode, em in ems.items():
            t0 = time.perf_counter()
            em.step(steps)
            ti.sync()
            best[f"fused_{mode}"] = max(best[f"fused_{mode}"], steps * n_sub * nodes / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(steps):
            ex.step(1e-4)
            lat.step(dt_m, ta=tc, n=n_sub)
        ti.sync()
        best["separate"] = max(best["separate"], steps * n_sub * nodes / (time.perf_counter() - t0))
        n_ex = 20 * steps
        t0 = time.perf_counter()
        ex.step(1e-4, n_ex)
        ti.sync()
        best["excitation_alone"] = max(best["excitation_alone"], n_ex * nodes / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        eo.step(n_ex)
        ti.sync()
        best["coupled_excitation_only"] = max(best["coupled_excitation_only"],
                                              n_ex * nodes / (time.perf_counter() - t0))
    ti.reset()
    out = {k: v / 1e6 for k, v in best.items()}
    out.update(precision=prec, shape=list(shape), substeps_per_step=n_sub, dt_mech_s=dt_m)
    out["split_over_separate"] = out["fused_split"] / out["separate"]
    out["split_over_gather"] = out["fused_split"] / out["fused_gather"]
    out["excitation_only_ratio"] = out["coupled_excitation_only"] / out["excitation_alone"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="40x40x40,150x150x40")
    ap.add_argument("--precisions", default="f32,f64")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2, help="excitation steps per timed mechanics block")
    ap.add_argument("--out", default="fields/bench_coupled.json")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    rows = []
    for size in a.sizes.split(","):
        shape = tuple(int(v) for v in size.split("x"))
        for prec in a.precisions.split(","):
            r = _one(prec, shape, a.repeat, a.steps)
            rows.append(r)
            print(f"{size:>12} {prec}: fused split {r['fused_split']:6.2f}, gather {r['fused_gather']:6.2f}, "
                  f"separate {r['separate']:6.2f} M node-substeps/s (split/separate "
                  f"{r['split_over_separate']:.2f}x); excitation-only coupled/alone "
                  f"{r['excitation_only_ratio']:.3f}", flush=True)
    res = {"rows": rows, "loadavg_start": load0, "loadavg_end": os.getloadavg(), "cpus": os.cpu_count()}
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=2)
    print(f"load average {load0[0]:.2f} -> {res['loadavg_end'][0]:.2f}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
