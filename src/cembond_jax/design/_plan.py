"""The oven budget of a next-experiment plan (docs/design.md §9.7, eq. X12).

An oven run dries the samples of one condition together and lasts until its latest sample
is taken, so a candidate experiment ξ occupies the oven for

    days(ξ) = max(1, ⌈max_j t_j / 24 h⌉)                                   (X12)

(``t_j`` over its strength and its weighed-only samples). A plan takes at most one
experiment per condition; within ``max_runs`` conditions and ``max_days`` oven-days in all it
maximises the sum of the experiments' expected gains (the conditions are scored
independently, §9.7). The plan is exact over the candidates it is given (a multiple-choice
knapsack, by enumeration after keeping each condition's best candidate per length); the
candidates of a condition are optimised once per length of run the budget allows
(``day_bounds``), so a shorter run competes with its own optimum.
"""

from __future__ import annotations

import itertools
import math

HOURS_PER_DAY = 24.0
MAX_PLANS = 2_000_000
"""Largest number of plans enumerated; beyond it the search is refused (one-line error)."""


def run_days(times_h) -> int:
    """Eq. X12: whole days an oven run lasts whose latest sample is at ``max(times_h)``."""
    t = max((float(x) for x in times_h), default=0.0)
    return max(1, math.ceil(t / HOURS_PER_DAY - 1e-9))


def day_bounds(bounds: tuple[float, float], max_days: int | None) -> list[tuple]:
    """The time bounds of the candidates of one condition: ``bounds`` capped at 24·d h for
    each run length d = 1 … ``max_days`` that leaves an interval (distinct ones only,
    shortest first); ``[bounds]`` without a day budget."""
    if max_days is None:
        return [tuple(bounds)]
    lo, hi = bounds
    out = []
    for d in range(1, int(max_days) + 1):
        cap = min(hi, HOURS_PER_DAY * d)
        if cap > lo and (lo, cap) not in out:
            out.append((lo, cap))
    return out


def choose_plan(candidates: dict[str, list[dict]], *, max_runs: int | None,
                max_days: int | None) -> list[dict]:
    """The plan of greatest total ``gain`` within the budget.

    Args:
        candidates: per condition, its candidate experiments, each a dict with ``gain``
            (nats) and ``days`` (eq. X12).
        max_runs: at most this many conditions (``None``: no limit).
        max_days: at most this many oven-days in all (``None``: no limit).

    Returns:
        The chosen candidates (one per chosen condition), best gain first; ties go to the
        plan with fewer oven-days, then fewer runs. Empty when no candidate fits.
    """
    from .._errors import UserError

    # per condition only the best candidate of each length counts (exact for the sum);
    # a candidate whose gain is not finite (a failed estimate) is never planned
    best_of = {}
    for c, xs in candidates.items():
        keep = {}
        for x in xs:
            if math.isfinite(x["gain"]) and (x["days"] not in keep
                                             or x["gain"] > keep[x["days"]]["gain"]):
                keep[x["days"]] = x
        best_of[c] = list(keep.values())
    candidates = best_of
    conds = [c for c in candidates if candidates[c]]
    n = math.prod(len(candidates[c]) + 1 for c in conds)
    if n > MAX_PLANS:
        raise UserError(f"the oven budget would compare {n} plans (more than {MAX_PLANS}): "
                        "give fewer --condition or --starts")
    best, best_key = (), (-math.inf, 0, 0)
    for choice in itertools.product(*[[None, *candidates[c]] for c in conds]):
        chosen = [x for x in choice if x is not None]
        if max_runs is not None and len(chosen) > max_runs:
            continue
        days = sum(x["days"] for x in chosen)
        if max_days is not None and days > max_days:
            continue
        key = (sum(x["gain"] for x in chosen) if chosen else -math.inf, -days, -len(chosen))
        if key > best_key:
            best, best_key = tuple(chosen), key
    return sorted(best, key=lambda x: -x["gain"])
