"""``emtaichi analyse FILE [options]``: the phase-singularity analysis of any strain movie.

Loading, validation and the analysis are in :mod:`emtaichi.analysis.movie`, the preprocessing in
:mod:`emtaichi.analysis.preprocess`; this module parses the command line, runs them in order and
reports. Every input problem ends the command with one line on stderr and status 2, before any file
is written. Docs: docs/analyse.md.
"""
from __future__ import annotations

import argparse
import logging
import math
import sys

import numpy as np
from pathlib import Path
from typing import Sequence

from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["main", "build_parser"]

PROG = "emtaichi analyse"

DESCRIPTION = """\
Phase-singularity analysis of a strain movie (2D: T, x, y; 3D: T, x, y, z) from an HDF5 dataset, a
NumPy .npy/.npz or an emtaichi record: Hilbert phase and amplitude, line-integral singularities with
the seed's 4-corner score and the circle score and their classification, contour tips (2D, per slice
in 3D), 3D filaments. With --electrical (voltage, activation or tension on the same grid) the
mechanical singularities are paired with the electrical ones and both classifiers get a precision and
recall. Writes DIR/NAME_analysis.h5 (the layout of a scene's /analysis), NAME_analysis.json,
NAME_analysis.png and NAME_analysis.rrd. Negative numbers take the = form: --origin=-12e-3,-12e-3.
Docs: docs/analyse.md."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block)."""

    def error(self, message):  # noqa: D401 - argparse API
        raise ConfigError(f"{message} (see emtaichi analyse --help)")


def _positive_int(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not v.is_integer():
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}")
    return int(v)


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _lowpass(text: str):
    if text.strip().lower() == "auto":
        return "auto"
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 or auto, got {text!r}")
    return v


#: ``--lowpass auto``: the cutoff in units of the dominant (rotation) frequency, the noise study's.
AUTO_LOWPASS_HARMONICS = 2.5


