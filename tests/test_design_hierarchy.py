"""Design on a conditions-hierarchy posterior (docs/design.md §10, issue 11 item 6).

The posterior here is a hand-made one (SYNTHETIC draws, not a calibration): two calibrated
series of glass beads at (20 °C, 30 % RH, flow 1) and (35 °C, 55 % RH, flow 2), map
coefficients drawn around known values. The design must use the calibrated map (each
draw's γ, the map's d_law, the water scaling), a new series effect per draw for a series
not yet dried, and say where it leaves the calibrated conditions.

Compile budget: one min-time structure inside the calibrated range (optimiser + grid) and
one CLI run outside it.
"""

import json
import warnings

import equinox as eqx
import jax
import numpy as np
import pytest

from cembond_jax import UserError
from cembond_jax.calibration import posterior_from_idata
from cembond_jax.calibration._hierarchy import Conditions, map_kinetics
from cembond_jax.cli import main
from cembond_jax.design import DesignProblem, DesignSpace, grid_search, optimize_design
from cembond_jax.design._cli import _figure as _cli_figure
from cembond_jax.design._conditions import within_calibrated
from cembond_jax.design._objectives import probability_mc_se
from cembond_jax.design._posterior import select_draws

N_DRAWS = 16
SERIES = {"a": {"T_C": 20.0, "RH": 0.30, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5,
                "material": "glass beads"},
          "b": {"T_C": 35.0, "RH": 0.55, "flow": 2.0, "w_L": 0.07, "R_mm": 12.5,
                "material": "glass beads"}}
REF = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5}
NEW = {"w_L": 0.07, "material": "glass beads"}


def _cond(rows: dict) -> Conditions:
    return Conditions(series=tuple(rows), T_C=np.array([r["T_C"] for r in rows.values()]),
                      RH=np.array([r["RH"] for r in rows.values()]),
                      flow=np.array([r["flow"] for r in rows.values()]),
                      w_L=np.array([r["w_L"] for r in rows.values()]),
                      R_mm=np.array([r["R_mm"] for r in rows.values()]),
                      material=np.zeros(len(rows), dtype=np.int32), materials=("glass beads",))


