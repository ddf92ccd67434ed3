"""The flux (Robin) surface law in calibrate, predict and design (issue 10 item 4).

One tiny CLI calibration with ``--surface flux`` on a synthetic campaign generated with the
flux law (compiled once for the module; its tests are ``slow``: about 70–90 s on two
shared cores); the model's log density, the error paths and the defaults are checked
without sampling.
"""

import json

import numpy as np
import pytest

from cembond_jax import Params, UserError, simulate
from cembond_jax.calibration._synthetic import synthetic_tables
from cembond_jax.cli import main
from cembond_jax.kinetics import FluxSurface

TRUTH = dict(i_T=0.9, D=17.0, h=2.0, k=20.0, sigma_L_kPa=1.0)  # onset t_T ≈ 8.9 h


@pytest.fixture(scope="module")
def flux_tables():
    return synthetic_tables(i_T=TRUTH["i_T"], D=TRUTH["D"], h=TRUTH["h"], k=TRUTH["k"],
                            sigma_L_kPa=TRUTH["sigma_L_kPa"], seed=3)


def _write_inputs(folder, tables, config=""):
    from cembond_jax.data import write_ic, write_strength

    folder.mkdir(parents=True, exist_ok=True)
    ic, st = tables
    write_ic(ic, folder / "ic.csv")
    write_strength(st, folder / "strength.csv")
    cfg = folder / "c.toml"
    cfg.write_text("[sampler]\ninit_candidates = 16\ninit_steps = 100\n"
                   "[model]\nsample_ic = \"all\"\n" + config)
    return ["--ic", str(folder / "ic.csv"), "--strength", str(folder / "strength.csv"),
            "--config", str(cfg)]


@pytest.fixture(scope="module")
def flux_run(tmp_path_factory, flux_tables):
    base = tmp_path_factory.mktemp("flux_run")
    out = base / "run"
    # one chain, no clock spread (clock_nodes = 1): the surface law is what is tested here
    rc = main(["calibrate", *_write_inputs(base, flux_tables, "clock_nodes = 1\n"),
               "--surface", "flux", "--chains", "1", "--warmup", "150", "--draws", "100",
               "--seed", "1", "--no-figures", "--out", str(out)])
    assert rc == 0
    return out


@pytest.mark.slow
def test_flux_calibration_recovers_h(flux_run):
    from cembond_jax.calibration import read_posterior

    post = read_posterior(flux_run / "posterior.nc")
    h = post.h[:, 0]
    lo, hi = np.quantile(h, [0.0005, 0.9995])
    assert lo < TRUTH["h"] < hi, (lo, hi)
    assert hi / lo < 3.0  # the data pin h, not just its prior (90 % in 0.4 – 10 mm/h)
    lo, hi = np.quantile(post.D[:, 0], [0.0005, 0.9995])
    assert lo < TRUTH["D"] < hi, (lo, hi)


@pytest.mark.slow
def test_flux_run_records_its_surface(flux_run):
    from cembond_jax.calibration import read_posterior
    from cembond_jax.calibration._arviz import from_netcdf

    run = json.loads((flux_run / "run.json").read_text())
    assert run["surface"] == "flux" and run["run_config"]["surface"] == "flux"
    assert run["priors"]["h_mm_per_h"]["dist"] == "lognormal" and "t_T_h" not in run["priors"]
    idata = from_netcdf(flux_run / "posterior.nc")
    assert idata.posterior.attrs["surface"] == "flux"
    assert "t_T_h" not in idata.posterior and idata.posterior["h_mm_per_h"].dims[-1] == "series"
    post = read_posterior(flux_run / "posterior.nc")
    assert post.settings.surface == "flux" and post.params.t_T is None
    assert post.h.shape == (post.n, 1)
    rows = [ln.split(",")[0] for ln in (flux_run / "summary.csv").read_text().splitlines()]
    assert "h_mm_per_h[s1]" in rows and not any(r.startswith("t_T_h") for r in rows)
    assert "h_mm_per_h" in (flux_run / "report.html").read_text()  # the report reads it too


