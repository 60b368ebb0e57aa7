"""One error hierarchy for the whole project; each class also subclasses the matching built-in.

A message says who, what was asked, what is allowed, and the unit, e.g.
``turntable: 190 deg is outside the limits [-180, 180] deg``. Device replies are quoted with ``!r``.
The CLI prints ``str(error)`` on one line and exits non-zero; it never shows a traceback for these.
"""

from __future__ import annotations


class RigError(Exception):
    """Base of every error rig raises on purpose."""


class ConfigError(ValueError, RigError):
    """A configuration file, plan or command-line value is invalid."""


class InputError(ValueError, RigError):
    """An input file (image, normal map, environment, BRDF file) is missing or malformed."""


class FormatError(ValueError, RigError):
    """A file does not follow its format (wrong magic, version, shape or dtype)."""


class LimitError(ValueError, RigError):
    """A requested value is outside what a device or method allows."""


class DeviceError(RigError):
    """A device answered with an error, the wrong identity or an incompatible version."""


class DeviceTimeout(TimeoutError, DeviceError):
    """A device did not answer within its deadline."""


class DeviceDisconnected(ConnectionError, DeviceError):
    """The transport to a device went away."""


class DeviceAlarm(DeviceError):
    """A device reported an alarm; motion is locked until it is cleared (re-homed)."""


class SessionError(RigError):
    """A capture session is locked, corrupted or named so that it would escape its folder."""


class CalibrationError(RigError):
    """A calibration step could not run on the given frames (no board, clipped ball, ...)."""


__all__ = [
    "CalibrationError",
    "ConfigError",
    "DeviceAlarm",
    "DeviceDisconnected",
    "DeviceError",
    "DeviceTimeout",
    "FormatError",
    "InputError",
    "LimitError",
    "RigError",
    "SessionError",
]
