"""One call from parameters to the observable curves: I_c(t), σ/σ_L(t), r_T(t)."""

from __future__ import annotations

import equinox as eqx

from ._errors import UserError
from ._jax import jax, jnp
from ._params import Params
from .kinetics import radial_operator, solve_diffrax, solve_exact
from .kinetics._solution import front_position
from .strength import DEFAULT_SMOOTHING, strength_ratio_field, strength_ratio_front

SOLVERS = ("exact", "diffrax")
LAWS = ("field", "front")


class Simulation(eqx.Module):
    """Observable curves at the requested times (units: h, mm).

    Attributes:
        t: times (T,) in h.
        I_c: global crystallization index (T,).
        sigma_ratio: strength ratio σ^Y/σ^Y_L (T,).
        r_T: cementation front radius (T,) in mm.
        field: bond index at the nodes (T, N + 1).
        r: node radii (N + 1,) in mm.
        ok: ``False`` when the solver failed (outputs are then NaN).
    """

    t: jax.Array
    I_c: jax.Array
    sigma_ratio: jax.Array
    r_T: jax.Array
    field: jax.Array
    r: jax.Array
    ok: jax.Array


def simulate(
    params: Params,
    t_h,
    *,
    n_nodes: int | None = None,
    solver: str = "exact",
    law: str = "field",
    smoothing: float = DEFAULT_SMOOTHING,
    surface=None,
    **solver_options,
) -> Simulation:
    """Simulate drying and strength gain at times ``t_h`` (hours).

    Args:
        params: model parameters.
        t_h: output times (T,) in hours, ≥ 0 (ascending for ``solver="diffrax"``).
        n_nodes: number of radial cells N (default 64).
        solver: ``"exact"`` (eigen propagator, paper's surface law only) or ``"diffrax"``.
        law: ``"field"`` (exact field average, eq. S1) or ``"front"`` (paper's eq. S2).
        smoothing: Heaviside width ε (eq. B2); 0 is sharp. Used by ``law="field"``.
        surface: a surface history for ``solver="diffrax"`` (default: the paper's law).
        **solver_options: passed to :func:`solve_diffrax` (``rtol``, ``atol``, ``adjoint``…).

    Examples:
        >>> from cembond_jax import Params, simulate
        >>> sim = simulate(Params(i_T=0.9, D=17.0, t_T=9.0, k=7.0), [1.0, 18.0])
        >>> [round(float(x), 3) for x in sim.sigma_ratio]
        [1.0, 6.108]
    """
    if solver not in SOLVERS:
        raise UserError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if law not in LAWS:
        raise UserError(f"law must be one of {', '.join(LAWS)}, got {law!r}")
    if solver == "exact" and surface is not None:
        raise UserError("a custom surface history needs solver='diffrax'")
    op = radial_operator() if n_nodes is None else radial_operator(n_nodes)
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    if law == "front":
        # I_T = I_c(t_T) is needed as well: solve at t_T together with the outputs.
        t_all = jnp.sort(jnp.concatenate([t, jnp.atleast_1d(params.t_T)]))
    else:
        t_all = t

    if solver == "exact":
        sol = solve_exact(params, t_all, op)
    else:
        sol = solve_diffrax(params, t_all, op, surface=surface, **solver_options)

    if law == "front":
        I_T = jnp.interp(params.t_T, sol.t, sol.I_c)
        field = jax.vmap(lambda x: jnp.interp(t, sol.t, x), in_axes=1, out_axes=1)(sol.field)
        I_c = field @ op.weights
    else:
        field, I_c = sol.field, sol.I_c
    rho_T = front_position(field, op.rho, params.i_T)
    if law == "front":
        ratio = strength_ratio_front(I_c, rho_T, I_T, params.i_T, params.k)
    else:
        ratio = strength_ratio_field(field, op.weights, params.i_T, params.k, smoothing)
    return Simulation(
        t=t,
        I_c=I_c,
        sigma_ratio=ratio,
        r_T=rho_T * params.R,
        field=field,
        r=op.rho * params.R,
        ok=sol.ok,
    )
