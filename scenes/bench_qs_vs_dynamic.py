"""bench_qs_vs_dynamic: quasi-static against dynamic mechanics on one excitation, cost and E_f error.

One :class:`emtaichi.coupled.electromechanics.ElectroMechanics` run of ``scroll_cube`` (or the slab of
``scroll_slab``) with the scene's protocol (S1-S2, Karma Re 0.8, the scene's lattice material): the
excitation alone up to ``t_mech``, then the mechanics starts as the scene starts it (static equilibrium
under the tension of that moment, quasi-static start velocity from an equilibrium 20 steps earlier).
Over the window every output frame is computed both ways, in the same process and on the same
excitation:

- dynamic: the coupled stepper (excitation and mechanics substeps, fused) advances one frame; its wall
  time, and ``E_f`` at the frame;
- quasi-static: the static equilibrium under the frame's tension (:meth:`ElectroMechanics.equilibrium`,
  warm-started, i.e. what ``mechanics_mode=quasistatic`` computes at each frame); its wall time, and
  ``E_f`` of that displacement.

The excitation-only step is timed before ``t_mech`` (the quasi-static mode advances the excitation with
it), so the window's cost is reported both as mechanics alone (dynamic: fused frame minus excitation)
and in total, over every frame but the first (whose dynamic step compiles the coupled kernel). ``E_f`` errors of quasi-static against dynamic: relative L2 over all frames of the window
and nodes, and the largest per-frame relative L2.

``--qs-only``: no dynamic frames (the run is ``mechanics_mode="quasistatic"``, whose step advances the
excitation alone): per frame the excitation's wall time, the quasi-static solve's, its chord steps and
V-cycles (the multigrid's cycles, ``krylov_iterations`` summed), no ``E_f`` comparison;
``--mg-alternate V,W`` gives the frames those cycles in turn (a comparison in one process). ``--mg-cycle``,
``--mg-coarse-degree``, ``--mg-coarse-range``: the multigrid's cycle settings
(:meth:`~emtaichi.mechanics.multigrid.LatticeMultigrid.set_cycle`), set on it after its first build.

The excitation state at ``t_mech - 20 dt`` is cached in ``--cache`` (keyed by every parameter it depends
on), so repeated cases skip the excitation prelude.

    python scenes/bench_qs_vs_dynamic.py --case cube --fibers x --m 1 --window-ms 60 [--out DIR]
    python scenes/bench_qs_vs_dynamic.py --case slab --m 1 --window-ms 15 --qs-only [--mg-cycle W]
"""

import argparse
import hashlib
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

from emtaichi.accuracy import relative_l2  # noqa: E402  (the checkout's emtaichi, after the path)

CASES = {  # shape, dx, t_s2, t_mech (the scenes' defaults)
    "cube": ((40, 40, 40), 3e-4, 0.25, 0.55),
    "slab": ((150, 150, 40), 3e-4, 0.35, 1.05),
}


