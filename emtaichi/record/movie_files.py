"""Movie files for ``emtaichi analyse``: reading a strain movie, and writing its analysis.

Analyse any strain movie: loading, validation, masking and the analysis of ``emtaichi analyse``.

A *movie* is a real array with one time axis and two or three spatial axes, from

- an HDF5 dataset at any path (``--dataset``). Its attributes, or those of the groups above it, may
  give the axis order (``axes``, ``axis_order`` or ``dimension_order``: ``"t,x,y"``, ``"x,y,t"``...), the
  spacing (``dx``, ``spacing`` or ``voxel_size``: one number, or one per spatial axis in x, y, z order),
  the first sample's position (``origin``, x, y, z order), the time step (``dt``, ``time_step`` or
  ``frame_interval``; or ``fps``/``frame_rate``), the first sample's time (``t0``) and units
  (``units`` of the signal, ``length_units``, ``time_units``);
- an emtaichi record (``/fields/NAME``, default ``fields/strain``): coordinates from ``/grid`` (or the
  group named by the field's ``grid`` attribute) and times from ``/time``;
- a NumPy ``.npy`` array, or a ``.npz`` archive (``--dataset`` names the array; scalar entries ``dx``,
  ``dt``, ``origin``, ``axes`` are read as the attributes above).

Options (:func:`load_movie` arguments) take precedence over attributes (a difference is logged as a
warning). Without any spacing or time step the coordinates are sample indices (units ``samples``,
``frames``). The movie is transposed to ``[t, x, y(, z)]``, the layout of :mod:`emtaichi.analysis`.

Every input problem raises :class:`~emtaichi.core.config.ConfigError` with one line: a missing file or
dataset (listing the datasets the file has), a wrong rank, an axis order that does not match the
shape, coordinates that do not match it, a non-real or non-finite movie (how many values, at how many
points, in how many frames, and the first), a movie too short for one analysis window, a mask or an
electrical movie on another grid.

:func:`write_movie_analysis` writes ``NAME_analysis.h5`` (the layout of a scene's ``/analysis``),
``NAME_analysis.json``, the figure ``NAME_analysis.png`` and the rerun recording ``NAME_analysis.rrd``.
The analysis itself is :mod:`emtaichi.analysis.movie`'s. This module uses numpy and h5py (matplotlib and
rerun for the figure and recording); never taichi.
"""
from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from emtaichi.analysis.movie import MIN_FRAMES, Movie, MovieAnalysis
from emtaichi.analysis.phase import edge_trimmed_window
from emtaichi.analysis.singularities import counts_per_frame
from emtaichi.core.config import ConfigError

log = logging.getLogger(__name__)

__all__ = ["load_movie", "load_mask", "split_spec", "parse_axes", "write_movie_analysis", "scene_defaults",
           "analysis_figure", "interrupted_run", "write_activation", "load_tissue", "load_fiber_field",
           "TissueFiles", "MASK_HELP", "FIBER_FIELD_HELP"]


_AXES_KEYS = ("axes", "axis_order", "dimension_order")


_DX_KEYS = ("dx", "spacing", "voxel_size", "pixel_spacing")


_DT_KEYS = ("dt", "time_step", "frame_interval")


_FPS_KEYS = ("fps", "frame_rate")


def split_spec(spec: str, what: str = "FILE") -> tuple[Path, str | None]:
    """``FILE`` or ``FILE:PATH`` -> (file, path or None). The file must exist."""
    spec = str(spec)
    if os.path.isfile(spec):
        return Path(spec), None
    if ":" in spec:
        head, tail = spec.rsplit(":", 1)
        if os.path.isfile(head):
            return Path(head), (tail or None)
        raise ConfigError(f"{what} must be an existing file (optionally FILE:DATASET), got {spec!r} "
                          f"({head!r} does not exist)")
    raise ConfigError(f"{what} must be an existing file, got {spec!r} (no such file)")


def parse_axes(text, ndim: int | None = None, what: str = "--axes") -> tuple[str, ...]:
    """``"t,x,y"`` (or a sequence) -> ``("t", "x", "y")``, checked: t once, then x, y (and z), each once."""
    if isinstance(text, np.ndarray):   # an npz entry or an HDF5 array attribute
        text = text.tolist()
    if isinstance(text, bytes):
        text = text.decode()
    if isinstance(text, str):
        parts = [p.strip().lower() for p in text.replace(" ", ",").split(",") if p.strip()]
        if len(parts) == 1 and len(parts[0]) in (3, 4) and set(parts[0]) <= set("txyz"):
            parts = list(parts[0])  # "txy"
    else:
        parts = [str(p.decode() if isinstance(p, bytes) else p).strip().lower() for p in text]
    shown = ",".join(parts)
    allowed = "a permutation of t,x,y (2D) or t,x,y,z (3D)"
    if sorted(parts) not in (sorted("txy"), sorted("txyz")):
        raise ConfigError(f"{what} must be {allowed}, got {shown!r}")
    if ndim is not None and len(parts) != ndim:
        raise ConfigError(f"{what} {shown!r} names {len(parts)} axes but the movie has rank {ndim}; "
                          f"give {allowed} matching its shape")
    return tuple(parts)


def _floats(value, n: int, what: str) -> np.ndarray:
    """One number (or a comma list) -> n floats (one per spatial axis, x, y, z order)."""
    if isinstance(value, (bytes, str)):
        text = value.decode() if isinstance(value, bytes) else value
        try:
            vals = [float(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"{what} must be a number or a comma list of {n}, got {text!r}") from None
    else:
        vals = np.atleast_1d(np.asarray(value, dtype=np.float64)).tolist()
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise ConfigError(f"{what} must be one number or {n} (x, y{', z' if n == 3 else ''}), "
                          f"got {len(vals)}: {vals}")
    if not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what} must be finite, got {vals}")
    return np.asarray(vals, dtype=np.float64)


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v.item())
    return str(v)


def _h5_datasets(f) -> list[tuple[str, tuple, str]]:
    import h5py

    found = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            found.append((name, tuple(obj.shape), str(obj.dtype)))
    f.visititems(visit)
    return found


def _listing(items, limit: int = 12) -> str:
    shown = ", ".join(f"{n} {s}" for n, s, *_ in items[:limit])
    if len(items) > limit:
        shown += f", ... ({len(items) - limit} more)"
    return shown or "(no datasets)"


