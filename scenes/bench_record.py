"""Record compression: size against write time of the default scene's record for each HDF5 filter.

Runs ``aniso_spiral_2d`` (the default scene, default parameters unless ``--quick``) with every field
recorded and no compression (the old default record), then rewrites every field and analysis array of
that record frame by frame (one chunk per frame, through the record writer, as a scene writes them) with
each filter: none, lzf, gzip levels 1, 4, 9, each with and without the byte-shuffle filter. Reports the
file size and the write time relative to the uncompressed write in the same process and checks every copy
reads back bit for bit. Then times the scene (interleaved repetitions) with the new default record
(Ta and strain) with and without the default filter. Writes ``fields/bench_record.json`` and
``docs/record_bench.md``.

Usage: ``python scenes/bench_record.py [--quick] [--repeat N]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from emtaichi.record import hdf5
from emtaichi.apps.registry import find_scene

FILTERS = [("none", None), ("lzf", ("lzf", None, False)), ("lzf+shuffle", ("lzf", None, True))] + [
    (f"gzip{lvl}{'+shuffle' if sh else ''}", ("gzip", lvl, sh)) for lvl in (1, 4, 9) for sh in (False, True)]


def _arrays(path):
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and obj.ndim >= 3 and obj.dtype.names is None:
                out[name] = obj[()]
        f.visititems(visit)
    return out


def _write(arrays, path, filt):
    """Write ``arrays`` frame by frame through :class:`RecordWriter` (its gzip path deflates chunks in
    worker threads while the caller goes on, as in a scene)."""
    t0 = time.perf_counter()
    w = hdf5.RecordWriter(path, "bench", {}, compression=filt)
    names = {name: name.replace("/", "_") for name in arrays}
    for name, a in arrays.items():
        w.add_field(names[name], a.shape[1:], units="1", description=name, dtype=a.dtype.str)
    nt = next(iter(arrays.values())).shape[0]
    for i in range(nt):
        w.append(float(i), **{names[n]: a[i] for n, a in arrays.items()})
    w.close()
    return time.perf_counter() - t0, os.path.getsize(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the scene's quick preset")
    ap.add_argument("--repeat", type=int, default=2, help="repetitions of each write and scene run "
                    "(best taken)")
    ap.add_argument("--scenes-only", action="store_true", help="time the scene runs only (no filter "
                    "table); prints, writes nothing under docs/")
    a = ap.parse_args(argv)
    scene = find_scene("aniso_spiral_2d")
    tmp = Path(tempfile.mkdtemp(prefix="bench_record_"))
    saved = hdf5.DEFAULT_COMPRESSION

    def run(tag, compression, fields):
        hdf5.DEFAULT_COMPRESSION = compression
        try:
            return scene.execute(tmp / tag, quick=a.quick, rerun=False,
                                 overrides={"record_fields": fields})
        finally:
            hdf5.DEFAULT_COMPRESSION = saved

    # the old default record (every field, uncompressed) and the new one, with and without the filter
    # (same content: the scene-time cost of compression); interleaved repetitions, best taken
    walls = {"all_none": [], "default_none": [], "default": []}
    sizes = {}
    loops = {k: [] for k in walls}
    cpus = {k: [] for k in walls}
    for _ in range(a.repeat):
        for tag, comp, fields in (("all_none", None, "all"), ("default_none", None, "Ta,strain"),
                                  ("default", saved, "Ta,strain")):
            r0 = resource.getrusage(resource.RUSAGE_SELF)
            res = run(tag, comp, fields)
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            # CPU seconds of every thread of the process: steadier than wall time on a loaded machine
            cpus[tag].append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
            walls[tag].append(res.wall_time_s)
            loops[tag].append(res.summary.get("frame_loop_s"))
            sizes[tag] = res.h5.stat().st_size / 1e6
            if tag == "all_none":
                res_none = res
    arrays = _arrays(res_none.h5)
    rows = []
    for label, filt in ([] if a.scenes_only else FILTERS):
        best = None
        for _ in range(a.repeat):
            p = tmp / f"{label}.h5"
            w, size = _write(arrays, p, filt)
            best = w if best is None else min(best, w)
        with h5py.File(p, "r") as f:
            exact = all(np.array_equal(f["fields/" + n.replace("/", "_")][()], arr)
                        for n, arr in arrays.items())
        rows.append({"filter": label, "size_MB": size / 1e6, "write_s": best, "exact": exact})
        p.unlink()
    base = rows[0] if rows else None
    for r in rows:
        r["size_ratio"] = r["size_MB"] / base["size_MB"]
        r["write_ratio"] = r["write_s"] / base["write_s"]
    out = {"scene": "aniso_spiral_2d", "quick": a.quick, "arrays": {k: list(v.shape) for k, v in arrays.items()},
           "record_MB": sizes, "default": str(saved), "rows": rows,
           "scene_wall_s": {k: min(v) for k, v in walls.items()},
           "frame_loop_s": {k: min(v) for k, v in loops.items()},
           "cpu_s": {k: min(v) for k, v in cpus.items()},
           "machine": f"{platform.machine()}, {os.cpu_count()} CPUs (shared)",
           "load_average": os.getloadavg()}
    Path("fields").mkdir(exist_ok=True)
    Path("fields/bench_record.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = ["# Record compression (written by `scenes/bench_record.py`)", "",
             f"Default scene `aniso_spiral_2d`{' (quick preset)' if a.quick else ''}: the field and analysis "
             f"arrays of its record ({', '.join(f'{k} {tuple(v)}' for k, v in out['arrays'].items())}) "
             "rewritten frame by frame, one chunk per frame, with each filter; best of "
             f"{a.repeat}. {out['machine']}, load average {out['load_average'][0]:.1f} at the end, so read "
             "the write times against the uncompressed write measured in the same process.", "",
             "| filter | size (MB) | size / none | write (s) | write / none | lossless |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['filter']} | {r['size_MB']:.1f} | {r['size_ratio']:.3f} | {r['write_s']:.2f} | "
                     f"{r['write_ratio']:.2f} | {'yes' if r['exact'] else 'NO'} |")
    w, lp, cpu = out["scene_wall_s"], out["frame_loop_s"], out["cpu_s"]
    lines += ["", "Whole records, as the scene writes them (best of "
              f"{a.repeat} interleaved runs each):", "",
              "| record | size (MB) | scene wall (s) | frame loop (s) | CPU, all threads (s) |",
              "| --- | --- | --- | --- | --- |",
              f"| every field (`record_fields=all`), uncompressed: the old default | {sizes['all_none']:.1f} | "
              f"{w['all_none']:.1f} | {lp['all_none']:.1f} | {cpu['all_none']:.1f} |",
              f"| Ta and strain (the new default), uncompressed | {sizes['default_none']:.1f} | "
              f"{w['default_none']:.1f} | {lp['default_none']:.1f} | {cpu['default_none']:.1f} |",
              f"| Ta and strain, default filter {saved} | {sizes['default']:.1f} | {w['default']:.1f} | "
              f"{lp['default']:.1f} | {cpu['default']:.1f} |", "",
              f"The default record is {sizes['default'] / sizes['all_none']:.2f} of the old one; compression "
              f"changes the scene's wall time by {100 * (w['default'] / w['default_none'] - 1):+.0f} % and its "
              f"CPU time by {100 * (cpu['default'] / cpu['default_none'] - 1):+.0f} % against the same "
              "content uncompressed."]
    shutil.rmtree(tmp, ignore_errors=True)
    doc = Path("docs/record_bench.md")
    if not a.quick and not a.scenes_only:
        doc.write_text("\n".join(lines) + "\n")
    elif not a.quick and doc.exists():   # keep the filter table, replace the scene timings
        head = doc.read_text().split("\nWhole records")[0].rstrip("\n")
        tail = "\n".join(lines)
        tail = tail[tail.index("Whole records"):]
        doc.write_text(head + "\n\n" + tail + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
