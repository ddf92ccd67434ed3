"""Does the recommended next experiment shrink the posterior more than a uniform one, and
is the predicted information gain the realised one? (issue 12, docs/design.md §9.6).
SYNTHETIC data throughout.

A small synthetic campaign (one series, known truth) is calibrated (the first posterior
p₁); from it the next experiment of ``--budget`` strength samples is optimised (Laplace EIG,
eq. X3) and ranked (nested MC, eq. X5) against the uniform experiment of the same budget
(or ``--times`` gives the recommended times, skipping the optimisation). In each
replication both experiments are simulated (fresh noise), appended to the campaign, and
the campaign is recalibrated with each (p₂). The realised gain about the block θ of eq. X1:

* ``kl``: KL(p₂ ‖ p₁) by the kNN estimate (eq. X11) — its expectation over the
  experiment's data is the expected information gain (EIG, the mutual information);
* ``dH``: H(p₁) − H(p₂) by the kNN entropy (eq. X10), the same expectation;
* ``half_logdet``: ``½ ln det Cov`` reduction (the Gaussian proxy, secondary: it adds the
  negentropy of a skewed p₁) and each parameter's sd.

``--truth fixed`` (default): the experiments are simulated at the campaign's truth, so the
mean realised gain is E[gain | θ*], not the EIG (it depends on where θ* sits in p₁).
``--truth posterior``: each replication simulates at a draw of p₁ (θ and the noise sites
sigma_Ic, sigma_log), the setting whose mean realised gain *is* the EIG.

Usage::

    nice -n 10 python inference/next_experiment.py [--reps 20] [--budget 4]
        [--warmup 200] [--draws 800] [--first-draws 2000] [--truth fixed|posterior]
        [--times 6.5,9.9,11.8,17.7] [--out inference/results/next_experiment]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

TRUTH = dict(i_T=0.9, D=17.0, t_T=9.0, k=20.0, sigma_L_kPa=1.0)
NOISE = dict(sigma_log=0.1, sample_ic_sd=0.01)  # synthetic_tables' defaults
CAMPAIGN = dict(ic_times=(0.5, 1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 18.0),
                strength_times=(2.0, 6.0, 10.0, 14.0, 18.0), reps=1)
KNN_K = 5


def _tables(times, seed, truth=None, noise=None):
    from cembond_jax import calibration as cal

    return cal.synthetic_tables(**(truth or TRUTH), **(noise or NOISE), ic_times=(),
                                strength_times=times, reps=1, seed=seed)


def _concat(a, b):
    import dataclasses

    return dataclasses.replace(a, **{f.name: np.concatenate([getattr(a, f.name),
                                                             getattr(b, f.name)])
                                     for f in dataclasses.fields(a)
                                     if isinstance(getattr(a, f.name), np.ndarray)})


def _calibrate(ic, st, cfg):
    """NUTS on the tables: the draws (flattened) of every site."""
    from cembond_jax import calibration as cal

    data = cal.prepare_data(ic, st, sample_ic="all")  # synthetic: independent samples
    return {k: np.asarray(v).reshape((-1,) + np.shape(v)[2:])
            for k, v in cal.run_nuts(data, cal.build_priors(None, 1.0), cfg).samples.items()}


def _posterior(s):
    """A Posterior for the EIG model from the draws."""
    from cembond_jax import Params
    from cembond_jax import calibration as cal

    params = Params(s["i_T"], s["D_mm2_per_h"], s["t_T_h"], s["k"], 12.5)
    return cal.Posterior(params, s["sigma_L_kPa"], None,
                         cal.RunSettings(series=("s1",), synthetic=True),
                         {"clock_nodes": 1, "ic_sd_floor": 0.0},
                         noise={k: s[k] for k in ("sigma_Ic", "sigma_log") if k in s})


def _theta(s):
    """The block θ of eq. X1 per draw (n, 5)."""
    return np.stack([np.log(s["i_T"] / (1 - s["i_T"])), np.log(s["D_mm2_per_h"][:, 0]),
                     np.log(s["t_T_h"][:, 0]), np.log(s["k"]), np.log(s["sigma_L_kPa"])], -1)


def _window(th) -> int:
    """kNN chain window (eq. X10): twice the largest integrated autocorrelation time."""
    tau = []
    for x in th.T:
        x = x - x.mean()
        f = np.correlate(x, x, "full")[x.size - 1:] / (x @ x)
        cut = np.argmax(f < 0.05) if np.any(f < 0.05) else f.size
        tau.append(1.0 + 2.0 * f[1:cut].sum())
    return int(min(np.ceil(2 * max(tau)), th.shape[0] // 10))


def _summary(th):
    from cembond_jax.design import knn_entropy

    C = np.cov(th.T)
    w = _window(th)
    return {"half_logdet": float(0.5 * np.linalg.slogdet(C)[1]),
            "H_knn": knn_entropy(th, KNN_K, w), "window": w,
            "negentropy": float(0.5 * np.linalg.slogdet(2 * np.pi * np.e * C)[1]
                                - knn_entropy(th, KNN_K, w)),
            "sd": [float(x) for x in np.sqrt(np.diag(C))]}


def _realised(th, th0, s0):
    from cembond_jax.design import knn_kl

    s = _summary(th)
    return {**s, "kl": knn_kl(th, th0, KNN_K, s["window"]), "dH": s0["H_knn"] - s["H_knn"],
            "d_half_logdet": s0["half_logdet"] - s["half_logdet"]}


def _mean_se(v):
    v = np.asarray(v, float)
    return [float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else None]


def _write(args, designs, predicted, s0, reps, names, t0) -> dict:
    """The results so far (written after every replication, so a cut run keeps them)."""
    keys = ("kl", "dH", "d_half_logdet")
    res = {"SYNTHETIC": True, "truth": TRUTH, "noise": NOISE, "campaign": CAMPAIGN,
           "designs": designs, "predicted": predicted, "prior": s0, "reps": reps,
           "wins": {k: sum(x["recommended_wins"][k] for x in reps) for k in keys},
           "n_reps": len(reps),
           "mean_realised_gain": {d: {k: _mean_se([x[d][k] for x in reps]) for k in keys}
                                  for d in designs},
           "paired_difference": {k: _mean_se([x["recommended"][k] - x["uniform"][k]
                                              for x in reps]) for k in keys},
           "params": list(names), "args": vars(args),
           "elapsed_s": time.perf_counter() - t0}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"next_experiment{args.suffix}.json").write_text(json.dumps(res, indent=2))
    return res


def _predict(E, post, designs, mc_draws, seed, noise=None):
    """NMC/PCE (X5–X6) of each design: with ``mc_draws`` draws as the tool takes them, and
    with all draws of p₁ (the converged bracket); ``noise``: (s_I, s_y) instead of the
    posterior medians."""
    import dataclasses

    from cembond_jax._jax import jax, jnp

    out = {}
    for M in (mc_draws, post.n):
        model = E.eig_model(post, n_draws=min(M, post.n), seed=seed)
        if noise is not None:
            model = dataclasses.replace(model, s_I=noise[0], s_y=noise[1])
        for name, t in designs.items():
            L = E._jit_loglik(model, jax.random.PRNGKey(seed), jnp.asarray(t), jnp.zeros(0))
            nm = {k: float(v) for k, v in E.nested_mc(L).items()}
            out.setdefault(name, {})[f"M{model.n}"] = nm
        out["noise"] = {"s_I": model.s_I, "s_y": model.s_y}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--budget", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--draws", type=int, default=800)
    ap.add_argument("--first-draws", type=int, default=2000)
    ap.add_argument("--first-warmup", type=int, default=300)
    ap.add_argument("--chains", type=int, default=1)
    ap.add_argument("--mc-draws", type=int, default=256)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--truth", choices=("fixed", "posterior"), default="fixed")
    ap.add_argument("--times", default=None, help="recommended strength times (h), skip the "
                    "optimisation")
    ap.add_argument("--reuse-first", action="store_true",
                    help="load the first posterior from OUT/first_posterior.npz")
    ap.add_argument("--out", default="inference/results/next_experiment")
    ap.add_argument("--suffix", default="")
    ap.add_argument("--resume", action="store_true",
                    help="keep the replications in the output file and add --reps more")
    args = ap.parse_args()

    import cembond_jax._jax  # noqa: F401
    from cembond_jax import calibration as cal
    from cembond_jax.design import _eig as E

    t0 = time.perf_counter()
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws,
                        seed=args.seed, clock_nodes=1, outliers=False, init_candidates=64,
                        progress_bar=False)
    ic0, st0 = cal.synthetic_tables(**TRUTH, **CAMPAIGN, seed=11)
    first = Path(args.out) / "first_posterior.npz"
    if args.reuse_first:
        s_first = dict(np.load(first))
    else:
        import dataclasses

        s_first = _calibrate(ic0, st0, dataclasses.replace(
            cfg, warmup=args.first_warmup, draws=args.first_draws))
        first.parent.mkdir(parents=True, exist_ok=True)
        np.savez(first, **s_first)
    post, th0 = _posterior(s_first), _theta(s_first)
    uni = E.uniform_experiment(args.budget, 0)
    if args.times is None:
        model = E.eig_model(post, n_draws=min(args.mc_draws, post.n), seed=args.seed)
        opt = E.optimize_experiment(model, args.budget, 0, starts=4, iters=args.iters,
                                    n_draws=64, seed=args.seed, progress=False)
        cands = [(f"optimised {i}", r["experiment"]) for i, r in enumerate(opt)]
        ranked = E.rank_experiments(model, cands + [("uniform", uni)], progress=False)
        rec = tuple(next(r for r in ranked if r["label"] != "uniform")["t_strength_h"])
    else:
        ranked, rec = None, tuple(float(x) for x in args.times.split(","))
    designs = {"recommended": rec, "uniform": uni.t_record}
    out = Path(args.out) / f"next_experiment{args.suffix}.json"
    old = json.loads(out.read_text()) if args.resume and out.exists() else {}
    reps = old.get("reps", [])
    predicted = old.get("predicted") or {
        "median_noise": _predict(E, post, designs, args.mc_draws, args.seed),
        "ranking": ranked}
    if args.truth == "fixed" and "truth_noise" not in predicted:
        # the EIG had the noise medians been the truth's noise
        predicted["truth_noise"] = _predict(E, post, designs, args.mc_draws, args.seed,
                                            (NOISE["sample_ic_sd"], NOISE["sigma_log"]))
    s0 = _summary(th0)
    print(f"SYNTHETIC first posterior: {post.n} draws, negentropy {s0['negentropy']:.2f} "
          f"nats; predicted {json.dumps(predicted['median_noise'])}", flush=True)
    rng = np.random.default_rng(2000 + args.seed)
    res = None
    for r in range(len(reps) + args.reps):
        row = {}
        truth, noise = None, None
        j = int(rng.integers(post.n))  # drawn for every replication, kept or not
        if r < len(reps):
            continue
        if args.truth == "posterior":
            truth = dict(i_T=float(s_first["i_T"][j]), D=float(s_first["D_mm2_per_h"][j, 0]),
                         t_T=float(s_first["t_T_h"][j, 0]), k=float(s_first["k"][j]),
                         sigma_L_kPa=float(s_first["sigma_L_kPa"][j]))
            noise = dict(sigma_log=float(s_first["sigma_log"][j]),
                         sample_ic_sd=float(s_first["sigma_Ic"][j, 0]))
            row["truth"] = {**truth, **noise}
        for name, times in designs.items():
            ic1, st1 = _tables(times, 1000 + r, truth, noise)
            s = _calibrate(_concat(ic0, ic1), _concat(st0, st1), cfg)
            row[name] = _realised(_theta(s), th0, s0)
            row[name]["sigma_log_median"] = float(np.median(s["sigma_log"]))
        row["recommended_wins"] = {k: row["recommended"][k] > row["uniform"][k]
                                   for k in ("kl", "dH", "d_half_logdet")}
        reps.append(row)
        res = _write(args, designs, predicted, s0, reps, E.PARAM_NAMES, t0)
        print(f"rep {r}: " + ", ".join(
            f"{d} KL {row[d]['kl']:.2f} dH {row[d]['dH']:.2f} d½lndet "
            f"{row[d]['d_half_logdet']:.2f}" for d in designs)
            + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"mean realised gain: {json.dumps(res['mean_realised_gain'])}; wins {res['wins']}/"
          f"{len(reps)}")


if __name__ == "__main__":
    main()
