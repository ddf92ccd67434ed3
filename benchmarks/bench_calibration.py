"""Benchmarks of issue 4, in one run (docs/calibration.md §7 records the results).

1. The default calibration of the bundled campaign (4 chains × 1000 warmup + 1000 draws),
   as the user runs it: ``cembond calibrate --out DIR`` in a fresh process; wall time
   (compilation included), R-hat, ESS, divergences, and peak memory (getrusage of the child).
2. Bands: ``time_bands`` for 4000 draws × 200 times, after compilation.
3. emcee + scipy ``solve_ivp`` (BDF) on the same likelihood, priors and data, for a fixed
   wall-time budget, started in the posterior bulk (a favourable start); ESS/s side by side.

Usage::

    python benchmarks/bench_calibration.py [--emcee-seconds 60] [--skip-emcee] [--out DIR]
    python benchmarks/bench_calibration.py --direct 600   # 4. one series, both ESS measured

4. ``--direct``: NUTS and emcee on one synthetic series (6 parameters), emcee run long
   enough that its autocorrelation time, hence its ESS, is measured, not bounded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run_calibration(out: Path, extra: list[str]) -> dict:
    exe = Path(sys.executable).with_name("cembond")
    cmd = [str(exe), "calibrate", "--out", str(out), "--no-figures", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"calibrate failed: {proc.stderr}")
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    run = json.loads((out / "run.json").read_text())
    return {"cmd": " ".join(cmd[1:]), "process_wall_s": wall, "sampler_wall_s": run["wall_s"],
            "init_s": run["init_s"], "peak_rss_MB": peak_mb, **run["diagnostics"]}


def bands_timing(post_path: Path) -> dict:
    from cembond_jax.calibration import load_posterior, time_bands

    post = load_posterior(post_path)
    t = np.linspace(0.0, 18.0, 200)
    t0 = time.perf_counter()
    time_bands(post, t)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    b = time_bands(post, t)
    second = time.perf_counter() - t0
    return {"draws": post.n, "series": len(post.series), "times": 200,
            "first_call_s": first, "after_compile_s": second,
            "shape": list(b["I_c"].shape)}


# --------------------------------------------------------------------------- emcee side


def numpy_model(data, priors, n_nodes: int, smoothing: float):
    """The calibration model's log posterior in NumPy/SciPy, forward by solve_ivp (BDF)."""
    from scipy import stats
    from scipy.integrate import solve_ivp
    from scipy.special import betaln, log_ndtr

    from cembond_jax.kinetics._operator import _build

    rho, w, A, e, _, _, _ = _build(n_nodes)
    S = len(data.series)
    if data.latent_rows.size or data.infer_sigma_Ic and data.sample_ic_sd is None:
        pass
    names = ["i_T"] + [f"D[{s}]" for s in data.series] + [f"t_T[{s}]" for s in data.series] \
        + ["k", "sigma_L_kPa"] + (["sigma_Ic"] if data.infer_sigma_Ic else []) + ["sigma_log"]

    def lp_prior(name, x):
        p = priors[name]
        a = p.args
        if p.dist == "lognormal":
            if not a["low"] <= x <= a["high"]:
                return -np.inf
            z = (math.log(x) - math.log(a["median"])) / a["sd_log"]
            za = (math.log(a["low"]) - math.log(a["median"])) / a["sd_log"]
            zb = (math.log(a["high"]) - math.log(a["median"])) / a["sd_log"]
            mass = np.log(stats.norm.cdf(zb) - stats.norm.cdf(za))
            return -0.5 * z * z - math.log(a["sd_log"] * x * math.sqrt(2 * math.pi)) - mass
        if p.dist == "beta":
            if not 0 < x < 1:
                return -np.inf
            return (a["a"] - 1) * math.log(x) + (a["b"] - 1) * math.log1p(-x) - betaln(a["a"],
                                                                                       a["b"])
        if p.dist == "halfnormal":
            if x <= 0:
                return -np.inf
            return stats.halfnorm.logpdf(x, scale=a["scale"])
        raise NotImplementedError(p.dist)

    _ = log_ndtr

    def forward(i_T, D, t_T):
        beta = -math.log1p(-i_T) / t_T
        tau = data.R_mm**2 / D
        s_out = data.times / tau

        def f(s, u):
            return A @ u + e * (-math.expm1(-beta * s * tau))

        sol = solve_ivp(f, (0.0, s_out[-1]), np.zeros(n_nodes), method="BDF", t_eval=s_out,
                        jac=A, rtol=1e-7, atol=1e-10)
        if not sol.success:
            return None
        g = -np.expm1(-beta * data.times)
        return np.vstack([sol.y, g[None]]).T  # (T, N+1)

    def log_post(theta):
        theta = np.asarray(theta)
        i_T = theta[0]
        D = theta[1:1 + S]
        tT = theta[1 + S:1 + 2 * S]
        k, sL = theta[1 + 2 * S], theta[2 + 2 * S]
        j = 3 + 2 * S
        sIc = theta[j] if data.infer_sigma_Ic else None
        slog = theta[-1]
        lp = lp_prior("i_T", i_T) + lp_prior("k", k) + lp_prior("sigma_L_kPa", sL) \
            + lp_prior("sigma_log", slog)
        lp += sum(lp_prior("D_mm2_per_h", d) + lp_prior("t_T_h", t) for d, t in zip(D, tT,
                                                                                    strict=True))
        if sIc is not None:
            lp += lp_prior("sigma_Ic", sIc)
        if not np.isfinite(lp):
            return -np.inf
        I_all = np.empty((S, data.times.size))
        r_all = np.empty_like(I_all)
        for s in range(S):
            F = forward(i_T, D[s], tT[s])
            if F is None:
                return -np.inf
            I_all[s] = F @ w
            x = F - i_T
            y = np.clip(x / smoothing, 0, 1) if smoothing > 0 else (x > 0).astype(float)
            r_all[s] = 1 + (k - 1) / (1 - i_T) * ((x * y * y * (3 - 2 * y)) @ w)
        mu = I_all[data.ic_series, data.ic_tidx]
        sd = np.where(np.isfinite(data.ic_sd), data.ic_sd, sIc if sIc is not None else 1.0)
        ll = stats.norm.logpdf(data.ic_obs, mu, sd).sum()
        I_s = I_all[data.st_series, data.st_tidx]
        r_s = r_all[data.st_series, data.st_tidx]
        rows = data.st_ic_rows
        sd1 = sIc if data.sample_ic_sd is None else data.sample_ic_sd
        ll += stats.norm.logpdf(data.st_ic_obs[rows], I_s[rows], sd1 / np.sqrt(data.st_n[rows])
                                ).sum()
        ll += stats.norm.logpdf(np.log(data.st_sigma), np.log(sL * r_s),
                                slog / np.sqrt(data.st_n)).sum() - np.log(data.st_sigma).sum()
        return lp + ll

    return names, log_post