def fake_idata(sd: float, n_chain=2, n_draw=40, seed=5, size_exp=False):
    """Map coefficients per draw; the series' D, t_T from the map (eqs. H1–H2) with their
    effects z (0 when ``sd`` = 0)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(seed)
    sh = (n_chain, n_draw)
    coef = {"D0_mm2_per_h": rng.lognormal(np.log(20.0), 0.1, sh + (1,)),
            "t_T0_h": rng.lognormal(np.log(8.0), 0.05, sh + (1,)),
            "gamma": rng.uniform(0.6, 1.0, sh), "water_exp": rng.uniform(0.8, 1.2, sh),
            "sd_log_D": np.full(sh, sd), "sd_log_tT": np.full(sh, sd)}
    if size_exp:
        coef["size_exp"] = rng.uniform(0.5, 1.5, sh)
    z = {e: rng.standard_normal(sh + (2,)) for e in ("z_D", "z_tT")}
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in {**coef, **z}.items()}
    D, t_T = jax.jit(jax.vmap(lambda c: map_kinetics(c, _cond(SERIES), d_law="vapour_pressure",
                                                     z_D=c["z_D"], z_tT=c["z_tT"])))(flat)
    D, t_T = (np.asarray(v).reshape(sh + (2,)) for v in (D, t_T))
    post = {"i_T": rng.uniform(0.86, 0.9, sh), "k": rng.uniform(30.0, 40.0, sh),
            "sigma_L_kPa": rng.uniform(0.8, 1.2, sh), "D_mm2_per_h": D, "t_T_h": t_T,
            **coef, **z}
    dims = {"D_mm2_per_h": ["series"], "t_T_h": ["series"], "z_D": ["series"],
            "z_tT": ["series"], "D0_mm2_per_h": ["material"], "t_T0_h": ["material"]}
    conditions = {"materials": ["glass beads"], "reference": REF, "series": SERIES}
    return az.from_dict(
        posterior=post, coords={"series": list(SERIES), "material": ["glass beads"]},
        dims=dims, attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43, "n_nodes": 8,
                          "synthetic": 1, "hierarchy": "conditions", "d_law": "vapour_pressure",
                          "conditions": json.dumps(conditions)})


@pytest.fixture(scope="module")
def post():
    return posterior_from_idata(fake_idata(sd=0.15), source="fake")


@eqx.filter_jit
def _kinetics(pr, x):
    """Each draw's (D, t_T) at the design ``x``, as the design's objectives see them."""
    def one(p, dm):
        q = dm.kinetics(p, x["T"][0], x["RH"][0], x["flow"], x["R"])
        return q.D, q.t_T

    return pr.over_draws(one, x)


def test_each_draw_designs_with_its_own_calibrated_map():
    """With no series spread, a new series' kinetics at any design conditions are those of
    the map itself (eqs. H1–H2 at the draw's γ, ω and the map's d_law), and a calibrated
    series' draws, mapped from its own conditions (flow 2 included) to series a's, give
    series a's kinetics."""
    post0 = posterior_from_idata(fake_idata(sd=0.0), source="fake")
    post_rho = posterior_from_idata(fake_idata(sd=0.0, size_exp=True), source="fake")
    x = {"T": 30.0, "RH": 0.25, "flow": 1.5, "R": 12.5, "time": 8.0}
    at = {"T_C": 30.0, "RH": 0.25, "flow": 1.5, "w_L": NEW["w_L"], "R_mm": 12.5,
          "material": "glass beads"}
    for kind, p0, d, target, xd in (
            ("new", post0, select_draws(post0, condition=NEW, n_draws=N_DRAWS, seed=2),
             {"x": at}, x),
            ("series b", post0, select_draws(post0, series="b", n_draws=N_DRAWS, seed=2),
             {"a": {**SERIES["a"], "w_L": SERIES["b"]["w_L"]}},  # b's water stays
             {"T": 20.0, "RH": 0.30, "flow": 1.0, "R": 12.5, "time": 8.0}),
            ("size exponent", post_rho, select_draws(post_rho, condition=NEW,
                                                     n_draws=N_DRAWS, seed=2),
             {"x": {**at, "R_mm": 20.0}}, {**x, "R": 20.0})):
        pr = DesignProblem(d, DesignSpace(("T",), fixed=x), "min-time", target_ratio=5.0)
        xx = pr.space.complete({k: np.asarray(v) for k, v in xd.items()})
        D, t_T = _kinetics(pr, xx)
        # the same draws' coefficients through map_kinetics, independently of the design
        rng = np.random.default_rng(2)
        idx = rng.choice(p0.n, size=N_DRAWS, replace=False, p=p0.weights)
        coef = {n: v[idx] for n, v in p0.hierarchy["draws"].items()}
        cond = _cond(target)
        want_D, want_t = jax.jit(jax.vmap(
            lambda c, cond=cond: map_kinetics(c, cond, d_law="vapour_pressure")))(coef)
        np.testing.assert_allclose(np.asarray(D), np.asarray(want_D)[:, 0], rtol=1e-10,
                                   err_msg=kind)
        np.testing.assert_allclose(np.asarray(t_T), np.asarray(want_t)[:, 0], rtol=1e-10,
                                   err_msg=kind)
    d = select_draws(post0, series="b", n_draws=2)
    assert d.calibrated_range == {"T": (20.0, 35.0), "RH": (0.3, 0.55), "R": (12.5, 12.5),
                                  "flow": (1.0, 2.0)}


