"""accuracy_cost: what each numerical knob costs in time and changes in the results.

For every knob of the 2D quasi-static solver, the excitation and the 3D mechanics (docs/accuracy.md),
the same small problem is run at each setting and at a reference setting, in this process, and the row
says the wall time of the work the knob changes and the errors against the reference. Outputs: NAME.json
(every row with all its errors), the record's ``/accuracy/rows`` table, and a Pareto figure (the primary
error against wall time, one curve per knob, one panel per group). The presets of the 3D scenes
(``--set preset=fast|balanced|seed``) are chosen from this table (docs/accuracy.md).
"""

import importlib
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from emtaichi.core.config import Config, ConfigError, param
from emtaichi.run.outputs import Needs
from emtaichi.run.scene import Scene

log = logging.getLogger(__name__)

GROUPS = ("solver2d", "excitation", "mechanics")


def _check_groups(text):
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items or any(s not in GROUPS for s in items):
        return f"a comma-separated subset of {', '.join(GROUPS)}"
    return None


@dataclass(frozen=True)
class Params(Config):
    groups: str = param(",".join(GROUPS), "knob groups to measure", check=_check_groups,
                        allowed=f"a comma-separated subset of {', '.join(GROUPS)}")
    knobs: str = param("", "only these knobs, comma-separated: a name (mech_coarsen; precision names both "
                       "groups' knobs) or group.name (mechanics.precision); empty: all")
    problem: str = param("full", "full (the study's problems) or quick (the smallest that runs every "
                         "setting; the tests)", choices=("full", "quick"))

    def check(self):
        groups = [s.strip() for s in self.groups.split(",") if s.strip()]
        only = {s.strip() for s in self.knobs.split(",") if s.strip()}
        if only:
            known = knobs_of(groups)
            names = {k.name for k in known} | {k.key for k in known}
            missing = sorted(only - names)
            if missing:
                raise ConfigError(f"knobs must name knobs of the groups {self.groups} "
                                  f"({', '.join(k.name for k in known)}), got {','.join(missing)!r}")


def knobs_of(groups, only=()):
    """The :class:`~emtaichi.accuracy.Knob` objects of ``groups`` (module ``emtaichi.accuracy.GROUP``),
    restricted to the names in ``only`` when given."""
    out = []
    for g in groups:
        mod = importlib.import_module(f"emtaichi.accuracy.{g}")
        out += [k for k in mod.KNOBS if not only or k.name in only or k.key in only]
    return out


def run(ctx):
    from emtaichi import accuracy

    p = ctx.params
    groups = [s.strip() for s in p.groups.split(",") if s.strip()]
    only = {s.strip() for s in p.knobs.split(",") if s.strip()}
    knobs = knobs_of(groups, only)
    quick = p.problem == "quick"
    accuracy.set_initialiser(lambda precision: ctx.init_taichi(precision))
    rows, per_knob = [], {}
    prog = ctx.progress(len(knobs), unit="knobs")
    t0 = time.perf_counter()
    try:
        for i, k in enumerate(knobs):
            ctx.raise_if_stopped()
            log.info("accuracy_cost: knob %s (%d of %d; reference: %s)", k.key, i + 1, len(knobs),
                     k.reference or "see its rows")
            t_k = time.perf_counter()
            got = k.run(quick)
            per_knob[k.key] = {"wall_s": time.perf_counter() - t_k, "reference": k.reference,
                               "settings": len(got)}
            rows += got
            prog.update(i + 1)
    finally:
        accuracy.set_initialiser(None)
        prog.close()
    wall = time.perf_counter() - t0
    table = _table(rows)
    ctx.record.write_table("accuracy/rows", table,
                           units={"wall_s": "s", "error": "1", "value": "1", "knob": "1", "metric": "1",
                                  "reference": "1"},
                           description="one row per knob setting: wall time of the work it changes, the "
                                       "primary error against the knob's reference (0 for the reference)")
    ctx.summary.update(rows=[r.to_dict() for r in rows], knobs=per_knob, study_wall_s=wall,
                       problem=p.problem)
    log.info("accuracy_cost: %d rows from %d knobs in %.1f s", len(rows), len(knobs), wall)
    _figure(ctx, rows, groups)


def _table(rows):
    dt = np.dtype([("knob", "S40"), ("value", "S24"), ("wall_s", "f8"), ("error", "f8"), ("metric", "S64"),
                   ("reference", "?")])
    out = np.zeros(len(rows), dt)
    for i, r in enumerate(rows):
        v = r.value
        out[i] = (r.knob, f"{v:.6g}" if isinstance(v, float) else str(v), r.wall_s, r.error, r.metric[:64],
                  r.reference)
    return out


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _figure(ctx, rows, groups):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(6.5 * len(groups), 5.5), layout="constrained",
                             squeeze=False)
    for ax, g in zip(axes[0], groups):
        mine = [r for r in rows if r.knob.startswith(g + ".")]
        errs = [r.error for r in mine if r.error > 0 and math.isfinite(r.error)]
        floor = min(errs) / 3 if errs else 1e-6
        for name in dict.fromkeys(r.knob for r in mine):
            rs = [r for r in mine if r.knob == name]
            settings = [r for r in rs if not r.reference]
            if all(isinstance(r.value, (int, float)) for r in settings):
                settings.sort(key=lambda r: r.value)
            x = [r.wall_s for r in settings]
            y = [r.error if r.error > 0 and math.isfinite(r.error) else floor for r in settings]
            line, = ax.plot(x, y, "o-", label=f"{name.split('.', 1)[1]} ({rs[0].metric})")
            for r, xi, yi in zip(settings, x, y):
                ax.annotate(_fmt(r.value), (xi, yi), fontsize=7, textcoords="offset points", xytext=(3, 3),
                            color=line.get_color())
            for r in rs:
                if r.reference:     # the reference: a star on the floor line at its own cost
                    ax.plot([r.wall_s], [floor], "*", ms=11, color=line.get_color())
                    ax.annotate(f"{_fmt(r.value)} (ref)", (r.wall_s, floor), fontsize=7,
                                textcoords="offset points", xytext=(3, -10), color=line.get_color())
        ax.axhline(floor, color="0.7", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time of the work the knob changes (s)")
        ax.set_ylabel("primary error against the knob's reference (1)")
        ax.set_title(f"{g} (stars: references; the dotted line stands for zero error)")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle("accuracy_cost: error against wall time, one curve per knob (this machine, one process)")
    ctx.save_figure(fig)


def needs(p) -> Needs:
    """The largest problem is the 2D solver's finest grid or the mechanics box (25^3 nodes) with its
    excitation record (Ta at every step of the window, float32): well under 2 GB."""
    return Needs(memory=2.0e9 if p.problem == "full" else 0.5e9, disk=50e6, what=f"{p.problem} study")


scene = Scene("accuracy_cost", Params, run, needs=needs, quick={"problem": "quick"},
              doc="what each numerical knob (2D solver, excitation, 3D mechanics) costs in wall time and "
                  "changes in the results; the presets' basis")

if __name__ == "__main__":
    scene.main()
