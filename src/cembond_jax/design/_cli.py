"""``cembond design``: gradient-based design of drying conditions (docs/design.md §6)."""

from __future__ import annotations

import math
import os
from typing import Annotated

import typer

from .._errors import UserError


def design_cmd(
    posterior: str = typer.Option(..., "--posterior", help="Calibration's posterior.nc."),
    objective: str = typer.Option(
        "min-time", "--objective", help="min-time | max-strength | uniform | next-experiment"
    ),
    target_ratio: float = typer.Option(
        None, "--target-ratio", help="Target strength ratio sigma/sigma_L (> 1)."
    ),
    target_kpa: float = typer.Option(
        None, "--target-kpa", help="Target strength in kPa (needs sigma_L_kPa in the posterior)."
    ),
    prob: float = typer.Option(0.9, "--prob", help="Probability p of reaching the target."),
    vary: str = typer.Option("T,RH", "--vary", help="Design variables: T,RH,R,flow,time."),
    bounds: str = typer.Option(
        None, "--bounds", help="e.g. 'T=10:40,RH=0.1:0.7,R=5:25,flow=0.5:4,time=0.1:72'."
    ),
    fix: str = typer.Option(
        None,
        "--fix",
        help="Fixed values (and start points), e.g. 'T=25,R=10,time=6'. "
        "Default: the posterior's reference conditions.",
    ),
    cost: str = typer.Option(
        None,
        "--cost",
        help="Linear conditioning cost added to the loss, weight per unit, e.g. "
        "'RH=-2.5,flow=0.4' (negative: low values cost). Default: none.",
    ),
    time_h: float = typer.Option(
        None, "--time", help="Drying time (h) for max-strength/uniform; schedule horizon."
    ),
    schedule_steps: int = typer.Option(
        0, "--schedule-steps", help="K > 1: piecewise-constant T(t), RH(t) in K equal steps."
    ),
    series: str = typer.Option(None, "--series", help="Posterior series (default: the first; "
                               "a conditions-hierarchy posterior needs --series or "
                               "--condition)."),
    draws: int = typer.Option(None, "--draws", help="Posterior draws in the expectations "
                              "(256: a probability to about ±0.02; next-experiment: 64)."),
    seed: int = typer.Option(0, "--seed", help="Seed choosing the draws."),
    iters: int = typer.Option(None, "--iters", help="Optimiser step budget (400; "
                              "next-experiment: 150)."),
    lr: float = typer.Option(0.1, "--lr", help="Adam step on the unconstrained variables."),
    d_law: str = typer.Option(None, "--d-law", help="D vs conditions: vapour (default) | "
                              "vapour_pressure | drive | fixed (a conditions-hierarchy "
                              "posterior calibrates it)"),
    sensitivity: float = typer.Option(
        None, "--sensitivity", help="Exponent gamma on the drive ratio (eq. D6; default 1; "
        "a conditions-hierarchy posterior calibrates it per draw)."
    ),
    within_calibrated: bool = typer.Option(
        False, "--within-calibrated", help="Keep the design inside the range of conditions "
        "of the calibrated series (bounds intersected with it)."),
    solver: str = typer.Option("exact", "--solver", help="exact | diffrax (schedules)"),
    n_nodes: int = typer.Option(None, "--n-nodes", help="Radial cells of the MOL grid "
                                "(default: the calibration's grid)."),
    out: str = typer.Option("design.json", "--out", help="Output JSON."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files that "
                                   "cembond did not write."),
    figure: str = typer.Option(
        None, "--figure", help="Figure path (default: --out with .png; 'none' to skip)."
    ),
    budget: int = typer.Option(None, "--budget", help="next-experiment: strength samples "
                               "(each with its measured I_c) of the next experiment."),
    ic_budget: int = typer.Option(0, "--ic-budget", help="next-experiment: extra samples "
                                  "that are only weighed (I_c)."),
    target: str = typer.Option("params", "--target", help="next-experiment: params | design "
                               "| a list such as 'i_T,k' (of i_T,D,t_T,k,sigma_L; h for t_T "
                               "under the flux law)."),
    times: str = typer.Option(None, "--times", help="next-experiment: a candidate of your own "
                              "to rank with the others: strength times, e.g. '2,6,12' (h)."),
    starts: int = typer.Option(4, "--starts", help="next-experiment: optimiser starts."),
    mc_draws: int = typer.Option(256, "--mc-draws", help="next-experiment: posterior draws "
                                 "of the Monte Carlo estimator (outer = inner)."),
    condition: Annotated[list[str] | None, typer.Option(
        "--condition", help="A new series of a conditions-hierarchy posterior. Design: its "
        "'w_L=0.05,material=sand' (T, RH, R, flow are design variables). next-experiment: a "
        "candidate drying condition, e.g. 'T_C=30,RH=0.3,w_L=0.05,material=sand' (repeat "
        "for several).")] = None,
    oven_runs: int = typer.Option(None, "--oven-runs", help="next-experiment with "
                                  "--condition: at most this many conditions (one oven run "
                                  "each) in the plan (default 1 without --oven-days)."),
    oven_days: int = typer.Option(None, "--oven-days", help="next-experiment: oven-days in "
                                  "all; a run lasts until its latest sample (whole days). "
                                  "Without --condition it caps the times at 24 h per day."),
) -> None:
    """Optimise drying conditions for a strength target under the calibration's posterior.

    Writes the optimum, its objective with a 5-95 % band over the posterior draws, whether
    each constraint holds and the steps taken to --out (JSON), and a figure of the strength
    band over time at the optimum against the reference conditions.
    """
    from .._cli_simulate import check_n_nodes
    from .._limits import check_limit
    from .._outputs import OutputPlan
    from ._conditions import parse_assignments, parse_vary

    if not (math.isfinite(lr) and lr > 0):
        raise UserError(f"--lr must be a number > 0, got {lr}")
    if iters is None:
        iters = 150 if objective == "next-experiment" else 400
    if iters < 1:
        raise UserError(f"--iters must be >= 1, got {iters}")
    check_limit("iters", iters, "--iters")
    if draws is None:
        draws = 64 if objective == "next-experiment" else 256
    if draws < (1 if objective == "next-experiment" else 2):
        raise UserError(f"--draws must be >= {1 if objective == 'next-experiment' else 2}, "
                        f"got {draws}")
    check_limit("draws", draws, "--draws")
    if not (0.0 < prob < 1.0):
        raise UserError(f"--prob must be in (0, 1), got {prob}")
    if seed < 0:
        raise UserError(f"--seed must be >= 0, got {seed}")
    if n_nodes is not None:
        check_n_nodes(n_nodes)
    for name, v in (("--target-ratio", target_ratio), ("--target-kpa", target_kpa),
                    ("--sensitivity", sensitivity)):
        if v is not None and not math.isfinite(v):
            raise UserError(f"{name} must be a finite number, got {v}")
    if objective == "next-experiment":
        if within_calibrated:
            raise UserError("--within-calibrated is for the design objectives (min-time, "
                            "max-strength, uniform)")
        from ._cli_next import next_experiment

        return next_experiment(
            posterior=posterior, budget=budget, ic_budget=ic_budget, target=target,
            times=times, bounds=bounds, fix=fix, target_ratio=target_ratio,
            target_kpa=target_kpa, prob=prob, series=series, draws=draws, mc_draws=mc_draws,
            seed=seed, iters=iters, lr=lr, starts=starts,
            n_nodes=n_nodes, out=out, overwrite=overwrite, figure=figure,
            conditions=tuple(condition or ()), oven_runs=oven_runs, oven_days=oven_days)

    plan = OutputPlan("design", overwrite=overwrite, inputs=[posterior])
    out_p = plan.file(out, "--out", suffixes=(".json",))
    fig_arg = figure if figure is not None else os.path.splitext(out)[0] + ".png"
    fig_p = (plan.file(fig_arg, "--figure", suffixes=(".png",))
             if fig_arg.lower() != "none" else None)
    html_p = plan.file(out_p.with_suffix(".html"), "--out (its page)", suffixes=(".html",))
    names = parse_vary(vary)
    b = parse_assignments(bounds, "--bounds", pairs=True)
    fx = parse_assignments(fix, "--fix", pairs=False)
    cost_w = parse_assignments(cost, "--cost", pairs=False)
    if time_h is not None:
        if not (math.isfinite(time_h) and time_h > 0):
            raise UserError(f"--time must be > 0 h, got {time_h}")
        fx["time"] = time_h
    if schedule_steps < 0 or schedule_steps == 1:
        raise UserError(f"--schedule-steps must be 0 (constant) or >= 2, got {schedule_steps}")
    if objective in ("max-strength", "uniform") and "time" not in fx and "time" not in names:
        raise UserError(f"{objective} needs a drying time: --time H (or vary time)")
    if schedule_steps >= 2 and objective == "min-time" and "time" not in fx and "time" not in names:
        raise UserError("a min-time schedule needs its horizon: --time H (or vary time)")

    import json
    import warnings

    import equinox as eqx

    from .._io import strict_json
    from ..calibration import read_posterior
    from ..physics import DryingMap
    from ._conditions import DesignSpace
    from ._conditions import within_calibrated as _within
    from ._objectives import DesignProblem
    from ._optimize import design_from_json, optimize_design
    from ._posterior import select_draws

    post = read_posterior(posterior)
    new = _design_condition(post, condition)
    d = select_draws(post, series=series, n_draws=draws, seed=seed, source=posterior,
                     condition=new)
    if d.gamma is not None and (d_law is not None or sensitivity is not None):
        raise UserError("--d-law and --sensitivity: this conditions-hierarchy posterior "
                        f"calibrates the drying map (d_law {d.d_law}, gamma per draw); drop "
                        "them")
    d_law = d.d_law or d_law or "vapour"
    sensitivity = 1.0 if sensitivity is None else sensitivity
    fixed = {"T": d.T_ref, "RH": d.RH_ref, "R": d.R_ref, "flow": d.flow_ref}
    fixed.update(fx)
    if within_calibrated:
        b = _within(names, b, fixed, d.calibrated_range)
    space = DesignSpace(names, bounds=b, fixed=fixed, steps=max(schedule_steps, 1))
    dmap = DryingMap(d.T_ref, d.RH_ref, d.flow_ref, sensitivity, d_law)
    problem = DesignProblem(
        d,
        space,
        objective,
        target_ratio=target_ratio,
        target_kPa=target_kpa,
        prob=prob,
        dmap=dmap,
        solver=solver,
        n_nodes=n_nodes,
        cost=cost_w,
    )
    res = optimize_design(problem, lr=lr, max_iter=iters)
    res.outside_calibrated += _outside_water(post, new)
    # O9's error is that of a fixed design; the optimum was chosen on these very draws, so
    # its probability is checked again on another seeded selection (and new series effects)
    fresh = select_draws(post, series=series, n_draws=draws, seed=seed + 1, source=posterior,
                         condition=new)
    check = eqx.tree_at(lambda q: q.draws, problem, fresh).report(design_from_json(res.design))
    res.settings = {
        "posterior": os.path.abspath(posterior),
        "series": d.series,
        "draws": draws,
        "seed": seed,
        "objective": objective,
        "target_ratio": target_ratio,
        "target_kPa": target_kpa,
        "prob": prob,
        "vary": list(names),
        "bounds": {k: list(v) for k, v in space.bounds.items()},
        "schedule_steps": space.steps,
        "solver": solver,
        "n_nodes": int(problem.op.n),
        "cost": dict(problem.cost),
        "posterior_synthetic": bool(d.synthetic),
        "surface": d.surface,
        "within_calibrated": within_calibrated,
        "fresh_draws": {"seed": seed + 1, "value": check["value"],
                        "constraints": check["constraints"]},
        "new_series": new,
        "mapping": {
            "T_ref_C": d.T_ref,
            "RH_ref": d.RH_ref,
            "flow_ref": d.flow_ref,
            "sensitivity": "calibrated (per draw)" if d.gamma is not None else sensitivity,
            "d_law": d_law,
            "calibrated": d.gamma is not None,
            # what the conditions move: t_T (eq. D6) or, under the flux law, h (eq. D9)
            "surface_parameter": "h (eq. D9)" if d.surface == "flux" else "t_T (eq. D6)",
        },
    }
    files = {out_p: strict_json(res.to_dict(), indent=2) + "\n"}
    png = None
    if fig_p is not None:
        import io

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fig = _figure(problem, res)
            if d.synthetic:
                from ..calibration.internal import label_synthetic

                label_synthetic(fig, True)
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=120)
        files[fig_p] = png = buf.getvalue()
    from ..report import render_design

    files[html_p] = render_design(json.loads(files[out_p]), json_name=out_p.name,
                                  figure_png=png)
    plan.write_files(files)
    rep = res.report
    for c in rep["constraints"]:
        if not c["holds"]:
            typer.echo(
                f"warning: constraint {c['name']} does not hold at the optimum "
                f"(probability {c['value']:.3g}): the target is out of reach within the bounds",
                err=True,
            )
        if c.get("mc_se", 0.0) > 0.02:
            from ._objectives import probability_mc_se

            need = next(n for n in range(draws + 1, 10**7)
                        if probability_mc_se(c["value"], n) <= 0.02)
            typer.echo(f"warning: the probability {c['value']:.3g} has a Monte Carlo error of "
                       f"{c['mc_se']:.2g} with {draws} draws (±0.02 needs --draws >= "
                       f"{need})", err=True)
    for c in check["constraints"]:
        typer.echo(f"check on other draws (seed {seed + 1}): {c['name']}: {c['value']:.3g} "
                   f"± {c['mc_se']:.2g}", err=True)
    if draws > post.n:
        typer.echo(f"warning: --draws {draws} exceeds the posterior's {post.n} draws: they "
                   "repeat, so the Monte Carlo errors are those of fewer draws", err=True)
    for line in _outside_lines(res, calibrated=d.gamma is not None, surface=d.surface):
        typer.echo(f"warning: {line}", err=True)
    if not res.converged:
        typer.echo(f"warning: not converged in {res.iterations} steps (--iters)", err=True)
    law = " (flux surface law: h and Bi per step, eqs. D9, SC4)" if d.surface == "flux" else ""
    typer.echo(
        f"{objective}{law}: {rep['name']} {rep['value']:.4g} {rep['unit']} "
        f"(band {rep['band'][0]:.3g}-{rep['band'][2]:.3g}; reference "
        f"{res.reference['value']:.4g}); steps {res.iterations}, "
        f"converged {res.converged}; wrote {out}"
    )


