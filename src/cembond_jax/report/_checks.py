"""Plain-language verdicts on the sampler and the fit (pure functions of arrays and numbers).

Thresholds are those of diagnostics.txt (docs/calibration.md §5): R-hat <= 1.01, bulk and
tail ESS >= 400, no divergences, E-BFMI >= 0.3.
"""

from __future__ import annotations

import math

import numpy as np

SITE_LABELS = {"Ic_obs": "I_c(t) table", "Ic_var_obs": "replicate variances of the table",
               "Ic_sample_obs": "I_c of strength samples", "sigma_obs": "strength samples"}
# observed site -> the constant_data variable with each observation's series
SITE_SERIES = {"Ic_obs": "ic_series", "sigma_obs": "strength_series",
               "Ic_sample_obs": "strength_series"}


def _ok(good: bool | None, yes: str, no: str) -> dict:
    if good is None:
        return {"status": "unknown", "text": no}
    return {"status": "ok" if good else "warn", "text": yes if good else no}


def sampler_verdicts(nums: dict) -> list[dict]:
    """One verdict per diagnostic of run.json's ``diagnostics`` numbers (missing: unknown)."""

    def num(key):
        v = nums.get(key)
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else v

    out = []
    d, n = num("divergences"), num("transitions")
    out.append({"name": "divergences", "value": "not recorded" if d is None else f"{d} of {n}",
                **_ok(None if d is None else d == 0,
                      "none: the sampler followed the posterior's curvature everywhere",
                      "some transitions diverged: the posterior may be biased; raise "
                      "target_accept or tighten unidentified priors" if d else "not recorded")})
    r = num("max_r_hat")
    nm = int(num("n_modes") or 1)
    no_rhat = ("cannot be computed (one chain?): run >= 4 chains before trusting "
               "convergence" if "max_r_hat" in nums else "not recorded")
    out.append({"name": "max R-hat",
                "value": ("n/a" if "max_r_hat" in nums else "not recorded") if r is None
                else f"{r:.4f} ({nums.get('worst_r_hat')})",
                **_ok(None if r is None else (r <= 1.01 or nm > 1),
                      "the chains agree (R-hat <= 1.01)" if nm == 1 else
                      "large across modes by construction; see the modes row",
                      "the chains disagree (R-hat > 1.01): run longer before using the "
                      "results" if r is not None else no_rhat)})
    e, et = num("min_ess_bulk"), num("min_ess_tail")
    out.append({"name": "min ESS (bulk / tail)",
                "value": "not recorded" if e is None else f"{e:.0f} / {et:.0f}",
                **_ok(None if e is None else (e >= 400 and et >= 400),
                      "enough independent draws for means and 90 % intervals (>= 400)",
                      "fewer than 400 effective draws: means and intervals carry a large "
                      "Monte Carlo error; increase --draws" if e is not None else "not recorded")})
    b = num("min_bfmi")
    out.append({"name": "min E-BFMI", "value": "not recorded" if b is None else f"{b:.3f}",
                **_ok(None if b is None else b >= 0.3,
                      "the sampler explored the energy distribution well (>= 0.3)",
                      "poor exploration (< 0.3): a funnel or heavy tail; consider dense_mass"
                      if b is not None else "not recorded")})
    t = num("tree_depth_saturated")
    out.append({"name": "tree depth saturated", "value": "not recorded" if t is None else str(t),
                **_ok(None if t is None else t == 0,
                      "no trajectory was cut short",
                      "some trajectories hit max_tree_depth (efficiency, not validity)"
                      if t else "not recorded")})
    shares = nums.get("mode_shares")
    if shares is None:
        out.append({"name": "modes", "value": "not recorded", "status": "unknown",
                    "text": "not recorded"})
    else:
        val = f"{nm}" + (f" (weights {', '.join(f'{s:.3f}' for s in shares)})" if nm > 1 else "")
        out.append({"name": "modes", "value": val,
                    **_ok(nm == 1, "all chains found the same explanation of the data",
                          "the chains settled in separate modes: the data admit more than one "
                          "explanation; summaries weigh each mode by its mass")})
    return out


