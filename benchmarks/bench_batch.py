"""``cembond batch`` on N copies of the bundled SYNTHETIC reference campaign (issue 13).

In one run: one job first to fill a private compilation cache (so neither configuration
pays the compiling alone), then the N jobs with 1 worker and with 2 workers (jobs per
minute and their ratio), then a batch killed (SIGTERM to its process group) once half the
jobs are finished and rerun: how many jobs the rerun skipped and ran.

Usage::

    python benchmarks/bench_batch.py [--jobs 8] [-- EXTRA CALIBRATE ARGS]

Default calibrate settings are small (1 chain, 100 + 100 iterations, no figures), so that the
batch machinery, not one long job, is what is measured; say so with any number quoted.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cembond_jax.data import reference_campaign_path

CEMBOND = str(Path(sys.executable).with_name("cembond"))


def _env(xdg: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "CEMBOND_NO_CACHE"}
    env["XDG_CACHE_HOME"] = str(xdg)
    return env


def batch(src: Path, out: Path, workers: int, extra: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([CEMBOND, "batch", str(src), "--out", str(out), "--workers",
                        str(workers), *extra], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"batch failed:\n{r.stdout}\n{r.stderr}")
    return wall


def done(out: Path) -> int:
    """Finished jobs: their folders' run.json (not a job's hidden staging folder, which
    pathlib's glob also matches)."""
    return sum(1 for p in out.glob("*/run.json") if not p.parent.name.startswith("."))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("extra", nargs="*",
                    default=["--chains", "1", "--warmup", "100", "--draws", "100",
                             "--no-figures"])
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "campaigns"
        for i in range(args.jobs):
            shutil.copytree(reference_campaign_path(), src / f"c{i:02d}")
        env = _env(tmp / "xdg")
        one = tmp / "one"
        shutil.copytree(src / "c00", one / "c00")
        w = batch(one, tmp / "prime", 1, args.extra, env)
        print(f"prime (1 job, fills the cache): {w:.1f} s, load {os.getloadavg()[0]:.2f}")
        rates = {}
        for workers in (1, 2):
            load = os.getloadavg()[0]
            w = batch(src, tmp / f"w{workers}", workers, args.extra, env)
            rates[workers] = args.jobs / w * 60
            print(f"{workers} worker(s): {args.jobs} jobs in {w:.1f} s = "
                  f"{rates[workers]:.2f} jobs/min (load at start {load:.2f})", flush=True)
        print(f"2 workers / 1 worker: {rates[2] / rates[1]:.2f}x jobs per minute")

        out = tmp / "killed"
        proc = subprocess.Popen([CEMBOND, "batch", str(src), "--out", str(out), "--workers",
                                 "2", *args.extra], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        while done(out) < args.jobs // 2 and proc.poll() is None:
            time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()
        time.sleep(2)
        before = done(out)
        batch(src, out, 2, args.extra, env)
        with open(out / "batch.csv", newline="") as f:
            status = [r["status"] for r in csv.DictReader(f)]
        print(f"killed with {before} of {args.jobs} jobs finished; the rerun skipped "
              f"{status.count('done earlier')} and ran {status.count('ok')} "
              f"(failed {status.count('failed')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