def _h5_attrs(f, path: str) -> dict:
    """Attributes of the dataset and of every group above it (the nearest wins)."""
    out: dict = {}
    parts = path.strip("/").split("/")
    for k in range(len(parts), -1, -1):
        p = "/" + "/".join(parts[:k])
        obj = f[p] if p != "/" else f
        for key, val in obj.attrs.items():
            out.setdefault(str(key), val)
    return out


def _first(attrs: dict, keys) -> Any:
    for k in keys:
        if k in attrs:
            return attrs[k]
    return None


def _read_hdf5(path: Path, dataset: str | None):
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"FILE {str(path)!r} is not a readable HDF5 file ({exc})") from None
    with f:
        items = _h5_datasets(f)
        if dataset is None:
            if "fields/strain" in f:
                dataset = "fields/strain"
            else:
                movies = [it for it in items if len(it[1]) in (3, 4)]
                if len(movies) != 1:
                    # name the movies to choose from; with none, every dataset there is
                    raise ConfigError(f"--dataset is needed: {path.name} has {len(movies)} datasets of "
                                      f"rank 3 or 4 (movies): {_listing(movies or items)}")
                dataset = movies[0][0]
        key = dataset.strip("/")
        if key not in f or not isinstance(f[key], h5py.Dataset):
            raise ConfigError(f"--dataset {dataset!r} is not a dataset of {path.name}; it has: "
                              f"{_listing(items)}")
        ds = f[key]
        attrs = _h5_attrs(f, key)
        meta: dict[str, Any] = {"attrs": attrs, "dataset": key}
        # an emtaichi record: coordinates and times from its grid group and /time
        is_record = "emtaichi_version" in f.attrs and key.startswith("fields/")
        if is_record:
            grid_name = _text(ds.attrs.get("grid", "grid"))
            if grid_name in f:
                g = f[grid_name]
                meta["grid"] = {k: np.asarray(g[k][()], dtype=np.float64) for k in ("x", "y", "z") if k in g}
                units = [_text(g[k].attrs.get("units", "")) for k in ("x", "y", "z") if k in g]
                if units and units[0]:
                    meta["length_units"] = units[0]
            if "time" in f:
                meta["time"] = np.asarray(f["time"][()], dtype=np.float64)
                meta["time_units"] = _text(f["time"].attrs.get("units", "s"))
            meta.setdefault("axes", "t,x,y,z"[:2 * ds.ndim - 1])
        if ds.ndim not in (3, 4):
            raise ConfigError(f"--dataset {key!r} has rank {ds.ndim} (shape {ds.shape}); a movie is "
                              f"(T, x, y) or (T, x, y, z)")
        data = ds[()]
    return data, meta


def _read_npy(path: Path, dataset: str | None):
    try:
        obj = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"FILE {str(path)!r} is not a readable NumPy .npy/.npz file ({exc})") from None
    if isinstance(obj, np.ndarray):
        if dataset is not None:
            raise ConfigError(f"--dataset {dataset!r} needs an .npz or HDF5 file; {path.name} holds one array")
        return obj, {"attrs": {}, "dataset": ""}
    with obj:
        keys = list(obj.files)
        arrays = {k: obj[k] for k in keys}
    items = [(k, arrays[k].shape) for k in keys]
    if dataset is None:
        movies = [k for k in keys if arrays[k].ndim in (3, 4)]
        if len(movies) != 1:
            listed = [it for it in items if it[0] in movies] or items
            raise ConfigError(f"--dataset is needed: {path.name} has {len(movies)} arrays of rank 3 or "
                              f"4 (movies): {_listing(listed)}")
        dataset = movies[0]
    if dataset not in arrays:
        raise ConfigError(f"--dataset {dataset!r} is not an array of {path.name}; it has: {_listing(items)}")
    attrs = {k: v for k, v in arrays.items() if k != dataset and v.ndim <= 1 and v.size <= 4}
    return arrays[dataset], {"attrs": attrs, "dataset": dataset}


def _read(path: Path, dataset: str | None):
    suffix = path.suffix.lower()
    if suffix in (".npy", ".npz"):
        return _read_npy(path, dataset)
    return _read_hdf5(path, dataset)


def _choose(option, attr, name: str, same=lambda a, b: a == b):
    """The option when given (warn when the file says otherwise), else the attribute."""
    if option is not None:
        if attr is not None and not same(option, attr):
            log.warning("%s: the option %r overrides the file's %r", name, option, attr)
        return option
    return attr


def scene_defaults(path) -> dict | None:
    """How the scene that wrote the emtaichi record ``path`` analysed it, as ``emtaichi analyse`` options
    (None for any other file, or a record whose scene analyses nothing ``analyse`` can repeat).

    A 2D scene's record (``fields/strain`` beside ``fields/Ta``): the strain movie, paired against the
    singularities of Ta, with the scene's circle radius, pairing distance, thresholds and noise floors
    (relative, and absolute: ``floor`` times the pattern's amplitude). A 3D coupled scene's record
    (``fields/E_f``): the fiber strain over the scene's analysed window (``t_analysis`` to ``t_end``)
    with its circle radius and pairing distance (the excitation lies on another grid, so no pairing).
    """
    import h5py
    import json

    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            if "scene" not in attrs or "emtaichi_version" not in attrs or _text(attrs["scene"]) == "analyse":
                return None
            cfg = json.loads(_text(attrs.get("config", "{}")) or "{}")
            names = set(f["fields"]) if "fields" in f else set()
            times = f["time"][()] if "time" in f else None
    except (OSError, ValueError):
        return None      # not an HDF5 file, or not one of ours: load_movie says what is wrong
    scene = _text(attrs["scene"])
    if {"strain", "Ta"} <= names and "score_radius" in cfg:
        from emtaichi.analysis.singularities import ABS_FLOOR_REL

        abs_floor = ABS_FLOOR_REL * float(cfg.get("amplitude", 0.0))   # as the 2D scenes set it
        d = dict(dataset="fields/strain", electrical=f"{path}:fields/Ta", radius=cfg["score_radius"],
                 pair_distance=cfg["pair_distance"], threshold_r=cfg.get("score_threshold"),
                 threshold_seed=cfg.get("seed_threshold"), floor=cfg.get("floor"),
                 abs_floor=abs_floor, elec_abs_floor=abs_floor)
    elif "E_f" in names and "t_analysis" in cfg and times is not None:
        d = dict(dataset="fields/E_f", radius=cfg.get("circle_radius"),
                 pair_distance=cfg.get("pairing_distance"), t_range=_analysed_window(path, cfg, times))
    else:
        return None
    return {"scene": scene, **{k: v for k, v in d.items() if v is not None}}


