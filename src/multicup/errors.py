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
