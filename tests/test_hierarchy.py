"""The conditions hierarchy (docs/calibration.md §10, eqs. H1–H4), the per-series conditions
of a campaign (docs/data.md §4) and the vapour-transport law of D (eq. D8).

The bundled conditions campaign is SYNTHETIC (its README): the generator's true map is in
its ``[generator]`` table.
"""

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from cembond_jax import Params, UserError, simulate
from cembond_jax.calibration._hierarchy import (
    map_kinetics,
    new_series_posterior,
    parse_condition,
)
from cembond_jax.calibration._priors import numpyro_dist
from cembond_jax.data import (
    DataError,
    conditions_campaign_path,
    read_campaign,
    read_metadata,
    series_conditions,
)
from cembond_jax.physics import DryingMap, vapour_transport_ratio

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

# --------------------------------------------------------------------------- eq. D8


def test_vapour_transport_law_against_tabulated_saturation_pressures():
    """D_v p_sat/T relative to 20 °C with p_sat from the IAPWS-95 table (not eq. D1):
    2339.3, 4246.9 and 7384.9 Pa at 20, 30 and 40 °C; the issue's ×1.9 and ×3.3."""
    p_tab = {20.0: 2339.3, 30.0: 4246.9, 40.0: 7384.9}

    def expected(T):
        Tk, Tr = T + 273.15, 293.15
        return (Tk / Tr) ** 1.81 * p_tab[T] / p_tab[20.0] * Tr / Tk

    for T, issue in ((30.0, 1.9), (40.0, 3.3)):
        got = float(vapour_transport_ratio(T))
        assert got == pytest.approx(expected(T), rel=2e-3)
        assert round(got, 1) == issue
    dm = DryingMap(d_law="vapour_pressure")
    assert float(dm.diffusion_factor(40.0, 0.2, 3.0)) == float(vapour_transport_ratio(40.0))
    assert float(vapour_transport_ratio(20.0)) == 1.0


# --------------------------------------------------------------------------- campaign


def _campaign(tmp_path, top: str, series: str):
    src = read_metadata(conditions_campaign_path())[1]
    d = tmp_path / "camp"
    d.mkdir(exist_ok=True)
    (d / "samples.csv").write_bytes(src["samples"].read_bytes())
    (d / "campaign.toml").write_text(
        f'name = "t"\nsynthetic = true\n{top}\n[files]\nsamples = "samples.csv"\n{series}\n')
    return d


def test_series_conditions_read_and_default(tmp_path):
    d = _campaign(tmp_path, 'T_C = 25.0\nRH = 0.40\nmaterial = "glass beads"\nw_L = 0.05',
                  '[series.a]\nT_C = 30.0\nRH_pct = 50\nflow = 2.0\nw_L = 0.07\n'
                  '[series.b]\nmaterial = "sand"\nR_mm = 10.0')
    meta, _ = read_metadata(d)
    c = series_conditions(meta)
    assert c["a"] == {"T_C": 30.0, "RH": 0.5, "flow": 2.0, "R_mm": 12.5, "height_mm": 17.0,
                      "w_L": 0.07, "material": "glass beads"}
    assert c["b"] == {"T_C": 25.0, "RH": 0.4, "flow": 1.0, "R_mm": 10.0, "height_mm": 17.0,
                      "w_L": 0.05, "material": "sand"}
    # a list of w_L at the campaign level gives no per-series default
    assert series_conditions({"w_L": [0.03, 0.05]}, ["x"])["x"]["w_L"] is None
    camp = read_campaign(conditions_campaign_path())
    cond = camp.conditions
    assert len(cond) == 24 and cond["sand-T35-RH30-w7"]["T_C"] == 35.0
    assert cond["sand-T35-RH30-w7"]["material"] == "Ventoux sand"
    assert cond["sand-T35-RH30-w7"]["RH"] == 0.3 and cond["sand-T35-RH30-w7"]["w_L"] == 0.07