def _analysed_window(path, cfg: dict, times) -> tuple[float, float] | None:
    """The window a 3D coupled scene analysed: its summary's ``analysis_window_s`` (the record's own
    summary, else its ``NAME.json`` when that describes it). Without one (a run that did not finish
    writes none) the scene's rule from its config, said in one log line: frames from ``t_analysis`` to
    ``t_end - (t_analysis - t_mech)``. None for a record without frames.

    Raises
    ------
    ConfigError
        When the summary is damaged or is another run's: the window it gives is unknown, and a guess would
        silently analyse other frames than the scene did.
    """
    from emtaichi.record.hdf5 import open_record

    if times.size == 0:
        return None
    try:
        with open_record(path) as rec:
            summary, where = rec.summary_or_file()
    except ValueError as exc:
        raise ConfigError(f"{exc}, so the window its scene analysed is unknown; restore it, or give "
                          "--as-recorded no (the whole record) or --window") from None
    if "analysis_window_s" in summary:
        try:
            lo, hi = (float(v) for v in summary["analysis_window_s"])
            return lo, hi
        except (TypeError, ValueError):
            raise ConfigError(f"the summary of {Path(path).name} ({where}) has an analysis_window_s that is "
                              f"not two times: {summary['analysis_window_s']!r}; give --as-recorded no or "
                              "--window") from None
    lo, hi = edge_trimmed_window(cfg.get("t_mech", 0.0), cfg["t_analysis"], cfg.get("t_end", times[-1]))
    why = f"{where} has no analysis_window_s" if where else "no summary of its run (the record's or a NAME.json)"
    log.warning("%s: %s (a run that did not finish writes none): analysing %g to %g s, the window the scene "
             "takes by its rule (t_analysis to t_end - (t_analysis - t_mech))", Path(path).name, why, lo, hi)
    return lo, hi


def interrupted_run(path) -> tuple[str, int] | None:
    """How an emtaichi record whose run did not finish ends (``complete`` false): in words, and the
    number of frames it holds; None for a complete record or any other file."""
    import h5py
    import json

    try:
        with h5py.File(path, "r") as f:
            if "emtaichi_version" not in f.attrs or bool(f.attrs.get("complete", False)):
                return None
            frames = int(f["time"].shape[0]) if "time" in f else 0
            t_last = float(f["time"][-1]) if frames else None
            unit = _text(f["time"].attrs.get("units", "s")) if "time" in f else "s"
            cfg = json.loads(_text(f.attrs.get("config", "{}")) or "{}")
    except (OSError, ValueError, KeyError):
        return None
    end = f" of the t_end = {float(cfg['t_end']):g} s it was to reach" if "t_end" in cfg else ""
    at = f"its last frame is at t = {t_last:g} {unit}{end}" if t_last is not None else "it holds no frame"
    return f"{Path(path).name} is the record of a run that did not finish (complete=false): {at}", frames


