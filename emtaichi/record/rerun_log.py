"""Streaming rerun recording of a running scene (``NAME.rrd``), for review while it runs and after.

The :class:`RerunRecorder` is an :class:`emtaichi.record.observer.Observer`: the runner creates one for every
scene (unless ``--no-rerun``) and shows it each frame, each finished analysis window and each scalar
result. It writes to a file sink only (no viewer is started), opened at the first thing it logs (a run
refused before its first frame leaves no file); open it with ``rerun fields/NAME.rrd``.

Entity paths (all on the ``sim_time`` timeline, seconds, or periods T for the dimensionless 2D scenes,
and on the ``frame`` sequence timeline):

- ``/fields/NAME``: the frame's fields among ``Ta``, ``strain``, ``U``, ``v``, ``E_f`` (the ``fields``
  argument), colour-mapped image (``viridis``, JPEG-compressed; the colour range is the field's running
  min/max so frames stay comparable). The
  image's columns are x, its rows y with y increasing upwards; a 3D field ``[x, y, z]`` is shown by its
  top layer (``z = -1``).
- ``/fields/NAME/profile`` and ``/fields/NAME/probe/K``: a 1D field ``[x]`` as a bar chart of the field
  along x per frame, and its value at the probe points (a quarter, half and three quarters of the
  length) as time series.
- ``/results/KEY``: scalar results of the scene (``ctx.result``) as series on ``sim_time`` (end-of-run
  results: a point at the last time) or, for scenes made of separate runs (``msm_bar``,
  ``msm_viscoelastic``), on the ``run`` sequence timeline.
- ``/analysis/KIND/phase``: phase map (``twilight``, cyclic, -pi..pi), ``KIND`` is ``mech`` or ``elec``.
- ``/analysis/KIND/amplitude``: amplitude normalised to [0, 1] per frame (``magma``).
- ``/analysis/KIND/singularities``: points in the image's pixel coordinates, coloured by class and
  charge (see :data:`CLASS_COLORS`), labelled ``+1 paired`` etc.
- ``/analysis/KIND/tips``: contour-intersection tips (points, smaller, white/black by charge).
- ``/analysis/KIND/count``: number of singularities in the frame (scalar).

Analysis entities are logged when an analysis window is complete: either when the scene hands one to
the runner (``ctx.analysis(kind, times, phase=..., amplitude=..., singularities=..., tips=...)``) or,
from the runner's streamed analysis (``ctx.stream_analysis``, written into the record as well), so a long
run can be reviewed while it runs. :meth:`RerunRecorder.stream_analysis` does the same for a recorder
used on its own, outside the runner.

The recording is flushed every ``flush_every_s`` seconds of wall time and closed (flushed and
disconnected) by :meth:`close`, which the runner calls on normal exit, after an exception and after
SIGINT/SIGTERM (the runner turns SIGTERM into an exception); an ``atexit`` hook closes a recorder that
was never closed.
"""
from __future__ import annotations

import atexit
import logging
import time
import weakref
from pathlib import Path
from typing import Any, Mapping

import numpy as np

log = logging.getLogger(__name__)

from emtaichi.analysis.filaments import table_lines
from emtaichi.record.observer import Observer, StreamedAnalysis

__all__ = ["RerunRecorder", "CLASS_COLORS", "DEFAULT_FIELDS", "colormap_image", "read_rrd_summary"]

#: Fields logged as images by default (others only with ``fields="all"`` or by name).
DEFAULT_FIELDS = ("Ta", "strain", "U", "v", "E_f")

#: RGB colour of a singularity point by (class, charge): class "paired"/"unpaired" from the classifier
#: column ``pred_r`` (or ``paired`` ground truth when no prediction), "unclassified" otherwise.
CLASS_COLORS = {
    ("paired", 1): (40, 110, 255), ("paired", -1): (0, 210, 255),
    ("unpaired", 1): (255, 40, 40), ("unpaired", -1): (255, 170, 0),
    ("unclassified", 1): (255, 255, 255), ("unclassified", -1): (20, 20, 20),
}

_LUT_CACHE: dict[str, np.ndarray] = {}


