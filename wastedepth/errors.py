"""One root exception for the project, with specific subclasses that carry context.

Every error a user can provoke (a bad file, a bad message, a bad argument) is a
:class:`WastedepthError`, so a CLI or a service can catch the root type, report it
and carry on, while programming errors still surface as ordinary Python errors.
"""

from __future__ import annotations


class WastedepthError(Exception):
    """Root of every error raised on purpose by wastedepth."""


class InputError(WastedepthError, ValueError):
    """An array, argument or file content has the wrong shape, dtype, size or value."""


class QueryRefused(InputError):
    """A query refused for what it asks (an unknown parameter, a bad value, a payload): answered
    with an error reply and counted by ``reason`` (a short name: ``unknown_parameter``,
    ``bad_parameter``, ...) in its service's status (``ServiceStatus.refused_queries``)."""

    def __init__(self, reason: str, problem: str):
        self.reason = reason
        super().__init__(problem)


class CalibrationError(InputError):
    """A calibration file or object is malformed or inconsistent.

    Carries the file (if any), the field and the problem, so the message reads
    ``calib.yaml: camera_matrix: expected 9 numbers, got 8``.
    """

    def __init__(self, problem: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        self.problem = problem
        where = ": ".join(part for part in (source, field) if part)
        super().__init__(f"{where}: {problem}" if where else problem)


class ModelError(WastedepthError):
    """A detector model cannot be loaded, or its layout is not one we know."""


class SchemaError(WastedepthError, ValueError):
    """A wire message is malformed, of an incompatible schema version, or of the wrong type."""


class ConfigError(WastedepthError, ValueError):
    """A service or deployment configuration is invalid."""
