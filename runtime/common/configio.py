"""Typed configuration dataclasses to and from JSON / YAML, rejecting unknown keys.

Used by every config in graphsim (preprocessing, training, simulation, streaming) so a typo
in a config file is an error naming the key, never a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

from graphsim.runtime.common.errors import GraphsimInputError

T = TypeVar("T")


def check_at_least(config: object, names: Iterable[str], minimum: float, what: str) -> None:
    """Raise unless every named field of ``config`` is >= ``minimum`` (a config's ``__post_init__`` check).

    Raises:
        GraphsimInputError: ``"{what} '{name}' must be >= {minimum}, got {value}"`` for the first field below it.
    """
    for name in names:
        value = getattr(config, name)
        if value < minimum:
            raise GraphsimInputError(f"{what} '{name}' must be >= {minimum}, got {value}")


def check_above(config: object, names: Iterable[str], bound: float, what: str) -> None:
    """Raise unless every named field of ``config`` is > ``bound`` (NaN is not).

    Raises:
        GraphsimInputError: ``"{what} '{name}' must be > {bound}, got {value}"`` for the first field not above it.
    """
    for name in names:
        value = getattr(config, name)
        if not value > bound:
            raise GraphsimInputError(f"{what} '{name}' must be > {bound}, got {value}")


def to_dict(obj: Any) -> Any:
    """Convert a (nested) config dataclass to plain JSON-compatible values."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise GraphsimInputError(f"config key '{where}' must be a mapping, got {type(value).__name__}")
        return from_dict(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in tp)
            raise GraphsimInputError(f"config key '{where}': {value!r} is not one of {allowed}") from None
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except GraphsimInputError as exc:
                errors.append(str(exc))
        raise GraphsimInputError("; ".join(errors))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise GraphsimInputError(f"config key '{where}' must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise GraphsimInputError(f"config key '{where}' must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise GraphsimInputError(f"config key '{where}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise GraphsimInputError(f"config key '{where}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise GraphsimInputError(f"config key '{where}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise GraphsimInputError(f"config key '{where}' must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build config dataclass ``cls`` from a mapping; missing keys take their defaults.

    Raises:
        GraphsimInputError: An unknown key or a value of the wrong type, naming the key path.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    prefix = f"{where}." if where else ""
    # A class may name where its retired keys went (``MOVED_KEYS``: old key -> new key path).
    moved = [k for k in unknown if k in getattr(cls, "MOVED_KEYS", {})]
    if moved:
        raise GraphsimInputError(
            "; ".join(f"config key '{prefix}{k}' is now '{prefix}{cls.MOVED_KEYS[k]}'" for k in moved)  # type: ignore[attr-defined]
        )
    if unknown:
        raise GraphsimInputError(
            f"unknown config key(s) {', '.join(prefix + k for k in unknown)} for {cls.__name__}; "
            f"known: {', '.join(sorted(fields))}"
        )
    kwargs = {name: _convert(hints[name], value, f"{where}.{name}" if where else name) for name, value in data.items()}
    return cls(**kwargs)


def load_config(cls: type[T], path: str | Path) -> T:
    """Load ``cls`` from a ``.json``, ``.yaml`` or ``.yml`` file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise GraphsimInputError(f"{path}: cannot read config ({exc.strerror})") from exc
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
    except Exception as exc:
        raise GraphsimInputError(f"{path}: not valid {path.suffix.lstrip('.').upper()}: {exc}") from exc
    if not isinstance(data, dict):
        raise GraphsimInputError(f"{path}: top level must be a mapping")
    try:
        return from_dict(cls, data)
    except GraphsimInputError as exc:
        raise GraphsimInputError(f"{path}: {exc}") from exc


def to_json(obj: Any) -> str:
    """Serialise a config dataclass as canonical JSON (sorted keys), e.g. for hashing."""
    return json.dumps(to_dict(obj), sort_keys=True, separators=(",", ":"))
