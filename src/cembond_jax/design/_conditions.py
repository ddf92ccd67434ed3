"""Design variables, their bounds and the bijectors that keep them there (docs/design.md §2).

The design is a point ``x`` in physical units: temperature ``T`` (°C), relative humidity
``RH``, sample radius ``R`` (mm), air-flow factor ``flow`` and time ``time`` (h). With a
schedule of ``K`` steps, ``T`` and ``RH`` are ``K``-vectors (piecewise constant in time). The
optimiser works on an unconstrained ``u``; each varied variable is mapped to its bounds by a
sigmoid, on a linear scale for ``T`` and ``RH`` and on a log scale for the positive ``R``,
``flow`` and ``time`` (eq. O1). A bound can therefore never be left, whatever the step.
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from ..physics import check_drying, water_activity_nacl

VARIABLES = ("T", "RH", "R", "flow", "time")
UNITS = {"T": "°C", "RH": "-", "R": "mm", "flow": "-", "time": "h"}
LOG_SCALE = {"T": False, "RH": False, "R": True, "flow": True, "time": True}
DEFAULT_BOUNDS = {
    "T": (10.0, 40.0),
    "RH": (0.10, 0.70),
    "R": (5.0, 25.0),
    "flow": (0.5, 4.0),
    "time": (0.1, 72.0),
}
SCHEDULED = ("T", "RH")


def parse_vary(text: str | None) -> tuple[str, ...]:
    """``"T,RH,R"`` → ``("T", "RH", "R")``, checked against :data:`VARIABLES`."""
    if text is None or not text.strip():
        return ()
    out = []
    for name in (s.strip() for s in text.split(",")):
        if not name:
            continue
        if name not in VARIABLES:
            raise UserError(
                f"--vary: unknown variable {name!r}; choose from {', '.join(VARIABLES)}"
            )
        if name in out:
            raise UserError(f"--vary: {name} given twice")
        out.append(name)
    return tuple(out)


def parse_assignments(text: str | None, option: str, *, pairs: bool) -> dict:
    """``"T=10:40,RH=0.2:0.6"`` (``pairs``) or ``"T=25,R=10"`` → dict of floats / pairs."""
    out: dict = {}
    if text is None or not text.strip():
        return out
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, sep, val = item.partition("=")
        name = name.strip()
        if not sep or name not in VARIABLES:
            raise UserError(
                f"{option}: expected NAME={'LO:HI' if pairs else 'VALUE'} with NAME "
                f"in {', '.join(VARIABLES)}, got {item!r}"
            )
        try:
            if pairs:
                lo, sep2, hi = val.partition(":")
                if not sep2:
                    raise ValueError
                v = (float(lo), float(hi))
                if not all(math.isfinite(x) for x in v):
                    raise ValueError
            else:
                v = float(val)
                if not math.isfinite(v):
                    raise ValueError
        except ValueError:
            raise UserError(f"{option}: bad value in {item!r}") from None
        out[name] = v
    return out


def within_calibrated(vary, bounds: dict, fixed: dict, calibrated: dict) -> dict:
    """``--within-calibrated``: the bounds of the varied variables intersected with the
    calibrated range of conditions (``{name: (lo, hi)}``); a fixed variable must lie in it.

    Raises:
        UserError: a varied variable calibrated at one value only, bounds that miss the
            calibrated range, or a fixed value outside it.
    """
    out = dict(bounds)
    for name, (lo, hi) in calibrated.items():
        u = UNITS[name] if UNITS[name] != "-" else ""
        if name in vary:
            b_lo, b_hi = bounds.get(name, DEFAULT_BOUNDS[name])
            if not lo < hi:
                raise UserError(f"--within-calibrated: {name} was calibrated at {lo:g} {u} "
                                "only, so it cannot vary inside the calibrated range (remove "
                                "it from --vary)".replace("  ", " "))
            n_lo, n_hi = max(b_lo, lo), min(b_hi, hi)
            if not n_lo < n_hi:
                raise UserError(f"--within-calibrated: the bounds {name}={b_lo:g}:{b_hi:g} "
                                f"miss the calibrated range {lo:g}-{hi:g}")
            out[name] = (n_lo, n_hi)
        elif name in fixed:
            v, tol = float(fixed[name]), 1e-9 * max(abs(lo), abs(hi), 1.0)
            if not lo - tol <= v <= hi + tol:
                raise UserError(f"--within-calibrated: {name} = {v:g} {u} lies outside the "
                                f"calibrated range {lo:g}-{hi:g}".replace("  ", " "))
    return out


class DesignSpace(eqx.Module):
    """Which variables vary, within which bounds; the others are fixed (eq. O1).

    Attributes:
        vary: names of the varied variables, in the order of ``u``.
        bounds: ``{name: (lo, hi)}`` for every variable (physical units).
        fixed: ``{name: value}`` for every variable (the start point of varied ones).
        steps: schedule steps K (1 = constant conditions).
    """

    vary: tuple[str, ...] = eqx.field(static=True)
    _bounds: tuple = eqx.field(static=True)
    _fixed: tuple = eqx.field(static=True)
    steps: int = eqx.field(static=True, default=1)

    # Stored as tuples so that the space is hashable (a static part of jitted problems).
    @property
    def bounds(self) -> dict:
        return dict(self._bounds)

    @property
    def fixed(self) -> dict:
        return dict(self._fixed)

    def __init__(self, vary, bounds=None, fixed=None, steps: int = 1):
        vary = tuple(vary)
        for name in vary:
            if name not in VARIABLES:
                raise UserError(f"unknown design variable {name!r}")
        if not vary:
            raise UserError("nothing to vary: give at least one of " + ", ".join(VARIABLES))
        if not isinstance(steps, (int, np.integer)) or steps < 1:
            raise UserError(f"--schedule-steps must be an integer >= 1, got {steps!r}")
        b = dict(DEFAULT_BOUNDS)
        b.update(bounds or {})
        for name, (lo, hi) in b.items():
            if not lo < hi:
                raise UserError(f"--bounds: {name} needs lo < hi, got {lo:g}:{hi:g}")
            if LOG_SCALE[name] and lo <= 0:
                raise UserError(f"--bounds: {name} must be > 0, got {lo:g}:{hi:g}")
        if not (0.0 <= b["T"][0] and b["T"][1] <= 60.0):
            raise UserError(f"--bounds: T must lie in 0-60 °C, got {b['T'][0]:g}:{b['T'][1]:g}")
        fx = {"T": 20.0, "RH": 0.43, "R": 12.5, "flow": 1.0, "time": 8.0}
        fx.update(fixed or {})
        for name in VARIABLES:
            lo, hi = b[name]
            if name in vary:
                # Start inside the bounds, away from them (the sigmoid is flat there).
                lo_in = lo + 0.05 * (hi - lo)
                hi_in = hi - 0.05 * (hi - lo)
                fx[name] = float(min(max(fx[name], lo_in), hi_in))
        # No drying at RH >= a_w: check the worst case the bounds allow (a_w falls with T).
        T_hi = b["T"][1] if "T" in vary else fx["T"]
        RH_hi = b["RH"][1] if "RH" in vary else fx["RH"]
        if RH_hi >= float(water_activity_nacl(T_hi)):
            where = "--bounds RH" if "RH" in vary else "RH"
            raise UserError(
                f"{where} {RH_hi:.2f} ≥ water activity of saturated NaCl brine "
                f"a_w({T_hi:g} °C)={float(water_activity_nacl(T_hi)):.3f}: the brine does not dry"
            )
        check_drying(fx["T"], fx["RH"], fx["flow"])
        for name in ("R", "time"):
            if not fx[name] > 0:
                raise UserError(f"{name} must be > 0, got {fx[name]:g}")
        self.vary = vary
        self._bounds = tuple((k, (float(b[k][0]), float(b[k][1]))) for k in VARIABLES)
        self._fixed = tuple((k, float(fx[k])) for k in VARIABLES)
        self.steps = int(steps)

    def size(self, name: str) -> int:
        return self.steps if name in SCHEDULED else 1

    @property
    def n(self) -> int:
        """Length of the unconstrained vector ``u``."""
        return sum(self.size(v) for v in self.vary)

    def _split(self, vec):
        out, i = {}, 0
        for name in self.vary:
            m = self.size(name)
            out[name] = vec[i : i + m]
            i += m
        return out

    def to_physical(self, u) -> dict:
        """``u`` (n,) → design ``{name: value}`` (sigmoid bijector, eq. O1)."""
        x = {}
        for name, uv in self._split(jnp.asarray(u)).items():
            lo, hi = self.bounds[name]
            z = jax.nn.sigmoid(uv)
            if LOG_SCALE[name]:
                x[name] = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * z)
            else:
                x[name] = lo + (hi - lo) * z
        return self.complete(x)

    def to_unconstrained(self, x: dict):
        """Inverse of :meth:`to_physical` for the varied variables (strictly inside bounds)."""
        parts = []
        for name in self.vary:
            lo, hi = self.bounds[name]
            v = np.broadcast_to(np.asarray(x[name], float), (self.size(name),))
            if LOG_SCALE[name]:
                z = (np.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
            else:
                z = (v - lo) / (hi - lo)
            z = np.clip(z, 1e-9, 1 - 1e-9)
            parts.append(np.log(z) - np.log1p(-z))
        return jnp.asarray(np.concatenate(parts))

    def complete(self, x: dict) -> dict:
        """Fill in fixed values; ``T`` and ``RH`` as (K,) vectors, the others as scalars."""
        out = {}
        for name in VARIABLES:
            v = x[name] if name in x else jnp.asarray(self.fixed[name], dtype=float)
            v = jnp.asarray(v, dtype=float)
            if name in SCHEDULED:
                v = jnp.broadcast_to(jnp.ravel(v), (self.steps,)) if v.size <= self.steps else v
            else:
                v = jnp.reshape(v, ())
            out[name] = v
        return out

    def start(self):
        """The unconstrained start point: the fixed (reference) values, moved inside bounds."""
        return self.to_unconstrained({n: self.fixed[n] for n in self.vary})

    def in_bounds(self, x: dict) -> bool:
        """Whether every varied variable of ``x`` lies within its bounds (inclusive)."""
        for name in self.vary:
            lo, hi = self.bounds[name]
            v = np.asarray(x[name], float)
            tol = 1e-12 * max(abs(lo), abs(hi), 1.0)
            if np.any(v < lo - tol) or np.any(v > hi + tol):
                return False
        return True