def load_movie(path, dataset: str | None = None, dx=None, dt=None, axes=None, origin=None,
               t0: float | None = None, units: str | None = None, length_units: str | None = None,
               time_units: str | None = None, min_frames: int = MIN_FRAMES) -> Movie:
    """Read and validate a movie (see the module docstring).

    Parameters
    ----------
    path : path-like
        ``.h5``/``.hdf5`` (any other suffix is tried as HDF5), ``.npy`` or ``.npz``.
    dataset : str, optional
        Dataset path (HDF5) or array name (npz). Default: ``fields/strain`` in an emtaichi record, else
        the only dataset of rank 3 or 4.
    dx : float, str or sequence, optional
        Spacing: one number or one per spatial axis (x, y, z order), coordinate units.
    dt : float, optional
        Time step.
    axes : str or sequence, optional
        Axis order of the stored array, e.g. ``"x,y,t"``; default from the attributes, else ``t,x,y[,z]``.
    origin : float, str or sequence, optional
        Position of the first sample (x, y, z order); default 0.
    t0 : float, optional
        Time of the first frame; default 0.
    units, length_units, time_units : str, optional
        Labels (default from the attributes; ``"1"``, ``"m"`` when a spacing is given else
        ``"samples"``, ``"s"`` when a time step is given else ``"frames"``).
    min_frames : int
        Refuse shorter movies.

    Returns
    -------
    Movie

    Raises
    ------
    ConfigError
        One line per problem (see the module docstring).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"FILE must be an existing .h5, .npy or .npz file, got {str(path)!r}")
    data, meta = _read(p, dataset)
    attrs = meta["attrs"]
    source = f"{p.name}:{meta['dataset']}" if meta["dataset"] else p.name
    data = np.asarray(data)
    if data.ndim not in (3, 4):
        raise ConfigError(f"{source} has rank {data.ndim} (shape {data.shape}); a movie is (T, x, y) "
                          f"or (T, x, y, z), one time axis and 2 or 3 spatial axes")
    if np.iscomplexobj(data) or not (np.issubdtype(data.dtype, np.number) or data.dtype == bool):
        raise ConfigError(f"{source} must hold real numbers, got dtype {data.dtype}")
    attr_axes = _first(attrs, _AXES_KEYS)
    if attr_axes is None:
        attr_axes = meta.get("axes")
    ax_attr = parse_axes(attr_axes, data.ndim, what=f"the axis order attribute of {source}") \
        if attr_axes is not None and axes is None else None
    if axes is not None:
        ax = parse_axes(axes, data.ndim)
        if attr_axes is not None:
            try:
                other = parse_axes(attr_axes, None)
            except ConfigError:
                other = None
            if other is not None and other != ax:
                log.warning("--axes %s overrides the file's axis order %s", ",".join(ax), ",".join(other))
    else:
        ax = ax_attr or tuple("txyz"[:data.ndim])
    order = [ax.index(a) for a in "txyz"[:data.ndim]]
    if data.dtype not in (np.float32, np.float64):
        data = data.astype(np.float64)
    sig = np.transpose(data, order) if order != list(range(data.ndim)) else data
    sig = np.ascontiguousarray(sig)
    nt = sig.shape[0]
    nspace = sig.ndim - 1
    names = "xyz"[:nspace]

    # coordinates
    grid = meta.get("grid")
    dx_attr = _first(attrs, _DX_KEYS)
    org_attr = attrs.get("origin")
    if grid is not None and dx is None and origin is None:
        coords = []
        for k, n in enumerate(sig.shape[1:]):
            c = grid.get(names[k])
            if c is None or c.shape != (n,):
                got = None if c is None else c.size
                raise ConfigError(f"{source}: grid {names[k]} has {got} points but the movie's {names[k]} "
                                  f"axis has {n} (axis order {','.join(ax)} does not match the shape)")
            coords.append(c)
        lu = meta.get("length_units", "m")
    else:
        dxv = _choose(dx, dx_attr, "dx", lambda a, b: np.allclose(_floats(a, nspace, "dx"),
                                                                   _floats(b, nspace, "dx")))
        orgv = _choose(origin, org_attr, "origin")
        spacing = _floats(dxv, nspace, "--dx") if dxv is not None else np.ones(nspace)
        if np.any(spacing <= 0):
            raise ConfigError(f"--dx must be > 0, got {spacing.tolist()}")
        org = _floats(orgv, nspace, "--origin") if orgv is not None else np.zeros(nspace)
        coords = [org[k] + spacing[k] * np.arange(n, dtype=np.float64)
                  for k, n in enumerate(sig.shape[1:])]
        lu = _text(attrs["length_units"]) if "length_units" in attrs else ("m" if dxv is not None else "samples")
    coords = tuple(np.asarray(c, dtype=np.float64) for c in coords)
    for k, c in enumerate(coords):
        if c.size < 2 or np.any(np.diff(c) <= 0):
            raise ConfigError(f"{source}: the {names[k]} axis needs >= 2 strictly increasing coordinates, "
                              f"got {c.size} points")

    # times
    tgrid = meta.get("time")
    dt_attr = _first(attrs, _DT_KEYS)
    if dt_attr is None and _first(attrs, _FPS_KEYS) is not None:
        fps = float(np.asarray(_first(attrs, _FPS_KEYS)).ravel()[0])
        dt_attr = 1.0 / fps if fps > 0 else None
    if tgrid is not None and dt is None and t0 is None:
        if tgrid.shape != (nt,):
            raise ConfigError(f"{source}: /time has {tgrid.size} samples but the movie has {nt} frames "
                              f"(axis order {','.join(ax)} does not match the shape)")
        times = tgrid
        tu = meta.get("time_units", "s")
    else:
        dtv = _choose(dt, None if dt_attr is None else float(np.asarray(dt_attr).ravel()[0]), "dt",
                      lambda a, b: math.isclose(float(a), float(b)))
        if dtv is not None and not (math.isfinite(float(dtv)) and float(dtv) > 0):
            raise ConfigError(f"--dt must be a finite number > 0, got {dtv}")
        t_start = float(t0) if t0 is not None else float(np.asarray(attrs.get("t0", 0.0)).ravel()[0])
        times = t_start + (float(dtv) if dtv is not None else 1.0) * np.arange(nt, dtype=np.float64)
        tu = _text(attrs["time_units"]) if "time_units" in attrs else ("s" if dtv is not None else "frames")
    if nt < min_frames:
        raise ConfigError(f"{source} has {nt} frames along its time axis (axis order {','.join(ax)}, "
                          f"shape {data.shape}); the analysis needs at least {min_frames}")
    return Movie(signal=sig, coords=coords, times=np.asarray(times, dtype=np.float64), tissue=None,
                 source=source, units=units or (_text(attrs["units"]) if "units" in attrs else "1"),
                 length_units=length_units or lu, time_units=time_units or tu, file_axes=ax)


def load_mask(spec, movie: Movie) -> np.ndarray:
    """A tissue mask ``FILE[:DATASET]`` for ``movie``: shaped like its spatial axes in the file's order
    (or already in x, y[, z] order); non-zero = tissue. Returns bool ``[x, y(, z)]``."""
    path, key = split_spec(spec, "--mask")
    data, meta = _read(path, key) if path.suffix.lower() in (".npy", ".npz") else _read_mask_h5(path, key)
    m = np.asarray(data)
    spatial_file = [a for a in movie.file_axes if a != "t"] or list("xyz"[:movie.ndim])
    shape_file = tuple(movie.spatial_shape["xyz".index(a)] for a in spatial_file)
    if m.shape == shape_file:
        m = np.transpose(m, [spatial_file.index(a) for a in "xyz"[:movie.ndim]])
    elif m.shape != movie.spatial_shape:
        raise ConfigError(f"--mask {spec!r} has shape {m.shape}; the movie's spatial axes "
                          f"({','.join(spatial_file)}) have shape {shape_file}")
    if m.dtype != bool:
        if not np.all(np.isfinite(m)):
            raise ConfigError(f"--mask {spec!r} has non-finite values; give 1/true for tissue, 0/false "
                              f"elsewhere")
        m = m != 0
    if not m.any():
        raise ConfigError(f"--mask {spec!r} marks no tissue (all zero); non-zero means tissue")
    return np.ascontiguousarray(m)


def _read_array(spec, what: str) -> np.ndarray:
    """The array of a scene parameter's ``FILE[:DATASET]`` (``.npy``, ``.npz``, HDF5)."""
    path, key = split_spec(spec, what)
    try:
        data, _ = _read(path, key) if path.suffix.lower() in (".npy", ".npz") else _read_mask_h5(path, key)
    except ConfigError as exc:   # the movie readers name --mask/--dataset; say which parameter it is
        raise ConfigError(f"{what} {spec!r}: {exc}") from None
    return np.asarray(data)