def build_parser() -> argparse.ArgumentParser:
    from emtaichi.analysis.singularities import DEFAULT_FLOOR, DEFAULT_THRESHOLD_R, SEED_THRESHOLD
    from emtaichi.run.scene import DEFAULT_OUT

    p = _Parser(prog=PROG, description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="movie: .h5/.hdf5 (any dataset), .npy, .npz or an emtaichi record")
    g = p.add_argument_group("input")
    g.add_argument("--dataset", metavar="PATH", help="HDF5 dataset path or npz array name (default: "
                   "fields/strain in a record, else the only dataset of rank 3 or 4)")
    g.add_argument("--axes", metavar="t,x,y[,z]", help="axis order of the stored array (default: the "
                   "file's axes/axis_order attribute, else t,x,y[,z])")
    g.add_argument("--dx", metavar="M", help="spacing, one number or x,y[,z] (default: the file's dx/"
                   "spacing attribute or record grid, else 1 sample)")
    g.add_argument("--origin", metavar="X0,Y0[,Z0]", help="position of the first sample (default 0)")
    g.add_argument("--dt", metavar="S", type=_number, help="time step (default: the file's dt/fps "
                   "attribute or record /time, else 1 frame)")
    g.add_argument("--t0", type=_number, help="time of the first frame (default 0)")
    g.add_argument("--length-units", help="label of the coordinate units (default m with --dx)")
    g.add_argument("--time-units", help="label of the time units (default s with --dt)")
    g.add_argument("--mask", metavar="FILE[:PATH]", help="tissue mask, non-zero = tissue, shaped like "
                   "the movie's spatial axes; no singularity is reported on or next to a masked point")
    g.add_argument("--margin", type=_positive_int, default=1, metavar="N",
                   help="samples next to a non-tissue point that are not analysed either (default 1)")
    g.add_argument("--fill", choices=("refuse", "interpolate"), default="refuse",
                   help="non-finite values in the tissue: refuse (default) or interpolate in time "
                        "(a point finite in no frame leaves the tissue)")
    g.add_argument("--electrical", metavar="FILE[:PATH]", help="electrical movie (voltage, activation, "
                   "tension) on the same grid: pairing, precision and recall")
    g.add_argument("--kind", choices=("auto", "mechanical", "electrical"), default="auto",
                   help="what FILE's movie is, for the report's and the figure's words: auto (default): "
                        "electrical for an excitation variable (a dataset named U, v, Vm, V_m, voltage or "
                        "membrane_potential, any case), else mechanical")
    g = p.add_argument_group("preprocessing (docs/analyse.md; off by default)")
    g.add_argument("--smooth", type=_number, default=0.0, metavar="SIGMA",
                   help="Gaussian smoothing in space, standard deviation in coordinate units")
    g.add_argument("--lowpass", type=_lowpass, default=0.0, metavar="F",
                   help="low-pass in time, cutoff frequency in 1/time units (about 2-3x the rotation "
                        "frequency), or auto: 2.5x the dominant frequency of the movie")
    g.add_argument("--lowpass-mode", choices=("butter", "periodic"), default="butter",
                   help="butter: zero-phase Butterworth; periodic: FFT, for a movie of whole periods")
    g.add_argument("--lowpass-order", type=_positive_int, default=4, help="Butterworth order (default 4)")
    g.add_argument("--downsample", type=_positive_int, default=1, metavar="K",
                   help="block mean over K samples per spatial axis (movie and electrical)")
    g.add_argument("--frame-step", type=_positive_int, default=1, metavar="K",
                   help="keep every K-th frame (movie and electrical)")
    g = p.add_argument_group("analysis")
    g.add_argument("--window", type=_positive_int, metavar="N", help="Hilbert window in frames "
                   "(default: the whole movie)")
    g.add_argument("--hop", type=_positive_int, metavar="N", help="hop between windows (default --window)")
    g.add_argument("--floor", type=_number,
                   help=f"relative amplitude noise floor (default {DEFAULT_FLOOR:g}; a record: its scene's)")
    g.add_argument("--abs-floor", type=_number, help="absolute amplitude floor, signal units (default 0; a "
                   "record: its scene's)")
    g.add_argument("--elec-abs-floor", type=_number,
                   help="absolute amplitude floor of the electrical movie (default 0; a record: its scene's)")
    g.add_argument("--wavelength", type=_number, help="pattern wavelength, coordinate units (default: "
                   "estimated from the phase gradient)")
    g.add_argument("--radius", type=_number, help="circle-score radius (default 0.15 wavelengths; a "
                   "record: its scene's)")
    g.add_argument("--pair-distance", type=_number, help="pairing distance (default 0.3 wavelengths; a "
                   "record: its scene's)")
    g.add_argument("--as-recorded", choices=("yes", "no"), default="yes",
                   help="on an emtaichi scene record, analyse it as its scene did (its strain signal, "
                        "electrical reference, analysed window and length scales) unless an option says "
                        "otherwise (default yes)")
    g.add_argument("--threshold-seed", type=_number,
                   help=f"seed's 4-corner score threshold (default {SEED_THRESHOLD:g}; a record: its scene's)")
    g.add_argument("--threshold-r", type=_number,
                   help=f"circle score threshold (default {DEFAULT_THRESHOLD_R:g}; a record: its scene's)")
    g.add_argument("--no-tips", action="store_true", help="skip the contour-intersection tips")
    g = p.add_argument_group("activation maps (a voltage movie: FILE; docs/analyse.md)")
    g.add_argument("--activation", type=_number, metavar="LEVEL",
                   help="activation times (upward crossings of LEVEL, e.g. 1 for emtaichi's Karma U), "
                        "conduction velocity and APD maps, beat by beat")
    g.add_argument("--repolarisation", type=_number, metavar="LEVEL",
                   help="repolarisation level of the APD (default: the activation level)")
    g.add_argument("--refractory", type=_number, metavar="T",
                   help="crossings within T (time units) of a point's previous activation are noise, not "
                        "beats (default 0)")
    g.add_argument("--cv-radius", type=_positive_int, metavar="N",
                   help="half width in samples of the local fit of the conduction velocity (default 2)")
    g = p.add_argument_group("output")
    g.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT}/)")
    g.add_argument("--name", help="output name (default: FILE's stem): DIR/NAME_analysis.h5 ...")
    g.add_argument("--no-figure", action="store_true", help="do not write NAME_analysis.png")
    g.add_argument("--no-rerun", action="store_true", help="do not write NAME_analysis.rrd")
    g.add_argument("--log-level", default="INFO", help="DEBUG, INFO (default), WARNING")
    return p


