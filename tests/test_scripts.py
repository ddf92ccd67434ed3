"""Every study in inference/ and benchmarks/ runs, with tiny settings (numpyro's
test/test_examples.py does the same for its examples), so that a study the docs record can
always be rerun. Each script runs in its own process, as a user runs it.

Only scripts that need no NUTS or benchmark compilation run by default; the others compile
the whole calibration (tens of seconds each on two cores) and are marked ``slow``:
``pytest -m slow tests/test_scripts.py``. Their outputs are written to a temporary folder;
the data they calibrate on are the synthetic reference tables.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUTS_TINY = ["--warmup", "5", "--draws", "5", "--chains", "1"]

# (script, arguments; "{out}" is a temporary folder, expected output under it or None)
CHEAP = [
    ("inference/sbc_combine.py",
     ["inference/results/sbc_seed4", "--out", "{out}/sbc_combined"], "sbc_combined"),
    ("inference/leave_one_series_out.py", ["--campaigns", "{out}/loso", "--series",
                                           "glass-T20-RH30-w3"],
     "loso/glass-T20-RH30-w3/heldout.json"),
    ("inference/eig_gap.py", ["--out", "{out}/eig_gap.json"], "eig_gap.json"),
    ("inference/clock_interpolation.py", ["--refine", "1", "--json", "{out}/ci.json"], "ci.json"),
]  # (model_choice.py --dry-run: test_model_choice_dry_run_keeps_a_file_of_other_campaigns)
SLOW = [
    # the calibration's Hessian compiled (~25 s alone, ~60 s in the suite on 2 cores)
    ("inference/score_check.py", ["--n", "2", "--hessians", "1", "--json", "{out}/sc.json"],
     "sc.json"),
    ("inference/identifiability.py", NUTS_TINY + ["--out", "{out}/ident"], "ident"),
    ("inference/clock_spread.py", ["--seeds", "11", *NUTS_TINY, "--out", "{out}/cs"],
     "cs/clock_spread.json"),
    ("inference/sbc.py", ["--n", "2", "--thin", "3", "--bins", "2", "--out", "{out}/sbc",
                          *NUTS_TINY], "sbc/sbc.json"),
    ("inference/solver_tolerance.py", NUTS_TINY + ["--skip-diffrax", "--out", "{out}/tol"],
     "tol"),
    ("benchmarks/bench_design.py", ["--draws", "4", "--grid", "3", "--out", "{out}/bd.json"],
     "bd.json"),
    ("benchmarks/bench_calibration.py",
     ["--skip-emcee", "--out", "{out}/bc", "--extra", "--warmup 5 --draws 5 --chains 1"],
     "bc/summary.csv"),
    ("benchmarks/bench_forward.py", ["--min-time", "0.001"], None),
    ("benchmarks/bench_diffrax.py", ["--quick", "--min-time", "0.001"], None),
    ("benchmarks/bench_diffrax.py", ["--profile", "--min-time", "0.001"], None),
    ("benchmarks/bench_likelihood.py", ["--repeat", "2", "--out", "{out}/bl.json"], "bl.json"),
    ("benchmarks/bench_likelihood.py", ["--xla-ab", "--rounds", "1", "--repeat", "2", "--out",
                                        "{out}/xab.json"], "xab.json"),
    ("benchmarks/bench_nuts_clogging.py", ["--warmup", "2", "--draws", "2",
                                           "--max-tree-depth", "2"], None),
    ("benchmarks/bench_mainjob.py", ["--json", "{out}/mj.json", "--", "--chains", "1",
                                     "--warmup", "5", "--draws", "5", "--no-figures"],
     "mj.json"),
    ("benchmarks/bench_mainjob.py", ["--scale", "2", "--json", "{out}/ms.json", "--",
                                     "--chains", "1", "--warmup", "5", "--draws", "5",
                                     "--no-figures"], "ms.json"),
    ("benchmarks/bench_pmap_memory.py", ["--tile", "1", "--iters", "3"], None),
    ("benchmarks/bench_sbc_vmap.py", ["--batch", "2", "--chains", "1", "--warmup", "3",
                                      "--draws", "3", "--json", "{out}/sv.json"], "sv.json"),
    ("benchmarks/bench_batch.py", ["--jobs", "2", "--", "--chains", "1", "--warmup", "5",
                                   "--draws", "5"], None),
    ("inference/next_experiment.py", ["--reps", "1", "--budget", "2", "--mc-draws", "16",
                                      "--iters", "2", "--out", "{out}/nx", "--warmup", "30",
                                      "--draws", "30", "--chains", "1"],
     "nx/next_experiment.json"),
    ("inference/lab_process.py", ["--n", "1", "--warmup", "5", "--draws", "5", "--chains", "2",
                                  "--out", "{out}/lab"], "lab/lab_coverage.json"),
    ("inference/lab_process.py", ["--n", "2", "--campaigns", "{out}/labc", "--clock-nodes",
                                  "1", "--clock-refine", "1", "--rounding", "gaussian",
                                  "--rounding-components", "2"],
     "labc/c1/truth.json"),
    ("inference/reference_recovery.py", ["--mass-resolution", "0.0001", "--out", "{out}/rr",
                                         *NUTS_TINY], "rr/recovery.json"),
    ("inference/reference_recovery.py", ["--rounding", "gaussian", "--out", "{out}/rr",
                                         *NUTS_TINY], "rr/recovery.json"),
    ("inference/leave_one_series_out.py", ["--series", "glass-T20-RH30-w3", *NUTS_TINY,
                                           "--init-candidates", "4", "--init-steps", "5",
                                           "--work", "{out}/lw", "--out", "{out}/loso"],
     "loso/leave_one_series_out.json"),
    ("inference/model_choice.py", ["--smoke", "--out", "{out}/mc"],
     "mc/model_choice.json"),
]


def _run(script, args, expected, tmp_path):
    args = [a.replace("{out}", str(tmp_path)) for a in args]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, script, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    assert "Traceback" not in proc.stderr
    if expected is not None:
        assert (tmp_path / expected).exists(), f"{script} did not write {expected}"


def test_every_script_is_listed():
    listed = {s for s, _, _ in CHEAP + SLOW}
    found = {str(p.relative_to(ROOT)) for d in ("inference", "benchmarks")
             for p in (ROOT / d).glob("*.py")}
    assert listed == found


@pytest.mark.parametrize(("script", "args", "expected"), CHEAP, ids=[s for s, _, _ in CHEAP])
def test_cheap_script_runs(script, args, expected, tmp_path):
    _run(script, args, expected, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(("script", "args", "expected"), SLOW, ids=[s for s, _, _ in SLOW])
def test_slow_script_runs(script, args, expected, tmp_path):
    _run(script, args, expected, tmp_path)


def test_model_choice_refuses_a_folder_of_other_settings(tmp_path):
    """A rerun into a folder whose study has other settings stops with one ``error:`` line
    naming what differs and leaves the study's file as it was (it used to start afresh and
    overwrite it). The check runs before anything is compiled."""
    import json

    path = tmp_path / "mc" / "model_choice.json"
    path.parent.mkdir()
    old = {"synthetic": True, "settings": {"n": 1, "seed": 99}, "campaigns": []}
    path.write_text(json.dumps(old))
    before = path.read_bytes()
    proc = subprocess.run([sys.executable, "inference/model_choice.py", "--smoke", "--out",
                           str(path.parent)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith(f"error: {path}: made with other settings (")
    assert "seed" in line
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == ["model_choice.json"]


@pytest.mark.slow
def test_model_choice_resumes_a_folder_of_its_own_settings(tmp_path):
    """A rerun with the same settings resumes: it fits nothing again and keeps every
    campaign of the file (each fit records how its chains ran)."""
    import json

    cmd = [sys.executable, "inference/model_choice.py", "--smoke", "--out", str(tmp_path)]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    first = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert first.returncode == 0, first.stderr[-3000:]
    path = tmp_path / "model_choice.json"
    before = json.loads(path.read_text())
    assert len(before["campaigns"]) == 2  # one campaign per generating law
    assert {m["chain_method"] for c in before["campaigns"] for m in c["models"].values()} \
        == {"sequential"}  # --smoke runs one chain
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"resuming: 2 campaigns in {path}" in again.stdout
    assert "d_elpd" not in again.stdout  # no campaign fitted again
    assert json.loads(path.read_text())["campaigns"] == before["campaigns"]


def test_model_choice_dry_run_keeps_a_file_of_other_campaigns(tmp_path):
    """``--dry-run`` writes the campaigns; into a folder whose ``campaigns.json`` holds
    other campaigns it stops with one ``error:`` line and leaves the file."""
    import json

    cmd = [sys.executable, "inference/model_choice.py", "--dry-run", "--n", "1", "--laws",
           "dirichlet", "--out", str(tmp_path)]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    first = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    path = tmp_path / "campaigns.json"
    before = path.read_bytes()
    assert json.loads(before)["synthetic"] is True
    other = subprocess.run([*cmd, "--seed", "5"], cwd=ROOT, capture_output=True, text=True,
                           timeout=300, env=env)
    assert other.returncode != 0 and "Traceback" not in other.stderr
    assert other.stderr.strip().splitlines()[-1].startswith(f"error: {path}: holds other")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["campaigns.json"]
    mine = tmp_path / "mine"  # a file of the same name that is not a campaigns file
    mine.mkdir()
    (mine / "campaigns.json").write_text("my notes, not JSON")
    cmd[cmd.index(str(tmp_path))] = str(mine)
    refused = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                             env=env)
    assert refused.returncode != 0 and "Traceback" not in refused.stderr
    assert refused.stderr.strip().splitlines()[-1].startswith(f"error: {mine}/campaigns.json")
    assert (mine / "campaigns.json").read_text() == "my notes, not JSON"