def load_fiber_field(spec, shape, mask=None, what: str = "fiber_field"):
    """A user's fiber field ``FILE[:DATASET]``: angles in radians from +x in the (x, y) plane (the unit
    of the Python API's ``fiber_angles``), one per node of a lattice of ``shape``, or fiber vectors,
    shaped ``shape + (2,)`` or ``shape + (3,)`` (any length but zero, in the (x, y) plane: the model's
    fibers have no z component); returned as angles in radians, checked by
    :func:`emtaichi.core.tissue.check_fiber_angles` (finite on the tissue, and within 2 pi: a field in
    degrees is refused). One-line refusals name ``what``."""
    from emtaichi.core.tissue import check_fiber_angles

    a = _read_array(spec, what)
    if a.dtype.kind not in "iuf":
        raise ConfigError(f"{what} {spec!r}: must hold angles in radians, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if a.ndim == len(shape) + 1 and a.shape[:-1] == tuple(shape) and a.shape[-1] in (2, 3):
        a = _vector_angles(a, spec, mask, what)
    try:
        return check_fiber_angles(a, shape, mask)
    except ConfigError as exc:   # "fiber_angles must have ..." -> "fiber_field 'FILE': must have ..."
        text = str(exc)
        text = text[len("fiber_angles "):] if text.startswith("fiber_angles ") else text
        raise ConfigError(f"{what} {spec!r}: {text}") from None


def _vector_angles(vec, spec, mask, what: str) -> np.ndarray:
    """In-plane angles (radians) of fiber vectors ``[..., 2 or 3]``; on the tissue (``mask``, or every
    node) a vector must be finite, of nonzero length and without a z component (1e-6 of its length)."""
    where = np.ones(vec.shape[:-1], bool) if mask is None else np.asarray(mask, bool)
    norm = np.linalg.norm(vec, axis=-1)

    def first(bad):
        return tuple(int(v) for v in np.argwhere(bad)[0])
    bad = where & ~np.isfinite(norm)
    if bad.any():
        raise ConfigError(f"{what} {spec!r}: {int(bad.sum())} fiber vectors on the tissue are not finite, "
                          f"the first at node {first(bad)}")
    bad = where & (norm == 0)
    if bad.any():
        raise ConfigError(f"{what} {spec!r}: {int(bad.sum())} fiber vectors on the tissue have zero length, "
                          f"the first at node {first(bad)}")
    if vec.shape[-1] == 3:
        bad = where & (np.abs(vec[..., 2]) > 1e-6 * norm)
        if bad.any():
            raise ConfigError(f"{what} {spec!r}: {int(bad.sum())} fiber vectors on the tissue leave the "
                              f"(x, y) plane, the first at node {first(bad)}; the model's fibers lie in it")
    return np.where(where, np.arctan2(vec[..., 1], vec[..., 0]), 0.0)


def load_tissue(spec, shape, what: str = "mask"):
    """A user's tissue ``FILE[:DATASET]`` (``.npy``; ``.npz`` or HDF5 with the array's name) for a
    lattice of ``shape`` ([x, y(, z)], non-zero: tissue), validated by
    :func:`emtaichi.core.tissue.check_mask`; every problem is one :class:`ConfigError` naming ``what``."""
    from emtaichi.core.tissue import check_mask

    m = _read_array(spec, what)
    if m.dtype.kind == "f" and not np.all(np.isfinite(m)):
        raise ConfigError(f"{what} {spec!r} has non-finite values; give 1 for tissue and 0 elsewhere")
    if m.dtype.kind in "iuf" and m.shape == tuple(shape):
        m = m != 0
    try:
        return check_mask(m, shape)
    except ConfigError as exc:   # "mask must have ..." -> "mask 'FILE': must have ..."
        text = str(exc)[5:] if str(exc).startswith("mask ") else str(exc)
        raise ConfigError(f"{what} {spec!r}: {text}") from None


def _read_mask_h5(path: Path, key: str | None):
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"--mask {str(path)!r} is not a readable HDF5 file ({exc})") from None
    with f:
        items = _h5_datasets(f)
        if key is None:
            if len(items) != 1:
                raise ConfigError(f"--mask needs FILE:DATASET: {path.name} has {len(items)} datasets: "
                                  f"{_listing(items)}")
            key = items[0][0]
        if key.strip("/") not in f:
            raise ConfigError(f"--mask dataset {key!r} is not in {path.name}; it has: {_listing(items)}")
        return f[key.strip("/")][()], {}


def write_movie_analysis(a: MovieAnalysis, out_dir, name: str, figure: bool = True,
                         rerun: bool = True, config: dict | None = None) -> dict[str, Path]:
    """Write ``DIR/NAME_analysis.h5`` (+ ``.json``, ``.png``, ``.rrd``); returns the paths written."""
    from emtaichi.analysis.pipeline import write_analysis
    from emtaichi.record.hdf5 import RecordWriter
    from emtaichi.record.meta import write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{name}_analysis"
    paths = {"h5": out / f"{stem}.h5", "json": out / f"{stem}.json"}
    m = a.movie
    res = a.result
    rec = RecordWriter(paths["h5"], "analyse", dict(config or {}, source=m.source))
    ok = False
    try:
        names = "xyz"[:m.ndim]
        rec.set_grid(**{k: c for k, c in zip(names, m.coords)}, units=m.length_units)
        rec.write_dataset("time", m.times, units=m.time_units, description="frame times of the movie")
        write_analysis(rec, res, signal_units=m.units,
                       elec_units=a.elec.units if a.elec is not None else "1")
        if a.analysed is not None:
            rec.write_dataset("analysis/tissue", (m.tissue if m.tissue is not None else a.analysed)
                              .astype(np.uint8), units="1",
                              description="tissue mask (1: tissue) of the movie, [x, y(, z)]")
            rec.write_dataset("analysis/analysed", a.analysed.astype(np.uint8), units="1",
                              description=f"points analysed: tissue farther than margin = "
                                          f"{a.params['margin']} samples from a non-tissue point")
        for kind in ("mech", "elec"):
            if a.filaments.get(f"{kind}_table") is not None:
                from emtaichi.analysis.volume import filament_table_with_pairing

                # the scenes' columns: each point carries its filament's length and how it ends
                tab = filament_table_with_pairing(a.filaments[kind])
                rec.write_table(f"analysis/{kind}/filaments", tab,
                                units={"length": m.length_units, "ends": "1"},
                                description="phase-singularity filaments: frame, filament index in the "
                                            "frame, point index along it, position, closed loop, its "
                                            "length, how it ends (closed, boundary, masked or mixed)")
        if a.activation is not None:
            write_activation(rec, a.activation, m.time_units, m.length_units)
        if "tracks" in a.tracks:
            from emtaichi.analysis.tracks import track_units

            rec.write_table("analysis/mech/tracks", a.tracks["tracks"], units=track_units(m.length_units),
                            description="mechanical singularities followed through the movie (one row per "
                                        "track; birth and death kinds index emtaichi.analysis.tracks.EVENTS)")
            rec.write_dataset("analysis/mech/track_of", a.tracks["track_of"].astype(np.int32), units="1",
                              description="the track of every row of analysis/mech/singularities")
        if "filament_tracks" in a.tracks:
            from emtaichi.analysis.tracks import FILAMENT_TRACK_UNITS

            rec.write_table("analysis/mech/filament_tracks", a.tracks["filament_tracks"],
                            units=FILAMENT_TRACK_UNITS, description="mechanical filaments followed through the movie")
        f = _frame_for_figure(a)
        shown = m.signal[f].astype(np.float64)
        if m.tissue is not None:
            shown = np.where(m.tissue, shown, np.nan)
        rec.write_dataset(FIGURE_FRAME, shown[..., -1] if m.ndim == 3 else shown, units=m.units,
                          description="the movie's frame that the figure shows (its top slice in 3D; "
                                      "NaN off the tissue), so emtaichi plot redraws the figure", frame=f)
        rec.set_attrs("/", source=m.source, analysis_params=_json(a.params), signal_units=m.units,
                      movie_shape=list(m.signal.shape))
        rec.set_summary(a.summary)
        ok = True
    finally:
        rec.close(complete=ok)
    write_json(paths["json"], a.summary)
    if m.ndim == 3:   # ParaView's sidecars (docs/paraview.md)
        from emtaichi.record.xdmf import write_xdmf

        paths["xdmf"] = write_xdmf(paths["h5"])[0]
    if figure:
        paths["png"] = out / f"{stem}.png"
        _save_figure(paths["h5"], paths["png"])
    if rerun:
        paths["rrd"] = out / f"{stem}.rrd"
        _rerun(a, paths["rrd"], stem)
    return paths