def _lut(name: str) -> np.ndarray:
    if name not in _LUT_CACHE:
        import matplotlib

        cmap = matplotlib.colormaps[name]
        _LUT_CACHE[name] = (cmap(np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    return _LUT_CACHE[name]


def colormap_image(arr2d: np.ndarray, vmin: float, vmax: float, cmap: str = "viridis") -> np.ndarray:
    """``arr[x, y]`` -> RGB uint8 image ``[row, col, 3]`` with columns x and rows y (y up)."""
    a = np.asarray(arr2d, dtype=np.float64)
    span = vmax - vmin if vmax > vmin else 1.0
    idx = np.clip(((a - vmin) / span * 255.0), 0, 255)
    idx = np.nan_to_num(idx, nan=0.0).astype(np.uint8)
    return _lut(cmap)[idx.T[::-1]]


def _classes(table) -> list[str]:
    names = table.dtype.names or ()
    if "pred_r" in names:
        return ["paired" if p else "unpaired" for p in table["pred_r"]]
    if "paired" in names:
        return ["paired" if p else "unpaired" for p in table["paired"]]
    return ["unclassified"] * table.size


class RerunRecorder(Observer):
    """Observer streaming a scene to ``path`` (a ``.rrd`` file).

    Parameters
    ----------
    path : path-like
        Output ``.rrd`` file (replaced if it exists).
    name : str
        Application id of the recording (the scene name).
    every : int
        Log every ``every``-th frame's fields (the analysis of every frame is logged).
    coords : callable or mapping, optional
        ``{"x": xs, "y": ys}`` or a callable returning it (evaluated at the first frame), used to place
        singularity points on the images; default: indices.
    flush_every_s : float
        Wall-clock seconds between flushes.
    fields : tuple of str or "all"
        Which fields of a frame are logged as images (default :data:`DEFAULT_FIELDS`: the tension,
        voltage and analysed strain; the rest of the record stays in the HDF5 file).
    jpeg_quality : int or None
        Store the colour-mapped images JPEG-compressed at this quality (about 10x smaller files for
        320 x 320 maps); None stores raw RGB.
    prepare : callable, optional
        Called once before the file is created (the runner creates its staging folder there).
    """

    def __init__(self, path, name: str = "emtaichi", every: int = 1, coords=None,
                 flush_every_s: float = 2.0, fields=None, jpeg_quality: int | None = 90,
                 prepare=None) -> None:
        import rerun as rr

        if int(every) < 1:
            raise ValueError(f"every must be an integer >= 1, got {every}")
        self._rr = rr
        self.path = Path(path)
        self.every = int(every)
        self.flush_every_s = float(flush_every_s)
        self._coords_src = coords
        self.fields = DEFAULT_FIELDS if fields is None else fields
        self.jpeg_quality = jpeg_quality
        self._coords = None
        self._name = name
        self._prepare = prepare
        self._stream = None          # opened at the first log call
        self._closed = False
        self._n = 0                  # frames seen
        self._times: list[float] = []
        self._ranges: dict[str, tuple[float, float]] = {}
        self._last_flush = time.monotonic()
        self._streams: dict[str, StreamedAnalysis] = {}
        self._last_t = 0.0
        self.frames_logged = 0
        self.analysis_frames_logged: dict[str, int] = {}
        ref = weakref.ref(self)
        self._atexit = lambda: (ref() is not None and ref().close(False))
        atexit.register(self._atexit)

    @classmethod
    def for_context(cls, ctx) -> "RerunRecorder":
        """The recorder the runner attaches to a scene: ``ctx.rrd_path``, grid from the record."""
        return cls(ctx.rrd_path, name=ctx.scene.name, coords=ctx.grid, prepare=ctx.stage)

    @property
    def stream(self):
        """The rerun recording stream; the file is created on first use."""
        if self._stream is None:
            if self._prepare is not None:
                self._prepare()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = self._rr.RecordingStream(self._name)
            self._stream.save(str(self.path))
        return self._stream

    def resume(self, frames: int, times) -> None:
        """Continue a stopped run (``--resume``): frame numbers go on from ``frames`` (the stopped
        run's recording is kept beside this one as ``NAME.segK.rrd``)."""
        self._n = int(frames)
        self._times = [float(t) for t in times]
        self._last_t = self._times[-1] if self._times else 0.0

    # -- helpers ------------------------------------------------------------------------------------
    def _grid(self):
        if self._coords is None and self._coords_src is not None:
            c = self._coords_src() if callable(self._coords_src) else self._coords_src
            if c is not None and "x" in c and "y" in c:
                self._coords = {k: np.asarray(v, dtype=np.float64) for k, v in c.items()}
        return self._coords

    def _set_time(self, frame: int, t: float) -> None:
        self.stream.set_time("frame", sequence=int(frame))
        self.stream.set_time("sim_time", duration=float(t))

    def _pixels(self, x, y, nx, ny, coords=None):
        g = self._grid() if coords is None else {"x": np.asarray(coords[0], float), "y": np.asarray(coords[1], float)}
        if g is None or g["x"].size != nx or g["y"].size != ny:
            xs, ys = np.arange(nx, dtype=float), np.arange(ny, dtype=float)
        else:
            xs, ys = g["x"], g["y"]
        col = np.interp(x, xs, np.arange(nx)) + 0.5
        row = (ny - 1 - np.interp(y, ys, np.arange(ny))) + 0.5
        return np.stack([col, row], axis=-1)

    def _image(self, rgb: np.ndarray):
        img = self._rr.Image(rgb)
        if self.jpeg_quality is not None and min(rgb.shape[:2]) >= 16:
            img = img.compress(jpeg_quality=int(self.jpeg_quality))
        return img

    def _maybe_flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_flush >= self.flush_every_s:
            self.stream.flush(timeout_sec=10.0)
            self._last_flush = now

    @staticmethod
    def _plane(a: np.ndarray) -> np.ndarray | None:
        a = np.asarray(a)
        if a.ndim == 2:
            return a
        if a.ndim == 3:
            return a[..., -1]
        return None

    # -- observer protocol ----------------------------------------------------------------------------
    def on_frame(self, t: float, fields: Mapping[str, np.ndarray]) -> None:
        if self._closed:
            return
        frame = self._n
        self._n += 1
        self._times.append(float(t))
        self._last_t = float(t)
        if frame % self.every == 0:
            self._set_time(frame, t)
            for name, arr in fields.items():
                if self.fields != "all" and name not in self.fields:
                    continue
                arr = np.asarray(arr)
                if arr.ndim == 1:
                    self._log_profile(name, arr)
                    continue
                plane = self._plane(arr)
                if plane is None:
                    continue
                lo, hi = float(np.nanmin(plane)), float(np.nanmax(plane))
                if name in self._ranges:
                    lo, hi = min(lo, self._ranges[name][0]), max(hi, self._ranges[name][1])
                self._ranges[name] = (lo, hi)
                self.stream.log(f"fields/{name}", self._image(colormap_image(plane, lo, hi, "viridis")))
            self.frames_logged += 1
        for st in self._streams.values():
            st.push(t, fields)
        self._maybe_flush()

    def _log_profile(self, name: str, arr: np.ndarray) -> None:
        """A 1D field: the profile along x (bar chart) and the probe points as time series."""
        rr = self._rr
        self.stream.log(f"fields/{name}/profile", rr.BarChart(arr.astype(np.float64)))
        n = arr.size
        for k, frac in enumerate((0.25, 0.5, 0.75)):
            i = min(n - 1, int(round(frac * (n - 1))))
            self.stream.log(f"fields/{name}/probe/{k}", rr.Scalars(float(arr[i])))

    def on_results(self, t: float | None, values: Mapping[str, float], step: int | None = None) -> None:
        """Scalar results as series under ``/results/KEY``: on ``sim_time`` (end-of-run results at the
        last time), or on the ``run`` sequence timeline for a scene made of separate runs."""
        if self._closed:
            return
        rr = self._rr
        if step is not None:
            self.stream.reset_time()
            self.stream.set_time("run", sequence=int(step))
        else:
            tt = self._last_t if t is None else float(t)
            self.stream.set_time("sim_time", duration=tt)
            if self._times:
                self.stream.set_time("frame", sequence=self._frame_of(tt))
        for key, v in values.items():
            try:
                x = float(v)
            except (TypeError, ValueError):
                continue
            if np.isfinite(x):
                self.stream.log(f"results/{key}", rr.Scalars(x))
        self._maybe_flush()

    def on_analysis(self, kind: str, times: np.ndarray, data: Mapping[str, Any]) -> None:
        """Log a finished analysis window.

        ``data`` may hold ``phase`` and ``amplitude`` (``[t, x, y]``, or ``[t, x, y, z]``: top layer
        shown), ``singularities`` and ``tips`` (tables with ``frame`` counted from the start of
        ``times``, i.e. row ``frame`` belongs to ``times[frame]``), ``filaments`` (a 3D filament table
        as :func:`emtaichi.analysis.filaments.filaments_table` writes, logged as line strips under
        ``filaments/KIND``), ``track_of`` (the track of every singularity row,
        :func:`emtaichi.analysis.tracks.track_points`: each frame shows every live track's path so far
        as a line strip under ``analysis/KIND/tracks``), ``filament_track_of`` (the track of every row
        of ``filaments``, :func:`emtaichi.analysis.tracks.track_filaments`: each frame shows the path of
        every live filament track's centroid so far as a 3D line strip under ``filaments/KIND_tracks``),
        ``coords`` (the ``(x, y)`` node coordinates of the images, when they are not the record's grid:
        a surface of the mechanics lattice), and ``first_frame`` (index of ``times[0]`` in the whole run,
        default: looked up from the frame times seen so far).
        """
        if self._closed:
            return
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        first = data.get("first_frame")
        if first is None:
            first = self._frame_of(times[0]) if times.size else 0
        phase, amp = data.get("phase"), data.get("amplitude")
        sings, tips = data.get("singularities"), data.get("tips")
        fils = data.get("filaments")
        track_of = data.get("track_of")
        coords = data.get("coords")
        paths = None
        if fils is not None and data.get("filament_track_of") is not None:
            paths = _centroid_paths(fils, np.asarray(data["filament_track_of"]))
        shape = None
        for a in (phase, amp):
            if a is not None:
                shape = np.shape(a)[1:3]
        if shape is None:
            g = self._grid()
            shape = (g["x"].size, g["y"].size) if g is not None else (1, 1)
        rr = self._rr
        for k, t in enumerate(times):
            self._set_time(first + k, t)
            if phase is not None:
                self.stream.log(f"analysis/{kind}/phase",
                                self._image(colormap_image(self._plane(phase[k]), -np.pi, np.pi, "twilight")))
            if amp is not None:
                a = self._plane(amp[k])
                mx = float(np.nanmax(a)) if a.size else 1.0
                self.stream.log(f"analysis/{kind}/amplitude",
                                self._image(colormap_image(a, 0.0, mx if mx > 0 else 1.0, "magma")))
            for table, ent, radius in ((sings, "singularities", 3.0), (tips, "tips", 1.5)):
                if table is None:
                    continue
                rows = table[table["frame"] == k]
                if "z" in (rows.dtype.names or ()) and rows.size:
                    rows = rows[rows["z"] == rows["z"].max()]
                pos = self._pixels(rows["x"], rows["y"], *shape, coords) if rows.size else np.zeros((0, 2))
                if ent == "singularities":
                    cls = _classes(rows)
                    colors = [CLASS_COLORS[(c, int(q))] for c, q in zip(cls, rows["charge"])]
                    labels = [f"{int(q):+d} {c}" for c, q in zip(cls, rows["charge"])]
                    self.stream.log(f"analysis/{kind}/count", rr.Scalars(float(rows.size)))
                else:
                    colors = [CLASS_COLORS[("unclassified", int(q))] for q in rows["charge"]]
                    labels = [f"{int(q):+d} tip" for q in rows["charge"]]
                self.stream.log(f"analysis/{kind}/{ent}",
                                rr.Points2D(pos, radii=radius, colors=colors, labels=labels))
            if fils is not None:
                self._log_filaments(kind, fils[fils["frame"] == k])
            if paths is not None:
                self._log_filament_tracks(kind, paths, k)
            if track_of is not None and sings is not None:
                self._log_tracks(kind, sings, np.asarray(track_of), k, shape, coords)
        self.analysis_frames_logged[kind] = self.analysis_frames_logged.get(kind, 0) + times.size
        self._maybe_flush(force=True)

    def _log_tracks(self, kind: str, sings, track_of, k: int, shape, coords=None) -> None:
        """Every track alive in frame ``k``: its path over the frames up to ``k``, coloured by its charge
        (paired and unpaired as the singularities' classes, by the class it has in frame ``k``)."""
        from emtaichi.analysis.tracks import track_paths

        alive = set(np.unique(track_of[sings["frame"] == k]).tolist())
        strips, colors = [], []
        for tid, rows in track_paths(sings, track_of, upto=k):
            if tid not in alive:
                continue
            now = sings[rows[-1:]]
            strips.append(self._pixels(sings["x"][rows], sings["y"][rows], *shape, coords))
            colors.append(CLASS_COLORS[(_classes(now)[0], int(now["charge"][0]))])
        self.stream.log(f"analysis/{kind}/tracks", self._rr.LineStrips2D(strips, colors=colors, radii=0.6))

    def _log_filament_tracks(self, kind: str, paths, k: int) -> None:
        """Every filament track alive in frame ``k``: its centroid's path over the frames up to ``k``, in
        millimetres (electrical grey, mechanical red)."""
        strips = [pts[frames <= k] * 1e3 for frames, pts in paths.values() if k in frames and (frames <= k).sum() > 1]
        color = (170, 170, 170) if kind == "elec" else (230, 40, 40)
        self.stream.log(f"filaments/{kind}_tracks", self._rr.LineStrips3D(strips, colors=[color] * len(strips),
                                                                         radii=0.02))

    def _log_filaments(self, kind: str, rows) -> None:
        """3D filaments of one frame (a table with ``filament``, ``point``, ``x, y, z`` in metres and,
        for mechanical ones, ``paired``) as line strips in millimetres: electrical white, mechanical
        red when paired and orange when not."""
        strips, colors = [], []
        for pts, r in table_lines(rows):
            strips.append(pts * 1e3)
            if kind == "elec":
                colors.append((235, 235, 235))
            else:
                paired = "paired" in (rows.dtype.names or ()) and bool(r["paired"])
                colors.append((230, 40, 40) if paired else (255, 160, 0))
        self.stream.log(f"filaments/{kind}", self._rr.LineStrips3D(strips, colors=colors,
                                                                  radii=0.04 if kind == "elec" else 0.03))

    def _frame_of(self, t: float) -> int:
        if not self._times:
            return 0
        return int(np.argmin(np.abs(np.asarray(self._times) - t)))

    # -- streamed analysis when used on its own ------------------------------------------------------
    def stream_analysis(self, kind: str, field: str, window: int, hop: int | None = None,
                        floor: float | None = None) -> None:
        """Analyse ``field`` window by window as frames arrive and log phase, amplitude and
        singularities of each window as soon as it is complete (and the tail at :meth:`close`).

        For a recorder used outside the runner; in a scene use ``ctx.stream_analysis``, which also
        writes the windows into the record.
        """
        self._streams[kind] = StreamedAnalysis(kind, field, window, hop, floor, self._grid,
                                               lambda k, times, data: self.on_analysis(k, times, data))

    # -- end ----------------------------------------------------------------------------------------
    def close(self, ok: bool = True) -> None:
        """Finish streamed analysis (when the run ended cleanly), flush and close the file; idempotent."""
        if self._closed:
            return
        try:
            if ok:
                for st in self._streams.values():
                    st.finish()
            if not ok and self._stream is not None:
                log.info("rerun recording %s closed after an interrupted run", self.path)
        finally:
            self._closed = True
            try:
                if self._stream is not None:
                    self._stream.flush(timeout_sec=30.0)
            finally:
                if self._stream is not None:
                    self._stream.disconnect()
                try:
                    atexit.unregister(self._atexit)
                except Exception:  # pragma: no cover
                    pass


def _centroid_paths(fils, track_of) -> dict:
    """Per filament track, its frames (sorted) and its centroid in each, from a filament table's rows
    and the track of each row: ``{track: (frames (n,), points (n, 3))}``."""
    out = {}
    if not len(fils):
        return out
    xyz = np.stack([fils["x"], fils["y"], fils["z"]], axis=-1).astype(np.float64)
    key = np.stack([track_of, fils["frame"]], axis=-1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv)
    cen = np.stack([np.bincount(inv, xyz[:, d]) / cnt for d in range(3)], axis=-1)
    for tid in np.unique(uniq[:, 0]):
        sel = uniq[:, 0] == tid
        order = np.argsort(uniq[sel, 1])
        out[int(tid)] = (uniq[sel, 1][order], cen[sel][order])
    return out


def read_rrd_summary(path) -> dict[str, dict[str, Any]]:
    """Entity path -> {"rows": n, "frames": sorted distinct ``frame`` values} of a ``.rrd`` file, read
    with rerun's own reader (``rerun.chunk.RrdReader``)."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        ent = str(chunk.entity_path)
        e = out.setdefault(ent, {"rows": 0, "frames": set(), "sim_time": set()})
        e["rows"] += chunk.num_rows
        if "frame" in chunk.timeline_names:
            rb = chunk.to_record_batch()
            e["frames"].update(int(v) for v in rb.column("frame").to_pylist())
            if "sim_time" in chunk.timeline_names:
                e["sim_time"].update(rb.column("sim_time").to_pylist())
    for e in out.values():
        e["frames"] = sorted(e["frames"])
        e["sim_time"] = sorted(e["sim_time"])
    return out