def posterior_matrix(post, n_series: int) -> np.ndarray:
    """NUTS draws as rows in ``numpy_model``'s parameter order (i_T, D, t_T, k, σ_L,
    [σ_Ic], σ_log)."""
    cols = [post["i_T"].values.ravel()[:, None], post["D_mm2_per_h"].values.reshape(-1, n_series),
            post["t_T_h"].values.reshape(-1, n_series), post["k"].values.ravel()[:, None],
            post["sigma_L_kPa"].values.ravel()[:, None]]
    if "sigma_Ic" in post:
        cols.append(post["sigma_Ic"].values.ravel()[:, None])
    cols.append(post["sigma_log"].values.ravel()[:, None])
    return np.hstack(cols)


def run_emcee(log_post, draws: np.ndarray, seconds: float, min_steps: int, seed: int):
    """emcee with ``2·ndim + 2`` walkers started from NUTS draws (the posterior bulk, a
    favourable start), for about ``seconds``. Returns the chain (steps, walkers, ndim) and
    the run's numbers."""
    import emcee

    ndim = draws.shape[1]
    nw = 2 * ndim + 2
    rng = np.random.default_rng(seed)
    p0 = draws[rng.choice(draws.shape[0], nw, replace=False)]
    t0 = time.perf_counter()
    lp0 = np.array([log_post(x) for x in p0])
    t_eval = (time.perf_counter() - t0) / nw
    sampler = emcee.EnsembleSampler(nw, ndim, log_post)
    n_steps = max(min_steps, int(seconds / (t_eval * nw)))
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, n_steps, progress=False)
    wall = time.perf_counter() - t0
    return sampler.get_chain(), {"walkers": nw, "steps": n_steps, "wall_s": wall,
                                 "s_per_logpost": t_eval,
                                 "lp0_finite": bool(np.all(np.isfinite(lp0)))}