def write_activation(rec, maps, time_units: str = "s", length_units: str = "m", grid: str = "grid",
                     group: str = "analysis/activation") -> None:
    """Write :class:`~emtaichi.analysis.activation.ActivationMaps` into a record writer: ``t_act``,
    ``t_repol``, ``apd``, ``speed`` ``[n_beats, x, y(, z)]`` and ``velocity`` ``[n_beats, x, y(, z), d]``
    (NaN: no activation, no fit), on the record's ``grid``; float32, as the fields (a time of a
    record of seconds to 0.2 microseconds), which halves what a slab's maps take on disk."""
    common = dict(grid=grid, level=maps.level, level_repol=maps.level_repol)
    f4 = lambda a: np.asarray(a, dtype=np.float32)   # noqa: E731
    rec.write_dataset(f"{group}/t_act", f4(maps.t_act), units=time_units, **common,
                      description="activation times, beat by beat: upward crossings of level, interpolated "
                                  "between frames (NaN: fewer activations)")
    rec.write_dataset(f"{group}/t_repol", f4(maps.t_repol), units=time_units, **common,
                      description="repolarisation times: the first downward crossing of level_repol after "
                                  "each activation")
    rec.write_dataset(f"{group}/apd", f4(maps.apd), units=time_units, **common,
                      description="action potential duration per beat, t_repol - t_act")
    cv_units = f"{length_units}/{time_units}"
    rec.write_dataset(f"{group}/speed", f4(maps.speed), units=cv_units, **common, cv_fit_radius=maps.radius,
                      description="local conduction velocity 1/|grad t_act|, from the least-squares plane "
                                  "through the activation times within cv_fit_radius samples")
    rec.write_dataset(f"{group}/velocity", f4(np.moveaxis(maps.velocity, 1, -1)), units=cv_units, **common,
                      description="conduction velocity vector grad t_act / |grad t_act|^2, components "
                                  "last (x, y(, z))")


def _json(d) -> str:
    import json

    return json.dumps(d, default=float)


def _frame_for_figure(a: MovieAnalysis) -> int:
    nt = a.movie.signal.shape[0]
    return nt // 2


#: the analysis record's copy of the frame its figure shows (the record has no movie)
FIGURE_FRAME = "analysis/figure_frame"


