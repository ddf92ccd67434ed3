"""Compressive strength from the crystallization field (docs/model.md §7).

Dependency direction: physics ← kinetics ← strength. All functions are pure and work on
batches (leading axes are broadcast).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from ._errors import UserError
from ._jax import jax, jnp
from .kinetics import front_position
from .physics import cemented_excess

DEFAULT_SMOOTHING = 0.002
"""Default width ε of the smoothed Heaviside (eq. B2), in units of the bond index."""


def strength_ratio_field(field, weights, i_T, k, eps: float = DEFAULT_SMOOTHING) -> jax.Array:
    """Exact field-average strength ratio (eq. S1, paper eq. sigmaY4).

    ``σ^Y/σ^Y_L = 1 + (k − 1)/(1 − i_T) ⟨(i_c − i_T) H_ε(i_c − i_T)⟩_area``, the average taken
    with the MOL quadrature weights. The average is non-linear in ``i_c``: it is taken over
    the profile, never from ``I_c``.

    Args:
        field: nodal profiles (..., N + 1).
        weights: quadrature weights (N + 1,) summing to 1 (``RadialOperator.weights``).
        i_T: transition index; k: bond strength ratio ``f_S/f_L``.
        eps: smoothing width (0 = the sharp Heaviside).
    """
    i_T = jnp.asarray(i_T)
    avg = cemented_excess(field, i_T[..., None], eps) @ weights
    return 1.0 + (k - 1.0) / (1.0 - i_T) * avg


def strength_ratio_front(I_c, rho_T, I_T, i_T, k) -> jax.Array:
    """The paper's front approximation (eq. S2, paper eq. sigmaY7 with ``I_T``).

    ``σ/σ_L = 1 + (1 − ρ_T²)(k − 1)/(1 − i_T)(I_c − I_T)``, ``ρ_T = r_T/R``, ``I_T = I_c(t_T)``.
    Using ``I_T`` rather than ``i_T`` keeps the ratio ≥ 1 at onset, since ``I_c(t_T) < i_T``.
    """
    return 1.0 + (1.0 - rho_T**2) * (k - 1.0) / (1.0 - i_T) * (I_c - I_T)


def third_regime_ratio(I_c, i_T, k) -> jax.Array:
    """Regime 3 (all bonds cemented): ``1 + (k − 1)/(1 − i_T)(I_c − i_T)`` (eq. S3)."""
    return 1.0 + (k - 1.0) / (1.0 - i_T) * (jnp.asarray(I_c) - i_T)


# --------------------------------------------------------------------------- the registry


@dataclasses.dataclass(frozen=True)
class StrengthLaw:
    """A strength law as every layer calls it.

    Attributes:
        ratio: ``ratio(field, weights, rho, i_T, k, *, I_T, smoothing)``: σ/σ_L (…,) from
            nodal profiles (…, N + 1), quadrature weights and node radii (N + 1,).
        needs_onset: the law needs ``I_T = I_c(t_T)`` (then passed as ``I_T``; else ``None``).
        equation: its number in docs/model.md.
    """

    ratio: Callable[..., jax.Array]
    needs_onset: bool
    equation: str


def _field_law(field, weights, rho, i_T, k, *, I_T, smoothing):
    return strength_ratio_field(field, weights, i_T, k, smoothing)


def _front_law(field, weights, rho, i_T, k, *, I_T, smoothing):
    rho_T = front_position(field, rho, i_T)
    return strength_ratio_front(field @ weights, rho_T, I_T, i_T, k)


STRENGTH_LAWS: dict[str, StrengthLaw] = {
    "field": StrengthLaw(_field_law, needs_onset=False, equation="S1"),
    "front": StrengthLaw(_front_law, needs_onset=True, equation="S2"),
}
"""Strength laws by name: ``simulate``, the calibration, predict and the CLIs look them up
here (docs/architecture.md shows how to add one)."""


def strength_law(name: str) -> StrengthLaw:
    """The registered law ``name``; a :class:`UserError` naming the choices otherwise."""
    if name not in STRENGTH_LAWS:
        raise UserError(f"law must be one of {', '.join(STRENGTH_LAWS)}, got {name!r}")
    return STRENGTH_LAWS[name]
