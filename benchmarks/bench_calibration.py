"""Benchmarks of issue 4, in one run (docs/calibration.md §7 records the results).

1. The default calibration of the bundled campaign (4 chains × 1000 warmup + 1000 draws),
   as the user runs it: ``cembond calibrate --out DIR`` in a fresh process; wall time
   (compilation included), R-hat, ESS, divergences, and peak memory (getrusage of the child).
2. Bands: ``time_bands`` for 4000 draws × 200 times, after compilation.
3. emcee + scipy ``solve_ivp`` (BDF) on the same likelihood (the lab likelihood, eqs.
   L1–L7, with the run's clock nodes and outlier setting; the per-sample records through
   the JAX ``SampleRecords.log_prob``, see :func:`numpy_model`), priors and data, for a
   fixed wall-time budget, started in the posterior bulk (a favourable start); ESS/s side
   by side.

Usage::

    python benchmarks/bench_calibration.py [--emcee-seconds 60] [--skip-emcee] [--out DIR]
    python benchmarks/bench_calibration.py --direct 600   # 4. one series, both ESS measured

4. ``--direct``: NUTS and emcee on one synthetic series (9 parameters: i_T, D, t_T, k, σ_L,
   sigma_Ic, sigma_log, clock_sd, outlier_frac; 6 before the lab likelihood), emcee run long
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


def numpy_model(data, priors, n_nodes: int, smoothing: float, *,
                clock_nodes: int | None = None, outliers: bool = True, clock_refine: int = 1,
                rounding: int = 1):
    """The calibration model's log posterior in NumPy/SciPy, forward by solve_ivp (BDF).

    The independent baseline of the emcee comparison: the same priors, forward model (the
    MOL system of ``n_nodes`` cells and the field average of the strength, eq. S1) and
    likelihood (docs/calibration.md §1, eqs. L1–L7) as ``calibration_model`` with
    ``clock_nodes``, ``clock_refine``, ``outliers`` and ``rounding`` (eq. L7) as in the
    run, but the curves come
    from SciPy's BDF integrator, one ``solve_ivp`` per series at every drying time on every
    node of the clock (eq. L1), and the replicate rows (eqs. L5, L6) are NumPy/SciPy.
    **Not re-implemented:** the per-sample records (``samples_obs``, eq. L3, the closed-form
    integral over the clock of :class:`~cembond_jax.calibration._likelihood.SampleRecords`)
    are scored by that JAX distribution's ``log_prob`` through one jitted function (CPU,
    compiled once on the first call, then timed inside every log-posterior evaluation:
    about 2 % of one on the reference campaign, whose six BDF solves take the rest, so
    emcee's cost is still the SciPy side). Checked against NumPyro's ``log_density`` of
    the model to 1e-4 nats (the BDF tolerances) on the reference campaign and on one
    synthetic series, with and without the clock and the outliers.

    Returns ``(names, log_post)``: the parameter names in the order of ``theta`` —
    ``i_T``, ``D[s]``…, ``t_T[s]``…, ``k``, ``sigma_L_kPa`` (kPa data), ``sigma_Ic[s]``…
    (when inferred), ``sigma_log``, ``clock_sd`` (``clock_nodes`` > 1), ``outlier_frac``
    (``outliers``) — and the log posterior (``-inf`` outside the support or when a
    solve fails). Strength samples without a drying time (latent ``I_c_true``) are not
    supported.
    """
    import jax
    import jax.numpy as jnp
    from scipy import stats
    from scipy.integrate import solve_ivp
    from scipy.special import betaln, gammainc

    import cembond_jax._jax  # noqa: F401  (float64)
    from cembond_jax.calibration._likelihood import CLOCK_NODES, SD_CENSOR_MIN, SampleRecords
    from cembond_jax.calibration._likelihood import clock_nodes as gauss_hermite
    from cembond_jax.calibration._model import sample_values
    from cembond_jax.kinetics._operator import _build

    if data.latent_rows.size:
        raise NotImplementedError("numpy_model: strength samples without a drying time")
    rho, w, A, e, _, _, _ = _build(n_nodes)
    S = len(data.series)
    K = CLOCK_NODES if clock_nodes is None else int(clock_nodes)
    xk, wk = gauss_hermite(K, clock_refine)  # the run's curve nodes (eq. L1)
    kpa = data.unit == "kPa"
    infer_sIc = data.infer_sigma_Ic
    names = (["i_T"] + [f"D[{s}]" for s in data.series] + [f"t_T[{s}]" for s in data.series]
             + ["k"] + (["sigma_L_kPa"] if kpa else [])
             + ([f"sigma_Ic[{s}]" for s in data.series] if infer_sIc else []) + ["sigma_log"]
             + (["clock_sd"] if K > 1 else []) + (["outlier_frac"] if outliers else []))
    floor2 = np.asarray(data.floor, float) ** 2
    vr = data.var_rows
    s2_obs = data.ic_row_sd[vr] ** 2
    thr2 = np.maximum(data.floor[data.ic_series[vr]], SD_CENSOR_MIN) ** 2
    n_st = data.st_sigma.size
    has_I = np.zeros(n_st, bool)
    has_I[data.st_ic_rows] = True
    value = jnp.asarray(sample_values(data))
    sd_round = jnp.asarray(np.where(data.st_n > 1, 0.0, data.floor[data.st_series]))

    @jax.jit
    def records_lp(I_s, log_mu, sd_I, sd_log, pi):
        return jnp.sum(SampleRecords(I_s, log_mu, xk, wk, sd_I, sd_log, pi, has_I,
                                     sd_round=sd_round, rounding=rounding).log_prob(value))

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

    def forward(i_T, D, t_T, t_h):
        """States (len(t_h), N+1) at the times ``t_h`` (any order, repeats allowed)."""
        beta = -math.log1p(-i_T) / t_T
        tau = data.R_mm**2 / D
        t_u, inv = np.unique(t_h, return_inverse=True)
        s_out = t_u / tau

        def f(s, u):
            return A @ u + e * (-math.expm1(-beta * s * tau))

        sol = solve_ivp(f, (0.0, s_out[-1]), np.zeros(n_nodes), method="BDF", t_eval=s_out,
                        jac=A, rtol=1e-7, atol=1e-10)
        if not sol.success:
            return None
        g = -np.expm1(-beta * t_u)
        return np.vstack([sol.y, g[None]]).T[inv.ravel()]  # (len(t_h), N+1)

    def log_post(theta):
        theta = np.asarray(theta, float)
        it = iter(theta)

        def take(n):
            return np.array([next(it) for _ in range(n)])

        i_T = next(it)
        D, tT = take(S), take(S)
        k = next(it)
        sL = next(it) if kpa else 1.0
        sIc = take(S) if infer_sIc else np.full(S, data.sample_ic_sd or 0.0)
        slog = next(it)
        clock = next(it) if K > 1 else 0.0
        pi = next(it) if outliers else 0.0
        lp = lp_prior("i_T", i_T) + lp_prior("k", k) + lp_prior("sigma_log", slog)
        lp += sum(lp_prior("D_mm2_per_h", d) + lp_prior("t_T_h", t) for d, t in zip(D, tT,
                                                                                    strict=True))
        if kpa:
            lp += lp_prior("sigma_L_kPa", sL)
        if infer_sIc:
            lp += sum(lp_prior("sigma_Ic", x) for x in sIc)
        if K > 1:
            lp += lp_prior("clock_sd", clock)
        if outliers:
            lp += lp_prior("outlier_frac", pi)
        if not np.isfinite(lp):
            return -np.inf
        # the curves at every needed time on every clock node (eq. L1): (S, T, K refined)
        T = data.times.size
        tk = (data.times[:, None] * np.exp(clock * xk)[None, :]).ravel()
        I_all = np.empty((S, T, xk.size))
        r_all = np.empty_like(I_all)
        for s in range(S):
            F = forward(i_T, D[s], tT[s], tk)
            if F is None:
                return -np.inf
            I_all[s] = (F @ w).reshape(T, xk.size)
            x = F - i_T
            y = np.clip(x / smoothing, 0, 1) if smoothing > 0 else (x > 0).astype(float)
            r_all[s] = (1 + (k - 1) / (1 - i_T) * ((x * y * y * (3 - 2 * y)) @ w)).reshape(
                T, xk.size)
        sd2 = sIc**2
        ll = 0.0
        if data.ic_obs.size:  # replicate means (L6) and their sample variances (L5)
            s_ = data.ic_series
            Ik = I_all[s_, data.ic_tidx]  # (R, K)
            mean = Ik @ wk
            var_clock = ((Ik - mean[:, None]) ** 2) @ wk
            se = np.sqrt((sd2[s_] + var_clock) / data.ic_n + floor2[s_])
            ll += stats.norm.logpdf(data.ic_obs, mean, se).sum()
            if vr.size:
                v1 = sd2[s_[vr]] + var_clock[vr] + floor2[s_[vr]]
                a = 0.5 * (data.ic_n[vr] - 1.0)
                rate = a / v1
                below = s2_obs < thr2
                dens = stats.gamma.logpdf(np.where(below, thr2, s2_obs), a, scale=1.0 / rate)
                cens = np.log(np.maximum(gammainc(a, rate * thr2), 1e-300))
                ll += np.where(below, cens, dens).sum()
        if n_st:  # one joint [I_c, σ] record per strength sample (L3, L4): JAX, see above
            s_ = data.st_series
            I_s = I_all[s_, data.st_tidx]
            r_s = r_all[s_, data.st_tidx]
            ll += float(records_lp(I_s, np.log(sL * np.maximum(r_s, 1e-12)),
                                   np.sqrt(sd2[s_] + floor2[s_]), slog / np.sqrt(data.st_n),
                                   pi))
        return lp + ll if np.isfinite(ll) else -np.inf

    return names, log_post


def posterior_matrix(post, n_series: int) -> np.ndarray:
    """NUTS draws as rows in ``numpy_model``'s parameter order (i_T, D, t_T, k, [σ_L],
    [σ_Ic per series], σ_log, [clock_sd], [outlier_frac]): the sites the posterior has."""
    def col(name):
        return post[name].values.ravel()[:, None]

    cols = [col("i_T"), post["D_mm2_per_h"].values.reshape(-1, n_series),
            post["t_T_h"].values.reshape(-1, n_series), col("k")]
    if "sigma_L_kPa" in post:
        cols.append(col("sigma_L_kPa"))
    if "sigma_Ic" in post:
        cols.append(post["sigma_Ic"].values.reshape(-1, n_series))
    cols.append(col("sigma_log"))
    cols += [col(n) for n in ("clock_sd", "outlier_frac") if n in post]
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
    log_post(p0[0])  # compiles numpy_model's jitted SampleRecords term, outside the timing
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
    data = prepare_data(ic, st, R_mm=meta.get("R_mm", 12.5), ic_sd_floor=meta.get("ic_sd_floor"))
    priors = build_priors(None, sigma_L_center(meta))
    idata = from_netcdf(post_nc)
    at = idata.posterior.attrs
    names, log_post = numpy_model(data, priors, int(at["n_nodes"]), float(at["smoothing"]),
                                  clock_nodes=int(at["clock_nodes"]),
                                  outliers=bool(at["outliers"]),
                                  clock_refine=int(at.get("clock_refine", 1)),
                                  rounding=int(at.get("rounding_components", 1)))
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
    """NUTS vs emcee side by side on one synthetic series (9 parameters), both measured.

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
    c = cal.result.cfg
    names, log_post = numpy_model(data, priors, c.n_nodes, c.smoothing,
                                  clock_nodes=c.clock_nodes, outliers=c.outliers,
                                  clock_refine=c.clock_refine,
                                  rounding=c.rounding_components)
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
