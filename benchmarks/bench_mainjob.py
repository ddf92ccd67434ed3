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

``--rounds N`` repeats the runs N times, interleaved, each round on a fresh cache folder.
It prints each run's wall and CPU time, peak RSS (``os.wait4`` of the child), the load average when
it started, the posterior.nc size and the diagnostics (R-hat, ESS, divergences), then the
wall-time ratios of the same round. The user's own cache is never touched.

Usage::

    python benchmarks/bench_mainjob.py [--rounds 1] [--json FILE] [-- EXTRA CALIBRATE ARGS]
    python benchmarks/bench_mainjob.py --against /tmp/pre16/src   # git archive 21a15f9 src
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
    return {
        "run": label,
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,  # less sensitive to the others' load
        "peak_rss_MB": usage.ru_maxrss / 1024,  # kB on Linux
        "load_1min": load[0],
        "posterior_nc_MB": (out / "posterior.nc").stat().st_size / 1e6,
        "sampler_wall_s": diag["wall_s"],
        "max_r_hat": diag["max_r_hat"],
        "min_ess_bulk": diag["min_ess_bulk"],
        "divergences": diag["divergences"],
        "summary": (out / "summary.csv").read_text(),
    }


RUNS = (("before", True), ("off", True), ("cold", False), ("warm", False))
AGAINST = (("against-cold", False), ("cold", False), ("against-warm", False), ("warm", False))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--against", default=None, metavar="SRC",
                    help="time the package in SRC (its src folder) side by side with this one")
    ap.add_argument("extra", nargs="*", help="extra arguments for cembond calibrate")
    args = ap.parse_args(argv)
    if args.against and not (Path(args.against) / "cembond_jax" / "__init__.py").is_file():
        raise SystemExit(f"error: --against {args.against}: no cembond_jax package in it")
    against = None if args.against is None else str(Path(args.against).resolve())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for r in range(args.rounds):
            xdg = tmp / f"xdg{r}"
            for label, no_cache in (RUNS if against is None else AGAINST):
                other = label.startswith("against")
                res = run_once(label, tmp / f"{label}{r}", tmp / f"xdg-against{r}" if other
                               else xdg, args.extra, no_cache, against if other else None)
                res["round"] = r
                rows.append(res)
                print(f"round {r} {label:6s}: {res['wall_s']:6.1f} s wall, "
                      f"{res['cpu_s']:6.1f} s CPU, sampler {res['sampler_wall_s']:5.1f} s, "
                      f"peak RSS {res['peak_rss_MB']:6.0f} MB, load {res['load_1min']:.2f}, "
                      f"posterior.nc {res['posterior_nc_MB']:.2f} MB, max R-hat "
                      f"{res['max_r_hat']:.4f}, min ESS bulk {res['min_ess_bulk']:.0f}, "
                      f"divergences {res['divergences']}", flush=True)
            cache = xdg / "cembond_jax" / "compilation"
            n = sum(1 for p in cache.rglob("*-cache"))
            size = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file())
            print(f"round {r} cache: {n} entries, {size / 1e6:.1f} MB")
    print("\nwall-time ratios, same round:")
    for r in range(args.rounds):
        by = {x["run"]: x for x in rows if x["round"] == r}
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
