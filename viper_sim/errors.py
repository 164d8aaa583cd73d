"""The project's exception types.

Every error raised on bad input is one of these, with one sentence that names the
file, field or value and what was expected. The CLI prints the message and exits
non-zero; it never shows a traceback for them.
"""


class ViperError(Exception):
    """Base class: bad input or an impossible request, explained in one sentence."""


class MapError(ViperError):
    """A map file or array is unreadable or does not describe a valid map."""


class ConfigError(ViperError):
    """A configuration file, mission or CLI value is malformed or out of range."""


class CheckpointError(ViperError):
    """A checkpoint is missing, corrupt or incompatible."""


class OutputError(ViperError):
    """An output path cannot be written (under a file, read-only, a folder where a file belongs, ...)."""


class PlanRefused(ViperError):
    """A flight plan breaks a safety rule (outside the arena, in or near a wall, altitude, through a wall)."""


class LinkError(ViperError):
    """A MAVLink peer did not answer in time, or refused what it was asked."""
