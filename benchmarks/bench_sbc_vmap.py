"""SBC's pipeline on many data sets at once: ``vmap`` over data sets against one at a time
(issue 13's "vectorised studies"; docs/performance.md §8).

``inference/sbc.py`` runs its compiled pipeline (``calibration._compiled.compiled_sampler``)
on one data set per call. The pipeline measured here is its ``sequential`` form (start
search, NUTS chains one after another by ``lax.map``, draws, all in one jitted program: what
``sbc.py`` ran until 2026-12-25, before its chains went to ``pmap``), the form ``vmap`` can batch.
This benchmark draws ``--batch`` data sets of the SBC design (one series, SYNTHETIC, drawn
from the prior and simulated by the model, as ``sbc.py`` does) and times, in one process
and after compiling each, the same pipeline

* called on the data sets one after another, and
* ``jax.vmap``-ed over the data sets in one call (``jax.jit(jax.vmap(run))``).

Under ``vmap`` every data set's NUTS trees run in lock-step: each tree doubling and each
leapfrog step waits for the deepest tree of the batch, and every lane executes both sides
of NUTS's branches. Printed: seconds per data set of each, their ratio (vmapped /
sequential; below 1 means vmap pays) and each data set's mean leapfrog steps per draw.

Usage::

    python benchmarks/bench_sbc_vmap.py [--batch 4] [--warmup 150] [--draws 150] [--json F]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4, help="data sets per vmapped call")
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=150)
    ap.add_argument("--draws", type=int, default=150)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    if args.batch < 1:
        raise SystemExit(f"error: --batch {args.batch}: must be at least 1")

    import jax
    import jax.numpy as jnp

    from cembond_jax import calibration as cal
    from cembond_jax.calibration._compiled import compiled_sampler

    sys.path.insert(0, str(ROOT / "inference"))
    from sbc import Study  # the SBC study's design and data sets

    # the sequential pipeline (one jitted program, chains by lax.map), which vmap can batch:
    # whatever devices the process has (the studies now run their chains by pmap, §8)
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws,
                        chain_method="sequential")
    study = Study(cfg, args.seed)
    run = compiled_sampler(lambda obs: study.model(obs=obs), cfg)
    sets = [study.dataset(i)[1:4] for i in range(args.batch)]  # (key, obs, candidates)
    t0 = time.perf_counter()
    jax.block_until_ready(run(*sets[0]))
    compile_seq = time.perf_counter() - t0
    t0 = time.perf_counter()
    seq = [jax.block_until_ready(run(*s)) for s in sets]
    t_seq = time.perf_counter() - t0

    stacked = [jax.tree.map(lambda *a: jnp.stack(a), *col) for col in zip(*sets, strict=True)]
    t0 = time.perf_counter()
    vrun = jax.jit(jax.vmap(run)).lower(*stacked).compile()
    compile_vec = time.perf_counter() - t0
    t0 = time.perf_counter()
    vec = jax.block_until_ready(vrun(*stacked))
    t_vec = time.perf_counter() - t0

    res = {"batch": args.batch, "chains": args.chains, "warmup": args.warmup,
           "draws": args.draws, "seed": args.seed, "synthetic": True,
           "compile_s": {"sequential": compile_seq, "vmapped": compile_vec},
           "s_per_dataset": {"sequential": t_seq / args.batch, "vmapped": t_vec / args.batch},
           "ratio_vmapped_over_sequential": t_vec / t_seq,
           "mean_steps": {"sequential": [float(np.asarray(o["num_steps"]).mean()) for o in seq],
                          "vmapped": np.asarray(vec["num_steps"]).mean(axis=(1, 2)).tolist()},
           "devices": [str(d) for d in jax.devices()]}
    print(f"{args.batch} data sets (SYNTHETIC), {args.chains} chains x ({args.warmup} + "
          f"{args.draws}): one at a time {t_seq / args.batch:.2f} s per data set, vmapped "
          f"{t_vec / args.batch:.2f} s per data set: ratio {t_vec / t_seq:.2f}")
    print("mean leapfrog steps per draw, per data set: one at a time",
          np.round(res["mean_steps"]["sequential"], 1).tolist(), "vmapped",
          np.round(res["mean_steps"]["vmapped"], 1).tolist())
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
