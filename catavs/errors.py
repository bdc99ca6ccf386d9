"""The catavs error tree.

Every error a user can cause derives from :class:`CatavsError`; its message says what was wrong
and, where it helps, what to do. The CLI turns any ``CatavsError`` into one line on stderr and exit
code 2. Anything else escaping is a bug.
"""

from __future__ import annotations


class CatavsError(Exception):
    """Base of every error catavs raises on purpose."""


class ShapeError(CatavsError, ValueError):
    """An array argument has the wrong shape (the message shows the shape received)."""


class GeometryError(CatavsError, ValueError):
    """A geometric configuration the model cannot handle (a line through the mirror centre, ...)."""


class DegenerateConfigurationError(GeometryError):
    """A degenerate configuration was reached (n_z = 0, rank-deficient task, theta = pi/2, ...)."""


class ScenarioError(CatavsError):
    """A scenario is unknown, malformed or physically impossible (the message names the field)."""


class RecordingError(CatavsError):
    """An MCAP file is missing, unreadable or not a catavs recording."""


def first_error(exc, whole: str = "(file)") -> str:
    """``"<field.path>: <message>"`` of the first error of a pydantic ``ValidationError`` (``whole``
    names the place when the error is about the whole input): the one-line form every loader uses."""
    first = exc.errors()[0]
    return f"{'.'.join(str(p) for p in first['loc']) or whole}: {first['msg']}"
