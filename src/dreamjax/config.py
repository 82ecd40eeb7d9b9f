"""Frozen dataclass configs, ``a.b=v`` overrides, and saving the resolved config.

    cfg = apply_overrides(ModelTrainConfig(), ["model.variant=linear", "train.epochs=5"])

Values are parsed as JSON where possible (numbers, true/false, lists), else kept as
strings; an unknown field or a value of the wrong type is an error naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import typing


def _parse(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _coerce(value, hint, name: str):
    origin = typing.get_origin(hint)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is bool and isinstance(value, bool):
        return value
    if hint is str and isinstance(value, (str, int, float)):
        return str(value)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        inner = args[0] if args else str
        return tuple(_coerce(v, inner, name) for v in value)
    if origin is tuple and isinstance(value, str):
        return tuple(_coerce(_parse(v), typing.get_args(hint)[0], name) for v in value.split(","))
    raise ValueError(f"config field '{name}': {value!r} is not a valid {getattr(hint, '__name__', hint)}")


def replace(cfg, path: str, value, _prefix: str = ""):
    """Return ``cfg`` with the dotted field ``path`` set to ``value`` (coerced)."""
    head, _, rest = path.partition(".")
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    if head not in fields:
        raise ValueError(f"unknown config field '{_prefix}{path}' (known here: {', '.join(fields)})")
    hints = typing.get_type_hints(type(cfg))
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"config field '{head}' has no sub-fields (asked for '{path}')")
        return dataclasses.replace(cfg, **{head: replace(current, rest, value, f"{_prefix}{head}.")})
    if dataclasses.is_dataclass(current):
        raise ValueError(f"config field '{path}' is a group; set one of its fields, e.g. '{path}.<field>=...'")
    return dataclasses.replace(cfg, **{head: _coerce(value, hints[head], _prefix + path)})


def get(cfg, path: str):
    """The value of the dotted field ``path`` of ``cfg``, e.g. ``get(cfg, "rl.lr")``."""
    for head in path.split("."):
        if not dataclasses.is_dataclass(cfg) or head not in {f.name for f in dataclasses.fields(cfg)}:
            raise ValueError(f"unknown config field '{path}'")
        cfg = getattr(cfg, head)
    return cfg


def apply_overrides(cfg, overrides):
    """Apply ``["a.b=v", ...]`` overrides in order."""
    for item in overrides or ():
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like field.sub=value")
        path, _, text = item.partition("=")
        cfg = replace(cfg, path.strip(), _parse(text.strip()))
    return cfg


def seeds(text: str) -> list:
    """'0,1,2' -> [0, 1, 2] and '0:4' -> [0, 1, 2, 3, 4] (both ends included), with an
    error that names --seeds."""
    try:
        if ":" in text:
            first, last = (int(t) for t in text.split(":"))
            if last < first:
                raise ValueError
            return list(range(first, last + 1))
        return [int(t) for t in text.split(",")]
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated integers or a range first:last, e.g. 0,1,2 or 0:4; "
                         f"got {text!r}") from None


def to_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(cls, d: dict):
    """Rebuild a (nested) config dataclass from :func:`to_dict` output."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        hint, value = hints[f.name], d[f.name]
        if dataclasses.is_dataclass(hint):
            kwargs[f.name] = from_dict(hint, value)
        else:
            kwargs[f.name] = _coerce(value, hint, f.name) if value is not None else None
    return cls(**kwargs)
