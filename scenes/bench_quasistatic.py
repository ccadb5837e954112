"""bench_quasistatic: cost of a quasi-static lattice solve (cold and warm) and the free-vibration modes.

For each lattice (the seed's 40^3 cube and 150 x 150 x 40 slab, at spacings a, 2a, 3a with the seed's
material, :func:`emtaichi.mechanics.quasistatic.coarse_shape`), in one process:

- a cold solve: a fresh :class:`emtaichi.mechanics.quasistatic.QuasiStatic` (pattern set-up included) from the
  reference configuration under a scroll-like tension (a one-armed spiral of ``Ta`` up to ``--ta-max``,
  straight filament along z, rotating fibers 0 to 90 degrees);
- warm solves: the next output frames (the spiral turned by ``2 pi f dt_frame`` each, ``f`` the scroll
  frequency), each from the previous solution with the AMG hierarchy reused while the tangent changes
  little;
- the baseline in the same process: the dynamic Taichi lattice (f64, parallel step) over one frame
  interval at its largest stable dt and at the seed's dt;
- with ``--modes`` (at the spacings ``--mode-spacings``): the lowest free-vibration modes and their
  Kelvin-Voigt damping, the dynamic amplification ``1 / |1 - r^2 + 2 i zeta r|`` (``r = f / f_mode``) a
  harmonic drive at the scroll frequency sees, and the quasi-static error of the scroll's first harmonic
  (:meth:`emtaichi.mechanics.quasistatic.QuasiStatic.harmonic_error`) with rotating and with uniform fibers.

Prints a table and writes ``OUT/bench_quasistatic.json``. ``--quick``: small lattices (smoke test).

    python scenes/bench_quasistatic.py [--quick] [--out DIR] [--cases cube,slab] [--spacings 1,2,3]
                                       [--modes] [--mode-spacings 3,2] [--frames 2]
                                       [--slab-full]
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CASES = {"cube": (40, 40, 40), "slab": (150, 150, 40)}


def scroll_phase(shape):
    """Phase ``theta - 2 pi r / lambda`` of a one-armed spiral about the box's z axis (wavelength 2/3 of
    the box width), node-indexed, uniform in z (a straight scroll filament)."""
    X = np.stack(np.meshgrid(*[np.arange(s, dtype=float) for s in shape], indexing="ij"), -1)
    cx, cy = (shape[0] - 1) / 2, (shape[1] - 1) / 2
    r = np.hypot(X[..., 0] - cx, X[..., 1] - cy)
    th = np.arctan2(X[..., 1] - cy, X[..., 0] - cx)
    return th - 2 * math.pi * r / (max(shape[:2]) / 1.5)


def scroll_ta(shape, phase, ta_max):
    """Node-indexed scroll-like ``Ta = ta_max (1 + cos(psi - phase)) / 2`` (:func:`scroll_phase`)."""
    return ta_max * 0.5 * (1 + np.cos(scroll_phase(shape) - phase))


def dynamic_frame_cost(P, shape, frame_s, reps=20):
    """Seconds of the Taichi lattice (f64, parallel step) per frame interval at dt_max and seed dt."""
    import taichi as ti

    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import SEED_SLAB_DT, Lattice

    lat = Lattice(P, shape, Fibers.rotating(), precision="f64", active=True, serial=False)
    ta = ti.field(ti.f64, shape=shape)
    ta.from_numpy(scroll_ta(shape, 0.0, 0.1))
    lat.set_state(None, None, ta)
    dt_max = lat.stability()["dt_max"]
    lat.step(dt_max, ta=ta, n=2)
    ti.sync()
    t0 = time.perf_counter()
    lat.step(dt_max, ta=ta, n=reps)
    ti.sync()
    t_step = (time.perf_counter() - t0) / reps
    dt_seed = SEED_SLAB_DT * P.a / 3e-4   # the seed's dt scales with the spacing (same C)
    return {"step_s": t_step, "dt_max_s": dt_max, "frame_s_at_dt_max": t_step * math.ceil(frame_s / dt_max),
            "frame_s_at_seed_dt": t_step * math.ceil(frame_s / dt_seed)}


def bench_case(name, shape0, m, args):
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.mechanics.quasistatic import QuasiStatic, coarse_shape

    P = LatticeParams.seed_slab(a=3e-4 * m)
    shape = coarse_shape(shape0, m)
    n = shape[0] * shape[1] * shape[2]
    dphi = 2 * math.pi * args.scroll_hz * args.frame_ms * 1e-3
    row = {"case": name, "spacing_a": m, "shape": list(shape), "nodes": n}
    if not args.no_dynamic:
        # first: Taichi compiles from the source file, which must not change after import
        row["dynamic"] = dynamic_frame_cost(P, shape, args.frame_ms * 1e-3)
        d = row["dynamic"]
        print(f"{name} {m}a {shape}: dynamic lattice {d['step_s'] * 1e3:.2f} ms/step, one "
              f"{args.frame_ms:g} ms frame {d['frame_s_at_dt_max']:.1f} s at dt_max "
              f"{d['dt_max_s'] * 1e6:.2f} us, {d['frame_s_at_seed_dt']:.1f} s at the seed's dt", flush=True)
    t0 = time.perf_counter()
    qs = QuasiStatic(P, shape, Fibers.rotating(), active=True, tol=args.tol)
    row["setup_s"] = time.perf_counter() - t0
    solves = []
    for f in range(1 + args.frames):
        t0 = time.perf_counter()
        info = qs.solve(scroll_ta(shape, f * dphi, args.ta_max))
        wall = time.perf_counter() - t0 + (row["setup_s"] if f == 0 else 0.0)
        solves.append({"kind": "cold" if f == 0 else "warm", "wall_s": wall,
                       "steps": info.steps, "krylov": info.krylov_iterations,
                       "amg_setups": info.amg_setups, "residual": info.residual,
                       "residuals": info.residuals})
        print(f"{name} {m}a {shape}: {solves[-1]['kind']} solve {wall:.1f} s, steps "
              f"{info.steps}, Krylov {info.krylov_iterations}, AMG setups "
              f"{info.amg_setups}", flush=True)
    row["solves"] = solves
    if args.modes and m in args.mode_spacings:
        res = qs.modes(n=args.n_modes)
        r = args.scroll_hz / res["freq_hz"]
        amp = 1 / np.abs(1 - r ** 2 + 2j * res["zeta"] * r)
        row["modes"] = {"freq_hz": res["freq_hz"].tolist(), "zeta": res["zeta"].tolist(),
                        "gamma_per_s": res["gamma"].tolist(), "amplification": amp.tolist(),
                        "time_s": res["time_s"], "applies": res["applies"],
                        "cg_iterations": res["cg_iterations"]}
        print("  modes (Hz): " + ", ".join(f"{f:.1f}" for f in res["freq_hz"])
              + f"; zeta {res['zeta'].min():.3g}..{res['zeta'].max():.3g}; {res['time_s']:.0f} s",
              flush=True)
        # the scroll's first harmonic, Ta = ta_max / 2 (1 + cos(psi - w t)): cos and sin parts
        psi = scroll_phase(shape)
        hc, hs = 0.5 * args.ta_max * np.cos(psi), 0.5 * args.ta_max * np.sin(psi)
        row["harmonic"] = {}
        for fname, fib in (("rotating", Fibers.rotating()), ("uniform", Fibers.uniform(0.0))):
            q = qs if fname == "rotating" else QuasiStatic(P, shape, fib, active=True)
            he = q.harmonic_error(hc, hs, args.scroll_hz, res)
            row["harmonic"][fname] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                      for k, v in he.items()}
            print(f"  quasi-static error of a {args.scroll_hz:g} Hz scroll, {fname} fibers: "
                  f"displacement {he['error_disp']:.2%}, strain (energy norm) {he['error_strain']:.2%}; "
                  f"lowest modes' share of the static strain "
                  + ", ".join(f"{x:.3f}" for x in he["share_strain"]), flush=True)
    return row


def write(args, rows, load0):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"quick": args.quick, "cpu_threads": os.cpu_count(),
              "load_average_1min": [load0, os.getloadavg()[0]], "frame_ms": args.frame_ms,
              "scroll_hz": args.scroll_hz, "ta_max": args.ta_max, "tol": args.tol, "rows": rows}
    (out / "bench_quasistatic.json").write_text(json.dumps(result, indent=2) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small lattices (smoke test)")
    ap.add_argument("--out", default="fields", help="folder of bench_quasistatic.json")
    ap.add_argument("--cases", default="cube,slab", help="comma list of cube, slab")
    ap.add_argument("--spacings", default="1,2,3", help="mechanics spacings in units of a")
    ap.add_argument("--slab-full", action="store_true", help="include the slab at spacing a (900k nodes)")
    ap.add_argument("--frames", type=int, default=2, help="warm solves after the cold one")
    ap.add_argument("--frame-ms", type=float, default=5.0, help="output frame interval, ms")
    ap.add_argument("--scroll-hz", type=float, default=15.0, help="scroll-wave frequency, Hz")
    ap.add_argument("--ta-max", type=float, default=0.1, help="largest tension of the spiral")
    ap.add_argument("--tol", type=float, default=1e-8, help="Newton tolerance (relative residual)")
    ap.add_argument("--modes", action="store_true", help="also the free-vibration modes")
    ap.add_argument("--n-modes", type=int, default=10)
    ap.add_argument("--mode-spacings", default="3,2", help="spacings at which --modes computes modes")
    ap.add_argument("--no-dynamic", action="store_true", help="skip the dynamic lattice baseline")
    args = ap.parse_args(argv)
    if not args.no_dynamic:
        import taichi as ti

        ti.init(arch=ti.cpu, default_fp=ti.f64, offline_cache=True,
                offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            print(f"--cases: unknown case {c!r}; allowed: {', '.join(CASES)}", file=sys.stderr)
            return 2
    spacings = [int(s) for s in args.spacings.split(",")]
    args.mode_spacings = [int(s) for s in args.mode_spacings.split(",")]
    load0 = os.getloadavg()[0]
    rows = []
    for c in cases:
        shape0 = (10, 10, 8) if args.quick else CASES[c]
        for m in spacings:
            if c == "slab" and m == 1 and not (args.slab_full or args.quick):
                continue
            rows.append(bench_case(c, shape0, m, args))
            write(args, rows, load0)            # after every case: a long run keeps what it measured
    write(args, rows, load0)
    load1 = os.getloadavg()[0]
    out = Path(args.out)
    print(f"\n| case | spacing | nodes | cold s (steps) | warm s (steps) | dynamic frame s (dt_max) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cold = r["solves"][0]
        warm = r["solves"][1:]
        ws = (f"{np.mean([w['wall_s'] for w in warm]):.1f} ({'/'.join(str(w['steps']) for w in warm)})"
              if warm else "-")
        dyn = f"{r['dynamic']['frame_s_at_dt_max']:.1f}" if "dynamic" in r else "-"
        print(f"| {r['case']} | {r['spacing_a']}a | {r['nodes']} | {cold['wall_s']:.1f} ({cold['steps']}) "
              f"| {ws} | {dyn} |")
    print(f"load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} threads; wrote "
          f"{out / 'bench_quasistatic.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