def _save_figure(record_path: Path, png: Path) -> None:
    """The figure of an analysis record, drawn from the record as ``emtaichi plot`` draws it, so the
    two are the same pixels."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from emtaichi.record.hdf5 import open_record

    with open_record(record_path) as rec:
        fig = analysis_figure(rec, rec.summary_or_file()[0])
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)


class _Grid:
    """What the figure needs of the analysed movie, read back from its analysis record."""

    def __init__(self, rec):
        names = [k for k in "xyz" if k in rec.grid]
        self.coords = [np.asarray(rec.grid[k], dtype=np.float64) for k in names]
        self.ndim = len(names)
        self.times = np.asarray(rec.time, dtype=np.float64)
        self.length_units = _text(rec["grid/x"].attrs.get("units", "")) or "samples"
        self.time_units = _text(rec["time"].attrs.get("units", "")) or "frames"
        self.units = _text(rec.attrs.get("signal_units", "1"))
        self.source = _text(rec.attrs.get("source", ""))
        self.shape = tuple(int(v) for v in rec.attrs.get("movie_shape", ()))


def analysis_figure(rec, summary: dict):
    """The figure of ``emtaichi analyse`` from its record ``NAME_analysis.h5`` (opened with
    :func:`~emtaichi.record.hdf5.open_record`) and its summary ``NAME_analysis.json``.

    Raises KeyError when the record lacks what the figure needs (a record written before the figure's
    frame was stored)."""
    import json

    import matplotlib.pyplot as plt

    if FIGURE_FRAME not in rec:
        raise KeyError(f"the record has no {FIGURE_FRAME!r} (written by emtaichi analyse since the "
                       "figure is redrawn from the record; analyse the movie again)")
    m = _Grid(rec)
    # metres drawn as millimetres: a tissue's size in metres gives tick labels of six characters that
    # overlap; positions from the tables are scaled alike
    sc, lu = (1e3, "mm") if m.length_units == "m" else (1.0, m.length_units)
    params = json.loads(_text(rec.attrs["analysis_params"]))
    mech = {k: rec[f"analysis/mech/{k}"] for k in ("phase", "amplitude")}
    mech["singularities"] = rec["analysis/mech/singularities"][()]
    elec = ({"singularities": rec["analysis/elec/singularities"][()]}
            if "analysis/elec/singularities" in rec else None)
    analysed = rec["analysis/analysed"][()].astype(bool) if "analysis/analysed" in rec else None
    f = int(rec[FIGURE_FRAME].attrs["frame"])
    sig = np.asarray(rec[FIGURE_FRAME][()], dtype=np.float64)
    xs, ys = sc * m.coords[0], sc * m.coords[1]
    ext = (xs[0], xs[-1], ys[0], ys[-1])
    top = (lambda arr: arr[..., -1]) if m.ndim == 3 else (lambda arr: arr)
    cls = mech["singularities"]
    if m.ndim == 3:
        cls = cls[np.isclose(cls["z"], m.coords[2][-1])] if cls.size else cls
    act = "analysis/activation/t_act" in rec and rec["analysis/activation/t_act"].shape[0] > 0
    fig, axes = plt.subplots(3 if act else 2, 3, figsize=(15, 13.5 if act else 9), constrained_layout=True)
    if act:
        _activation_row(fig, axes[2], rec, m, ext, top, (xs, ys), lu)
    ax = axes[0, 0]
    # a diverging map centred on 0, so red is stretch and blue shortening whatever the frame's mean
    lim = float(np.nanmax(np.abs(sig))) if np.isfinite(sig).any() else 1.0
    im = ax.imshow(sig.T, origin="lower", extent=ext, cmap="RdBu_r", aspect="equal", vmin=-(lim or 1.0),
                   vmax=lim or 1.0)
    ax.set_title(f"movie, frame {f} (t = {m.times[f]:.4g} {m.time_units})" + (", top slice" if m.ndim == 3 else ""))
    _bar(fig, im, ax, f"signal ({m.units})")
    ax = axes[0, 1]
    if m.ndim == 2 and "analysis/mech/track_of" in rec:   # each track's path through the movie
        from emtaichi.analysis.tracks import track_paths

        for _, rows in track_paths(cls, rec["analysis/mech/track_of"][()]):
            ax.plot(sc * cls["x"][rows], sc * cls["y"][rows], "-", color="k", lw=0.9, zorder=3)
    im = ax.imshow(top(np.asarray(mech["phase"][f], dtype=np.float64)).T, origin="lower", extent=ext, cmap="twilight",
                   vmin=-np.pi, vmax=np.pi, aspect="equal")
    ax.set_title("Hilbert phase" + (", top slice" if m.ndim == 3 else ""))
    tracks_drawn = m.ndim == 2 and "analysis/mech/track_of" in rec
    _bar(fig, im, ax, "phase (rad)")
    ax2 = axes[0, 2]
    amp = top(np.asarray(mech["amplitude"][f], dtype=np.float64))
    mx = float(np.nanmax(amp)) or 1.0
    im = ax2.imshow((amp / mx).T, origin="lower", extent=ext, cmap="magma", vmin=0, vmax=1, aspect="equal")
    ax2.set_title("amplitude / frame max")
    _bar(fig, im, ax2, "amplitude / frame max (1)")
    r = cls[cls["frame"] == f]
    for a_ in (ax, ax2):
        for sel, mk in ((r["pred_r"], "o"), (~r["pred_r"], "X")):
            for q, col in ((1, "red"), (-1, "blue")):
                k = sel & (r["charge"] == q)
                if k.any():
                    a_.scatter(sc * r["x"][k], sc * r["y"][k], marker=mk, s=46, c=col, edgecolors="white",
                               zorder=4)
        if elec is not None:
            e = elec["singularities"]
            e = e[e["frame"] == f]
            if m.ndim == 3 and e.size:
                e = e[np.isclose(e["z"], m.coords[2][-1])]
            a_.scatter(sc * e["x"], sc * e["y"], marker="+", s=80, c="lime", zorder=5)
        if analysed is not None:
            a_.contour(xs, ys, top(analysed).T.astype(float), levels=[0.5], colors="k", linewidths=0.8)
    for a_ in axes[0]:
        a_.set_xlabel(f"x ({lu})")
        a_.set_ylabel(f"y ({lu})")
    # what the markers are, under the phase map (the "+" was unexplained)
    from matplotlib.lines import Line2D

    kind = str(summary.get("movie_kind", "mechanical"))
    keys = [Line2D([], [], ls="", marker="o", mfc="0.5", mec="white", ms=7,
                   label=f"{kind} singularity classified paired (circle score; red +1, blue -1)"),
            Line2D([], [], ls="", marker="X", mfc="0.5", mec="white", ms=7, label="classified unpaired")]
    if elec is not None:
        keys.append(Line2D([], [], ls="", marker="+", color="lime", ms=9, mew=2,
                           label="electrical reference singularity"))
    if tracks_drawn:
        keys.append(Line2D([], [], color="k", lw=0.9, label="track through the movie"))
    if analysed is not None:
        keys.append(Line2D([], [], color="k", lw=0.8, label="edge of the analysed tissue"))
    from matplotlib.transforms import ScaledTranslation

    # 34 points below the map, under its tick labels and x label whatever the map's height
    below = axes[0, 1].transAxes + ScaledTranslation(0, -34 / 72, fig.dpi_scale_trans)
    axes[0, 1].legend(handles=keys, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                      bbox_transform=below, ncol=1, frameon=False)
    nt = m.times.size
    ax = axes[1, 0]
    full = mech["singularities"]
    # electrical wide and translucent underneath, so equal counts leave every curve visible
    if elec is not None:
        ax.step(np.arange(nt), counts_per_frame(elec["singularities"], nt), where="mid", color="k", lw=5,
                alpha=0.3, label="electrical reference")
    ax.step(np.arange(nt), counts_per_frame(full, nt), where="mid", color="tab:blue", lw=1.5,
            label=kind)
    ax.step(np.arange(nt), counts_per_frame(full[full["pred_r"]], nt), where="mid", ls="--", lw=1.5,
            color="tab:orange", label="classified paired (circle)")
    ax.set_xlabel("frame")
    ax.set_ylabel("singularities" + (f", summed over {m.shape[3]} z-slices" if m.ndim == 3 and len(m.shape) == 4
                                     else ""))
    ax.set_title(f"{kind} singularities per frame")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    from matplotlib.ticker import MaxNLocator

    for a_ in axes[1]:                 # frames and counts are whole numbers
        a_.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(0, max(1, int(counts_per_frame(full, nt).max(initial=0)),
                       int(counts_per_frame(elec["singularities"], nt).max(initial=0))
                       if elec is not None else 0) + 0.5)
    for ax, key, thr, lab in ((axes[1, 1], "score", params["threshold_seed"], "seed's 4-corner score"),
                              (axes[1, 2], "score_r", params["threshold_r"], "circle score")):
        if full.size == 0:   # nothing to score: say so rather than draw empty axes
            ax.set_title(lab, fontsize=10)
            ax.text(0.5, 0.5, f"no {kind} singularity in the movie:\nnothing to score", ha="center",
                    va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        vals = full[key]
        truth = full["paired"] if elec is not None else np.ones(full.size, bool)
        for sel, lb, col in ((truth, "paired (electrical within distance)" if elec is not None
                              else "all", "tab:blue"), (~truth, "unpaired", "tab:red")):
            if sel.any():
                ax.scatter(full["frame"][sel], vals[sel], s=12, c=col, alpha=0.7, label=lb)
        ax.axhline(thr, color="k", ls=":", label=f"threshold {thr:g}")
        sm = summary["classifier_seed" if key == "score" else "classifier_r"]
        pr = ""
        if "precision" in sm:
            pr = f": precision {_fmt(sm['precision'])}, recall {_fmt(sm['recall'])}"
        ax.set_title(lab + pr, fontsize=10)
        ax.set_xlabel("frame")
        ax.set_ylabel(key)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.suptitle(f"emtaichi analyse {m.source}: {m.shape} (t, x, y{', z' if m.ndim == 3 else ''}), "
                 f"radius {sc * params['radius']:.3g}, pairing distance {sc * params['pair_distance']:.3g} "
                 f"{lu}")
    return fig


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2f}"


def _bar(fig, im, ax, label: str) -> None:
    """A colour bar as tall as the map beside it (a map at equal aspect is shorter than its cell, and a
    bar of the cell's height stood far from it)."""
    cax = ax.inset_axes([1.04, 0.0, 0.05, 1.0])
    fig.colorbar(im, cax=cax, label=label)


def _activation_row(fig, axes, rec, m, ext, top, coords, lu) -> None:
    """The activation map of the beat that reached the most points, with isochrones, its conduction
    velocity and its APD (the top slice of a 3D movie)."""
    t_act = rec["analysis/activation/t_act"]
    n_act = [int(np.isfinite(t_act[k]).sum()) for k in range(t_act.shape[0])]
    b = int(np.argmax(n_act))
    ta = top(np.asarray(t_act[b], dtype=np.float64))
    speed = top(np.asarray(rec["analysis/activation/speed"][b], dtype=np.float64))
    apd = top(np.asarray(rec["analysis/activation/apd"][b], dtype=np.float64))
    level = float(rec["analysis/activation/t_act"].attrs.get("level", np.nan))
    tu, cvu = m.time_units, _text(rec["analysis/activation/speed"].attrs.get("units", ""))
    where = ", top slice" if m.ndim == 3 else ""
    ax = axes[0]
    im = ax.imshow(ta.T, origin="lower", extent=ext, cmap="viridis", aspect="equal")
    if np.isfinite(ta).sum() > 3 and np.nanmax(ta) > np.nanmin(ta):
        xs, ys = coords
        ax.contour(xs, ys, ta.T, levels=8, colors="w", linewidths=0.7)
    ax.set_title(f"activation, beat {b + 1} of {t_act.shape[0]} (upward through {level:g}){where}",
                 fontsize=10)
    _bar(fig, im, ax, f"activation time ({tu})")
    for ax, img, cmap, title, label, none in (
            (axes[1], speed, "plasma", "conduction velocity (local fit)", f"speed ({cvu})",
             "no conduction-velocity fit"),
            (axes[2], apd, "cividis", "action potential duration", f"APD ({tu})",
             "no repolarisation in the movie\nafter this beat")):
        ok = np.isfinite(img)
        ax.set_title(f"{title}, beat {b + 1}{where}", fontsize=10)
        if not ok.any():
            ax.text(0.5, 0.5, none, transform=ax.transAxes, ha="center", va="center")
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
            continue
        # from 0 (a speed, a duration) to the 98th percentile: a uniform map reads as one colour, and a
        # few fits at a collision do not set the range
        hi = float(np.percentile(img[ok], 98))
        im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, aspect="equal", vmin=0.0,
                       vmax=hi if hi > 0 else 1.0)
        _bar(fig, im, ax, label)
    for ax in axes:
        ax.set_xlabel(f"x ({lu})")
        ax.set_ylabel(f"y ({lu})")


