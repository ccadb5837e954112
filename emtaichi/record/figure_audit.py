"""What a reader would stumble on in a figure, found from its artists: overlapping labels and diverging
colour maps not centred on zero.

:func:`audit` lays the figure out (without rasterising it) and returns one line per problem:

- two text boxes that overlap, where each is a title, an axis label, a tick label, a colour bar's label,
  a legend or a figure-level text, and they belong to different axes or are two tick labels of one axis
  (crammed ticks); a box inside another of the same axes (a legend over its own tick labels) counts too;
- an image or mesh drawn with a diverging colour map whose norm is not centred on 0 (``vmin = -vmax``,
  or a ``TwoSlopeNorm`` with ``vcenter = 0``): red-for-stretch must not mean "above the frame's mean";
- a colour bar without a label (every colour bar names its quantity and unit).

The project's tests run it on every figure the suite saves (``tests/conftest.py``), and
``scenes/figure_gallery.py`` on every scene's figure. Matplotlib only; no emtaichi module.
"""
from __future__ import annotations

import math

__all__ = ["audit", "DIVERGING"]

#: matplotlib's diverging maps (and their reversed forms): a value's colour reads as its sign
DIVERGING = frozenset(n + r for n in ("PiYG", "PRGn", "BrBG", "PuOr", "RdGy", "RdBu", "RdYlBu", "RdYlGn",
                                      "Spectral", "coolwarm", "bwr", "seismic", "berlin", "managua",
                                      "vanimo") for r in ("", "_r"))

#: overlaps smaller than this (pixels, in both directions) are antialiasing, not a collision
_SLACK = 1.5


def _text_boxes(fig, renderer):
    """(owner, kind, bbox, text) of every visible, non-empty text a reader reads."""
    out = []

    def add(owner, kind, artist):
        if artist is None or not artist.get_visible():
            return
        text = artist.get_text() if hasattr(artist, "get_text") else kind
        if hasattr(artist, "get_text") and not str(text).strip():
            return
        bb = artist.get_window_extent(renderer)
        if bb.width > 0 and bb.height > 0 and all(map(math.isfinite, (bb.x0, bb.y0, bb.x1, bb.y1))):
            out.append((owner, kind, bb, str(text)))

    for k, ax in enumerate(fig.axes):
        if not ax.get_visible():
            continue
        owner = f"axes {k} ({ax.get_title() or ax.get_label() or type(ax).__name__})"
        for t in (ax.title, ax._left_title, ax._right_title):
            add(owner, "title", t)
        axes = [("x", ax.xaxis), ("y", ax.yaxis)] + ([("z", ax.zaxis)] if hasattr(ax, "zaxis") else [])
        for name, axis in axes:
            if not axis.get_visible():
                continue
            add(owner, f"{name} label", axis.label)
            lo, hi = sorted(axis.get_view_interval())
            for tick in axis.get_major_ticks():
                loc = tick.get_loc()
                if loc is None or not (lo - 1e-9 * (abs(lo) + abs(hi)) <= loc <= hi + 1e-9 * (abs(lo) + abs(hi))):
                    continue   # outside the view: not drawn
                for lab in (tick.label1, tick.label2):
                    if lab.get_visible():
                        add(owner, f"{name} tick", lab)
        leg = ax.get_legend()
        if leg is not None and leg.get_visible():
            add(owner, "legend", leg)
        for t in ax.texts:
            if t.get_in_layout() or t.get_visible():
                add(owner, "text", t)
    for t in fig.texts:
        add("figure", "text", t)
    if getattr(fig, "_suptitle", None) is not None:
        add("figure", "suptitle", fig._suptitle)
    for leg in fig.legends:
        add("figure", "legend", leg)
    return out


def _overlap(a, b) -> bool:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w > _SLACK and h > _SLACK


def _centred(norm) -> bool:
    from matplotlib.colors import CenteredNorm, TwoSlopeNorm

    if isinstance(norm, TwoSlopeNorm):
        return norm.vcenter == 0
    if isinstance(norm, CenteredNorm):
        return norm.vcenter == 0
    lo, hi = norm.vmin, norm.vmax
    if lo is None or hi is None:
        return False
    return math.isclose(lo, -hi, rel_tol=1e-6, abs_tol=1e-300)


def audit(fig) -> list[str]:
    """Problems a reader would stumble on in ``fig`` (a matplotlib Figure), one line each; [] when none.

    The figure is laid out first (``draw_without_rendering``), so constrained layouts and colour bars
    are where they will be saved."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    problems = []
    boxes = _text_boxes(fig, renderer)
    for i, (oa, ka, ba, ta) in enumerate(boxes):
        for ob, kb, bb, tb in boxes[i + 1:]:
            same_axis_ticks = oa == ob and ka == kb and ka.endswith("tick")
            legend_in_own_axes = oa == ob and "legend" in (ka, kb) and (ka.endswith("tick") or kb.endswith("tick")
                                                                        or "label" in ka or "label" in kb)
            if (oa != ob or same_axis_ticks or legend_in_own_axes) and _overlap(ba, bb):
                problems.append(f"{ka} {ta!r} of {oa} overlaps {kb} {tb!r} of {ob}")
    for k, ax in enumerate(fig.axes):
        cb = getattr(ax, "_colorbar", None)
        for art in [] if cb is not None else list(ax.images) + list(ax.collections):   # a colour bar
            # repeats its mappable's map
            cmap = getattr(art, "get_cmap", lambda: None)()
            if cmap is None or not hasattr(art, "norm") or art.get_array() is None:
                continue
            if cmap.name in DIVERGING and not _centred(art.norm):
                problems.append(f"axes {k} ({ax.get_title()!r}): diverging map {cmap.name} spans "
                                f"{art.norm.vmin:.3g} to {art.norm.vmax:.3g}, not centred on 0")
        if cb is not None:
            label = (ax.get_ylabel() if cb.orientation == "vertical" else ax.get_xlabel()).strip()
            if not label:
                problems.append(f"axes {k}: a colour bar without a label (name its quantity and unit)")
    return problems