@pytest.mark.parametrize("series, match", [
    ("[series.a]\nRH = 1.5", r"\[series.a\] key RH must be a fraction in \[0, 1\]"),
    ("[series.a]\nflow = 0", r"\[series.a\] key flow must be an air-flow factor"),
    ("[series.a]\nT_C = \"hot\"", r"\[series.a\] key T_C must be a temperature"),
    ("[series.a]\nRH = 0.3\nRH_pct = 30", r"\[series.a\] give RH .* or RH_pct, not both"),
    ("[series.a]\nwind = 2", r"\[series.a\] unknown key 'wind'"),
])
def test_series_conditions_validated(tmp_path, series, match):
    d = _campaign(tmp_path, "", series)
    with pytest.raises(DataError, match=match):
        read_metadata(d)


# --------------------------------------------------------------------------- the model

SUBSET = ("glass-T20-RH30-w5", "glass-T35-RH55-w3", "sand-T20-RH55-w7", "sand-T35-RH30-w5")


def _generator():
    text = (conditions_campaign_path() / "campaign.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)["generator"]


def _truth(data):
    """The generator's values of every sampled site of the hierarchical model."""
    g = _generator()
    mats = data.conditions.materials
    by = dict(zip(g["materials"], range(len(g["materials"])), strict=True))
    per = g["series"]
    S = len(data.series)
    return {
        "i_T": g["i_T"], "k": g["k"], "sigma_L_kPa": g["sigma_L_kPa"],
        "D0_mm2_per_h": np.array([g["D0_mm2_per_h"][by[m]] for m in mats]),
        "t_T0_h": np.array([g["t_T0_h"][by[m]] for m in mats]),
        "gamma": g["gamma"], "water_exp": g["water_exp"], "sd_log_D": g["sd_log_D"],
        "sd_log_tT": g["sd_log_tT"],
        "z_D": np.array([per[s]["z_D"] for s in data.series]),
        "z_tT": np.array([per[s]["z_tT"] for s in data.series]),
        "sigma_Ic": np.full(S, 0.005), "sigma_log": g["load_log_sd"], "outlier_frac": 0.02,
    }


@pytest.fixture(scope="module")
def subset():
    """Model data of four series of the conditions campaign, hierarchy "conditions"."""
    from cembond_jax.calibration._calibrate import model_inputs
    from cembond_jax.calibration._cli import _campaign_inputs

    ic, st, meta = _campaign_inputs(conditions_campaign_path())
    keep = np.isin(st.series, SUBSET)
    st = dataclasses.replace(st, **{f: getattr(st, f)[keep] for f in
                                    ("I_c", "sigma", "sigma_sd", "t_h", "n", "series")})
    data, priors, _, _ = model_inputs(ic, st, metadata=meta,
                                      config={"model": {"hierarchy": "conditions"}})
    return data, priors


@pytest.mark.parametrize("law", ["field", pytest.param("front", marks=pytest.mark.slow)])
def test_log_density_and_gradient_finite_at_the_generators_values(subset, law):
    import jax
    from numpyro.infer.util import log_density

    from cembond_jax.calibration._model import calibration_model

    data, priors = subset
    truth = {k: np.asarray(v, float) for k, v in _truth(data).items()}
    # the hierarchy under either strength law (the front law's compile is in the slow suite)
    kw = dict(n_nodes=8, clock_nodes=1, hierarchy="conditions", d_law="vapour_pressure",
              law=law)
    f = jax.jit(jax.value_and_grad(
        lambda p: log_density(calibration_model, (data, priors), kw, p)[0]))
    value, grad = f(truth)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grad))
    # the drive exponent and the water exponent are informed by these series
    assert float(grad["gamma"]) != 0.0 and float(grad["water_exp"]) != 0.0


