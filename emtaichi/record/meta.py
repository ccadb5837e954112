"""A run's JSON summary file (``NAME.json``): numpy values converted, NaN and inf written as null, the
file replaced atomically."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from emtaichi.core.config import Config

__all__ = ["write_json", "json_text"]


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Config):
        return obj.to_dict()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_json(obj: Any) -> Any:
    """Replace NaN/inf (not valid JSON) by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def json_text(data: Mapping[str, Any], indent: int | None = 2) -> str:
    """``data`` as JSON text (numpy values converted, NaN/inf as null): the text of ``NAME.json`` and of
    the record's own copy (:meth:`emtaichi.record.hdf5.RecordWriter.set_summary`)."""
    return json.dumps(_finite_json(json.loads(json.dumps(data, default=_json_default))),
                      indent=indent, sort_keys=False)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON (numpy values converted, NaN/inf as null), atomically."""
    text = json_text(data)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)
