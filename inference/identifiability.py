"""What I_c(t) alone identifies, and what the strength data add (physics-notes §5).

One synthetic series with a known truth is calibrated twice: with the I_c(t) data only and
with I_c(t) + strength. The I_c-only posterior pins the two combinations that the drying
kinetics depend on, ``D/R²`` and ``β = −ln(1 − i_T)/t_T``, but leaves ``i_T`` and ``k``
at their priors (``k`` does not enter I_c at all; ``i_T`` only through β, traded against
``t_T``). The joint posterior pins all four.

Both runs use the lab likelihood (docs/calibration.md §1, eqs. L1–L7) with the CLI's
settings: the noise sites ``sigma_Ic``, ``clock_sd`` (informed by the I_c rows and their
replicate sds in both runs), ``sigma_log`` and ``outlier_frac`` (prior only in the I_c-only
run, which has no strength samples) are sampled but not reported.

Usage::

    python inference/identifiability.py [--warmup 500] [--draws 500] [--chains 2]
                                        [--out inference/results/identifiability]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

TRUTH = dict(i_T=0.9, D=17.0, t_T=9.0, k=20.0, sigma_L_kPa=1.0, R=12.5)


def _ic_only(data):
    z = np.zeros(0)
    zi = np.zeros(0, dtype=np.int32)
    return dataclasses.replace(
        data, st_t=z, st_series=zi, st_tidx=zi, st_has_t=np.zeros(0, bool), st_ic_obs=z,
        st_sigma=z, st_n=z, st_ic_rows=zi, latent_rows=zi, unit="ratio")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="inference/results/identifiability")
    args = ap.parse_args()

    import cembond_jax._jax  # noqa: F401
    from cembond_jax import calibration as cal

    ic, st = cal.synthetic_tables(i_T=TRUTH["i_T"], D=TRUTH["D"], t_T=TRUTH["t_T"], k=TRUTH["k"],
                              sigma_L_kPa=TRUTH["sigma_L_kPa"], seed=5)
    priors = cal.build_priors(None, 1.0)
    joint = cal.prepare_data(ic, st, sample_ic="all")  # synthetic: independent samples
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws, seed=args.seed,
                    init_candidates=128)
    post = {}
    for name, data in (("I_c only", _ic_only(joint)), ("I_c + strength", joint)):
        s = cal.run_nuts(data, priors, cfg).samples
        i_T, D, t_T, k = (np.asarray(s[p]).reshape(-1) for p in ("i_T", "D_mm2_per_h",
                                                                    "t_T_h", "k"))
        post[name] = {"i_T": i_T, "D_mm2_per_h": D, "t_T_h": t_T, "k": k,
                      "D_over_R2_per_h": D / TRUTH["R"] ** 2,
                      "beta_per_h": -np.log1p(-i_T) / t_T}
    truth = {"i_T": TRUTH["i_T"], "D_mm2_per_h": TRUTH["D"], "t_T_h": TRUTH["t_T"],
             "k": TRUTH["k"], "D_over_R2_per_h": TRUTH["D"] / TRUTH["R"] ** 2,
             "beta_per_h": -np.log1p(-TRUTH["i_T"]) / TRUTH["t_T"]}
    rows = {}
    for name, d in post.items():
        rows[name] = {}
        for p, x in d.items():
            lo, hi = np.quantile(x, [0.05, 0.95])
            rows[name][p] = {"median": float(np.median(x)), "q5": float(lo), "q95": float(hi),
                             "rel_width_90": float((hi - lo) / np.median(x))}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "identifiability.json").write_text(json.dumps({"truth": truth, "posterior": rows,
                                                         "args": vars(args)}, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(truth)
    fig, ax = plt.subplots(1, len(names), figsize=(2.8 * len(names), 2.6))
    for a, p in zip(ax, names, strict=True):
        for j, (lab, d) in enumerate(post.items()):
            a.hist(d[p], bins=50, density=True, histtype="stepfilled", alpha=0.5,
                   color=f"C{j}", label=lab)
        a.axvline(truth[p], color="k", lw=1)
        a.set_title(p, fontsize=8)
        a.set_yticks([])
    ax[0].legend(fontsize=6)
    fig.suptitle("posteriors from I_c(t) alone vs I_c(t) + strength (black: truth)")
    fig.tight_layout()
    fig.savefig(out / "identifiability.png", dpi=100)
    print("| parameter | truth | I_c only: median [5 %, 95 %] "
          "| I_c + strength: median [5 %, 95 %] |")
    print("|---|---|---|---|")
    for p in names:
        a, b = rows["I_c only"][p], rows["I_c + strength"][p]
        print(f"| `{p}` | {truth[p]:.4g} | {a['median']:.4g} [{a['q5']:.4g}, {a['q95']:.4g}] | "
              f"{b['median']:.4g} [{b['q5']:.4g}, {b['q95']:.4g}] |")


if __name__ == "__main__":
    main()
