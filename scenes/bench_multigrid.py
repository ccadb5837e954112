"""bench_multigrid: the quasi-static multigrid's V-cycle, its contraction and its cost against the lattice.

For each lattice (cubes 20^3, 40^3, 80^3 and the seed's slab 150 x 150 x 40 nodes, the seed's material,
fibers rotating through the thickness, at rest: the tangent of the unloaded lattice, an equilibrium, so
that its null space is exactly the rigid modes the pins remove)
and precision of the multigrid (f32, f64), in one process:

- the levels and the set-up time (81 probes of the Jacobian-vector product, Galerkin levels, LU);
- the mean error contraction per V-cycle on ``K x = 0`` (``LatticeMultigrid.contraction``: 12 cycles
  from a random start, the rigid component removed, the first two cycles skipped);
- the wall time of one V-cycle, of one force pass of the f64 twin (``Lattice.prime``) and of one
  dynamic substep of the f32 lattice of the same size (``Lattice.step``), so that a V-cycle's cost reads
  in force passes and in substeps whatever the machine's load.

Writes ``OUT/bench_multigrid.json`` and a Markdown table on stdout (and, unless ``--no-docs``, into
the head of ``docs/multigrid_bench.md``, keeping its sections from the first ``## `` heading on).
``--quick``: 16^3 and 20^3 only.

``--levers``: instead, the cheap levers of the cycle, each setting of :meth:`LatticeMultigrid.set_cycle`
side by side on one f32 multigrid per lattice (one build, what the quasi-static solver uses): the cycle's
shape (V, W, F), the fine and the coarse levels' Chebyshev degree and interval, and the two-grid limit
of the coarse space (the fine level's coarse correction by W-cycles on the second level, nearly exact).
Per setting: the contraction, the cycle's work in fine-stencil applications (counted,
``LatticeMultigrid.last_work``), its wall time over one fine stencil application's in the same process,
and the rates per unit of work, ``-ln(contraction) / work`` and ``-ln(contraction) / cycle time``.
Writes ``OUT/bench_multigrid_levers.json`` and a Markdown table on stdout (docs/multigrid_bench.md
quotes it by hand).

    python scenes/bench_multigrid.py [--quick] [--sizes 20,40,80,slab] [--out DIR] [--no-docs]
    python scenes/bench_multigrid.py --levers [--sizes 20,40,slab3a,plate,slab] [--out DIR]
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SIZES = {"16": (16, 16, 16), "20": (20, 20, 20), "40": (40, 40, 40), "80": (80, 80, 80),
         "slab": (150, 150, 40), "slab3a": (50, 50, 14), "plate": (16, 14, 3)}
#: coarse_dofs per lattice for --levers (default 20 000, the solver's): the thin plate is lowered so
#: that it has the four levels of the documented 0.84 (tests/test_multigrid.py's plate)
LEVER_COARSE_DOFS = {"plate": 60}
#: --levers: lattices also measured with a lower coarse_dofs (one level more, a smaller LU)
LEVER_REBUILD = {"slab3a": 3000}
#: --levers settings: (label, set_cycle keywords); the full list on every lattice but the seed's slab
LEVERS = [
    ("V, degree 4 (today)", {}),
    ("W", {"cycle": "W"}),
    ("F", {"cycle": "F"}),
    ("V, fine degree 3", {"degree": 3}),
    ("V, fine degree 3, range 10", {"degree": 3, "smoothing_range": 10.0, "coarse_smoothing_range": 20.0}),
    ("V, fine degree 6", {"degree": 6, "coarse_degree": 4}),
    ("V, fine degree 6, range 40", {"degree": 6, "smoothing_range": 40.0, "coarse_degree": 4,
                                    "coarse_smoothing_range": 20.0}),
    ("V, coarse degree 8", {"coarse_degree": 8}),
    ("V, coarse degree 8, range 60", {"coarse_degree": 8, "coarse_smoothing_range": 60.0}),
    ("W, coarse degree 8, range 60", {"cycle": "W", "coarse_degree": 8, "coarse_smoothing_range": 60.0}),
    ("two-grid limit (fine degree 4)", {"two_grid_cycles": 6}),
]
LEVERS_SLAB = ["V, degree 4 (today)", "W", "F", "V, fine degree 6, range 40", "V, coarse degree 8, range 60",
               "two-grid limit (fine degree 4)"]


def _timed(fn, reps):
    import taichi as ti

    fn()
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    ti.sync()
    return (time.perf_counter() - t0) / reps


def run_size(name, shape, precisions):
    import taichi as ti

    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import Lattice, LatticeParams
    from emtaichi.mechanics.multigrid import LatticeMultigrid
    from emtaichi.mechanics.supports import choose_pins
    from emtaichi.mechanics.tangent import LatticeTangent

    P = LatticeParams.seed_slab()
    fib = Fibers.rotating()
    cs = tuple(n - 1 for n in shape)
    twin = Lattice(P, shape, fib, precision="f64", damping=False, active=True, cube_tension=True,
                   serial=False)
    ta = ti.field(ti.f64, shape=cs)          # zero: the tangent at rest, whose null space is rigid
    twin.set_state(None, None, ta)
    X = np.stack(np.meshgrid(*[np.arange(n) * P.a for n in shape], indexing="ij"), -1)
    pins, basis = choose_pins(X, np.zeros(shape + (3,), bool))
    t_force = _timed(lambda: twin.prime(ta), 5)
    dyn = Lattice(P, shape, fib, precision="f32", active=True, cube_tension=True, serial=False)
    ta32 = ti.field(ti.f32, shape=cs)
    ta32.fill(0.05)
    dyn.set_state(None, None, ta32)
    dt = 0.9 * dyn.stability()["dt_max"]
    t_sub = _timed(lambda: dyn.step(dt, ta32, n=5), 2) / 5
    del dyn
    rows = []
    for prec in precisions:
        mg = LatticeMultigrid(LatticeTangent(twin), pins=pins, rigid_basis=basis, precision=prec)
        mg.build()                      # compiles; the second build is the one timed
        t_build = mg.build()
        rho = mg.contraction(12)
        b = np.random.default_rng(1).standard_normal(3 * int(np.prod(shape)))
        t_v = _timed(lambda: mg.solve(b, 1), 3)
        rows.append({"lattice": name, "shape": list(shape), "precision": prec, "cycle": mg.cycle_shape,
                     "levels": [list(s) for s in mg.level_shapes], "build_s": t_build,
                     "contraction": rho, "vcycle_s": t_v, "force_pass_s": t_force, "substep_s": t_sub,
                     "vcycle_in_force_passes": t_v / t_force, "vcycle_in_substeps": t_v / t_sub})
        print(f"{name} {prec}: levels {mg.level_shapes}, build {t_build:.2f} s, contraction {rho:.3f}, "
              f"V-cycle {t_v * 1e3:.1f} ms = {t_v / t_force:.1f} force passes = {t_v / t_sub:.1f} "
              f"substeps", flush=True)
        del mg
    return rows


def run_levers(name, shape, labels, cycles, reps, coarse_dofs=None):
    """Every setting of ``labels`` (of :data:`LEVERS`) on one f32 multigrid of the lattice at rest
    (``coarse_dofs``: the multigrid's, default :data:`LEVER_COARSE_DOFS` or 20 000)."""
    import taichi as ti

    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import Lattice, LatticeParams
    from emtaichi.mechanics.multigrid import LatticeMultigrid, _k_apply
    from emtaichi.mechanics.supports import choose_pins
    from emtaichi.mechanics.tangent import LatticeTangent

    P = LatticeParams.seed_slab()
    cs = tuple(n - 1 for n in shape)
    twin = Lattice(P, shape, Fibers.rotating(), precision="f64", damping=False, active=True,
                   cube_tension=True, serial=False)
    ta = ti.field(ti.f64, shape=cs)
    twin.set_state(None, None, ta)
    X = np.stack(np.meshgrid(*[np.arange(n) * P.a for n in shape], indexing="ij"), -1)
    pins, basis = choose_pins(X, np.zeros(shape + (3,), bool))
    mg = LatticeMultigrid(LatticeTangent(twin), pins=pins, rigid_basis=basis, precision="f32",
                          coarse_dofs=coarse_dofs or LEVER_COARSE_DOFS.get(name, 20_000))
    t0 = time.perf_counter()
    mg.build()                                  # the first build compiles: reported as is
    t_build = time.perf_counter() - t0
    fine = mg.levels[0]
    t_apply = _timed(lambda: _k_apply(fine.S, fine.d, fine.r), 5)
    bc = np.random.default_rng(2).standard_normal(3 * mg.levels[-1].n_nodes)
    t_lu = _timed(lambda: mg._lu.solve(bc), 5)          # the coarsest solve, not in the counted work
    b = np.random.default_rng(1).standard_normal(3 * int(np.prod(shape)))
    settings = dict(LEVERS)
    rows = []
    for label in labels:
        mg.set_cycle(**{"cycle": "V", **settings[label]})       # V unless the setting says
        rho = mg.contraction(cycles)
        mg.solve(b, 1)
        work = mg.last_work
        t_c = _timed(lambda: mg.solve(b, 1), reps)
        # the unit timed again beside each setting: under a changing load one early timing drifts
        t_apply = _timed(lambda: _k_apply(fine.S, fine.d, fine.r), 5)
        rate = -math.log(max(rho, 1e-300))
        row = {"lattice": name if coarse_dofs is None else f"{name}, coarse_dofs {coarse_dofs}",
               "shape": list(shape), "levels": [list(s) for s in mg.level_shapes], "lu_s": t_lu,
               "lu_in_applies": t_lu / t_apply,
               "setting": label, "set_cycle": settings[label], "build_s": t_build,
               "contraction": rho, "work": work, "cycle_s": t_c, "apply_s": t_apply,
               "cycle_in_applies": t_c / t_apply, "rate_per_work": rate / work,
               "rate_per_apply_time": rate / (t_c / t_apply), "load": os.getloadavg()[0]}
        rows.append(row)
        print(f"{row['lattice']} {label}: contraction {rho:.3f}, work {work:.2f} applies, cycle "
              f"{t_c / t_apply:.1f} applies' time ({t_c * 1e3:.0f} ms), -ln rho / work "
              f"{row['rate_per_work']:.3f}, per time {row['rate_per_apply_time']:.3f}, one coarsest LU "
              f"solve {t_lu / t_apply:.1f} applies' time "
              f"(load {row['load']:.1f})", flush=True)
    del mg
    return rows


def lever_table(rows, load0, load1):
    lines = [f"`--levers`, {platform.machine()} with {os.cpu_count()} CPU threads, 1-minute load average "
             f"{load0:.1f} at the start, {load1:.1f} at the end; work and time in fine-stencil applications "
             "(counted; measured in the same process), rates `-ln(contraction)` per unit:", "",
             "| lattice | levels | setting | contraction | work (applies) | time (applies) "
             "| -ln rho / work | -ln rho / time | coarsest LU solve (applies) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lv = " > ".join("x".join(str(n) for n in s) for s in r["levels"])
        lines.append(f"| {r['lattice']} | {lv} | {r['setting']} | {r['contraction']:.3f} | {r['work']:.2f} | "
                     f"{r['cycle_in_applies']:.1f} | {r['rate_per_work']:.3f} | {r['rate_per_apply_time']:.3f} | "
                     f"{r['lu_in_applies']:.1f} |")
    return "\n".join(lines) + "\n"


def table(rows, load0, load1):
    lines = ["# Quasi-static multigrid benchmark", "",
             f"Written by `scenes/bench_multigrid.py` on {platform.machine()} with {os.cpu_count()} CPU "
             f"threads; 1-minute load average {load0:.1f} at the start, {load1:.1f} at the end (ratios to "
             "the force pass and the substep are measured in the same process and are what holds).", "",
             "The lattice: the seed's material, fibers rotating 0 to 90 degrees through the thickness, the "
             "tangent at rest, free boundaries (pinned 3-2-1). Contraction: mean "
             f"error reduction per cycle ({rows[0].get('cycle', 'V')}-cycle) on K x = 0 (Chebyshev degree "
             "4 over nodal block Jacobi, Galerkin coarse levels, LU below 20 000 unknowns).", "",
             "| lattice | nodes | precision | levels | set-up s | contraction per V-cycle | V-cycle ms "
             "| V-cycle in force passes | V-cycle in dynamic substeps |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lv = " > ".join("x".join(str(n) for n in s) for s in r["levels"])
        lines.append(f"| {r['lattice']} | {int(np.prod(r['shape']))} | {r['precision']} | {lv} | "
                     f"{r['build_s']:.2f} | {r['contraction']:.3f} | {r['vcycle_s'] * 1e3:.1f} | "
                     f"{r['vcycle_in_force_passes']:.1f} | {r['vcycle_in_substeps']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="16^3 and 20^3 only (a smoke test)")
    ap.add_argument("--sizes", default="20,40,80,slab", help="comma-separated of 16, 20, 40, 80, slab")
    ap.add_argument("--precisions", default="f32,f64")
    ap.add_argument("--out", default="fields")
    ap.add_argument("--no-docs", action="store_true")
    ap.add_argument("--levers", action="store_true", help="the cycle's cheap levers side by side (f32)")
    ap.add_argument("--cycles", type=int, default=12, help="--levers: cycles per contraction (first 2 skipped)")
    args = ap.parse_args(argv)
    sizes = ["16", "20"] if args.quick else args.sizes.split(",")
    bad = [s for s in sizes if s not in SIZES]
    if bad:
        ap.error(f"--sizes must be among {', '.join(SIZES)}, got {', '.join(bad)}")
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=ti.f32, offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    load0 = os.getloadavg()[0]
    rows = []
    if args.levers:
        labels_all = [lab for lab, _ in LEVERS]
        for s in sizes:
            slab = s in ("slab", "80")
            rows += run_levers(s, SIZES[s], LEVERS_SLAB if slab else labels_all,
                               min(args.cycles, 8) if slab else args.cycles, 1 if slab else 3)
            if s in LEVER_REBUILD:
                rows += run_levers(s, SIZES[s], ["V, degree 4 (today)", "W", "V, fine degree 6, range 40"],
                                   args.cycles, 3, coarse_dofs=LEVER_REBUILD[s])
        md = lever_table(rows, load0, os.getloadavg()[0])
        print(md)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_multigrid_levers.json").write_text(json.dumps({"rows": rows}, indent=1))
        return 0
    for s in sizes:
        rows += run_size(s, SIZES[s], args.precisions.split(","))
    load1 = os.getloadavg()[0]
    md = table(rows, load0, load1)
    print(md)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_multigrid.json").write_text(json.dumps({"rows": rows, "load": [load0, load1]}, indent=1))
    if not args.no_docs and not args.quick:
        # the table replaces the generated head only; the measured sections below it (from the first
        # "## " heading: the coarse-space prototype, smoothed aggregation) are kept
        doc = REPO / "docs" / "multigrid_bench.md"
        old = doc.read_text() if doc.exists() else ""
        tail = old[old.index("\n## ") + 1:] if "\n## " in old else ""
        doc.write_text(md + ("\n" + tail if tail else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