@pytest.mark.slow
def test_predict_on_a_flux_posterior_reproduces_the_curve(flux_run, tmp_path):
    from cembond_jax.calibration import read_posterior, time_bands

    post = read_posterior(flux_run / "posterior.nc")
    t = np.linspace(0.0, 18.0, 7)
    for i in (0, post.n - 1):
        one = post.take([i])
        bands = time_bands(one, t)
        p = Params(i_T=float(one.i_T[0]), D=float(one.D[0, 0]), k=float(one.k[0]),
                   R=one.R_mm)
        sim = simulate(p, t, n_nodes=one.n_nodes, smoothing=one.smoothing,
                       surface=FluxSurface(float(one.h[0, 0])))
        for q, ref in (("I_c", sim.I_c), ("sigma_ratio", sim.sigma_ratio), ("r_T_mm", sim.r_T)):
            np.testing.assert_allclose(bands[q][:, 0], np.broadcast_to(ref, (7, t.size)),
                                       rtol=1e-10, atol=1e-12, err_msg=q)
    pred = tmp_path / "pred.csv"
    rc = main(["predict", "--posterior", str(flux_run / "posterior.nc"), "--times", "0:18:10",
               "--profile-times", "6", "--no-figures", "--out", str(pred)])
    assert rc == 0
    lines = pred.read_text().splitlines()
    assert len(lines) == 1 + 4 * 10 and "nan" not in pred.read_text()
    assert (tmp_path / "pred_profiles.csv").is_file()


