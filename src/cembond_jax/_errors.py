"""User-facing errors.

Everything a user can get wrong (a parameter, a file, an option) raises :class:`UserError`
with a one-line message. The CLI turns it into ``error: <message>`` on stderr and exit code
2, without a traceback.
"""

from __future__ import annotations


class UserError(ValueError):
    """A bad input: the message names what is wrong (parameter, file, row, column, value)."""


class DataWarning(UserWarning):
    """Suspicious but legal data (a single time point, an sd of 0, …)."""