def _apply_scene_defaults(args):
    """Fill the options left out from the scene that wrote the record (``--as-recorded yes``), then the
    general defaults; returns the scene's analysed time window or None. Logs what it took."""
    from emtaichi.analysis.singularities import DEFAULT_FLOOR, DEFAULT_THRESHOLD_R, SEED_THRESHOLD
    from emtaichi.record.movie_files import scene_defaults

    t_range = None
    d = scene_defaults(args.file) if args.as_recorded == "yes" else None
    if d is not None:
        taken = []
        for k, v in d.items():
            if k in ("scene", "t_range"):
                continue
            if getattr(args, k, None) is None:
                setattr(args, k, v)
                taken.append(f"{k.replace('_', '-')} {v}" if k != "electrical" else "electrical fields/Ta")
        if "t_range" in d and args.window is None:
            t_range = d["t_range"]
            taken.append(f"window {t_range[0]:g} to {t_range[1]:g}")
        if taken:
            log.info("analysing %s as its scene %s did: %s (options given override; --as-recorded no: "
                     "none of it)", Path(args.file).name, d["scene"], ", ".join(taken))
    general = {"floor": DEFAULT_FLOOR, "abs_floor": 0.0, "elec_abs_floor": 0.0,
               "threshold_seed": SEED_THRESHOLD, "threshold_r": DEFAULT_THRESHOLD_R}
    for k, v in general.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    return t_range


#: the command-line option of each preprocessing field, so a refusal names what the user typed
_PRE_OPTION = {"spatial_sigma": "--smooth", "temporal_cutoff": "--lowpass", "temporal_mode": "--lowpass-mode",
               "temporal_order": "--lowpass-order", "downsample": "--downsample", "frame_step": "--frame-step"}


def _preprocess(args, cutoff):
    from emtaichi.analysis.preprocess import Preprocess

    try:
        return Preprocess.from_overrides(dict(spatial_sigma=args.smooth, temporal_cutoff=cutoff,
                                              temporal_mode=args.lowpass_mode,
                                              temporal_order=args.lowpass_order, downsample=args.downsample,
                                              frame_step=args.frame_step))
    except ConfigError as exc:
        text = str(exc)
        for field, option in _PRE_OPTION.items():
            if text.startswith(field + " "):
                text = option + text[len(field):]
                break
        raise ConfigError(text) from None


