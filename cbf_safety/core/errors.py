"""The package's exceptions: one base, specific subclasses that carry what went wrong."""


class CbfSafetyError(Exception):
    """Base of every error raised on purpose by cbf_safety."""


class ConfigError(CbfSafetyError, ValueError):
    """A configuration value is out of range, of the wrong shape, or inconsistent."""


class BadInputError(CbfSafetyError):
    """An input file or message cannot be used (missing, wrong type, malformed)."""


class ModelLoadError(BadInputError):
    """A robot description (URDF) cannot be loaded or lacks a requested frame."""


def one_line(err: BaseException, limit: int | None = None) -> str:
    """Return an exception's message on one line (its type name if it has none).

    Args:
        err: the exception.
        limit: cut the text to this many characters (None: whole).
    """
    text = ' '.join(str(err).split())
    if limit is not None:
        text = text[:limit]
    return text or type(err).__name__
