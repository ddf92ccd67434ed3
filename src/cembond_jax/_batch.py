"""``cembond batch``: many calibrations on Dask distributed (issue 13).

Jobs come from a folder of campaigns (each subfolder holding a ``campaign.toml``) or from a
CSV with columns ``name,campaign[,config]`` (paths relative to the CSV). Each job is one
``cembond calibrate --campaign C [--config F] --out OUT/<name>`` in a fresh process, started
by a Dask task:

* A LocalCluster of ``workers`` spawned processes with one thread each (default), or an
  existing cluster (``scheduler`` address: e.g. dask-jobqueue on Slurm/PBS).
* On a LocalCluster each job process is pinned to its worker's share of this machine's
  CPUs (:func:`cpu_share`: worker i of W gets every W-th one, so that one worker keeps
  them all; the task's thread is pinned and the job inherits it), so that the workers do
  not fight over the cores: XLA:CPU sizes its thread pool by the process's CPU affinity.
  (:data:`SINGLE_THREAD_XLA`, the jobs' ``XLA_FLAGS`` unless set, was meant to do it and
  does not on jaxlib 0.10: docs/performance.md §10.)
  Jobs on an existing cluster are not pinned: its workers' resources are its own. They
  share the per-user compilation cache (``_cache.py``): after the first job the others
  load the compiled programs.
* ``cembond calibrate`` writes its folder atomically, so a folder with ``run.json`` is a
  finished job: a rerun skips it (resume after a kill). A failed job is reported with its
  ``error:`` line and does not stop the others.
* ``OUT/batch.csv`` (written atomically) and the printed table list every job.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from ._errors import UserError

SUMMARY = "batch.csv"
COLUMNS = ("name", "status", "wall_s", "divergences", "max_r_hat", "min_ess_bulk", "error")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
"""The job processes' ``XLA_FLAGS`` where the caller set none. Not single-threaded on jaxlib
0.10 (measured: a jitted 1500² matmul loop used 1.8× its wall time in CPU on 2 cores with it,
as without it): the Eigen flag no longer governs XLA:CPU's thread pool, and the second token,
without ``--``, is ignored (``--intra_op_parallelism_threads`` is an unknown flag that aborts
the process). Only CPU affinity held a process to one core (``taskset -c 0``: CPU = wall)."""


@dataclasses.dataclass(frozen=True)
class Job:
    name: str
    campaign: str
    config: str | None = None


def _check_names(jobs: list[Job], where: str) -> list[Job]:
    seen = set()
    for j in jobs:
        if not _NAME_RE.match(j.name) or j.name == SUMMARY:
            raise UserError(f"{where}: job name {j.name!r} is not a plain folder name")
        if j.name in seen:
            raise UserError(f"{where}: job name {j.name!r} appears twice")
        seen.add(j.name)
    if not jobs:
        raise UserError(f"{where}: no jobs found")
    return jobs


def jobs_from(source: str | os.PathLike, config: str | None = None) -> list[Job]:
    """The jobs of a campaigns folder or of a ``name,campaign[,config]`` CSV."""
    src = Path(source)
    if not src.exists():
        raise UserError(f"{src}: no such file or folder")
    if config is not None:  # absolute: the jobs may run elsewhere
        config = str(Path(config).resolve())
    if src.is_dir():
        found = sorted(p for p in src.iterdir() if (p / "campaign.toml").is_file())
        if not found:
            raise UserError(f"{src}: no subfolder with a campaign.toml")
        return _check_names([Job(p.name, str(p.resolve()), config) for p in found], str(src))
    if src.suffix.lower() != ".csv":
        raise UserError(f"{src}: give a folder of campaigns or a .csv of jobs")
    with open(src, newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    jobs = []
    for i, row in enumerate(rows, start=2):
        if not row.get("name") or not row.get("campaign"):
            raise UserError(f"{src}: row {i}: needs columns name and campaign")
        camp = (src.parent / row["campaign"]).resolve()
        if not (camp / "campaign.toml").is_file():
            raise UserError(f"{src}: row {i}: {camp}: no campaign.toml")
        cfg = row.get("config") or config
        if cfg and row.get("config"):
            cfg = str((src.parent / cfg).resolve())
        if cfg and not Path(cfg).is_file():
            raise UserError(f"{src}: row {i}: {cfg}: no such file")
        jobs.append(Job(row["name"], str(camp), cfg))
    return _check_names(jobs, str(src))


def job_command(job: Job, out: Path, extra: tuple[str, ...] = ()) -> list[str]:
    """The job's command line, built where it runs (the worker's Python)."""
    cmd = [sys.executable, "-m", "cembond_jax.cli", "calibrate", "--campaign", job.campaign]
    if job.config:
        cmd += ["--config", job.config]
    return [*cmd, *extra, "--out", str(out / job.name)]


def finished(out: Path, name: str) -> bool:
    return (out / name / "run.json").is_file()


def job_env(no_cache: bool) -> dict:
    """Environment additions of every job process, sent with the task (a LocalCluster's
    workers inherit the rest of this process's environment; a remote worker keeps its own,
    so its jobs share that machine's per-user cache)."""
    from ._xla import user_xla_flags

    # the caller's XLA_FLAGS, read now, less the flag this package adds (each job adds it)
    user = user_xla_flags()
    env = {"XLA_FLAGS": SINGLE_THREAD_XLA if user is None else user, "OMP_NUM_THREADS": "1"}
    if no_cache:
        env["CEMBOND_NO_CACHE"] = "1"
    from ._limits import as_env

    if as_env():  # limits lifted with `cembond --limit …` hold for every job
        env["CEMBOND_LIMITS"] = as_env()
    return env


def cpu_share(index: int, workers: int, cpus) -> list[int]:
    """The CPUs of worker ``index`` of ``workers`` among ``cpus``: every ``workers``-th one
    from its index (one worker: all of them), one CPU shared round-robin where there are
    more workers than CPUs."""
    cpus = sorted(cpus)
    if not cpus or workers < 1:
        return cpus
    return cpus[index % workers::workers] or [cpus[index % len(cpus)]]


def _my_cpus(workers: int) -> list[int] | None:
    """This LocalCluster worker's :func:`cpu_share` (its name is its index), or ``None``
    where that cannot be known (no affinity on this platform, not a worker, a named one)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    try:
        from dask.distributed import get_worker

        index = get_worker().name
    except (ImportError, ValueError):
        return None
    if not isinstance(index, int):
        return None
    return cpu_share(index, workers, os.sched_getaffinity(0))


def _pin(cpus) -> bool:
    """Pin the calling thread (this worker's task thread) to ``cpus``: a process it starts
    inherits the mask from its first instruction. ``False`` where that fails (CPUs outside
    this process's cpuset, no permission): the job then runs unpinned."""
    try:
        os.sched_setaffinity(0, cpus)
    except OSError:
        return False
    return True


def run_job(job: Job, out: str, extra: tuple[str, ...], env: dict,
            pin_workers: int | None = None) -> dict:
    """One job in a fresh process (runs on a Dask worker); never raises. ``pin_workers``
    (a LocalCluster's worker count) pins the process to this worker's :func:`cpu_share`
    (inherited from the task's thread, so Python and XLA start with it)."""
    cmd = job_command(job, Path(out), extra)
    out_dir = Path(out) / job.name
    cpus = _my_cpus(pin_workers) if pin_workers else None
    pinned = bool(cpus) and _pin(cpus)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env={**os.environ, **env}, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, errors="replace")
    except OSError as exc:
        return {"status": "failed", "wall_s": 0.0, "error": f"{type(exc).__name__}: {exc}"}
    res = {"status": "ok" if proc.returncode == 0 else "failed",
           "wall_s": time.perf_counter() - t0}
    if pinned:
        res["cpus"] = cpus
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        err = [ln for ln in lines if ln.startswith("error:")]
        res["error"] = (err or lines or [f"exit {proc.returncode}"])[-1]
        return res
    diag = json.loads((out_dir / "run.json").read_text())["diagnostics"]
    res.update({k: diag[k] for k in ("divergences", "max_r_hat", "min_ess_bulk")})
    return res


def _client(workers: int, scheduler: str | None):
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    with dask.config.set({"distributed.worker.daemon": False}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    return Client(cluster), cluster


def run_batch(jobs: list[Job], out: str | os.PathLike, *, workers: int = 2,
              scheduler: str | None = None, extra: tuple[str, ...] = (),
              no_cache: bool = False, overwrite: bool = False,
              progress: Callable[[str], None] = lambda s: print(s, file=sys.stderr)
              ) -> list[dict]:
    """Run the unfinished ``jobs`` on Dask; returns one row per job (:data:`COLUMNS`)."""
    from dask.distributed import as_completed

    from ._outputs import check_output_file, claim_container, update_output_file

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UserError(f"workers must be a positive integer, got {workers!r}")
    inputs = [j.campaign for j in jobs] + [j.config for j in jobs if j.config]
    out = claim_container(out, "batch", inputs=inputs)
    check_output_file(out, SUMMARY, overwrite=overwrite)  # before any job runs
    rows = {j.name: {"name": j.name, "status": "done earlier"} for j in jobs
            if finished(out, j.name)}
    todo = [j for j in jobs if j.name not in rows]
    progress(f"batch: {len(jobs)} jobs, {len(rows)} done earlier, {len(todo)} to run")
    if todo:
        env = job_env(no_cache)
        client, cluster = _client(workers, scheduler)
        try:
            # a LocalCluster's jobs share this machine's CPUs (a remote worker: no argument,
            # so an older cembond_jax there still takes the task)
            pin = {"pin_workers": workers} if scheduler is None else {}
            futures = {client.submit(run_job, j, str(out), extra, env, **pin,
                                     key=f"cembond-batch-{j.name}", pure=False): j
                       for j in todo}
            for k, fut in enumerate(as_completed(futures), start=1):
                j = futures[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # the worker died: report, go on
                    res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
                rows[j.name] = {"name": j.name, **res}
                progress(f"[{k}/{len(todo)}] {j.name}: {res['status']}"
                         + (f" ({res['wall_s']:.1f} s" if "wall_s" in res else "")
                         + (f", CPUs {','.join(map(str, res['cpus']))}" if "cpus" in res else "")
                         + (")" if "wall_s" in res else "")
                         + (f": {res['error']}" if "error" in res else ""))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    table = [rows[j.name] for j in jobs]
    text = summary_csv(table)
    update_output_file(out, SUMMARY, lambda tmp: tmp.write_text(text), overwrite=overwrite)
    return table


def _fmt(v) -> str:
    if v is None:
        return ""
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def summary_csv(table: list[dict]) -> str:
    lines = [",".join(COLUMNS)]
    for r in table:
        lines.append(",".join(_fmt(r.get(c)).replace(",", ";") for c in COLUMNS))
    return "\n".join(lines) + "\n"


def summary_text(table: list[dict]) -> str:
    cells = [list(COLUMNS)] + [[_fmt(r.get(c)) for c in COLUMNS] for r in table]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
                     for row in cells) + "\n"
