"""``cembond data check`` and ``cembond data convert`` through ``cembond_jax.cli.main``."""

from __future__ import annotations

import pytest

from cembond_jax.cli import main
from cembond_jax.data import read_ic, read_strength, reference_campaign_path

SAMPLES = """\
# a lab file
sample_id,series,t_h,m_grains_g,w_L,m_initial_g,m_final_g,F_N,diameter_mm,T_C
A-1,A,1,12.50,0.05,13.13,13.00,0.50,25,20
A-2,A,1,12.48,0.05,13.10,12.98,0.45,25,20
A-3,A,6,12.50,0.05,13.13,12.80,0.52,25,20
A-4,A,18,12.52,0.05,13.15,12.70,15.2,25,20
A-5,A,18,12.51,0.05,13.14,12.69,17.9,25,20
"""


@pytest.fixture
def samples(tmp_path):
    p = tmp_path / "samples.csv"
    p.write_text(SAMPLES)
    return p


def run(capsys, *args):
    capsys.readouterr()
    rc = main(["data", *map(str, args)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_check_samples_file(capsys, samples):
    rc, out, err = run(capsys, "check", samples)
    assert rc == 0 and err == ""
    assert "raw samples, 5 rows, 1 series" in out
    assert out.rstrip().endswith(f"ok: {samples} is valid")


def test_check_reference_campaign(capsys):
    rc, out, err = run(capsys, "check", reference_campaign_path())
    assert rc == 0 and err == ""
    for text in (
        "SYNTHETIC",
        "ic_time.csv: I_c(t) table, 78 rows, 6 series",
        "strength.csv: strength table (sigma_kPa), 390 rows",
        "glass-w3",
        "sand-w7",
    ):
        assert text in out


def test_check_tables_and_warnings(capsys, tmp_path):
    p = tmp_path / "ic_time.csv"
    p.write_text("t_h,I_c,I_c_sd\n1,0.3,0\n")
    rc, out, err = run(capsys, "check", p)
    assert rc == 0 and "ok:" in out and "(2 warnings)" in out
    assert err.count("warning: ") == 2 and "single t_h value" in err and "sd of 0" in err
    s = tmp_path / "strength.csv"
    s.write_text("I_c,sigma_ratio\n0.5,1\n0.95,10\n")
    rc, out, err = run(capsys, "check", s)
    assert rc == 0 and "strength table (sigma_ratio), 2 rows" in out


def test_check_bad_file_exits_2(capsys, tmp_path):
    p = tmp_path / "strength.csv"
    p.write_text("# c\nI_c,sigma_MPa\n0.5,1\n")
    rc, out, err = run(capsys, "check", p)
    assert rc == 2 and out == ""
    unit = "unknown unit 'MPa' (use sigma_kPa or sigma_ratio)"
    assert err == f"error: {p}: row 2, column sigma_MPa: {unit}\n"


def test_check_missing_path(capsys, tmp_path):
    rc, _, err = run(capsys, "check", tmp_path / "nope")
    assert rc == 2 and err.startswith("error: ") and "no such file" in err


def test_convert_writes_both_tables(capsys, samples, tmp_path):
    out_dir = tmp_path / "out"
    rc, out, err = run(capsys, "convert", samples, "--out", out_dir)
    assert rc == 0 and err == ""
    assert f"wrote {out_dir / 'ic_time.csv'} (3 rows)" in out
    ic, st = read_ic(out_dir / "ic_time.csv"), read_strength(out_dir / "strength.csv")
    assert ic.n.tolist() == [2, 1, 2] and len(st) == 5 and st.unit == "kPa"
    rc, _, _ = run(capsys, "convert", samples, "--out", out_dir, "--strength-rows", "mean")
    assert rc == 0 and len(read_strength(out_dir / "strength.csv")) == 3


def test_convert_bad_data_writes_nothing(capsys, samples, tmp_path):
    samples.write_text(SAMPLES.replace("13.13,12.80", "13.13,13.20"))
    out_dir = tmp_path / "out"
    rc, out, err = run(capsys, "convert", samples, "--out", out_dir)
    assert rc == 2 and out == ""
    assert err.startswith(f"error: {samples}: row 5, column m_final_g: final mass 13.2 g above")
    assert not out_dir.exists()


def test_convert_keeps_other_files(capsys, samples, tmp_path):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "notes.txt").write_text("mine")
    assert run(capsys, "convert", samples, "--out", out_dir)[0] == 0
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == [".cembond-outputs.json", "ic_time.csv", "notes.txt", "strength.csv"]


def test_convert_bad_option(capsys, samples, tmp_path):
    rc, _, err = run(capsys, "convert", samples, "--out", tmp_path / "o", "--strength-rows", "x")
    assert rc == 2 and err.startswith("error: strength rows must be one of sample, mean")


def test_data_help_lists_commands(capsys):
    rc = main(["data", "--help"])
    out = capsys.readouterr().out
    assert rc == 0 and "check" in out and "convert" in out
