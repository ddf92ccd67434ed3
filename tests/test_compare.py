"""``cembond compare`` (issue 10 item 3): the pointwise log-likelihood per observation unit,
PSIS-LOO / grouped K-fold, refusals and the output policy.

The LOO and comparison arithmetic is checked without JAX against a conjugate normal model
whose exact leave-one-out predictive densities are known, and against ``az.loo`` itself.
Two tiny calibrations of one synthetic campaign (generated with the field law, eq. S1; one
chain each, run side by side in subprocesses) are made once for the module: ``field`` and
``front`` (eq. S2), both with ``--save-predictive``; ``front_bare`` is ``front`` without
its log-likelihood group, so that compare recomputes it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cembond_jax._errors import UserError
from cembond_jax.calibration._compare import (
    CSV_COLUMNS,
    compare_runs,
    kfold_pointwise,
    pointwise_loglik,
    unit_loglik,
)
from cembond_jax.cli import main

SERIES = {"D": {"a": 17.0, "b": 8.0}, "t_T": {"a": 9.0, "b": 6.0}}
CONFIG = ("[sampler]\ninit_candidates = 16\ninit_steps = 30\n"
          "[model]\nn_nodes = 12\nclock_nodes = 1\noutliers = false\n")
SAMPLER = ("--chains", "1", "--warmup", "100", "--draws", "150")
N_IC, N_ST = 16, 24  # I_c rows and strength samples of the campaign (2 series)
NEVER = ("--kfold", "never")


# ------------------------------------------------------------------ no JAX: the arithmetic


def _normal_logpdf(y, m, var):
    return -0.5 * (np.log(2 * np.pi * var) + (y - m) ** 2 / var)


def _conjugate(y, sd, S, rng, tau=10.0):
    """y_i ~ N(mu, sd²), mu ~ N(0, tau²): posterior draws' pointwise log-likelihood (1, S, n)
    and the exact elpd_loo_i = log N(y_i | m_-i, sd² + v_-i)."""
    n = y.size
    v = 1 / (1 / tau**2 + n / sd**2)
    mu = rng.normal(v * y.sum() / sd**2, np.sqrt(v), S)
    ll = _normal_logpdf(y[None, :], mu[:, None], sd**2)[None]
    v_i = 1 / (1 / tau**2 + (n - 1) / sd**2)
    m_i = v_i * (y.sum() - y) / sd**2
    return ll, _normal_logpdf(y, m_i, sd**2 + v_i)


def test_psis_loo_and_compare_match_the_exact_loo_of_a_conjugate_model():
    from cembond_jax.calibration._arviz import compare_elpd, psis_loo

    rng = np.random.default_rng(1)
    y = rng.normal(0.3, 1.0, 30)
    ll_a, exact_a = _conjugate(y, 1.0, 4000, rng)  # the generating noise
    ll_b, exact_b = _conjugate(y, 2.5, 4000, rng)  # too broad
    loo_a, loo_b = psis_loo(ll_a, reff=1.0), psis_loo(ll_b, reff=1.0)
    np.testing.assert_allclose(loo_a["loo_i"].values, exact_a, atol=0.01)
    np.testing.assert_allclose(loo_b["loo_i"].values, exact_b, atol=0.01)
    assert np.all(loo_a.pareto_k < 0.5)
    cmp = compare_elpd({"a": loo_a, "b": loo_b})
    assert list(cmp.index) == ["a", "b"]
    d = exact_a - exact_b
    assert cmp.loc["b", "elpd_diff"] == pytest.approx(d.sum(), abs=0.1)
    # se(Δ) from the paired pointwise differences (Vehtari et al. 2017, eq. 24)
    d_loo = loo_a["loo_i"].values - loo_b["loo_i"].values
    assert cmp.loc["b", "dse"] == pytest.approx(np.sqrt(d.size * np.var(d_loo)), rel=1e-9)
    assert cmp.loc["a", "weight"] + cmp.loc["b", "weight"] == pytest.approx(1.0)
    assert cmp.loc["a", "weight"] > 0.9


def test_kfold_values_replace_the_loo_values():
    """kfold_elpd: elpd, se, p_loo from the K-fold pointwise values, which az.compare then
    differences (here the exact grouped K-fold elpd of the conjugate model, 3 folds)."""
    from cembond_jax.calibration._arviz import compare_elpd, kfold_elpd, psis_loo

    rng = np.random.default_rng(2)
    y = rng.normal(0.0, 1.0, 30)
    out = {}
    for name, sd in (("a", 1.0), ("b", 2.5)):
        ll, _ = _conjugate(y, sd, 2000, rng)
        kf = np.empty(y.size)
        for g in range(3):  # leave out y[g::3] together: exact predictive of the fold
            held = np.zeros(y.size, bool)
            held[g::3] = True
            v = 1 / (1 / 100 + (~held).sum() / sd**2)
            m = v * y[~held].sum() / sd**2
            kf[held] = _normal_logpdf(y[held], m, sd**2 + v)
        lppd = float(np.sum(np.log(np.mean(np.exp(ll[0]), axis=0))))
        e = kfold_elpd(psis_loo(ll, reff=1.0), kf, lppd)
        assert e["elpd_loo"] == pytest.approx(kf.sum(), rel=1e-12)
        assert e["se"] == pytest.approx(np.sqrt(kf.size * np.var(kf)), rel=1e-12)
        assert e["p_loo"] == pytest.approx(lppd - kf.sum(), rel=1e-12)
        out[name] = (e, kf)
    cmp = compare_elpd({n: e for n, (e, _) in out.items()})
    assert cmp.loc["b", "elpd_diff"] == pytest.approx(out["a"][1].sum() - out["b"][1].sum(),
                                                      rel=1e-12)


def test_relative_eff_is_the_one_az_loo_uses():
    """psis_loo(…, reff=relative_eff(idata)) on a hand-built array equals az.loo computing
    its own relative efficiency from the posterior (2 autocorrelated chains)."""
    from cembond_jax.calibration._arviz import az, psis_loo, relative_eff

    rng = np.random.default_rng(3)
    C, S, n = 2, 500, 12
    mu = np.cumsum(rng.normal(0, 0.3, (C, S)), axis=1) * 0.05 + rng.normal(0, 0.1, (C, S))
    y = rng.normal(0.0, 1.0, n)
    ll = _normal_logpdf(y[None, None, :], mu[..., None], 1.0)
    idata = az().from_dict(posterior={"mu": mu}, log_likelihood={"y": ll})
    ref = az().loo(idata, pointwise=True)
    mine = psis_loo(ll, reff=relative_eff(idata))
    assert relative_eff(idata) < 0.9  # the chains are autocorrelated: reff matters
    np.testing.assert_allclose(mine["loo_i"].values, ref["loo_i"].values, rtol=1e-12)
    np.testing.assert_allclose(mine.pareto_k, ref.pareto_k, rtol=1e-12)
    one = az().from_dict(posterior={"mu": mu[:1]})
    assert relative_eff(one) == 1.0  # as az.loo for one chain


def test_units_sum_each_row_and_sample_once():
    """Eq. MC1: an I_c row's unit is its Ic_obs term plus its Ic_var_obs term (rows
    var_rows), a sample's unit its samples_obs term."""
    rng = np.random.default_rng(4)
    ll = {"Ic_obs": rng.normal(size=(2, 3, 4)), "Ic_var_obs": rng.normal(size=(2, 3, 2)),
          "samples_obs": rng.normal(size=(2, 3, 5))}
    u = unit_loglik(ll, [1, 3], 4, 5)
    assert u.shape == (2, 3, 9)
    np.testing.assert_array_equal(u[..., 0], ll["Ic_obs"][..., 0])
    np.testing.assert_array_equal(u[..., 1], ll["Ic_obs"][..., 1] + ll["Ic_var_obs"][..., 0])
    np.testing.assert_array_equal(u[..., 2], ll["Ic_obs"][..., 2])
    np.testing.assert_array_equal(u[..., 3], ll["Ic_obs"][..., 3] + ll["Ic_var_obs"][..., 1])
    np.testing.assert_array_equal(u[..., 4:], ll["samples_obs"])
    only = unit_loglik({"samples_obs": ll["samples_obs"]}, [], 0, 5)  # raw records
    np.testing.assert_array_equal(only, ll["samples_obs"])


