"""Study configurations as TOML files, read into the same frozen dataclasses.

:func:`load` reads a TOML file into a config class: nested dataclasses are tables
(``[mpc]``, ``[base.mpc]``), tuples of dataclasses arrays of tables (``[[levels]]``),
tuples arrays. Every key must be a field: an unknown key is an error naming it and the
known ones, and the dataclass's own validation runs on construction. :func:`dumps`
writes a config back; every study writes its effective config as ``config.toml`` beside
its results, so ``--config that/config.toml`` reruns it. TOML has no null: a field that
may be None is written as the string ``"none"`` and read back as None.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

NONE = "none"


class ConfigError(ValueError):
    """A config file that does not fit its dataclass."""


def load(cls: type, path: str | Path) -> Any:
    """The ``cls`` instance a TOML file describes (fields not in the file: defaults)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not a valid TOML file ({e}).") from None
    return from_dict(cls, data, where=str(path))


def from_dict(cls: type, data: dict[str, Any], where: str | None = None, base: Any = None) -> Any:
    """``cls(**data)`` with nested dataclasses, tuples and None converted by type.

    Keys a table leaves out keep the defaults of where it sits: a partial ``[mpc]``
    table changes only its keys of the study's own default planner (``base``), not of
    ``MPCConfig()``.
    """
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table for {cls.__name__}; got {data!r}.")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; the known keys "
            f"are {', '.join(names)}."
        )
    defaults = {f.name: _default(f) for f in dataclasses.fields(cls) if f.init}
    if base is not None:
        defaults = {k: getattr(base, k) for k in names}
    kw = {
        k: _convert(hints[k], v, f"{where}: {cls.__name__}.{k}", defaults.get(k))
        for k, v in data.items()
    }
    return dataclasses.replace(base, **kw) if base is not None else cls(**kw)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _convert(tp: Any, v: Any, where: str, default: Any = None) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v == NONE and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], v, where, default) if len(inner) == 1 else v
    if dataclasses.is_dataclass(tp):
        base = default if dataclasses.is_dataclass(default) else None
        return from_dict(tp, v, where, base)
    if origin is tuple:
        if not isinstance(v, list):
            raise ConfigError(f"{where}: expected an array; got {v!r}.")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], x, where) for x in v)
        if len(args) != len(v):
            raise ConfigError(f"{where}: expected {len(args)} values; got {len(v)}.")
        return tuple(_convert(a, x, where) for a, x in zip(args, v, strict=True))
    if tp is float and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    return v


def dumps(cfg: Any) -> str:
    """TOML text of a config dataclass (the inverse of :func:`load`)."""
    return "\n".join(_table(cfg, [])).strip() + "\n"


def _scalar(v: Any) -> str:
    if v is None:
        return json.dumps(NONE)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} ({type(v).__name__}) to TOML.")


def _table(cfg: Any, path: list[str]) -> list[str]:
    plain, tables, arrays = [], [], []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            tables.append((f.name, v))
        elif isinstance(v, tuple) and v and all(dataclasses.is_dataclass(x) for x in v):
            arrays.append((f.name, v))
        else:
            plain.append(f"{f.name} = {_scalar(v)}")
    out = plain[:]
    for name, v in tables:
        out += ["", f"[{'.'.join([*path, name])}]", *_table(v, [*path, name])]
    for name, vs in arrays:
        for v in vs:
            out += ["", f"[[{'.'.join([*path, name])}]]", *_table(v, [*path, name])]
    return out
