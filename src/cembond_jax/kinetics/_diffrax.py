"""The MOL system integrated with diffrax (docs/model.md eq. M2), any surface history.

The ODE is solved in dimensionless time ``s = Dt/R²``: ``du/ds = A u + e g(s R²/D)``. The
operator is parameter-free; the parameters (``R²/D`` and the surface history) travel in
``args``, so the compiled solve is reused for every parameter value.
"""

from __future__ import annotations

import diffrax

from .._jax import jnp
from .._params import Params
from ._boundary import ExponentialSurface, PiecewiseRateSurface
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


def _vector_field(s, u, args):
    A, e, surface, time_scale = args
    return A @ u + e * surface(s * time_scale)


_TERM = diffrax.ODETerm(_vector_field)


def solve_diffrax(
    params: Params,
    t_h,
    op: RadialOperator | None = None,
    *,
    surface=None,
    rtol: float = 1e-7,
    atol: float = 1e-10,
    max_steps: int = 4096,
    adjoint: str = "forward",
    solver=None,
) -> KineticsSolution:
    """Integrate the MOL kinetics with an implicit adaptive solver (Kvaerno5 + PID).

    Args:
        params: model parameters (D and R set the time scale; i_T, t_T the default surface).
        t_h: output times (T,) in hours, ascending, ≥ 0.
        op: the MOL operator (default 64 cells).
        surface: surface history (a pytree called with hours); default the paper's law
            :class:`ExponentialSurface` with ``params.beta``. Breaks of a
            :class:`PiecewiseRateSurface` are stepped to exactly.
        rtol, atol: tolerances of the PID step-size controller.
        max_steps: step budget; exceeding it marks the solution as failed.
        adjoint: ``"forward"`` (forward-mode sensitivities, best with few parameters, and
            needed for ``jax.jvp``/``jacfwd``) or ``"reverse"`` (checkpointed reverse mode).
        solver: a diffrax solver (default ``Kvaerno5()``).

    Returns:
        A :class:`KineticsSolution`. A failed solve is not an exception: ``ok`` is ``False``
        and the outputs are NaN, so that a sampler can reject the proposal.
    """
    op = radial_operator() if op is None else op
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    surface = ExponentialSurface(params.beta) if surface is None else surface
    time_scale = params.time_scale
    s_out = t / time_scale
    jump_ts = None
    if isinstance(surface, PiecewiseRateSurface) and surface.t_breaks.size:
        jump_ts = surface.t_breaks / time_scale
    controller = diffrax.PIDController(rtol=rtol, atol=atol)
    if jump_ts is not None:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jump_ts)
    adj = {
        "forward": diffrax.ForwardMode(),
        "reverse": diffrax.RecursiveCheckpointAdjoint(),
    }[adjoint]
    s1 = s_out[-1]
    sol = diffrax.diffeqsolve(
        _TERM,
        diffrax.Kvaerno5() if solver is None else solver,
        t0=0.0,
        t1=s1,
        dt0=jnp.clip(0.1 * s1, 1e-12, 1e-4),
        y0=jnp.zeros(op.n),
        args=(op.A, op.e, surface, time_scale),
        saveat=diffrax.SaveAt(ts=s_out),
        stepsize_controller=controller,
        adjoint=adj,
        max_steps=max_steps,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    g = surface(t)
    field = jnp.concatenate([sol.ys, g[:, None]], axis=-1)
    field = jnp.where(ok, field, jnp.nan)
    return KineticsSolution(t=t, I_c=field @ op.weights, field=field, r=op.rho * params.R, ok=ok)

