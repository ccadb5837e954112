"""Sweeps on Dask: 2 worker processes against 1 on the singularity-count sweep, and Dask's per-point cost.

The sweep is the seed's count study split into one point per tissue size: ``singularity_count_2d`` with
``Ls`` swept over single sizes (``--quick`` unless ``--full``: 16 cells per lambda_s, 16 frames), each point one run of the
scene in its own worker process (emtaichi.apps.sweep, docs/sweep.md). Sweeps on a LocalCluster of 1 and of 2
workers are interleaved (1, 2, 1, 2, ...) so that a change in the machine's load hits both alike; each is
timed from the call (cluster start included) and from the first submission to the last point's end (the
points' own timestamps, without the cluster's start and stop).

Per-point overhead of Dask, from the rows of the 1-worker sweeps: ``submit -> start`` of the first point
and of every point (the sweep submits a point when a worker thread is free, so this is the scheduler
handing the task to an idle worker), the gap ``end of point k -> start of point k+1`` on the worker (the result goes back and
the next task comes), and the time inside the task outside the scene's run (looking the scene up, the
point's log and row). Each against the median run time of a point.

Usage: ``python scenes/bench_sweep.py [--sizes 1,2,3,4] [--repeat 2] [--full]``; writes
``fields/bench_sweep.json``. ``--full`` runs the points at the scene's default resolution.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from emtaichi.apps import sweep

SCENE = "singularity_count_2d"


def _one(sizes: list[str], workers: int, quick: bool, out: Path) -> dict:
    t0 = time.perf_counter()
    res = sweep.run_sweep(SCENE, {"Ls": sizes}, quick=quick, out=out, workers=workers, fresh=True)
    total = time.perf_counter() - t0
    rows = res.rows
    if res.failed:
        raise SystemExit(f"bench_sweep: points failed: {[(r['id'], r['error']) for r in res.failed]}")
    first = min(r["submitted_at"] for r in rows)
    last = max(r["ended_at"] for r in rows)
    return {"workers": workers, "total_s": total, "submit_to_end_s": last - first, "rows": rows,
            "point_wall_s": float(np.median([r["wall_time_s"] for r in rows])),
            "cpu_per_wall": sum(r["cpu_time_s"] for r in rows) / (last - first)}


def _overheads(runs: list[dict]) -> dict:
    first_start, gaps, inside, wall, s2s = [], [], [], [], []
    for run in runs:
        rows = sorted(run["rows"], key=lambda r: r["started_at"])
        first_start.append(rows[0]["started_at"] - rows[0]["submitted_at"])
        s2s.extend(r["started_at"] - r["submitted_at"] for r in rows)
        for a, b in zip(rows, rows[1:]):
            gaps.append(b["started_at"] - a["ended_at"])
        for r in rows:
            inside.append((r["ended_at"] - r["started_at"]) - r["wall_time_s"])
            wall.append(r["wall_time_s"])
    med = lambda v: float(np.median(v)) if v else float("nan")  # noqa: E731
    return {"first_submit_to_start_s": med(first_start), "submit_to_start_s": med(s2s),
            "between_points_s": med(gaps),
            "inside_task_outside_run_s": med(inside), "point_run_s": med(wall),
            "samples": {"first": len(first_start), "gaps": len(gaps), "points": len(wall)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,2,3,4", help="tissue sizes L / lambda_s, one point each")
    ap.add_argument("--repeat", type=int, default=2, help="sweeps per worker count (interleaved)")
    ap.add_argument("--full", action="store_true", help="the scene's default resolution, not --quick")
    ap.add_argument("--out", default="fields", help="folder of bench_sweep.json")
    args = ap.parse_args()
    import logging

    logging.basicConfig(level=logging.WARNING)
    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]
    quick = not args.full
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    runs = {1: [], 2: []}
    try:
        for rep in range(args.repeat):
            for w in (1, 2):
                r = _one(sizes, w, quick, tmp / f"w{w}")
                runs[w].append(r)
                print(f"repeat {rep + 1}: {w} worker(s): {r['total_s']:.1f} s from the call, "
                      f"{r['submit_to_end_s']:.1f} s from the first submission to the last end, "
                      f"{r['cpu_per_wall']:.2f} CPU s per wall s (load {os.getloadavg()[0]:.1f})",
                      flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t = {w: {k: float(np.median([r[k] for r in runs[w]])) for k in ("total_s", "submit_to_end_s", "point_wall_s", "cpu_per_wall")}
         for w in (1, 2)}
    speed_total = t[1]["total_s"] / t[2]["total_s"]
    speed_points = t[1]["submit_to_end_s"] / t[2]["submit_to_end_s"]
    ov = _overheads(runs[1])
    load = os.getloadavg()
    report = {
        "scene": SCENE, "sizes": sizes, "quick": quick, "repeat": args.repeat,
        "median": {str(w): t[w] for w in (1, 2)},
        "speedup_2_vs_1_from_call": speed_total, "speedup_2_vs_1_submit_to_end": speed_points,
        "overhead_1_worker": ov,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "loadavg_at_end": load,
                    "note": "shared with other jobs while measured: ratios from one process, interleaved"},
    }
    print(f"\n{SCENE} sweep over Ls = {','.join(sizes)} ({'quick' if quick else 'default'} resolution), "
          f"median of {args.repeat} interleaved sweeps each")
    for w in (1, 2):
        print(f"  {w} worker(s): {t[w]['total_s']:7.2f} s from the call   {t[w]['submit_to_end_s']:7.2f} s "
              f"first submission to last end   {t[w]['point_wall_s']:6.2f} s per point   "
              f"{t[w]['cpu_per_wall']:.2f} CPU s per wall s")
    print(f"  2 workers vs 1: {speed_total:.2f}x from the call, {speed_points:.2f}x submission to end")
    print(f"  per point (1 worker): run {ov['point_run_s']:.3f} s; Dask submit -> start of the first "
          f"point {ov['first_submit_to_start_s'] * 1e3:.1f} ms (every point: "
          f"{ov['submit_to_start_s'] * 1e3:.1f} ms), end -> next start "
          f"{ov['between_points_s'] * 1e3:.1f} ms, inside the task outside the run "
          f"{ov['inside_task_outside_run_s'] * 1e3:.1f} ms")
    print(f"  load average at the end {load[0]:.1f} on {os.cpu_count()} CPUs (shared machine)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out / 'bench_sweep.json'}")


if __name__ == "__main__":
    main()
