"""Which focal pacing periods pace the seed's slab 1:1 from rest.

For each period, :func:`emtaichi.experiments.focal.pace` paces the centre of the top surface of a resting slab
(150 x 150 x 40 nodes at dx = 0.3 mm, dt = 0.1 ms, rotating fibers, Re = 0.8, f32; the stimulus of
``scroll_cube``'s focal protocol) and judges from probes at the pacing site, below it at mid-depth and
at the corners of the top and bottom surfaces whether every stimulus produced one wave that crossed the
slab. Prints a markdown table and writes ``DIR/focal_periods.json`` (default ``fields/``).

Usage::

    python scenes/focal_periods.py [--periods 0.10,0.12,...] [--t-end 1.5] [--quick] [--out DIR]

``--quick``: a 40 x 40 x 8 slab at dx = 0.5 mm (seconds per period).
"""

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

log = logging.getLogger("focal_periods")

DEFAULT_PERIODS = "0.08,0.09,0.10,0.11,0.12,0.14,0.16,0.20,0.30"


def _fmt(x, spec=".1f"):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def table(rows) -> str:
    """Markdown table of :class:`emtaichi.experiments.focal.PacingResult` rows."""
    head = ("| period (ms) | stimuli | had time to arrive (far) | activations (far) | ratio | 1:1 "
            "| late ratio | response period (ms) | delay first / last beat (ms) | far probe | capture "
            "| wall (s) |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        out.append(f"| {r.period * 1e3:.0f} | {r.stimuli} | {r.expected[r.far]} | {r.counted[r.far]} | "
                   f"{_fmt(r.ratio, '.3f')} | {'yes' if r.one_to_one else 'no'} | "
                   f"{_fmt(r.late_ratio, '.3f')} | "
                   f"{_fmt(r.response_period * 1e3, '.2f')} | {_fmt(r.delay * 1e3)} / "
                   f"{_fmt(r.last_delay * 1e3)} | {r.far} | `{r.capture}` | {r.wall_s:.0f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--periods", default=DEFAULT_PERIODS, help="comma-separated pacing periods (s)")
    ap.add_argument("--t-end", type=float, default=1.5, help="simulated time per period (s)")
    ap.add_argument("--quick", action="store_true", help="a 40 x 40 x 8 slab at dx = 0.5 mm")
    ap.add_argument("--out", type=Path, default=ROOT / "fields", help="directory of focal_periods.json")
    ap.add_argument("--verbose", "-v", action="store_true", help="log progress within each run")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not args.verbose:
        logging.getLogger("emtaichi.experiments.focal").setLevel(logging.WARNING)
    try:
        periods = [float(x) for x in args.periods.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--periods must be comma-separated numbers (s), got {args.periods!r}")
    if not periods:
        ap.error("--periods must name at least one period")

    import taichi as ti

    from emtaichi.run.context import OFFLINE_CACHE_BYTES

    ti.init(arch=ti.cpu, default_fp=ti.f32, offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    from emtaichi.experiments.focal import pace

    if args.quick:
        shape, dx = (40, 40, 8), 0.5e-3
    else:
        shape, dx = (150, 150, 40), 0.3e-3
    dt = 1e-4
    rows = []
    t0 = time.perf_counter()
    for T in periods:
        r = pace(shape, dx, dt, T, args.t_end, fibers="rotating", Re=0.8, radius=3 * dx, precision="f32")
        rows.append(r)
        log.info("period %.0f ms: far %s %d/%d (ratio %.3f), 1:1 %s, response %.2f ms, %.0f s wall "
                 "(%.1f M node-steps/s)", T * 1e3, r.far, r.counted[r.far], r.expected[r.far], r.ratio,
                 r.one_to_one, r.response_period * 1e3, r.wall_s, r.node_steps_per_s / 1e6)
    total = time.perf_counter() - t0
    print()
    print(f"{shape[0]} x {shape[1]} x {shape[2]} nodes, dx = {dx * 1e3:g} mm, dt = {dt * 1e3:g} ms, "
          f"t_end = {args.t_end:g} s, rotating fibers, Re = 0.8, f32; {total:.0f} s in all")
    print()
    print(table(rows))
    ok = [r.period for r in rows if r.one_to_one]
    if ok:
        print(f"\nshortest period pacing 1:1: {min(ok) * 1e3:.0f} ms")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "focal_periods.json"
    meta = {"shape": list(shape), "dx": dx, "dt": dt, "t_end": args.t_end, "fibers": "rotating",
            "Re": 0.8, "precision": "f32", "total_wall_s": total,
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "shortest_one_to_one": min(ok) if ok else None}
    path.write_text(json.dumps({"meta": meta, "runs": [r.to_dict() for r in rows]}, indent=1))
    log.info("wrote %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
