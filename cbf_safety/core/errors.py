"""The package's exceptions: one base, specific subclasses that carry what went wrong."""


class CbfSafetyError(Exception):
    """Base of every error raised on purpose by cbf_safety."""


class ConfigError(CbfSafetyError, ValueError):
    """A configuration value is out of range, of the wrong shape, or inconsistent."""


class BadInputError(CbfSafetyError):
    """An input file or message cannot be used (missing, wrong type, malformed)."""


class ModelLoadError(BadInputError):
    """A robot description (URDF) cannot be loaded or lacks a requested frame."""