@pytest.mark.slow
def test_design_on_a_flux_posterior(flux_run, tmp_path, capsys):
    """Design takes the calibrated flux posterior (eqs. D9, SC4, E5; docs/design.md §11)."""
    from cembond_jax.design import load_posterior

    d = load_posterior(flux_run / "posterior.nc", n_draws=8)
    assert d.surface == "flux" and d.params.t_T is None and d.h.shape == (8,)
    out = tmp_path / "d.json"
    rc = main(["design", "--posterior", str(flux_run / "posterior.nc"), "--objective",
               "min-time", "--target-ratio", "5", "--draws", "8", "--iters", "20",
               "--figure", "none", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert res["settings"]["surface"] == "flux" and np.isfinite(res["report"]["value"])


@pytest.mark.slow
def test_compare_recomputes_a_flux_run(flux_run):
    """``cembond compare``'s recompute (the run saved no log-likelihood) evaluates the run's
    surface law: its priors and its site, finite for every unit and draw."""
    from cembond_jax.calibration._compare import pointwise_loglik, read_run_folder, run_model

    data, priors, kw, run = run_model(read_run_folder(flux_run))
    assert run.surface == "flux" and kw["surface"] == "flux"
    assert "h_mm_per_h" in priors and "t_T_h" not in priors
    pw = pointwise_loglik(flux_run, recompute=True)
    assert pw.source == "recomputed" and pw.values.shape == (1, 100, len(pw.series))
    assert np.all(np.isfinite(pw.values))


def test_flux_model_log_density_peaks_near_the_true_h(flux_tables):
    """``calibration_model(surface="flux")`` samples ``h_mm_per_h`` (not ``t_T_h``) and its
    log density on the flux-law data is highest near the generating h, with a finite
    gradient (no sampling)."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer.util import log_density

    from cembond_jax.calibration import build_priors
    from cembond_jax.calibration._model import calibration_model, prepare_data

    data = prepare_data(*flux_tables, sample_ic="all")
    pri = build_priors(None, 1.0, "flux")
    kw = dict(surface="flux", clock_nodes=1, outliers=False)

    def lp(h):
        p = {"i_T": TRUTH["i_T"], "D_mm2_per_h": jnp.array([TRUTH["D"]]),
             "h_mm_per_h": jnp.reshape(h, (1,)), "k": TRUTH["k"],
             "sigma_L_kPa": TRUTH["sigma_L_kPa"], "sigma_Ic": jnp.array([0.01]),
             "sigma_log": 0.1}
        val, trace = log_density(calibration_model, (data, pri), kw, p)
        assert "h_mm_per_h" in trace and "t_T_h" not in trace
        return val

    f = jax.jit(jax.value_and_grad(lp))
    vals = {h: f(jnp.asarray(h)) for h in (0.5, 1.0, TRUTH["h"], 4.0, 8.0)}
    best = vals[TRUTH["h"]][0]
    assert np.isfinite(best) and np.isfinite(vals[TRUTH["h"]][1])
    for h, (v, _) in vals.items():
        if h != TRUTH["h"]:
            assert v < best - 5.0, (h, float(v), float(best))


@pytest.mark.parametrize("extra, config, match", [
    (["--surface", "flux"], "[priors.t_T_h]\nmedian = 6.0\n", "priors.t_T_h] is for surface"),
    (["--surface", "robin"], "", "--surface must be one of dirichlet, flux"),
    ([], "surface = \"robin\"\n", "surface must be one of dirichlet, flux"),
    ([], "[priors.h_mm_per_h]\nmedian = 3.0\n", "priors.h_mm_per_h] is for surface flux"),
])
def test_surface_errors_are_one_line(tmp_path, flux_tables, capsys, extra, config, match):
    out = tmp_path / "run"
    rc = main(["calibrate", *_write_inputs(tmp_path, flux_tables, config), *extra,
               "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not out.exists()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err


def test_dirichlet_defaults_are_unchanged():
    from cembond_jax.calibration import RunConfig, build_priors, default_priors
    from cembond_jax.calibration._model import prepare_data
    from cembond_jax.calibration._runner import _latent_sites

    assert RunConfig().surface == "dirichlet"
    table = default_priors(1.0)
    assert list(table)[:4] == ["i_T", "D_mm2_per_h", "t_T_h", "k"]
    assert "h_mm_per_h" not in table
    assert table["t_T_h"].to_dict() == {"dist": "lognormal", "median": 5.0, "sd_log": 1.0,
                                        "low": 0.1, "high": 100.0}
    flux = build_priors(None, 1.0, "flux")
    assert [k for k in flux if k not in table] == ["h_mm_per_h"] and "t_T_h" not in flux
    ic, st = synthetic_tables(seed=0)
    data = prepare_data(ic, st)
    assert _latent_sites(data)[:4] == ["i_T", "D_mm2_per_h", "t_T_h", "k"]
    assert _latent_sites(data, RunConfig(surface="flux"))[2] == "h_mm_per_h"
    with pytest.raises(UserError, match="surface must be one of dirichlet, flux"):
        RunConfig(surface="Flux")


def test_h_prior_reaches_the_campaign_onsets():
    """The prior's note: onsets of 4 – 15 h lie inside its 90 % range of h, for D 3.6 – 36
    mm²/h, R = 12.5 mm, i_T = 0.9 (eq. K10)."""
    import jax

    from cembond_jax.calibration import default_priors

    a = default_priors(1.0, "flux")["h_mm_per_h"].args
    h5, h95 = (a["median"] * np.exp(z * a["sd_log"]) for z in (-1.645, 1.645))
    onset = jax.jit(jax.vmap(lambda D, h: simulate(
        Params(i_T=0.9, D=D), [1.0], n_nodes=32, surface=FluxSurface(h)).t_onset))
    t = np.asarray(onset(np.array([3.6, 36.0, 3.6, 36.0]), np.array([h5, h5, h95, h95])))
    assert np.all(t[:2] > 15.0) and np.all(t[2:] < 4.0), t


def test_flux_curve_grid_spans_the_rise():
    """curve_grid's flux time R/h + R²/(j₁²D) starts before the rise and ends at I_c ≈ 1
    across the prior's bounds of h and D."""
    import jax
    import jax.numpy as jnp

    from cembond_jax.calibration._model import curve_grid, forward

    D = jnp.array([0.36, 3.6, 36.0, 360.0, 17.0, 0.36])
    h = jnp.array([0.05, 50.0, 0.05, 50.0, 2.0, 50.0])
    tg = curve_grid(0.9, D, h, 12.5, "flux")
    I = jax.jit(jax.vmap(lambda t, Ds, hs: forward(
        0.9, Ds[None], hs[None], 20.0, t, R_mm=12.5, n_nodes=32, smoothing=0.002,
        solver="exact", surface="flux")[0][0]))(tg, D, h)
    assert np.all(I[:, 0] < 0.05) and np.all(I[:, -1] > 0.999), I[:, [0, -1]]
