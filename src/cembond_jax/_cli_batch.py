"""``cembond batch``: many calibrations on Dask (logic in ``_batch.py``; Dask loads in the body)."""

from __future__ import annotations

from pathlib import Path

import typer

from ._cli_options import sampler_option
from ._errors import UserError

_EVERY = " Passed to every calibrate."


def batch_cmd(
    source: str = typer.Argument(..., help="Folder of campaign folders, or a CSV with "
                                 "columns name,campaign[,config] (paths relative to it)."),
    out: str = typer.Option(..., "--out", help="Output folder: one calibration folder per "
                            "job and batch.csv."),
    config: str = typer.Option(None, "--config", help="TOML config for every job (a CSV "
                               "row's config wins)."),
    workers: int = typer.Option(2, "--workers", help="LocalCluster worker processes."),
    scheduler: str = typer.Option(None, "--scheduler", help="Address of an existing Dask "
                                  "scheduler (then --workers is ignored)."),
    chains: int = sampler_option("chains", _EVERY),
    warmup: int = sampler_option("warmup", _EVERY),
    draws: int = sampler_option("draws", _EVERY),
    seed: int = sampler_option("seed", _EVERY),
    figures: bool = typer.Option(True, "--figures/--no-figures", help="Figures per job."),
) -> None:
    """Run many calibrations on Dask: each job writes OUT/<name> atomically; a rerun skips
    finished jobs; a failed job is reported and does not stop the others."""
    from ._batch import jobs_from, run_batch, summary_text
    from ._cache import disabled_by_env

    if config is not None and not Path(config).is_file():
        raise UserError(f"{config}: no such file")
    jobs = jobs_from(source, config)
    extra: list[str] = [] if figures else ["--no-figures"]
    for flag, v in (("--chains", chains), ("--warmup", warmup), ("--draws", draws),
                    ("--seed", seed)):
        if v is not None:
            extra += [flag, str(v)]
    # --no-cache (root option) sets CEMBOND_NO_CACHE, which the jobs then inherit
    table = run_batch(jobs, out, workers=workers, scheduler=scheduler, extra=tuple(extra),
                      no_cache=disabled_by_env())
    typer.echo(summary_text(table), nl=False)
    failed = [r["name"] for r in table if r["status"] == "failed"]
    if failed:
        typer.echo(f"error: {len(failed)} of {len(table)} jobs failed: {', '.join(failed)} "
                   f"(see {out}/batch.csv)", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("batch")(batch_cmd)