def run_case(args):
    import taichi as ti

    from emtaichi.coupled.electromechanics import Effects, ElectroMechanics
    from emtaichi.excitation.karma import KarmaParams
    from emtaichi.core.fibers import Fibers
    from emtaichi.mechanics.lattice import LatticeParams
    from emtaichi.excitation.stimulus import s1s2

    shape, dx, t_s2, t_mech = CASES[args.case]
    if args.shape:
        shape = tuple(int(s) for s in args.shape.split(","))
    t_mech = args.t_mech if args.t_mech is not None else t_mech
    dt = 1e-4
    fib = Fibers.parse(args.fibers)
    lp = LatticeParams.from_wave_speed(C=args.C, D_e=args.D_e, a=dx, p_over_E=3.0)
    em = ElectroMechanics(shape, dx, dt, Effects.parse("excitation,tension,mechanics"),
                          karma=KarmaParams(Re=0.8), lattice=lp, fibers=fib, precision=args.precision,
                          mech_coarsen=args.m, mechanics_mode="quasistatic" if args.qs_only else "dynamic")
    qs = em.quasistatic_solver(args.tol)
    if args.linear_solver:
        qs.linear_solver = args.linear_solver
    if args.chord_cycles is not None:
        qs.chord_cycles = qs.mg_cycles = args.chord_cycles
    if args.mg_degree is not None:
        qs.mg_degree = args.mg_degree
    sched = s1s2(shape, dx, t_s2=t_s2)
    lead = 20
    n_pre = int(round(t_mech / dt)) - lead
    key = hashlib.sha1(repr((shape, dx, dt, args.fibers, t_s2, n_pre, args.precision)).encode()).hexdigest()[:12]
    cache = Path(args.cache) / f"exc_{args.case}_{key}.npz"
    row = {"case": args.case, "shape": list(shape), "m": args.m, "fibers": args.fibers, "C": args.C,
           "D_e": args.D_e, "mech_shape": list(em.lat.shape), "n_sub": em.n_sub, "dt_mech": em.dt_mech,
           "tol": args.tol, "precision": args.precision, "linear_solver": qs.linear_solver,
           "chord_cycles": qs.mg_cycles if qs.linear_solver == "mg" else qs.chord_cycles,
           "mg_degree": qs.mg_degree}
    t_stim_end = sched.t_end + dt
    if cache.exists():
        z = np.load(cache)
        em.ex.set_state(z["U"], z["v"], z["Ta"])
        em.ex.t = em.t = float(z["t"])
        em.steps = n_pre
        row["excitation_cached"] = True
    else:
        while em.steps < n_pre:
            if em.t <= t_stim_end:
                sched.apply(em.ex, em.t, dt)
                em.step(1)
            else:
                em.step(min(500, n_pre - em.steps))
        st = em.ex.state()
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, t=em.t, **st)
    # the excitation-only step, timed (what the quasi-static mode pays per step besides its solves)
    st0 = em.ex.state()
    t_save = em.t
    em.step(20)
    ti.sync()
    t0 = time.perf_counter()
    em.step(200)
    ti.sync()
    exc_step = (time.perf_counter() - t0) / 200
    em.ex.set_state(st0["U"], st0["v"], st0["Ta"])
    em.ex.t = em.t = t_save
    em.steps = n_pre
    row["excitation_step_s"] = exc_step
    # the scene's start: an equilibrium 20 steps before t_mech, then the start at t_mech
    u_prev, _ = em.equilibrium(args.tol)
    t_prev = em.t
    em.step(lead)
    info = em.start_mechanics("quasistatic", tol=args.tol, previous=(u_prev, t_prev))
    row["start"] = {k: v for k, v in info.items() if k != "krylov_iterations"}
    mg_settings = {k: v for k, v in (("cycle", args.mg_cycle), ("coarse_degree", args.mg_coarse_degree),
                                     ("coarse_smoothing_range", args.mg_coarse_range)) if v is not None}
    if mg_settings:
        mg = qs.kept.mg
        if mg is None:
            raise SystemExit("--mg-cycle and --mg-coarse-*: the solver did not build the multigrid")
        mg.set_cycle(degree=mg.degree, smoothing_range=mg.smoothing_range, **mg_settings)
    row["mg_settings"] = mg_settings
    if args.qs_only:
        return _qs_only(args, em, qs, row)
    nf = int(round(args.output_ms * 1e-3 / dt))
    n_frames = int(round(args.window_ms / args.output_ms))
    frames = []
    Ed, Eq = [], []
    for f in range(n_frames):
        ti.sync()
        t0 = time.perf_counter()
        em.step(nf)
        ti.sync()
        t_dyn = time.perf_counter() - t0
        e_dyn = em.fiber_strain_nodes().astype(np.float64)
        t0 = time.perf_counter()
        u, qi = em.equilibrium(args.tol)
        t_qs = time.perf_counter() - t0
        u_dyn = em.lat.u.to_numpy()
        em.lat.u.from_numpy(u.astype(em.np_dtype))
        em.strain.compute()
        from emtaichi.mechanics.strain import Strain
        e_qs = Strain.node_average(em.strain.fiber_strain()).astype(np.float64)
        em.lat.u.from_numpy(u_dyn)
        Ed.append(e_dyn)
        Eq.append(e_qs)
        fr = {"t": em.t, "dyn_s": t_dyn, "qs_s": t_qs, "qs_solver_s": qi.time_s,
              "steps": qi.steps, "krylov": list(qi.krylov_iterations),
              "amg_setups": qi.amg_setups, "residuals": list(qi.residuals),
              "rel_l2": relative_l2(e_qs, e_dyn), "ef_max_abs": float(np.abs(e_dyn).max())}
        for k in ("tangent_builds", "force_evals"):
            if hasattr(qi, k):
                fr[k] = getattr(qi, k)
        frames.append(fr)
        print(f"  t={em.t:.4f} dyn {t_dyn:.2f} s, qs {t_qs:.2f} s (steps {qi.steps}, "
              f"Krylov {qi.krylov_iterations}, setups {qi.amg_setups}), E_f rel L2 {fr['rel_l2']:.3%}, "
              f"|E_f| max {fr['ef_max_abs']:.3g}", flush=True)
    Ed, Eq = np.array(Ed), np.array(Eq)
    # costs without the first frame (its dynamic step compiles the coupled kernel)
    dyn = np.array([f["dyn_s"] for f in frames[1:]])
    qsw = np.array([f["qs_s"] for f in frames[1:]])
    exc_frame = exc_step * nf
    row.update(frames=frames, window_s=args.window_ms * 1e-3, output_s=args.output_ms * 1e-3,
               ef_rel_l2_window=relative_l2(Eq, Ed), ef_rel_l2_frame_max=max(f["rel_l2"] for f in frames),
               ef_rel_l2_window_meansub=relative_l2(Eq - Eq.mean(0), Ed - Ed.mean(0)),
               dyn_frame_s=float(dyn.mean()), qs_frame_s=float(qsw.mean()),
               dyn_frame_s_median=float(np.median(dyn)), qs_frame_s_median=float(np.median(qsw)),
               exc_frame_s=exc_frame,
               ratio_total=float((dyn.sum()) / (qsw.sum() + exc_frame * len(dyn))),
               ratio_mech=float((dyn.sum() - exc_frame * len(dyn)) / qsw.sum()))
    print(f"{args.case} m={args.m} fibers={args.fibers}: dynamic {row['dyn_frame_s']:.2f} s/frame "
          f"(excitation {exc_frame:.2f}), quasi-static {row['qs_frame_s']:.2f} s/frame; dynamic/QS "
          f"{row['ratio_total']:.2f}x in total, {row['ratio_mech']:.2f}x mechanics alone; E_f rel L2 "
          f"{row['ef_rel_l2_window']:.3%} over the window, {row['ef_rel_l2_frame_max']:.3%} worst frame",
          flush=True)
    return row


