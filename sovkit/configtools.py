"""Build typed, frozen dataclasses from YAML data, with errors that name the field path.

``build(RigConfig, data)`` checks every key against the dataclass: an unknown key, a wrong
type, a value outside a ``Literal`` or a missing required field raises ConfigError with
the dotted path (``devices.tire_fr.baud``) and what is allowed there.

Fields declared with :func:`secret` (passwords) never leave the config object as text:
:func:`to_dict` writes them as ``REDACTED`` and :func:`redact_yaml` blanks them in the
rig file's own text, so neither the session metadata nor the rig attachment carries them.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from sovkit.errors import REDACTED, ConfigError

T = TypeVar("T")
_MARK = "sovkit_hidden"  # dataclass field metadata key of secret fields


def secret(default: str = "") -> Any:
    """A dataclass field that holds a secret: kept in memory, redacted in every dump."""
    return dataclasses.field(default=default, repr=False, metadata={_MARK: True})


def is_secret(f: dataclasses.Field[Any]) -> bool:
    """True for fields declared with :func:`secret`."""
    return bool(f.metadata.get(_MARK))


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if origin is list:
        return f"a list of {_describe(get_args(tp)[0])}"
    if origin is tuple:
        return f"a list of {len(get_args(tp))} numbers"
    if origin is dict:
        return f"a mapping of names to {_describe(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(tp))
    if tp is type(None):
        return "null"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _fail(path: str, tp: Any, value: Any) -> ConfigError:
    return ConfigError(f"{path or '<top>'}: expected {_describe(tp)}, got {value!r}")


def build(tp: type[T], data: Any, path: str = "") -> T:
    """Convert ``data`` (parsed YAML) into an instance of ``tp``, validating as it goes."""
    return typing.cast(T, _build(tp, data, path))


def _build(tp: Any, data: Any, path: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return data
    if origin is Literal:
        if data not in get_args(tp):
            raise _fail(path, tp, data)
        return data
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        if data is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _build(option, data, path)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise _fail(path, tp, data)
    if origin is list:
        if not isinstance(data, list):
            raise _fail(path, tp, data)
        (item,) = get_args(tp)
        return [_build(item, v, f"{path}[{i}]") for i, v in enumerate(data)]
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(data, list | tuple) or len(data) != len(args):
            raise _fail(path, tp, data)
        return tuple(_build(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, data, strict=True)))
    if origin is dict:
        key_t, val_t = get_args(tp)
        if not isinstance(data, dict):
            raise _fail(path, tp, data)
        return {_build(key_t, k, path): _build(val_t, v, f"{path}.{k}" if path else str(k)) for k, v in data.items()}
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, data, path)
    if tp is bool:
        if not isinstance(data, bool):
            raise _fail(path, tp, data)
        return data
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise _fail(path, tp, data)
        return data
    if tp is float:
        if isinstance(data, bool) or not isinstance(data, int | float):
            raise _fail(path, tp, data)
        return float(data)
    if tp is str:
        if not isinstance(data, str):
            raise _fail(path, tp, data)
        return data
    raise ConfigError(f"{path}: unsupported field type {tp!r}")  # a bug in a config class


def build_dataclass(cls: Any, data: Any, path: str) -> Any:
    """Build one dataclass; unknown keys and missing required fields are errors."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _fail(path, cls, data)
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        where = f"{path}.{unknown[0]}" if path else str(unknown[0])
        raise ConfigError(f"{where}: unknown key; allowed: {', '.join(fields)}")
    kwargs = {}
    for name, field in fields.items():
        sub = f"{path}.{name}" if path else name
        if name not in data:
            if field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{sub}: missing; required ({_describe(hints[name])})")
            continue
        if is_secret(field) and not isinstance(data[name], str):
            raise ConfigError(f"{sub}: expected a string (value not shown: it is a secret)")
        kwargs[name] = _build(hints[name], data[name], sub)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # __post_init__ checks
        raise ConfigError(f"{path or '<top>'}: {exc}") from exc


def read_yaml(path: str | Path, what: str) -> tuple[Any, str]:
    """Parsed YAML and text of a config file; ConfigError naming the file if it cannot be read."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {what} ({exc.strerror})") from exc
    try:
        return yaml.safe_load(text), text
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc


def to_dict(obj: Any) -> Any:
    """Plain data (for YAML/JSON) from a config dataclass tree; secrets set are ``REDACTED``."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: REDACTED if is_secret(f) and getattr(obj, f.name) else to_dict(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
        }
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_dict(v) for v in obj]
    return obj


def env_fields(obj: Any, path: str = "") -> list[tuple[str, str]]:
    """``(field path, variable)`` of every set ``*_env`` field (names an environment variable) in a config tree."""
    out: list[tuple[str, str]] = []
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            sub, value = f"{path}.{f.name}" if path else f.name, getattr(obj, f.name)
            if f.name.endswith("_env") and isinstance(value, str):
                if value:
                    out.append((sub, value))
            else:
                out.extend(env_fields(value, sub))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out.extend(env_fields(v, f"{path}.{k}" if path else str(k)))
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            out.extend(env_fields(v, f"{path}[{i}]"))
    return out


def secret_values(obj: Any) -> list[str]:
    """Every non-empty secret in a config dataclass tree."""
    out: list[str] = []
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if is_secret(f):
                if value:
                    out.append(str(value))
            else:
                out.extend(secret_values(value))
    elif isinstance(obj, dict):
        for v in obj.values():
            out.extend(secret_values(v))
    elif isinstance(obj, list | tuple):
        for v in obj:
            out.extend(secret_values(v))
    return out


def redact_yaml(text: str, config: Any) -> str:
    """``text`` (the YAML ``config`` was built from) with every secret value replaced.

    The secret scalars are found by walking the YAML nodes along the config tree and
    replaced in place, so comments and layout stay. If a secret still appears anywhere
    (a comment, an alias), the file is re-serialised from the redacted config instead.
    """
    secrets = secret_values(config)
    if not secrets:
        return text
    spans: list[tuple[int, int]] = []
    try:
        _secret_spans(yaml.compose(text), config, spans)
    except yaml.YAMLError:
        spans = []
    out = text
    for start, end in sorted(set(spans), reverse=True):
        out = out[:start] + f'"{REDACTED}"' + out[end:]
    if any(v in out for v in secrets):
        out = "# re-serialised by sovkit: secrets redacted\n" + yaml.safe_dump(to_dict(config), sort_keys=False)
    return out


def _secret_spans(node: Any, obj: Any, spans: list[tuple[int, int]]) -> None:
    if isinstance(node, yaml.MappingNode):
        items = {k.value: v for k, v in node.value if isinstance(k, yaml.ScalarNode)}
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                sub = items.get(f.name)
                if sub is None:
                    continue
                if is_secret(f):
                    if isinstance(sub, yaml.ScalarNode) and getattr(obj, f.name):
                        spans.append((sub.start_mark.index, sub.end_mark.index))
                else:
                    _secret_spans(sub, getattr(obj, f.name), spans)
        elif isinstance(obj, dict):
            for key, value in obj.items():
                if str(key) in items:
                    _secret_spans(items[str(key)], value, spans)
    elif isinstance(node, yaml.SequenceNode) and isinstance(obj, list | tuple):
        for sub, value in zip(node.value, obj, strict=False):
            _secret_spans(sub, value, spans)