def test_bonds_per_material_reduce_to_shared_bonds_and_separate_them(subset):
    """Eq. H5: with both materials at the shared values the log density is the shared
    model's; moving one material's k changes only the strength terms of its series."""
    import jax
    from numpyro.infer.util import log_density

    from cembond_jax.calibration._model import calibration_model

    data, priors = subset
    kw = dict(n_nodes=8, clock_nodes=1, hierarchy="conditions", d_law="vapour_pressure")
    truth = {k: np.asarray(v, float) for k, v in _truth(data).items()}
    M = len(data.conditions.materials)
    per = {**truth, "i_T": np.full(M, truth["i_T"]), "k": np.full(M, truth["k"])}
    f = jax.jit(lambda p, kw=kw: log_density(calibration_model, (data, priors), kw, p)[0])
    g = jax.jit(lambda p: log_density(calibration_model, (data, priors),
                                      {**kw, "bonds": "material"}, p)[0])
    shared, same = float(f(truth)), float(g(per))
    # the same likelihood; the priors of i_T and k counted once per material
    lp = sum(float(numpyro_dist(priors[n]).log_prob(truth[n])) for n in ("i_T", "k"))
    assert same == pytest.approx(shared + (M - 1) * lp, rel=1e-10, abs=1e-8)
    moved = float(g({**per, "k": np.array([truth["k"], 1.5 * truth["k"]])}))
    assert moved < same - 1.0  # the second material's strength no longer fits


def test_bonds_per_material_are_read_per_series_and_for_a_new_series():
    """A posterior with i_T and k on the material dim (eq. H5): every reader sees each
    series with its own material's draws, and a new series takes its material's."""
    import json
    import warnings

    from cembond_jax.calibration import posterior_from_idata
    from cembond_jax.design._posterior import select_draws

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(0)
    sh, mats = (1, 6), ["Ventoux sand", "glass beads"]
    i_T = np.stack([np.full(sh, 0.9), np.full(sh, 0.8)], axis=-1)  # sand, glass
    k = np.stack([np.full(sh, 30.0), np.full(sh, 50.0)], axis=-1)
    ref = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5}
    series = {"g": {**ref, "material": "glass beads"}, "s": {**ref, "material": "Ventoux sand"}}
    post = {"i_T": i_T, "k": k, "D_mm2_per_h": rng.uniform(10, 20, sh + (2,)),
            "t_T_h": rng.uniform(5, 9, sh + (2,)), "D0_mm2_per_h": np.full(sh + (2,), 15.0),
            "t_T0_h": np.full(sh + (2,), 7.0), "gamma": np.full(sh, 0.8),
            "water_exp": np.full(sh, 1.0), "sd_log_D": np.full(sh, 0.1),
            "sd_log_tT": np.full(sh, 0.1)}
    dims = {"i_T": ["material"], "k": ["material"], "D_mm2_per_h": ["series"],
            "t_T_h": ["series"], "D0_mm2_per_h": ["material"], "t_T0_h": ["material"]}
    cond = {"materials": mats, "reference": ref, "series": series}
    weights = {"mode_weight": np.array([[1.0, 1.0, 1.0, 2.0, 2.0, 2.0]])}  # two modes
    idata = az.from_dict(posterior=post, sample_stats=weights,
                         coords={"series": ["g", "s"], "material": mats},
                         dims=dims, attrs={"R_mm": 12.5, "hierarchy": "conditions",
                                           "bonds": "material",
                                           "conditions": json.dumps(cond)})
    p = posterior_from_idata(idata, source="fake")
    assert p.weights is not None and p.weights.shape == (6,)
    np.testing.assert_array_equal(p.i_T, np.tile([0.8, 0.9], (6, 1)))  # g: glass, s: sand
    np.testing.assert_array_equal(p.k, np.tile([50.0, 30.0], (6, 1)))
    d = select_draws(p, series="s", n_draws=3)
    assert np.all(np.asarray(d.params.i_T) == 0.9) and np.all(np.asarray(d.params.k) == 30.0)
    new = new_series_posterior(p, [{**ref, "T_C": 30.0, "w_L": 0.05, "material": "glass beads"}])
    assert np.all(new.i_T == 0.8) and np.all(new.k == 50.0) and new.i_T.shape == (6, 1)
    from cembond_jax.calibration._plots import _scalars  # the trace and pair figures' rows

    rows = dict(_scalars(idata))
    assert {"i_T[glass beads]", "k[Ventoux sand]", "D0_mm2_per_h[glass beads]"} <= set(rows)
    assert all(v.shape == sh for v in rows.values())
    # per-material draws in a posterior without the hierarchy's conditions are refused
    bad = az.from_dict(posterior=post, coords={"series": ["g", "s"], "material": mats},
                       dims=dims, attrs={"R_mm": 12.5})
    with pytest.raises(UserError, match="i_T per material without the conditions"):
        posterior_from_idata(bad, source="fake")


