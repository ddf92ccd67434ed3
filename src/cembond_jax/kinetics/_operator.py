"""Radial method-of-lines operator (docs/model.md eqs. M1–M4).

Nodes ``ρ_j = j/N``, ``j = 0..N``, on the dimensionless radius ``ρ = r/R``. Node ``N`` is the
surface, where the boundary value is imposed; nodes ``0..N−1`` are unknowns. Each node owns
the annulus between the midpoints ``ρ_{j±1/2}`` (the axis node owns the disc of radius
``h/2``, the surface node the outer half cell), so that

    V_j du_j/ds = F_{j+1/2} − F_{j−1/2},   F_{j+1/2} = ρ_{j+1/2} (u_{j+1} − u_j)/h,   (M1)

with ``V_j = (ρ_{j+1/2}² − ρ_{j−1/2}²)/2`` and ``F_{−1/2} = 0`` (symmetry). The global index is
the quadrature ``I = Σ_j w_j u_j`` with ``w_j = 2 V_j`` (M3), so that ``dI/ds`` equals the
surface flux exactly: the discrete I_c is the exact mean of the discrete field.

The operator ``A = M⁻¹K`` (``M = diag V``, ``K`` symmetric) is diagonalised once through the
symmetric matrix ``M^{-1/2} K M^{-1/2} = Q diag(−μ) Qᵀ`` (M4); it does not depend on any
parameter, because time is dimensionless.
"""

from __future__ import annotations

import functools

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp

DEFAULT_N = 64


class RadialOperator(eqx.Module):
    """The semi-discrete system ``du/ds = A u + e g(s)`` on ``n`` interior unknowns.

    Attributes:
        n: number of cells ``N`` (``N + 1`` nodes, the last one the surface).
        rho: node radii ``ρ_j`` (N + 1,), dimensionless.
        weights: quadrature weights ``w_j = 2V_j`` (N + 1,), summing to 1 (M3).
        A: operator on the unknowns (N, N).
        e: coupling of the surface value into the last unknown (N,).
        mu: decay rates ``μ_n > 0`` (N,), ascending: ``A = −P diag(μ) P⁻¹`` (M4).
        P: eigenvectors ``M^{-1/2} Q`` (N, N).
        a: coefficients ``P⁻¹ 1 = Qᵀ M^{1/2} 1`` (N,).
    """

    n: int = eqx.field(static=True)
    rho: jax.Array
    weights: jax.Array
    A: jax.Array
    e: jax.Array
    mu: jax.Array
    P: jax.Array
    a: jax.Array


@functools.lru_cache(maxsize=16)
def _build(n: int):
    h = 1.0 / n
    rho = np.arange(n + 1) * h
    half = np.concatenate([[0.0], (np.arange(n) + 0.5) * h, [1.0]])  # ρ_{j-1/2}, j=0..N+1
    vol = 0.5 * (half[1:] ** 2 - half[:-1] ** 2)  # (N+1,)
    # Conductances between node j and j+1 (j = 0..N-1): ρ_{j+1/2}/h.
    c = half[1:-1] / h
    K = np.zeros((n, n))
    for j in range(n):
        if j > 0:
            K[j, j - 1] += c[j - 1]
            K[j, j] -= c[j - 1]
        K[j, j] -= c[j]
        if j + 1 < n:
            K[j, j + 1] += c[j]
    V = vol[:n]
    A = K / V[:, None]
    e = np.zeros(n)
    e[-1] = c[n - 1] / V[-1]
    s = np.sqrt(V)
    Sym = K / s[:, None] / s[None, :]
    lam, Q = np.linalg.eigh(0.5 * (Sym + Sym.T))
    order = np.argsort(-lam)  # least negative first -> ascending decay rates
    mu = -lam[order]
    Q = Q[:, order]
    P = Q / s[:, None]
    a = Q.T @ s
    return rho, 2.0 * vol, A, e, mu, P, a


def radial_operator(n: int = DEFAULT_N) -> RadialOperator:
    """Build (and cache) the MOL operator with ``n`` cells (``n + 1`` nodes).

    Args:
        n: number of cells, ≥ 2. The default (64) keeps ``|ΔI_c| ≤ 1e-4`` against the
            continuum solution for surface rates b ≤ 12 (docs/model.md §4 has the table).
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 2:
        raise UserError(f"number of cells n_nodes must be an integer >= 2, got {n!r}")
    arrays = _build(int(n))
    # constants, also when built inside a trace (a scan body's closure may outlive it)
    with jax.ensure_compile_time_eval():
        return RadialOperator(int(n), *(jnp.asarray(x) for x in arrays))
