"""Calibration (issue 4): priors, model data checks, parameter recovery, seeding, the CLI.

Kept short (tiny chains) so that the whole file runs in well under a minute on 2 cores.
"""

import json
import math

import numpy as np
import pytest

from cembond_jax import UserError
from cembond_jax.calibration._arviz import from_netcdf
from cembond_jax.calibration._model import prepare_data
from cembond_jax.calibration._priors import (
    build_priors,
    numpy_draws,
    numpy_unconstrain,
    numpyro_dist,
)
from cembond_jax.calibration._synthetic import synthetic_tables
from cembond_jax.cli import main

TRUTH = dict(i_T=0.9, D=17.0, t_T=9.0, k=20.0, sigma_L_kPa=1.0)


@pytest.fixture(scope="module")
def tables():
    return synthetic_tables(D=TRUTH["D"], t_T=TRUTH["t_T"], i_T=TRUTH["i_T"], k=TRUTH["k"],
                            sigma_L_kPa=TRUTH["sigma_L_kPa"], seed=3)


# --------------------------------------------------------------------------- priors


def test_default_priors_are_bounded_and_centred():
    pri = build_priors(None, sigma_L_center_kPa=0.97)
    assert pri["sigma_L_kPa"].args["median"] == pytest.approx(0.97)
    for name in ("D_mm2_per_h", "t_T_h", "k", "sigma_L_kPa"):
        a = pri[name].args
        assert 0 < a["low"] < a["median"] < a["high"] < math.inf
    rng = np.random.default_rng(0)
    x = numpy_draws(pri["k"], (20000,), rng)
    assert x.min() >= 1.0 and x.max() <= 300.0
    assert np.median(x) == pytest.approx(35.0, rel=0.05)


def test_numpy_unconstrain_matches_numpyro_bijection():
    from numpyro.distributions import biject_to

    pri = build_priors({"t_T_h": {"dist": "uniform", "low": 0.5, "high": 30.0}}, 1.0)
    rng = np.random.default_rng(1)
    for name, p in pri.items():
        x = numpy_draws(p, (5,), rng)
        u = numpy_unconstrain(p, x)
        back = np.asarray(biject_to(numpyro_dist(p).support)(u))
        np.testing.assert_allclose(back, x, rtol=1e-7, err_msg=name)


@pytest.mark.parametrize(
    "override, match",
    [
        ({"nope": {"dist": "uniform", "low": 0, "high": 1}}, "unknown parameter"),
        ({"k": {"dist": "gamma"}}, "dist must be one of"),
        ({"k": {"dist": "uniform", "low": 0.5, "high": 10}}, "physical range"),
        ({"D_mm2_per_h": {"sd_log": -1.0}}, "must be > 0"),
        ({"i_T": {"dist": "beta", "a": 2.0, "bogus": 1.0}}, "unknown key"),
        ({"t_T_h": {"dist": "uniform", "low": 5.0, "high": 1.0}}, "low < high"),
    ],
)
def test_bad_prior_overrides_are_user_errors(override, match):
    with pytest.raises(UserError, match=match):
        build_priors(override, 1.0)


# --------------------------------------------------------------------------- data checks


