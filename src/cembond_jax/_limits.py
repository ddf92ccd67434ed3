"""Resource limits that a user lifts knowingly (docs/data.md §8).

Each limit guards against a typo that would exhaust memory or run for hours (``--n-nodes
100000`` asks for 75 GiB). A value over a limit is refused with a one-line error naming the
limit and how to lift it: ``cembond --limit NAME=VALUE …`` for one run, or the environment
variable ``CEMBOND_LIMITS="NAME=VALUE,NAME=VALUE"``.
"""

from __future__ import annotations

import math
import os

from ._errors import UserError

DEFAULTS: dict[str, tuple[float, str]] = {
    "n_nodes": (1024, "radial cells of the MOL grid"),
    "times": (5000, "output or profile times of one command"),
    "t_h": (1.0e4, "hours of drying time"),
    "draws": (4096, "posterior draws of a design"),
    "iters": (100_000, "optimiser steps"),
    "rows": (200_000, "data rows of one CSV file"),
    "samples": (100_000, "NUTS warmup + draws per chain"),
    "chains": (64, "NUTS chains"),
}
_lifted: dict[str, float] = {}


def _parse(text: str, where: str) -> dict[str, float]:
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in DEFAULTS:
            raise UserError(f"{where}: {item!r} is not NAME=VALUE with NAME one of "
                            f"{', '.join(DEFAULTS)}")
        try:
            v = float(value)
        except ValueError:
            raise UserError(f"{where}: {name}={value!r} is not a number") from None
        if not (v > 0 and math.isfinite(v)):
            raise UserError(f"{where}: {name} must be a finite number > 0, got {value}")
        out[name] = v
    return out


def lift(items) -> None:
    """Apply ``--limit NAME=VALUE`` options (a list of strings) for this process."""
    for item in items or ():
        _lifted.update(_parse(item, "--limit"))


def reset() -> None:
    """Forget ``--limit`` options (between runs inside one process, e.g. tests)."""
    _lifted.clear()


def limit(name: str) -> float:
    env = os.environ.get("CEMBOND_LIMITS")
    value = DEFAULTS[name][0]
    if env:
        value = _parse(env, "CEMBOND_LIMITS").get(name, value)
    return _lifted.get(name, value)


def check_limit(name: str, value: float, option: str) -> None:
    """Refuse ``value`` (given by ``option``) when it is over the limit ``name``."""
    lim = limit(name)
    if value > lim:
        shown = f"{value:g}" if isinstance(value, float) else str(value)
        raise UserError(
            f"{option}: {shown} is over the limit of {lim:g} {DEFAULTS[name][1]}; lift it "
            f"knowingly with `cembond --limit {name}={shown} …` (or CEMBOND_LIMITS)"
        )


def as_env() -> str:
    """The limits in force (lifted ones only) as a ``CEMBOND_LIMITS`` value, for processes
    started on this run's behalf (``cembond batch`` jobs)."""
    return ",".join(f"{n}={limit(n):g}" for n in DEFAULTS if limit(n) != DEFAULTS[n][0])
