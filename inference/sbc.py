"""Simulation-based calibration (Talts et al. 2018) of the calibration model.

For each of ``--n`` data sets: draw θ from the prior, simulate one series of I_c(t) and
strength data (the model's own noise, the bundled campaign's design: 13 drying times,
5 I_c replicates, 2 strength samples per time), run NUTS, and record the rank of each true
parameter among ``--thin`` thinned posterior draws. If the inference is calibrated the
ranks are uniform; a χ² test per parameter (``--bins`` bins) checks it.

One compiled sampler serves every data set: the observations are a jitted model argument
(``jit_model_args=True``) and the design (times, rows) is fixed.

Usage::

    python inference/sbc.py [--n 200] [--warmup 300] [--draws 300] [--thin 99] [--seed 0]
                            [--out inference/results/sbc]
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
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--thin", type=int, default=99, help="posterior draws kept for the rank")
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="inference/results/sbc")
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp
    from numpyro.infer import MCMC, NUTS, init_to_median
    from scipy import stats

    import cembond_jax._jax  # noqa: F401  (float64)
    from cembond_jax.calibration._model import calibration_model, forward, prepare_data
    from cembond_jax.calibration._priors import build_priors, numpy_draws
    from cembond_jax.calibration._synthetic import synthetic_tables

    priors = build_priors(None, 1.0)
    ic, st = synthetic_tables(ic_times=TIMES, strength_times=TIMES, reps=2)
    data = prepare_data(ic, st, sample_ic_sd=0.01, sample_ic="all")  # independent samples
    ic_se = data.ic_sd  # known standard errors (0.01/√3)
    rng = np.random.default_rng(args.seed)

    fwd = jax.jit(lambda i_T, D, t_T, k: forward(
        i_T, D[None], t_T[None], k, jnp.asarray(data.times), R_mm=data.R_mm, n_nodes=32,
        smoothing=0.002, solver="exact")[:2])

    model = functools.partial(calibration_model, data, priors, n_nodes=32, smoothing=0.002,
                              solver="exact")

    def wrapped(obs):
        return model(obs=obs)

    mcmc = MCMC(NUTS(wrapped, init_strategy=init_to_median(num_samples=15)),
                num_warmup=args.warmup, num_samples=args.draws, num_chains=1,
                jit_model_args=True, progress_bar=False)
    ranks = {p: [] for p in PARAMS}
    divs, t0 = [], time.perf_counter()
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
        mcmc.run(jax.random.PRNGKey(args.seed * 100003 + i),
                 {k: jnp.asarray(v) for k, v in obs.items()}, extra_fields=("diverging",))
        s = mcmc.get_samples()
        divs.append(int(np.asarray(mcmc.get_extra_fields()["diverging"]).sum()))
        idx = np.linspace(0, args.draws - 1, args.thin).astype(int)
        for p in PARAMS:
            x = np.asarray(s[p]).reshape(args.draws, -1)[idx, 0]
            ranks[p].append(int(np.sum(x < th[p])))
        if (i + 1) % 10 == 0:
            print(f"{i + 1}/{args.n} data sets, {time.perf_counter() - t0:.0f} s", flush=True)
    wall = time.perf_counter() - t0

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    L = args.thin + 1  # possible ranks 0..thin
    result = {"n": args.n, "warmup": args.warmup, "draws": args.draws, "thin": args.thin,
              "bins": args.bins, "seed": args.seed, "wall_s": wall,
              "datasets_with_divergences": int(np.sum(np.array(divs) > 0)), "params": {}}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, len(PARAMS), figsize=(3 * len(PARAMS), 2.6))
    for a, p in zip(ax, PARAMS, strict=True):
        rk = np.asarray(ranks[p])
        counts, _ = np.histogram(rk, bins=args.bins, range=(0, L))
        chi2, pval = stats.chisquare(counts)
        result["params"][p] = {"counts": counts.tolist(), "chi2": float(chi2),
                               "p_value": float(pval)}
        a.bar(np.arange(args.bins), counts, color="C0")
        exp = args.n / args.bins
        lo, hi = stats.binom.ppf([0.005, 0.995], args.n, 1 / args.bins)
        a.axhspan(lo, hi, color="0.85", zorder=0)
        a.axhline(exp, color="k", lw=0.8)
        a.set_title(f"{p}\np = {pval:.2f}", fontsize=8)
        a.set_xticks([])
    fig.suptitle(f"SBC rank histograms ({args.n} data sets; grey: 99 % band of a uniform bin)")
    fig.tight_layout()
    fig.savefig(out / "sbc_ranks.png", dpi=100)
    (out / "sbc.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