def test_mode_weights_resample_the_draws_before_loo():
    """Draws of a two-mode run enter LOO in proportion to their mode weight (eq. W2)."""
    from cembond_jax.calibration._arviz import az
    from cembond_jax.calibration._compare import Pointwise, _loo_input

    C, Dn = 2, 500
    w = np.repeat(np.array([[1.6], [0.4]]), Dn, axis=1)  # chain 0 holds 80 % of the mass
    idata = az().from_dict(posterior={"i_T": np.zeros((C, Dn))},
                           sample_stats={"mode_weight": w})
    chain = np.repeat(np.arange(C, dtype=float)[:, None, None], Dn, axis=1)  # (C, Dn, 1)
    pw = Pointwise(chain, np.array(["a"]), np.array(["sample"]), np.array([0]), "saved")
    x = _loo_input(pw, idata, seed=0)
    assert x.shape == (1, C * Dn, 1)
    assert np.mean(x == 0.0) == pytest.approx(0.8, abs=0.01)
    equal = az().from_dict(posterior={"i_T": np.zeros((C, Dn))},
                           sample_stats={"mode_weight": np.ones((C, Dn))})
    assert _loo_input(pw, equal, seed=0) is pw.values  # one mode: the draws themselves


# ------------------------------------------------------------------ two tiny calibrations


