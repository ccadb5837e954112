"""bench_lattice: speed of the mass-spring lattice step against numpy and the memory-bound floor.

For each lattice size (40^3 and the seed's 150 x 150 x 40 slab) and precision (f32, f64), in one process:

- the Taichi step (three parallel passes: drift, cubes, kick) of the seed's slab: dampers, penalty and
  the active force with rotating fibers and a Ta field, free boundaries;
- the same step vectorised in numpy (:class:`emtaichi.mechanics.lattice_numpy.NumpyLattice`, per-cube
  construction; without the active force, which only makes numpy slower);
- a Taichi copy kernel moving the same state (read u, v, acc, vp; write four vec3 fields): the
  memory-bound floor of one step.

Prints node-substeps per second and the ratios, writes ``OUT/bench_lattice.json`` and
``docs/lattice_bench.md`` (with how many hours one simulated second of the seed's slab takes at the seed's
dt and at the largest stable dt). ``--quick``: small sizes, a smoke test.

    python scenes/bench_lattice.py [--quick] [--out DIR] [--no-docs]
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


def _best(fn, reps):
    """Median wall time of ``reps`` calls of ``fn`` (after one warm-up call)."""
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def bench_precision(precision, sizes, steps, np_steps, np_max_nodes):
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=getattr(ti, precision), offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import Lattice, LatticeParams, SEED_SLAB_DT
    from emtaichi.mechanics.lattice_numpy import NumpyLattice

    P = LatticeParams.seed_slab()
    dtype = ti.f32 if precision == "f32" else ti.f64
    npd = np.float32 if precision == "f32" else np.float64
    out = []
    for shape in sizes:
        n = shape[0] * shape[1] * shape[2]
        rng = np.random.default_rng(0)
        lat = Lattice(P, shape, Fibers.rotating(), precision=precision, active=True, serial=False)
        ta = ti.field(dtype, shape=shape)
        ta.from_numpy(rng.uniform(0, 0.1, shape).astype(npd))
        u0 = (1e-3 * P.a * rng.standard_normal(shape + (3,))).astype(npd)
        lat.set_state(u0, None, ta)
        dt = SEED_SLAB_DT
        t_step = _best(lambda: (lat.step(dt, ta=ta, n=steps), ti.sync()), 3) / steps

        tmp = [ti.Vector.field(3, dtype, shape=shape) for _ in range(4)]

        @ti.kernel
        def copy4():
            for I in ti.grouped(lat.u):
                tmp[0][I] = lat.u[I]
                tmp[1][I] = lat.v[I]
                tmp[2][I] = lat.acc[I]
                tmp[3][I] = lat.vp[I]

        t_copy = _best(lambda: [(copy4(), ti.sync()) for _ in range(steps)], 3) / steps
        row = {"precision": precision, "shape": list(shape), "nodes": n,
               "taichi_step_s": t_step, "taichi_node_substeps_per_s": n / t_step,
               "copy_step_s": t_copy, "step_over_copy": t_step / t_copy,
               "copy_bytes_per_s": n * 3 * (4 if precision == "f32" else 8) * 8 / t_copy}
        if n <= np_max_nodes:
            nl = NumpyLattice(shape, P.k, P.c, P.p, P.rho, P.a, dtype=npd)
            nl.u = u0.copy()
            nl.prime()
            t_np = _best(lambda: [nl.step(dt) for _ in range(np_steps)], 1) / np_steps
            row.update(numpy_step_s=t_np, numpy_node_substeps_per_s=n / t_np,
                       taichi_over_numpy=t_np / t_step)
        b = lat.stability()
        row.update(dt_max_s=b["dt_max"], seed_dt_s=SEED_SLAB_DT)
        out.append(row)
        print(f"{precision} {shape}: taichi {n / t_step / 1e6:.2f} M node-substeps/s "
              f"({t_step * 1e3:.2f} ms/step), step/copy {t_step / t_copy:.1f}"
              + (f", numpy {n / row['numpy_step_s'] / 1e6:.3f} M/s -> {row['taichi_over_numpy']:.1f}x"
                 if "numpy_step_s" in row else ""), flush=True)
        del lat
    ti.reset()
    return out


def write_docs(path, rows, quick, load=(None, None)):
    slab = [r for r in rows if r["shape"] == [150, 150, 40]]
    lines = ["# Mass-spring lattice benchmark", "",
             "Written by `scenes/bench_lattice.py`" + (" (--quick: small sizes, not representative)" if quick else "")
             + f" on {platform.machine()} with {os.cpu_count()} CPU threads (shared machine; ratios are"
             " measured in the same process and are what holds)."
             + (f" 1-minute load average {load[0]:.1f} at the start, {load[1]:.1f} at the end"
                + (": absolute times are inflated by the other jobs sharing the cores."
                   if max(load) > 0.6 * (os.cpu_count() or 1) + 0.5 else
                   " (an otherwise idle machine).")
                if load[0] is not None else ""),
             "",
             "The step (`Lattice.step`'s default, the fast path) of the seed's slab (dampers, penalty,"
             " active force with rotating fibers), free boundaries. numpy: the same step vectorised per cube (without the"
             " active force). Copy: a Taichi kernel moving the step's state (read 4 vec3, write 4 vec3).", "",
             "| precision | nodes | Taichi M node-substeps/s | ms/step | numpy M node-substeps/s | Taichi/numpy | step/copy |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        shp = "x".join(str(s) for s in r["shape"])
        npm = f"{r['numpy_node_substeps_per_s'] / 1e6:.3f}" if "numpy_node_substeps_per_s" in r else "-"
        rat = f"{r['taichi_over_numpy']:.1f}" if "taichi_over_numpy" in r else "-"
        lines.append(f"| {r['precision']} | {shp} | {r['taichi_node_substeps_per_s'] / 1e6:.2f} | "
                     f"{r['taichi_step_s'] * 1e3:.2f} | {npm} | {rat} | {r['step_over_copy']:.1f} |")
    if slab:
        lines += ["", "## One simulated second of the seed's 3D slab (150 x 150 x 40), mechanics only", ""]
        for r in slab:
            h_seed = r["taichi_step_s"] / r["seed_dt_s"] / 3600
            h_max = r["taichi_step_s"] / r["dt_max_s"] / 3600
            lines.append(f"- {r['precision']}: {h_seed:.2f} h at the seed's dt = {r['seed_dt_s'] * 1e6:.2f} us; "
                         f"{h_max:.2f} h at the largest stable dt = {r['dt_max_s'] * 1e6:.2f} us "
                         "(Gershgorin bound with the seed's damping and penalty, ta_max 0.15).")
    Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--out", default="fields", help="folder of bench_lattice.json")
    ap.add_argument("--no-docs", action="store_true", help="do not rewrite docs/lattice_bench.md")
    args = ap.parse_args(argv)
    if args.quick:
        sizes, steps, np_steps, np_max = [(12, 12, 12), (20, 20, 8)], 3, 1, 10 ** 9
    else:
        sizes, steps, np_steps, np_max = [(40, 40, 40), (150, 150, 40)], 10, 1, 10 ** 9
    rows = []
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    for prec in ("f32", "f64"):
        rows += bench_precision(prec, sizes, steps, np_steps, np_max)
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"quick": args.quick, "cpu_threads": os.cpu_count(), "load_average_1min": [load0, load1],
              "rows": rows}
    (out / "bench_lattice.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out / 'bench_lattice.json'}")
    if not args.no_docs and not args.quick:
        write_docs(REPO / "docs" / "lattice_bench.md", rows, args.quick, (load0, load1))
        print(f"wrote {REPO / 'docs' / 'lattice_bench.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
