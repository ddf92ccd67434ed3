"""The flux (Robin) law integrated with diffrax (docs/model.md eqs. M6, K10).

The same MOL system as the exact propagator, ``du/ds = M⁻¹ K_Bi u + M⁻¹ Bi e_N`` on the
``N + 1`` nodes (eq. M6), with the solver, step control and adjoints of
:func:`~cembond_jax.kinetics.mol_diffrax`. Two bases, as there (eq. M5):

* ``"nodal"`` integrates ``u`` with the dense operator; it shares nothing with the eigen
  propagator (the independent reference in the tests);
* ``"modal"`` (default) integrates ``c = P⁻¹u`` in the eigenbasis of eq. M7:
  ``dc/ds = −μ ⊙ c + Bi P_{N,·}`` (``P⁻¹ = PᵀM``), a diagonal Jacobian.

The onset (eq. K10) is found on the solver's dense output (:func:`dense_onset`): bisection
on the interpolated surface value, then one Newton step through the implicit function
theorem.
"""

from __future__ import annotations

import diffrax

from .._errors import UserError
from .._jax import jnp
from .._params import Params
from ._diffrax import _modal_solver
from ._flux import FluxSurface, _check_params, dense_onset, robin_matrix, robin_modes
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


def _affine(s, y, args):
    # dy/ds = L y + f: L the dense M⁻¹K_Bi (nodal) or the diagonal −μ (modal).
    decay, forcing = args
    return decay @ y + forcing if decay.ndim == 2 else decay * y + forcing


_AFFINE = diffrax.ODETerm(_affine)


def solve_flux_diffrax(
    params: Params,
    t_h,
    op: RadialOperator | None,
    surface: FluxSurface,
    *,
    rtol: float = 1e-7,
    atol: float = 1e-10,
    max_steps: int = 16384,
    adjoint: str = "forward",
    basis: str = "modal",
    solver=None,
    onset_iters: int = 60,
) -> KineticsSolution:
    """The flux law by diffrax (Kvaerno5 + PID); ``solve_diffrax(..., surface=FluxSurface)``.

    Args:
        params: ``i_T``, ``D``, ``R`` (no ``t_T``); surface: the law (``h`` in mm/h).
        t_h: output times (T,) in hours, ascending, ≥ 0.
        rtol, atol, max_steps, adjoint, solver: as for :func:`mol_diffrax`.
        basis: ``"modal"`` or ``"nodal"`` (module docstring).
        onset_iters: bisection steps on the dense output for the onset time.

    Returns:
        A :class:`KineticsSolution` with ``t_onset``/``I_onset``; when the surface has not
        reached ``i_T`` by the last output time, ``t_onset`` is that time and ``I_onset``
        the index there (then no output is past the onset, and the front law does not use
        it). A failed solve gives ``ok = False`` and NaN.
    """
    _check_params(params)
    op = radial_operator() if op is None else op
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    s_out = params.s(t)
    biot = surface.biot(params)
    V = 0.5 * op.weights
    if basis == "modal":
        modes = robin_modes(biot, op)
        args = (-modes.mu, biot * modes.P[-1])  # P⁻¹(Bi M⁻¹e_N) = Bi Pᵀe_N
        to_nodes = modes.P
        solver = _modal_solver() if solver is None else solver
    elif basis == "nodal":
        args = (robin_matrix(biot, op) / V[:, None], jnp.zeros(op.n + 1).at[-1].set(biot / V[-1]))
        to_nodes = jnp.eye(op.n + 1)
        solver = diffrax.Kvaerno5() if solver is None else solver
    else:
        raise UserError(f"basis must be 'modal' or 'nodal', got {basis!r}")
    adjoints = {"forward": diffrax.ForwardMode, "reverse": diffrax.RecursiveCheckpointAdjoint}
    if adjoint not in adjoints:
        raise UserError(f"adjoint must be 'forward' or 'reverse', got {adjoint!r}")
    s1 = s_out[-1]
    sol = diffrax.diffeqsolve(
        _AFFINE,
        solver,
        t0=0.0,
        t1=s1,
        dt0=jnp.clip(0.1 * s1, 1e-12, 1e-4),
        y0=jnp.zeros(op.n + 1),
        args=args,
        saveat=diffrax.SaveAt(ts=s_out, dense=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        adjoint=adjoints[adjoint](),
        max_steps=max_steps,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    field = jnp.where(ok, sol.ys @ to_nodes.T, jnp.nan)
    s_T = dense_onset(lambda s: to_nodes[-1] @ sol.evaluate(s), params.i_T, s1, onset_iters)
    I_T = op.weights @ (to_nodes @ sol.evaluate(s_T))
    return KineticsSolution(
        t=t, I_c=field @ op.weights, field=field, r=op.rho * params.R, ok=ok,
        t_onset=jnp.where(ok, s_T * params.time_scale, jnp.nan),
        I_onset=jnp.where(ok, I_T, jnp.nan),
    )

