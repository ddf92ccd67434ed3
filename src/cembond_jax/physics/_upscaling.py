"""From bond forces to compressive strength (docs/model.md §6, paper eqs. sigmaY2, sigmaYL)."""

from __future__ import annotations

import math

import numpy as np

from .._params import Packing


def upscaling_prefactor(packing: Packing) -> float:
    """``(2/π) z φ sinφ_f/(1 − sinφ_f) ⟨d⟩/⟨d³⟩`` in mm⁻² (eq. U1).

    Multiplying a mean bond threshold in newtons gives σ^Y in N/mm² (MPa).
    For z = 6, φ = 0.6, φ_f = 30° the dimensionless part is 7.2/π ≈ 2.29.
    """
    sf = math.sin(math.radians(packing.friction_deg))
    g = packing.grains
    return 2.0 / math.pi * packing.z * packing.phi * sf / (1.0 - sf) * g.mean_d / g.mean_d3


def mean_capillary_force(packing: Packing) -> float:
    """Mean capillary threshold ⟨f_L⟩ in newtons over random pairs of grains (eq. U2).

    Each contact between diameters ``d_i``, ``d_j`` has ``f_L = 2πγcosθ · 2a_ia_j/(a_i + a_j)``
    (eq. B3 with the Derjaguin radius); pairs are drawn independently by number — a stated
    assumption for polydisperse packings.
    """
    g = packing.grains
    a = 0.5 * g.d
    a_eff = 2.0 * np.outer(a, a) / np.add.outer(a, a)
    mean_a = float(g.w @ a_eff @ g.w)
    cos = math.cos(math.radians(packing.theta_deg))
    return 2.0 * math.pi * packing.gamma * cos * mean_a * 1e-3


def sigma_L_kPa(packing: Packing) -> float:
    """Capillary compressive strength σ^Y_L in kPa from grain and wetting data (eq. U3).

    Examples:
        >>> from cembond_jax import Grains, Packing
        >>> round(sigma_L_kPa(Packing(grains=Grains.single(0.6))), 3)
        0.984
    """
    return upscaling_prefactor(packing) * mean_capillary_force(packing) * 1e3


def sigma_from_load_kPa(F_N, diameter_mm):
    """Unconfined compressive strength ``σ^Y = 4F/(πd²)`` in kPa (eq. U4)."""
    return 4.0 * np.asarray(F_N) / (math.pi * np.asarray(diameter_mm) ** 2) * 1e3