def _cli(argv) -> subprocess.Popen:
    """``cembond ARGV`` in a subprocess running this very package."""
    import cembond_jax

    src = str(Path(cembond_jax.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [src, *filter(None, [os.environ.get("PYTHONPATH")])])}
    code = "import sys; from cembond_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", code, *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from cembond_jax.calibration._arviz import from_netcdf, to_netcdf
    from cembond_jax.calibration._synthetic import synthetic_tables
    from cembond_jax.data import write_ic, write_strength

    base = tmp_path_factory.mktemp("compare")
    ic, st = synthetic_tables(D=SERIES["D"], t_T=SERIES["t_T"], seed=3,
                              ic_times=(0.5, 1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 18.0),
                              strength_times=(2.0, 5.0, 8.0, 11.0, 14.0, 18.0))
    icp, stp, cfg = base / "ic.csv", base / "strength.csv", base / "tiny.toml"
    write_ic(ic, icp)
    write_strength(st, stp)
    cfg.write_text(CONFIG)
    procs = [_cli(["calibrate", "--ic", str(icp), "--strength", str(stp), "--config", str(cfg),
                   *SAMPLER, "--no-figures", "--save-predictive", "--law", law,
                   "--out", str(base / law)]) for law in ("field", "front")]
    for p in procs:
        _, err = p.communicate(timeout=900)
        assert p.returncode == 0, err
    bare = shutil.copytree(base / "front", base / "front_bare")
    idata = from_netcdf(bare / "posterior.nc")
    idata.load()
    to_netcdf(idata, bare / "posterior.tmp.nc", predictive=False)
    os.replace(bare / "posterior.tmp.nc", bare / "posterior.nc")
    return {"base": base, "field": base / "field", "front": base / "front",
            "front_bare": bare, "ic": icp, "strength": stp, "config": cfg}


@pytest.fixture(scope="module")
def comparison(runs):
    """field against front, front's log-likelihood recomputed (NumPyro's log_likelihood)."""
    return compare_runs([runs["field"], runs["front_bare"]], names=["field", "front"],
                        kfold="never")


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_recomputed_loglik_equals_the_saved_one(runs, comparison):
    """Recomputed (numpyro.infer.log_likelihood on calibration_model, the run's inputs read
    again) equals what calibrate saved (its own traced pass), unit by unit and draw by
    draw; the units hold every site's terms once."""
    from cembond_jax.calibration._arviz import from_netcdf

    again = comparison.pointwise["front"]
    saved = pointwise_loglik(runs["front"])
    assert (again.source, saved.source) == ("recomputed", "saved")
    assert saved.values.shape == (1, 150, N_IC + N_ST)
    np.testing.assert_allclose(again.values, saved.values, rtol=1e-9, atol=1e-9)
    ll = from_netcdf(runs["front"] / "posterior.nc").log_likelihood
    total = sum(ll[v].values.sum(axis=-1) for v in ("Ic_obs", "Ic_var_obs", "samples_obs"))
    np.testing.assert_allclose(saved.values.sum(axis=-1), total, rtol=1e-12)
    assert list(saved.kind[:N_IC]) == ["ic_row"] * N_IC and set(saved.kind[N_IC:]) == {"sample"}
    assert set(saved.series) == {"a", "b"}
    t = comparison.table.set_index("name")
    assert dict(t["loglik"]) == {"field": "saved", "front": "recomputed"}


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_the_generating_law_has_the_larger_elpd(comparison):
    t = comparison.table.set_index("name")
    assert comparison.method == "psis-loo"
    # data drawn from the field law (S1): the front law (S2) must lose, clearly
    assert t.loc["field", "elpd"] > t.loc["front", "elpd"]
    assert t.loc["front", "d_elpd"] > 2 * t.loc["front", "d_se"]
    assert t.loc["field", "weight"] > 0.9
    for n in ("field", "front"):
        ks = comparison.elpd[n].pareto_k.values
        assert t.loc[n, "k_high"] == np.sum(ks > t.loc[n, "good_k"])
        assert t.loc[n, "good_k"] == pytest.approx(min(1 - 1 / np.log10(150), 0.7))