def _design_condition(post, condition) -> dict | None:
    """The new series of ``--condition`` (design objectives): its ``w_L`` and material,
    checked; ``T_C``, ``RH``, ``flow``, ``R_mm`` are design variables, not part of it."""
    if not condition:
        return None
    if len(condition) > 1:
        raise UserError("--condition: the design objectives take one new series (several "
                        "candidate conditions are for --objective next-experiment)")
    from ..calibration.internal import condition_defaults, parse_condition

    text = condition[0]
    given = {p.partition("=")[0].strip() for p in text.split(",") if p.strip()}
    clash = [k for k in ("T_C", "RH", "flow", "R_mm") if k in given]
    if clash:
        raise UserError(f"--condition {text!r}: {clash[0]} is a design variable here: give it "
                        "with --fix or --vary (the condition names the new series' w_L and "
                        "material)")
    hier, defaults = condition_defaults(post)
    row = parse_condition(text, defaults={**defaults, "w_L": hier["reference"]["w_L"]},
                          materials=hier["materials"], where=f"--condition {text!r}")
    return {"w_L": row["w_L"], "material": row["material"]}


def _outside_water(post, new) -> list[dict]:
    """A new series' water content outside the calibrated series' (the map's ω extrapolates)."""
    if new is None:
        return []
    vals = [float(c["w_L"]) for c in post.hierarchy["series"].values()]
    lo, hi = min(vals), max(vals)
    if lo - 1e-12 <= new["w_L"] <= hi + 1e-12:
        return []
    return [{"variable": "w_L", "value": new["w_L"], "calibrated": [lo, hi], "unit": "-"}]