def _prepare(args):
    """Load, validate and preprocess: (movie, elec) ready for the analysis; raises ConfigError."""
    from dataclasses import replace

    from emtaichi.analysis.movie import check_finite, check_same_grid, check_window, fill_nonfinite
    from emtaichi.record.movie_files import interrupted_run, load_mask, load_movie, split_spec
    import numpy as np

    from emtaichi.run.outputs import check_out_dir

    check_out_dir(args.out)      # a file, an empty name, a folder that cannot be made: refused first
    if args.activation is None:
        given = [o for o, v in (("--repolarisation", args.repolarisation), ("--refractory", args.refractory),
                                ("--cv-radius", args.cv_radius)) if v is not None]
        if given:
            raise ConfigError(f"{', '.join(given)} needs --activation LEVEL (the activation maps' level)")
    if args.refractory is not None and args.refractory < 0:
        raise ConfigError(f"--refractory must be >= 0 (time units), got {args.refractory:g}")
    _preprocess(args, 0.0 if args.lowpass == "auto" else args.lowpass)   # its options, before reading
    t_range = _apply_scene_defaults(args)
    opts = dict(dx=args.dx, dt=args.dt, axes=args.axes, origin=args.origin, t0=args.t0,
                length_units=args.length_units, time_units=args.time_units)
    stopped = interrupted_run(args.file)
    if stopped and stopped[1] == 0:   # stopped before its first frame
        raise ConfigError(f"{stopped[0]}: nothing to analyse; run the scene again (or --resume it)")
    movie = load_movie(args.file, args.dataset, **opts)
    if stopped:
        log.warning("%s; the analysis covers the frames it has", stopped[0])
    if t_range is not None:   # the scene's analysed window
        sel = (movie.times >= t_range[0] - 1e-9) & (movie.times <= t_range[1] + 1e-9)
        from emtaichi.analysis.movie import MIN_FRAMES

        if sel.sum() < MIN_FRAMES:
            raise ConfigError(f"{Path(args.file).name} holds {int(sel.sum())} frames in the window its scene "
                              f"analyses ({t_range[0]:g} to {t_range[1]:g} {movie.time_units}; its frames span "
                              f"{movie.times[0]:g} to {movie.times[-1]:g}), the analysis needs {MIN_FRAMES}; "
                              "--as-recorded no analyses all its frames")
        log.info("the scene's analysed window %.4g to %.4g %s: %d of %d frames", t_range[0], t_range[1],
                 movie.time_units, int(sel.sum()), sel.size)
        if movie.times[-1] < t_range[1] - 0.5 * float(np.mean(np.diff(movie.times))):
            log.warning("the record ends at %.4g %s, before the end of the scene's analysed window "
                        "(%.4g): only part of it is analysed", movie.times[-1], movie.time_units, t_range[1])
        movie = replace(movie, signal=movie.signal[sel], times=movie.times[sel])
    if args.mask:
        movie = replace(movie, tissue=load_mask(args.mask, movie))
    elec = None
    if args.electrical:
        path, key = split_spec(args.electrical, "--electrical")
        elec = _on_the_movies_grid(load_movie(path, key, **opts), movie)
        check_same_grid(movie, elec)
        elec = replace(elec, tissue=movie.tissue)
    if args.fill == "interpolate":
        movie = fill_nonfinite(movie)
        if elec is not None:
            elec = fill_nonfinite(replace(elec, tissue=movie.tissue))
            movie = replace(movie, tissue=elec.tissue)
    check_finite(movie, "the movie")
    if elec is not None:
        check_finite(elec, "the electrical movie")
    cutoff = args.lowpass
    if cutoff == "auto":
        from emtaichi.analysis.preprocess import dominant_frequency

        f_dom = dominant_frequency(movie.signal, movie.times, movie.tissue)
        cutoff = AUTO_LOWPASS_HARMONICS * f_dom
        nyq = 0.5 / float(np.mean(np.diff(movie.times)))
        if cutoff >= nyq:
            log.info("--lowpass auto: %g x the dominant frequency %.4g is above Nyquist %.4g: no "
                     "low-pass", AUTO_LOWPASS_HARMONICS, f_dom, nyq)
            cutoff = 0.0
        else:
            log.info("--lowpass auto: dominant frequency %.4g, cutoff %.4g 1/%s", f_dom, cutoff,
                     movie.time_units)
    pre = _preprocess(args, cutoff)
    if pre.active:
        s, c, t, tis = pre.apply(movie.signal, movie.coords, movie.times, movie.tissue)
        movie = replace(movie, signal=s, coords=c, times=t, tissue=tis)
        if elec is not None:
            s, c, t, _ = pre.apply(elec.signal, elec.coords, elec.times, None, filters=False)
            elec = replace(elec, signal=s, coords=c, times=t, tissue=tis)
        from emtaichi.analysis.movie import MIN_FRAMES

        if movie.signal.shape[0] < MIN_FRAMES:
            raise ConfigError(f"--frame-step {args.frame_step} leaves {movie.signal.shape[0]} frames; the "
                              f"analysis needs at least {MIN_FRAMES}")
    check_window(movie.signal.shape[0], args.window, args.hop)
    _check_memory(movie, args.no_tips)
    _warn_partial_period(movie)
    return movie, elec, pre


def _on_the_movies_grid(elec, movie):
    """An electrical movie whose file gives no coordinates or times of its own (a bare ``.npy``: samples,
    frames) beside a movie whose file does (``dx``, ``dt`` attributes, a record's grid) takes the movie's,
    when its shape is the movie's (one log line says so); anything else is left for the grid check."""
    from dataclasses import replace

    if elec.signal.shape != movie.signal.shape:
        return elec
    taken = []
    if elec.length_units == "samples" and movie.length_units != "samples":
        elec = replace(elec, coords=movie.coords, length_units=movie.length_units)
        taken.append("coordinates")
    if elec.time_units == "frames" and movie.time_units != "frames":
        elec = replace(elec, times=movie.times, time_units=movie.time_units)
        taken.append("times")
    if taken:
        log.info("--electrical %s gives no %s of its own: it takes the movie's (%s, its shape)", elec.source,
                 " or ".join(taken), movie.source)
    return elec