def _qs_only(args, em, qs, row):
    """The window's quasi-static frames alone: excitation steps, then the equilibrium, per frame."""
    import taichi as ti

    nf = int(round(args.output_ms * 1e-3 / em.dt))
    n_frames = int(round(args.window_ms / args.output_ms))
    alternate = args.mg_alternate.split(",") if args.mg_alternate else None
    frames = []
    for f in range(n_frames):
        if alternate:
            # frame by frame, the cycles in turn: a comparison in one process under one load
            mg = qs.kept.mg
            mg.set_cycle(cycle=alternate[f % len(alternate)], degree=mg.degree,
                         smoothing_range=mg.smoothing_range)
        ti.sync()
        t0 = time.perf_counter()
        em.step(nf)
        ti.sync()
        t_exc = time.perf_counter() - t0
        t0 = time.perf_counter()
        u, qi = em.equilibrium(args.tol)
        t_qs = time.perf_counter() - t0
        em.set_mechanics_state(u)
        fr = {"t": em.t, "exc_s": t_exc, "qs_s": t_qs, "qs_solver_s": qi.time_s, "steps": qi.steps,
              "vcycles": int(sum(qi.krylov_iterations)), "amg_setups": qi.amg_setups,
              "tangent_builds": qi.tangent_builds, "residual": qi.residual, "converged": qi.converged,
              "load": os.getloadavg()[0], "cycle": qs.kept.mg.cycle_shape if qs.kept.mg is not None else None}
        frames.append(fr)
        print(f"  t={em.t:.4f} [{fr['cycle']}] excitation {t_exc:.2f} s, qs {t_qs:.2f} s (chord steps {qi.steps}, "
              f"V-cycles {fr['vcycles']}, setups {qi.amg_setups}, residual {qi.residual:.2e}), "
              f"load {fr['load']:.1f}", flush=True)
    body = frames[1:] or frames
    row.update(frames=frames, qs_only=True, qs_frame_s=float(np.mean([f["qs_s"] for f in body])),
               exc_frame_s=float(np.mean([f["exc_s"] for f in body])),
               steps_per_frame=float(np.mean([f["steps"] for f in body])),
               vcycles_per_frame=float(np.mean([f["vcycles"] for f in body])))
    label = (f"cycles {args.mg_alternate} in turn" if args.mg_alternate
             else row["mg_settings"] or "default cycle")
    print(f"{args.case} m={args.m} qs-only {label}: quasi-static "
          f"{row['qs_frame_s']:.2f} s/frame, {row['steps_per_frame']:.1f} chord steps and "
          f"{row['vcycles_per_frame']:.1f} V-cycles per frame, excitation {row['exc_frame_s']:.2f} s/frame "
          "(frames after the first)", flush=True)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="cube", choices=sorted(CASES))
    ap.add_argument("--shape", default=None, help="override the excitation lattice, nx,ny,nz")
    ap.add_argument("--fibers", default="x")
    ap.add_argument("--m", type=int, default=1, help="mech_coarsen")
    ap.add_argument("--C", type=float, default=5.0)
    ap.add_argument("--D-e", dest="D_e", type=float, default=11e-4)
    ap.add_argument("--t-mech", type=float, default=None)
    ap.add_argument("--window-ms", type=float, default=60.0)
    ap.add_argument("--output-ms", type=float, default=5.0)
    ap.add_argument("--tol", type=float, default=1e-4,
                    help="quasi-static residual tolerance (the mode's qs_tol, 1e-4)")
    ap.add_argument("--linear-solver", default=None, choices=("mg", "lu", "amg"),
                    help="override the solver's automatic choice (the multigrid)")
    ap.add_argument("--chord-cycles", type=int, default=None,
                    help="override the V-cycles per chord step (multigrid and AMG)")
    ap.add_argument("--mg-degree", type=int, default=None, help="override the multigrid's Chebyshev degree")
    ap.add_argument("--precision", default="f32", choices=("f32", "f64"))
    ap.add_argument("--qs-only", action="store_true",
                    help="skip the dynamic frames (mechanics_mode quasistatic: the excitation steps alone)")
    ap.add_argument("--mg-cycle", default=None, choices=("V", "W", "F"), help="the multigrid's cycle shape")
    ap.add_argument("--mg-alternate", default=None,
                    help="--qs-only: the multigrid's cycles frame by frame in turn, e.g. V,W")
    ap.add_argument("--mg-coarse-degree", type=int, default=None,
                    help="the multigrid's Chebyshev degree below the fine level")
    ap.add_argument("--mg-coarse-range", type=float, default=None,
                    help="the multigrid's smoothing_range below the fine level")
    ap.add_argument("--cache", default="/tmp/qsbench_cache")
    ap.add_argument("--out", default="fields")
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=ti.f32 if args.precision == "f32" else ti.f64, offline_cache=True,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES,
            log_level=ti.WARN)
    load0 = os.getloadavg()[0]
    row = run_case(args)
    row["load_average_1min"] = [load0, os.getloadavg()[0]]
    row["cpu_threads"] = os.cpu_count()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = (f"bench_qs_vs_dynamic_{args.case}_m{args.m}_{args.fibers.replace(':', '_')}"
            f"{'_qsonly' if args.qs_only else ''}{args.tag}.json")
    (out / name).write_text(json.dumps(row, indent=2) + "\n")
    print(f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}; wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
