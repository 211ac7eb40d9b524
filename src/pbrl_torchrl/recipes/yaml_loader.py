"""The typed-YAML loader: plain data (a recipe's YAML, ``key.sub=value`` overrides) into dataclasses.

Loading walks the dataclasses' type hints, so an unknown key fails with the closest valid name and
a value of the wrong type fails naming the key and what is allowed; each dataclass then checks its
own values in ``__post_init__``. Knows nothing of the run config's sections
(:mod:`pbrl_torchrl.recipes.config` is built with it) and imports nothing heavy (no torch).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

from pbrl_torchrl.errors import ConfigError

__all__ = ["build", "coerce", "set_dotted", "parse_overrides", "read_yaml_mapping", "type_name"]


def type_name(tp: Any) -> str:
    """How an error message names a type: ``one of 'a', 'b'`` for a ``Literal``, ``int or null``..."""
    origin = get_origin(tp)
    if origin in UNION_ORIGINS:
        return " or ".join("null" if a is type(None) else type_name(a) for a in get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, dict):
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


#: the origins of a union type: ``Optional[X]`` / ``Union[X, Y]`` and the ``X | None`` spelling
UNION_ORIGINS = (typing.Union, types.UnionType)

_NUMBER_RE = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def _number(value: Any, key: str, kind: str) -> float | int:
    """A YAML number, or a string YAML 1.1 left unparsed (``1e5``, ``3e-4``), as int or float."""
    if isinstance(value, bool):
        raise ConfigError(f"{key} must be {kind}, got {value!r}")
    if isinstance(value, str) and _NUMBER_RE.match(value.strip()):
        text = value.strip()
        value = int(text) if re.fullmatch(r"[+-]?\d+", text) else float(text)
    if not isinstance(value, (int, float)):
        raise ConfigError(f"{key} must be {kind}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, got {value!r}")
    return value


def coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` as the type ``tp`` (a dataclass, ``Optional``, ``Literal``, ``list``, ``dict``,
    ``bool``, ``int``, ``float``, ``str``), or a :class:`ConfigError` naming ``key`` and what is allowed."""
    origin = get_origin(tp)
    if origin in UNION_ORIGINS:  # X | None
        inner = [a for a in get_args(tp) if a is not type(None)]
        return None if value is None else coerce(value, inner[0], key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping of {tp.__name__} fields, got {value!r}")
        return build(tp, value, key)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{key} must be {type_name(tp)}; got {value!r}")
        return value
    if origin is list:
        (item,) = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list of {type_name(item)}, got {value!r}")
        return [coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        args = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping, got {value!r}")
        if not args:
            return dict(value)
        return {str(k): coerce(v, args[1], f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        number = _number(value, key, "an integer")
        if isinstance(number, float) and not number.is_integer():
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return int(number)
    if tp is float:
        return float(_number(value, key, "a number"))
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    return value


def build(cls: type, data: dict, prefix: str = "", extra: dict | None = None) -> Any:
    """An instance of the dataclass ``cls`` from plain data: every key must be a field (an unknown
    one fails with the closest valid name), every value is coerced to the field's type, nested
    dataclasses are built the same way. ``extra``: fields already built by the caller. The
    dataclass's own checks (``__post_init__`` raising ``ValueError("<field> ...")``) become a
    :class:`ConfigError` prefixed with the section's key (``population.size must be > 0``)."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = dict(extra or {})
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in names:
            # a key differing only in case ("PPO") first, which difflib's ratio scores too low
            close = [n for n in names if n.lower() == str(key).lower()] or difflib.get_close_matches(
                str(key), names, n=1
            )
            hint = f"; did you mean {(prefix + '.' if prefix else '') + close[0]!r}?" if close else ""
            raise ConfigError(f"unknown config key {full!r}{hint} Valid keys here: {', '.join(names)}")
        kwargs[key] = coerce(value, hints[key], full)
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(f"{prefix or 'config'}: {err}") from None
    except ValueError as err:  # a section's own check: "<field> must be ..."
        raise ConfigError(f"{prefix + '.' if prefix else ''}{err}") from None


def set_dotted(data: dict, dotted: str, value: Any) -> None:
    """Applies one ``section.key=value`` override to the plain data of a recipe (sections created as needed)."""
    keys = dotted.split(".")
    if not all(keys):
        raise ConfigError(f"override key {dotted!r} must look like section.key (no empty parts)")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {dotted!r}: {k!r} is not a section")
    node[keys[-1]] = value


def parse_overrides(overrides: list[str]) -> list[tuple[str, Any]]:
    """``["ppo.epochs=8", "env.name=gym:Hopper-v5"]`` -> ``[("ppo.epochs", 8), ...]`` (YAML-typed values)."""
    parsed = []
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.sub=value")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as err:
            raise ConfigError(f"override {item!r}: the value is not valid YAML ({_yaml_problem(err)})") from None
        parsed.append((key.strip(), value))
    return parsed


def _yaml_problem(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + str(getattr(err, "problem", None) or err).strip().splitlines()[0]


def read_yaml_mapping(path: str | Path, what: str = "config file") -> dict:
    """A YAML file that must hold a non-empty mapping; every failure is a :class:`ConfigError` naming the file."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{what} {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"{what} {str(path)!r} is a directory; pass a YAML file (e.g. configs/ppo/pendulum.yaml)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {str(path)!r} is not UTF-8 text (a binary file?)") from None
    except OSError as err:
        raise ConfigError(f"{what} {str(path)!r} cannot be read: {err.strerror or err}") from None
    try:
        loaded = yaml.safe_load(text)  # safe_load: tags such as !!python/object are refused, never run
    except yaml.YAMLError as err:
        raise ConfigError(f"{what} {str(path)!r} is not valid YAML: {_yaml_problem(err)}") from None
    if loaded is None:
        raise ConfigError(f"{what} {str(path)!r} is empty; a recipe needs at least one section (see configs/)")
    if not isinstance(loaded, dict):
        raise ConfigError(f"{what} {str(path)!r} must hold a mapping at top level, got {type(loaded).__name__}")
    return loaded
