"""``cembond batch``: jobs from a folder or a CSV, a LocalCluster of 2 workers, a failed job
that does not stop the others, resume without redoing finished jobs, the summary.

The jobs calibrate copies of the bundled SYNTHETIC reference campaign with tiny settings
(1 chain, 20 + 20 iterations, a coarse grid and no clock spread or outlier component, so
that each job compiles a small program): the test checks the batch machinery, not the
posterior.
"""

import csv
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cembond_jax import UserError
from cembond_jax._batch import jobs_from
from cembond_jax.data import reference_campaign_path

CEMBOND = str(Path(sys.executable).with_name("cembond"))
TINY = ["--chains", "1", "--warmup", "20", "--draws", "20", "--no-figures"]


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaigns")
    for name in ("a", "b"):
        shutil.copytree(reference_campaign_path(), root / name)
    (root / "bad").mkdir()
    (root / "bad" / "campaign.toml").write_text("this is not toml = = \n")
    (root / "notes").mkdir()  # no campaign.toml: not a job
    return root


def test_jobs_from_folder_and_csv(campaigns, tmp_path):
    assert [j.name for j in jobs_from(campaigns)] == ["a", "b", "bad"]
    cfg = tmp_path / "c.toml"
    cfg.write_text("")
    rows = tmp_path / "jobs.csv"
    rel = os.path.relpath(campaigns / "a", tmp_path)
    rows.write_text(f"# two jobs\nname,campaign,config\nx,{rel},c.toml\ny,{rel},\n")
    jobs = jobs_from(rows)
    assert [(j.name, Path(j.campaign).resolve()) for j in jobs] == [
        ("x", (campaigns / "a").resolve()), ("y", (campaigns / "a").resolve())]
    assert jobs[0].config == str(tmp_path / "c.toml") and jobs[1].config is None


@pytest.mark.parametrize("text, msg", [
    ("name,campaign\nx,nowhere\n", "no campaign.toml"),
    ("name,campaign\n../x,{a}\n", "not a plain folder name"),
    ("name,campaign\nx,{a}\nx,{a}\n", "appears twice"),
    ("name\nx\n", "needs columns"),
])
def test_jobs_from_rejects(campaigns, tmp_path, text, msg):
    p = tmp_path / "jobs.csv"
    p.write_text(text.format(a=campaigns / "a"))
    with pytest.raises(UserError, match=msg):
        jobs_from(p)


@pytest.fixture(scope="module")
def batch(campaigns, tmp_path_factory):
    """Two batch runs of the same folder on a LocalCluster of 2 workers."""
    tmp = tmp_path_factory.mktemp("batch")
    env = {k: v for k, v in os.environ.items() if k != "CEMBOND_NO_CACHE"}
    env["XDG_CACHE_HOME"] = str(tmp / "xdg")
    out = tmp / "out"
    cfg = tmp / "tiny.toml"
    cfg.write_text("[model]\nn_nodes = 12\nclock_nodes = 1\noutliers = false\n")
    cmd = [CEMBOND, "batch", str(campaigns), "--out", str(out), "--workers", "2",
           "--config", str(cfg), *TINY]
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    mtimes = {n: (out / n / "run.json").stat().st_mtime_ns for n in ("a", "b")
              if (out / n / "run.json").exists()}
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    return first, second, out, mtimes


def _summary(out):
    with open(out / "batch.csv", newline="") as f:
        return {r["name"]: r for r in csv.DictReader(f)}


@pytest.mark.slow  # two batch runs of two calibrations: the CI budget
def test_failed_job_reported_others_finish(batch):
    first, _, out, mtimes = batch
    assert first.returncode == 1, first.stderr
    assert "1 of 3 jobs failed: bad" in first.stderr
    assert set(mtimes) == {"a", "b"}
    assert (out / "a" / "posterior.nc").is_file() and not (out / "bad").exists()
    ncpu = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if ncpu >= 2:  # each job pinned to its worker's share of the CPUs (about half)
        pinned = re.findall(r": ok \([0-9.]+ s, CPUs ([0-9,]+)\)", first.stderr)
        assert len(pinned) == 2, first.stderr
        assert all(len(p.split(",")) <= (ncpu + 1) // 2 for p in pinned), first.stderr


@pytest.mark.slow  # two batch runs of two calibrations: the CI budget
def test_rerun_skips_finished_jobs(batch):
    _, second, out, mtimes = batch
    assert "3 jobs, 2 done earlier, 1 to run" in second.stderr
    assert {n: (out / n / "run.json").stat().st_mtime_ns for n in mtimes} == mtimes
    rows = _summary(out)
    assert [rows[n]["status"] for n in ("a", "b", "bad")] == [
        "done earlier", "done earlier", "failed"]
    assert rows["bad"]["error"].startswith("error:")


@pytest.mark.parametrize("args", [["nowhere"], ["{c}", "--workers", "0"],
                                  ["{c}", "--config", "missing.toml"]])
def test_bad_input_is_one_line_and_writes_nothing(campaigns, tmp_path, capsys, args):
    from cembond_jax.cli import main

    out = tmp_path / "out"
    rc = main(["batch", *[a.format(c=campaigns) for a in args], "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("before", [None, "--xla_cpu_enable_fast_math=false"])
def test_jobs_start_from_the_callers_xla_flags(monkeypatch, before):
    """A job process gets the caller's ``XLA_FLAGS`` or, where none was set, single-threaded
    XLA — not the flag the package added to this process (each job adds its own)."""
    from cembond_jax import _batch, _xla

    monkeypatch.setenv("XLA_FLAGS", f"{before or ''} {_xla.YNN_FLAG}".strip())
    monkeypatch.setenv(_xla.ADDED_MARK, "1")
    want = _batch.SINGLE_THREAD_XLA if before is None else before
    assert _batch.job_env(no_cache=False)["XLA_FLAGS"] == want


def test_cpu_share_partitions_the_cpus_among_the_workers():
    """A LocalCluster's job processes are pinned to their worker's CPUs (XLA:CPU sizes its
    thread pool by the affinity): every W-th CPU from the worker's index, all of them for
    one worker, round-robin when there are more workers than CPUs."""
    from cembond_jax._batch import cpu_share

    assert cpu_share(0, 1, {0, 1}) == [0, 1]
    assert [cpu_share(i, 2, {1, 0}) for i in range(2)] == [[0], [1]]
    assert [cpu_share(i, 2, [0, 1, 2, 3]) for i in range(2)] == [[0, 2], [1, 3]]
    assert [cpu_share(i, 3, [4, 5]) for i in range(3)] == [[4], [5], [4]]
    shares = [cpu_share(i, 3, range(8)) for i in range(3)]
    assert sorted(c for s in shares for c in s) == list(range(8))  # each CPU once
