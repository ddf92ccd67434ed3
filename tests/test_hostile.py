"""Hostile input (issue 14): every command refuses what would lose or replace a user's
data, checks its outputs before any work, and answers bad values with one ``error:`` line,
exit 2, nothing written and nothing deleted.

Almost every case is refused before JAX computes anything, so the file is cheap; one tiny
calibration checks the marker and the one-line warnings of a real run, and two
subprocesses interrupt a parallel-chains calibration.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cembond_jax._outputs import MARKER, REGISTRY, OutputPlan, release_all
from cembond_jax.cli import main
from cembond_jax.data import reference_campaign_path

SIM = ["simulate", "--iT", "0.9", "--D", "17", "--tT", "9", "--times", "1,2"]


def run(capsys, *args):
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def refused(capsys, *args, needle=""):
    rc, _, err = run(capsys, *args)
    assert rc == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err, err
    return err


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture
def campaign(tmp_path):
    d = tmp_path / "camp"
    shutil.copytree(reference_campaign_path(), d)
    return d


@pytest.fixture
def tables(tmp_path, campaign):
    d = tmp_path / "d"
    d.mkdir()
    shutil.copy(campaign / "ic_time.csv", d / "ic.csv")
    shutil.copy(campaign / "strength.csv", d / "st.csv")
    return d


# ------------------------------------------------------------------ outputs never destroy
def test_calibrate_never_replaces_a_user_folder(capsys, tmp_path, campaign):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "mine.txt").write_text("my notes")
    for extra in ([], ["--overwrite"]):
        refused(capsys, "calibrate", "--campaign", campaign, "--out", notes, *extra,
                needle="cembond did not write")
    assert snapshot(notes) == {Path("mine.txt"): b"my notes"}


def test_outputs_never_touch_inputs(capsys, tmp_path, campaign, tables):
    before = snapshot(campaign), snapshot(tables)
    refused(capsys, "calibrate", "--campaign", campaign, "--out", campaign, needle="input")
    refused(capsys, "calibrate", "--campaign", campaign, "--out", campaign / "run",
            needle="lies inside the input")
    refused(capsys, "calibrate", "--ic", tables / "ic.csv", "--strength", tables / "st.csv",
            "--out", tables, needle="contains the input")
    refused(capsys, "calibrate", "--ic", tables / "ic.csv", "--strength", tables / "st.csv",
            "--out", tmp_path, needle="contains the input")
    refused(capsys, "data", "convert", campaign / "samples.csv", "--out", campaign,
            needle="was not written by cembond")  # the campaign's own ic_time.csv
    assert (snapshot(campaign), snapshot(tables)) == before


def test_calibrate_refuses_a_file_as_out(capsys, tmp_path, campaign):
    f = tmp_path / "result"
    f.write_text("precious")
    refused(capsys, "calibrate", "--campaign", campaign, "--out", f, needle="not a folder")
    assert f.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camp", "result"]


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="no /dev/null")
def test_special_files_are_never_replaced(capsys, tmp_path):
    refused(capsys, *SIM, "--out", "/dev/null")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    refused(capsys, *SIM, "--out", fifo, "--overwrite", needle="not a regular file")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    target = tmp_path / "target.csv"
    target.write_text("x")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    refused(capsys, *SIM, "--out", link, "--overwrite", needle="symbolic link")
    assert target.read_text() == "x" and link.is_symlink()


def test_file_outputs_replace_only_their_own(capsys, tmp_path):
    out = tmp_path / "run.csv"
    assert run(capsys, *SIM, "--out", out)[0] == 0
    assert (tmp_path / REGISTRY).is_file()
    assert run(capsys, *SIM, "--out", out)[0] == 0  # our own, unchanged: replaced
    out.write_text(out.read_text() + "# my remark\n")
    refused(capsys, *SIM, "--out", out, needle="changed since cembond wrote it")
    assert out.read_text().endswith("# my remark\n")
    assert run(capsys, *SIM, "--out", out, "--overwrite")[0] == 0
    mine = tmp_path / "mine.csv"
    mine.write_text("mine")
    refused(capsys, *SIM, "--out", mine, needle="was not written by cembond")
    assert mine.read_text() == "mine"


def test_two_outputs_at_one_path(capsys, tmp_path):
    out = tmp_path / "a.csv"
    refused(capsys, *SIM, "--out", out, "--profile-times", "1", "--profile-out", out,
            needle="collides")
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["simulate", "calibrate", "design"])
@pytest.mark.parametrize("bad", ["", ".", "FILE/sub", "FOLDER"])
def test_bad_output_paths_fail_before_any_work(capsys, tmp_path, monkeypatch, cmd, bad):
    monkeypatch.chdir(tmp_path)
    Path("FILE").write_text("f")
    Path("FOLDER").mkdir()
    Path("FOLDER/x").write_text("x")
    args = {"simulate": SIM,
            "calibrate": ["calibrate"],
            "design": ["design", "--posterior", "missing.nc"]}[cmd]
    refused(capsys, *args, "--out", bad)  # before reading any data or posterior
    assert Path("FILE").read_text() == "f" and Path("FOLDER/x").read_text() == "x"
    assert sorted(os.listdir()) == ["FILE", "FOLDER"]


def test_a_second_run_into_the_same_place_fails_at_once(capsys, tmp_path, campaign):
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from cembond_jax._outputs import OutputPlan
            OutputPlan("calibrate").folder({str(out)!r})
            print("locked", flush=True)
            time.sleep(60)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        refused(capsys, "calibrate", "--campaign", campaign, "--out", out,
                needle="another cembond run is writing there")
        refused(capsys, "calibrate", "--campaign", campaign, "--out", out, "--overwrite",
                needle="another cembond run")
    finally:
        holder.kill()
        holder.wait()
    assert not out.exists()


def _calibrate_output(out, text="a\n"):
    """A calibrate output folder written through the policy (a summary.csv holding ``text``)."""
    plan = OutputPlan("calibrate")
    plan.folder(out)
    with plan.write_folder(out) as tmp:
        (tmp / "summary.csv").write_text(text)
    release_all()


def test_folder_policy_of_the_library_writer(tmp_path):
    out = tmp_path / "run"
    _calibrate_output(out)
    marker = json.loads((out / MARKER).read_text())
    assert marker["command"] == "calibrate" and "summary.csv" in marker["files"]
    _calibrate_output(out, "b\n")  # an earlier output of the same command: replaced
    assert (out / "summary.csv").read_text() == "b\n"
    (out / "bands.csv").write_text("user's")
    from cembond_jax import UserError

    with pytest.raises(UserError, match="did not write.*never deleted"):
        OutputPlan("calibrate").folder(out)
    with pytest.raises(UserError, match="never deleted"):
        OutputPlan("calibrate", overwrite=True).folder(out)
    assert (out / "bands.csv").read_text() == "user's"
    (out / "bands.csv").unlink()
    with pytest.raises(UserError, match="output of `cembond calibrate`"):
        OutputPlan("design").folder(out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries
    release_all()


def test_interrupted_writer_leaves_nothing(tmp_path):
    from cembond_jax._io import atomic_dir, cleanup_uncommitted

    target = tmp_path / "new" / "deeper" / "run"
    with pytest.raises(KeyboardInterrupt), atomic_dir(target) as tmp:
        (tmp / "posterior.nc").write_text("half")
        cleanup_uncommitted()  # what the SIGINT handler does before it exits
        assert not tmp.exists()
        raise KeyboardInterrupt
    assert not target.exists() and not (tmp_path / "new").exists()


# ------------------------------------------------------------------ contained campaigns
def test_campaign_files_stay_in_the_campaign(capsys, tmp_path, campaign):
    toml = campaign / "campaign.toml"
    text = toml.read_text()
    secret = tmp_path / "secret.csv"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    toml.write_text(text.replace('samples = "samples.csv"', 'samples = "../secret.csv"'))
    err = refused(capsys, "data", "check", campaign, needle="outside the campaign folder")
    assert "root:x" not in err
    (campaign / "link.csv").symlink_to(secret)
    toml.write_text(text.replace('samples = "samples.csv"', 'samples = "link.csv"'))
    err = refused(capsys, "calibrate", "--campaign", campaign, "--out", tmp_path / "r",
                  needle="symbolic links resolved")
    assert "root:x" not in err


def test_foreign_files_are_not_echoed(capsys, tmp_path):
    f = tmp_path / "passwd"
    f.write_text("zorg:x:0:0:zorg:/zorg:/bin/bash\ndaemon:x:1:1::/:/sbin/nologin\n")
    err = refused(capsys, "data", "check", f, needle="cannot tell the format")
    assert "zorg" not in err and "daemon" not in err


# ------------------------------------------------------------------ checked values
@pytest.mark.parametrize("table, row, needle", [
    ("strength", "0.5,1e300,,,1,A", "sigma_kPa"),
    ("ic", "1e300,0.5,,1,A", "t_h"),
    ("ic", "1,0.5,,1e20,A", "column n"),
])
def test_absurd_values_are_refused(capsys, tmp_path, table, row, needle):
    header = {"strength": "I_c,sigma_kPa,sigma_sd,t_h,n,series",
              "ic": "t_h,I_c,I_c_sd,n,series"}[table]
    p = tmp_path / f"{table}.csv"
    p.write_text(f"{header}\n{row}\n")
    refused(capsys, "data", "check", p, needle=needle)


@pytest.mark.parametrize("section, line, needle", [
    ("campaign", "RH = 43", "RH must be a fraction"),
    ("campaign", "T_C = -300", "T_C must be a temperature"),
    ("campaign", "phi = 1.5", "phi must be a solid fraction"),
    ("model", "sample_ic_sd = -0.1", "sample_ic_sd"),
    ("sampler", "init_candidates = 0", "init_candidates"),
    ("sampler", "chains = -1", "chains"),  # overridden by --chains below: still checked
])
def test_config_values_are_checked_even_when_overridden(capsys, tmp_path, campaign,
                                                        section, line, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[{section}]\n{line}\n")
    out = tmp_path / "r"
    refused(capsys, "calibrate", "--campaign", campaign, "--config", cfg, "--chains", "2",
            "--out", out, needle=needle)
    assert not out.exists()


@pytest.mark.parametrize("args, needle", [
    (["--lr", "-1"], "--lr"),
    (["--n-nodes", "2"], "--n-nodes"),
    (["--draws", "100000"], "over the limit"),
    (["--iters", "0"], "--iters"),
    (["--prob", "1.5"], "--prob"),
])
def test_design_options_are_checked_first(capsys, tmp_path, args, needle):
    refused(capsys, "design", "--posterior", tmp_path / "missing.nc", *args,
            "--out", tmp_path / "d.json", needle=needle)


@pytest.mark.parametrize("args, needle", [
    (["--times", "1,2", "--n-nodes", "2"], "--n-nodes"),
    (["--times", "1,2", "--n-nodes", "100000"], "cembond --limit n_nodes=100000"),
    (["--times", "1,,2"], "empty item"),
    (["--t-end", "1e300"], "over the limit"),
])
def test_simulate_options_are_checked(capsys, args, needle):
    refused(capsys, *SIM[:-2], *args, needle=needle)


def test_limits_can_be_lifted_knowingly(capsys, monkeypatch):
    refused(capsys, *SIM, "--n-nodes", "1100", needle="over the limit of 1024")
    rc, out, _ = run(capsys, "--limit", "n_nodes=1100", *SIM, "--n-nodes", "1100")
    assert rc == 0 and out.startswith("t_h,I_c")
    monkeypatch.setenv("CEMBOND_LIMITS", "n_nodes=1100")
    assert run(capsys, *SIM, "--n-nodes", "1100")[0] == 0
    refused(capsys, "--limit", "nodes=5", *SIM, needle="NAME=VALUE")


def test_predict_times_are_bounded(capsys, tmp_path):
    refused(capsys, "predict", "--posterior", tmp_path / "p.nc", "--times", "0:18:200000",
            "--out", tmp_path / "b.csv", needle="over the limit")


def test_long_cells_and_many_rows(capsys, tmp_path, monkeypatch):
    p = tmp_path / "ic.csv"
    p.write_text("t_h,I_c\n1," + "9" * 140_000 + "\n")
    refused(capsys, "data", "check", p, needle="characters on one line")
    p.write_text("t_h,I_c\n" + "1,0.5\n" * 30)
    monkeypatch.setenv("CEMBOND_LIMITS", "rows=20")
    refused(capsys, "data", "check", p, needle="rows=N")


def test_suspicious_tables_warn_in_one_line(capsys, tmp_path):
    p = tmp_path / "ic.csv"
    p.write_text("t_h,I_c,series\n1,0.1,A\n1,0.1,A\n2,0.3,A\n3,0.2,a\n4,0.4,a\n")
    rc, _, err = run(capsys, "data", "check", p)
    assert rc == 0
    lines = err.splitlines()
    assert all(ln.startswith("warning: ") for ln in lines)
    assert any("repeats an earlier row" in ln for ln in lines)
    assert any("differ only in case" in ln for ln in lines)


def test_strict_json():
    from cembond_jax._io import strict_json

    text = strict_json({"a": float("inf"), "b": [float("nan"), 1.5], "c": 2})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": 2}
    assert "Infinity" not in text and "NaN" not in text


def test_disjoint_tables_warn_in_one_line(capsys, tmp_path, tables):
    from cembond_jax.calibration._calibrate import warn_disjoint
    from cembond_jax.data import read_ic, read_strength

    st = tables / "st.csv"
    st.write_text(st.read_text().replace(",sand-", ",s-").replace(",glass-", ",g-"))
    from cembond_jax._errors import print_warnings

    with print_warnings() as caught:
        warn_disjoint(read_ic(tables / "ic.csv"), read_strength(st))
    err = capsys.readouterr().err
    assert len(caught) == 1 and err.count("\n") == 1
    assert err.startswith("warning: the I_c table") and "no series in common" in err


# ------------------------------------------------------------------ interrupts
@pytest.mark.parametrize("sig, code", [  # SIGTERM's twin in the slow suite (CI budget)
    (signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_interrupting_parallel_chains(tmp_path, sig, code):
    out = tmp_path / "runs" / "x"
    exe = Path(sys.executable).with_name("cembond")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([str(exe), "calibrate", "--chains", "4", "--warmup", "2000",
                          "--draws", "2000", "--chain-method", "parallel", "--out", str(out)],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env)
    time.sleep(8)  # importing, compiling or sampling: the contract holds in every phase
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert err.strip().splitlines()[-1] == "error: interrupted", err
    assert not (tmp_path / "runs").exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == []


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
@pytest.mark.parametrize("args", [
    ["data", "check", "/dev/zero"],
    ["calibrate", "--campaign", "/dev/zero", "--out", "OUT"],
    ["calibrate", "--config", "/dev/zero", "--out", "OUT"],
    ["calibrate", "--ic", "/dev/zero", "--strength", "/dev/zero", "--out", "OUT"],
])
def test_devices_are_not_read(capsys, tmp_path, args):
    args = [str(tmp_path / "o") if a == "OUT" else a for a in args]
    refused(capsys, *args, needle="regular file")


def test_file_outputs_of_other_suffixes_are_replaced_again(tmp_path):
    """A rerun rechecks each output with its own suffixes (a .json was once checked as .csv)."""
    for _ in range(2):
        plan = OutputPlan("design")
        j = plan.file(tmp_path / "d.json", suffixes=(".json",))
        h = plan.file(tmp_path / "d.html", "--out (its page)", suffixes=(".html",))
        plan.write_files({j: "{}\n", h: "<html></html>\n"})
        release_all()
    assert (tmp_path / "d.json").read_text() == "{}\n"


def test_files_added_while_a_run_works_are_kept(tmp_path):
    out = tmp_path / "run"
    _calibrate_output(out)
    from cembond_jax import UserError

    plan = OutputPlan("calibrate")
    plan.folder(out)
    with pytest.raises(UserError, match="changed while this run was working"):
        with plan.write_folder(out) as tmp:
            (tmp / "summary.csv").write_text("b\n")
            (out / "notes.txt").write_text("saved meanwhile")  # during the work
    assert (out / "notes.txt").read_text() == "saved meanwhile"
    assert (out / "summary.csv").read_text() == "a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    release_all()


def test_links_neither_hide_inputs_nor_break_outputs(capsys, tmp_path, campaign):
    real = tmp_path / "real"
    real.mkdir()
    shutil.copy(campaign / "samples.csv", real / "strength.csv")  # an input named like an output
    (tmp_path / "s.csv").symlink_to(real / "strength.csv")
    refused(capsys, "data", "convert", tmp_path / "s.csv", "--out", real, "--overwrite",
            needle="is the input")
    (tmp_path / "via").symlink_to(real, target_is_directory=True)
    (real / "strength.csv").unlink()
    rc, _, err = run(capsys, "data", "convert", campaign / "samples.csv", "--out",
                     tmp_path / "via")
    assert rc == 0, err
    assert (real / "ic_time.csv").is_file() and (real / "strength.csv").is_file()


def test_library_writers_release_their_locks(tmp_path, campaign):
    from cembond_jax import _outputs
    from cembond_jax.data import convert_samples, write_conversion

    release_all()
    write_conversion(convert_samples(campaign / "samples.csv"), tmp_path / "t")
    assert _outputs._HELD == {}


def test_batch_folder_is_claimed_before_any_job(tmp_path):
    from cembond_jax import UserError
    from cembond_jax._outputs import claim_container

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "x.txt").write_text("x")
    with pytest.raises(UserError, match="did not make"):
        claim_container(mine, "batch")
    out = claim_container(tmp_path / "b", "batch")
    release_all()
    assert claim_container(out, "batch") == out  # made by batch: used again
    release_all()


def test_a_strength_law_registered_later_is_accepted(monkeypatch):
    from cembond_jax import STRENGTH_LAWS
    from cembond_jax.calibration import RunConfig

    monkeypatch.setitem(STRENGTH_LAWS, "later", STRENGTH_LAWS["field"])
    assert RunConfig(law="later").law == "later"
    from cembond_jax import UserError

    with pytest.raises(UserError, match="one of field, front, later"):
        RunConfig(law="nope")