def test_kfold_refit_without_a_materials_only_series_keeps_the_materials(subset):
    """Grouped K-fold under the hierarchy: a refit that lost a material's only series has
    one material fewer; its per-material draws are matched by name and the missing
    material's come from the prior (not shifted onto the other material)."""
    from types import SimpleNamespace

    from cembond_jax.calibration._compare import _heldout_draws

    data, priors = subset
    mats = data.conditions.materials  # ("Ventoux sand", "glass beads")
    fit_data = SimpleNamespace(series=data.series[:2],
                               conditions=SimpleNamespace(materials=("glass beads",)))
    samp = {"i_T": np.full((1, 5), 0.9), "D0_mm2_per_h": np.full((1, 5, 1), 33.0),
            "z_D": np.zeros((1, 5, 2))}
    fit = SimpleNamespace(result=SimpleNamespace(samples=samp), data=fit_data)
    out = _heldout_draws(["i_T", "D0_mm2_per_h", "z_D"], data, priors, fit, 0,
                         np.random.default_rng(0))
    g, sand = mats.index("glass beads"), mats.index("Ventoux sand")
    assert out["D0_mm2_per_h"].shape == (5, 2) and np.all(out["D0_mm2_per_h"][:, g] == 33.0)
    assert not np.any(out["D0_mm2_per_h"][:, sand] == 33.0)  # the prior's draws
    assert out["z_D"].shape == (5, len(data.series))


def test_bonds_per_material_need_the_conditions_hierarchy():
    from cembond_jax.calibration._runner import RunConfig

    with pytest.raises(UserError, match="bonds material needs hierarchy conditions"):
        RunConfig(bonds="material")
    assert RunConfig(bonds="material", hierarchy="conditions").bonds == "material"


def test_prior_predictive_draws_of_the_hierarchy(subset):
    """The prior predictive figure's draws under the hierarchy: the map's priors through
    map_kinetics (there is no D_mm2_per_h prior to draw from), bonds per series."""
    from cembond_jax.calibration._plots import _hierarchy_prior_draws

    data, priors = subset
    S = len(data.series)
    for bonds in ("shared", "material"):
        th = _hierarchy_prior_draws(data.conditions, priors, {"bonds": bonds}, 400,
                                    np.random.default_rng(0))
        assert th["D"].shape == th["x"].shape == (400, S)
        assert th["i_T"].shape == ((400, S) if bonds == "material" else (400,))
        assert np.all(np.isfinite(th["D"])) and np.all(th["x"] > 0)
    # D at 35 °C over D at 20 °C (same material, water): the map's vapour transport ×~2.6
    j35, j20 = data.series.index("glass-T35-RH55-w3"), data.series.index("glass-T20-RH30-w5")
    ratio = np.median(np.log(th["D"][:, j35] / th["D"][:, j20]))
    w = 0.03 / 0.05  # and ω ≈ 1 of the water scaling (prior median 1): D ∝ (w/w_ref)^-ω
    assert ratio == pytest.approx(np.log(float(vapour_transport_ratio(35.0)) / w), abs=0.1)


