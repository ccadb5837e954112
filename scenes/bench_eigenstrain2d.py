"""Cost of the 2D plane-stress eigenstrain solve: pyamg (CG + smoothed aggregation) beside a sparse LU.

For cells = 80, 160, 320, 640, 1280 (``--quick``: 80, 160) and the default scene (anisotropic spiral,
fibers along x, free edges, nu = 0.4, L = 3, rtol = 1e-8) it measures

- assembly time of the operator;
- AMG: hierarchy setup time, time and CG iterations per frame with the warm start (each frame starts
  from the previous solution, frames 1/64 of a period apart as in a scene) and without it (from zero);
- LU: factorization time (``splu``, once) and back-substitution time per frame;
- times are CPU seconds of the case's process (``time.process_time``; every solver step is
  single-threaded and BLAS is pinned to one thread), because on the shared 2-core machine the wall
  clock of a job depends on what else runs;
- peak memory of each method: the rise of the resident set size, ``VmHWM - VmRSS`` read from
  ``/proc/self/status``, of a fresh process per (cells, method) from just before assembly to the end
  (RSS, not tracemalloc, because SuperLU and pyamg allocate in C outside Python's tracing);
- LU is skipped, and the table says so, where its extrapolated memory would exceed 40 % of the memory
  available on the machine.

Each case runs in its own subprocess (isolated memory); the per-frame times are medians over the
frames. Timings on a shared 2-core machine are noisy: the table also reports each cost relative to the
80-cell row of the same run, which is what the docs quote. Writes ``fields/bench_eigenstrain2d.json``
and ``docs/eigenstrain2d_bench.md`` (override with ``--json`` / ``--md``).

Usage: ``python scenes/bench_eigenstrain2d.py [--quick] [--frames K] [--cells 80,160,...]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FULL = (80, 160, 320, 640, 1280)
QUICK = (80, 160)
MEM_FRACTION = 0.4


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def _mem_available_bytes() -> int:
    with open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return 0


def run_case(cells: int, method: str, frames: int) -> dict:
    """One (cells, method) case in this process; returns its measurements."""
    import numpy as np

    from emtaichi.plane2d import patterns
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver
    from emtaichi.core.fibers import Fibers

    # CPU seconds: the solvers are single-threaded (BLAS pinned to 1 thread below), so on a shared
    # machine process time tracks the idle wall time far better than the wall clock does.
    PlaneStressSolver.clock = staticmethod(time.process_time)
    fib = Fibers.uniform(0.0)
    xs = patterns.cell_centres(cells, 3.0)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    Tas = [patterns.Ta(X, Y, f / 64, "spiral", fib) for f in range(frames + 1)]
    del X, Y
    rss0 = _status_kb("VmRSS")
    t0 = time.process_time()
    s = PlaneStressSolver(cells, 3.0, 0.4, fib, "free", method, rtol=1e-8)
    out = {"cells": cells, "unknowns": s.unknowns, "nnz": int(s.A.nnz),
           "assembly_s": s.timings["assembly_s"], "setup_s": s.timings["setup_s"]}
    out.update(s.hierarchy_info())
    times, its = [], []
    for f, Ta in enumerate(Tas):
        s.solve(Ta)
        if f > 0:                                   # frame 0 starts from zero in either mode
            times.append(s.last.seconds)
            its.append(s.last.iterations)
    out["frame_s"] = float(np.median(times))
    if method == "amg":
        out["iterations_warm"] = float(np.mean(its))
        s.warm_start = False
        ct, ci = [], []
        for Ta in Tas[1:]:
            s.solve(Ta)
            ct.append(s.last.seconds)
            ci.append(s.last.iterations)
        out["frame_cold_s"] = float(np.median(ct))
        out["iterations_cold"] = float(np.mean(ci))
    out["residual"] = float(s.last.residual)
    out["total_cpu_s"] = time.process_time() - t0
    out["peak_mem_MB"] = (_status_kb("VmHWM") - rss0) / 1024.0
    return out


def _subprocess_case(cells: int, method: str, frames: int, timeout: float) -> dict | None:
    cmd = [sys.executable, __file__, "--case", str(cells), method, "--frames", str(frames)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"skipped": f"timed out after {timeout:.0f} s"}
    if r.returncode != 0:
        return {"skipped": f"failed (rc {r.returncode}): {r.stderr.strip().splitlines()[-1:]}"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def scene_seconds(row: dict, method: str, frames: int = 64) -> float | None:
    d = row.get(method)
    if not d or "skipped" in d:
        return None
    return d["assembly_s"] + d["setup_s"] + frames * d["frame_s"]


def markdown(result: dict) -> str:
    rows = result["rows"]
    base = rows[0]
    L = []
    L.append(f"Measured {result['date']} on {result['machine']} ({result['frames']} frames per size, "
             f"CPU seconds, anisotropic spiral, free edges, rtol 1e-8). Memory: rise of the resident set of a fresh "
             f"process per case (VmHWM - VmRSS). Relative columns: cost / cost at 80 cells, "
             f"against unknowns / unknowns at 80 cells.")
    L.append("")
    L.append("| cells | unknowns | assembly s | AMG setup s | AMG s/frame warm (its) | AMG s/frame cold (its) "
             "| AMG MB | LU factor s | LU s/frame | LU MB | 64-frame scene AMG s | 64-frame scene LU s | faster |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        a, lu = row["amg"], row["lu"]
        sa, sl = scene_seconds(row, "amg"), scene_seconds(row, "lu")
        if lu and "skipped" not in lu:
            lus = f"{lu['setup_s']:.2f} | {lu['frame_s']:.3f} | {lu['peak_mem_MB']:.0f}"
        else:
            why = lu["skipped"] if lu else "skipped"
            lus = f"skipped: {why} | - | -"
        faster = "-" if sa is None else ("LU" if (sl is not None and sl < sa) else "AMG")
        L.append(f"| {row['cells']} | {a['unknowns']} | {a['assembly_s']:.3f} | {a['setup_s']:.2f} | "
                 f"{a['frame_s']:.3f} ({a['iterations_warm']:.1f}) | {a['frame_cold_s']:.3f} "
                 f"({a['iterations_cold']:.1f}) | {a['peak_mem_MB']:.0f} | {lus} | "
                 f"{sa:.1f} | {'-' if sl is None else f'{sl:.1f}'} | {faster} |")
    L.append("")
    L.append("Growth relative to the 80-cell row (unknowns ratio, then each cost's ratio):")
    L.append("")
    L.append("| cells | unknowns x | assembly x | AMG setup x | AMG frame x | LU factor x | LU frame x | LU MB x |")
    L.append("|---|---|---|---|---|---|---|---|")
    b_a, b_l = base["amg"], base["lu"]
    for row in rows:
        a, lu = row["amg"], row["lu"]
        nx = a["unknowns"] / b_a["unknowns"]
        if lu and "skipped" not in lu:
            lr = (f"{lu['setup_s'] / b_l['setup_s']:.0f} | {lu['frame_s'] / b_l['frame_s']:.0f} | "
                  f"{lu['peak_mem_MB'] / max(b_l['peak_mem_MB'], 1e-9):.0f}")
        else:
            lr = "- | - | -"
        L.append(f"| {row['cells']} | {nx:.0f} | {a['assembly_s'] / b_a['assembly_s']:.0f} | "
                 f"{a['setup_s'] / b_a['setup_s']:.0f} | {a['frame_s'] / b_a['frame_s']:.0f} | {lr} |")
    L.append("")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="cells 80 and 160 only (the smoke test)")
    ap.add_argument("--cells", default=None, help="comma-separated sizes (default 80..1280)")
    ap.add_argument("--frames", type=int, default=3, help="frames per size after the first (default 3)")
    ap.add_argument("--json", default=str(ROOT / "fields" / "bench_eigenstrain2d.json"))
    ap.add_argument("--md", default=str(ROOT / "docs" / "eigenstrain2d_bench.md"))
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per case")
    ap.add_argument("--update", action="store_true",
                    help="re-measure only --cells and keep the other rows of the existing --json")
    ap.add_argument("--render", action="store_true", help="only rewrite --md from the existing --json")
    ap.add_argument("--case", nargs=2, metavar=("CELLS", "METHOD"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(int(args.case[0]), args.case[1], args.frames)))
        return 0
    if args.render:
        md = markdown(json.loads(Path(args.json).read_text()))
        Path(args.md).write_text("# 2D eigenstrain solver cost (scenes/bench_eigenstrain2d.py)\n\n" + md)
        print(md)
        return 0
    sizes = QUICK if args.quick else FULL
    if args.cells:
        sizes = tuple(int(c) for c in args.cells.split(","))
    rows = []
    old = {}
    if args.update and Path(args.json).exists():
        old = {r["cells"]: r for r in json.loads(Path(args.json).read_text())["rows"]}
    lu_model = None          # (unknowns, MB) of the last measured LU, for extrapolation
    growth = 5.0             # MB growth per 4x unknowns before two LU sizes are measured
    for cells in sizes:
        print(f"cells {cells}: amg ...", file=sys.stderr, flush=True)
        amg = _subprocess_case(cells, "amg", args.frames, args.timeout)
        if "skipped" in amg:
            print(f"  amg {amg['skipped']}", file=sys.stderr)
            return 1
        amg["frames"] = args.frames
        lu = None
        n_unk = amg["unknowns"]
        if lu_model is not None:
            est = lu_model[1] * (n_unk / lu_model[0]) ** math.log(growth, 4)
            avail = _mem_available_bytes() / 2**20
            if est > MEM_FRACTION * avail:
                lu = {"skipped": f"estimated {est / 1024:.1f} GB > {MEM_FRACTION:.0%} of "
                                 f"{avail / 1024:.1f} GB available"}
        if lu is None:
            print(f"cells {cells}: lu ...", file=sys.stderr, flush=True)
            lu = _subprocess_case(cells, "lu", args.frames, args.timeout)
            if "skipped" not in lu:
                if lu_model is not None and lu["peak_mem_MB"] > lu_model[1] > 0:
                    growth = max(4.0, lu["peak_mem_MB"] / lu_model[1] / (n_unk / lu_model[0]) * 4.0)
                lu_model = (n_unk, max(lu["peak_mem_MB"], 1.0))
        rows.append({"cells": cells, "amg": amg, "lu": lu})
        la = "skipped" if "skipped" in lu else f"factor {lu['setup_s']:.2f}s, {lu['frame_s']:.3f}s/frame"
        print(f"  amg setup {amg['setup_s']:.2f}s, {amg['frame_s']:.3f}s/frame warm "
              f"({amg['iterations_warm']:.1f} its), cold {amg['frame_cold_s']:.3f}s "
              f"({amg['iterations_cold']:.1f} its); lu {la}", file=sys.stderr, flush=True)
    if old:
        new = {r["cells"]: r for r in rows}
        rows = [new.get(c, old.get(c)) for c in sorted(set(old) | set(new))]
    import platform
    result = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "frames": args.frames, "rows": rows,
              "memory": "VmHWM - VmRSS of a fresh process per case, from before assembly to the end"}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    md = markdown(result)
    Path(args.md).parent.mkdir(parents=True, exist_ok=True)
    Path(args.md).write_text("# 2D eigenstrain solver cost (scenes/bench_eigenstrain2d.py)\n\n" + md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
