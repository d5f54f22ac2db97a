"""The package's exceptions: one base class, a subclass per situation."""

from __future__ import annotations

import re
from typing import Any

REDACTED = "<redacted>"
_URL_PASSWORD = re.compile(r"(\b[A-Za-z][\w+.-]*://[^\s/:@'\"]*:)[^\s/'\"]*@")  # scheme://user:PASSWORD@host
_SECRET_VALUE = re.compile(
    r"""(?<![\w.])(['"]?)(\w*(?:passw(?:or)?d|secret|token|api_?key)\w*)\1(\s*[:=]\s*)"""
    r"""('(?:[^'\\\n]|\\.)*'|"(?:[^"\\\n]|\\.)*"|[^\s,;&}\]]+)""",
    re.IGNORECASE,
)


def redact_credentials(text: str) -> str:
    """``text`` with URL passwords and the values of keys named like password/secret/token replaced.

    Keys ending in ``_env`` (``password_env``) name an environment variable, not a secret,
    and stay; a dotted field path (``ntrip.password: expected a string``) is not a value.
    """

    def value(m: re.Match[str]) -> str:
        if m.group(2).lower().endswith("_env"):
            return m.group(0)
        quote = m.group(4)[0] if m.group(4)[0] in "'\"" else ""
        return f"{m.group(1)}{m.group(2)}{m.group(1)}{m.group(3)}{quote}{REDACTED}{quote}"

    return _SECRET_VALUE.sub(value, _URL_PASSWORD.sub(rf"\1{REDACTED}@", text))


class SovError(Exception):
    """Base class of every error sovkit raises on purpose."""


class ConfigError(SovError):
    """A rig, scenario or model config (or a command's options) is invalid; the message names the field.

    Credentials in the message (a URL's password, a ``password: ...`` value in a shown
    mapping or YAML line) are redacted: config errors are printed to the terminal.
    """

    def __init__(self, *args: Any) -> None:
        super().__init__(*(redact_credentials(a) if isinstance(a, str) else a for a in args))


class DependencyError(SovError):
    """An optional extra that a command needs is not installed; the message says which."""


class DeviceError(SovError):
    """A device cannot be opened or stopped answering."""


class LogExistsError(SovError):
    """An output log exists already; sovkit never overwrites a drive."""


class LogFormatError(SovError):
    """A log cannot be read (not MCAP, or damaged beyond the readable part)."""


class SchemaError(SovError):
    """A message definition is missing or inconsistent."""
