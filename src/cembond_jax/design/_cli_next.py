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
                    n_nodes, out, overwrite, figure) -> None:
    """Rank candidate next experiments by their expected information gain and write them
    (the options common to every objective are checked by ``design_cmd``)."""
    from .._limits import check_limit
    from .._outputs import OutputPlan
    from ._conditions import parse_assignments
    from ._eig import DEFAULT_TIMES, TIME_RANGE, check_times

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
    check_times(own, tb, "--times")
    if own and len(own) != budget:
        raise UserError(f"--times: {len(own)} times for a --budget of {budget} samples")
    fx = parse_assignments(fix, "--fix", pairs=False)
    if "time" in fx:
        raise UserError("--fix: next-experiment chooses the times itself; fix T, RH, R or "
                        "flow (the conditions of the design target)")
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
    model = E.eig_model(post, series=series, n_draws=mc_draws, seed=seed, n_nodes=n_nodes,
                        source=posterior)
    n_screen = min(draws, mc_draws)
    phi = None
    if target == "design":
        phi, gphi = E.crossing_target(model, post, target_ratio=target_ratio,
                                      target_kPa=target_kpa, conditions=fx, source=posterior)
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
    result = {
        "objective": "next-experiment",
        "target": target,
        "target_parameters": list(model.names),
        "series": post.settings.series[post.series_index(series, posterior)],
        "budget": {"strength_samples": budget, "ic_samples": ic_budget},
        "candidates": ranked,
        "gain_vs_time": {"t_h": t_grid, "strength_sample": curve["record"],
                         "ic_sample": curve["ic"]},
        "noise": {"s_I": model.s_I, "sigma_log": model.s_y, "outlier_frac": model.pi,
                  "clock_sd": model.tau, "clock_nodes": int(model.nodes.shape[0])},
        "settings": {
            "posterior": os.path.abspath(posterior), "draws_laplace": n_screen,
            "mc_draws": mc_draws, "seed": seed, "iters": iters, "lr": lr, "starts": starts,
            "time_bounds_h": list(tb), "n_nodes": model.n_nodes,
            "target_ratio": target_ratio, "target_kPa": target_kpa, "conditions": fx,
            "posterior_synthetic": bool(post.settings.synthetic),
        },
        "units": "nats (natural-log information); mc_se: Monte Carlo standard error",
        "elapsed_s": time.perf_counter() - t0,
    }
    if phi is not None:
        result["current_crossing_time_h"] = {
            "median": float(np.exp(np.median(phi))),
            f"q{prob:g}": float(np.exp(np.quantile(phi, prob)))}
    files = {out_p: strict_json(result, indent=2) + "\n"}
    if fig_p is not None:
        files[fig_p] = _figure(result, post.settings.synthetic)
    plan.write_files(files)
    best = ranked[0]
    typer.echo(f"next-experiment ({target}): best {best['label']}: strength at "
               f"{', '.join(f'{t:.3g}' for t in best['t_strength_h'])} h; expected gain "
               f"{best['mc_gain']:.3f} ± {best['mc_se']:.3f} nats (Laplace "
               f"{best['laplace_gain']:.3f}); {len(ranked)} candidates; wrote {out}")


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
        fig.tight_layout()
        if synthetic:
            from ..calibration.internal import label_synthetic

            label_synthetic(fig, True)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
    return buf.getvalue()
