"""The `cembond simulate` contract: columns, units, options, and rejection of bad input."""

import numpy as np
import pytest

from cembond_jax import Params, simulate
from cembond_jax.cli import main

BASE = ["simulate", "--iT", "0.9", "--D", "17", "--tT", "9", "--k", "7", "--R", "12.5"]


def _read(path):
    lines = path.read_text().splitlines()
    return lines[0], np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])


def test_round_trip_matches_api(tmp_path):
    out = tmp_path / "run.csv"
    prof = tmp_path / "prof.csv"
    rc = main(
        BASE + ["--times", "0.25,1,2,4,12,18", "--out", str(out),
                "--profile-times", "10", "--profile-out", str(prof)]
    )
    assert rc == 0
    header, rows = _read(out)
    assert header == "t_h,I_c,sigma_ratio,r_T_mm"
    sim = simulate(Params(i_T=0.9, D=17.0, t_T=9.0, k=7.0, R=12.5), rows[:, 0])
    np.testing.assert_allclose(rows[:, 1], sim.I_c, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 2], sim.sigma_ratio, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 3], sim.r_T, rtol=1e-9, atol=1e-12)
    pheader, prow = _read(prof)
    assert pheader == "t_h,r_mm,i_c"
    assert prow.shape == (65, 3) and prow[-1, 1] == pytest.approx(12.5)


def test_even_grid_to_stdout(capsys):
    rc = main(BASE + ["--t-end", "18", "--n-times", "4", "--law", "front", "--smoothing", "0"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "t_h,I_c,sigma_ratio,r_T_mm" and len(lines) == 5
    assert [float(ln.split(",")[0]) for ln in lines[1:]] == [0.0, 6.0, 12.0, 18.0]


def test_diffrax_solver_agrees(capsys):
    assert main(BASE + ["--times", "2,12", "--solver", "diffrax"]) == 0
    d = np.array([[float(x) for x in ln.split(",")] for ln in capsys.readouterr().out.split()[1:]])
    assert main(BASE + ["--times", "2,12"]) == 0
    e = np.array([[float(x) for x in ln.split(",")] for ln in capsys.readouterr().out.split()[1:]])
    np.testing.assert_allclose(d, e, atol=1e-6)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--iT", "1.5"], "i_T"),
        (["--D", "-1"], "D"),
        (["--tT", "0"], "t_T"),
        (["--k", "0.5"], "k"),
        (["--D", "abc"], "--D"),
        (["--times", "1,-2"], "--times"),
        (["--times", "1,x"], "--times"),
        (["--times", "1", "--bogus"], "--bogus"),
        (["--solver", "euler"], "--solver"),
        (["--law", "median"], "--law"),
        (["--smoothing", "-0.1"], "--smoothing"),
        (["--n-nodes", "1"], "--n-nodes"),
        (["--t-end", "5", "--times", "1"], "exactly one"),
        (["--profile-times", "1"], "--profile-out"),
        (["--diffusion", "sticky"], "--diffusion must be one of constant, clogging"),
        (["--diffusion", "clogging", "--i-max", "2", "--m", "1", "--solver", "exact"],
         "no exact solution"),
        (["--i-max", "2"], "--i-max need --diffusion clogging"),
        (["--m", "1", "--diffusion", "constant"], "--m need --diffusion clogging"),
        (["--diffusion", "clogging", "--m", "1"], "needs --i-max"),
        (["--diffusion", "clogging", "--i-max", "1", "--m", "1"], "--i-max must be > 1, got 1"),
        (["--diffusion", "clogging", "--i-max", "2", "--m", "-0.5"], "--m must be >= 0, got -0.5"),
        (["--rtol", "1e-8"], "--rtol needs --solver diffrax"),
        (["--solver", "diffrax", "--atol", "2"], "--atol must be in (0, 1)"),
    ],
)
def test_bad_input_rejected(tmp_path, capsys, args, needle):
    out = tmp_path / "o.csv"
    full = BASE + args
    if "--times" not in args and "--t-end" not in args:
        full += ["--times", "1"]
    rc = main(full + ["--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []
