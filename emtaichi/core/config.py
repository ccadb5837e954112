"""Frozen, validated parameter dataclasses.

Every parameter set in emtaichi is a frozen dataclass deriving from :class:`Config`, whose fields are
declared with :func:`param`. Validation runs in ``__post_init__``, before any kernel is built, and a bad
value is refused with one line that names the parameter, the value given and what is allowed::

    >>> @dataclass(frozen=True)
    ... class P(Config):
    ...     cells: int = param(320, "cells per side", ge=8)
    >>> P(cells=3)
    Traceback (most recent call last):
    ConfigError: cells must be an integer >= 8, got 3

Strings from the command line (``--set cells=64``) are parsed with :meth:`Config.from_overrides`.

Presets: a parameter class may name bundles of values in ``PRESETS`` and declare a ``preset`` field
choosing one. :meth:`Config.from_overrides` (the command line, scenes, sweeps) applies the chosen bundle
between the defaults and the explicit values, so ``--set preset=seed --set dt=1e-4`` is the seed preset
with one knob changed. The field defaults must equal the default preset's values (checked by
:meth:`Config.check_presets`), so a class built directly holds what the default preset means.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

__all__ = ["Config", "ConfigError", "param", "dataclass"]


class ConfigError(ValueError):
    """A parameter value was refused; the message is one line naming parameter, value and rule."""


def param(
    default: Any,
    help: str = "",
    *,
    unit: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
    check: Callable[[Any], str | None] | None = None,
    allowed: str = "",
) -> Any:
    """Declare a validated dataclass field.

    Parameters
    ----------
    default : object
        Default value (its type must match the annotation).
    help : str
        One-line description shown by ``--help``.
    unit : str
        SI unit of the value (``"m"``, ``"s"``, ``"Pa"``, ``"1"`` for dimensionless); shown by ``--help``.
    ge, gt, le, lt : float, optional
        Inclusive / exclusive bounds for numbers.
    choices : sequence, optional
        The allowed values (strings, usually).
    check : callable, optional
        ``check(value) -> None | str``; a returned string is the reason the value is refused.
    allowed : str
        Human description of what ``check`` allows, for ``--help`` and error messages.
    """
    meta = dict(help=help, unit=unit, ge=ge, gt=gt, le=le, lt=lt,
                choices=tuple(choices) if choices is not None else None, check=check, allowed=allowed)
    if isinstance(default, (list, dict, set)):
        raise TypeError("param defaults must be immutable (use a tuple)")
    return field(default=default, metadata={"emtaichi": meta})


def _type_of(cls: type, f: dataclasses.Field) -> Any:
    hints = typing.get_type_hints(cls)
    return hints[f.name]


def _type_name(tp: Any) -> str:
    if tp is bool:
        return "a boolean (true/false)"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    origin = typing.get_origin(tp)
    if origin is tuple:
        return "a comma-separated list"
    return getattr(tp, "__name__", str(tp))


def _rule(meta: Mapping[str, Any], tp: Any) -> str:
    """Human text of what a field allows, e.g. 'an integer >= 8'."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) if not isinstance(c, str) else c for c in meta["choices"])
    parts = [_type_name(tp)]
    bounds = []
    for key, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if meta.get(key) is not None:
            v = meta[key]
            # integers in full (<= 10000000, not 1e+07)
            bounds.append(f"{sym} {int(v)}" if tp is int and float(v).is_integer() else f"{sym} {v:g}")
    if bounds:
        parts.append(" and ".join(bounds))
    if tp is float:
        parts.append("(finite)")
    if meta.get("allowed"):
        parts = [meta["allowed"]]
    return " ".join(parts)


def _parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError(text)


def _parse(tp: Any, text: str) -> Any:
    """Parse a command-line string into the field's type (raises ValueError)."""
    if tp is bool:
        return _parse_bool(text)
    if tp is int:
        value = float(text)
        if not value.is_integer():
            raise ValueError(text)
        return int(value)
    if tp is float:
        return float(text)
    if tp is str:
        return text
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        item = args[0] if args else str
        if text.strip() == "":
            return ()
        return tuple(_parse(item, s.strip()) for s in text.split(","))
    raise ValueError(text)