def _csv_rows(path):
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    return [dict(zip(CSV_COLUMNS, ln.split(","), strict=True)) for ln in lines[1:]]


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_compare_writes_the_table_figure_and_lines(runs, comparison, tmp_path, capsys):
    out = tmp_path / "compare.csv"
    rc = main(["compare", str(runs["field"]), str(runs["front"]), "--out", str(out), *NEVER])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    rows = _csv_rows(out)
    assert [r["name"] for r in rows] == ["field", "front"]
    assert float(rows[0]["d_elpd"]) == 0.0 and float(rows[1]["d_elpd"]) > 0.0
    assert sum(float(r["weight"]) for r in rows) == pytest.approx(1.0, abs=1e-5)
    ref = comparison.table.set_index("name")  # the same numbers with front recomputed
    for r in rows:
        assert sum(int(r[c]) for c in CSV_COLUMNS if c.startswith("k_") and c != "k_high") \
            == int(r["n_units"]) == N_IC + N_ST
        assert (r["method"], r["loglik"]) == ("psis-loo", "saved")
        for c in ("elpd", "se", "d_elpd", "d_se", "weight", "p_loo"):
            assert float(r[c]) == pytest.approx(ref.loc[r["name"], c], rel=1e-5, abs=1e-5), c
    assert (tmp_path / "compare.png").stat().st_size > 1000
    term = captured.out.splitlines()
    assert len(term) == 2
    assert term[0].startswith(f"field: elpd {float(rows[0]['elpd']):.1f} (se ")
    assert f"PSIS Pareto k > {float(rows[1]['good_k']):.2f}: {rows[1]['k_high']} of 40 " \
        "units" in term[1]
    assert "method: PSIS-LOO" in captured.err


def _copy_run(src, dst):
    shutil.copytree(src, dst)
    return dst


