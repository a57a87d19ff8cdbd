"""Domain exceptions.

Every error that a user can cause (bad files, bad shapes, bad configuration) is raised as a subclass of
:class:`MulticupError`, so the CLI can print one line and exit with code 2 instead of a traceback.
"""

from __future__ import annotations


class MulticupError(Exception):
    """Base class of all multicup errors meant for the user."""


class InputError(MulticupError, ValueError):
    """An input array or file is missing, unreadable, or has the wrong shape, dtype or values."""


class ConfigError(MulticupError, ValueError):
    """A gripper or planner configuration is invalid."""


class EncodingError(ConfigError):
    """A cup-ID kernel encoding cannot represent the requested number of cups exactly."""


class ModelError(MulticupError):
    """A model weights file is missing, corrupt or incompatible."""


class OutputError(InputError):
    """An output path cannot be written: empty, a file where a folder is wanted (or the reverse), the
    wrong suffix, a virtual file system, no write permission, or a write that failed. (An
    :class:`InputError`: the path is an input of the run.)"""


class ServiceError(MulticupError):
    """The planning service answered with an error, or did not answer (:mod:`multicup.service.client`).

    Attributes
    ----------
    kind : str, the error's ``type`` on the wire (e.g. ``"InputError"``, ``"MalformedMessage"``,
        ``"Timeout"``)
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind


def settings_error(exc, what: str, cls: type[MulticupError] = ConfigError, *, key: str = "{}") -> MulticupError:
    """The one-line domain error of a pydantic ``ValidationError`` ``exc`` (the one place that turns one
    into the other).

    The first error is named (an unknown key first: a typo usually explains the missing key that
    follows from it): ``"{what}: {key}: {message} (got {input}) (and N more)"``, the key as ``key``
    formats the dotted location (e.g. ``"key '{}'"``), without the key for a check across settings, and
    without ``got`` for a value check whose message says it. Raise it ``from None``.
    """
    errors = sorted(exc.errors(), key=lambda e: e.get("type") != "extra_forbidden")
    err = errors[0]
    loc = ".".join(str(x) for x in err.get("loc", ()))
    msg = str(err.get("msg", "")).removeprefix("Value error, ")
    got = ""
    if err.get("type") not in ("value_error", "extra_forbidden", "missing") and "input" in err \
            and not isinstance(err["input"], dict):
        got = f" (got {repr(err['input'])[:60]})"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    where = f"{key.format(loc)}: " if loc else ""
    return cls(f"{what}: {where}{msg}{got}{more}")
