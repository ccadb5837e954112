"""Render every scene's figure and check each as a reader would: a gallery to look at, and a list of
what a reader would stumble on (overlapping labels, diverging maps not centred on 0, colour bars
without a label; emtaichi.record.figure_audit).

    python scenes/figure_gallery.py OUT [NAME ...] [--default] [--skip NAME,NAME]

Runs each scene (all of them by default) at its --quick size, or at its default size with --default,
into OUT/NAME/ (no rerun recording), and writes OUT/figures.md: one section per scene with its figure,
its run time and the audit's findings. Exit status 1 when any figure has a finding. At the quick size
the whole gallery takes about 3 minutes on a 2-core machine (kernels cached); the default size takes
hours (the slab cases alone about one each).
"""

import argparse
import logging
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402

from emtaichi.apps.registry import find_scene, list_scenes  # noqa: E402
from emtaichi.record.figure_audit import audit  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="folder for the scenes' outputs and figures.md")
    ap.add_argument("names", nargs="*", help="scenes (default: every scene)")
    ap.add_argument("--default", action="store_true", help="the scenes' default size instead of --quick")
    ap.add_argument("--skip", default="", help="comma-separated scenes to leave out")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    names = args.names or [n for n, _ in list_scenes() if n not in args.skip.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    found: dict[str, list[str]] = {}
    save = Figure.savefig

    def audited(fig, fname, *a, **kw):   # every figure a scene saves, checked once it is saved
        out = save(fig, fname, *a, **kw)
        found.setdefault(current, []).extend(f"{Path(str(fname)).name}: {p}" for p in audit(fig))
        return out

    Figure.savefig = audited
    lines = [f"# Figure gallery ({'default' if args.default else 'quick'} size)", ""]
    try:
        for current in names:
            t0 = time.perf_counter()
            res = find_scene(current).execute(out / current, quick=not args.default, rerun=False)
            wall = time.perf_counter() - t0
            probs = found.get(current, [])
            print(f"{current}: {wall:.0f} s, {len(probs)} finding(s)")
            for p in probs:
                print(f"  {p}")
            lines += [f"## {current}", "", f"![{current}]({current}/{Path(res.png).name})", "",
                      f"run {wall:.0f} s; " + ("no finding" if not probs else f"{len(probs)} finding(s):"), ""]
            lines += [f"- {p}" for p in probs] + ([""] if probs else [])
    finally:
        Figure.savefig = save
    (out / "figures.md").write_text("\n".join(lines))
    print(f"wrote {out / 'figures.md'}")
    return 1 if any(found.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