def test_prepare_data_rules(tables):
    ic, st = tables
    d = prepare_data(ic, st)
    assert d.series == ("s1",) and d.unit == "kPa"
    # replicate sds are data (eq. L5), not known errors: the noise is always inferred
    assert d.infer_sigma_Ic
    assert not prepare_data(ic, st, sample_ic_sd=0.01).infer_sigma_Ic
    np.testing.assert_allclose(d.ic_se, ic.I_c_sd / np.sqrt(ic.n))
    np.testing.assert_array_equal(d.var_rows, np.flatnonzero(ic.n >= 2))
    assert d.latent_rows.size == 0
    np.testing.assert_allclose(d.floor, [0.0])
    np.testing.assert_allclose(prepare_data(ic, st, ic_sd_floor=0.01).floor, [0.01])
    np.testing.assert_allclose(prepare_data(ic, st, ic_sd_floor={"s1": 0.02}).floor, [0.02])
    import dataclasses

    # Strength samples with a drying time: their measured I_c is already in the I_c table
    # (replicate means of the same weighings), so by default it is not observed again.
    assert np.all(np.isfinite(st.t_h)) and np.all(np.isfinite(st.I_c))
    assert d.st_ic_rows.size == 0
    assert prepare_data(ic, st, sample_ic="all").st_ic_rows.size == len(st)
    no_ic = dataclasses.replace(ic, t_h=ic.t_h[:0], I_c=ic.I_c[:0], I_c_sd=ic.I_c_sd[:0],
                                n=ic.n[:0], series=ic.series[:0])
    assert prepare_data(no_ic, st).st_ic_rows.size == len(st)
    unknown_t = dataclasses.replace(st, t_h=np.where(np.arange(len(st)) < 3, np.nan, st.t_h))
    np.testing.assert_array_equal(prepare_data(ic, unknown_t).st_ic_rows, [0, 1, 2])
    with pytest.raises(UserError, match="sample_ic"):
        prepare_data(ic, st, sample_ic="some")

    bad = dataclasses.replace(st, sigma=-st.sigma)
    with pytest.raises(UserError, match="sigma values"):
        prepare_data(ic, bad)
    empty = dataclasses.replace(st, I_c=st.I_c[:0], sigma=st.sigma[:0], sigma_sd=st.sigma[:0],
                                t_h=st.t_h[:0], n=st.n[:0], series=st.series[:0])
    with pytest.raises(UserError, match="strength"):
        prepare_data(ic, empty)


# --------------------------------------------------------------------------- recovery