@pytest.mark.slow
def test_a_hierarchical_calibration_with_bonds_per_material_writes_every_output(tmp_path):
    """The whole CLI (figures, report, summary) on the conditions campaign with bonds per
    material; then predict and design on its posterior (≈ 3-5 min on 2 cores)."""
    from cembond_jax.cli import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text("[sampler]\ninit_candidates = 16\ninit_steps = 50\n"
                   "[model]\nn_nodes = 8\nclock_nodes = 1\n")
    out = tmp_path / "run"
    assert main(["calibrate", "--campaign", str(conditions_campaign_path()), "--hierarchy",
                 "conditions", "--bonds", "material", "--chains", "1", "--warmup", "30",
                 "--draws", "30", "--config", str(cfg), "--out", str(out)]) == 0
    for f in ("posterior.nc", "summary.csv", "report.html", "prior_predictive.png",
              "pair.png", "trace.png"):
        assert (out / f).stat().st_size > 0, f
    summary = (out / "summary.csv").read_text()
    assert "i_T[glass beads]" in summary and "k[Ventoux sand]" in summary
    assert main(["predict", "--posterior", str(out / "posterior.nc"), "--condition",
                 "T_C=30,RH=0.3,w_L=0.05,material=sand", "--out",
                 str(tmp_path / "pred.csv")]) == 0
    assert main(["design", "--posterior", str(out / "posterior.nc"), "--target-ratio", "5",
                 "--condition", "w_L=0.05,material=sand", "--draws", "8", "--iters", "20",
                 "--out", str(tmp_path / "d" / "design.json")]) == 0


def test_without_spread_the_series_follow_the_map(subset):
    """Spreads → 0: D, t_T of each series equal the drying map's kinetics (eqs. D6–D8) of the
    material's reference values rescaled by the water content (eq. H1–H2's ω term)."""
    from numpyro import handlers

    from cembond_jax.calibration._hierarchy import hierarchy_sites

    data, priors = subset
    c = data.conditions
    truth = {**_truth(data), "sd_log_D": 0.0, "sd_log_tT": 0.0}
    tr = handlers.trace(handlers.substitute(
        lambda: hierarchy_sites(c, priors, d_law="vapour_pressure", size_exponent=False),
        truth)).get_trace()
    dm = DryingMap(sensitivity=truth["gamma"], d_law="vapour_pressure")
    for j, s in enumerate(data.series):
        m, w = int(c.material[j]), c.w_L[j] / 0.05
        ref = Params(i_T=0.9, D=truth["D0_mm2_per_h"][m] / w ** truth["water_exp"],
                     t_T=truth["t_T0_h"][m] * w ** truth["water_exp"], k=40.0)
        p = dm.kinetics(ref, c.T_C[j], c.RH[j], c.flow[j])
        assert float(tr["D_mm2_per_h"]["value"][j]) == pytest.approx(float(p.D), rel=1e-12), s
        assert float(tr["t_T_h"]["value"][j]) == pytest.approx(float(p.t_T), rel=1e-12), s


# --------------------------------------------------------------------------- predict


def _one_draw_posterior(subset, sd: float = 0.0):
    from cembond_jax.calibration._posterior import Posterior, RunSettings

    data, _ = subset
    t = _truth(data)
    hier = {**data.conditions.to_dict(), "d_law": "vapour_pressure",
            "draws": {k: np.atleast_1d(np.asarray(t[k], float))[None] if np.ndim(t[k])
                      else np.array([t[k]], float)
                      for k in ("D0_mm2_per_h", "t_T0_h", "gamma", "water_exp")}}
    hier["draws"].update(sd_log_D=np.array([sd]), sd_log_tT=np.array([sd]))
    params = Params(i_T=np.array([0.92]), D=np.full((1, 4), 20.0), t_T=np.full((1, 4), 8.0),
                    k=np.array([40.0]), R=12.5)
    settings = RunSettings(series=data.series, n_nodes=16)
    return Posterior(params, np.array([0.97]), None, settings, {}, hierarchy=hier)


