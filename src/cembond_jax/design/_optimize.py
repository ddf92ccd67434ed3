"""The design optimiser (optax Adam on bijector-mapped variables) and a brute-force grid.

docs/design.md §5. The loss is a deterministic function of the design (fixed posterior draws),
so the loop is plain gradient descent: Adam with an exponentially decaying step on ``u``,
stopped when the design, measured as its position within the bounds, moves less than
``xtol`` for ``patience`` consecutive steps.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from ._objectives import DesignProblem


@dataclasses.dataclass
class DesignResult:
    """Outcome of :func:`optimize_design` (``to_dict()`` is what ``design.json`` holds).

    Attributes:
        design: the optimum, ``{name: value}`` in physical units (T, RH lists with a schedule).
        report: objective value, its 5/50/95 % band over draws, constraints (exact, empirical).
        reference: the same report at the calibration's conditions.
        iterations: optimiser steps taken; converged: whether the stopping rule fired.
        loss_history: the loss at every step.
        in_bounds: whether every variable lies within its bounds.
        elapsed_s: wall time including compilation.
        outside_calibrated: the variables of the optimum outside the calibrated range of
            conditions (:meth:`DesignProblem.outside_calibrated`); empty when inside.
        calibrated_range: ``{name: [lo, hi]}`` of the calibrated series' conditions.
    """

    design: dict
    report: dict
    reference: dict
    iterations: int
    converged: bool
    loss_history: list
    in_bounds: bool
    elapsed_s: float
    settings: dict = dataclasses.field(default_factory=dict)
    outside_calibrated: list = dataclasses.field(default_factory=list)
    calibrated_range: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


JSON_KEYS = {"T": "T_C", "RH": "RH", "R": "R_mm", "flow": "flow", "time": "time_h"}
"""Design variable → its key in ``design.json``."""


def design_to_json(space, x: dict) -> dict:
    """Physical design as plain floats (T and RH as lists when scheduled)."""
    out = {}
    for name, key in JSON_KEYS.items():
        v = np.asarray(x[name], float)
        out[key] = v.tolist() if (space.steps > 1 and name in ("T", "RH")) else float(v.ravel()[0])
    if space.steps > 1:
        H = float(np.asarray(x["time"]))
        out["schedule_breaks_h"] = [H * k / space.steps for k in range(1, space.steps)]
    return out


def design_from_json(design: dict) -> dict:
    """The inverse of :func:`design_to_json`: ``{variable: value}`` of a result's design."""
    return {name: design[key] for name, key in JSON_KEYS.items()}


# Module-level jitted functions take the problem as an argument: problems of the same
# structure (variables, bounds, draws, objective) share one compilation in a process.
_vg_reverse = eqx.filter_jit(lambda pr, u: jax.value_and_grad(pr.loss)(u))
# diffrax's forward-mode adjoint needs forward-mode derivatives (there are few variables).
_vg_forward = eqx.filter_jit(lambda pr, u: (pr.loss(u), jax.jacfwd(pr.loss)(u)))
_grid_eval = eqx.filter_jit(
    lambda pr, pts: jax.vmap(lambda v: pr.loss_x(dict(zip(pr.space.vary, v, strict=True))))(pts)
)


def value_and_grad(problem: DesignProblem, u):
    """The loss and its gradient at ``u`` (reverse mode; forward mode for diffrax)."""
    f = _vg_forward if problem.solver == "diffrax" else _vg_reverse
    return f(problem, jnp.asarray(u, dtype=float))


def _value_and_grad(problem: DesignProblem):
    return lambda u: value_and_grad(problem, u)


