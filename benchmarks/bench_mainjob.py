"""The main job's whole-process wall time with the compilation cache off, cold and warm (issue 13).

The main job is ``cembond calibrate --out DIR`` on the bundled (SYNTHETIC) reference
campaign, figures included, each run in a fresh process. In one run of this script:

* ``before``: ``CEMBOND_NO_CACHE=1 --save-predictive`` (what the main job did before
  issue 13: no cache, log-likelihood and posterior predictive computed and stored);
* ``off``:  ``CEMBOND_NO_CACHE=1`` (today's default file, cache off);
* ``cold``: cache on, an empty cache folder (a private ``XDG_CACHE_HOME``);
* ``warm``: cache on, the same folder again.

``--against SRC`` instead times another version of the package side by side with this one
(issue 16's "at most 1.5× today's"): ``SRC`` is the ``src`` folder of that version (``git
archive REV src | tar -x -C DIR`` gives ``DIR/src``), put first on ``PYTHONPATH``; per round
``against-cold``, ``cold``, ``against-warm``, ``warm`` (cache on, each version its own
fresh cache folder), and the ratios this/against cold and warm. Each version calibrates
its own bundled campaign: the main job as it was then.

``--scale R`` instead times issue 16's "a synthetic campaign of 5 000 raw samples
calibrates in at most 5× the time of the bundled 390-sample one": per round ``cold`` (the
bundled campaign) and ``scale-cold``, a campaign of the same generator and design with R
samples per series and time (``_make_reference.render(replicates=R)``, SYNTHETIC; R = 65
gives 6 × 13 × 65 = 5 070 samples), each on its own empty cache folder, the same
calibrate arguments otherwise, and the ratio of their wall times. Each row also gives the
mean leapfrog steps per draw, since a larger campaign changes the posterior's shape too.

``--rounds N`` repeats the runs N times, interleaved, each round on a fresh cache folder.
It prints each run's wall and CPU time, peak RSS (``os.wait4`` of the child), the load average when
it started, the posterior.nc size and the diagnostics (R-hat, ESS, divergences), then the
wall-time ratios of the same round. The user's own cache is never touched.

Usage::

    python benchmarks/bench_mainjob.py [--rounds 1] [--json FILE] [-- EXTRA CALIBRATE ARGS]
    python benchmarks/bench_mainjob.py --against /tmp/pre16/src   # git archive 21a15f9 src
    python benchmarks/bench_mainjob.py --scale 65                 # 5 070 samples vs 390
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(label: str, out: Path, xdg: Path, extra: list[str], no_cache: bool,
             src: str | None = None) -> dict:
    if label == "before":
        extra = [*extra, "--save-predictive"]
    exe = Path(sys.executable).with_name("cembond")
    env = {k: v for k, v in os.environ.items()
           if k not in ("CEMBOND_NO_CACHE", "PYTHONPATH") and not k.startswith("JAX_")}
    env["XDG_CACHE_HOME"] = str(xdg)
    from cembond_jax import _xla

    # the caller's XLA_FLAGS, not the flag this process's import of the package added:
    # each run's own package (or an older one, --against) decides for itself
    user = _xla.user_xla_flags()
    if user is None:
        env.pop("XLA_FLAGS", None)
    else:
        env["XLA_FLAGS"] = user
    if src is not None:
        env["PYTHONPATH"] = src
    if no_cache:
        env["CEMBOND_NO_CACHE"] = "1"
    load = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(exe), "calibrate", "--out", str(out), *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        raise SystemExit(f"{label}: exit {rc}\n{stdout}\n{stderr}")
    diag = json.loads((out / "run.json").read_text())["diagnostics"]
    # run.json is strict JSON: a number that is not finite (R-hat of one chain) is null
    diag = {k: float("nan") if v is None else v for k, v in diag.items()}
    from cembond_jax.calibration._arviz import from_netcdf

    stats = from_netcdf(out / "posterior.nc").sample_stats
    return {
        "run": label,
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,  # less sensitive to the others' load
        "peak_rss_MB": usage.ru_maxrss / 1024,  # KiB on Linux: this is MiB (2**20 bytes)
        "load_1min": load[0],
        "posterior_nc_MB": (out / "posterior.nc").stat().st_size / 1e6,
        "sampler_wall_s": diag["wall_s"],
        "max_r_hat": diag["max_r_hat"],
        "min_ess_bulk": diag["min_ess_bulk"],
        "divergences": diag["divergences"],
        "steps_per_draw": float(stats["n_steps"].mean()),
        "summary": (out / "summary.csv").read_text(),
    }


RUNS = (("before", True), ("off", True), ("cold", False), ("warm", False))
AGAINST = (("against-cold", False), ("cold", False), ("against-warm", False), ("warm", False))
SCALE = (("cold", False), ("scale-cold", False))


def scale_campaign(folder: Path, replicates: int) -> int:
    """Write the bundled generator's campaign with ``replicates`` samples per series and
    time into ``folder`` (SYNTHETIC, labelled so in its files); its number of samples."""
    from cembond_jax.data import _make_reference as ref

    folder.mkdir(parents=True)
    for name, text in ref.render(replicates=replicates).items():
        (folder / name).write_text(text, encoding="utf-8")
    return len(ref.TIMES_H) * len(ref._series()) * replicates


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--against", default=None, metavar="SRC",
                    help="time the package in SRC (its src folder) side by side with this one")
    ap.add_argument("--scale", type=int, default=None, metavar="R",
                    help="time a campaign of R samples per series and time against the bundled")
    ap.add_argument("extra", nargs="*", help="extra arguments for cembond calibrate")
    args = ap.parse_args(argv)
    if args.against and not (Path(args.against) / "cembond_jax" / "__init__.py").is_file():
        raise SystemExit(f"error: --against {args.against}: no cembond_jax package in it")
    if args.against and args.scale:
        raise SystemExit("error: --against and --scale: one at a time")
    if args.scale is not None and args.scale < 2:
        raise SystemExit(f"error: --scale {args.scale}: must be at least 2 (replicate sds)")
    against = None if args.against is None else str(Path(args.against).resolve())
    plan = SCALE if args.scale is not None else RUNS if against is None else AGAINST
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.scale is not None:
            n = scale_campaign(tmp / "scale-campaign", args.scale)
            print(f"scale-cold: {n} samples (SYNTHETIC, {args.scale} per series and time)")
        for r in range(args.rounds):
            xdg = tmp / f"xdg{r}"
            for label, no_cache in plan:
                other = label.startswith(("against", "scale"))
                extra = ([*args.extra, "--campaign", str(tmp / "scale-campaign")]
                         if label.startswith("scale") else args.extra)
                res = run_once(label, tmp / f"{label}{r}", tmp / f"xdg-other{r}" if other
                               else xdg, extra, no_cache,
                               against if label.startswith("against") else None)
                res["round"] = r
                rows.append(res)
                print(f"round {r} {label:10s}: {res['wall_s']:6.1f} s wall, "
                      f"{res['cpu_s']:6.1f} s CPU, sampler {res['sampler_wall_s']:5.1f} s, "
                      f"peak RSS {res['peak_rss_MB']:6.0f} MiB, load {res['load_1min']:.2f}, "
                      f"posterior.nc {res['posterior_nc_MB']:.2f} MB, max R-hat "
                      f"{res['max_r_hat']:.4f}, min ESS bulk {res['min_ess_bulk']:.0f}, "
                      f"divergences {res['divergences']}, steps per draw "
                      f"{res['steps_per_draw']:.1f}", flush=True)
            cache = xdg / "cembond_jax" / "compilation"
            n = sum(1 for p in cache.rglob("*-cache"))
            size = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file())
            which = " (the bundled run's)" if args.scale else ""
            print(f"round {r} cache{which}: {n} entries, {size / 1e6:.1f} MB")
    print("\nwall-time ratios, same round:")
    for r in range(args.rounds):
        by = {x["run"]: x for x in rows if x["round"] == r}
        if args.scale is not None:
            big, ref = by["scale-cold"], by["cold"]
            q = {k: big[k] / ref[k] for k in ("wall_s", "cpu_s", "sampler_wall_s")}
            print(f"round {r}: scale/bundled cold {q['wall_s']:.2f} (wall), "
                  f"{q['cpu_s']:.2f} (CPU), sampler {q['sampler_wall_s']:.2f}")
            continue
        if against is not None:
            w, c = ({k: by[k][q] / by[f"against-{k}"][q] for k in ("cold", "warm")}
                    for q in ("wall_s", "cpu_s"))
            print(f"round {r}: this/against cold {w['cold']:.2f}, warm {w['warm']:.2f} "
                  f"(wall); CPU cold {c['cold']:.2f}, warm {c['warm']:.2f}")
            continue
        w = {k: v["wall_s"] for k, v in by.items()}
        c = {k: v["cpu_s"] for k, v in by.items()}
        same = len({v["summary"] for v in by.values()}) == 1
        print(f"round {r}: off/before {w['off'] / w['before']:.2f}, cold/before "
              f"{w['cold'] / w['before']:.2f}, warm/before {w['warm'] / w['before']:.2f}, "
              f"cold/off {w['cold'] / w['off']:.2f}, warm/off {w['warm'] / w['off']:.2f}; "
              f"summary.csv identical in all runs: {same}")
        print(f"         CPU time: off/before {c['off'] / c['before']:.2f}, cold/before "
              f"{c['cold'] / c['before']:.2f}, warm/before {c['warm'] / c['before']:.2f}, "
              f"cold/off {c['cold'] / c['off']:.2f}, warm/off {c['warm'] / c['off']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(
            [{k: v for k, v in x.items() if k != "summary"} for x in rows], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
