"""Cost of the lab likelihood (issue 16): one value + gradient of the calibration's potential.

Timed in one process, on the bundled campaign's raw records (390 samples, 6 series,
SYNTHETIC), for the measurement-model options side by side:

* ``clock_nodes`` 1 (no clock spread) and ``outliers = false``: the nearest same-process
  stand-in for the likelihood before issue 16 (it still has the censoring and the replicate
  variance terms, which cost little);
* ``clock_nodes`` 1, 3, 5 (the default), 7 with the outlier mixture, and 5 with
  ``clock_refine = 2`` (what the automatic refinement picks for clock spreads of 0.06–0.12);
* the balance's rounding of the measured I_c (eq. L7) as ``rounding_components`` = 2, 3 per
  weighing (3, 5 Gaussians) against 1 (one Gaussian), at 5 nodes and ``clock_refine = 2``;

and the scaling with campaign size: the same records repeated 13 times (5 070 samples,
SYNTHETIC) against the 390, at the default. The ratios are what matters (the machine's
load moves the absolute numbers); each is the median of repeated calls after compilation.
A calibration's wall time is about (steps per draw) × (draws) × (this cost) plus
compilation: steps per draw are printed by ``cembond calibrate`` runs, not here.

Usage::

    python benchmarks/bench_likelihood.py [--repeat 200] [--out results.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time

import numpy as np


def _inputs(tile: int = 1):
    from cembond_jax.calibration._cli import _campaign_inputs
    from cembond_jax.data import reference_campaign_path

    ic, st, meta = _campaign_inputs(reference_campaign_path())
    if tile > 1:
        rep = {f.name: np.tile(np.asarray(getattr(st, f.name)), tile)
               for f in dataclasses.fields(st)
               if np.ndim(getattr(st, f.name)) == 1 and len(getattr(st, f.name)) == len(st)}
        st = dataclasses.replace(st, **rep)
    return ic, st, meta


def time_potential(ic, st, meta, *, clock_nodes: int, outliers: bool, repeat: int,
                   clock_refine: int = 1, rounding: int = 1) -> dict:
    import jax
    import jax.numpy as jnp
    from numpyro.infer.util import potential_energy

    from cembond_jax.calibration import RunConfig
    from cembond_jax.calibration._calibrate import build_priors, prepare_data, sigma_L_center
    from cembond_jax.calibration._model import calibration_model
    from cembond_jax.calibration._runner import start_candidates

    priors = build_priors(None, sigma_L_center(meta))
    data = prepare_data(ic, st, R_mm=float(meta.get("R_mm", 12.5)),
                        ic_sd_floor=meta.get("ic_sd_floor"))
    cfg = RunConfig(clock_nodes=clock_nodes, outliers=outliers, clock_refine=clock_refine,
                    rounding_components=rounding)
    kw = cfg.model_kwargs()
    u = start_candidates(data, priors, 1, np.random.default_rng(0), cfg)
    u = {k: jnp.asarray(v[0]) for k, v in u.items()}
    f = jax.jit(jax.value_and_grad(
        lambda u: potential_energy(calibration_model, (data, priors), kw, u)))
    t0 = time.perf_counter()
    jax.block_until_ready(f(u))
    compile_s = time.perf_counter() - t0
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(u))
        ts.append(time.perf_counter() - t0)
    return {"samples": int(data.st_sigma.size), "clock_nodes": clock_nodes,
            "clock_refine": clock_refine, "outliers": outliers, "rounding": rounding,
            "ms": 1e3 * statistics.median(ts), "compile_s": compile_s}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    base = _inputs()
    big = _inputs(13)
    rows = []
    for K, out in ((1, False), (1, True), (3, True), (5, True), (7, True)):
        rows.append(time_potential(*base, clock_nodes=K, outliers=out, repeat=args.repeat))
    # clock_refine 2: what clock_refine = 0 (auto) picks for a clock spread of 0.06-0.12
    rows.append(time_potential(*base, clock_nodes=5, outliers=True, repeat=args.repeat,
                               clock_refine=2))
    for M in (2, 3):
        rows.append(time_potential(*base, clock_nodes=5, outliers=True, repeat=args.repeat,
                                   clock_refine=2, rounding=M))
    rows.append(time_potential(*big, clock_nodes=5, outliers=True,
                               repeat=max(args.repeat // 5, 10)))
    ref = rows[0]["ms"]
    default = rows[3]["ms"]
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (SYNTHETIC data)")
    print(f"{'samples':>8} {'clock_nodes':>11} {'refine':>6} {'outliers':>8} {'rounding':>8} "
          f"{'ms':>8} "
          f"{'x K=1,no-out':>12} {'x default':>9} {'compile s':>9}")
    for r in rows:
        print(f"{r['samples']:>8} {r['clock_nodes']:>11} {r['clock_refine']:>6} "
              f"{str(r['outliers']):>8} {r['rounding']:>8} "
              f"{r['ms']:>8.3f} {r['ms'] / ref:>12.2f} {r['ms'] / default:>9.2f} "
              f"{r['compile_s']:>9.1f}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"rows": rows, "load": os.getloadavg()[0], "synthetic": True}, fh,
                      indent=1)


if __name__ == "__main__":
    main()
