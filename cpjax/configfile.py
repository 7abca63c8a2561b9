"""Study configurations as TOML files, read into the same frozen dataclasses.

:func:`load` reads a TOML file into a config class: nested dataclasses are tables
(``[mpc]``, ``[base.mpc]``), tuples of dataclasses arrays of tables (``[[levels]]``),
tuples arrays. Every key must be a field (or a field's historical name, which the
class's ``RENAMED`` maps to the current one): an unknown key is an error naming it and
the known ones. Every value is checked against its field's annotation before the dataclass
sees it (:func:`describe` says what each type takes): a bool field takes only true or
false (not the string "false"), an int field only an integer (not 2.5, nor 2.0, nor
true), a float field any finite number (an integer is fine; nan and inf are refused), a
str field a string, a ``Literal`` field one of its choices, a fixed-length tuple an
array of that many values; a value that does not fit is refused naming the file, the
key (``mpc.rho``, ``x0[1]``), the value and the type expected. The dataclass's own
validation then runs on construction, and its errors are prefixed with the file. :func:`dumps`
writes a config back; every study writes its effective config as ``config.toml`` beside
its results, so ``--config that/config.toml`` reruns it. TOML has no null: a field that
may be None is written as the string ``"none"`` and read back as None.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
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


def from_dict(
    cls: type, data: dict[str, Any], where: str | None = None, base: Any = None, key: str = ""
) -> Any:
    """``cls(**data)`` with every value checked against its field's type and converted.

    Keys a table leaves out keep the defaults of where it sits: a partial ``[mpc]``
    table changes only its keys of the study's own default planner (``base``), not of
    ``MPCConfig()``. ``where`` names the file, ``key`` the table's dotted path in it.
    """
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(
            f"{where}: {key or 'the file'} = {_show(data)} is {_kind(data)}; "
            f"{cls.__name__} must be a table of its keys."
        )
    data = _renamed(cls, data, where, key)
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = [f.name for f in fields]
    unknown = sorted(set(data) - set(names))
    at = f" in [{key}]" if key else ""
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}{at} for {cls.__name__}; the known "
            f"keys are {', '.join(names)}."
        )
    if base is None:
        missing = [f.name for f in fields if f.name not in data and _required(f)]
        if missing:
            raise ConfigError(
                f"{where}: {key or 'the file'} lacks the key(s) {', '.join(missing)} "
                f"({cls.__name__} has no default for them)."
            )
    defaults = {f.name: _default(f) for f in fields}
    if base is not None:
        defaults = {k: getattr(base, k) for k in names}
    kw = {
        k: _convert(hints[k], v, f"{key}.{k}" if key else k, where, f"{cls.__name__}.{k}",
                    defaults.get(k))
        for k, v in data.items()
    }  # fmt: skip
    try:
        return dataclasses.replace(base, **kw) if base is not None else cls(**kw)
    except (ValueError, TypeError) as e:  # the dataclass's own checks
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{where}: {e}") from None


def _renamed(cls: type, data: dict[str, Any], where: str, key: str) -> dict[str, Any]:
    """``data`` with a field's historical key under its current name (the class's
    ``RENAMED``: {historical: current}, e.g. AdaptiveConfig's ``planners``, now
    ``policies``); both given is an error naming them."""
    renamed: dict[str, str] = getattr(cls, "RENAMED", {})
    for old, new in renamed.items():
        if old in data and new in data:
            at = f" in [{key}]" if key else ""
            raise ConfigError(f"{where}: {old} is the older name of {new}{at}; give one of them.")
    return {renamed.get(k, k): v for k, v in data.items()}


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


# --- the type check -----------------------------------------------------------------
# TOML values are typed, and so are the config fields: a value whose TOML type does not
# fit its field's annotation is refused here, by file, key, value and expected type,
# before any dataclass sees it. bool is not an int, a float is not an int (2.0 included:
# write 2), an int is a float; floats must be finite (TOML's nan and inf are refused).


def _is_optional(tp: Any) -> tuple[bool, Any]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        inner = [a for a in args if a is not type(None)]
        if type(None) in args and len(inner) == 1:
            return True, inner[0]
    return False, tp


def _is_dataclass_type(tp: Any) -> typing.TypeGuard[type]:
    """Whether the annotation ``tp`` is a dataclass (the class, not an instance)."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def describe(tp: Any) -> str:
    """What a field of type ``tp`` takes, in a TOML file's words."""
    optional, tp = _is_optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        text = "true or false (a TOML boolean, without quotes)"
    elif tp is int:
        text = "an integer"
    elif tp is float:
        text = "a finite number"
    elif tp is str:
        text = "a string (in quotes)"
    elif origin is typing.Literal:
        text = "one of " + ", ".join(_show(a) for a in args)
    elif _is_dataclass_type(tp):
        text = f"a table of {tp.__name__} keys"
    elif origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        text = f"an array whose every entry is {describe(args[0])}"
        if _is_dataclass_type(args[0]):
            text = f"an array of tables of {args[0].__name__} keys"
    elif origin is tuple:
        kinds = {describe(a) for a in args}
        each = kinds.pop() if len(kinds) == 1 else "the right type"
        text = f"an array of {len(args)} values, each {each}"
    else:
        text = getattr(tp, "__name__", str(tp))
    return text + ' or "none"' if optional else text


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float" if math.isfinite(v) else "not finite"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return f"a TOML {type(v).__name__}"