def test_a_new_series_carries_the_between_series_spread(post):
    d0 = select_draws(posterior_from_idata(fake_idata(sd=0.0), source="f"), condition=NEW,
                      n_draws=64, seed=1)
    d1 = select_draws(post, condition=NEW, n_draws=64, seed=1)
    v0, v1 = (np.var(np.log(np.asarray(d.params.D))) for d in (d0, d1))
    assert 0.6 * 0.15**2 < v1 - v0 < 1.6 * 0.15**2, (v0, v1)
    assert d1.series == "new series w_L=0.07 material=glass beads"
    assert (d1.T_ref, d1.RH_ref, d1.flow_ref) == (20.0, 0.43, 1.0)


def test_design_needs_a_series_or_a_condition(post):
    with pytest.raises(UserError, match="needs either --series NAME .* or --condition"):
        select_draws(post, n_draws=4)
    with pytest.raises(UserError, match="needs either"):
        select_draws(post, series="a", condition=NEW, n_draws=4)


def test_within_calibrated_bounds():
    cal = {"T": (20.0, 35.0), "RH": (0.3, 0.55), "R": (12.5, 12.5), "flow": (1.0, 1.0)}
    fixed = {"T": 20.0, "RH": 0.43, "R": 12.5, "flow": 1.0}
    b = within_calibrated(("T", "RH"), {"T": (10.0, 30.0)}, fixed, cal)
    assert b["T"] == (20.0, 30.0) and b["RH"] == (0.3, 0.55)
    with pytest.raises(UserError, match="R was calibrated at 12.5 mm only"):
        within_calibrated(("R",), {}, fixed, cal)
    with pytest.raises(UserError, match="T=36:40 miss the calibrated range 20-35"):
        within_calibrated(("T",), {"T": (36.0, 40.0)}, fixed, cal)
    with pytest.raises(UserError, match="flow = 2 lies outside the calibrated range 1-1"):
        within_calibrated(("T",), {}, {**fixed, "flow": 2.0}, cal)


def test_design_inside_the_calibrated_range_matches_a_grid_search(post):
    """Min-time to ratio 10 with p = 0.9 over (T, RH) inside the calibrated range: the
    optimiser's optimum is the grid's within a cell, and nothing is flagged."""
    d = select_draws(post, condition=NEW, n_draws=N_DRAWS, seed=0)
    fixed = {"T": d.T_ref, "RH": d.RH_ref, "R": d.R_ref, "flow": 1.0}
    b = within_calibrated(("T", "RH"), {}, fixed, d.calibrated_range)
    pr = DesignProblem(d, DesignSpace(("T", "RH"), bounds=b, fixed=fixed), "min-time",
                       target_ratio=10.0, prob=0.9)
    res = optimize_design(pr, progress=False)
    n = 11
    grid = grid_search(pr, n=n)
    for name, key in (("T", "T_C"), ("RH", "RH")):
        lo, hi = b[name]
        assert abs(res.design[key] - grid["design"][name]) <= (hi - lo) / (n - 1)
    assert min(res.loss_history) <= grid["loss"] + 1e-4
    assert res.outside_calibrated == [] and res.calibrated_range["T"] == [20.0, 35.0]
    c = res.report["constraints"][0]
    assert c["holds"] and c["value"] >= 0.9
    assert c["mc_se"] == probability_mc_se(c["value"], N_DRAWS)
    # eq. O9 by hand: 9 of 10 draws, p~ = 10/12; all 16 of 16, p~ = 17/18 (not 0)
    assert probability_mc_se(0.9, 10) == pytest.approx(np.sqrt(10 / 12 * 2 / 12 / 10))
    assert probability_mc_se(1.0, 16) == pytest.approx(0.0572653, rel=1e-5)
    # the optimum is faster than the map's reference (20 °C, 43 %): hotter, drier
    assert res.report["value"] < res.reference["value"]
    # and a point outside is flagged by the same rule, with its range
    out = pr.outside_calibrated({"T": 40.0, "RH": 0.2})
    assert [(o["variable"], o["value"], o["calibrated"]) for o in out] == [
        ("T", 40.0, [20.0, 35.0]), ("RH", 0.2, [0.3, 0.55])]


