"""User-facing errors.

Everything a user can get wrong (a parameter, a file, an option) raises :class:`UserError`
with a one-line message. The CLI turns it into ``error: <message>`` on stderr and exit code
2, without a traceback.
"""

from __future__ import annotations

import contextlib
import sys


class UserError(ValueError):
    """A bad input: the message names what is wrong (parameter, file, row, column, value)."""


class DataWarning(UserWarning):
    """Suspicious but legal data (a single time point, an sd of 0, …)."""


def one_line(msg: str) -> str:
    """``msg`` on one line (the CLI prints every error and warning as one line)."""
    return " ".join(msg.split())


@contextlib.contextmanager
def print_warnings():
    """Show warnings raised in the block as one ``warning: <message>`` line each on stderr.

    Yields the list of the :class:`DataWarning` s caught (``cembond data check`` counts
    them). Library deprecation warnings (FutureWarning, DeprecationWarning) are dropped:
    they are for the developers, not for the user.
    """
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataWarning)
        data: list = []
        try:
            yield data
        finally:
            for w in caught:
                if issubclass(w.category, (FutureWarning, DeprecationWarning)):
                    continue
                if issubclass(w.category, DataWarning):
                    data.append(w)
                print(f"warning: {one_line(str(w.message))}", file=sys.stderr)
