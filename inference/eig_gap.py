"""Why the realised ``½ ln det`` reduction of the next-experiment validation was ~3× the
predicted EIG (issue 12, docs/design.md §9.6). SYNTHETIC data throughout.

Reads the first posterior p₁ (``first_posterior.npz`` of ``next_experiment.py``) and the
posteriors p₂ recalibrated after one replication of each design at the fixed truth, and
splits the realised Gaussian-proxy gain exactly into

    ½ ln det C₁ − ½ ln det C₂ = [J(p₁) − J(p₂)] + [H₁ + E_p₂ ln p₁] + KL(p₂ ‖ p₁),

``J`` the negentropy (Gaussian entropy − kNN entropy, eq. X10), the middle term how far
the log-density of p₁ where p₂ sits exceeds its average (zero in expectation over the data,
≈ d/2 when the truth sits at p₁'s mode; ΔH − KL by the identity), and the KL (eq. X11),
whose expectation over the data is the EIG. ``--nmc``: the EIG (X5–X6) of the two designs
by how many and which draws of p₁, at the noise medians and at the truth's noise.

Usage::

    nice -n 10 python inference/eig_gap.py [--recalibrate] [--nmc]
        [--dir inference/results/next_experiment] [--out JSON]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

DESIGNS = {"recommended": (6.495005726135246, 9.879347965278765, 11.819028487916174,
                           17.715016170661553),
           "uniform": (3.21875, 9.15625, 15.09375, 21.03125)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="inference/results/next_experiment")
    ap.add_argument("--recalibrate", action="store_true",
                    help="recalibrate replication 0 of each design (300 + 2000 draws)")
    ap.add_argument("--nmc", action="store_true")
    ap.add_argument("--out", default=None, help="the JSON (default: DIR/eig_gap.json)")
    args = ap.parse_args()

    import next_experiment as NE

    import cembond_jax._jax  # noqa: F401
    from cembond_jax import calibration as cal
    from cembond_jax.design import knn_entropy

    d = Path(args.dir)
    s1 = dict(np.load(d / "first_posterior.npz"))
    th0 = NE._theta(s1)
    res = {"SYNTHETIC": True, "n_first": int(th0.shape[0])}
    gauss = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * np.cov(th0.T))[1]
    res["first_negentropy_by_window"] = {w: float(gauss - knn_entropy(th0, NE.KNN_K, w))
                                         for w in (0, 20, 50, 100)}
    blocks = [0.5 * np.linalg.slogdet(np.cov(th0[i:i + 200].T))[1]
              for i in range(0, th0.shape[0] - 199, 200)]
    res["first_half_logdet"] = float(0.5 * np.linalg.slogdet(np.cov(th0.T))[1])
    res["first_half_logdet_200_blocks"] = {"values": [float(b) for b in blocks],
                                           "sd": float(np.std(blocks, ddof=1))}
    truth = np.array([np.log(NE.TRUTH["i_T"] / (1 - NE.TRUTH["i_T"])), np.log(NE.TRUTH["D"]),
                      np.log(NE.TRUTH["t_T"]), np.log(NE.TRUTH["k"]),
                      np.log(NE.TRUTH["sigma_L_kPa"])])
    dev = truth - th0.mean(0)
    from scipy.stats import skew

    res["first_skewness"] = [float(x) for x in skew(th0, axis=0)]
    res["truth_mahalanobis2"] = float(dev @ np.linalg.solve(np.cov(th0.T), dev))
    s0 = NE._summary(th0)
    cfg = cal.RunConfig(chains=1, warmup=300, draws=2000, seed=0, clock_nodes=1,
                        outliers=False, init_candidates=64, progress_bar=False)
    ic0, st0 = cal.synthetic_tables(**NE.TRUTH, **NE.CAMPAIGN, seed=11)
    for name, times in DESIGNS.items():
        f = d / f"fixed_truth_r0_{name}.npz"
        if args.recalibrate:
            ic1, st1 = NE._tables(times, 1000)
            np.savez(f, **NE._calibrate(NE._concat(ic0, ic1), NE._concat(st0, st1), cfg))
        if f.exists():
            z = dict(np.load(f))
            r = NE._realised(z["th"] if "th" in z else NE._theta(z), th0, s0)
            r["mode_term"] = r["dH"] - r["kl"]  # H₁ + E_p₂ ln p₁
            r["negentropy_difference"] = s0["negentropy"] - r["negentropy"]
            res[f"fixed_truth_r0_{name}"] = r
    res["first"] = s0
    if args.nmc:
        import dataclasses

        from cembond_jax._jax import jax, jnp
        from cembond_jax.design import _eig as E

        base = E.eig_model(NE._posterior(s1), n_draws=200, seed=0)
        n = th0.shape[0]
        sels = {"200 consecutive": np.arange(200), "200 thinned": np.arange(0, n, n // 200),
                "1000 thinned": np.arange(0, n, max(n // 1000, 1)), "all": np.arange(n)}
        tab = {}
        for label, s_y in (("median", base.s_y), ("truth", NE.NOISE["sigma_log"])):
            for sel, idx in sels.items():
                m = dataclasses.replace(base, theta=jnp.asarray(th0[idx]), s_y=s_y)
                for name, t in DESIGNS.items():
                    L = E._jit_loglik(m, jax.random.PRNGKey(0), jnp.asarray(t), jnp.zeros(0))
                    tab[f"{name} | s_y {label} {s_y:.3f} | {sel}"] = {
                        k: float(v) for k, v in E.nested_mc(L).items()}
        res["nmc"] = tab
    out = Path(args.out) if args.out else d / "eig_gap.json"
    old = json.loads(out.read_text()) if out.exists() else {}
    out.write_text(json.dumps({**old, **res}, indent=2))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