def _rerun(a: MovieAnalysis, path: Path, name: str) -> None:
    from emtaichi.record.rerun_log import RerunRecorder

    m = a.movie
    res = a.result
    coords = {k: c for k, c in zip("xyz", m.coords)}
    rr = RerunRecorder(path, name=name, coords=coords, fields=("signal", "electrical"))
    ok = False
    try:
        for f, t in enumerate(m.times):
            fields = {"signal": m.signal[f]}
            if a.elec is not None:
                fields["electrical"] = a.elec.signal[f]
            rr.on_frame(float(t), fields)
        rr.on_analysis("mech", m.times, {"phase": res.mech["phase"], "amplitude": res.mech["amplitude"],
                                         "singularities": res.mech["singularities"],
                                         "tips": res.mech.get("tips"), "first_frame": 0,
                                         "track_of": a.tracks.get("track_of")})
        if res.elec is not None:
            rr.on_analysis("elec", m.times, {"phase": res.elec["phase"], "amplitude": res.elec["amplitude"],
                                             "singularities": res.elec["singularities"], "first_frame": 0})
        ok = True
    finally:
        rr.close(ok)


#: help of a 3D scene's ``mask`` parameter
MASK_HELP = ("a user's own tissue: FILE.npy, FILE.npz[:ARRAY] or FILE.h5:DATASET shaped (nx, ny, nz), "
             "non-zero: tissue, one connected part (empty: the whole box; docs/excitation.md)")
#: help of a 3D scene's ``fiber_field`` parameter
FIBER_FIELD_HELP = ("a user's own fibers: FILE.npy, FILE.npz[:ARRAY] or FILE.h5:DATASET of angles in radians "
                    "(within 2 pi; degrees are refused) from +x in the (x, y) plane, shaped (nx, ny, nz), or of in-plane fiber vectors, shaped "
                    "(nx, ny, nz, 2 or 3); replaces fibers (empty: fibers)")


class TissueFiles:
    """What a 3D scene's parameters with ``mask`` and ``fiber_field`` (file specs, empty: none) and
    ``nx``, ``ny``, ``nz`` read: :meth:`tissue` and :meth:`fiber_angles`; :meth:`check_tissue_files`
    reads and checks both (a scene's ``check`` calls it, before the run writes anything) and returns the
    tissue."""

    def check_tissue_files(self):
        tissue = self.tissue()
        if self.fiber_field:
            self.fiber_angles(tissue)
        return tissue

    def fiber_angles(self, tissue=None):
        """The fiber field (radians ``[x, y, z]``), or None for ``fibers``."""
        if not self.fiber_field:
            return None
        return load_fiber_field(self.fiber_field, (self.nx, self.ny, self.nz), tissue)

    def tissue(self):
        """The tissue mask (bool ``[x, y, z]``), or None for the whole box."""
        if not self.mask:
            return None
        return load_tissue(self.mask, (self.nx, self.ny, self.nz))
