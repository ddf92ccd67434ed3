"""Is a known clock spread recovered honestly? (issue 16; all data SYNTHETIC)

The design of the known-spread test (tests/test_likelihood.py): one series, 10 drying
times × 5 samples, each sample on its own clock (log-sd ``--clock-sd``, 0.10), its measured
I_c (noise 0.005, clipped at 1) and strength (load scatter 0.1)
(:func:`cembond_jax.calibration._synthetic.clock_spread_tables`), calibrated on several
seeds. For each seed: the posterior mean and sd of ``clock_sd``, the posterior CDF at the
truth (PIT, ``lab_process.pit``: draws weighed by mode where the chains found several),
the data set's realised spread (the rms of its n drawn log-clocks: what an honest
posterior mean follows), and the ratio of the posterior sd to ``τ̂/√(2n)`` with τ̂ that
realised spread — the sd of the estimate from the n clocks known exactly, which the
posterior cannot beat when it does not know the clocks (a ratio below 1 is information
the data do not hold).

Usage::

    python inference/clock_spread.py --seeds 11-18 [--clock-refine 1] [--clock-nodes 5]
        [--chains 2 --warmup 300 --draws 300] --out DIR

``--clock-refine`` 0 (the default) is the calibration's automatic refinement (eq. L1).
Writes ``DIR/clock_spread.json`` (rewritten after each seed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_process import pit  # noqa: E402  (the studies' one PIT, mode-weighted)


def seeds_of(text: str) -> list[int]:
    """``"11-18"`` or ``"11,12,17"``."""
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11-18")
    ap.add_argument("--clock-sd", type=float, default=0.10)
    ap.add_argument("--clock-nodes", type=int, default=5)
    ap.add_argument("--clock-refine", type=int, default=0)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    if args.out.exists():
        print(f"error: {args.out}: exists (nothing written)", file=sys.stderr)
        return 2

    from cembond_jax.calibration import RunConfig, calibrate, configure_devices
    from cembond_jax.calibration._synthetic import clock_spread_tables

    seeds = seeds_of(args.seeds)
    if not seeds or args.clock_nodes < 2:
        print("error: --seeds names no seed, or --clock-nodes < 2 (no clock spread to "
              "recover; nothing written)", file=sys.stderr)
        return 2
    configure_devices(args.chains)
    args.out.mkdir(parents=True)
    rows = []
    for seed in seeds:
        ic, st, log_clock = clock_spread_tables(seed=seed, clock_sd=args.clock_sd,
                                                with_clocks=True)
        n = log_clock.size
        realised = float(np.sqrt(np.mean(log_clock**2)))
        run = RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws, seed=4,
                        init_candidates=64, progress_bar=False, clock_nodes=args.clock_nodes,
                        clock_refine=args.clock_refine)
        t0 = time.perf_counter()
        cal = calibrate(ic, st, metadata={"synthetic": True}, run=run, predictive=False)
        d = cal.idata.posterior["clock_sd"].values.ravel()
        mean, sd = float(d.mean()), float(d.std())
        rows.append({"seed": seed, "mean": mean, "sd": sd, "realised": realised,
                     "sd_over_bound": sd / (realised / math.sqrt(2 * n)),
                     "pit": pit(cal.idata, "clock_sd", args.clock_sd),
                     "clock_refine": int(cal.attrs["clock_refine"]),
                     "divergences": int(cal.numbers["divergences"]),
                     "wall_s": time.perf_counter() - t0})
        r = rows[-1]
        print(f"seed {seed}: clock_sd {mean:.4f} ± {sd:.4f} (realised {realised:.4f}, "
              f"sd/bound {r['sd_over_bound']:.2f}, PIT {r['pit']:.3f}, refine "
              f"{r['clock_refine']})", flush=True)
        u = np.array([x["pit"] for x in rows])
        result = {"synthetic": True, "command": " ".join(sys.argv), "settings": vars(args),
                  "truth": args.clock_sd, "samples": n, "seeds": rows,
                  "outside_central90": float(np.mean((u < 0.05) | (u > 0.95))),
                  "mean_pit": float(u.mean()),
                  "mean_sd_over_bound": float(np.mean([x["sd_over_bound"] for x in rows]))}
        (args.out / "clock_spread.json").write_text(
            json.dumps(result, indent=1, default=str) + "\n")
    print(f"{len(rows)} seeds: outside the central 90 % {result['outside_central90']:.2f} "
          f"(0.10), mean PIT {result['mean_pit']:.2f} (0.5), mean sd/bound "
          f"{result['mean_sd_over_bound']:.2f} (≥ 1)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
