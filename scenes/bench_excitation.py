"""Cost of the Karma excitation + tension step on the seed's 3D slab (150 x 150 x 40 nodes).

For f32 and f64, and for fibers along x (no cross terms: a 7-point stencil) and
rotating fibers (the 11-point stencil with the off-diagonal terms), it measures in the same process:

- the Taichi step (:class:`emtaichi.excitation.karma.Excitation`, h(U) from its table) and, for reference, the
  same step with the exact ``exp`` (``h_table=False``);
- the vectorised numpy step of the same scheme (:class:`emtaichi.excitation.karma.NumpyKarma`, same formulas
  and precision, v^M by repeated squaring, exact exp);
- a STREAM triad ``a = b + s c`` in a Taichi kernel over 3 x 3.6 M elements (the machine's bandwidth as
  the kernels see it) and in numpy;
- the memory-bandwidth limit of the step: it must read U, v, Ta and write U, v, Ta once per cell
  (6 values: 24 B in f32, 48 B in f64; neighbours come from cache), so cells/s <= bandwidth / bytes;
- the accuracy cost of the h(U) table: CV, APD and Ta peak of the seed's 1D pulse (dx 0.3 mm,
  dt 0.2 ms) with and without it.

Timings are medians over interleaved repetitions (Taichi and numpy alternate, so load from other users
of the shared machine hits both); the ratios are the figures to quote. Writes
``fields/bench_excitation.json`` and ``docs/excitation_bench.md`` (``--json`` / ``--md`` to change).

Usage: ``python scenes/bench_excitation.py [--quick]`` (``--quick``: a 60 x 60 x 16 slab, few repetitions).
"""

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def triad(ti, n, dtype, reps):
    a = ti.field(dtype, n)
    b = ti.field(dtype, n)
    c = ti.field(dtype, n)
    b.fill(1.0)
    c.fill(2.0)

    @ti.kernel
    def k(s: float):
        for i in a:
            a[i] = b[i] + s * c[i]

    k(3.0)
    ti.sync()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(5):
            k(3.0)
        ti.sync()
        ts.append((time.perf_counter() - t0) / 5)
    nbytes = 3 * n * (4 if dtype == ti.f32 else 8)
    return nbytes / float(np.median(ts)), nbytes / float(np.min(ts))


def numpy_triad(n, dtype, reps):
    b = np.ones(n, dtype)
    c = np.full(n, 2.0, dtype)
    a = np.empty(n, dtype)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        np.multiply(c, dtype(3.0), out=a)
        np.add(a, b, out=a)
        ts.append(time.perf_counter() - t0)
    return 3 * n * np.dtype(dtype).itemsize / float(np.median(ts))


def bench_precision(prec, shape, reps, steps):
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=getattr(ti, prec), offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    from emtaichi.excitation.karma import Excitation, NumpyKarma
    from emtaichi.core.fibers import Fibers

    npd = np.float32 if prec == "f32" else np.float64
    ncell = int(np.prod(shape))
    bw_med, bw_max = triad(ti, 4 * ncell, getattr(ti, prec), reps)
    bw_np = numpy_triad(4 * ncell, npd, reps)
    nbytes = 6 * np.dtype(npd).itemsize
    rng = np.random.default_rng(0)
    # a physiological mixture of states: resting, excited and recovering cells
    U0 = np.where(rng.random(shape) < 0.4, 3.7, 0.02) * (1 + 0.01 * rng.random(shape))
    v0 = rng.random(shape) * 1.0
    rows = []
    for fname, fib in (("x", Fibers.uniform(0.0)), ("rotating", Fibers.rotating())):
        ex = Excitation(shape, 0.3e-3, fibers=fib, precision=prec)
        exx = Excitation(shape, 0.3e-3, fibers=fib, precision=prec, h_table=False)
        nk = NumpyKarma(shape, 0.3e-3, fibers=fib, dtype=npd)
        dt = 0.5 * ex.dt_max
        for e in (ex, exx):
            e.set_state(U0, v0, None)
            e.step(dt)                       # compile both parities
            e.step(dt)
        nk.U, nk.v, nk.Ta = U0.astype(npd), v0.astype(npd), np.zeros(shape, npd)
        nk.step(dt)
        ti.sync()
        t_ti, t_ex, t_np = [], [], []
        for _ in range(reps):
            for e, store in ((ex, t_ti), (exx, t_ex)):
                e.set_state(U0, v0, None)
                ti.sync()
                t0 = time.perf_counter()
                e.step(dt, steps)
                ti.sync()
                store.append((time.perf_counter() - t0) / steps)
            nk.U, nk.v = U0.astype(npd), v0.astype(npd)
            t0 = time.perf_counter()
            nk.step(dt)
            t_np.append(time.perf_counter() - t0)
        ti_s, ex_s, np_s = (float(np.median(x)) for x in (t_ti, t_ex, t_np))
        ratios = [b / a for a, b in zip(t_ti, t_np)]
        rows.append(dict(
            precision=prec, fibers=fname, shape=list(shape), cells=ncell,
            taichi_step_ms=ti_s * 1e3, taichi_exact_exp_step_ms=ex_s * 1e3, numpy_step_ms=np_s * 1e3,
            taichi_cell_updates_per_s=ncell / ti_s, taichi_exact_cell_updates_per_s=ncell / ex_s,
            numpy_cell_updates_per_s=ncell / np_s,
            speedup_vs_numpy=np_s / ti_s, speedup_vs_numpy_paired_median=float(np.median(ratios)),
            table_speedup_vs_exact=ex_s / ti_s,
            bytes_per_cell=nbytes, stream_triad_GBps=bw_med / 1e9, stream_triad_best_GBps=bw_max / 1e9,
            numpy_triad_GBps=bw_np / 1e9,
            bandwidth_bound_cell_updates_per_s=bw_med / nbytes,
            fraction_of_bandwidth_bound=(ncell / ti_s) / (bw_med / nbytes),
        ))
        print(f"{prec} {fname:8s}: taichi {ti_s * 1e3:7.2f} ms ({ncell / ti_s / 1e6:6.1f} M cells/s), "
              f"exact exp {ex_s * 1e3:7.2f} ms, numpy {np_s * 1e3:7.1f} ms -> {np_s / ti_s:4.1f}x numpy; "
              f"triad {bw_med / 1e9:5.1f} GB/s, bound {bw_med / nbytes / 1e6:6.0f} M cells/s "
              f"({100 * (ncell / ti_s) / (bw_med / nbytes):4.1f} %)", flush=True)
        del ex, exx
    # accuracy cost of the h(U) table on the seed's pulse
    from emtaichi.experiments.cable import run_cable

    acc = {}
    for tab in (True, False):
        r = run_cable(100, 0.3e-3, 0.2e-3, 0.45, precision=prec, h_table=tab)
        acc["table" if tab else "exact"] = dict(cv=r.cv, apd=r.apd, ta_peak=r.ta_peak,
                                                t_act_mid=float(r.t_act[50]))
    acc["cv_rel_diff"] = acc["table"]["cv"] / acc["exact"]["cv"] - 1
    acc["apd_diff_s"] = acc["table"]["apd"] - acc["exact"]["apd"]
    acc["ta_peak_rel_diff"] = acc["table"]["ta_peak"] / acc["exact"]["ta_peak"] - 1
    acc["t_act_mid_diff_s"] = acc["table"]["t_act_mid"] - acc["exact"]["t_act_mid"]
    print(f"{prec} h table vs exact: CV {acc['cv_rel_diff']:+.2e} rel, APD {acc['apd_diff_s']:+.1e} s, "
          f"Ta peak {acc['ta_peak_rel_diff']:+.2e} rel", flush=True)
    ti.reset()
    return rows, acc


