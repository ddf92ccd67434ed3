"""The pieces of the leave-one-series-out study (inference/leave_one_series_out.py, issue 11
item 5): the held-out copy of a campaign and the coverage of its records by the predictive.

The campaign is the bundled SYNTHETIC conditions campaign.
"""

import importlib.util
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from cembond_jax import UserError
from cembond_jax.data import conditions_campaign_path, read_campaign, read_metadata

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
HELD = "sand-T20-RH55-w5"


@pytest.fixture(scope="module")
def loso():
    spec = importlib.util.spec_from_file_location(
        "leave_one_series_out", ROOT / "inference" / "leave_one_series_out.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _table_rows(table):
    """The rows of a data table as tuples (every per-row column, NaN-safe), in order."""
    cols = [f for f, v in vars(table).items() if isinstance(v, np.ndarray)
            and v.shape[:1] == table.series.shape and f != "line"]
    return [tuple("nan" if isinstance(x, float) and math.isnan(x) else x
                  for x in (np.asarray(getattr(table, c))[i].item() for c in cols))
            for i in range(table.series.size)]


def test_heldout_copy_drops_exactly_one_series(loso, tmp_path):
    src = conditions_campaign_path()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        info = loso.write_heldout_campaign(src, tmp_path / "c", HELD)
        orig, copy = read_campaign(src), read_campaign(tmp_path / "c")
    # the data: the source's rows of the other series, in order, every column equal
    for kind in ("samples", "ic", "strength"):
        a, b = getattr(orig, kind), getattr(copy, kind)
        keep = [r for r, s in zip(_table_rows(a), a.series, strict=True) if s != HELD]
        assert _table_rows(b) == keep, kind
        assert HELD not in set(b.series.tolist()) and len(keep) < len(a.series)
    # the files: every line of the copy but its first is the source's, in order
    for name in ("samples.csv", "ic_time.csv", "strength.csv", "campaign.toml"):
        old = (src / name).read_text(encoding="utf-8").splitlines()
        new = (tmp_path / "c" / name).read_text(encoding="utf-8").splitlines()
        if name == "campaign.toml":
            assert new[0].startswith("# SYNTHETIC") and HELD in new[0]
            new = new[1:]
        it = iter(old)
        assert all(line in it for line in new), name  # a subsequence of the source
        assert not any(HELD in line and not line.startswith("#") for line in new), name
    # the metadata: the source's minus the series' own tables
    m_old, m_new = (tomllib.loads((d / "campaign.toml").read_text(encoding="utf-8"))
                    for d in (src, tmp_path / "c"))
    assert set(m_old["series"]) - set(m_new["series"]) == {HELD}
    assert set(m_old["generator"]["series"]) - set(m_new["generator"]["series"]) == {HELD}
    m_old["series"].pop(HELD)
    m_old["generator"]["series"].pop(HELD)
    assert m_new == m_old
    # what it remembers of the held-out series: its conditions and its 16 raw records
    saved = json.loads((tmp_path / "c" / "heldout.json").read_text())
    assert saved == json.loads(json.dumps(info))
    assert saved["synthetic"] is True and saved["series"] == HELD
    assert {k: saved["conditions"][k] for k in ("T_C", "RH", "w_L", "material")} == {
        "T_C": 20.0, "RH": 0.55, "w_L": 0.05, "material": "Ventoux sand"}
    rows = orig.samples.series == HELD
    assert saved["t_h"] == orig.samples.t_h[rows].tolist() and len(saved["t_h"]) == 16
    held_st = orig.strength.series == HELD
    assert saved["sigma"] == orig.strength.sigma[held_st].tolist()
    assert saved["records"] == "samples" and saved["ic_sd_floor"] > 0


def test_heldout_copy_refuses_an_unknown_series(loso, tmp_path):
    with pytest.raises(UserError, match="is not declared"):
        loso.write_heldout_campaign(conditions_campaign_path(), tmp_path / "c", "clay-T99")
    assert not (tmp_path / "c").exists()


def test_drop_tables_keeps_every_other_line(loso):
    text = ('a = 1\n[series.x]\nw_L = 0.03\n\n[series.y]\nw_L = 0.05\n'
            '[generator.series.x]\nz = 1\n[generator]\nb = 2\n')
    got = loso._drop_tables(text, {"series.x", "generator.series.x"})
    assert got == "a = 1\n[series.y]\nw_L = 0.05\n[generator]\nb = 2\n"
    assert tomllib.loads(got) == {"a": 1, "series": {"y": {"w_L": 0.05}},
                                  "generator": {"b": 2}}


def test_pit_and_interval_membership_on_a_known_sample(loso):
    rng = np.random.default_rng(0)
    draws = np.tile(((np.arange(1000) + 0.5) / 1000)[:, None], (1, 8))
    u_true = np.array([0.01, 0.1, 0.3, 0.5, 0.6, 0.8, 0.97, 0.99])
    u = loso.pit(draws, u_true, rng)
    np.testing.assert_allclose(u, u_true, atol=1e-12)
    assert loso.inside(u, 0.5).tolist() == [False, False, True, True, True, False, False,
                                            False]
    assert loso.inside(u, 0.9).tolist() == [False, True, True, True, True, True, False,
                                            False]
    # ties (a measured I_c clipped at 1): half the draws at 1 → u uniform on [0.5, 1]
    n = 4000
    half = np.concatenate([np.full((50, n), 0.5), np.ones((50, n))])
    u = loso.pit(half, np.ones(n), rng)
    assert u.min() >= 0.5 and u.max() <= 1.0
    assert abs(loso.inside(u, 0.5).mean() - 0.5) < 0.03  # u ≤ 0.75
    assert abs(loso.inside(u, 0.9).mean() - 0.9) < 0.02  # u ≤ 0.95


def test_coverage_fractions_pooled_and_per_series(loso):
    # series a: PITs inside the 50 % interval 2 of 4 (I_c) and 1 of 4 (ln σ); 90 %: 4 and 3
    pits = {"a": {"I_c": np.array([0.3, 0.7, 0.9, 0.1]),
                  "log_sigma": np.array([0.5, 0.8, 0.2, 0.99])},
            "b": {"I_c": np.array([0.5, 0.5]), "log_sigma": np.array([0.01, 0.97])}}
    cov = loso.coverage(pits)
    a, b = cov["per_series"]["a"], cov["per_series"]["b"]
    assert (a["I_c_50"]["inside"], a["I_c_90"]["inside"]) == (2, 4)
    assert (a["log_sigma_50"]["inside"], a["log_sigma_90"]["inside"]) == (1, 3)
    assert (a["both_50"]["inside"], a["both_50"]["of"]) == (3, 8)
    assert (b["I_c_50"]["fraction"], b["log_sigma_90"]["fraction"]) == (1.0, 0.0)
    p = cov["pooled"]
    assert (p["I_c_50"]["inside"], p["I_c_50"]["of"]) == (4, 6)
    assert (p["both_90"]["inside"], p["both_90"]["of"]) == (9, 12)
    lo, hi = p["both_90"]["band95"]  # Clopper–Pearson
    assert lo == pytest.approx(stats.beta.ppf(0.025, 9, 4))
    assert hi == pytest.approx(stats.beta.ppf(0.975, 10, 3))
    sp = cov["spread"]["I_c_50"]
    assert (sp["min"], sp["max"], sp["mean"]) == (0.5, 1.0, 0.75)
    assert sp["sd"] == pytest.approx(np.std([0.5, 1.0], ddof=1))


def test_nearest_series_borrows_the_same_material_and_water(loso):
    meta, _ = read_metadata(conditions_campaign_path())
    from cembond_jax.data import series_conditions

    ser = series_conditions(meta)
    ser.pop(HELD)
    got = loso.nearest_series({"series": ser}, {"material": "Ventoux sand", "w_L": 0.05,
                                                "T_C": 20.0, "RH": 0.55})
    assert got == "sand-T20-RH30-w5"  # same material and water, same T, nearest RH


@pytest.mark.slow  # 15 s on the two shared cores at load 2.3, 50 s at load 5 (compiles the model)
def test_heldout_predictive_is_the_map_and_the_borrowed_noise(loso, tmp_path):
    """A posterior of identical draws at the generator's map without spreads: the
    predictive of the held-out records is the simulated curve at the mapped D, t_T (eqs.
    H1–H2), scattered by the I_c noise of the borrowed series only."""
    from cembond_jax import Params, simulate
    from cembond_jax.calibration._posterior import Posterior, RunSettings
    from cembond_jax.data import series_conditions
    from cembond_jax.physics import DryingMap

    meta, _ = read_metadata(conditions_campaign_path())
    g = meta["generator"]
    ser = series_conditions(meta)
    ser.pop(HELD)
    names = tuple(ser)
    mats = tuple(sorted({c["material"] for c in ser.values()}))
    n, S = 400, len(names)
    by = [g["materials"].index(m) for m in mats]
    draws = {"D0_mm2_per_h": np.tile(np.array(g["D0_mm2_per_h"])[by], (n, 1)),
             "t_T0_h": np.tile(np.array(g["t_T0_h"])[by], (n, 1)),
             "gamma": np.full(n, g["gamma"]), "water_exp": np.full(n, g["water_exp"]),
             "sd_log_D": np.zeros(n), "sd_log_tT": np.zeros(n)}
    hier = {"materials": list(mats), "series": ser, "d_law": "vapour_pressure",
            "reference": {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5},
            "draws": draws}
    src = loso.nearest_series(hier, ser["sand-T20-RH30-w5"] | {"RH": 0.55})
    sigma_Ic = np.full((n, S), 1e-5)
    sigma_Ic[:, names.index(src)] = 0.02
    noise = {"sigma_Ic": sigma_Ic, "sigma_log": np.full(n, 1e-4),
             "clock_sd": np.full(n, 1e-4), "outlier_frac": np.full(n, 1e-9)}
    post = Posterior(Params(i_T=np.full(n, g["i_T"]), D=np.full((n, S), 20.0),
                            t_T=np.full((n, S), 8.0), k=np.full(n, g["k"]), R=12.5),
                     np.full(n, g["sigma_L_kPa"]), None, RunSettings(series=names, n_nodes=16),
                     {"run_config": {"n_nodes": 16, "clock_nodes": 3}}, noise=noise,
                     hierarchy=hier)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        info = loso.write_heldout_campaign(conditions_campaign_path(), tmp_path / "c", HELD)
    info = {**info, "ic_sd_floor": 0.0}
    pred = loso.heldout_predictive(post, info, seed=1)
    assert pred["noise_from"] == src == "sand-T20-RH30-w5"
    m = mats.index("Ventoux sand")
    w = 0.05 / 0.05
    ref = Params(i_T=g["i_T"], D=draws["D0_mm2_per_h"][0, m] / w,
                 t_T=draws["t_T0_h"][0, m] * w, k=g["k"])
    p = DryingMap(sensitivity=g["gamma"], d_law="vapour_pressure").kinetics(ref, 20.0, 0.55)
    sim = simulate(p, np.asarray(info["t_h"]), n_nodes=16)
    I, r = np.asarray(sim.I_c), np.asarray(sim.sigma_ratio)
    np.testing.assert_allclose(np.median(pred["sigma"], axis=0), g["sigma_L_kPa"] * r,
                               rtol=1e-3)
    low = I < 0.9  # not clipped at 1: the borrowed noise, 0.02
    np.testing.assert_allclose(np.median(pred["I_c"], axis=0)[low], I[low], atol=0.006)
    np.testing.assert_allclose(pred["I_c"].std(axis=0)[low], 0.02, rtol=0.2)
    assert pred["I_c"].max() <= 1.0 and np.isfinite(pred["loglik"]).all()
