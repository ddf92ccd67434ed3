"""Is the bundled reference campaign recovered? (issue 16; all data SYNTHETIC)

Runs ``cembond calibrate`` on the reference campaign (the bundled files, or the same draws
recorded on another balance: ``--mass-resolution``), then compares every generator
parameter of ``campaign.toml [generator]`` (i_T, k, σ_L and each series' D and t_T) with
its posterior: mean, sd, the 90 % interval of ``summary.csv``, ``z = (mean − truth)/sd``,
the posterior CDF at the truth (PIT) and whether the interval covers the truth. The
variant keeps every random draw of the bundled campaign (seed 2011) and changes only the
rounding of the masses, so a pair of runs isolates what the balance's 0.01 g does to the
calibration.

Usage::

    python inference/reference_recovery.py --out DIR [--mass-resolution 0.0001]
        [--rounding gaussian] [--seed S] [--warmup 1000 --draws 1000 --chains 4]
        [--config FILE]

``--seed S`` calibrates another draw of the same generator (same design and truth; the
bundled files are seed 2011), as ``python -m cembond_jax.data._make_reference --out DIR
--seed S`` writes it.

Writes ``DIR/recovery.json`` (and ``DIR/campaign`` for a variant, ``DIR/run`` the
calibration's own outputs); ``DIR`` must not exist yet.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_process import check  # noqa: E402


def truth_of(campaign: Path) -> dict:
    """The generator's parameters by summary.csv name."""
    g = tomllib.loads((campaign / "campaign.toml").read_text())["generator"]
    out = {"i_T": g["i_T"], "k": g["k"], "sigma_L_kPa": g["sigma_L_kPa"]}
    for name, s in g["series"].items():
        out[f"D_mm2_per_h[{name}]"] = s["D_mm2_h"]
        out[f"t_T_h[{name}]"] = s["t_T_h"]
    return out


def compare(run: Path, truth: dict) -> list[dict]:
    """:func:`lab_process.check` of every generator parameter against the run's
    ``summary.csv`` and the draws of its ``posterior.nc`` (PIT)."""
    import arviz
    import pandas as pd

    sm = pd.read_csv(run / "summary.csv", index_col=0)
    idata = arviz.from_netcdf(run / "posterior.nc")
    return [check(sm, name, value, idata) for name, value in truth.items()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--mass-resolution", type=float, default=None,
                    help="record the campaign's masses on this balance (g, a power of ten) "
                         "instead of the bundled 0.01 g")
    ap.add_argument("--rounding", choices=("balance", "gaussian"), default="balance",
                    help="gaussian: the final weighing's rounding replaced by a Gaussian error "
                         "of the same variance for the loss (a diagnostic variant)")
    ap.add_argument("--seed", type=int, default=None,
                    help="another draw of the bundled campaign's generator (default: the "
                         "bundled files, seed 2011)")
    ap.add_argument("--chains", type=int, default=None)
    ap.add_argument("--warmup", type=int, default=None)
    ap.add_argument("--draws", type=int, default=None)
    ap.add_argument("--config", default=None, help="a `cembond calibrate --config` file")
    args = ap.parse_args(argv)
    if args.out.exists():
        print(f"error: {args.out}: exists (nothing written)", file=sys.stderr)
        return 2
    from cembond_jax._io import atomic_write_text, strict_json
    from cembond_jax.data import _make_reference as ref
    from cembond_jax.data import reference_campaign_path

    args.out.mkdir(parents=True)
    campaign = Path(reference_campaign_path())
    seed = ref.SEED if args.seed is None else args.seed
    if args.mass_resolution is not None or args.rounding != "balance" or args.seed is not None:
        texts = ref.render(seed=seed,
                           mass_resolution_g=args.mass_resolution or ref.MASS_RES_G,
                           rounding=args.rounding)
        campaign = args.out / "campaign"
        campaign.mkdir()
        for name in ref.FILES:
            (campaign / name).write_text(texts[name], encoding="utf-8")
    cmd = [sys.executable, "-m", "cembond_jax.cli", "calibrate", "--campaign", str(campaign),
           "--no-figures", "--out", str(args.out / "run")]
    for opt in ("chains", "warmup", "draws", "config"):
        if getattr(args, opt) is not None:
            cmd += [f"--{opt}", str(getattr(args, opt))]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        print(f"error: the calibration failed (exit {proc.returncode})", file=sys.stderr)
        return 1
    rows = compare(args.out / "run", truth_of(campaign))
    diag = json.loads((args.out / "run" / "run.json").read_text()).get("diagnostics", {})
    result = {"synthetic": True, "command": " ".join(sys.argv), "calibrate": cmd[2:],
              "mass_resolution_g": args.mass_resolution or 0.01, "rounding": args.rounding,
              "seed": seed,
              "wall_s": wall,
              "covered": sum(r["covered"] for r in rows), "of": len(rows),
              "diagnostics": {k: diag.get(k) for k in ("divergences", "max_r_hat",
                                                       "min_ess_bulk")},
              "parameters": rows}
    atomic_write_text(args.out / "recovery.json", strict_json(result, indent=1) + "\n")
    print(f"balance {result['mass_resolution_g']:g} g, rounding {args.rounding} "
          "(SYNTHETIC reference campaign)")
    for r in rows:
        print(f"{r['parameter']:24s} truth {r['truth']:9.4f}  mean {r['mean']:9.4f}  "
              f"90 % {r['lo90']:9.4f}–{r['hi90']:9.4f}  z {r['z']:+5.2f}  PIT {r['pit']:.3f}"
              f"{'' if r['covered'] else '  MISS'}")
    print(f"covered {result['covered']} of {result['of']}; {result['diagnostics']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