def _outside_lines(res, *, calibrated: bool, surface: str = "dirichlet") -> list[str]:
    """The terminal's warning per design variable outside the calibrated conditions."""
    from ..report import map_equations

    out = []
    for o in res.outside_calibrated:
        lo, hi = o["calibrated"]
        unit = "" if o["unit"] == "-" else f" {o['unit']}"
        rng = f"{lo:g}{unit}" if lo == hi else f"{lo:g}-{hi:g}{unit}"
        where = ("the calibrated range " if lo != hi else "the calibrated condition ") + rng
        eqs = map_equations(surface)
        why = ("the design extrapolates the calibrated drying map" if calibrated else
               f"the drying map (eqs. {eqs}) is assumed there, not calibrated")
        out.append(f"{o['variable']} = {o['value']:.4g}{unit} lies outside {where}: {why} "
                   "(--within-calibrated keeps the design inside)")
    return out


def _figure(problem, res):
    """Strength band (5-50-95 %) over time at the optimum and at the reference conditions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .._jax import jnp

    space = problem.space
    from ._optimize import design_from_json

    x = {k: jnp.asarray(v, dtype=float) for k, v in design_from_json(res.design).items()}
    t_end = max(res.report["time_h"], res.reference["time_h"])
    t_end = 1.3 * (t_end if np.isfinite(t_end) else space.bounds["time"][1])
    t = np.linspace(0.0, t_end, 64)
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, xx, color in (
        ("optimum", x, "C0"),
        ("reference", problem.reference_design(x), "C7"),
    ):
        S = problem.curves(xx, t)
        lo, med, hi = np.percentile(S, [5, 50, 95], axis=0)
        ax.fill_between(t, lo, hi, color=color, alpha=0.3, lw=0)
        ax.plot(t, med, color=color, label=f"{label} (median, 5-95 %)")
    if problem.target_ratio is not None:
        ax.axhline(problem.target_ratio, color="k", ls="--", lw=0.8, label="target")
    for rep, color in ((res.report, "C0"), (res.reference, "C7")):
        if np.isfinite(rep["time_h"]):
            ax.axvline(rep["time_h"], color=color, ls=":", lw=1.0)
    ax.set_xlabel("drying time t (h)")
    ax.set_ylabel("strength ratio σ/σ_L")
    law = ", flux surface law" if problem.draws.surface == "flux" else ""
    ax.set_title(f"design: {problem.objective}{law}")
    if res.outside_calibrated:  # the extrapolation, marked on the figure itself
        lines = [f"{o['variable']} = {o['value']:.4g} (calibrated {o['calibrated'][0]:g}-"
                 f"{o['calibrated'][1]:g})" for o in res.outside_calibrated]
        ax.text(0.98, 0.02, "outside the calibrated conditions:\n" + "\n".join(lines),
                transform=ax.transAxes, ha="right", va="bottom", fontsize=8, color="C3",
                bbox={"facecolor": "white", "edgecolor": "C3", "alpha": 0.9})
    ax.legend(loc="upper left", fontsize=8)
    fig.set_layout_engine("tight")
    return fig


def register(app: typer.Typer) -> None:
    app.command("design")(design_cmd)
