"""Benchmark of the fast dynamic step against the reference passes, side by side in one process.

Rows (f32 unless ``--precision``; rotating fibers, dampers, penalty, active force, free faces):

- ``Lattice.step`` at 40^3 and on the seed's slab 150 x 150 x 40: the reference gather
  (``Lattice(fast=False)``: drift, cubes, every node's 18 bonds) against the fast path
  (``fast=True``: each bond once, the interior without index tests, the drift fused into the kick);
- the same at 21^3 (the cube's mechanics lattice at m = 2), also as one serial launch for all
  substeps (``serial=True``);
- the coupled step of the cube (40^3 excitation nodes) at ``mech_coarsen`` 2 and 1, and of the slab at
  1: ``node_pass="split"`` (the previous default) against ``"fast"``; per mechanics substep, the
  excitation step and the tension restriction included.

Timings are interleaved and the best of ``--repeat`` is kept; the ratios are what holds on a shared
machine, and the 1-minute load average at the start and the end is recorded. Writes
``OUT/bench_fused_step.json`` and ``docs/fused_step_bench.md``::

    python scenes/bench_fused_step.py [--quick] [--repeat 3] [--out fields] [--no-docs]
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

#: every benchmarked object stays alive to the end: Taichi keys a data-oriented object's compiled
#: kernels by its id, which a new object may reuse once an old one is freed
_KEEP = []


def _interleaved(fns, repeat):
    """Best wall time of each callable (after one warm-up call each), the calls interleaved."""
    for fn in fns.values():
        fn()
    best = {k: float("inf") for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def bench_lattice(ti, prec, shape, steps, repeat, serial_too=False):
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_slab()
    npd = np.float32 if prec == "f32" else np.float64
    rng = np.random.default_rng(0)
    ta_np = rng.uniform(0, 0.1, shape).astype(npd)
    u0 = (1e-3 * P.a * rng.standard_normal(shape + (3,))).astype(npd)
    variants = {"reference": dict(fast=False, serial=False), "fast": dict(fast=True, serial=False)}
    if serial_too:
        variants["fast_serial"] = dict(fast=True, serial=True)
    lats, fns = {}, {}
    dt = 3e-6
    for name, kw in variants.items():
        lat = Lattice(P, shape, Fibers.rotating(), precision=prec, active=True, **kw)
        ta = ti.field(lat.dtype, shape=shape)
        ta.from_numpy(ta_np)
        lat.set_state(u0, None, ta)
        lats[name] = lat

        def fn(lat=lat, ta=ta):
            lat.step(dt, ta=ta, n=steps)
            ti.sync()

        fns[name] = fn
    best = _interleaved(fns, repeat)
    nodes = int(np.prod(shape))
    row = {"kind": "Lattice.step", "precision": prec, "shape": list(shape), "nodes": nodes,
           "substeps_per_call": steps}
    for name, t in best.items():
        row[f"{name}_ms_per_substep"] = t / steps * 1e3
        row[f"{name}_M_node_substeps_per_s"] = nodes * steps / t / 1e6
    row["fast_over_reference"] = best["reference"] / best["fast"]
    if serial_too:
        row["serial_over_parallel_fast"] = best["fast"] / best["fast_serial"]
    # the two paths agree to round-off (tested); a check that the bench ran the same physics
    ua, ub = lats["reference"].u.to_numpy(), lats["fast"].u.to_numpy()
    row["max_rel_diff_u"] = float(np.abs(ua - ub).max() / max(np.abs(ua).max(), 1e-300))
    _KEEP.append(lats)
    return row


def bench_coupled(ti, prec, shape, m, steps, repeat):
    from emtaichi.coupled.electromechanics import ElectroMechanics
    from emtaichi.core.fibers import Fibers

    ems, fns = {}, {}
    for mode in ("split", "fast"):
        em = ElectroMechanics(shape, 3e-4, 1e-4, precision=prec, fibers=Fibers.rotating(), node_pass=mode,
                              mech_coarsen=m)
        em.ex.stimulate_box((0, 0, 0), (5, shape[1], shape[2]), 3.0)
        em.start_mechanics("rest")
        ems[mode] = em

        def fn(em=em):
            em.step(steps)
            ti.sync()

        fns[mode] = fn
    best = _interleaved(fns, repeat)
    em = ems["fast"]
    sub = steps * em.n_sub
    nodes = em.lat.n_nodes
    row = {"kind": "ElectroMechanics.step", "precision": prec, "shape": list(shape), "mech_coarsen": m,
           "mech_shape": list(em.lat.shape), "nodes": nodes, "substeps_per_step": em.n_sub,
           "dt_mech_s": em.dt_mech}
    for mode, t in best.items():
        row[f"{mode}_ms_per_substep"] = t / sub * 1e3
        row[f"{mode}_M_node_substeps_per_s"] = nodes * sub / t / 1e6
    row["fast_over_split"] = best["split"] / best["fast"]
    ua, ub = ems["split"].lat.u.to_numpy(), ems["fast"].lat.u.to_numpy()
    row["max_rel_diff_u"] = float(np.abs(ua - ub).max() / max(np.abs(ua).max(), 1e-300))
    _KEEP.append(ems)
    return row


def write_docs(path, res):
    load = res["load_average_1min"]
    lines = ["# Fused dynamic step benchmark", "",
             "Written by `scenes/bench_fused_step.py`" + (" (--quick: small sizes, not representative)"
                                                          if res["quick"] else "")
             + f" on {platform.machine()} with {os.cpu_count()} CPU threads, {res['precision']}, best of "
             f"{res['repeat']} interleaved runs. 1-minute load average {load[0]:.1f} at the start, "
             f"{load[1]:.1f} at the end" + (" (other jobs shared the cores: absolute rates are low, the "
                                            "ratios measured side by side are what holds)."
                                            if max(load) > 0.6 * (os.cpu_count() or 1) + 0.5 else "."),
             "", "Mass-spring lattice alone (million node-substeps per second):", "",
             "| lattice | reference (gather) | fast | fast / reference | fast, one serial launch |",
             "|---|---|---|---|---|"]
    for r in res["rows"]:
        if r["kind"] != "Lattice.step":
            continue
        shp = "x".join(str(s) for s in r["shape"])
        ser = (f"{r['fast_serial_M_node_substeps_per_s']:.2f}" if "fast_serial_M_node_substeps_per_s" in r
               else "-")
        lines.append(f"| {shp} | {r['reference_M_node_substeps_per_s']:.2f} | "
                     f"{r['fast_M_node_substeps_per_s']:.2f} | {r['fast_over_reference']:.2f} | {ser} |")
    lines += ["", "Coupled step (excitation, tension restriction and mechanics substeps; ms per mechanics "
              "substep, the excitation step shared among its substeps):", "",
              "| excitation lattice | m | mechanics nodes | substeps per step | split (previous default) "
              "| fast | fast / split | fast, M node-substeps/s |", "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        if r["kind"] != "ElectroMechanics.step":
            continue
        shp = "x".join(str(s) for s in r["shape"])
        lines.append(f"| {shp} | {r['mech_coarsen']} | {r['nodes']} | {r['substeps_per_step']} | "
                     f"{r['split_ms_per_substep']:.3f} | {r['fast_ms_per_substep']:.3f} | "
                     f"{r['fast_over_split']:.2f} | {r['fast_M_node_substeps_per_s']:.2f} |")
    Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    ap.add_argument("--precision", default="f32", choices=("f32", "f64"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="fields", help="folder of bench_fused_step.json")
    ap.add_argument("--no-docs", action="store_true", help="do not write docs/fused_step_bench.md")
    a = ap.parse_args(argv)
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=getattr(ti, a.precision), offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    load0 = os.getloadavg()[0]
    if a.quick:
        lat_rows = [((12, 12, 12), 3, False), ((9, 9, 9), 3, True)]
        em_rows = [((13, 13, 9), 2, 1), ((13, 13, 9), 1, 1)]
    else:
        lat_rows = [((40, 40, 40), 10, False), ((150, 150, 40), 3, False), ((21, 21, 21), 5, True)]
        em_rows = [((40, 40, 40), 2, 4), ((40, 40, 40), 1, 2), ((150, 150, 40), 1, 1)]
    rows = []
    for shape, steps, serial_too in lat_rows:
        r = bench_lattice(ti, a.precision, shape, steps, a.repeat, serial_too)
        rows.append(r)
        print(f"Lattice {shape}: reference {r['reference_M_node_substeps_per_s']:.2f}, fast "
              f"{r['fast_M_node_substeps_per_s']:.2f} M node-substeps/s ({r['fast_over_reference']:.2f}x)"
              + (f", serial {r['fast_serial_M_node_substeps_per_s']:.2f}" if serial_too else ""), flush=True)
    for shape, m, steps in em_rows:
        r = bench_coupled(ti, a.precision, shape, m, steps, a.repeat)
        rows.append(r)
        print(f"coupled {shape} m={m} ({r['nodes']} mechanics nodes, {r['substeps_per_step']} substeps): "
              f"split {r['split_ms_per_substep']:.3f}, fast {r['fast_ms_per_substep']:.3f} ms/substep "
              f"({r['fast_over_split']:.2f}x)", flush=True)
    load1 = os.getloadavg()[0]
    res = {"quick": a.quick, "precision": a.precision, "repeat": a.repeat, "cpu_threads": os.cpu_count(),
           "load_average_1min": [load0, load1], "rows": rows}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_fused_step.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"load average {load0:.2f} -> {load1:.2f}; wrote {out / 'bench_fused_step.json'}")
    if not a.no_docs and not a.quick:
        write_docs(REPO / "docs" / "fused_step_bench.md", res)
        print(f"wrote {REPO / 'docs' / 'fused_step_bench.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
