"""``cembond design --objective next-experiment``: which samples to make next
(docs/design.md §9)."""

from __future__ import annotations

import os
import time

from .._errors import UserError


def _parse_times(text: str | None) -> tuple[float, ...]:
    if text is None or not text.strip():
        return ()
    out = []
    for item in (s.strip() for s in text.split(",")):
        try:
            out.append(float(item))
        except ValueError:
            raise UserError(f"--times: {item!r} is not a number (expected e.g. '2,6,12')") \
                from None
    return tuple(out)


def next_experiment(*, posterior, budget, ic_budget, target, times, bounds, fix, target_ratio,
                    target_kpa, prob, series, draws, mc_draws, seed, iters, lr, starts,
                    n_nodes, out, overwrite, figure, conditions=(), oven_runs=None,
                    oven_days=None) -> None:
    """Rank candidate next experiments by their expected information gain and write them
    (the options common to every objective are checked by ``design_cmd``).

    ``conditions`` (``--condition``, conditions hierarchy only): candidate drying
    conditions of a new series; each gets its own optimised and uniform experiments, all are
    ranked together, and the plan takes at most one experiment per condition, within
    ``oven_runs`` conditions (default 1 without ``oven_days``) and ``oven_days`` oven-days
    (eq. X12), of greatest total gain (docs/design.md §9.7). Without ``conditions``,
    ``oven_days`` caps the drying times at ``24·oven_days`` h."""
    from .._limits import check_limit
    from .._outputs import OutputPlan
    from ._conditions import parse_assignments
    from ._eig import DEFAULT_TIMES, TIME_RANGE, check_times
    from ._plan import HOURS_PER_DAY, choose_plan, day_bounds, run_days

    if budget is None:
        raise UserError("next-experiment needs --budget N (strength samples of the next "
                        "experiment)")
    if budget < 1:
        raise UserError(f"--budget must be >= 1 sample, got {budget}")
    if ic_budget < 0:
        raise UserError(f"--ic-budget must be >= 0, got {ic_budget}")
    check_limit("times", budget + ic_budget, "--budget")
    if starts < 1:
        raise UserError(f"--starts must be >= 1, got {starts}")
    if mc_draws < 8:
        raise UserError(f"--mc-draws must be >= 8, got {mc_draws}")
    check_limit("draws", mc_draws, "--mc-draws")
    b = parse_assignments(bounds, "--bounds", pairs=True)
    if set(b) - {"time"}:
        raise UserError("--bounds: next-experiment takes only time=LO:HI (the drying times "
                        "of the samples)")
    tb = tuple(b.get("time", DEFAULT_TIMES))
    check_times(tb, TIME_RANGE, "--bounds time")
    if not tb[0] < tb[1]:
        raise UserError(f"--bounds time needs lo < hi, got {tb[0]:g}:{tb[1]:g}")
    own = _parse_times(times)
    if oven_days is not None:
        if oven_days < 1:
            raise UserError(f"--oven-days must be >= 1, got {oven_days}")
        # no run can last longer than all the days (with one condition: the run itself)
        cap = HOURS_PER_DAY * oven_days
        if tb[0] >= cap:
            raise UserError(f"--oven-days {oven_days}: the time bounds start at "
                            f"{tb[0]:g} h, after the {cap:g} h of the oven-days")
        if any(t > cap for t in own):
            raise UserError(f"--times: a time after the {cap:g} h of --oven-days {oven_days}")
        tb = (tb[0], min(tb[1], cap))
        if conditions and oven_runs is not None and oven_days < oven_runs:
            raise UserError(f"--oven-days {oven_days} is fewer than --oven-runs {oven_runs} "
                            "(each run takes at least a day)")
    if oven_runs is not None and not conditions:
        raise UserError("--oven-runs is for candidate conditions (--condition): an experiment "
                        "in a calibrated series is one oven run")
    if oven_runs is None:
        oven_runs = 1 if oven_days is None or not conditions else None
    check_times(own, tb, "--times")
    if own and len(own) != budget:
        raise UserError(f"--times: {len(own)} times for a --budget of {budget} samples")
    fx = parse_assignments(fix, "--fix", pairs=False)
    if "time" in fx:
        raise UserError("--fix: next-experiment chooses the times itself; fix T, RH, R or "
                        "flow (the conditions of the design target)")
    if oven_runs is not None and oven_runs < 1:
        raise UserError(f"--oven-runs must be >= 1, got {oven_runs}")
    if conditions and oven_runs is not None and oven_runs > len(conditions):
        raise UserError(f"--oven-runs {oven_runs} is more than the {len(conditions)} "
                        "candidate --condition")
    if conditions and series is not None:
        raise UserError("--series and --condition: the experiment is either in a calibrated "
                        "series or in a new condition")
    if target == "design" and target_ratio is None and target_kpa is None:
        raise UserError("--target design needs a strength target: --target-ratio or "
                        "--target-kpa")
    plan = OutputPlan("design", overwrite=overwrite, inputs=[posterior])
    out_p = plan.file(out, "--out", suffixes=(".json",))
    fig_arg = figure if figure is not None else os.path.splitext(out)[0] + ".png"
    fig_p = (plan.file(fig_arg, "--figure", suffixes=(".png",))
             if fig_arg.lower() != "none" else None)

    import numpy as np
    import typer

    from .._io import strict_json
    from ..calibration import read_posterior
    from . import _eig as E

    t0 = time.perf_counter()
    post = read_posterior(posterior)
    n_screen = min(draws, mc_draws)
    opts = dict(budget=budget, ic_budget=ic_budget, target=target, own=own, tb=tb,
                target_ratio=target_ratio, target_kpa=target_kpa, fx=fx, seed=seed,
                iters=iters, lr=lr, starts=starts, n_screen=n_screen, source=posterior)
    if conditions:
        runs = []
        for label, post_c, nearest, outside in _new_conditions(post, conditions):
            model = E.eig_model(post_c, series=label, n_draws=mc_draws, seed=seed,
                                n_nodes=n_nodes, source=posterior, noise_from=(post, nearest))
            caps = day_bounds(tb, oven_days)  # one set of candidates per run length
            ranked = []
            for cap in caps:
                last = cap == caps[-1]
                r_c, phi, curve = _rank_one(model, post_c, **{**opts, "fx": {}, "tb": cap,
                                                              "own": own if last else ()})
                for r in r_c:
                    if not last:
                        r["label"] += f" (runs <= {run_days([cap[1]])} d)"
                    if not any(r["t_strength_h"] == x["t_strength_h"]
                               and r["t_ic_h"] == x["t_ic_h"] for x in ranked):
                        ranked.append(r)
            for r in ranked:
                r["oven_days"] = run_days(r["t_strength_h"] + r["t_ic_h"])
                r["condition"] = label
                r["outside_calibrated"] = outside
                r["noise_from_series"] = nearest
            runs.append((label, ranked, phi, curve, model))
        ranked = sorted((r for run in runs for r in run[1]), key=lambda r: -r["mc_gain"])
        for i, r in enumerate(ranked):
            r["rank"] = i + 1
        best_cond = ranked[0]["condition"]
        label, _, phi, curve, model = next(r for r in runs if r[0] == best_cond)
        plan_rows = choose_plan(
            {run[0]: [{**r, "gain": r["mc_gain"], "days": r["oven_days"]} for r in run[1]]
             for run in runs}, max_runs=oven_runs, max_days=oven_days)
        if not plan_rows:
            raise UserError("no candidate experiment has a finite expected gain within the "
                            "oven budget (eq. X12): check the posterior's draws and --mc-draws")
    else:
        model = E.eig_model(post, series=series, n_draws=mc_draws, seed=seed, n_nodes=n_nodes,
                            source=posterior)
        ranked, phi, curve = _rank_one(model, post, **opts)
        for r in ranked:
            r["oven_days"] = run_days(r["t_strength_h"] + r["t_ic_h"])
        label = post.settings.series[post.series_index(series, posterior)]
        plan_rows = None
    t_grid = curve["t_h"]
    result = {
        "objective": "next-experiment",
        "target": target,
        "target_parameters": list(model.names),
        "surface": model.surface,
        "series": label,
        "budget": {"strength_samples": budget, "ic_samples": ic_budget,
                   "oven_runs": oven_runs if conditions else 1, "oven_days": oven_days},
        "candidates": ranked,
        "gain_vs_time": {"t_h": t_grid, "strength_sample": curve["record"],
                         "ic_sample": curve["ic"], "series": label},
        "noise": {"s_I": model.s_I, "sigma_log": model.s_y, "outlier_frac": model.pi,
                  "clock_sd": model.tau,
                  "clock_nodes": int(np.count_nonzero(np.asarray(model.weights))),
                  "clock_curve_nodes": int(model.nodes.shape[0]),
                  "floor": model.floor, "rounding_components": model.rounding},
        "settings": {
            "posterior": os.path.abspath(posterior), "draws_laplace": n_screen,
            "mc_draws": mc_draws, "seed": seed, "iters": iters, "lr": lr, "starts": starts,
            "time_bounds_h": list(tb), "n_nodes": model.n_nodes,
            "target_ratio": target_ratio, "target_kPa": target_kpa, "conditions": fx,
            "candidate_conditions": list(conditions),
            "posterior_synthetic": bool(post.settings.synthetic),
        },
        "units": "nats (natural-log information); mc_se: Monte Carlo standard error",
        "elapsed_s": time.perf_counter() - t0,
    }
    if plan_rows is not None:
        result["plan"] = [{"condition": r["condition"], "label": r["label"],
                           "t_strength_h": r["t_strength_h"], "t_ic_h": r.get("t_ic_h"),
                           "mc_gain": r["mc_gain"], "mc_se": r["mc_se"],
                           "oven_days": r["oven_days"],
                           "outside_calibrated": r["outside_calibrated"]}
                          for r in plan_rows]
        result["plan_total"] = {"mc_gain": sum(r["mc_gain"] for r in plan_rows),
                                "oven_runs": len(plan_rows),
                                "oven_days": sum(r["oven_days"] for r in plan_rows)}
    if phi is not None:
        result["current_crossing_time_h"] = {
            "median": float(np.exp(np.median(phi))),
            f"q{prob:g}": float(np.exp(np.quantile(phi, prob)))}
    files = {out_p: strict_json(result, indent=2) + "\n"}
    if fig_p is not None:
        files[fig_p] = _figure(result, post.settings.synthetic)
    plan.write_files(files)
    best = ranked[0]
    where = f" in {best['condition']}" if conditions else ""
    typer.echo(f"next-experiment ({target}): best {best['label']}{where}: strength at "
               f"{', '.join(f'{t:.3g}' for t in best['t_strength_h'])} h; expected gain "
               f"{best['mc_gain']:.3f} ± {best['mc_se']:.3f} nats (Laplace "
               f"{best['laplace_gain']:.3f}); {len(ranked)} candidates; wrote {out}")
    if "plan" in result:
        tot = result["plan_total"]
        typer.echo(f"plan: {tot['oven_runs']} oven run(s), {tot['oven_days']} oven-day(s), "
                   f"expected gain {tot['mc_gain']:.3f} nats (conditions scored "
                   "independently): " + "; ".join(
                       f"{r['condition']} ({r['oven_days']} d)" for r in result["plan"]))
    for r in result.get("plan", []):
        if r["outside_calibrated"]:
            typer.echo(f"warning: {r['condition']} is outside the calibrated conditions: "
                       + ", ".join(r["outside_calibrated"]) + " (an extrapolation of the "
                       "map)", err=True)


