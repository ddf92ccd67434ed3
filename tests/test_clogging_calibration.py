"""Pore clogging (docs/model.md eq. K11) in calibrate, predict, compare and design (issue 10
item 4): ``--diffusion clogging``, the shared sites ``i_max`` and ``m``.

Default: the error paths, the run settings and design's refusal (nothing compiled). Slow
(each compiles diffrax): the model's log density and its gradient at ``m = 0`` against the
constant-D model's, the one-draw band against ``simulate``, and one tiny end-to-end run
(calibrate → predict → compare → design's refusal).
"""

import json

import numpy as np
import pytest

import cembond_jax as cj
from cembond_jax import UserError
from cembond_jax.calibration._synthetic import synthetic_tables
from cembond_jax.cli import main

N = 16
TRUTH = dict(i_T=0.9, D=17.0, t_T=9.0, k=20.0, sigma_L_kPa=1.0)
TINY = ("[sampler]\ninit_candidates = 16\ninit_steps = 20\n"
        "[model]\nsample_ic = \"all\"\nclock_nodes = 1\nn_nodes = 16\n")


def _hand_tables():
    """A few hand-written rows of one series (no simulation, nothing to compile), one
    strength sample without a drying time (a latent ``I_c_true``: the curve grid's path)."""
    from cembond_jax.data import IcTable, StrengthTable

    t = np.array([1.0, 3.0, 6.0, 9.0, 12.0, 18.0])
    ic = IcTable(t, np.array([0.1, 0.3, 0.55, 0.72, 0.83, 0.94]), np.full(6, 0.01),
                 np.full(6, 3.0), np.full(6, "s1"))
    st = StrengthTable(np.array([0.3, 0.72, 0.83, 0.94, 0.9]),
                       np.array([1.0, 1.5, 5.0, 12.0, 9.0]), "kPa", np.full(5, np.nan),
                       np.array([3.0, 9.0, 12.0, 18.0, np.nan]), np.ones(5), np.full(5, "s1"))
    return ic, st


@pytest.fixture(scope="module")
def tables():
    return _hand_tables()


def _write_inputs(folder, tables, config=TINY):
    from cembond_jax.data import write_ic, write_strength

    folder.mkdir(parents=True, exist_ok=True)
    ic, st = tables
    write_ic(ic, folder / "ic.csv")
    write_strength(st, folder / "strength.csv")
    cfg = folder / "c.toml"
    cfg.write_text(config)
    return ["--ic", str(folder / "ic.csv"), "--strength", str(folder / "strength.csv"),
            "--config", str(cfg)]