def _show(v: Any) -> str:
    if isinstance(v, dict):
        return "{...}"
    try:
        return _scalar(v)
    except ConfigError:
        return repr(v)


def _parses_as(tp: Any, text: str) -> bool:
    """Whether a string's text is a TOML literal of a bool, int or float field."""
    if tp is bool:
        return text in ("true", "false")
    if tp in (int, float):
        try:
            x = tomllib.loads(f"x = {text}")["x"]
        except tomllib.TOMLDecodeError:
            return False
        whole = isinstance(x, int) and not isinstance(x, bool)
        return whole or (tp is float and isinstance(x, float) and math.isfinite(x))
    return False


def _mismatch(where: str, key: str, v: Any, field: str, tp: Any, why: str = "") -> ConfigError:
    hint = ""
    if isinstance(v, str) and _parses_as(_is_optional(tp)[1], v.strip()):
        hint = f" Write {v.strip()}, without quotes."
    if why:
        return ConfigError(f"{where}: {key} = {_show(v)} {why}; {field} must be {describe(tp)}.")
    return ConfigError(
        f"{where}: {key} = {_show(v)} is {_kind(v)}; {field} must be {describe(tp)}.{hint}"
    )


def _convert(tp: Any, v: Any, key: str, where: str, field: str, default: Any = None) -> Any:
    """``v`` (from the TOML file at ``key``) as a value of type ``tp``, or ConfigError."""
    optional, inner = _is_optional(tp)
    if optional:
        if v == NONE:
            return None
        try:
            return _convert(inner, v, key, where, field, default)
        except ConfigError:
            raise _mismatch(where, key, v, field, tp) from None
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if _is_dataclass_type(tp):
        base = default if dataclasses.is_dataclass(default) else None
        return from_dict(tp, v, where, base, key)
    if origin is tuple:
        if not isinstance(v, list):
            raise _mismatch(where, key, v, field, tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _convert(args[0], x, f"{key}[{i}]", where, f"{field}[{i}]") for i, x in enumerate(v)
            )
        if len(args) != len(v):
            raise _mismatch(where, key, v, field, tp, f"has {len(v)} values")
        return tuple(
            _convert(a, x, f"{key}[{i}]", where, f"{field}[{i}]")
            for i, (a, x) in enumerate(zip(args, v, strict=True))
        )
    if origin is typing.Literal:
        if v not in args or type(v) not in {type(a) for a in args}:
            raise _mismatch(where, key, v, field, tp, "is not a known choice")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise _mismatch(where, key, v, field, tp)
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _mismatch(where, key, v, field, tp)
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _mismatch(where, key, v, field, tp)
        if not math.isfinite(v):
            raise _mismatch(where, key, v, field, tp, "is not finite")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise _mismatch(where, key, v, field, tp)
        return v
    return v  # a type the checker does not know: the dataclass's own checks decide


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