def test_predict_condition_of_a_one_draw_posterior_is_simulate(subset):
    from cembond_jax.calibration._predict import time_bands

    post = _one_draw_posterior(subset)
    cond = parse_condition("T_C=30,RH=0.3,w_L=0.06,material=sand",
                           defaults={"T_C": 20.0, "RH": 0.43, "flow": 1.0, "R_mm": 12.5},
                           materials=post.hierarchy["materials"], where="--condition")
    new = new_series_posterior(post, [cond], seed=3)
    assert new.series[0].startswith("new T_C=30 RH=0.3")
    g = post.hierarchy["draws"]
    m = post.hierarchy["materials"].index("Ventoux sand")
    w = 0.06 / 0.05
    ref = Params(i_T=0.92, D=g["D0_mm2_per_h"][0, m] / w, t_T=g["t_T0_h"][0, m] * w, k=40.0)
    p = DryingMap(sensitivity=float(g["gamma"][0]), d_law="vapour_pressure").kinetics(
        ref, 30.0, 0.3)
    t = np.array([0.5, 2.0, 5.0, 12.0])
    bands = time_bands(new, t)
    sim = simulate(p, t, n_nodes=16)
    for q in range(7):  # one draw: every quantile is the curve
        np.testing.assert_allclose(bands["I_c"][q, 0], np.asarray(sim.I_c), atol=1e-12)
        np.testing.assert_allclose(bands["sigma_ratio"][q, 0], np.asarray(sim.sigma_ratio),
                                   atol=1e-10)
    # with a spread, the new series' effect is drawn: D, t_T leave the map
    spread = new_series_posterior(_one_draw_posterior(subset, sd=0.2), [cond], seed=3)
    assert not math.isclose(float(spread.D[0, 0]), float(p.D), rel_tol=1e-6)


def test_the_flux_law_under_the_hierarchy(subset):
    """Eq. H6: under the flux law h follows the drive and the water like 1/t_T; the model's
    log density and gradient are finite at a plausible point, the series' h follow the map
    without spread, and a new series' band is the flux law's simulate at the mapped D, h."""
    import jax
    from numpyro import handlers
    from numpyro.infer.util import log_density

    from cembond_jax.calibration._calibrate import model_inputs
    from cembond_jax.calibration._cli import _campaign_inputs
    from cembond_jax.calibration._hierarchy import hierarchy_sites
    from cembond_jax.calibration._model import calibration_model
    from cembond_jax.calibration._predict import time_bands
    from cembond_jax.kinetics import FluxSurface

    data, _ = subset
    ic, st, meta = _campaign_inputs(conditions_campaign_path())
    keep = np.isin(st.series, SUBSET)
    st = dataclasses.replace(st, **{f: getattr(st, f)[keep] for f in
                                    ("I_c", "sigma", "sigma_sd", "t_h", "n", "series")})
    data_f, priors_f, _, _ = model_inputs(
        ic, st, metadata=meta, config={"model": {"hierarchy": "conditions", "surface": "flux"}})
    assert {"h0_mm_per_h", "sd_log_h", "z_h"} <= set(priors_f) and "t_T0_h" not in priors_f
    t = _truth(data)
    point = {k: np.asarray(v, float) for k, v in t.items() if k not in ("t_T0_h", "sd_log_tT",
                                                                        "z_tT")}
    point.update(h0_mm_per_h=np.full(2, 2.0), sd_log_h=np.asarray(0.1),
                 z_h=np.zeros(len(data.series)))
    kw = dict(n_nodes=8, clock_nodes=1, hierarchy="conditions", surface="flux")
    v, g = jax.jit(jax.value_and_grad(
        lambda p: log_density(calibration_model, (data_f, priors_f), kw, p)[0]))(point)
    assert np.isfinite(float(v)) and float(g["gamma"]) != 0.0
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
    c = data_f.conditions
    tr = handlers.trace(handlers.substitute(lambda: hierarchy_sites(
        c, priors_f, d_law="vapour_pressure", size_exponent=False, surface="flux"),
        {**point, "sd_log_h": 0.0})).get_trace()
    dm = DryingMap(sensitivity=float(t["gamma"]), d_law="vapour_pressure")
    for j in range(len(data.series)):
        w = c.w_L[j] / 0.05
        want = 2.0 * float(dm.rate_factor(c.T_C[j], c.RH[j], c.flow[j])) / w ** t["water_exp"]
        assert float(tr["h_mm_per_h"]["value"][j]) == pytest.approx(want, rel=1e-12)
    # a new series of a one-draw flux posterior is the flux law's simulate
    post = _one_draw_posterior(subset)
    hd = {k: v for k, v in post.hierarchy["draws"].items() if k not in ("t_T0_h", "sd_log_tT")}
    hd.update(h0_mm_per_h=np.array([[2.0, 3.0]]), sd_log_h=np.array([0.0]))
    post = dataclasses.replace(
        post, hierarchy={**post.hierarchy, "draws": hd}, h=np.full((1, 4), 2.0),
        params=dataclasses.replace(post.params, t_T=None),
        settings=dataclasses.replace(post.settings, surface="flux"))
    cond = parse_condition("T_C=30,RH=0.3,w_L=0.06,material=sand",
                           defaults={"T_C": 20.0, "RH": 0.43, "flow": 1.0, "R_mm": 12.5},
                           materials=post.hierarchy["materials"], where="--condition")
    new = new_series_posterior(post, [cond], seed=3)
    m = post.hierarchy["materials"].index("Ventoux sand")
    w = 0.06 / 0.05
    dm = DryingMap(sensitivity=float(hd["gamma"][0]), d_law="vapour_pressure")
    h = hd["h0_mm_per_h"][0, m] * float(dm.rate_factor(30.0, 0.3)) / w ** hd["water_exp"][0]
    D = hd["D0_mm2_per_h"][0, m] * float(dm.diffusion_factor(30.0, 0.3)) / w
    assert new.t_T is None and float(new.h[0, 0]) == pytest.approx(h, rel=1e-12)
    tt = np.array([0.5, 3.0, 12.0])
    sim = simulate(Params(i_T=0.92, D=D, k=40.0), tt, surface=FluxSurface(h), n_nodes=16)
    np.testing.assert_allclose(time_bands(new, tt)["I_c"][3, 0], np.asarray(sim.I_c),
                               atol=1e-10)