def emcee_run(post_nc: Path, seconds: float, seed: int = 0) -> dict:

    from cembond_jax.calibration import build_priors, prepare_data
    from cembond_jax.calibration._arviz import from_netcdf
    from cembond_jax.calibration._calibrate import sigma_L_center
    from cembond_jax.calibration._cli import _campaign_inputs
    from cembond_jax.data import reference_campaign_path

    ic, st, meta = _campaign_inputs(reference_campaign_path())
    data = prepare_data(ic, st, R_mm=meta.get("R_mm", 12.5), ic_sd_floor=meta["ic_sd_floor"])
    priors = build_priors(None, sigma_L_center(meta))
    idata = from_netcdf(post_nc)
    n_nodes = int(idata.posterior.attrs["n_nodes"])
    names, log_post = numpy_model(data, priors, n_nodes, float(idata.posterior.attrs["smoothing"]))
    chain, run = run_emcee(log_post, posterior_matrix(idata.posterior, len(data.series)),
                           seconds, 10, seed)
    half = chain[chain.shape[0] // 2:]
    ess = [float(az_ess(np.swapaxes(half[:, :, j], 0, 1)))  # walkers as chains
           for j in range(chain.shape[2])]
    wall = run["wall_s"]
    return {**run,
            "min_ess_bulk_2nd_half": float(np.min(ess)),
            "ess_per_s": float(np.min(ess)) / wall,
            # every log-posterior evaluation yields at most one independent draw: an upper
            # bound on emcee's ESS/s whatever its autocorrelation time
            "max_samples_per_s": run["walkers"] * run["steps"] / wall,
            "note": "ESS of walkers treated as chains over the second half, started from "
            "independent NUTS posterior draws: for runs shorter than the autocorrelation "
            "time it reflects the start, not the sampler; use max_samples_per_s as the bound"}


def emcee_direct(seconds: float, seed: int = 0) -> dict:
    """NUTS vs emcee side by side on one synthetic series (6 parameters), both measured.

    NUTS: the calibration pipeline in this process (4 chains × 1000 + 1000, compilation
    included in its wall time). emcee: the same log posterior in NumPy/SciPy (solve_ivp BDF),
    ``2·ndim + 2`` walkers started from NUTS draws (favourable), run for ``seconds``; its
    ESS from the integrated autocorrelation time over the last two thirds.
    """
    import emcee

    from cembond_jax.calibration import RunConfig, calibrate, synthetic_tables

    ic, st = synthetic_tables(D=17.0, t_T=9.0, i_T=0.9, k=20.0, sigma_L_kPa=1.0, seed=3)
    t0 = time.perf_counter()
    cal = calibrate(ic, st, metadata={"d_min_mm": 0.5, "d_max_mm": 0.7, "synthetic": True},
                    config={"model": {"sample_ic": "all"}}, run=RunConfig(seed=seed))
    nuts_wall = time.perf_counter() - t0
    nuts_ess = float(cal.numbers["min_ess_bulk"])
    data, priors = cal.data, cal.priors
    names, log_post = numpy_model(data, priors, cal.result.cfg.n_nodes, cal.result.cfg.smoothing)
    chain, run = run_emcee(log_post, posterior_matrix(cal.idata.posterior, 1), seconds, 30,
                           seed)
    chain = chain[run["steps"] // 3:]
    nw, ndim, wall = run["walkers"], chain.shape[2], run["wall_s"]
    tau = emcee.autocorr.integrated_time(chain, tol=0)
    kept = chain.shape[0]
    ess = nw * kept / np.max(tau)
    ess_az = min(float(az_ess(np.swapaxes(chain[:, :, j], 0, 1))) for j in range(ndim))
    return {
        "nuts": {"wall_s": nuts_wall, "min_ess_bulk": nuts_ess,
                 "ess_per_s": nuts_ess / nuts_wall, "max_r_hat": cal.numbers["max_r_hat"],
                 "divergences": cal.numbers["divergences"]},
        "emcee": {**run, "tau_max": float(np.max(tau)), "tau": tau.tolist(),
                  "kept_steps_over_tau": kept / float(np.max(tau)),
                  "ess_from_tau": ess, "ess_bulk_arviz_walkers_as_chains": ess_az,
                  "ess_per_s": ess / wall},
        "ratio_ess_per_s": (nuts_ess / nuts_wall) / (ess / wall),
        "note": "emcee's τ is reliable when kept_steps_over_tau >= 50 (emcee docs); "
        "NUTS wall includes compilation, emcee's excludes nothing it needs",
    }


def az_ess(x):
    from cembond_jax.calibration._arviz import az

    return az().ess(x, method="bulk")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--emcee-seconds", type=float, default=60.0)
    ap.add_argument("--skip-emcee", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--extra", default="", help="extra args for cembond calibrate")
    ap.add_argument("--direct", type=float, default=0.0, metavar="SECONDS",
                    help="only the one-series NUTS vs emcee comparison, emcee run this long")
    args = ap.parse_args()
    if args.direct:
        import cembond_jax._jax  # noqa: F401  (float64)
        from cembond_jax.calibration import configure_devices

        configure_devices(4)  # parallel chains, as the CLI runs them

        res = {"cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg(),
               "direct": emcee_direct(args.direct), "load_avg_end": os.getloadavg()}
        print(json.dumps(res, indent=2))
        return
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_cal_")) / "run"
    res = {"cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg()}
    res["calibration"] = run_calibration(out, args.extra.split())
    print(json.dumps(res, indent=2), flush=True)
    res["bands"] = bands_timing(out / "posterior.nc")
    print(json.dumps(res["bands"], indent=2), flush=True)
    if not args.skip_emcee:
        em = emcee_run(out / "posterior.nc", args.emcee_seconds)
        cal = res["calibration"]
        nuts_ess_s = cal["min_ess_bulk"] / cal["process_wall_s"]
        res["emcee"] = em
        res["ess_per_s"] = {"nuts_min_ess_bulk_per_wall_s": nuts_ess_s,
                            "emcee_min_ess_bulk_per_s": em["ess_per_s"],
                            "ratio": nuts_ess_s / max(em["ess_per_s"], 1e-12),
                            "emcee_upper_bound_per_s": em["max_samples_per_s"],
                            "ratio_lower_bound": nuts_ess_s / em["max_samples_per_s"],
                            "tau_emcee_needed_for_100x": 100 * em["max_samples_per_s"]
                            / nuts_ess_s}
    res["load_avg_end"] = os.getloadavg()
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
