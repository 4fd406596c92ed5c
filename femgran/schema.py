"""Declarative validation of nested, frozen dataclasses from plain TOML data.

Every field of a scene dataclass carries its rule in ``dataclasses.field(metadata=...)``:
``rule(...)`` below builds that metadata. :func:`build` turns a mapping into the dataclass tree,
collecting every problem as one line that names the dotted path, the allowed range and what was
given, e.g. ``species[1].diameter: must be > 0 m, got -0.003``, and rejecting unknown keys with
the nearest valid name.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from typing import Any, Mapping

__all__ = ["SceneError", "rule", "build", "to_dict", "field_paths"]


class SceneError(ValueError):
    """Raised when scene data is invalid; ``errors`` holds one line per problem."""

    def __init__(self, errors: list[str], source: str | None = None):
        self.errors = list(errors)
        head = f"invalid scene {source}" if source else "invalid scene"
        super().__init__(head + ":\n  " + "\n  ".join(self.errors))


def rule(
    default: Any = dataclasses.MISSING,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[str, ...] | None = None,
    unit: str = "",
    doc: str = "",
    factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with its validation rule.

    Args:
        default: default value (omit for a required field).
        gt: strict lower bound.
        ge: inclusive lower bound.
        lt: strict upper bound.
        le: inclusive upper bound.
        choices: allowed strings.
        unit: SI unit shown in messages (``"m"``, ``"kg/m^3"``, ``"deg"``, ...).
        doc: one-line meaning, shown by ``femgran show``.
        factory: default factory for mutable or dataclass defaults.
    """
    meta = dict(gt=gt, ge=ge, lt=lt, le=le, choices=choices, unit=unit, doc=doc)
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _unit(meta: Mapping[str, Any]) -> str:
    return f" {meta['unit']}" if meta.get("unit") else ""


def _range_text(meta: Mapping[str, Any]) -> str:
    lo = f"> {meta['gt']:g}" if meta.get("gt") is not None else None
    lo = f">= {meta['ge']:g}" if meta.get("ge") is not None else lo
    hi = f"< {meta['lt']:g}" if meta.get("lt") is not None else None
    hi = f"<= {meta['le']:g}" if meta.get("le") is not None else hi
    parts = [p for p in (lo, hi) if p]
    return " and ".join(parts) + _unit(meta) if parts else ""


def _check_number(path: str, value: float, meta: Mapping[str, Any], errors: list[str]) -> None:
    if not math.isfinite(value):
        errors.append(f"{path}: must be a finite number, got {value!r}")
        return
    bad = (
        (meta.get("gt") is not None and not value > meta["gt"])
        or (meta.get("ge") is not None and not value >= meta["ge"])
        or (meta.get("lt") is not None and not value < meta["lt"])
        or (meta.get("le") is not None and not value <= meta["le"])
    )
    if bad:
        errors.append(f"{path}: must be {_range_text(meta)}, got {value:g}")


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _convert(path: str, tp: Any, value: Any, meta: Mapping[str, Any], errors: list[str]) -> Any:
    tp, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        errors.append(f"{path}: a value is required")
        return None
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            errors.append(f"{path}: must be a table, got {value!r}")
            return None
        return build(tp, value, path, errors)
    origin = typing.get_origin(tp)
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            errors.append(f"{path}: must be a list, got {value!r}")
            return ()
        return tuple(
            _convert(f"{path}[{i}]", item_tp, v, meta, errors) for i, v in enumerate(value)
        )
    if origin is dict:
        if not isinstance(value, Mapping):
            errors.append(f"{path}: must be a table, got {value!r}")
            return {}
        return {str(k): v for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{path}: must be true or false, got {value!r}")
        return value
    if tp in (float, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            errors.append(f"{path}: must be a number{_unit(meta)}, got {value!r}")
            return value
        if tp is int and not float(value).is_integer():
            errors.append(f"{path}: must be an integer, got {value!r}")
            return value
        _check_number(path, float(value), meta, errors)
        return tp(value)
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{path}: must be a string, got {value!r}")
            return value
        choices = meta.get("choices")
        if choices and value not in choices:
            near = difflib.get_close_matches(value, choices, n=1)
            hint = f", did you mean {near[0]!r}?" if near else ""
            errors.append(f"{path}: must be one of {', '.join(choices)}; got {value!r}{hint}")
        return value
    return value


def build(cls: type, data: Mapping[str, Any], path: str = "", errors: list[str] | None = None):
    """Build dataclass ``cls`` from ``data``, raising :class:`SceneError` listing all problems.

    When ``errors`` is given, problems are appended to it instead and nothing is raised.
    """
    own = errors is None
    errors = [] if errors is None else errors
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    for key in data:
        if key not in fields:
            near = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f", did you mean {near[0]}?" if near else f"; valid keys: {', '.join(fields)}"
            errors.append(f"{prefix}{key}: unknown key{hint}")
    kwargs = {}
    for name, f in fields.items():
        fpath = f"{prefix}{name}"
        if name in data:
            kwargs[name] = _convert(fpath, hints[name], data[name], f.metadata, errors)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            tp, optional = _strip_optional(hints[name])
            if optional:
                kwargs[name] = None
            else:
                errors.append(f"{fpath}: required{_describe_expected(tp, f.metadata)}")
    if own and errors:
        raise SceneError(errors)
    try:
        return cls(**kwargs)
    except TypeError:
        if errors:  # a required value is missing or malformed, and already reported
            return None
        raise


def _describe_expected(tp: Any, meta: Mapping[str, Any]) -> str:
    if tp in (float, int):
        rng = _range_text(meta)
        return f" (a number {rng})" if rng else " (a number)"
    if tp is str and meta.get("choices"):
        return f" (one of {', '.join(meta['choices'])})"
    return ""


def to_dict(obj: Any) -> Any:
    """The plain-data (TOML/JSON-ready) form of a dataclass tree; ``None`` values are dropped."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            v = to_dict(getattr(obj, f.name))
            if v is not None:
                out[f.name] = v
        return out
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def field_paths(cls: type, prefix: str = "") -> list[tuple[str, Any, Mapping[str, Any]]]:
    """Every leaf path of ``cls`` with its type and rule metadata (for documentation)."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, _ = _strip_optional(hints[f.name])
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            out.extend(field_paths(tp, path + "."))
        elif typing.get_origin(tp) is tuple:
            item = typing.get_args(tp)[0]
            if dataclasses.is_dataclass(item):
                out.extend(field_paths(item, path + "[i]."))
        else:
            out.append((path, tp, f.metadata))
    return out