@pytest.mark.parametrize("text, match", [
    ("T_C=30,wind=2", "unknown key 'wind'"),
    ("T_C=30,w_L=0.05,material=clay", "material must be one of"),
    ("T_C=75,w_L=0.05,material=sand", "T_C must be a temperature in"),
    ("RH=0.8,w_L=0.05,material=sand", "the brine does not dry"),
    ("w_L=1.5,material=sand", "w_L must be a fraction"),
    ("T_C=warm,w_L=0.05,material=sand", "T_C must be a number"),
])
def test_bad_conditions_are_one_line_errors(text, match):
    with pytest.raises(UserError, match=match) as e:
        parse_condition(text, defaults={"T_C": 20.0, "RH": 0.43, "flow": 1.0, "R_mm": 12.5},
                        materials=("Ventoux sand", "glass beads"), where="--condition")
    assert "\n" not in str(e.value)


def test_conditions_csv_rows_are_checked_and_named_by_line(tmp_path):
    from cembond_jax.calibration._cli import _condition_rows

    f = tmp_path / "c.csv"
    f.write_text("# two new series\nT_C,RH,w_L,material\n30,0.3,0.05,sand\n"
                 "25,0.9,0.05,glass\n")
    d = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "R_mm": 12.5}
    mats = ("Ventoux sand", "glass beads")
    with pytest.raises(UserError, match=r"c.csv: line 4: RH 0.90 .* does not dry"):
        _condition_rows(f, d, mats)
    f.write_text("T_C,w_L,material\n30,0.05,sand\n25,0.07,glass\n")
    rows = _condition_rows(f, d, mats)
    assert [r["material"] for r in rows] == ["Ventoux sand", "glass beads"]
    assert rows[1] == {"T_C": 25.0, "RH": 0.43, "flow": 1.0, "w_L": 0.07, "R_mm": 12.5,
                       "material": "glass beads"}


def test_condition_on_an_independent_posterior_is_refused(subset):
    from cembond_jax.calibration._cli import _new_series

    post = dataclasses.replace(_one_draw_posterior(subset), hierarchy=None)
    with pytest.raises(UserError, match="needs a posterior of the conditions hierarchy"):
        _new_series(post, ["T_C=30,w_L=0.05,material=sand"], None, 0)