def optimize_design(
    problem: DesignProblem,
    *,
    lr: float = 0.1,
    max_iter: int = 400,
    ftol: float = 1e-6,
    patience: int = 10,
    halvings: int = 5,
    progress: bool | None = None,
    u0=None,
) -> DesignResult:
    """Optimise the design with Adam (optax) from the reference conditions (eq. O7).

    Adam runs with step ``lr`` on the unconstrained variables; whenever the loss has not
    improved by a relative ``ftol`` for ``patience`` steps the step is halved, and after
    ``halvings`` halvings the design has converged. At a bound the sigmoid keeps the variable
    inside; the loop then stops once the approach no longer pays (within ~1e-5 of the range).

    Args:
        problem: the objective over designs and draws.
        lr: initial Adam step.
        max_iter: step budget (``converged`` is ``False`` when it runs out).
        ftol, patience, halvings: the stopping rule above.
        progress: a progress line on stderr (default: when stderr is a terminal).
        u0: start point (unconstrained); default the reference conditions moved inside bounds.
    """
    import optax

    if max_iter < 1:
        raise UserError(f"--iters must be >= 1, got {max_iter}")
    t0 = time.perf_counter()
    space = problem.space
    show = sys.stderr.isatty() if progress is None else progress
    vg = _value_and_grad(problem)
    opt = optax.inject_hyperparams(optax.adam)(learning_rate=lr, b2=0.9)
    u = space.start() if u0 is None else jnp.asarray(u0, dtype=float)
    state = opt.init(u)

    @jax.jit
    def step(u, state, g, lr_now):
        state.hyperparams["learning_rate"] = lr_now
        upd, state = opt.update(g, state, u)
        return optax.apply_updates(u, upd), state

    history = []
    best_u, best = u, math.inf
    stale, n_halved, lr_now = 0, 0, lr
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        val, g = vg(u)
        val = float(val)
        if not math.isfinite(val) or not np.all(np.isfinite(np.asarray(g))):
            raise UserError(f"design loss is not finite at step {it}: check bounds and target")
        history.append(val)
        if val < best - ftol * max(abs(best), 1e-3) or not math.isfinite(best):
            stale = 0
        else:
            stale += 1
        if val < best:
            best, best_u = val, u
        if stale >= patience:
            n_halved += 1
            lr_now *= 0.5
            stale = 0
            u = best_u  # restart the halved phase from the best point
            if n_halved >= halvings:
                converged = True
                break
        if show and (it % 10 == 0 or it == 1):
            print(
                f"\rdesign: step {it:4d}/{max_iter}  loss {val:.6g}  lr {lr_now:.2g}",
                end="",
                file=sys.stderr,
                flush=True,
            )
        u, state = step(u, state, g, jnp.asarray(lr_now))
    if show:
        print(file=sys.stderr)
    x = space.to_physical(best_u)
    report = problem.report(x)
    reference = problem.report(problem.reference_design(x))
    x_np = {k: np.asarray(v) for k, v in x.items()}
    return DesignResult(
        design=design_to_json(space, x_np),
        report=report,
        reference=reference,
        iterations=it,
        converged=converged,
        loss_history=history,
        in_bounds=space.in_bounds(x_np),
        elapsed_s=time.perf_counter() - t0,
        outside_calibrated=problem.outside_calibrated(x_np),
        calibrated_range={k: list(v) for k, v in problem.draws.calibrated},
    )


def grid_search(problem: DesignProblem, n: int = 41, chunk: int = 64) -> dict:
    """Brute force: the loss on an ``n``-point grid per varied variable (bounds included).

    Returns ``{"design": x_best, "loss": best, "grid": {name: values}, "losses": array,
    "elapsed_s": …}``. Only for scalar variables (no schedules): the grid has ``n^d`` points.
    """
    space = problem.space
    if space.steps > 1:
        raise UserError("grid search covers constant conditions only")
    t0 = time.perf_counter()
    axes = {}
    for name in space.vary:
        lo, hi = space.bounds[name]
        if name in ("R", "flow", "time"):
            axes[name] = np.exp(np.linspace(math.log(lo), math.log(hi), n))
        else:
            axes[name] = np.linspace(lo, hi, n)
    pts = np.array(list(itertools.product(*axes.values())))
    pad = (-len(pts)) % chunk
    padded = np.concatenate([pts, np.repeat(pts[:1], pad, axis=0)]) if pad else pts
    vals = np.concatenate(
        [
            np.asarray(_grid_eval(problem, jnp.asarray(padded[i : i + chunk])))
            for i in range(0, len(padded), chunk)
        ]
    )[: len(pts)]
    i = int(np.nanargmin(vals))
    return {
        "design": dict(zip(space.vary, pts[i].tolist(), strict=True)),
        "loss": float(vals[i]),
        "grid": {k: v.tolist() for k, v in axes.items()},
        "losses": vals.reshape([n] * len(space.vary)),
        "elapsed_s": time.perf_counter() - t0,
    }