@dataclass(frozen=True)
class Config:
    """Base class of all parameter sets: validation, parsing, serialisation.

    Subclasses are ``@dataclass(frozen=True)`` with fields declared by :func:`param`, and may override
    :meth:`check` for rules that involve several fields (raise :class:`ConfigError` there).
    """

    #: named bundles of values the ``preset`` field chooses: ``{name: {field: value}}``
    PRESETS: typing.ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            meta = f.metadata.get("emtaichi")
            if meta is None:
                continue
            self._validate_field(f, meta, getattr(self, f.name))
        self.check()

    # -- validation -------------------------------------------------------------------------------
    def _validate_field(self, f: dataclasses.Field, meta: Mapping[str, Any], value: Any) -> None:
        tp = _type_of(type(self), f)
        name = f.name
        rule = _rule(meta, tp)

        def fail() -> None:
            raise ConfigError(f"{name} must be {rule}, got {value!r}")

        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                fail()
            if not math.isfinite(value):
                fail()
            object.__setattr__(self, name, float(value))
            value = float(value)
        elif tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and math.isfinite(value) and value.is_integer():
                    value = int(value)
                    object.__setattr__(self, name, value)
                else:
                    fail()
        elif tp is bool:
            if not isinstance(value, bool):
                fail()
        elif tp is str:
            if not isinstance(value, str):
                fail()
        elif typing.get_origin(tp) is tuple:
            if isinstance(value, list):
                value = tuple(value)
                object.__setattr__(self, name, value)
            if not isinstance(value, tuple):
                fail()
            for item in value:
                if isinstance(item, float) and not math.isfinite(item):
                    fail()
        if meta.get("choices") is not None and value not in meta["choices"]:
            fail()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if meta.get("ge") is not None and not value >= meta["ge"]:
                fail()
            if meta.get("gt") is not None and not value > meta["gt"]:
                fail()
            if meta.get("le") is not None and not value <= meta["le"]:
                fail()
            if meta.get("lt") is not None and not value < meta["lt"]:
                fail()
        if meta.get("check") is not None:
            reason = meta["check"](value)
            if reason:
                # a reason that is itself a full "NAME must be ..." line would say the rule twice
                # (and may offer values this parameter does not allow): the rule alone is the message
                if str(reason).startswith(f"{name} must be"):
                    raise ConfigError(f"{name} must be {rule}, got {value!r}")
                raise ConfigError(f"{name} must be {rule}, got {value!r} ({reason})")

    def check(self) -> None:
        """Cross-field validation hook; raise :class:`ConfigError` with a one-line message."""

    # -- construction -----------------------------------------------------------------------------
    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls) if "emtaichi" in f.metadata]

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, Any], base: "Config | None" = None) -> "Config":
        """Build a validated instance from ``{name: value}``, values given as strings or as Python values.

        Unknown names are refused with the list of allowed ones; strings are parsed by field type.
        """
        fields = {f.name: f for f in dataclasses.fields(cls) if "emtaichi" in f.metadata}
        values = {}
        for key, raw in overrides.items():
            if key not in fields:
                raise ConfigError(
                    f"unknown parameter {key!r}; allowed: {', '.join(sorted(fields))}")
            f = fields[key]
            tp = _type_of(cls, f)
            if isinstance(raw, str) and tp is not str:
                try:
                    raw = _parse(tp, raw)
                except ValueError:
                    raise ConfigError(
                        f"{key} must be {_rule(f.metadata['emtaichi'], tp)}, got {raw!r}") from None
            values[key] = raw
        if base is not None:
            return base.replace(**values)
        if cls.PRESETS and "preset" in fields:
            name = values.get("preset", fields["preset"].default)
            if name in cls.PRESETS:           # an unknown name is refused by the field's own check
                values = {**cls.PRESETS[name], **values}
        return cls(**values)

    @classmethod
    def check_presets(cls) -> None:
        """Refuse (``TypeError``, a programming error) presets that name unknown fields, hold invalid
        values, or a default preset that differs from the field defaults."""
        if not cls.PRESETS:
            return
        fields = {f.name: f for f in dataclasses.fields(cls) if "emtaichi" in f.metadata}
        if "preset" not in fields:
            raise TypeError(f"{cls.__name__} has PRESETS but no preset field")
        for name, values in cls.PRESETS.items():
            bad = sorted(set(values) - set(fields))
            if bad:
                raise TypeError(f"{cls.__name__} preset {name!r} names unknown fields {bad}")
            try:
                cls.from_overrides({"preset": name})
            except ConfigError as exc:
                raise TypeError(f"{cls.__name__} preset {name!r} is invalid: {exc}") from None
        default = fields["preset"].default
        diff = {k: v for k, v in cls.PRESETS[default].items() if fields[k].default != v}
        if diff:
            raise TypeError(f"{cls.__name__}: the default preset {default!r} differs from the field "
                            f"defaults in {sorted(diff)}")

    def replace(self, **changes: Any) -> "Config":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # -- serialisation ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = {}
        for name in self.field_names():
            v = getattr(self, name)
            out[name] = list(v) if isinstance(v, tuple) else v
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def describe(cls) -> list[tuple[str, str, str, str, str]]:
        """Rows ``(name, default, unit, allowed, help)`` for ``--help``."""
        rows = []
        for f in dataclasses.fields(cls):
            meta = f.metadata.get("emtaichi")
            if meta is None:
                continue
            tp = _type_of(cls, f)
            default = f.default
            if isinstance(default, tuple):
                default = ",".join(str(d) for d in default)
            rows.append((f.name, str(default), meta["unit"] or "-", _rule(meta, tp), meta["help"]))
        return rows
