"""Pool simulation-based-calibration runs done in several processes.

``sbc.py`` runs are independent when their seeds differ, so their rank counts add up. This
pools the bin counts of runs made with the same ``--thin`` and ``--bins``, tests the pooled
histogram for uniformity (χ²) and draws it.

Usage::

    python inference/sbc_combine.py RUN_DIR [RUN_DIR ...] --out inference/results/sbc
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def mode_calibration(datasets: list[dict]) -> dict | None:
    """Are the mode weights (eq. W2) calibrated? Over the two-mode data sets, how often the
    truth lies in the heavier mode, against the frequency W2's shares predict and the
    frequency equal chain weights predict (Poisson-binomial mean and sd, reliability bins).

    The truth's mode is the one nearest in (ln D, logit i_T, ln t_T), distances scaled by
    the gap between the two modes' centres (chain means).
    """
    rows = []
    for d in datasets:
        m = d.get("modes", {})
        if m.get("n") != 2:
            continue
        lab = np.asarray(m["labels"])
        cm = d["chain_means"]

        def feat(D, iT, tT):
            return np.array([np.log(D), np.log(iT / (1 - iT)), np.log(tT)])

        cen = [np.mean([feat(cm["D_mm2_per_h"][c], cm["i_T"][c], cm["t_T_h"][c])
                        for c in np.flatnonzero(lab == k)], axis=0) for k in (0, 1)]
        gap = np.abs(cen[0] - cen[1]) + 1e-12
        t = d["truth"]
        ft = feat(t["D_mm2_per_h"], t["i_T"], t["t_T_h"])
        in0 = np.max(np.abs(ft - cen[0]) / gap) <= np.max(np.abs(ft - cen[1]) / gap)
        rows.append((m["share"][0], float(in0), float(np.mean(lab == 0))))
    if not rows:
        return None
    r = np.asarray(rows)
    out = {"two_mode_datasets": len(rows), "truth_in_heavier_mode": int(r[:, 1].sum())}
    for name, col in (("W2_shares", 0), ("equal_chain_weights", 2)):
        p = r[:, col]
        out[f"expected_by_{name}"] = float(p.sum())
        out[f"sd_by_{name}"] = float(np.sqrt(np.sum(p * (1 - p))))
        q = np.clip(np.where(r[:, 1] == 1, p, 1 - p), 1e-3, 1.0)
        out[f"mean_log_score_{name}"] = float(np.mean(np.log(q)))
    out["reliability"] = []
    for lo, hi in ((0.5, 0.7), (0.7, 0.9), (0.9, 1.0 + 1e-9)):
        sel = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if sel.any():
            out["reliability"].append({
                "W2_share_bin": [lo, min(hi, 1.0)], "datasets": int(sel.sum()),
                "mean_W2_share": float(r[sel, 0].mean()),
                "observed_frequency": float(r[sel, 1].mean()),
                "mean_chain_count_share": float(r[sel, 2].mean())})
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", help="folders holding an sbc.json each")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from scipy import stats

    runs = [json.loads((Path(r) / "sbc.json").read_text()) for r in args.runs]
    keys = {(r["thin"], r["bins"], r["warmup"], r["draws"], r.get("chains", 1),
             r.get("dense_mass", False)) for r in runs}
    if len(keys) != 1:
        raise SystemExit("error: runs differ in thin/bins/warmup/draws/chains/dense_mass: "
                         f"{sorted(keys)}")
    seeds = [r["seed"] for r in runs]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"error: runs share a seed ({seeds}): they are not independent")
    n = sum(r["n"] for r in runs)
    bins = runs[0]["bins"]
    result = {
        "n": n,
        "runs": [{"seed": r["seed"], "n": r["n"], "wall_s": r["wall_s"]} for r in runs],
        "warmup": runs[0]["warmup"],
        "draws": runs[0]["draws"],
        "chains": runs[0].get("chains", 1),
        "dense_mass": runs[0].get("dense_mass", False),
        "thin": runs[0]["thin"],
        "bins": bins,
    }
    for key in ("datasets_with_divergences", "datasets_rhat_over_1.01",
                "datasets_min_ess_under_thin", "datasets_with_2+_modes"):
        if all(key in r for r in runs):
            result[key] = sum(r[key] for r in runs)
    groups = ["params"] + (["params_equal_chain_weights"]
                           if all("params_equal_chain_weights" in r for r in runs) else [])
    for g in groups:
        result[g] = {}
        for p in runs[0][g]:
            counts = np.sum([r[g][p]["counts"] for r in runs], axis=0)
            chi2, pval = stats.chisquare(counts)
            result[g][p] = {"counts": counts.tolist(), "chi2": float(chi2),
                            "p_value": float(pval)}

    if all("datasets" in r for r in runs):
        mc = mode_calibration([d for r in runs for d in r["datasets"]])
        if mc is not None:
            result["mode_weight_calibration"] = mc

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["params"])
    fig, axes = plt.subplots(len(groups), len(names), figsize=(3 * len(names),
                                                             2.5 * len(groups)), squeeze=False)
    lo, hi = stats.binom.ppf([0.005, 0.995], n, 1 / bins)
    labels = {"params": "mode-weighted" if len(groups) > 1 else "",
              "params_equal_chain_weights": "chains weighed equally"}
    for ax, g in zip(axes, groups, strict=True):
        for a, p in zip(ax, names, strict=True):
            c = result[g][p]["counts"]
            a.bar(np.arange(bins), c, color="C0" if g == "params" else "C1")
            a.axhspan(lo, hi, color="0.85", zorder=0)
            a.axhline(n / bins, color="k", lw=0.8)
            lab = f" ({labels[g]})" if labels[g] else ""
            a.set_title(f"{p}{lab}\np = {result[g][p]['p_value']:.2g}", fontsize=8)
            a.set_xticks([])
    fig.suptitle(f"SBC rank histograms, synthetic data, pooled ({n} data sets from "
                 f"{len(runs)} runs; grey: 99 % band of a uniform bin)")
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "sbc_ranks.png", dpi=100)
    (out / "sbc.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
