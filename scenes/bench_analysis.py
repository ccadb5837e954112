"""Benchmark: analysing a 320 x 320 x 64-frame record (phase, singularities, tips, classification).

The record is the anisotropic spiral (fibers along x, free edges, L = 3 lambda_s: the seed's case, 5
singularities per frame) solved by the 2D eigenstrain solver, float32 like the scenes' records, with Ta
as the electrical signal. Each part of :func:`emtaichi.analysis.pipeline.analyse` is timed (best of
``--repeat``), and the whole is compared with a baseline measured in the same process: one numpy FFT
along time of the same array (``numpy.fft.fft``, single thread), so the ratios hold on a noisy shared
machine. Writes ``fields/bench_analysis.json`` and ``docs/analysis_bench.md``.

Usage: ``python scenes/bench_analysis.py [--cells 320] [--frames 64] [--repeat 3] [--out fields]``
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from emtaichi.analysis.pipeline import analyse  # noqa: E402


def make_record(cells: int, frames: int):
    from emtaichi.plane2d import patterns
    from emtaichi.plane2d.eigenstrain import PlaneStressSolver
    from emtaichi.core.fibers import Fibers

    L = 3.0
    fib = Fibers.parse("x")
    xs = patterns.cell_centres(cells, L)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    solver = PlaneStressSolver(cells, L, 0.4, fib, "free", "auto", 1e-8)
    Ta = np.empty((frames, cells, cells), np.float32)
    S = np.empty_like(Ta)
    for f in range(frames):
        Ta[f] = patterns.Ta(X, Y, f / frames, "spiral", fib, L=L)
        S[f] = solver.fiber_strain(solver.solve(Ta[f]))
    return xs, Ta, S


def best(fn, repeat):
    out, ts = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=320)
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="fields")
    ap.add_argument("--doc", default=str(ROOT / "docs" / "analysis_bench.md"))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    xs, Ta, S = make_record(a.cells, a.frames)
    gen_s = time.perf_counter() - t0
    times = np.arange(a.frames) / a.frames
    base_s, _ = best(lambda: np.fft.fft(S, axis=0), a.repeat)
    parts = {}
    total_s = []
    summary = None
    for _ in range(a.repeat):
        t1 = time.perf_counter()
        res = analyse(S, (xs, xs), times, elec_signal=Ta, abs_floor=1.5e-7, elec_abs_floor=1.5e-7)
        total_s.append(time.perf_counter() - t1)
        for k, v in res.timings.items():
            parts[k] = min(parts.get(k, np.inf), v)
        summary = res.summary
    total = min(total_s)
    result = {
        "record": {"cells": a.cells, "frames": a.frames, "dtype": "float32",
                   "signals": "mech (eps_ff) and elec (Ta)", "pattern": "aniso spiral L=3"},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "numpy": np.__version__},
        "record_generation_s": gen_s,
        "baseline_numpy_fft_s": base_s,
        "parts_s": parts,
        "total_s": total,
        "total_over_baseline": total / base_s,
        "parts_over_baseline": {k: v / base_s for k, v in parts.items()},
        "mech_count_hist": summary["mech_count_hist"],
        "tips_count_mean": summary["tips_count_mean"],
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_analysis.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Analysis cost (measured by `scenes/bench_analysis.py`)",
        "",
        f"Record: {a.cells} x {a.cells} cells x {a.frames} frames, float32, two signals (strain eps_ff and Ta "
        "of the anisotropic spiral, L = 3 lambda_s). Best of "
        f"{a.repeat}; {os.cpu_count()} CPUs (shared), so read the ratios against the baseline "
        "(one single-threaded `numpy.fft.fft` along time of the strain array, measured in the same process).",
        "",
        "| part | seconds | / baseline |",
        "|---|---|---|",
    ]
    names = {"phase_s": "Hilbert phase + amplitude (both signals)",
             "singularities_s": "line-integral singularities + masks (both signals)",
             "tips_s": "contour-intersection tips (two levels, mech)",
             "classification_s": "scores, pairing (mech)"}
    for k, v in parts.items():
        lines.append(f"| {names.get(k, k)} | {v:.2f} | {v / base_s:.1f} |")
    lines += [f"| **whole analysis** | **{total:.2f}** | **{total / base_s:.1f}** |",
              f"| baseline: numpy FFT along time | {base_s:.3f} | 1 |", "",
              f"Singularities per frame found: {summary['mech_count_hist']} (count: frames).", ""]
    Path(a.doc).parent.mkdir(parents=True, exist_ok=True)
    Path(a.doc).write_text("\n".join(lines))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