def write_md(path, out):
    lines = [
        "# Excitation step benchmark",
        "",
        f"Written by `scenes/bench_excitation.py{' --quick' if out['quick'] else ''}` on "
        f"{out['machine']} ({out['date']}). Slab {out['shape'][0]} x {out['shape'][1]} x "
        f"{out['shape'][2]} nodes, a = 0.3 mm, forward Euler step of U, v and Ta. Medians of "
        f"{out['reps']} interleaved repetitions; the machine is shared, so quote the ratios.",
        "",
        "| precision | fibers | Taichi ms/step | M cell-updates/s | exact-exp Taichi ms | numpy ms | "
        "x numpy | triad GB/s | bound M cells/s | % of bound |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        lines.append(
            f"| {r['precision']} | {r['fibers']} | {r['taichi_step_ms']:.2f} | "
            f"{r['taichi_cell_updates_per_s'] / 1e6:.1f} | {r['taichi_exact_exp_step_ms']:.2f} | "
            f"{r['numpy_step_ms']:.1f} | {r['speedup_vs_numpy']:.1f} | {r['stream_triad_GBps']:.1f} | "
            f"{r['bandwidth_bound_cell_updates_per_s'] / 1e6:.0f} | "
            f"{100 * r['fraction_of_bandwidth_bound']:.0f} |")
    lines += ["", "Bound: the step reads and writes U, v, Ta once per cell (24 B in f32, 48 B in f64); "
              "cells/s cannot exceed triad bandwidth / bytes. The step is compute-bound well below it.",
              "", "Accuracy cost of the h(U) table (seed pulse: dx 0.3 mm, dt 0.2 ms, 3 cm cable):", "",
              "| precision | CV rel. diff | APD diff (s) | Ta peak rel. diff | activation time diff (s) |",
              "|---|---|---|---|---|"]
    for prec, a in out["accuracy"].items():
        lines.append(f"| {prec} | {a['cv_rel_diff']:+.1e} | {a['apd_diff_s']:+.1e} | "
                     f"{a['ta_peak_rel_diff']:+.1e} | {a['t_act_mid_diff_s']:+.1e} |")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small slab, few repetitions (smoke test)")
    ap.add_argument("--json", default=str(ROOT / "fields" / "bench_excitation.json"))
    ap.add_argument("--md", default=str(ROOT / "docs" / "excitation_bench.md"))
    args = ap.parse_args(argv)
    shape = (60, 60, 16) if args.quick else (150, 150, 40)
    reps = 3 if args.quick else 7
    steps = 3 if args.quick else 5
    rows, acc = [], {}
    for prec in ("f32", "f64"):
        r, a = bench_precision(prec, shape, reps, steps)
        rows += r
        acc[prec] = a
    out = dict(quick=args.quick, shape=list(shape), reps=reps, steps_per_rep=steps, rows=rows,
               accuracy=acc, machine=f"{platform.machine()} {platform.processor() or ''}".strip(),
               date=time.strftime("%Y-%m-%d %H:%M"))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    write_md(args.md, out)
    print(f"wrote {args.json} and {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
