"""The Python API a notebook reaches for: ``emtaichi.run(NAME, out=..., **params)`` and
``emtaichi.open(path)`` (:func:`run`, :func:`emtaichi.record.arrays.open_arrays`).

    import emtaichi
    path, summary = emtaichi.run("scroll_cube", preset="fast", quick=True, out="fields/api")
    rec = emtaichi.open(path)
    rec.fields["E_f"].shape, rec.grids["grid_mech"]["x"], rec.tables["analysis/mech/filaments"]["length"]

A run goes through the same runner as ``emtaichi run`` (the same checks before anything is written, the
same output set, lock and checkpoints); a refused parameter raises
:class:`~emtaichi.core.config.ConfigError` with the command line's one line.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["run", "RunOutput"]


class RunOutput(NamedTuple):
    """What :func:`run` returns: the record's path and the run's summary (``path, summary = ...``)."""

    path: Path
    summary: dict


def run(scene: str, out: os.PathLike | str = "fields", quick: bool = False, rerun: bool = False,
        resume: bool = False, restart: bool = False, checkpoint_every: float | None = None,
        **params: Any) -> RunOutput:
    """Run a scene and return its record's path and summary.

    Parameters
    ----------
    scene : str
        The scene's name (``emtaichi list``), e.g. ``"scroll_cube"``.
    out : path-like
        Output folder (``--out``): NAME.h5, NAME.json, NAME.png (and NAME.rrd with ``rerun``).
    quick : bool
        The scene's small preset (``--quick``).
    rerun : bool
        Write the rerun recording too (off by default here: a notebook reads the record).
    resume, restart, checkpoint_every
        As ``--resume``, ``--restart`` and ``--checkpoint-every`` (3D scenes).
    **params
        The scene's parameters (``emtaichi run NAME --help`` lists them, their units and allowed values),
        as Python values or the command line's strings: ``preset="fast"``, ``nx=40``, ``t_end=0.5``.

    Returns
    -------
    RunOutput
        ``(path, summary)``: the record ``OUT/NAME.h5`` and the summary it carries.

    Raises
    ------
    ConfigError
        A refused parameter or ``out``, before anything is written (one line, as on the command line).
    KeyboardInterrupt
        Ctrl-C (the interrupt button): the run's files are kept with ``complete=false``.
    """
    # Taichi prints a version banner on import; the run's log says the version once Taichi starts
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    from emtaichi.apps.registry import find_scene

    sc = find_scene(scene)
    res = sc.execute(Path(out), quick=quick, overrides=params, rerun=rerun, resume=resume,
                     checkpoint_every=checkpoint_every, restart=restart)
    from emtaichi.record.hdf5 import open_record

    with open_record(res.h5) as rec:
        summary, _ = rec.summary_or_file()
    return RunOutput(res.h5, summary)