def test_cli_flags_a_design_outside_the_calibrated_range(post, tmp_path, capsys,
                                                        monkeypatch):
    from cembond_jax.design import _cli

    figures = []
    monkeypatch.setattr(_cli, "_figure", lambda pr, res: figures.append(
        _cli_figure(pr, res)) or figures[-1])
    path = tmp_path / "posterior.nc"
    fake_idata(sd=0.15).to_netcdf(str(path))
    out = tmp_path / "d" / "design.json"
    args = ["design", "--posterior", str(path), "--objective", "min-time", "--target-ratio",
            "10", "--vary", "T,RH", "--draws", str(N_DRAWS), "--iters", "80", "--condition",
            "w_L=0.07,material=glass", "--out", str(out)]
    rc = main(args)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(out.read_text())
    flagged = {o["variable"]: o for o in res["outside_calibrated"]}
    assert set(flagged) == {"T", "RH"} and flagged["T"]["value"] > 35.0
    assert res["settings"]["mapping"]["calibrated"] is True
    assert res["settings"]["new_series"] == NEW
    assert "T = " in cap.err and "lies outside the calibrated range 20-35 °C" in cap.err
    assert "Monte Carlo error" in cap.err  # 16 draws cannot give ±0.02
    fresh = res["settings"]["fresh_draws"]  # the optimum checked on other draws (seed 1)
    assert fresh["seed"] == 1 and 0.0 <= fresh["constraints"][0]["value"] <= 1.0
    assert "check on other draws (seed 1)" in cap.err
    page = (out.parent / "design.html").read_text()
    assert 'id="outside-calibrated"' in page and "extrapolates the calibrated" in page
    texts = " ".join(t.get_text() for t in figures[0].axes[0].texts)  # and the figure
    assert "outside the calibrated conditions" in texts and f"T = {flagged['T']['value']:.4g}" \
        in texts
    # --d-law is the posterior's, not the user's; --within-calibrated refuses a fixed R
    # outside, with one line each
    for extra, msg in ((["--d-law", "vapour"], "calibrates the drying map"),
                       (["--sensitivity", "0.8"], "calibrates the drying map"),
                       (["--within-calibrated", "--vary", "T,R"], "R was calibrated at"),
                       (["--draws", "1"], "--draws must be >= 2")):
        rc = main(args[:-2] + extra + ["--out", str(tmp_path / "x.json")])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and err.count("\n") == 1, err
        assert not (tmp_path / "x.json").exists()


def test_a_constant_schedule_uses_each_draws_map(post):
    """Schedules take the per-draw map too (piecewise states, eqs. SC1–SC3): two equal steps
    give the constant-condition curves of the same draws, which differ from those of one
    shared γ."""
    d = select_draws(post, condition=NEW, n_draws=4, seed=0)
    t = np.array([2.0, 6.0, 12.0])
    kw = dict(target_ratio=5.0, n_nodes=8)
    const = DesignProblem(d, DesignSpace(("T",), fixed={"RH": 0.3}), "min-time", **kw)
    sched = DesignProblem(d, DesignSpace(("T",), fixed={"RH": 0.3, "time": 12.0}, steps=2),
                          "min-time", **kw)
    x = {"T": 30.0, "RH": 0.3, "R": 12.5, "flow": 1.0, "time": 12.0}
    S_const, S_sched = const.curves(x, t), sched.curves({**x, "T": [30.0, 30.0]}, t)
    np.testing.assert_allclose(S_sched, S_const, rtol=1e-9, atol=1e-12)
    shared = DesignProblem(eqx.tree_at(lambda q: q.gamma, d, None,
                                       is_leaf=lambda v: v is None), const.space, "min-time",
                           **kw)
    assert np.max(np.abs(shared.curves(x, t) - S_const)) > 1e-3  # γ per draw matters here