def _rewrite(run, edit):
    """Edit a copied run's posterior.nc (read fully, written beside, moved over)."""
    from cembond_jax.calibration._arviz import from_netcdf, to_netcdf

    idata = from_netcdf(run / "posterior.nc")
    idata.load()
    edit(idata)
    to_netcdf(idata, run / "tmp.nc")
    os.replace(run / "tmp.nc", run / "posterior.nc")


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_refuses_runs_on_other_data(runs, tmp_path, capsys):
    other = _copy_run(runs["front"], tmp_path / "other")

    def edit(idata):
        x = idata.observed_data["sigma_obs"].values.copy()
        x[3] *= 1.01
        idata.observed_data["sigma_obs"].values = x

    _rewrite(other, edit)
    out = tmp_path / "c.csv"
    rc = main(["compare", str(runs["field"]), str(other), "--out", str(out), *NEVER])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("error: ") and "other data" in err[0]
    assert "observed_data.sigma_obs differs at row 4" in err[0]
    assert not out.exists() and not (tmp_path / "c.png").exists()


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_refuses_a_non_finite_loglik(runs, tmp_path, capsys):
    bad = _copy_run(runs["front"], tmp_path / "bad")

    def edit(idata):
        x = idata.log_likelihood["samples_obs"].values.copy()
        x[0, 7, 5] = np.nan
        idata.log_likelihood["samples_obs"].values = x

    _rewrite(bad, edit)
    out = tmp_path / "c.csv"
    assert main(["compare", str(runs["field"]), str(bad), "--out", str(out), *NEVER]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert "strength table row 6" in err[0] and "not finite in 1 of 150 draws" in err[0]
    assert not out.exists()


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_refuses_bad_run_lists(runs, tmp_path, capsys):
    out = str(tmp_path / "c.csv")
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "posterior.nc").write_text("x")
    no_post = _copy_run(runs["front"], tmp_path / "no_post")
    (no_post / "posterior.nc").unlink()
    two = [str(runs["field"]), str(runs["front"])]
    cases = {
        "at least 2 runs": [str(runs["field"]), *NEVER],
        "not an output folder of `cembond calibrate`": [str(runs["field"]), str(plain), *NEVER],
        "posterior.nc is missing": [str(runs["field"]), str(no_post), *NEVER],
        "the same run is given twice": [str(runs["field"]), str(runs["field"]), *NEVER],
        "--kfold must be one of auto, never, always, got 'sometimes'":
            [*two, "--kfold", "sometimes"],
        "--names: give one name per run (2), got 3": [*two, "--names", "a,b,c", *NEVER],
        "--names: the names must differ": [*two, "--names", "a,a", *NEVER],
        "--names: a name is empty": [*two, "--names", "a,", *NEVER],
    }
    for what, argv in cases.items():
        assert main(["compare", *argv, "--out", out]) == 2, what
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and what in err[0], (what, err)
    assert not (tmp_path / "c.csv").exists() and not (tmp_path / "c.png").exists()


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_recompute_refuses_changed_inputs(runs, tmp_path):
    """The run's inputs are checked against run.json's checksums before they are re-read."""
    from cembond_jax.calibration._compare import read_run_folder, run_inputs

    moved = _copy_run(runs["front_bare"], tmp_path / "front")
    st = tmp_path / "strength.csv"
    shutil.copy(runs["strength"], st)
    rj = json.loads((moved / "run.json").read_text())
    old = str(runs["strength"])
    rj["input_checksums"][str(st)] = rj["input_checksums"].pop(old)
    rj["inputs"]["strength"] = str(st)
    (moved / "run.json").write_text(json.dumps(rj))
    assert len(run_inputs(read_run_folder(moved))[1]) == N_ST  # the copy: the same data
    st.write_text(st.read_text() + "\n")
    with pytest.raises(UserError, match="changed since the calibration"):
        pointwise_loglik(moved)
    st.unlink()
    with pytest.raises(UserError, match="is missing"):
        pointwise_loglik(moved)


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_output_policy(runs, tmp_path, capsys):
    args = ["compare", str(runs["field"]), str(runs["front"]), *NEVER]
    mine = tmp_path / "mine.csv"
    mine.write_text("user's own\n")
    assert main([*args, "--out", str(mine)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert mine.read_text() == "user's own\n"
    assert not (tmp_path / "mine.png").exists()
    fig = tmp_path / "fig.png"  # the user's own figure beside a new --out: kept
    fig.write_bytes(b"png of mine")
    assert main([*args, "--out", str(tmp_path / "fig.csv")]) == 2
    assert "fig.png exists" in capsys.readouterr().err
    assert fig.read_bytes() == b"png of mine" and not (tmp_path / "fig.csv").exists()
    inside = runs["field"] / "compare.csv"  # the run folders are inputs
    assert main([*args, "--out", str(inside)]) == 2
    assert "input" in capsys.readouterr().err and not inside.exists()
    out = tmp_path / "c.csv"
    assert main([*args, "--out", str(out)]) == 0
    first = out.read_text()
    assert main([*args, "--out", str(out)]) == 0  # its own, unchanged output: replaced
    assert out.read_text() == first  # the same runs, the same seed: the same table
    assert main([*args, "--out", str(tmp_path / "nofig.csv"), "--no-figures"]) == 0
    assert not (tmp_path / "nofig.png").exists()
    capsys.readouterr()


# ------------------------------------------------------------------ grouped K-fold


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_kfold_refits_each_series_with_the_recorded_config(runs, monkeypatch):
    """kfold_pointwise calls calibrate once per series, on the other series' rows of the
    run's own inputs, with its recorded config and RunConfig; here the refit is replaced by
    the run's own posterior (the real refits: test_grouped_kfold_by_series, slow)."""
    from cembond_jax.calibration import _calibrate
    from cembond_jax.calibration._compare import read_run_folder
    from cembond_jax.calibration._runner import RunResult

    rf = read_run_folder(runs["field"])
    post = rf.idata.posterior
    calls = []

    def fake(ic, st, *, metadata, config, run, predictive):
        calls.append((ic, st, config, run, predictive))
        data, priors, _, _ = _calibrate.model_inputs(ic, st, metadata=metadata, config=config)
        full = list(rf.run["series"])
        keep = [full.index(s) for s in data.series]
        samples = {k: post[k].values[..., keep] if "series" in post[k].dims else post[k].values
                   for k in post.data_vars}
        res = RunResult(None, samples, {}, "sequential", 0.0, data, priors, run)
        return _calibrate.Calibration(rf.idata, None, "", {}, res, data, priors, {})

    monkeypatch.setattr(_calibrate, "calibrate", fake)
    elpd = kfold_pointwise(runs["field"])
    assert [sorted(set(c[1].series)) for c in calls] == [["b"], ["a"]]
    assert [sorted(set(c[0].series)) for c in calls] == [["b"], ["a"]]
    assert sum(len(c[1]) for c in calls) == N_ST and sum(len(c[0]) for c in calls) == N_IC
    rc = json.loads((runs["field"] / "run.json").read_text())["run_config"]
    for _, _, cfg, run, predictive in calls:
        assert cfg["model"] == {"n_nodes": 12, "clock_nodes": 1, "outliers": False,
                                "sample_ic": "none"}  # "auto" with an I_c table
        assert cfg["sampler"] == {"init_candidates": 16, "init_steps": 30}
        assert (run.law, run.chains, run.warmup, run.draws, run.n_nodes, run.seed) == \
            (rc["law"], 1, 100, 150, 12, rc["seed"]) == ("field", 1, 100, 150, 12, 0)
        assert predictive is False
    pw = pointwise_loglik(runs["field"])
    assert elpd.shape == (N_IC + N_ST,) and np.all(np.isfinite(elpd))
    flat = pw.values.reshape(-1, pw.n_units)
    lppd = np.log(np.mean(np.exp(flat - flat.max(0)), axis=0)) + flat.max(0)
    # a left-out series is predicted with its own D and t_T from their priors: far worse
    # than the in-sample fit of the full posterior, series by series
    for s in ("a", "b"):
        assert elpd[pw.series == s].sum() < lppd[pw.series == s].sum() - 10


@pytest.mark.slow  # two CLI calibrations (~2 min on 2 cores): the CI budget
def test_kfold_values_enter_the_comparison(runs, monkeypatch):
    """compare_runs with K-fold: az.compare weighs the K-fold values, not PSIS's (the
    refits are tested above; here they are replaced by known values), and --kfold auto
    switches to K-fold only when some Pareto k is high."""
    from cembond_jax.calibration import _compare

    def fake(rf, **_):
        pw = pointwise_loglik(rf)
        return np.full(pw.n_units, -1.0 if rf.path.name == "field" else -2.0)

    monkeypatch.setattr(_compare, "kfold_pointwise", fake)
    both = [runs["field"], runs["front"]]
    cmp = compare_runs(both, kfold="always")
    t = cmp.table.set_index("name")
    assert cmp.method == "kfold-series" and set(t["method"]) == {"kfold-series"}
    n = int(t.loc["field", "n_units"])
    assert t.loc["field", "elpd"] == pytest.approx(-n)
    assert t.loc["front", "d_elpd"] == pytest.approx(n)
    assert t.loc["front", "d_se"] == pytest.approx(0.0, abs=1e-9)
    lppd = float(np.log(np.mean(np.exp(cmp.pointwise["field"].values[0]), axis=0)).sum())
    assert t.loc["field", "p_loo"] == pytest.approx(lppd + n, rel=1e-9)
    monkeypatch.setattr(_compare, "k_high", lambda loo: 0)
    assert compare_runs(both, kfold="auto").method == "psis-loo"
    monkeypatch.setattr(_compare, "k_high", lambda loo: 3)
    auto = compare_runs(both, kfold="auto")
    assert auto.method == "kfold-series" and "PSIS-LOO unreliable" in auto.note
    never = compare_runs(both, kfold="never")
    assert never.method == "psis-loo" and "unreliable for some units" in never.note


@pytest.mark.slow
def test_grouped_kfold_by_series(runs):
    """The real refits (two calibrations): finite, and a new series is predicted worse
    than the in-sample fit."""
    pw = pointwise_loglik(runs["field"])
    elpd = kfold_pointwise(runs["field"])
    assert elpd.shape == (pw.n_units,) and np.all(np.isfinite(elpd))
    flat = pw.values.reshape(-1, pw.n_units)
    lppd = np.log(np.mean(np.exp(flat - flat.max(0)), axis=0)) + flat.max(0)
    for s in ("a", "b"):
        assert elpd[pw.series == s].sum() < lppd[pw.series == s].sum()
