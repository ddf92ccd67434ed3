"""One call from parameters to the observable curves: I_c(t), σ/σ_L(t), r_T(t)."""

from __future__ import annotations

import equinox as eqx
import numpy as np

from ._errors import UserError
from ._jax import jax, jnp, traced_floats
from ._params import Params
from .kinetics import (
    ConstantDiffusion,
    DiffusionLaw,
    FluxSurface,
    SurfaceLaw,
    front_position,
    kinetics_solver,
    radial_operator,
)
from .strength import DEFAULT_SMOOTHING, strength_law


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
        t_onset: the flux law's onset time (h), when the surface reaches ``i_T`` (eq. K10);
            ``None`` for a prescribed surface (where it is ``params.t_T``).
    """

    t: jax.Array
    I_c: jax.Array
    sigma_ratio: jax.Array
    r_T: jax.Array
    field: jax.Array
    r: jax.Array
    ok: jax.Array
    t_onset: jax.Array | None = None


def simulate(
    params: Params,
    t_h,
    *,
    n_nodes: int | None = None,
    solver: str = "exact",
    law: str = "field",
    smoothing: float = DEFAULT_SMOOTHING,
    surface: SurfaceLaw | None = None,
    diffusion: DiffusionLaw | None = None,
    **solver_options,
) -> Simulation:
    """Simulate drying and strength gain at times ``t_h`` (hours).

    Args:
        params: model parameters.
        t_h: output times (T,) in hours, ≥ 0 (ascending for ``solver="diffrax"``).
        n_nodes: number of radial cells N (default 64).
        solver: a name of :data:`~cembond_jax.kinetics.SOLVERS`: ``"exact"`` (eigen
            propagator, eqs. E1/SC3) or ``"diffrax"`` (eq. M2).
        law: a name of :data:`~cembond_jax.strength.STRENGTH_LAWS`: ``"field"`` (exact
            field average, eq. S1) or ``"front"`` (paper's eq. S2).
        smoothing: Heaviside width ε (eq. B2); 0 is sharp. Used by ``law="field"``.
        surface: a :class:`~cembond_jax.kinetics.SurfaceLaw` in hours (default: the paper's
            law, eq. K2), or a :class:`~cembond_jax.kinetics.FluxSurface` (the flux/Robin
            law, eq. K8; ``params`` then have no ``t_T``: the front law's onset index is
            the model's own, eq. K10).
        diffusion: a :class:`~cembond_jax.kinetics.DiffusionLaw` (default constant ``D``,
            eq. K1); :class:`~cembond_jax.kinetics.CloggingDiffusion` (eq. K11, with
            ``D₀ = params.D``) needs ``solver="diffrax"`` and takes either surface law.
        **solver_options: passed to :func:`solve_diffrax` (``rtol``, ``atol``, ``adjoint``…).

    Examples:
        >>> from cembond_jax import Params, simulate
        >>> sim = simulate(Params(i_T=0.9, D=17.0, t_T=9.0, k=7.0), [1.0, 18.0])
        >>> [round(float(x), 3) for x in sim.sigma_ratio]
        [1.0, 6.108]
    """
    solve = kinetics_solver(solver)
    strength = strength_law(law)
    if solver == "exact" and solver_options:
        raise UserError(f"solver options {', '.join(solver_options)} need solver='diffrax'")
    if isinstance(diffusion, ConstantDiffusion):
        diffusion = None
    if diffusion is not None and solver == "exact":
        raise UserError(f"diffusion law {type(diffusion).__name__} has no exact solution: "
                        "pass solver='diffrax'")
    if (params.t_T is None and not isinstance(surface, FluxSurface)
            and (surface is None or strength.needs_onset)):
        raise UserError("the paper's surface law (and the front law on a prescribed "
                        "surface) needs t_T; pass surface=FluxSurface(h) for the flux law")
    # One compiled program per call signature (shapes, solver, law, settings): run op by op,
    # a first call and its gradient compiled every primitive apart (the README's example
    # took 5.0 s and 8.1 s, now 0.9 s and 2.8 s; docs/performance.md §9). The parameters and
    # the laws' numbers are traced, so that new values reuse the program; the settings are
    # Python scalars, fixed in it (a NumPy scalar would be traced as an array).
    params, surface, diffusion = traced_floats((params, surface, diffusion))
    opts = {k: _setting(v) for k, v in solver_options.items()}
    if diffusion is not None:
        opts["diffusion"] = diffusion
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    return _simulate(params, t, _setting(n_nodes), solve, strength, _setting(smoothing),
                     surface, opts)


def _setting(x):
    """A setting given as a concrete NumPy or JAX scalar, as the Python scalar (a static
    argument of the compiled program); anything else as it is."""
    if isinstance(x, np.generic) or (isinstance(x, np.ndarray | jax.Array) and x.ndim == 0
                                     and not isinstance(x, jax.core.Tracer)):
        return x.item()
    return x


@eqx.filter_jit
def _simulate(params, t, n_nodes, solve, strength, smoothing, surface, solver_options):
    """The arrays of :func:`simulate`, compiled (its argument checks run before; those of
    the solvers, on their options, run as it is traced, with the same ``UserError``s)."""
    op = radial_operator() if n_nodes is None else radial_operator(n_nodes)
    if isinstance(surface, FluxSurface):
        # The onset index I_c(t_T) is an output of the solve (eq. K10).
        sol = solve(params, t, op, surface=surface, **solver_options)
        return _observables(params, t, op, sol.field, sol.ok, strength, sol.I_onset, smoothing,
                            t_onset=sol.t_onset)
    if strength.needs_onset:
        # I_T = I_c(t_T) is needed as well: solve at t_T together with the outputs.
        t_all = jnp.sort(jnp.concatenate([t, jnp.atleast_1d(params.t_T)]))
    else:
        t_all = t

    sol = solve(params, t_all, op, surface=surface, **solver_options)

    if strength.needs_onset:
        I_T = jnp.interp(params.t_T, sol.t, sol.I_c)
        field = jax.vmap(lambda x: jnp.interp(t, sol.t, x), in_axes=1, out_axes=1)(sol.field)
    else:
        I_T, field = None, sol.field
    return _observables(params, t, op, field, sol.ok, strength, I_T, smoothing)


def _observables(params, t, op, field, ok, strength, I_T, smoothing, t_onset=None):
    """``I_c`` (eq. M3), the front (eq. S5) and the strength law on the nodal ``field``."""
    I_c = field @ op.weights
    rho_T = front_position(field, op.rho, params.i_T)
    ratio = strength.ratio(field, op.weights, op.rho, params.i_T, params.k, I_T=I_T,
                           smoothing=smoothing)
    return Simulation(
        t=t,
        I_c=I_c,
        sigma_ratio=ratio,
        r_T=rho_T * params.R,
        field=field,
        r=op.rho * params.R,
        ok=ok,
        t_onset=t_onset,
    )
