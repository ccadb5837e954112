"""Compare the presets end to end: each preset's whole scroll_cube run against the seed preset's.

The accuracy study judges each knob on one replayed tension; a user compares presets end to end, where
the excitation's time step moves the scroll's phase, so pointwise fields of two presets drift apart
while their statistics should not. This runs ``scroll_cube`` at each preset (or reuses a complete run
in ``--out``), then compares with the ``seed`` run what the scene reports: filament counts per frame,
the frames with an unpaired and with a long boundary mechanical filament, the top surface's precision
and recall, the scroll's period and drift, and, for the record, E_f pointwise. Prints a markdown table
and writes ``compare_presets.json`` in ``--out``.

    python scenes/compare_presets.py --out runs/presets [--presets seed,balanced,fast] [--set k=v ...]
"""

import argparse
import json
import logging
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

log = logging.getLogger("compare_presets")
SCENE = "scroll_cube"


def run_preset(out: Path, preset: str, sets: list) -> Path:
    d = out / preset
    js = d / f"{SCENE}.json"
    if js.exists() and json.loads(js.read_text()).get("complete"):
        log.info("%s: reusing the complete run in %s", preset, d)
        return d
    cmd = [sys.executable, "-m", "emtaichi", "run", SCENE, "--out", str(d), "--no-rerun",
           "--set", f"preset={preset}"]
    for s in sets:
        cmd += ["--set", s]
    log.info("%s: %s", preset, " ".join(cmd))
    subprocess.run(cmd, check=True)
    return d


def _per_frame(table, nT, cond=None):
    fr = table["frame"]
    fil = table["filament"]
    keys = {(int(f), int(g)) for f, g, c in zip(fr, fil, cond if cond is not None else np.ones(len(fr), bool))
            if c}
    return np.bincount([k[0] for k in keys], minlength=nT)[:nT]