#: points of the movie whose spectrum estimates its dominant period (a strided subset keeps it cheap)
_PERIOD_POINTS = 4096


def _warn_partial_period(movie) -> None:
    """Warn when the movie's strongest temporal component is its lowest frequency (one cycle over the
    whole movie): it then spans about one period or less, and a Hilbert phase built on less than a
    period is unreliable (the transform assumes the oscillation continues)."""
    import numpy as np

    from emtaichi.analysis.preprocess import dominant_frequency

    n = movie.signal.shape[0]
    flat = movie.signal.reshape(n, -1)
    if movie.tissue is not None:
        flat = flat[:, np.asarray(movie.tissue, bool).ravel()]
    flat = flat[:, ::max(1, flat.shape[1] // _PERIOD_POINTS)]
    try:
        f_dom = dominant_frequency(flat, movie.times)
    except ConfigError:
        return    # no temporal variation: the analysis finds no singularity and says so
    span = n * float(np.mean(np.diff(movie.times)))
    steps = np.sqrt(np.mean(np.diff(flat, axis=0) ** 2, axis=1))
    wrap = float(np.sqrt(np.mean((flat[0] - flat[-1]) ** 2)))
    # one whole period sampled periodically (the 2D scenes' analytic patterns) closes on itself: its
    # last frame is one step away from its first
    if f_dom * span < 1.5 and not wrap <= 2.0 * float(np.median(steps)):
        length = "" if movie.time_units == "frames" else f" ({span:.4g} {movie.time_units})"
        log.warning("the movie's %d frames%s hold about one period or less of its strongest oscillation; "
                    "the Hilbert phase of a partial period is unreliable: analyse a longer stretch", n, length)


#: Peak bytes per movie sample of the analysis (measured, docs/analyse.md: 101 with an electrical movie
#: and tips, 37 without tips), with a margin.
BYTES_PER_SAMPLE = {True: 120.0, False: 50.0}


def _check_memory(movie, no_tips: bool) -> None:
    from emtaichi.core.machine import available_memory

    need = movie.signal.size * BYTES_PER_SAMPLE[not no_tips]
    have = available_memory()
    if need > have:
        raise ConfigError(f"the analysis of {movie.source} ({movie.signal.shape}) needs about "
                          f"{need / 1e9:.3g} GB, {have / 1e9:.3g} GB are available; crop it, --downsample "
                          f"it, --frame-step it or add --no-tips")


def _activation(a, args) -> None:
    """The activation, APD and conduction-velocity maps of the movie (off the tissue: none)."""
    import numpy as np

    from emtaichi.analysis.activation import activation_maps

    m = a.movie
    sig = m.signal if m.tissue is None else np.where(m.tissue[None], m.signal, np.nan)
    a.activation = activation_maps(sig, m.times, m.coords, level=args.activation,
                                   level_repol=args.repolarisation, refractory=args.refractory or 0.0,
                                   radius=args.cv_radius or 2)
    if a.activation.n_beats == 0:
        log.warning("--activation %g: no point of the movie crosses it upward (the movie's range is %.4g "
                    "to %.4g)", args.activation, float(np.nanmin(sig)), float(np.nanmax(sig)))
    a.summary["activation"] = a.activation.summary(m.length_units, m.time_units)


#: dataset names (the last part of the path, any case) that --kind auto reads as a voltage movie: Karma's
#: U and v of an emtaichi record, and the usual names of a membrane potential
VOLTAGE_NAMES = frozenset({"u", "v", "vm", "v_m", "voltage", "membrane_potential"})


def movie_kind(kind: str, source: str) -> str:
    """``"electrical"`` or ``"mechanical"``: ``kind`` as given, or for ``auto`` what the dataset's name
    says (``source`` is ``FILE:DATASET`` or ``FILE``)."""
    if kind != "auto":
        return kind
    name = source.rsplit(":", 1)[-1].rsplit("/", 1)[-1] if ":" in source else ""
    return "electrical" if name.lower() in VOLTAGE_NAMES else "mechanical"


#: the fraction of a non-periodic movie's frames at either end that the Hilbert transform's edges
#: spoil (the scenes drop t_analysis - t_mech at each end, a fifth of their window at the defaults;
#: the spurious singularities of a moving core measured here fill the first and last frame or two)
EDGE_FRACTION = 0.05


def closes_on_itself(signal, tissue=None) -> bool:
    """Whether a movie's last frame is about one step away from its first (a whole number of periods,
    sampled periodically), so that the Hilbert transform, which takes the movie as periodic, has no
    edges."""
    n = signal.shape[0]
    flat = signal.reshape(n, -1)
    if tissue is not None:
        flat = flat[:, np.asarray(tissue, bool).ravel()]
    flat = flat[:, ::max(1, flat.shape[1] // _PERIOD_POINTS)]
    steps = np.sqrt(np.mean(np.diff(flat, axis=0) ** 2, axis=1))
    wrap = float(np.sqrt(np.mean((flat[0] - flat[-1]) ** 2)))
    return bool(wrap <= 2.0 * float(np.median(steps)))


def _describe(a, args) -> None:
    """What the summary's counts are: the movie's kind, per slice or per volume (3D), and whether the
    first and last frames carry the Hilbert transform's edge artefacts (a movie that is not a whole
    number of periods); logs a warning for those edges."""
    from emtaichi.analysis.singularities import counts_per_frame

    s = a.summary
    m = a.movie
    nt = m.signal.shape[0]
    s["movie_kind"] = movie_kind(args.kind, m.source)
    counts = counts_per_frame(a.result.mech["singularities"], nt)
    if m.ndim == 3:
        nz = int(m.signal.shape[3])
        s["count_counted_over"] = f"the {nz} z-slices of each frame, summed (a 2D count per slice)"
        s["mech_count_per_slice_mean"] = float(counts.mean()) / nz if nt else float("nan")
    else:
        s["count_counted_over"] = "each frame"
    if args.window is not None and args.window < nt:
        return   # windows: each has its own edges; the user chose them
    k = max(1, int(round(EDGE_FRACTION * nt)))
    if closes_on_itself(m.signal, m.tissue) or nt < 2 * k + 4:
        s["hilbert_edges"] = {"periodic": True}
        return
    inner = counts[k:nt - k]
    edges = np.concatenate([counts[:k], counts[nt - k:]])
    med = float(np.median(inner))
    s["hilbert_edges"] = {"periodic": False, "edge_frames": k,
                          "counts_first_frames": counts[:k].tolist(), "counts_last_frames": counts[nt - k:].tolist(),
                          "count_mean_away_from_edges": float(inner.mean()),
                          "frames_away_from_edges": [k, nt - k - 1]}
    if edges.max(initial=0) > med + max(1.0, 0.5 * med):
        log.warning("the movie is not a whole number of periods, so the Hilbert transform's edges put "
                    "spurious singularities in its first and last frames (%s and %s, against a median of "
                    "%g in frames %d to %d); the report gives the mean away from them, as the scenes drop "
                    "their edge frames", counts[:k].tolist(), counts[nt - k:].tolist(), med, k, nt - k - 1)


def _report(a, paths) -> str:
    s = a.summary
    wl = a.params.get("wavelength")
    parts = [f"{a.movie.source}: {s['shape_t_x_y_z']} (t, x, y{', z' if a.movie.ndim == 3 else ''})"]
    if wl is not None:
        parts.append(f"wavelength {wl:.4g} {a.movie.length_units}"
                     + (" (estimated)" if a.params.get("wavelength_estimated") else ""))
    parts.append(f"radius {a.params['radius']:.4g}, pairing distance {a.params['pair_distance']:.4g} "
                 f"{a.movie.length_units}")
    lines = [", ".join(parts)]
    kind = s.get("movie_kind", "mechanical")
    if a.movie.ndim == 3:
        nz = a.movie.signal.shape[3]
        lines.append(f"  {kind} singularities per frame, summed over its {nz} z-slices: mean "
                     f"{s['mech_count_mean']:.2f} ({s['mech_count_per_slice_mean']:.3g} per slice), histogram "
                     f"{s['mech_count_hist']}")
    else:
        lines.append(f"  {kind} singularities per frame: mean {s['mech_count_mean']:.2f}, histogram "
                     f"{s['mech_count_hist']}")
    edges = s.get("hilbert_edges", {})
    if not edges.get("periodic", True):
        k = edges["edge_frames"]
        lines.append(f"  not whole periods: the first and last {k} frame(s) lie at the Hilbert transform's "
                     f"edges ({edges['counts_first_frames']} and {edges['counts_last_frames']} singularities); "
                     f"away from them (frames {k} to {edges['frames_away_from_edges'][1]}): mean "
                     f"{edges['count_mean_away_from_edges']:.2f} per frame")
    if "elec_count_mean" in s:
        lines.append(f"  electrical reference (--electrical) singularities per frame: mean "
                     f"{s['elec_count_mean']:.2f}; paired {kind} {s['mech_paired_total']}, unpaired "
                     f"{s['mech_unpaired_total']}")
        for key, lab in (("classifier_seed", "seed's 4-corner score"), ("classifier_r", "circle score")):
            c = s[key]
            lines.append(f"  {lab} > {c['threshold']:g}: precision {_fmt(c.get('precision'))}, recall "
                         f"{_fmt(c.get('recall'))} (tp {c['tp']}, fp {c['fp']}, fn {c['fn']}, tn {c['tn']})")
        lines.append(f"  electrical singularities with a mechanical one within the pairing distance: "
                     f"{_fmt(s['elec_found_fraction'])}")
    else:
        for key, lab in (("classifier_seed", "seed's 4-corner score"), ("classifier_r", "circle score")):
            c = s[key]
            lines.append(f"  {lab}: {c['predicted_paired_total']} classified paired, "
                         f"{c['predicted_unpaired_total']} unpaired")
    if "mech_filaments_per_frame_mean" in s:
        lines.append(f"  {kind} filaments per frame: {s['mech_filaments_per_frame_mean']:.2f}")
    if "activation" in s:
        act = s["activation"]
        lines.append(f"  activation at {act['level']:g}: {len(act['beats'])} beat(s)")
        for k, b in enumerate(act["beats"][:5]):
            cv = "n/a" if b["cv_median"] is None else f"{b['cv_median']:.4g} {act['cv_units']}"
            apd = "n/a" if b["apd_median"] is None else f"{b['apd_median']:.4g} {act['apd_units']}"
            lines.append(f"    beat {k + 1}: {b['activated_points']} points from {b['first_activation']:.4g} to "
                         f"{b['last_activation']:.4g} {act['apd_units']}, median CV {cv}, median APD {apd}")
    for k in ("h5", "json", "png", "rrd", "xdmf"):
        if k in paths:
            lines.append(f"  wrote {paths[k]}")
    return "\n".join(lines)


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3f}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``emtaichi analyse``; returns the exit status (0 ok, 2 refused input)."""
    from emtaichi.run.scene import setup_logging

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help
            return int(exc.code or 0)
        setup_logging(args.log_level)
        from emtaichi.analysis.movie import analyse_movie
        from emtaichi.record.movie_files import write_movie_analysis

        try:
            movie, elec, pre = _prepare(args)
        except (OSError, RuntimeError) as exc:   # h5py: damaged chunks, headers or object tables
            raise ConfigError(f"{args.file} cannot be read: the file is damaged or not a readable movie "
                              f"({type(exc).__name__}: {exc})") from None
        a = analyse_movie(movie, elec, window=args.window, hop=args.hop, floor=args.floor,
                          abs_floor=args.abs_floor, elec_abs_floor=args.elec_abs_floor,
                          radius=args.radius, distance=args.pair_distance, wavelength=args.wavelength,
                          margin=args.margin, threshold_seed=args.threshold_seed,
                          threshold_r=args.threshold_r, tips=not args.no_tips)
        _describe(a, args)
        if pre.active:
            a.summary["preprocess"] = pre.to_dict()
        if args.activation is not None:
            _activation(a, args)
        name = args.name or Path(args.file).stem
        config = {k: v for k, v in vars(args).items() if v is not None}
        paths = write_movie_analysis(a, args.out, name, figure=not args.no_figure,
                                     rerun=not args.no_rerun, config=config)
    except ConfigError as exc:
        sys.stderr.write(f"{PROG}: {exc}\n")
        return 2
    except OSError as exc:   # the output folder or a file in it cannot be written
        sys.stderr.write(f"{PROG}: cannot write the outputs in {getattr(args, 'out', '?')!r}: {exc}\n")
        return 2
    except MemoryError:
        sys.stderr.write(f"{PROG}: the movie does not fit in memory; crop it, --downsample it or "
                         f"--frame-step it\n")
        return 2
    print(_report(a, paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
