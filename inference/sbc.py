"""Simulation-based calibration (Talts et al. 2018) of the calibration model.

For each of ``--n`` data sets: draw θ from the prior, simulate one series of I_c(t) and
strength data (the model's own noise, the bundled campaign's design: 13 drying times,
5 I_c replicates, 2 strength samples per time), run the calibration's pipeline — the start
search of the CLI (prior candidates scored, the best descended by Adam) and ``--chains``
NUTS chains — and record the rank of each true parameter among ``--thin`` posterior draws
thinned evenly from the pooled chains. If the inference is calibrated the ranks are
uniform; a χ² test per parameter (``--bins`` bins) checks it. Per data set the truth, the
ranks, R-hat, ESS and divergences are kept in ``sbc.json``.

The whole pipeline is one jitted function of (key, observations, start candidates),
compiled once (:mod:`cembond_jax.calibration._compiled`): about 1 s per data set.

Usage::

    python inference/sbc.py [--n 200] [--chains 4] [--warmup 500] [--draws 500]
                            [--thin 99] [--bins 10] [--seed 0] [--out inference/results/sbc]
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np

PARAMS = ("i_T", "D_mm2_per_h", "t_T_h", "k", "sigma_L_kPa", "sigma_log")
TIMES = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--thin", type=int, default=99, help="posterior draws kept for the rank")
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--dense-mass", action="store_true",
                    help="dense mass matrix (the CLI's default is diagonal)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="inference/results/sbc")
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from scipy import stats

    import cembond_jax._jax  # noqa: F401  (float64)
    from cembond_jax import calibration as cal

    # the sampler's internals this study reuses (one compiled sampler for every data set)
    from cembond_jax.calibration._compiled import compiled_sampler
    from cembond_jax.calibration._modes import flatten_draws, mode_weights, weighted_resample
    from cembond_jax.calibration._priors import numpy_draws
    from cembond_jax.calibration._runner import start_candidates

    priors = cal.build_priors(None, 1.0)
    ic, st = cal.synthetic_tables(ic_times=TIMES, strength_times=TIMES, reps=2)
    data = cal.prepare_data(ic, st, sample_ic_sd=0.01, sample_ic="all")  # independent samples
    ic_se = data.ic_sd  # known standard errors (0.01/√3)
    rng = np.random.default_rng(args.seed)

    # the CLI's settings (RunConfig defaults: N = 32, exact path, 256 start candidates,
    # the best max(2·chains, 8) descended for 300 steps) with this study's chain lengths
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws,
                    dense_mass=args.dense_mass)
    kw = cfg.model_kwargs()
    fwd = jax.jit(lambda i_T, D, t_T, k: cal.forward(
        i_T, D[None], t_T[None], k, jnp.asarray(data.times), R_mm=data.R_mm, **kw)[:2])

    model = functools.partial(cal.calibration_model, data, priors, **kw)

    def wrapped(obs):
        return model(obs=obs)

    run = compiled_sampler(wrapped, cfg)
    ranks = {p: [] for p in PARAMS}
    ranks_equal = {p: [] for p in PARAMS}
    records, t0 = [], time.perf_counter()
    idx = np.linspace(0, args.chains * args.draws - 1, args.thin).astype(int)
    for i in range(args.n):
        th = {p: float(numpy_draws(priors[p], (), rng)) for p in PARAMS}
        I, r = fwd(th["i_T"], jnp.asarray(th["D_mm2_per_h"]), jnp.asarray(th["t_T_h"]), th["k"])
        I, r = np.asarray(I)[0], np.asarray(r)[0]
        obs = {
            "Ic_obs": I[data.ic_tidx] + ic_se * rng.standard_normal(ic_se.size),
            "Ic_sample_obs": I[data.st_tidx] + 0.01 * rng.standard_normal(data.st_tidx.size),
            "sigma_obs": th["sigma_L_kPa"] * r[data.st_tidx]
            * np.exp(th["sigma_log"] * rng.standard_normal(data.st_tidx.size)),
        }
        cand = {k: jnp.asarray(v) for k, v in
                start_candidates(data, priors, cfg.init_candidates, rng).items()}
        out = run(jax.random.PRNGKey(args.seed * 100003 + i),
                  {k: jnp.asarray(v) for k, v in obs.items()}, cand)
        s = {p: np.asarray(out["samples"][p]).reshape(args.chains, args.draws) for p in PARAMS}
        rec = {"truth": th, "rank": {}, "r_hat": {}, "ess_bulk": {},
               "divergences": int(np.asarray(out["diverging"]).sum()),
               "mean_steps": float(np.asarray(out["num_steps"]).mean()),
               "chain_means": {p: s[p].mean(axis=1).tolist() for p in PARAMS},
               "init_pe": np.asarray(out["init_pe"]).tolist()}
        modes = mode_weights(flatten_draws(out["z"]), np.asarray(out["potential_energy"]))
        w = modes.draw_weights(args.draws)
        rec["modes"] = {"n": modes.n_modes, "share": modes.share.tolist(),
                        "labels": modes.labels.tolist()}
        rec["rank_equal"] = {}
        for p in PARAMS:
            x = s[p].reshape(-1)
            rk = int(np.sum(weighted_resample(x, w, args.thin, rng) < th[p]))
            ranks[p].append(rk)
            rec["rank"][p] = rk
            rk0 = int(np.sum(x[idx] < th[p]))
            ranks_equal[p].append(rk0)
            rec["rank_equal"][p] = rk0
            rec["r_hat"][p] = float(split_gelman_rubin(s[p])) if args.chains > 1 else None
            rec["ess_bulk"][p] = float(effective_sample_size(s[p]))
        records.append(rec)
        if (i + 1) % 10 == 0:
            print(f"{i + 1}/{args.n} data sets, {time.perf_counter() - t0:.0f} s", flush=True)
    wall = time.perf_counter() - t0

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    L = args.thin + 1  # possible ranks 0..thin
    rhat = [max(v for v in r["r_hat"].values() if v is not None) for r in records] \
        if args.chains > 1 else []
    result = {"n": args.n, "chains": args.chains, "dense_mass": args.dense_mass,
              "warmup": args.warmup, "draws": args.draws,
              "thin": args.thin, "bins": args.bins, "seed": args.seed, "wall_s": wall,
              "datasets_with_divergences": int(sum(r["divergences"] > 0 for r in records)),
              "datasets_rhat_over_1.01": int(sum(x > 1.01 for x in rhat)),
              "datasets_min_ess_under_thin": int(sum(
                  min(r["ess_bulk"].values()) < args.thin for r in records)),
              "params": {}}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result["datasets_with_2+_modes"] = int(sum(r["modes"]["n"] > 1 for r in records))
    result["params_equal_chain_weights"] = {}
    fig, axes = plt.subplots(2, len(PARAMS), figsize=(3 * len(PARAMS), 5.0), squeeze=False)
    rows = (("params", ranks, "mode-weighted"),
            ("params_equal_chain_weights", ranks_equal, "chains weighed equally"))
    lo, hi = stats.binom.ppf([0.005, 0.995], args.n, 1 / args.bins)
    for ax, (key, rks, label) in zip(axes, rows, strict=True):
        for a, p in zip(ax, PARAMS, strict=True):
            counts, _ = np.histogram(np.asarray(rks[p]), bins=args.bins, range=(0, L))
            chi2, pval = stats.chisquare(counts)
            result[key][p] = {"counts": counts.tolist(), "chi2": float(chi2),
                              "p_value": float(pval)}
            a.bar(np.arange(args.bins), counts, color="C0" if key == "params" else "C1")
            a.axhspan(lo, hi, color="0.85", zorder=0)
            a.axhline(args.n / args.bins, color="k", lw=0.8)
            a.set_title(f"{p} ({label})\np = {pval:.2g}", fontsize=8)
            a.set_xticks([])
    fig.suptitle(f"SBC rank histograms, synthetic data ({args.n} data sets drawn from the "
                 "prior; grey: 99 % band of a uniform bin)")
    fig.tight_layout()
    fig.savefig(out / "sbc_ranks.png", dpi=100)
    result["datasets"] = records
    (out / "sbc.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "datasets"}, indent=2))


if __name__ == "__main__":
    main()