def stats(d: Path) -> dict:
    s = json.loads((d / f"{SCENE}.json").read_text())
    with h5py.File(d / f"{SCENE}.h5", "r") as f:
        t = f["analysis/time"][()]
        nT = t.size
        el = f["analysis/elec/filaments"][()]
        me = f["analysis/mech/filaments"][()]
        z = f["grid/z"][()]
        ph = f["analysis/elec/phase"]
        nx, ny, nz = ph.shape[1:]
        probe = np.unwrap(ph[:, nx // 4, ny // 4, nz // 2].astype(np.float64))
        first = int(np.searchsorted(f["time"][()], t[0] - 1e-9))
        E_f = f["fields/E_f"][first:first + nT].astype(np.float64)
    # the scroll's frequency: the slope of the unwrapped Hilbert phase at a probe a quarter in
    freq = abs(np.polyfit(t, probe, 1)[0]) / (2 * np.pi)
    # the longest electrical filament's centroid per frame: the scroll's position and drift
    cents = []
    for k in range(nT):
        rows = el[el["frame"] == k]
        if not rows.size:
            cents.append([np.nan] * 3)
            continue
        ids, lens = np.unique(rows["filament"], return_index=True)
        best = max(ids, key=lambda i: rows["length"][rows["filament"] == i][0])
        r = rows[rows["filament"] == best]
        cents.append([r["x"].mean(), r["y"].mean(), r["z"].mean()])
    cents = np.asarray(cents)
    ok = np.isfinite(cents[:, 0])
    drift = (np.hypot(*(cents[ok][-1, :2] - cents[ok][0, :2])) / (t[ok][-1] - t[ok][0])
             if ok.sum() > 1 else np.nan)
    Lz = z[-1] - z[0]
    unp = ~me["paired"]
    long_bnd = unp & (me["ends"] == b"boundary") & (me["length"] >= 0.5 * Lz)
    fs, top = s["filaments"], s["surface_top"]
    return {
        "dir": str(d), "wall_s": s["wall_time_s"], "mechanics_mode": s.get("mechanics_mode"),
        "mech_lattice": s["cost"].get("mech_lattice"), "times": t,
        "elec": np.asarray(fs["elec_per_frame"]), "paired": np.asarray(fs["mech_paired_per_frame"]),
        "unpaired": np.asarray(fs["mech_unpaired_per_frame"]),
        "frames_unpaired": float(np.mean(np.asarray(fs["mech_unpaired_per_frame"]) > 0)),
        "frames_long_boundary": float(np.mean(_per_frame(me, nT, long_bnd) > 0)),
        "top_seed": (top["classifier_seed"]["precision"], top["classifier_seed"]["recall"]),
        "top_r": (top["classifier_r"]["precision"], top["classifier_r"]["recall"]),
        "period_ms": 1e3 / freq, "drift_mm_per_s": 1e3 * drift,
        "centroid_mm": (1e3 * np.nanmean(cents, axis=0)).tolist(), "centroids": cents, "E_f": E_f,
    }


def compare(ref: dict, r: dict) -> dict:
    eq = lambda a, b: float(np.mean(a == b)) if a.size == b.size else None   # noqa: E731
    n = min(ref["times"].size, r["times"].size)
    same_t = np.allclose(ref["times"][:n], r["times"][:n], atol=1e-9)
    out = {"elec_equal": eq(ref["elec"], r["elec"]), "paired_equal": eq(ref["paired"], r["paired"]),
           "unpaired_equal": eq(ref["unpaired"], r["unpaired"])}
    d = np.linalg.norm(ref["centroids"][:n, :2] - r["centroids"][:n, :2], axis=1)
    out["scroll_position_diff_mm_median"] = float(1e3 * np.nanmedian(d)) if same_t else None
    # E_f pointwise over the same frames: a coarser lattice compared at its own nodes (every m-th)
    a, b = ref["E_f"][:n], r["E_f"][:n]
    if a.shape[1:] != b.shape[1:]:
        m = round((a.shape[1] - 1) / (b.shape[1] - 1))
        a = a[:, ::m, ::m, ::m][:, :b.shape[1], :b.shape[2], :b.shape[3]]
    if a.shape == b.shape and same_t:
        fa, fb = a - a.mean(0), b - b.mean(0)
        out["E_f_rel_l2"] = float(np.linalg.norm(b - a) / np.linalg.norm(a))
        out["E_f_fluct_rel_l2"] = float(np.linalg.norm(fb - fa) / np.linalg.norm(fa))
    return out


def table(runs: dict, cmp: dict) -> str:
    head = ("| preset | mechanics | wall | electrical / paired / unpaired per frame (median) | frames equal "
            "to seed's (e / p / u) | frames with an unpaired | with a long boundary one | top surface "
            "precision / recall (seed; circle) | period | drift | scroll position vs seed | E_f / fluctuation "
            "vs seed |")
    rows = [head, "|" + "---|" * 12]
    for name, r in runs.items():
        c = cmp.get(name, {})
        fmt = lambda v: "" if v is None else f"{100 * v:.0f} %"   # noqa: E731
        eqs = " / ".join(fmt(c.get(k)) for k in ("elec_equal", "paired_equal", "unpaired_equal")) if c else ""
        ef = (f"{100 * c['E_f_rel_l2']:.1f} % / {100 * c['E_f_fluct_rel_l2']:.0f} %"
              if "E_f_rel_l2" in c else "")
        pos = (f"{c['scroll_position_diff_mm_median']:.2f} mm"
               if c.get("scroll_position_diff_mm_median") is not None else "")
        lat = r["mech_lattice"]
        rows.append(
            f"| {name} | {r['mechanics_mode']}, {lat[0]}^3 nodes | {r['wall_s'] / 60:.1f} min | "
            f"{np.median(r['elec']):g} / {np.median(r['paired']):g} / {np.median(r['unpaired']):g} | {eqs} | "
            f"{100 * r['frames_unpaired']:.0f} % | {100 * r['frames_long_boundary']:.0f} % | "
            f"{r['top_seed'][0]:.2f} / {r['top_seed'][1]:.2f}; {r['top_r'][0]:.2f} / {r['top_r'][1]:.2f} | "
            f"{r['period_ms']:.1f} ms | {r['drift_mm_per_s']:.1f} mm/s | {pos} | {ef} |")
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder of the runs (one subfolder per preset)")
    ap.add_argument("--presets", default="seed,balanced,fast", help="comma-separated, seed first")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="K=V",
                    help="a scroll_cube parameter for every run (e.g. fibers=rotating)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    names = [s.strip() for s in a.presets.split(",") if s.strip()]
    if names[0] != "seed":
        ap.error(f"--presets must start with seed (the reference), got {a.presets!r}")
    runs = {n: stats(run_preset(a.out, n, a.sets)) for n in names}
    cmp = {n: compare(runs["seed"], runs[n]) for n in names[1:]}
    md = table(runs, cmp)
    print(md)
    keep = {n: {k: v for k, v in r.items() if k not in ("times", "centroids", "E_f")} for n, r in runs.items()}
    for n, r in keep.items():
        for k in ("elec", "paired", "unpaired"):
            r[k] = r[k].tolist()
    (a.out / "compare_presets.json").write_text(json.dumps({"runs": keep, "vs_seed": cmp, "table": md},
                                                           indent=1))


if __name__ == "__main__":
    main()
