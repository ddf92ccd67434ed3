"""Benchmark: time to a converged design against a brute-force grid search (same run).

    /tmp/venv/bin/python benchmarks/bench_design.py [--posterior DIR/posterior.nc]
        [--draws 64] [--grid 41] [--out bench_design.json]

Case: min-time to a strength ratio of 10 with probability 0.9 over (T, RH) in the default
bounds (T 10-40 °C, RH 0.10-0.70), 64 posterior draws. Without --posterior a synthetic
posterior is used (i_T ~ U(0.85, 0.92), k ~ U(25, 40), D ~ LogN(ln 17, 0.15) mm²/h,
t_T ~ LogN(ln 9, 0.1) h, calibrated at 20 °C, 43 % RH, R = 12.5 mm). Both timings are cold
(they include JIT compilation) and are taken in one process, optimiser first; warm
reruns follow. A third line
times a 3-step RH schedule (min-time, horizon 6 h), which the grid cannot cover.
Target (issue 5): a converged design in <= 20 s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
import warnings

import numpy as np


def synthetic_posterior(path, seed=1):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(seed)
    sh = (4, 250)
    post = {
        "i_T": rng.uniform(0.85, 0.92, sh),
        "k": rng.uniform(25.0, 40.0, sh),
        "D_mm2_per_h": rng.lognormal(np.log(17.0), 0.15, sh + (1,)),
        "t_T_h": rng.lognormal(np.log(9.0), 0.1, sh + (1,)),
        "sigma_L_kPa": rng.uniform(0.8, 1.2, sh),
    }
    az.from_dict(
        posterior=post,
        coords={"series": ["synthetic"]},
        dims={"D_mm2_per_h": ["series"], "t_T_h": ["series"]},
        attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43},
    ).to_netcdf(str(path))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--posterior")
    ap.add_argument("--draws", type=int, default=64)
    ap.add_argument("--grid", type=int, default=41)
    ap.add_argument("--out")
    a = ap.parse_args()

    from cembond_jax.design import (
        DesignProblem,
        DesignSpace,
        grid_search,
        load_posterior,
        optimize_design,
    )

    with tempfile.TemporaryDirectory() as tmp:
        path = a.posterior
        if path is None:
            path = os.path.join(tmp, "posterior.nc")
            synthetic_posterior(path)
        draws = load_posterior(path, n_draws=a.draws, seed=0)

    # n_nodes=64: the grid the recorded timings used (the synthetic posterior records none,
    # so the default would be the calibration's 32)
    problem = DesignProblem(
        draws, DesignSpace(("T", "RH")), "min-time", target_ratio=10.0, prob=0.9, n_nodes=64
    )
    t0 = time.perf_counter()
    res = optimize_design(problem, progress=False)
    t_opt = time.perf_counter() - t0
    t0 = time.perf_counter()
    grid = grid_search(problem, n=a.grid)
    t_grid = time.perf_counter() - t0
    # Warm reruns (compiled): the steady-state cost of each.
    t0 = time.perf_counter()
    optimize_design(problem, progress=False)
    t_opt_warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    grid_search(problem, n=a.grid)
    t_grid_warm = time.perf_counter() - t0

    sched = DesignProblem(
        draws,
        DesignSpace(("RH",), fixed={"time": 6.0}, steps=3),
        "min-time",
        target_ratio=10.0,
        prob=0.9,
        n_nodes=64,
    )
    t0 = time.perf_counter()
    res_s = optimize_design(sched, progress=False)
    t_sched = time.perf_counter() - t0

    cell = {n: (hi - lo) / (a.grid - 1) for n, (lo, hi) in problem.space.bounds.items()}
    agree = all(
        abs(res.design[k] - grid["design"][n]) <= cell[n] for n, k in (("T", "T_C"), ("RH", "RH"))
    )
    out = {
        "case": "min-time, target ratio 10, p 0.9, vary T,RH",
        "draws": a.draws,
        "optimiser_s": t_opt,
        "optimiser_iterations": res.iterations,
        "optimiser_converged": res.converged,
        "optimum": res.design,
        "time_h": res.report["value"],
        "reference_time_h": res.reference["value"],
        "probability": res.report["constraints"][0]["value"],
        "grid_points": a.grid**2,
        "grid_s": t_grid,
        "grid_optimum": grid["design"],
        "agree_within_cell": agree,
        "grid_over_optimiser": t_grid / t_opt,
        "optimiser_warm_s": t_opt_warm,
        "grid_warm_s": t_grid_warm,
        "schedule3_s": t_sched,
        "schedule3_iterations": res_s.iterations,
        "schedule3_design_RH": res_s.design["RH"],
        "schedule3_time_h": res_s.report["value"],
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
    }
    print(
        f"optimiser: {t_opt:6.2f} s  ({res.iterations} steps, converged {res.converged}) "
        f"-> T {res.design['T_C']:.3f} °C, RH {res.design['RH']:.4f}, "
        f"t_0.9 = {res.report['value']:.3f} h (reference {res.reference['value']:.3f} h)"
    )
    print(
        f"grid     : {t_grid:6.2f} s  ({a.grid}x{a.grid}) -> T {grid['design']['T']:.3f} °C, "
        f"RH {grid['design']['RH']:.4f}; agree within a cell: {agree}"
    )
    print(
        f"ratio grid/optimiser: {t_grid / t_opt:.2f} cold; warm (compiled) "
        f"{t_opt_warm:.2f} s vs {t_grid_warm:.2f} s, ratio {t_grid_warm / t_opt_warm:.2f}"
    )
    print(
        f"schedule (3 RH steps over 6 h): {t_sched:6.2f} s ({res_s.iterations} steps) -> "
        f"RH {np.round(res_s.design['RH'], 4).tolist()}, t_0.9 = {res_s.report['value']:.3f} h"
    )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2, default=float)


if __name__ == "__main__":
    main()
