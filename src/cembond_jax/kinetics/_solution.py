"""Kinetics outputs and the cementation front (docs/model.md eq. S5)."""

from __future__ import annotations

import equinox as eqx

from .._jax import jax, jnp


class KineticsSolution(eqx.Module):
    """Solution of the drying kinetics at requested times.

    Attributes:
        t: times (T,) in hours.
        I_c: global crystallization index (T,), eq. M3.
        field: bond index ``i_c`` at the nodes (T, N + 1); the last column is the surface.
        r: node radii (N + 1,) in mm.
        ok: ``True`` when the solve succeeded (always for the exact propagator).
        t_onset: for a law whose onset is an output of the solve (the flux law, eq. K10),
            the time (h) at which the surface reaches ``i_T``; ``None`` otherwise.
        I_onset: the index ``I_c`` at that time, ``None`` otherwise.
    """

    t: jax.Array
    I_c: jax.Array
    field: jax.Array
    r: jax.Array
    ok: jax.Array
    t_onset: jax.Array | None = None
    I_onset: jax.Array | None = None

    def front_radius(self, i_T) -> jax.Array:
        """Front radius ``r_T(t)`` in mm where ``i_c = i_T`` (R before onset, 0 after)."""
        R = self.r[-1]
        return R * front_position(self.field, self.r / R, i_T)


def front_position(field, rho, i_T) -> jax.Array:
    """Dimensionless front ``ρ_T`` with ``i_c(ρ_T) = i_T`` by linear interpolation (eq. S5).

    The profile increases outwards (the surface leads), so the front sits after the last node
    below ``i_T``. Returns 1 while the whole sample is below ``i_T`` and 0 once the axis has
    reached it.

    Args:
        field: nodal profiles (..., N + 1), increasing in the last axis.
        rho: node radii (N + 1,) in [0, 1].
        i_T: transition index (broadcasts against ``field[..., 0]``).
    """
    i_T = jnp.asarray(i_T)[..., None]
    n1 = field.shape[-1]
    below = jnp.sum(field < i_T, axis=-1)
    j = jnp.clip(below - 1, 0, n1 - 2)
    u0 = jnp.take_along_axis(field, j[..., None], axis=-1)[..., 0]
    u1 = jnp.take_along_axis(field, j[..., None] + 1, axis=-1)[..., 0]
    du = u1 - u0
    frac = jnp.clip((i_T[..., 0] - u0) / jnp.where(du > 0, du, 1.0), 0.0, 1.0)
    rho_T = rho[j] + frac * (rho[j + 1] - rho[j])
    return jnp.where(below >= n1, 1.0, jnp.where(below == 0, 0.0, rho_T))