@pytest.fixture(scope="module")
def recovery(tables):
    from cembond_jax.calibration._calibrate import calibrate
    from cembond_jax.calibration._runner import RunConfig

    ic, st = tables
    run = RunConfig(chains=2, warmup=150, draws=150, seed=1, init_candidates=64, init_steps=150)
    # The synthetic I_c table and strength samples are independent samples: observe both.
    return calibrate(ic, st, metadata={"d_min_mm": 0.5, "d_max_mm": 0.7, "synthetic": True},
                     config={"model": {"sample_ic": "all"}}, run=run)


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_parameter_recovery(recovery):
    post = recovery.idata.posterior
    for name, key in (("i_T", "i_T"), ("D_mm2_per_h", "D"), ("t_T_h", "t_T"), ("k", "k"),
                      ("sigma_L_kPa", "sigma_L_kPa")):
        x = post[name].values.ravel()
        lo, hi = np.quantile(x, [0.001, 0.999])
        assert lo <= TRUTH[key] <= hi, (name, lo, hi)
    assert recovery.numbers["divergences"] == 0
    assert recovery.numbers["max_r_hat"] < 1.1


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_inference_data_contract(recovery):
    idata = recovery.idata
    for g in ("posterior", "sample_stats", "observed_data", "log_likelihood",
              "posterior_predictive", "constant_data"):
        assert g in idata.groups(), g
    post = idata.posterior
    assert post["D_mm2_per_h"].dims == ("chain", "draw", "series")
    assert list(post["D_mm2_per_h"].coords["series"].values) == ["s1"]
    assert set(idata.log_likelihood.data_vars) == {"Ic_obs", "Ic_var_obs", "samples_obs"}
    assert idata.log_likelihood["samples_obs"].dims == ("chain", "draw", "strength_obs")
    assert set(idata.posterior_predictive.data_vars) == {"Ic_obs", "Ic_var_obs",
                                                         "Ic_sample_obs", "sigma_obs"}
    assert idata.posterior["sigma_Ic"].dims == ("chain", "draw", "series")
    for name in ("clock_sd", "outlier_frac"):
        assert idata.posterior[name].dims == ("chain", "draw")
    p = idata.constant_data["outlier_prob"].values
    assert p.shape == (idata.observed_data["sigma_obs"].size,) and np.all((p >= 0) & (p <= 1))
    a = post.attrs
    assert a["R_mm"] == 12.5 and a["n_nodes"] == 32 and a["solver"] == "exact"
    assert json.loads(a["versions"])["numpyro"]
    assert a["synthetic"] == 1
    s = recovery.summary
    assert list(s.columns) == ["mean", "sd", "hdi_5%", "hdi_95%", "r_hat", "ess_bulk",
                               "ess_tail"]
    assert list(s.index[:4]) == ["i_T", "D_mm2_per_h[s1]", "t_T_h[s1]", "k"]


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_one_pass_loglik_matches_numpyro_log_likelihood(recovery):
    import jax
    from numpyro.infer import log_likelihood

    from cembond_jax.calibration._calibrate import _loglik_and_predictive
    from cembond_jax.calibration._model import calibration_model

    res = recovery.result
    flat = {k: v.reshape((-1,) + v.shape[2:])[:7] for k, v in res.samples.items()}
    kw = res.cfg.model_kwargs()
    ll, pp, out = _loglik_and_predictive(res.data, res.priors, kw, flat, jax.random.PRNGKey(0))
    ref = log_likelihood(calibration_model, flat, res.data, res.priors, **kw)
    assert set(ll) == {"Ic_obs", "Ic_var_obs", "samples_obs"}
    for name, v in ll.items():
        np.testing.assert_allclose(np.asarray(v), np.asarray(ref[name]), rtol=1e-10,
                                   err_msg=name)
    assert pp["Ic_obs"].shape == ll["Ic_obs"].shape
    assert pp["sigma_obs"].shape == ll["samples_obs"].shape
    assert out.shape == (res.data.st_sigma.size,)
    # replicates scatter around the data with the model's noise (not copies of the data)
    z = (np.asarray(pp["Ic_obs"]) - res.data.ic_obs) / res.data.ic_se
    assert 0.3 < np.std(z) < 3.0 and not np.allclose(z, 0)


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_summary_weighs_modes_by_mass(recovery):
    """Two chains in two 'modes' with weights 0.9 / 0.1: summary means follow the weights."""
    from cembond_jax.calibration._arviz import draw_weights, summary_frame

    idata = recovery.idata.copy()
    st = idata.sample_stats
    C, Dn = st["diverging"].shape
    w = np.ones((C, Dn))
    w[0], w[1] = 1.8, 0.2  # mean 1 per draw: chain 0 carries 90 % of the mass
    st["mode_weight"] = (("chain", "draw"), w)
    st["mode"] = (("chain", "draw"), np.repeat(np.arange(C)[:, None], Dn, axis=1))
    x = idata.posterior["k"].values
    want = 0.9 * x[0].mean() + 0.1 * x[1].mean()
    assert draw_weights(idata).sum() == pytest.approx(1.0)
    s = summary_frame(idata)
    assert s.loc["k", "mean"] == pytest.approx(want, rel=2e-3)
    assert s.loc["D_mm2_per_h[s1]", "mean"] == pytest.approx(
        0.9 * idata.posterior["D_mm2_per_h"].values[0].mean()
        + 0.1 * idata.posterior["D_mm2_per_h"].values[1].mean(), rel=2e-3)
    assert s.loc["k", "r_hat"] == pytest.approx(recovery.summary.loc["k", "r_hat"])


