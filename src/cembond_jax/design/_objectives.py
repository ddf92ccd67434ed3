"""Design objectives over a fixed set of posterior draws (docs/design.md §4, eqs. O2–O6, O8).

For every draw ``i`` the design ``x`` gives kinetics (eqs. D6–D7, SC1–SC3; under the flux law
eqs. D9, SC4 and model.md E5) and a strength curve
``S_i(t) = σ/σ_L`` (the exact field average, model.md eq. S1). Three objectives:

- ``min-time``: the shortest drying time ``t`` with ``P(S(t) ≥ target) ≥ p``. Strength grows
  monotonically in time, so each draw has a crossing time ``t_i`` (``S_i(t_i) = target``) and
  ``P(S(t) ≥ target) = #{t_i ≤ t}/n``: the answer is the ``p``-quantile of ``t_i`` (eq. O3). No
  constraint is left; we minimise a soft quantile of ``ln t_i`` (eq. O2).
- ``max-strength``: the largest strength reached with probability ``p`` at time ``t``: the
  ``(1 − p)``-quantile of ``S_i(t)``, maximised through its soft version on ``ln S_i``,
  extended below onset so that it has a gradient there (eq. O4).
- ``uniform``: the smallest radial spread (area-weighted standard deviation) of ``i_c`` at
  time ``t``, averaged over draws (eq. O5), optionally with ``P(S(t) ≥ target) ≥ p``, i.e.
  ``q_p(ln t_i) ≤ ln t``, added as a quadratic penalty (eq. O6).

Optionally a linear conditioning cost ``Σ_v w_v x_v`` is added to any of them (eq. O8): all
three objectives improve monotonically with drying speed, so without a cost (or bounds the
user imposes) their optima sit on bounds; the cost states the trade-off explicitly.

The soft quantile (eq. O2) solves ``mean σ((q − x_i)/τ) = p`` for ``q`` (bisection, then one
Newton step whose derivative is the implicit-function one), so it is smooth in the draws;
reports give the exact empirical quantile and probability at the optimum.
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from .._params import Params
from ..kinetics import SOLVERS, exact_field, radial_operator
from ..physics import DryingMap
from ..strength import strength_law
from ._conditions import UNITS, VARIABLES, DesignSpace
from ._posterior import PosteriorDraws
from ._schedule import Schedule, piecewise_states, solve_schedule

OBJECTIVES = ("min-time", "max-strength", "uniform")
T_MIN_H = 1e-3  # lower end of the crossing-time bracket (h)


def soft_quantile(x, p, tau: float, iters: int = 60):
    """Smooth ``p``-quantile of ``x`` (n,): the root ``q`` of ``mean σ((q − x)/τ) = p`` (eq. O2).

    Tends to the empirical quantile as ``τ → 0``; its gradient is the implicit-function one.

    Examples:
        >>> import jax.numpy as jnp
        >>> round(float(soft_quantile(jnp.arange(101.0), 0.5, 0.1)), 6)
        50.0
    """
    x = jnp.asarray(x)
    xs = jax.lax.stop_gradient(x)

    def F(q, xv):
        return jnp.mean(jax.nn.sigmoid((q - xv) / tau)) - p

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        up = F(mid, xs) >= 0
        return jnp.where(up, lo, mid), jnp.where(up, mid, hi)

    lo, hi = jax.lax.fori_loop(0, iters, body, (xs.min() - 40 * tau, xs.max() + 40 * tau))
    q_b = 0.5 * (lo + hi)
    slope = jax.grad(F)(q_b, xs)
    return q_b - F(q_b, x) / slope


def empirical_quantile_time(t, p) -> float:
    """The shortest time with ``#{t_i ≤ t}/n ≥ p``: the ⌈p n⌉-th smallest ``t_i`` (eq. O3)."""
    t = np.sort(np.asarray(t, float))
    return float(t[max(math.ceil(p * t.size - 1e-9), 1) - 1])