def test_design_draws_of_a_hierarchical_series_keep_its_own_conditions(subset):
    from cembond_jax.design._posterior import select_draws

    post = _one_draw_posterior(subset)
    d = select_draws(post, series="glass-T35-RH55-w3", n_draws=2)
    assert (d.T_ref, d.RH_ref) == (35.0, 0.55)


def test_map_kinetics_needs_no_size_term():
    """Default ρ = 0: the radius enters through s = Dt/R² only (eq. H2)."""
    from cembond_jax.calibration._hierarchy import Conditions

    c = Conditions(series=("a",), T_C=np.array([20.0]), RH=np.array([0.43]),
                   flow=np.array([1.0]), w_L=np.array([0.05]), R_mm=np.array([20.0]),
                   material=np.array([0]), materials=("m",))
    coef = {"D0_mm2_per_h": np.array([12.0]), "t_T0_h": np.array([5.0]), "gamma": 1.0,
            "water_exp": 1.0, "sd_log_D": 0.1, "sd_log_tT": 0.1}
    D, t_T = map_kinetics(coef, c, d_law="vapour_pressure")
    assert float(D[0]) == pytest.approx(12.0) and float(t_T[0]) == pytest.approx(5.0)
    D2, _ = map_kinetics({**coef, "size_exp": 1.0}, c, d_law="vapour_pressure")
    assert float(D2[0]) == pytest.approx(12.0 * 20.0 / 12.5)


@pytest.mark.slow
def test_conditions_campaign_regenerates_byte_for_byte(tmp_path):
    """The bundled SYNTHETIC conditions campaign is what its generator writes (≈ 6 s: one
    compiled solve of the 24 series, so marked slow)."""
    from cembond_jax.data import _make_conditions as gen

    out = tmp_path / "cond"
    assert gen.main(["--out", str(out)]) == 0
    for name in gen.FILES:
        got = (out / name).read_bytes()
        assert got == (conditions_campaign_path() / name).read_bytes(), name
        assert b"SYNTHETIC" in got.splitlines()[0], name


# --------------------------------------------------------------------------- recovery (slow)

RECOVERY_CONFIG = """\
[sampler]
init_candidates = 64
init_steps = 200
[model]
hierarchy = "conditions"
n_nodes = 16
clock_nodes = 3
"""


@pytest.mark.slow
def test_calibration_recovers_the_map(tmp_path):
    """The conditions campaign (SYNTHETIC): the 90 % central intervals of the map's
    coefficients and spreads (and i_T, k) hold the generator's values. Recorded in
    docs/calibration.md §10 with its command; about 9 of 10 are expected inside, the test
    asks for 8."""
    from cembond_jax.calibration._arviz import from_netcdf

    cfg = tmp_path / "rec.toml"
    cfg.write_text(RECOVERY_CONFIG)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cembond_jax.cli", "calibrate", "--campaign",
           str(conditions_campaign_path()), "--chains", "2", "--warmup", "250", "--draws",
           "250", "--seed", "1", "--config", str(cfg), "--no-figures", "--out", str(out)]
    subprocess.run(cmd, check=True, env={**os.environ, "CEMBOND_NO_CACHE": "1"})
    post = from_netcdf(out / "posterior.nc").posterior
    g = _generator()
    rows = []

    def check(name, value, x):
        lo, hi = np.quantile(x, [0.05, 0.95])
        rows.append((name, value, lo, hi, lo <= value <= hi))

    for name in ("gamma", "water_exp", "sd_log_D", "sd_log_tT", "i_T", "k"):
        check(name, g[name], np.asarray(post[name]).ravel())
    for name in ("D0_mm2_per_h", "t_T0_h"):
        for m, v in zip(g["materials"], g[name], strict=True):
            check(f"{name}[{m}]", v, np.asarray(post[name].sel(material=m)).ravel())
    for r in rows:
        print(f"{r[0]:28s} true {r[1]:8.4g}  90 % [{r[2]:.4g}, {r[3]:.4g}]  "
              f"{'inside' if r[4] else 'OUTSIDE'}")
    assert sum(r[4] for r in rows) >= 8, rows