@pytest.mark.slow  # four diffrax compilations: 70 s quiet, over 200 s under load
def test_diffrax_solver_runs_the_same_pipeline(tables):
    """``--solver diffrax``: start search (vectorised diffrax, forward-mode gradients), NUTS
    (forward mode, sequential chain), outputs; a smoke test of the path, tiny chains."""
    from cembond_jax.calibration._calibrate import calibrate
    from cembond_jax.calibration._runner import RunConfig

    ic, st = tables
    # one clock node: the smoke test of the path needs no clock spread, and the spread's
    # nodes multiply the (slow) diffrax solves by five
    run = RunConfig(chains=1, warmup=15, draws=10, seed=2, init_candidates=8, init_steps=10,
                    solver="diffrax", n_nodes=8, clock_nodes=1)
    cal = calibrate(ic, st, metadata={"d_min_mm": 0.5, "d_max_mm": 0.7, "synthetic": True},
                    config={"model": {"sample_ic": "all"}}, run=run)
    post = cal.idata.posterior
    assert post.attrs["solver"] == "diffrax"
    assert cal.result.chain_method == "sequential"
    x = post["i_T"].values
    assert x.shape == (1, 10) and np.all(np.isfinite(x)) and np.all((x > 0) & (x < 1))
    assert np.isfinite(cal.idata.log_likelihood["samples_obs"].values).all()


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_prediction_bands(recovery):
    from cembond_jax.calibration._predict import draws_from_idata, sigma_vs_ic_band, time_bands

    post = draws_from_idata(recovery.idata)
    b = time_bands(post, np.linspace(0, 18, 20))
    for q in ("I_c", "sigma_ratio", "sigma_kPa", "r_T_mm"):
        x = b[q]
        assert x.shape == (7, 1, 20)
        assert np.all(x[3] <= x[1] + 1e-12) and np.all(x[1] <= x[0] + 1e-12)  # lo90<=lo50<=med
        assert np.all(x[0] <= x[2] + 1e-12) and np.all(x[2] <= x[4] + 1e-12)
    assert np.all(np.diff(b["I_c"][0, 0]) >= -1e-12)
    s = sigma_vs_ic_band(post, np.array([0.1, 0.5, 0.95]), n_draws=50)
    assert s["sigma_ratio"][0, 0, 0] == pytest.approx(1.0)  # below onset
    assert s["sigma_ratio"][0, 0, 2] > 2.0