def outside_share(pred: np.ndarray, obs: np.ndarray, prob: float) -> tuple[np.ndarray, float]:
    """Which observations lie outside the central ``prob`` interval of their predictive
    draws ``pred`` (draws on axis 0), and the share expected outside by chance.

    The test is on ranks: with N draws, an observation that is exchangeable with them has a
    rank r (number of draws below it) uniform on 0..N; it is outside when r < N(1-p)/2 or
    r > N(1+p)/2. The expected share counts those ranks exactly, so a small run (100 draws:
    ~2 % outside a "99 %" interval) is not mistaken for a misfit.
    """
    pred, obs = np.asarray(pred, float), np.asarray(obs, float)
    return outside_by_rank(np.sum(pred < obs[None], axis=0), pred.shape[0], prob)


def outside_by_rank(rank: np.ndarray, n: int, prob: float) -> tuple[np.ndarray, float]:
    """:func:`outside_share` from the ranks ``rank`` (draws below each observation) among
    ``n`` predictive draws: what ``posterior.nc`` keeps when it has no predictive draws."""
    rank = np.asarray(rank)
    lo, hi = n * (1 - prob) / 2, n * (1 + prob) / 2
    r = np.arange(n + 1)
    expected = float(np.mean((r < lo) | (r > hi)))
    return ((rank < lo) | (rank > hi)).astype(float), expected


def misfit_rows(idata, probs=(0.9, 0.99)) -> list[dict]:
    """Share of observations outside their posterior-predictive intervals, per observed site
    and series, the share expected by chance, and the binomial tail probability of seeing
    that many or more outside (see :func:`outside_share`)."""
    from scipy.stats import binom

    pp = getattr(idata, "posterior_predictive", None)
    od = getattr(idata, "observed_data", None)
    cd = getattr(idata, "constant_data", None)
    if od is None:
        return []
    rows = []
    for site in SITE_LABELS:
        if site not in od.data_vars:
            continue
        obs = np.asarray(od[site].values, float)
        if pp is not None and site in pp.data_vars:
            from ..calibration.internal import predictive_ranks

            rank, n_pred, _ = predictive_ranks(pp[site], od[site])
        elif cd is not None and f"rank_{site}" in cd.data_vars:
            rank = np.asarray(cd[f"rank_{site}"].values)
            n_pred = int(cd[f"rank_{site}"].attrs["n_draws"])
        else:
            continue
        seen = rank >= 0  # -1: not observed (a sample whose I_c was not measured)
        groups = [("all", seen)]
        sv = SITE_SERIES.get(site)
        if cd is not None and sv in cd.data_vars and cd[sv].size == obs.size:
            ser = np.asarray(cd[sv].values).astype(str)
            groups += [(s, seen & (ser == s)) for s in dict.fromkeys(ser[seen])]
        for name, m in groups:
            row = {"site": SITE_LABELS[site], "series": name, "n": int(m.sum())}
            for p in probs:
                out, expected = outside_by_rank(rank[m], n_pred, p)
                k, tag = int(out.sum()), round(p * 100)
                row[f"out{tag}"] = k / max(out.size, 1)
                row[f"exp{tag}"] = expected
                row[f"p{tag}"] = float(binom.sf(k - 1, out.size, expected))
                row[f"plow{tag}"] = float(binom.cdf(k, out.size, expected))
            rows.append(row)
    alpha = 0.01 / max(len(rows) * len(probs), 1)  # Bonferroni over every row and interval
    for row in rows:
        bad = min(row[f"p{round(p * 100)}"] for p in probs) < alpha
        wide = min(row[f"plow{round(p * 100)}"] for p in probs) < alpha
        if bad:
            row["status"], row["text"] = "warn", (
                f"more observations outside their intervals than chance allows (p < "
                f"{alpha:.2g}): the model misses something in these data")
        elif wide:
            row["status"], row["text"] = "unknown", (
                f"fewer observations outside than chance allows (p < {alpha:.2g}): the "
                "intervals are wider than these data need (noise overestimated)")
        else:
            row["status"], row["text"] = "ok", "consistent with the model"
    return rows
