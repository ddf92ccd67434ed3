"""Does the recommended next experiment shrink the posterior more than a uniform one?
(issue 12, docs/design.md §9.5). SYNTHETIC data throughout.

A small synthetic campaign (one series, known truth) is calibrated; from its posterior the
next experiment of ``--budget`` strength samples is optimised (Laplace EIG, eq. X3) and
ranked (nested MC, eq. X5) against the uniform experiment of the same budget. In each
replication both experiments are simulated at the truth (fresh noise), appended to the
campaign, and the campaign is recalibrated with each; the target's posterior (the block
θ of eq. X1) is compared: ``½ ln det Cov(θ)`` (the Gaussian entropy up to a constant) and
the sd of each parameter.

Usage::

    nice -n 10 python inference/next_experiment.py [--reps 20] [--budget 4]
        [--warmup 300] [--draws 300] [--chains 1] [--out inference/results/next_experiment]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

TRUTH = dict(i_T=0.9, D=17.0, t_T=9.0, k=20.0, sigma_L_kPa=1.0)
CAMPAIGN = dict(ic_times=(0.5, 1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 18.0),
                strength_times=(2.0, 6.0, 10.0, 14.0, 18.0), reps=1)


def _tables(times, seed, ic_times=()):
    from cembond_jax import calibration as cal

    return cal.synthetic_tables(**TRUTH, ic_times=ic_times, strength_times=times, reps=1,
                                seed=seed)


def _concat(a, b):
    import dataclasses

    return dataclasses.replace(a, **{f.name: np.concatenate([getattr(a, f.name),
                                                             getattr(b, f.name)])
                                     for f in dataclasses.fields(a)
                                     if isinstance(getattr(a, f.name), np.ndarray)})


def _calibrate(ic, st, cfg):
    """NUTS on the tables; the block θ (eq. X1) and a Posterior for the EIG model."""
    from cembond_jax import Params
    from cembond_jax import calibration as cal

    data = cal.prepare_data(ic, st, sample_ic="all")  # synthetic: independent samples
    s = {k: np.asarray(v).reshape((-1,) + np.shape(v)[2:])
         for k, v in cal.run_nuts(data, cal.build_priors(None, 1.0), cfg).samples.items()}
    params = Params(s["i_T"], s["D_mm2_per_h"], s["t_T_h"], s["k"], 12.5)
    post = cal.Posterior(params, s["sigma_L_kPa"], None,
                         cal.RunSettings(series=("s1",), synthetic=True),
                         {"clock_nodes": 1, "ic_sd_floor": 0.0},
                         noise={k: s[k] for k in ("sigma_Ic", "sigma_log") if k in s})
    th = np.stack([np.log(s["i_T"] / (1 - s["i_T"])), np.log(s["D_mm2_per_h"][:, 0]),
                   np.log(s["t_T_h"][:, 0]), np.log(s["k"]), np.log(s["sigma_L_kPa"])], -1)
    return post, th


def _summary(th):
    C = np.cov(th.T)
    return {"half_logdet": float(0.5 * np.linalg.slogdet(C)[1]),
            "sd": [float(x) for x in np.sqrt(np.diag(C))]}


def _write(args, designs, ranked, th0, reps, names, t0) -> dict:
    """The results so far (written after every replication, so a cut run keeps them)."""
    wins = sum(x["recommended_wins"] for x in reps)
    gain = {k: [_summary(th0)["half_logdet"] - x[k]["half_logdet"] for x in reps]
            for k in designs}
    res = {"SYNTHETIC": True, "truth": TRUTH, "campaign": CAMPAIGN, "designs": designs,
           "ranking": ranked, "prior": _summary(th0), "reps": reps, "wins": wins,
           "n_reps": len(reps),
           "mean_realised_gain": {k: float(np.mean(v)) for k, v in gain.items()},
           "params": list(names), "args": vars(args),
           "elapsed_s": time.perf_counter() - t0}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "next_experiment.json").write_text(json.dumps(res, indent=2))
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--budget", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--chains", type=int, default=1)
    ap.add_argument("--mc-draws", type=int, default=256)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="inference/results/next_experiment")
    args = ap.parse_args()

    import cembond_jax._jax  # noqa: F401
    from cembond_jax import calibration as cal
    from cembond_jax.design import _eig as E

    t0 = time.perf_counter()
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws,
                        seed=args.seed, clock_nodes=1, outliers=False, init_candidates=64,
                        progress_bar=False)
    ic0, st0 = cal.synthetic_tables(**TRUTH, **CAMPAIGN, seed=11)
    post, th0 = _calibrate(ic0, st0, cfg)
    model = E.eig_model(post, n_draws=min(args.mc_draws, post.n), seed=args.seed)
    opt = E.optimize_experiment(model, args.budget, 0, starts=4, iters=args.iters,
                                n_draws=64, seed=args.seed, progress=False)
    cands = [(f"optimised {i}", r["experiment"]) for i, r in enumerate(opt)]
    uni = E.uniform_experiment(args.budget, 0)
    ranked = E.rank_experiments(model, cands + [("uniform", uni)], progress=False)
    best = next(r for r in ranked if r["label"] != "uniform")
    designs = {"recommended": tuple(best["t_strength_h"]), "uniform": uni.t_record}
    print(f"SYNTHETIC campaign calibrated; recommended {designs['recommended']} "
          f"(NMC {best['mc_gain']:.3f} ± {best['mc_se']:.3f}), uniform {designs['uniform']} "
          f"(NMC {next(r for r in ranked if r['label'] == 'uniform')['mc_gain']:.3f})",
          flush=True)
    reps, res = [], None
    for r in range(args.reps):
        row = {}
        for name, times in designs.items():
            ic1, st1 = _tables(times, seed=1000 + r)
            _, th = _calibrate(_concat(ic0, ic1), _concat(st0, st1), cfg)
            row[name] = _summary(th)
        row["recommended_wins"] = (row["recommended"]["half_logdet"]
                                   < row["uniform"]["half_logdet"])
        reps.append(row)
        res = _write(args, designs, ranked, th0, reps, E.PARAM_NAMES, t0)
        print(f"rep {r}: ½ln det Cov recommended {row['recommended']['half_logdet']:.3f}, "
              f"uniform {row['uniform']['half_logdet']:.3f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"recommended beats uniform in {res['wins']}/{len(reps)} replications; mean realised "
          f"gain ½ln det ratio: recommended {res['mean_realised_gain']['recommended']:.3f}, "
          f"uniform {res['mean_realised_gain']['uniform']:.3f} nats")


if __name__ == "__main__":
    main()
