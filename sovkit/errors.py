"""The package's exceptions: one base class, a subclass per situation."""


class SovError(Exception):
    """Base class of every error sovkit raises on purpose."""


class ConfigError(SovError):
    """A rig, scenario or model config (or a command's options) is invalid; the message names the field."""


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