def empirical_lower_strength(s, p) -> float:
    """The largest value ``v`` with ``#{S_i ≥ v}/n ≥ p``: the ⌈p n⌉-th largest ``S_i`` (eq. O4)."""
    s = np.sort(np.asarray(s, float))[::-1]
    return float(s[max(math.ceil(p * s.size - 1e-9), 1) - 1])


def probability_mc_se(prob: float, n: int) -> float:
    """Monte Carlo standard error of a probability estimated from ``n`` draws (eq. O9):
    the binomial ``√(p̃(1 − p̃)/n)`` with ``p̃ = (k + 1)/(n + 2)``, so that 0 and 1 (all or
    no draws) do not claim an exact answer."""
    k = round(prob * n)
    pt = (k + 1) / (n + 2)
    return math.sqrt(pt * (1 - pt) / n)


def _band(v) -> list[float]:
    return [float(q) for q in np.percentile(np.asarray(v, float), [5.0, 50.0, 95.0])]


class DesignProblem(eqx.Module):
    """An objective over designs ``x`` (physical units) and a fixed set of posterior draws.

    Attributes:
        draws: the posterior draws (their reference conditions define ``dmap``'s reference).
        space: the design variables and bounds.
        objective: ``"min-time"`` | ``"max-strength"`` | ``"uniform"``.
        target_ratio: target strength ratio σ/σ_L (``min-time``; optional for ``uniform``).
        target_kPa: target strength in kPa instead (needs ``sigma_L_kPa`` in the posterior).
        prob: the probability ``p`` of the target (or of the reported strength).
        dmap: conditions → kinetics mapping.
        solver: ``"exact"`` (piecewise eigen propagator, default) or ``"diffrax"``.
        tau: soft-quantile width, in log units (0.02 = 2 % in time or strength).
        penalty: weight of the strength constraint of ``uniform`` (eq. O6).
        n_nodes: MOL cells (default: the calibration's, ``draws.n_nodes``).
        smoothing: Heaviside width of the strength law (model.md eq. B2; default the
            calibration's).
        n_grid: output times of the diffrax path for crossing times (log-spaced).
        cost: ``{name: weight}``: a linear conditioning cost ``Σ_v w_v · x_v`` added to the
            loss, in the loss's units (eq. O8; ``x_v`` averaged over schedule steps). A
            positive weight penalises high values (heating, flow), a negative one low values
            (dry air). Empty (the default): no cost.
    """

    draws: PosteriorDraws
    space: DesignSpace
    dmap: DryingMap
    op: object
    objective: str = eqx.field(static=True)
    target_ratio: float | None = eqx.field(static=True)
    target_kPa: float | None = eqx.field(static=True)
    prob: float = eqx.field(static=True)
    solver: str = eqx.field(static=True)
    tau: float = eqx.field(static=True)
    penalty: float = eqx.field(static=True)
    smoothing: float = eqx.field(static=True)
    law: str = eqx.field(static=True)
    n_grid: int = eqx.field(static=True)
    diffrax_options: tuple = eqx.field(static=True)
    cost: tuple = eqx.field(static=True)

    def __init__(
        self,
        draws: PosteriorDraws,
        space: DesignSpace,
        objective: str = "min-time",
        *,
        target_ratio=None,
        target_kPa=None,
        prob: float = 0.9,
        dmap: DryingMap | None = None,
        solver: str = "exact",
        tau: float = 0.02,
        penalty: float = 1e3,
        n_nodes: int | None = None,
        smoothing: float | None = None,
        n_grid: int = 128,
        diffrax_options: dict | None = None,
        cost: dict | None = None,
    ):
        if objective not in OBJECTIVES:
            raise UserError(
                f"--objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}"
            )
        if solver not in SOLVERS:
            raise UserError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if draws.h is not None and solver != "exact":
            raise UserError(f"--solver {solver}: design on a flux-law posterior uses the exact "
                            "propagator only (eqs. SC4, E5); use --solver exact")
        if strength_law(draws.law).needs_onset:
            raise UserError(f"design cannot evaluate law {draws.law!r} (it needs I_c(t_T) under "
                            f"the designed conditions); calibrate with a law such as 'field'")
        if target_ratio is not None and target_kPa is not None:
            raise UserError("give at most one of --target-ratio and --target-kpa")
        if objective == "min-time" and target_ratio is None and target_kPa is None:
            raise UserError("min-time needs a target: --target-ratio or --target-kpa")
        if target_ratio is not None and not (math.isfinite(target_ratio) and target_ratio > 1):
            raise UserError(f"--target-ratio must be > 1, got {target_ratio:g}")
        if target_kPa is not None:
            if not (math.isfinite(target_kPa) and target_kPa > 0):
                raise UserError(f"--target-kpa must be > 0, got {target_kPa:g}")
            if draws.sigma_L_kPa is None:
                raise UserError(
                    "a target in kPa needs sigma_L_kPa in the posterior; use --target-ratio"
                )
        if not (0.0 < prob < 1.0):
            raise UserError(f"--prob must lie in (0, 1), got {prob:g}")
        if objective == "min-time" and space.steps == 1 and "time" in space.vary:
            raise UserError(
                "min-time finds the drying time itself: remove time from --vary "
                "(with --schedule-steps, time is the schedule's horizon)"
            )
        cost = dict(cost or {})
        for name, w in cost.items():
            if name not in VARIABLES:
                raise UserError(
                    f"--cost: unknown variable {name!r}; choose from {', '.join(VARIABLES)}"
                )
            if not math.isfinite(float(w)):
                raise UserError(f"--cost: {name} needs a finite weight, got {w!r}")
        if dmap is None:
            dmap = DryingMap(draws.T_ref, draws.RH_ref, draws.flow_ref,
                             d_law=draws.d_law or "vapour")
        if draws.gamma is not None:
            if dmap.d_law != draws.d_law:
                raise UserError(f"the posterior calibrates the drying map (d_law "
                                f"{draws.d_law!r}, γ per draw): d_law {dmap.d_law!r} cannot "
                                "replace it")
            if (dmap.T_ref, dmap.RH_ref, dmap.flow_ref) != (draws.T_ref, draws.RH_ref,
                                                           draws.flow_ref):
                raise UserError("the drying map's reference must be the draws' own conditions")
        self.draws = draws
        self.space = space
        self.dmap = dmap
        self.op = radial_operator(draws.n_nodes if n_nodes is None else n_nodes)
        self.objective = objective
        self.target_ratio = None if target_ratio is None else float(target_ratio)
        self.target_kPa = None if target_kPa is None else float(target_kPa)
        self.prob = float(prob)
        self.solver = solver
        self.tau = float(tau)
        self.penalty = float(penalty)
        self.smoothing = float(draws.smoothing if smoothing is None else smoothing)
        self.law = draws.law
        self.n_grid = int(n_grid)
        self.diffrax_options = tuple(sorted((diffrax_options or {}).items()))
        self.cost = tuple((k, float(cost[k])) for k in VARIABLES if k in cost and cost[k] != 0)

    # --- building blocks -------------------------------------------------------------
    @property
    def t_max(self) -> float:
        """Upper end of the time search (h): the upper bound of ``time``."""
        return float(self.space.bounds["time"][1])

    @property
    def has_target(self) -> bool:
        return self.target_ratio is not None or self.target_kPa is not None

    def targets(self) -> jax.Array:
        """Target as a strength ratio, per draw (n,)."""
        n = self.draws.n
        if self.target_kPa is not None:
            return self.target_kPa / self.draws.sigma_L_kPa
        return jnp.full(n, self.target_ratio if self.target_ratio is not None else 1.0)

    def schedule(self, x: dict) -> Schedule:
        return Schedule.equal_steps(x["time"], x["T"], x["RH"], x["flow"])

    def over_draws(self, fn, x: dict, *per_draw):
        """``fn(p, dmap, *per_draw_i)`` vmapped over the draws, with each draw's own map.

        Under the conditions hierarchy the drive exponent ``γ`` is a posterior draw, so the
        map of draw ``i`` is :attr:`dmap` with ``sensitivity = γ_i`` (eqs. H1, D6; under
        the flux law eq. H6, through eq. D9), and a size exponent ``ρ_i`` scales its
        reference ``D`` by ``(R/R_ref)^ρ_i`` (eq. H2). Without them every draw shares
        :attr:`dmap` (the design's assumption). Under the flux law ``fn`` also gets the
        draw's reference ``h=`` (mm/h).
        """
        d = self.draws

        def one(p, g, rho, h, *e):
            dm = self.dmap if g is None else eqx.tree_at(lambda m: m.sensitivity, self.dmap, g)
            if rho is not None:
                p = eqx.tree_at(lambda q: q.D, p, p.D * (x["R"] / d.R_ref) ** rho)
            return fn(p, dm, *e) if h is None else fn(p, dm, *e, h=h)

        return jax.vmap(one)(d.params, d.gamma, d.size_exp, d.h, *per_draw)

    def prepare(self, p: Params, x: dict, dmap: DryingMap | None = None, h=None):
        """What the exact paths need to evaluate one draw at any time: the mapped
        :class:`Params` (constant conditions) or the :class:`PiecewiseStates` (schedule);
        ``dmap``: the draw's map (default :attr:`dmap`). Under the flux law (``h``: the
        draw's reference value) always the :class:`PiecewiseStates` (eqs. D9, SC4, E5;
        one piece at constant conditions)."""
        dm = self.dmap if dmap is None else dmap
        if self.space.steps == 1 and h is None:
            return dm.kinetics(p, x["T"][0], x["RH"][0], x["flow"], x["R"])
        return piecewise_states(p, self.schedule(x), dm, x["R"], self.op, h)

    def field_at(self, prep, t):
        """Nodal fields (T, N + 1) from :meth:`prepare`'s output."""
        if isinstance(prep, Params):
            # Constant conditions: the kinetics layer's exact propagator (eqs. D6–D7).
            return exact_field(prep, t, self.op)
        return prep.field(t, self.op)

    def fields(self, p: Params, x: dict, t, dmap: DryingMap | None = None, h=None):
        """Nodal fields (T, N + 1) of one draw under design ``x`` at times ``t``."""
        if self.solver == "exact":
            return self.field_at(self.prepare(p, x, dmap, h), t)
        opts = dict(self.diffrax_options)
        dm = self.dmap if dmap is None else dmap
        sol = solve_schedule(p, self.schedule(x), t, dmap=dm, R=x["R"], op=self.op, **opts)
        return sol.field

    def strength(self, p: Params, field):
        """σ/σ_L of the posterior's strength law (a registry entry without the onset index)."""
        return strength_law(self.law).ratio(field, self.op.weights, self.op.rho, p.i_T, p.k,
                                            I_T=None, smoothing=self.smoothing)

    def strength_curves(self, x: dict, t) -> jax.Array:
        """``S_i(t)`` for all draws (n, T)."""
        t = jnp.atleast_1d(jnp.asarray(t, dtype=float))
        return self.over_draws(
            lambda p, dm, **h: self.strength(p, self.fields(p, x, t, dm, **h)), x)

    def log_strength_ext(self, x: dict) -> jax.Array:
        """``ln S_i(t)`` at ``t = x["time"]``, extended before onset by ``−(i_T − i_c(R, t))``
        (eq. O4): ``S`` is flat at 1 until the surface reaches ``i_T``, which would leave the
        optimiser without a gradient; the extension is continuous at onset and rises with
        drying speed, and equals ``ln S`` once the surface has cemented."""

        def one(p, dm, **h):
            u = self.fields(p, x, x["time"][None], dm, **h)
            S = self.strength(p, u)[0]
            return jnp.log(S) - jnp.maximum(p.i_T - u[0, -1], 0.0)

        return self.over_draws(one, x)

    def log_crossing_times(self, x: dict) -> jax.Array:
        """``ln t_i`` with ``S_i(t_i) = target_i`` for every draw (n,) (eq. O3).

        Exact path: bisection in ``ln t`` then one Newton step (implicit-function
        derivative). Diffrax path: linear interpolation on a log-spaced grid of ``n_grid``
        times. A draw that does not reach its target by ``t_max`` gets ``ln t_max + 4
        ln(target/S(t_max))``: beyond the horizon, and smooth, so the optimiser sees the
        shortfall.
        """
        lo, hi = math.log(T_MIN_H), math.log(self.t_max)
        if self.solver == "exact":
            return self.over_draws(
                lambda p, dm, r, **h: self._crossing_exact(p, r, x, lo, hi, dm, **h), x,
                self.targets())
        # From t_max/1000: earlier crossings are not a design question; keeps the grid fine.
        lt = jnp.linspace(hi - math.log(1e3), hi, self.n_grid)
        S = self.strength_curves(x, jnp.exp(lt))
        return jax.vmap(lambda s, r: _crossing_grid(s, r, lt))(S, self.targets())

    def _crossing_exact(self, p, r, x, lo, hi, dmap=None, h=None, n_coarse: int = 24,
                        iters: int = 22):
        prep = self.prepare(p, x, dmap, h)  # once per draw; the bisection reuses it, no gradient
        prep_s = jax.lax.stop_gradient(prep)

        def S(lt, pr):
            return self.strength(p, self.field_at(pr, jnp.exp(jnp.atleast_1d(lt))))

        # Bracket on a coarse log-grid (one batched evaluation), then bisect inside the cell
        # to ~1e-7 in ln t; the Newton step makes the value exact to rounding and carries the
        # implicit-function derivative dt_i/dx = −(∂S/∂x)/(∂S/∂t).
        grid = jnp.linspace(lo, hi, n_coarse)
        Sg = S(grid, prep)
        Sg_s = jax.lax.stop_gradient(Sg)
        j = jnp.clip(jnp.sum(Sg_s < r), 1, n_coarse - 1)

        def body(_, ab):
            a, b = ab
            mid = 0.5 * (a + b)
            up = jax.lax.stop_gradient(S(mid, prep_s)[0]) >= r
            return jnp.where(up, a, mid), jnp.where(up, mid, b)

        a, b = jax.lax.fori_loop(0, iters, body, (grid[j - 1], grid[j]))
        lt_b = 0.5 * (a + b)
        val, slope = jax.jvp(lambda lt: S(lt, prep)[0] - r, (lt_b,), (jnp.ones_like(lt_b),))
        lt_star = lt_b - val / jnp.maximum(jax.lax.stop_gradient(slope), 1e-12)
        beyond = hi + 4.0 * jnp.log(r / Sg[-1])
        return jnp.where(Sg_s[-1] < r, beyond, jnp.where(Sg_s[0] >= r, lo, lt_star))

    def spreads(self, x: dict) -> jax.Array:
        """Radial spread of ``i_c`` at ``x["time"]`` per draw (n,) (eq. O5)."""
        w = self.op.weights

        def one(p, dm, **h):
            u = self.fields(p, x, x["time"][None], dm, **h)[0]
            m = u @ w
            return jnp.sqrt((u - m) ** 2 @ w + 1e-30)

        return self.over_draws(one, x)

    # --- the loss ------------------------------------------------------------------------
    def cost_x(self, x: dict) -> jax.Array:
        """The conditioning cost ``Σ_v w_v · mean(x_v)`` (eq. O8; 0 without ``cost``)."""
        x = self.space.complete(x)
        out = jnp.zeros(())
        for name, w in self.cost:
            out = out + w * jnp.mean(x[name])
        return out

    def loss_x(self, x: dict) -> jax.Array:
        """The scalar minimised (eqs. O2–O6, O8), for a design ``x`` in physical units."""
        x = self.space.complete(x)
        return self.objective_loss_x(x) + self.cost_x(x)

    def objective_loss_x(self, x: dict) -> jax.Array:
        """The objective's own smooth loss (eqs. O2–O6), without the cost of eq. O8."""
        x = self.space.complete(x)
        if self.objective == "min-time":
            return soft_quantile(self.log_crossing_times(x), self.prob, self.tau)
        if self.objective == "max-strength":
            return -soft_quantile(self.log_strength_ext(x), 1.0 - self.prob, self.tau)
        loss = jnp.mean(self.spreads(x))
        if self.has_target:
            # P(S(t) ≥ target) ≥ p ⇔ the p-quantile of the crossing times is ≤ t (eq. O6):
            # unlike S itself (flat at 1 before onset) it has a gradient everywhere.
            q = soft_quantile(self.log_crossing_times(x), self.prob, self.tau)
            loss = loss + self.penalty * jnp.maximum(q - jnp.log(x["time"]) + 1e-3, 0.0) ** 2
        return loss

    def loss(self, u) -> jax.Array:
        """:meth:`loss_x` on the unconstrained vector ``u`` (eq. O1)."""
        return self.loss_x(self.space.to_physical(u))

    # --- reports -------------------------------------------------------------------------
    def report(self, x: dict) -> dict:
        """Exact empirical numbers at ``x``: the objective, its 5/50/95 % band, constraints."""
        x = {k: jnp.asarray(v) for k, v in self.space.complete(x).items()}
        p = self.prob
        r = np.asarray(self.targets())
        ev = {k: np.asarray(v) for k, v in _jit_eval(self, x).items()}
        out: dict = {}
        cons = []
        if self.objective == "min-time":
            t_i = np.exp(ev["lt"])
            reached = t_i <= self.t_max * (1 + 1e-9)
            t_star = empirical_quantile_time(np.where(reached, t_i, np.inf), p)
            t_eval = min(t_star, self.t_max)
            # Independent check: the strength curves themselves at the reported time.
            S = self.curves(x, [t_eval])[:, 0]
            prob = float(np.mean(S >= r * (1 - 1e-6)))
            out.update(
                value=t_star,
                unit="h",
                name="drying time",
                band=_band(np.minimum(t_i, self.t_max)),
                soft_value=float(np.exp(ev["loss"])),
                fraction_reached_by_t_max=float(reached.mean()),
            )
            cons.append(
                dict(
                    name=f"P(S(t) >= target) >= {p:g}",
                    value=prob,
                    mc_se=probability_mc_se(prob, r.size),
                    holds=bool(np.isfinite(t_star) and prob >= p - 1e-12),
                )
            )
            out["time_h"] = t_star
        else:
            S = ev["S"]
            out["time_h"] = float(x["time"])
            if self.objective == "max-strength":
                out.update(
                    value=empirical_lower_strength(S, p),
                    unit="ratio",
                    name=f"strength ratio reached with probability {p:g}",
                    band=_band(S),
                    soft_value=float(-ev["loss"]),
                )
            else:
                sp = ev["spread"]
                out.update(
                    value=float(sp.mean()),
                    unit="-",
                    name="radial spread of i_c",
                    band=_band(sp),
                    soft_value=float(ev["loss"]),
                )
            if self.has_target:
                prob = float(np.mean(S >= r * (1 - 1e-6)))
                cons.append(
                    dict(
                        name=f"P(S(t) >= target) >= {p:g}",
                        value=prob,
                        mc_se=probability_mc_se(prob, r.size),
                        holds=bool(prob >= p - 1e-12),
                    )
                )
            out["strength_band"] = _band(S)
            if self.draws.sigma_L_kPa is not None:
                out["strength_band_kPa"] = _band(S * np.asarray(self.draws.sigma_L_kPa))
        out["constraints"] = cons
        if self.cost:
            out["cost"] = float(ev["cost"])
            out["loss"] = float(ev["loss"] + ev["cost"])
        return out

    def outside_calibrated(self, x: dict) -> list[dict]:
        """The design variables of ``x`` (any schedule step) outside the range of the
        calibrated series' conditions (``draws.calibrated``): there the design extrapolates
        the drying map. One entry per variable: its farthest value and the range."""
        x = self.space.complete(x)
        out = []
        for name, (lo, hi) in self.draws.calibrated:
            v = np.asarray(x[name], float).ravel()
            tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
            bad = v[(v < lo - tol) | (v > hi + tol)]
            if bad.size:
                far = float(bad[np.argmax(np.abs(bad - 0.5 * (lo + hi)))])
                out.append({"variable": name, "value": far, "calibrated": [lo, hi],
                            "unit": UNITS[name]})
        return out

    def curves(self, x: dict, t, n_pad: int = 64) -> np.ndarray:
        """``S_i(t)`` (n, T) as numpy, jitted on a padded time vector (one compilation)."""
        x = {k: jnp.asarray(v) for k, v in self.space.complete(x).items()}
        t = np.atleast_1d(np.asarray(t, float))
        out = []
        for i in range(0, t.size, n_pad):
            chunk = t[i : i + n_pad]
            pad = np.full(n_pad, chunk[-1])
            pad[: chunk.size] = chunk
            out.append(np.asarray(_jit_curves(self, x, jnp.asarray(pad)))[:, : chunk.size])
        return np.concatenate(out, axis=1)

    def _evaluate(self, x: dict) -> dict:
        # "loss" is the objective's own soft value (no cost); "cost" is eq. O8.
        loss, cost = self.objective_loss_x(x), self.cost_x(x)
        if self.objective == "min-time":
            return {"lt": self.log_crossing_times(x), "loss": loss, "cost": cost}
        out = {"S": self.strength_curves(x, x["time"])[:, 0], "loss": loss, "cost": cost}
        if self.objective == "uniform":
            out["spread"] = self.spreads(x)
        return out

    def reference_design(self, x: dict | None = None) -> dict:
        """The calibration's conditions (same time as ``x``): the baseline of reports."""
        d = self.draws
        ref = {"T": d.T_ref, "RH": d.RH_ref, "R": d.R_ref, "flow": d.flow_ref}
        if x is not None:
            ref["time"] = x["time"]
        return self.space.complete({k: jnp.asarray(v, dtype=float) for k, v in ref.items()})


def _crossing_grid(S, r, lt):
    """Crossing of ``S`` (on log-times ``lt``) through ``r`` by linear interpolation."""
    n = lt.shape[0]
    j = jnp.clip(jnp.sum(S < r), 1, n - 1)
    s0, s1 = S[j - 1], S[j]
    frac = (r - s0) / jnp.where(s1 > s0, s1 - s0, 1.0)
    lt_star = lt[j - 1] + jnp.clip(frac, 0.0, 1.0) * (lt[j] - lt[j - 1])
    beyond = lt[-1] + 4.0 * jnp.log(r / S[-1])
    return jnp.where(S[-1] < r, beyond, jnp.where(S[0] >= r, lt[0], lt_star))


# Jitted evaluators for reports and figures: one compilation per problem structure.
_jit_eval = eqx.filter_jit(lambda pr, x: pr._evaluate(x))
_jit_curves = eqx.filter_jit(lambda pr, x, t: pr.strength_curves(x, t))
