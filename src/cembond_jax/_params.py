"""Parameter groups, with units and checks.

Units at the edges: hours (h), millimetres (mm), mm²/h, newtons per metre for surface
tension, degrees for angles. Inside the kinetics everything is dimensionless
(``s = D t / R²``, eq. K4 of docs/model.md).
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np

from ._errors import UserError
from ._jax import jax, jnp


def _concrete(x) -> bool:
    """True when ``x`` holds a value we can check now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def _check(name: str, value, *, lo=None, hi=None, lo_open=True, hi_open=True, unit="") -> None:
    if not _concrete(value):
        return
    arr = np.asarray(value, dtype=float)
    unit_s = f" {unit}" if unit else ""
    for v in np.atleast_1d(arr).ravel():
        if not math.isfinite(v):
            raise UserError(f"parameter {name} must be finite, got {v}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            rel = ">" if lo_open else ">="
            raise UserError(f"parameter {name} must be {rel} {lo}{unit_s}, got {v:g}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            rel = "<" if hi_open else "<="
            raise UserError(f"parameter {name} must be {rel} {hi}{unit_s}, got {v:g}")


class Params(eqx.Module):
    """Kinetic and bond parameters of the model (docs/model.md §1–§3).

    Attributes:
        i_T: bond crystallization index at which a bond turns solid, in (0, 1) (–).
        D: effective diffusion coefficient of the crystallization index (mm²/h).
        t_T: time at which the surface bonds reach ``i_T`` (h), the paper's law (eq. K2);
            ``None`` (the default) for the flux law (eq. K8), whose onset follows from the
            model.
        k: bond strength ratio ``f_S / f_L`` (–), ≥ 1. Calibrated values are an *effective*
            macroscopic ratio (physics-notes §2.4): they absorb the rolling strength of
            solid bonds.
        R: sample radius (mm).

    Any field may be a JAX array (for ``vmap`` over parameter sets). Concrete values are
    checked at construction; traced values (inside ``jit``/``grad``) are not.

    Examples:
        >>> p = Params(i_T=0.9, D=17.0, t_T=9.0, k=7.0, R=12.5)
        >>> round(float(p.beta), 4)
        0.2558
    """

    i_T: jax.Array | float
    D: jax.Array | float
    t_T: jax.Array | float | None = None
    k: jax.Array | float = 7.0
    R: jax.Array | float = 12.5

    def __check_init__(self):
        _check("i_T", self.i_T, lo=0.0, hi=1.0)
        _check("D", self.D, lo=0.0, unit="mm^2/h")
        if self.t_T is not None:
            _check("t_T", self.t_T, lo=0.0, unit="h")
        _check("k", self.k, lo=1.0, lo_open=False)
        _check("R", self.R, lo=0.0, unit="mm")

    @property
    def beta(self) -> jax.Array:
        """Surface rate ``β = −ln(1 − i_T)/t_T`` (1/h), eq. K2."""
        if self.t_T is None:
            raise UserError("the paper's surface law needs t_T (Params(..., t_T=...)); "
                            "only the flux law (FluxSurface) goes without")
        return -jnp.log1p(-jnp.asarray(self.i_T)) / self.t_T

    @property
    def time_scale(self) -> jax.Array:
        """Diffusion time ``R²/D`` (h): ``t = s · R²/D``, eq. K4."""
        return jnp.asarray(self.R) ** 2 / self.D

    @property
    def b(self) -> jax.Array:
        """Dimensionless surface rate ``b = β R²/D = −ln(1 − i_T) R²/(D t_T)``, eq. K5."""
        return self.beta * self.time_scale

    def s(self, t_h) -> jax.Array:
        """Dimensionless time ``s = D t/R²`` for times ``t_h`` in hours, eq. K4."""
        return jnp.asarray(t_h) / self.time_scale


def _grain_check(d, w):
    d = np.asarray(d, dtype=float)
    w = np.asarray(w, dtype=float)
    if d.ndim != 1 or d.size == 0 or d.shape != w.shape:
        raise UserError("grain sizes and weights must be equal-length 1-D lists")
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise UserError(f"grain diameters must be finite and > 0 mm, got {d.tolist()}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise UserError(f"grain weights must be finite, >= 0 and not all 0, got {w.tolist()}")
    return d, w / w.sum()


class Grains(eqx.Module):
    """A grain size distribution by number: diameters ``d`` (mm) with number fractions ``w``.

    Build one with :meth:`single`, :meth:`sieve` or :meth:`weighted`.
    """

    d: np.ndarray
    w: np.ndarray

    @classmethod
    def single(cls, d_mm: float) -> Grains:
        """Monodisperse grains of diameter ``d_mm``."""
        d, w = _grain_check([d_mm], [1.0])
        return cls(d=d, w=w)

    @classmethod
    def weighted(cls, d_mm, weights, *, by: str = "number") -> Grains:
        """Discrete sizes with weights, given ``by`` number or by ``"mass"``."""
        d, w = _grain_check(d_mm, weights)
        if by == "mass":
            w = w / d**3
            w = w / w.sum()
        elif by != "number":
            raise UserError(f"grain weights 'by' must be 'number' or 'mass', got {by!r}")
        return cls(d=d, w=w)

    @classmethod
    def sieve(cls, d_min_mm: float, d_max_mm: float, *, by: str = "mass", n: int = 64) -> Grains:
        """Sizes uniformly distributed between two sieves, by mass (default) or by number.

        Uniform by mass means a number density ∝ d⁻³ on [d_min, d_max]; the moments are taken
        with an ``n``-point Gauss–Legendre rule (exact to rounding for these densities).
        """
        if not (0 < d_min_mm < d_max_mm) or not math.isfinite(d_max_mm):
            raise UserError(
                f"sieve range must satisfy 0 < d_min < d_max, got {d_min_mm}, {d_max_mm} mm"
            )
        x, gw = np.polynomial.legendre.leggauss(n)
        d = 0.5 * (d_max_mm - d_min_mm) * x + 0.5 * (d_max_mm + d_min_mm)
        dens = {"mass": d**-3.0, "number": np.ones_like(d)}.get(by)
        if dens is None:
            raise UserError(f"sieve 'by' must be 'mass' or 'number', got {by!r}")
        return cls(*_grain_check(d, gw * dens))

    @property
    def mean_d(self) -> float:
        """Number-mean diameter ⟨d⟩ (mm)."""
        return float(np.sum(self.w * self.d))

    @property
    def mean_d3(self) -> float:
        """Number-mean cubed diameter ⟨d³⟩ (mm³)."""
        return float(np.sum(self.w * self.d**3))


class Packing(eqx.Module):
    """Packing and wetting data for upscaling bond forces to strength (eqs. U1–U4).

    Attributes:
        grains: grain size distribution.
        z: coordination number (–).
        phi: solid fraction (–).
        friction_deg: internal friction angle φ_f (degrees).
        gamma: surface tension of the brine (N/m); 0.082 for saturated NaCl brine.
        theta_deg: contact angle (degrees).
    """

    grains: Grains
    z: float = 6.0
    phi: float = 0.6
    friction_deg: float = 30.0
    gamma: float = 0.082
    theta_deg: float = 0.0

    def __check_init__(self):
        _check("z", self.z, lo=0.0)
        _check("phi", self.phi, lo=0.0, hi=1.0)
        _check("friction_deg", self.friction_deg, lo=0.0, hi=90.0, unit="deg")
        _check("gamma", self.gamma, lo=0.0, unit="N/m")
        _check("theta_deg", self.theta_deg, lo=0.0, hi=90.0, lo_open=False, unit="deg")