@pytest.mark.slow  # the recovery calibration (~2 min on 2 cores): the CI budget
def test_bands_in_time_chunks_equal_one_pass(recovery, monkeypatch):
    """Memory stays bounded (issue 14): many times are banded in equal chunks, same bands."""
    from cembond_jax.calibration import _predict

    post = _predict.draws_from_idata(recovery.idata)
    t = np.linspace(0, 18, 7)
    whole, prof = _predict.time_bands(post, t), _predict.profile_bands(post, t[1:4])
    monkeypatch.setattr(_predict, "MAX_ELEMENTS", post.n * 4 * 3)  # chunks of 3 times
    parts = _predict.time_bands(post, t)
    for q in ("I_c", "sigma_ratio", "sigma_kPa", "r_T_mm"):
        np.testing.assert_allclose(parts[q], whole[q], rtol=1e-12, atol=1e-12)
    monkeypatch.setattr(_predict, "MAX_ELEMENTS", post.n * (post.n_nodes + 1) * 2)
    np.testing.assert_allclose(_predict.profile_bands(post, t[1:4])["i_c"], prof["i_c"],
                               rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_same_seed_same_draws(tables):
    from cembond_jax.calibration._model import prepare_data
    from cembond_jax.calibration._runner import RunConfig, run_nuts

    ic, st = tables
    data = prepare_data(ic, st)
    pri = build_priors(None, 1.0)
    cfg = RunConfig(chains=1, warmup=20, draws=10, seed=7, init_candidates=32, init_steps=20)
    a = run_nuts(data, pri, cfg).samples["k"]
    b = run_nuts(data, pri, cfg).samples["k"]
    np.testing.assert_array_equal(a, b)


def test_start_inverse_mass_is_the_reciprocal_curvature_in_numpyros_order():
    """On a potential of known curvature — independent Gaussians of sd 0.01, 0.5 and 3 over
    two sites (one of shape (2,)), plus a coordinate where U is concave — the first inverse
    mass is sd² per coordinate, in numpyro's order (sites sorted by name, each flattened),
    1 where the curvature is not positive; a batch smaller than the 2d + 1 points is
    filled in several calls, each padded to the scoring program's batch."""
    from cembond_jax.calibration._runner import start_inverse_mass

    sd = {"b_site": np.array([0.01, 3.0]), "a_site": np.array(0.5)}
    calls = []

    def score(u):  # what initial_values passes: a vectorised potential over a batch
        calls.append(u["a_site"].shape[0])
        quad = sum(0.5 * np.sum(((u[k] - 1.0) / sd[k]).reshape(len(u[k]), -1) ** 2, axis=1)
                   for k in sd)
        return quad - 0.5 * u["c_site"] ** 2 / 0.2**2  # concave along c_site

    start = {"b_site": np.array([1.2, 0.7]), "a_site": np.array(0.9), "c_site": np.array(0.3)}
    got = start_inverse_mass(score, start, batch=4)
    # (rounding: ~4e-16·|U|/h² = 8e-8, against the smallest curvature, 1/9)
    np.testing.assert_allclose(got, [0.5**2, 0.01**2, 3.0**2, 1.0], rtol=1e-5)
    assert calls == [4, 4, 4]  # 2·4 + 1 = 9 points in batches of 4, padded
    # a flat coordinate is capped at 100, a potential that fails there keeps 1
    sd["a_site"] = np.array(1e3)
    assert start_inverse_mass(score, start, batch=16)[0] == 100.0
    nan_at_a = lambda u: np.where(u["a_site"] != 0.9, np.nan, score(u))  # noqa: E731
    assert start_inverse_mass(nan_at_a, start, batch=16)[0] == 1.0


@pytest.mark.parametrize("dense", [False, True])
def test_start_inverse_mass_lands_in_numpyros_mass_matrix_site_by_site(dense):
    """The vector goes where numpyro 0.22 puts it: a model with a scalar site ``z_a`` and a
    (2,) site ``b`` (created in that order, not sorted) of known sds, its potential
    vectorised as the start search's scoring program is; numpyro's own initial state holds
    sd² per coordinate of each site (with ``dense_mass``, on the diagonal)."""
    import jax
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist
    from numpyro.infer import NUTS
    from numpyro.infer.util import potential_energy

    from cembond_jax.calibration._runner import start_inverse_mass

    def model():
        numpyro.sample("z_a", dist.Normal(0.0, 5.0))
        numpyro.sample("b", dist.Normal(0.0, jnp.array([0.3, 2.0])))

    score = jax.vmap(lambda u: potential_energy(model, (), {}, u))
    start = {"z_a": np.array(0.4), "b": np.array([0.1, -0.5])}
    inv = start_inverse_mass(score, start, batch=8)
    kernel = NUTS(model, inverse_mass_matrix=jnp.asarray(inv), dense_mass=dense)
    state = kernel.init(jax.random.PRNGKey(0), 10, init_params=start, model_args=(),
                        model_kwargs={})
    (sites, m), = state.adapt_state.inverse_mass_matrix.items()
    assert sites == ("b", "z_a")
    m = np.diag(np.asarray(m)) if dense else np.asarray(m)
    np.testing.assert_allclose(m, [0.3**2, 2.0**2, 5.0**2], rtol=1e-5)


# --------------------------------------------------------------------------- CLI


def _write_tables(tmp_path, tables):
    from cembond_jax.data import write_ic, write_strength

    ic, st = tables
    write_ic(ic, tmp_path / "ic.csv")
    write_strength(st, tmp_path / "strength.csv")
    return tmp_path / "ic.csv", tmp_path / "strength.csv"


@pytest.mark.slow  # a CLI calibration (~1 min): the CI budget (the session run covers the CLI)
def test_cli_round_trip(tmp_path, tables, capsys):
    icp, stp = _write_tables(tmp_path, tables)
    cfg = tmp_path / "c.toml"
    cfg.write_text("[sampler]\ninit_candidates = 32\ninit_steps = 50\n"
                   "[model]\nn_nodes = 12\nclock_nodes = 1\n"  # a small compile (CI budget)
                   "[priors.k]\nmedian = 15.0\n")
    out = tmp_path / "run"
    rc = main(["calibrate", "--ic", str(icp), "--strength", str(stp), "--config", str(cfg),
               "--chains", "1", "--warmup", "60", "--draws", "40", "--seed", "2",
               "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err.splitlines()
    assert all(ln.startswith(("warning: ", "wrote ")) for ln in err), err  # one-line messages
    for f in ("posterior.nc", "summary.csv", "diagnostics.txt", "trace.png", "pair.png",
              "fit_Ic.png", "fit_sigma.png", "prior_predictive.png", "run.json"):
        assert (out / f).is_file(), f
    marker = json.loads((out / ".cembond-output.json").read_text())
    assert marker["command"] == "calibrate" and "posterior.nc" in marker["files"]
    run = json.loads((out / "run.json").read_text(), parse_constant=pytest.fail)  # strict
    import hashlib

    assert run["input_checksums"][str(icp)] == hashlib.sha256(icp.read_bytes()).hexdigest()
    assert isinstance(run["data_warnings"], list)
    head = (out / "summary.csv").read_text().splitlines()[0]
    assert head == "parameter,mean,sd,hdi_5%,hdi_95%,r_hat,ess_bulk,ess_tail"
    assert "divergences:" in (out / "diagnostics.txt").read_text()
    groups = from_netcdf(out / "posterior.nc").groups()  # no --save-predictive: lighter file
    assert "posterior" in groups and "log_likelihood" not in groups
    pred = tmp_path / "pred.csv"
    rc = main(["predict", "--posterior", str(out / "posterior.nc"), "--times", "0:18:25",
               "--profile-times", "5,10", "--out", str(pred)])
    assert rc == 0
    lines = pred.read_text().splitlines()
    assert lines[0] == "series,t_h,quantity,median,lo50,hi50,lo90,hi90,lo95,hi95"
    assert len(lines) == 1 + 4 * 25
    assert (tmp_path / "pred_sigma_vs_Ic.csv").is_file()
    assert (tmp_path / "pred_profiles.csv").is_file()
    assert (tmp_path / "pred_bands.png").is_file()


def test_cli_rejects_bad_config_and_data(tmp_path, tables, capsys):
    icp, stp = _write_tables(tmp_path, tables)
    out = tmp_path / "run"
    bad_cfg = tmp_path / "bad.toml"
    bad_cfg.write_text("[sampler]\nchains = 'four'\n")
    rc = main(["calibrate", "--ic", str(icp), "--strength", str(stp), "--config", str(bad_cfg),
               "--out", str(out)])
    assert rc == 2 and not out.exists()
    assert capsys.readouterr().err.startswith("error: ")
    bad_cfg.write_text("[priors.k]\ndist = 'uniform'\nlow = 0.0\nhigh = 5.0\n")
    rc = main(["calibrate", "--ic", str(icp), "--strength", str(stp), "--config", str(bad_cfg),
               "--out", str(out)])
    assert rc == 2 and not out.exists()
    text = stp.read_text().splitlines()
    i = next(j for j, ln in enumerate(text) if ln and not ln.startswith("#") and j > 0
             and ln[0].isdigit())
    cells = text[i].split(",")
    cells[1] = "-3"
    text[i] = ",".join(cells)
    stp.write_text("\n".join(text) + "\n")
    rc = main(["calibrate", "--ic", str(icp), "--strength", str(stp), "--out", str(out)])
    assert rc == 2 and not out.exists()
    assert capsys.readouterr().err.startswith("error: ")
    rc = main(["calibrate", "--ic", str(icp), "--campaign", str(tmp_path), "--out", str(out)])
    assert rc == 2 and not out.exists()
    rc = main(["predict", "--posterior", str(tmp_path / "missing.nc"), "--out",
               str(tmp_path / "p.csv")])
    assert rc == 2 and not (tmp_path / "p.csv").exists()