@pytest.mark.slow  # two forward-mode compiles, one of diffrax with its sensitivities: 204 s
# (dirichlet) on the 2 shared cores (load 6-9); the error paths below stay default
@pytest.mark.parametrize("surface", ["dirichlet", "flux"])
def test_log_density_at_m0_is_the_constant_model_plus_the_new_priors(tables, surface):
    """At ``m = 0`` eq. K11 is eq. K1: the clogging model's log density (diffrax, eq. M8) is
    the constant-D model's (exact path, E1) plus the priors of ``i_max`` and ``m``, and so
    is its gradient (forward mode, as NUTS runs it; ``clock_sd`` moves the output times of
    the solve, eq. L1, so their tangent is checked too); under either surface law (the flux
    law: ``RobinClosure`` against the exact Robin propagator, E3–E4)."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer.util import log_density

    from cembond_jax.calibration import build_priors
    from cembond_jax.calibration._model import SURFACE_SITES, calibration_model, prepare_data
    from cembond_jax.calibration._priors import numpyro_dist

    data = prepare_data(*tables, sample_ic="all")
    assert data.latent_rows.size == 1
    const = build_priors(None, 1.0, surface)
    clog = build_priors(None, 1.0, surface, diffusion="clogging")
    assert [k for k in clog if k not in const] == ["i_max", "m"]
    base = dict(clock_nodes=3, outliers=False, n_nodes=N, surface=surface)
    tight = dict(base, solver="diffrax", diffusion="clogging",
                 solver_opts=dict(rtol=1e-11, atol=1e-14))
    p = {"i_T": TRUTH["i_T"], "D_mm2_per_h": jnp.array([TRUTH["D"]]),
         SURFACE_SITES[surface]: jnp.array([TRUTH["t_T"] if surface == "dirichlet" else 2.0]),
         "k": TRUTH["k"],
         "sigma_L_kPa": TRUTH["sigma_L_kPa"], "sigma_Ic": jnp.array([0.01]), "sigma_log": 0.1,
         "clock_sd": 0.1, "I_c_true": jnp.array([0.9])}
    p = {k: jnp.asarray(v, dtype=float) for k, v in p.items()}

    def value_and_jacfwd(priors, kw):
        f = lambda q: log_density(calibration_model, (data, priors), kw, q)[0]  # noqa: E731
        return jax.jit(lambda q: (f(q), jax.jacfwd(f)(q)))

    a, ga = value_and_jacfwd(const, base)(p)
    b, gb = value_and_jacfwd(clog, tight)({**p, "i_max": jnp.asarray(1.7), "m": jnp.asarray(0.0)})
    extra = numpyro_dist(clog["i_max"]).log_prob(1.7) + numpyro_dist(clog["m"]).log_prob(0.0)
    # the flux law's onset index (K10) comes from diffrax's dense output: σ/σ_L agrees with
    # the exact path to ~1e-6 there (test_clogging.py), which the strength records amplify
    tol = 1e-8 if surface == "dirichlet" else 2e-5
    assert np.isfinite(float(a)) and abs(float(b) - float(a) - float(extra)) <= tol
    for k in p:
        np.testing.assert_allclose(gb[k], ga[k], rtol=1e-6 if surface == "dirichlet" else 1e-4,
                                   atol=1e-6 if surface == "dirichlet" else 1e-4, err_msg=k)
    assert abs(float(ga["clock_sd"])) > 1.0  # the times' tangent is not vacuous
    assert np.isfinite(float(gb["m"])) and float(gb["i_max"]) == pytest.approx(
        float(jax.grad(numpyro_dist(clog["i_max"]).log_prob)(1.7)), abs=1e-6)  # m = 0: none


@pytest.mark.parametrize("extra, config, match", [
    (["--diffusion", "clogging", "--solver", "exact"], "", "no exact solution"),
    ([], "[model]\ndiffusion = \"clogging\"\nsolver = \"exact\"\n", "no exact solution"),
    (["--diffusion", "sticky"], "", "--diffusion must be one of constant, clogging"),
    ([], "[model]\ndiffusion = \"sticky\"\n", "diffusion must be one of constant, clogging"),
    (["--diffusion", "clogging", "--chain-method", "parallel"], "", "'parallel' does not work"),
    ([], "[priors.m]\nsd = 1.0\n", "priors.m] is for diffusion clogging"),
    (["--diffusion", "clogging"], "[priors.i_max]\nlow = 0.5\n", "leave the physical range"),
    (["--diffusion", "clogging", "--hierarchy", "conditions"], "", "not built into the "
     "conditions hierarchy"),
])
def test_diffusion_errors_are_one_line(tmp_path, tables, capsys, extra, config, match):
    out = tmp_path / "run"
    rc = main(["calibrate", *_write_inputs(tmp_path, tables, config), *extra,
               "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not out.exists()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err


def test_clogging_picks_diffrax_and_records_its_sites():
    from cembond_jax.calibration import RunConfig
    from cembond_jax.calibration._calibrate import run_config
    from cembond_jax.calibration._model import prepare_data
    from cembond_jax.calibration._runner import _latent_sites

    assert RunConfig().diffusion == "constant" and "diffusion" not in RunConfig().model_kwargs()
    rc = run_config({"model": {"diffusion": "clogging"}})
    assert rc.solver == "diffrax" and run_config({}, diffusion="clogging").solver == "diffrax"
    kw = rc.model_kwargs()
    assert kw["diffusion"] == "clogging" and "adjoint" not in kw["solver_opts"]  # eq. M9
    data = prepare_data(*_hand_tables())
    assert _latent_sites(data, rc)[:6] == ["i_T", "D_mm2_per_h", "t_T_h", "k", "i_max", "m"]
    with pytest.raises(UserError, match="no exact solution"):
        RunConfig(diffusion="clogging")  # the library's default solver is exact


def _clogging_posterior(law="field"):
    from cembond_jax.calibration import Posterior, RunSettings

    params = cj.Params(np.array([0.92]), np.array([[20.0, 9.0]]), np.array([[7.0, 12.0]]),
                       np.array([6.0]), 12.5)
    settings = RunSettings(series=("a", "b"), R_mm=12.5, n_nodes=N, law=law,
                           diffusion="clogging")
    return Posterior(params, np.array([1.7]), None, settings, {},
                     diffusion_draws={"i_max": np.array([1.6]), "m": np.array([2.0])})


def test_design_refuses_a_clogging_posterior():
    from cembond_jax.design._eig import eig_model
    from cembond_jax.design._posterior import select_draws

    post = _clogging_posterior()
    with pytest.raises(UserError, match="diffusion 'clogging'.*not built yet"):
        select_draws(post, n_draws=1)
    with pytest.raises(UserError, match="diffusion 'clogging'"):
        eig_model(post, n_draws=1)


@pytest.mark.slow  # three diffrax compiles (bands, profiles, the reference): ~1 min here
def test_one_draw_band_is_simulate_under_pore_clogging():
    """The predictive band of a one-draw clogging posterior is ``simulate`` with the same
    law (diffrax, eq. M8), each series, the curves and a profile."""
    from cembond_jax.calibration import profile_bands, time_bands
    from cembond_jax.kinetics import CloggingDiffusion

    post = _clogging_posterior()
    t = np.linspace(0.0, 18.0, 7)
    bands, prof = time_bands(post, t), profile_bands(post, [6.0])
    law = CloggingDiffusion(1.6, 2.0)
    for s in range(2):
        p = cj.Params(0.92, post.D[0, s], post.t_T[0, s], 6.0, 12.5)
        sim = cj.simulate(p, t, n_nodes=N, solver="diffrax", diffusion=law)
        want = {"I_c": sim.I_c, "sigma_ratio": sim.sigma_ratio, "r_T_mm": sim.r_T,
                "sigma_kPa": 1.7 * sim.sigma_ratio}
        for q, v in want.items():
            np.testing.assert_allclose(bands[q][:, s], np.broadcast_to(v, (7, t.size)),
                                       rtol=1e-10, atol=1e-12, err_msg=q)
        sim = cj.simulate(p, [6.0], n_nodes=N, solver="diffrax", diffusion=law)
        np.testing.assert_allclose(prof["i_c"][3, s], sim.field, rtol=1e-10, atol=1e-12)
    # and the law is threaded: constant D gives another curve
    const = cj.simulate(cj.Params(0.92, 20.0, 7.0, 6.0, 12.5), t, n_nodes=N)
    assert np.max(np.abs(bands["I_c"][0, 0] - np.asarray(const.I_c))) > 0.01


@pytest.mark.slow  # two tiny calibrations (one on diffrax), predict, compare: minutes here
def test_clogging_run_end_to_end(tmp_path, capsys):
    """A tiny ``--diffusion clogging`` calibration records its law (run.json, posterior.nc),
    the one reader reads it back, predict draws its bands with it and compare scores it
    against a constant-D run of the same data."""
    from cembond_jax.calibration import read_posterior
    from cembond_jax.calibration._arviz import from_netcdf

    inputs = _write_inputs(tmp_path, synthetic_tables(seed=3, n_nodes=N))
    tiny = ["--chains", "1", "--warmup", "20", "--draws", "20", "--seed", "1", "--no-figures"]
    clog, const = tmp_path / "clog", tmp_path / "const"
    assert main(["calibrate", *inputs, *tiny, "--diffusion", "clogging", "--out",
                 str(clog)]) == 0
    assert main(["calibrate", *inputs, *tiny, "--out", str(const)]) == 0
    run = json.loads((clog / "run.json").read_text())
    assert run["diffusion"] == "clogging" and run["run_config"]["diffusion"] == "clogging"
    assert run["solver"] == "diffrax" and {"i_max", "m"} <= set(run["priors"])
    idata = from_netcdf(clog / "posterior.nc")
    assert idata.posterior.attrs["diffusion"] == "clogging"
    post = read_posterior(clog / "posterior.nc")
    assert post.settings.diffusion == "clogging" and post.diffusion_draws["i_max"].shape == (20,)
    assert np.all(post.diffusion_draws["i_max"] > 1) and np.all(post.diffusion_draws["m"] >= 0)
    assert read_posterior(const / "posterior.nc").settings.diffusion == "constant"

    pred = tmp_path / "pred.csv"
    assert main(["predict", "--posterior", str(clog / "posterior.nc"), "--times", "0:18:7",
                 "--no-figures", "--out", str(pred)]) == 0
    text = pred.read_text()
    assert len(text.splitlines()) == 1 + 4 * 7 and "nan" not in text

    cmp = tmp_path / "cmp.csv"
    capsys.readouterr()
    assert main(["compare", str(clog), str(const), "--kfold", "never", "--no-figures",
                 "--names", "clogging,constant", "--out", str(cmp)]) == 0
    rows = cmp.read_text().splitlines()
    assert rows[0].startswith("name,elpd") and len(rows) == 3
    assert {r.split(",")[0] for r in rows[1:]} == {"clogging", "constant"}
    assert all(np.isfinite(float(r.split(",")[1])) for r in rows[1:])

    capsys.readouterr()
    rc = main(["design", "--posterior", str(clog / "posterior.nc"), "--objective", "min-time",
               "--target-ratio", "5", "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "not built yet" in err[0], err