def _new_conditions(post, texts) -> list[tuple]:
    """``(label, posterior of a new series there, the calibrated series whose noise it
    borrows, the conditions outside the calibrated range)`` per condition; the noise comes
    from the series of the same material with the nearest water content (the balance floor
    in I_c units scales with the water)."""
    from ..calibration.internal import (
        condition_defaults,
        condition_label,
        new_series_posterior,
        outside_calibrated,
        parse_condition,
    )

    hier, defaults = condition_defaults(post)
    out = []
    for text in texts:
        row = parse_condition(text, defaults=defaults, materials=hier["materials"],
                              where=f"--condition {text!r}")
        label = condition_label(row)
        same = {s: c for s, c in hier["series"].items() if c["material"] == row["material"]}
        nearest = min(same or hier["series"],
                      key=lambda s: abs(hier["series"][s]["w_L"] - row["w_L"]))
        if any(label == o[0] for o in out):
            raise UserError(f"--condition {text!r}: given twice")
        out.append((label, new_series_posterior(post, [row]), nearest,
                    outside_calibrated(post, row)))
    return out


def _rank_one(model, post, *, budget, ic_budget, target, own, tb, target_ratio, target_kpa,
              fx, seed, iters, lr, starts, n_screen, source):
    """Optimised, uniform and given experiments of one series, ranked (eqs. X3, X5–X7);
    the crossing time's draws (design target) and the one-sample gain curve."""
    import numpy as np

    from . import _eig as E

    phi = None
    if target == "design":
        phi, gphi = E.crossing_target(model, post, target_ratio=target_ratio,
                                      target_kPa=target_kpa, conditions=fx, source=source)
        G = E.target_matrix(model, target, gphi)
    else:
        G = E.target_matrix(model, target)
    opt = E.optimize_experiment(model, budget, ic_budget, G=G, bounds=tb, starts=starts,
                                iters=iters, lr=lr, n_draws=n_screen, seed=seed)
    cands = []
    for i, r in enumerate(sorted(opt, key=lambda r: -r["laplace"])):
        t_all = np.array(r["experiment"].t_record + r["experiment"].t_ic)
        if any(np.allclose(t_all, np.array(c[1].t_record + c[1].t_ic), rtol=0.01)
               for c in cands):
            continue  # the same local optimum from another start
        cands.append((f"optimised (start {i + 1})", r["experiment"]))
    cands.append(("uniform", E.uniform_experiment(budget, ic_budget, tb)))
    if own:
        cands.append(("given (--times)", E.Experiment(own, E.uniform_experiment(
            0, ic_budget, tb).t_ic)))
    ranked = E.rank_experiments(model, cands, G=G, phi=phi, n_screen=n_screen, seed=seed)
    t_grid = np.geomspace(tb[0], tb[1], 48)
    curve = E.gain_curve(model, t_grid, G=G, n_screen=n_screen)
    return ranked, phi, {**curve, "t_h": t_grid}


