"""Solver tolerance: the posterior must not change (within Monte Carlo error) when the
forward model is solved 10× more tightly.

Two checks on one synthetic series:

1. ``--solver diffrax`` at the default tolerances (rtol 1e-7, atol 1e-10) against 10×
   tighter (rtol 1e-8, atol 1e-11): posterior means differ by less than 3 MC standard
   errors (``mcse_mean`` of both runs combined).
2. The exact path at the default ``n_nodes`` (32) against 64 cells, same test, and the
   largest |ΔI_c| and relative Δσ between N = 32 and N = 64 over prior draws (vs the data
   noise, I_c standard errors ~0.006–0.015 and 15–35 % strength scatter).

Usage::

    python inference/solver_tolerance.py [--warmup 300] [--draws 300] [--skip-diffrax]
                                         [--out inference/results/solver_tolerance]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("EQX_ON_ERROR", "nan")

PARAMS = ("i_T", "D_mm2_per_h", "t_T_h", "k", "sigma_L_kPa", "sigma_Ic", "sigma_log",
          "clock_sd", "outlier_frac")
"""Every global site of the model (docs/calibration.md §1), compared where the run has it
(``sigma_Ic`` unless a known ``sample_ic_sd`` fixes it, ``clock_sd`` with clock nodes > 1,
``outlier_frac`` with outliers on; the per-series sites of the one series)."""


def _stats(samples):
    from cembond_jax.calibration._arviz import az

    out = {}
    for p in (p for p in PARAMS if p in samples):
        x = np.asarray(samples[p]).reshape(samples[p].shape[0], samples[p].shape[1], -1)[..., 0]
        out[p] = {"mean": float(x.mean()), "mcse": float(az().mcse(x, method="mean"))}
    return out


def _compare(a, b):
    rows = {}
    for p in a:
        d = abs(a[p]["mean"] - b[p]["mean"])
        se = float(np.hypot(a[p]["mcse"], b[p]["mcse"]))
        # a tiny run (the smoke test) can have a zero MCSE: z is then infinite, not a crash
        rows[p] = {"mean_a": a[p]["mean"], "mean_b": b[p]["mean"], "diff": d, "mcse": se,
                   "z": d / se if se > 0 else float("inf"), "ok": bool(d < 3 * se)}
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--skip-diffrax", action="store_true")
    ap.add_argument("--out", default="inference/results/solver_tolerance")
    args = ap.parse_args()

    import jax

    import cembond_jax._jax  # noqa: F401
    from cembond_jax import calibration as cal
    from cembond_jax.calibration._priors import numpy_draws

    ic, st = cal.synthetic_tables(seed=11)
    data = cal.prepare_data(ic, st, sample_ic="all")  # synthetic: independent samples
    priors = cal.build_priors(None, 1.0)
    result = {"args": vars(args)}

    # N = 32 vs 64 on the forward model, over prior draws
    rng = np.random.default_rng(0)
    n = 200
    th = {p: numpy_draws(priors[p], (n,), rng) for p in ("i_T", "D_mm2_per_h", "t_T_h", "k")}
    t = np.linspace(0.0, 18.0, 73)

    def f(N):
        g = jax.jit(jax.vmap(lambda a, b, c, d: cal.forward(a, b[None], c[None], d, t, R_mm=12.5,
                                                       n_nodes=N, smoothing=0.002,
                                                       solver="exact")[:2]))
        I, r = g(th["i_T"], th["D_mm2_per_h"], th["t_T_h"], th["k"])
        return np.asarray(I)[:, 0], np.asarray(r)[:, 0]

    I32, r32 = f(32)
    I64, r64 = f(64)
    result["n_nodes_forward"] = {
        "max_abs_dI_c": float(np.max(np.abs(I32 - I64))),
        "p99_abs_dI_c": float(np.quantile(np.abs(I32 - I64), 0.99)),
        "max_rel_dsigma": float(np.max(np.abs(r32 / r64 - 1))),
        "p99_rel_dsigma": float(np.quantile(np.abs(r32 / r64 - 1), 0.99)),
    }
    print(json.dumps(result["n_nodes_forward"], indent=2), flush=True)

    # diffrax at the default tolerances vs 10x tighter vs the exact path, forward only
    m = 40
    sel = {p: v[:m] for p, v in th.items()}

    def fd(**opts):
        g = jax.jit(jax.vmap(lambda a, b, c, d: cal.forward(
            a, b[None], c[None], d, t, R_mm=12.5, n_nodes=32, smoothing=0.002,
            solver="diffrax", solver_opts=opts)[:2]))
        I, r = g(sel["i_T"], sel["D_mm2_per_h"], sel["t_T_h"], sel["k"])
        return np.asarray(I)[:, 0], np.asarray(r)[:, 0]

    Id, rd = fd(rtol=1e-7, atol=1e-10)
    It, rt = fd(rtol=1e-8, atol=1e-11)
    result["diffrax_forward"] = {
        "draws": m,
        "default_vs_10x_tighter_max_abs_dI_c": float(np.nanmax(np.abs(Id - It))),
        "default_vs_10x_tighter_max_rel_dsigma": float(np.nanmax(np.abs(rd / rt - 1))),
        "default_vs_exact_max_abs_dI_c": float(np.nanmax(np.abs(Id - I32[:m]))),
        "failed_solves": int(np.sum(~np.isfinite(Id).all(axis=1))),
    }
    print(json.dumps(result["diffrax_forward"], indent=2), flush=True)

    base = dict(chains=args.chains, warmup=args.warmup, draws=args.draws, seed=3,
                init_candidates=64)
    a = _stats(cal.run_nuts(data, priors, cal.RunConfig(**base, n_nodes=32)).samples)
    b = _stats(cal.run_nuts(data, priors, cal.RunConfig(**{**base, "seed": 4}, n_nodes=64)).samples)
    result["exact_N32_vs_N64"] = _compare(a, b)
    print(json.dumps(result["exact_N32_vs_N64"], indent=2), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "solver_tolerance.json").write_text(json.dumps(result, indent=2))
    if not args.skip_diffrax:
        c = _stats(cal.run_nuts(data, priors, cal.RunConfig(**base, solver="diffrax")).samples)
        d = _stats(cal.run_nuts(data, priors, cal.RunConfig(**{**base, "seed": 4}, solver="diffrax",
                                                     rtol=1e-8, atol=1e-11)).samples)
        result["diffrax_default_vs_10x_tighter"] = _compare(c, d)
        result["exact_vs_diffrax"] = _compare(a, c)
        print(json.dumps(result["diffrax_default_vs_10x_tighter"], indent=2), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "solver_tolerance.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