def _figure(res: dict, synthetic: bool) -> bytes:
    """Gain of one added sample vs its drying time, and the ranked candidates' gains."""
    import io
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        g = res["gain_vs_time"]
        a1.plot(g["t_h"], g["strength_sample"], "C0", label="one strength sample (+ its I_c)")
        a1.plot(g["t_h"], g["ic_sample"], "C2", label="one weighed sample (I_c only)")
        best = res["candidates"][0]
        for t in best["t_strength_h"]:
            a1.axvline(t, color="C3", lw=0.8, ls=":")
        a1.set_xscale("log")
        a1.set_xlabel("drying time t (h)")
        a1.set_ylabel("Laplace gain (nats)")
        a1.set_title(f"gain vs time ({res['target']}); dotted: best experiment", fontsize=9)
        a1.legend(fontsize=8)
        c = res["candidates"]
        y = np.arange(len(c))
        a2.barh(y, [r["mc_gain"] for r in c], xerr=[2 * r["mc_se"] for r in c], color="C0",
                alpha=0.7, label="Monte Carlo ± 2 se")
        a2.plot([r["laplace_gain"] for r in c], y, "k|", ms=12, label="Laplace")
        a2.set_yticks(y, [f"{r['rank']}. {r['label']}" for r in c], fontsize=8)
        a2.invert_yaxis()
        a2.set_xlabel("expected gain (nats)")
        a2.legend(fontsize=8)
        fig.set_layout_engine("tight")
        if synthetic:
            from ..calibration.internal import label_synthetic

            label_synthetic(fig, True)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
    return buf.getvalue()
