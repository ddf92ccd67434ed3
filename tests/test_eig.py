"""Expected information gain of the next experiment (design/_eig.py, docs/design.md §9).

The estimators are checked against closed forms of a linear-Gaussian model (Laplace: exact;
nested MC and the reweighted gain: within their reported Monte Carlo error); the criterion's
gradient with respect to the measurement times against central finite differences on the
calibration's forward model; the CLI's bad inputs give one error line and exit 2.
"""

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal, norm

from cembond_jax._jax import jax, jnp
from cembond_jax.calibration import posterior_from_idata
from cembond_jax.cli import main
from cembond_jax.design import (
    eig_model,
    gaussian_fisher,
    knn_entropy,
    knn_kl,
    laplace_gain,
    nested_mc,
    reweighted_gain,
)


def _spd(rng, d, scale=1.0):
    A = rng.normal(size=(d, d))
    return scale * (A @ A.T / d + 0.5 * np.eye(d))


# --- Laplace/Fisher (eqs. X2-X4) against the linear-Gaussian closed form --------------------
def test_laplace_is_exact_for_a_linear_gaussian_model():
    rng = np.random.default_rng(0)
    d, J, q = 4, 3, 2
    C0 = _spd(rng, d)
    A = rng.normal(size=(J, q, d))
    S = np.stack([_spd(rng, q, 0.3) for _ in range(J)])
    moments = lambda th: (jnp.einsum("jqd,d->jq", A, th), jnp.asarray(S))  # noqa: E731
    F = gaussian_fisher(moments, jnp.asarray(rng.normal(size=d)))
    # data-space form of the mutual information: ½ ln det(A C0 Aᵀ + Σ) − ½ ln det Σ
    Ab = A.reshape(J * q, d)
    Sb = np.zeros((J * q, J * q))
    for j in range(J):
        Sb[j * q:(j + 1) * q, j * q:(j + 1) * q] = S[j]
    Sy = Ab @ C0 @ Ab.T + Sb
    exact = 0.5 * (np.linalg.slogdet(Sy)[1] - np.linalg.slogdet(Sb)[1])
    assert float(laplace_gain(jnp.asarray(C0), F)) == pytest.approx(exact, rel=1e-11)
    # a linear functional g·θ and a subset: the Kalman posterior covariance
    C1 = C0 - C0 @ Ab.T @ np.linalg.solve(Sy, Ab @ C0)
    g = rng.normal(size=(1, d))
    want = 0.5 * np.log((g @ C0 @ g.T)[0, 0] / (g @ C1 @ g.T)[0, 0])
    assert float(laplace_gain(jnp.asarray(C0), F, jnp.asarray(g))) == pytest.approx(want,
                                                                                   rel=1e-10)
    sub = np.eye(d)[[0, 3]]
    want = 0.5 * (np.linalg.slogdet(sub @ C0 @ sub.T)[1] - np.linalg.slogdet(sub @ C1 @ sub.T)[1])
    assert float(laplace_gain(jnp.asarray(C0), F, jnp.asarray(sub))) == pytest.approx(want,
                                                                                     rel=1e-10)


def test_fisher_covariance_term():
    """y ~ N(0, e^θ): the Fisher information of the log-variance is ½ (eq. X2, the trace)."""
    moments = lambda th: (jnp.zeros((1, 1)), jnp.exp(th)[None, None, :1])  # noqa: E731
    assert float(gaussian_fisher(moments, jnp.array([0.7]))[0, 0]) == pytest.approx(0.5,
                                                                                   rel=1e-12)


# --- Monte Carlo estimators (eqs. X5-X7) against the closed form, within their error --------
def test_nested_mc_matches_closed_form_within_its_error():
    rng = np.random.default_rng(3)
    d, n, s = 2, 1500, 0.6
    C0 = _spd(rng, d)
    A = rng.normal(size=(2, d))
    Sig = s**2 * np.eye(2)
    th = rng.multivariate_normal(np.zeros(d), C0, size=n)
    y = th @ A.T + s * rng.normal(size=(n, 2))
    mean = th @ A.T  # (m, 2)
    L = norm.logpdf(y[:, None, :], mean[None, :, :], s).sum(-1)  # L[n, m]
    exact = 0.5 * (np.linalg.slogdet(A @ C0 @ A.T + Sig)[1] - np.linalg.slogdet(Sig)[1])
    r = {k: float(v) for k, v in nested_mc(jnp.asarray(L)).items()}
    assert abs(r["nmc"] - exact) < 3 * r["nmc_se"]
    assert r["pce"] < exact + 3 * r["pce_se"] and r["pce"] <= r["nmc"]
    # the reweighted gain of θ₁ (eq. X7) against the Gaussian posterior variance
    C1 = C0 - C0 @ A.T @ np.linalg.solve(A @ C0 @ A.T + Sig, A @ C0)
    want = 0.5 * np.log(C0[0, 0] / C1[0, 0])
    rw = {k: float(v) for k, v in reweighted_gain(jnp.asarray(L), jnp.asarray(th[:, :1])).items()}
    assert abs(rw["gain"] - want) < 3 * rw["gain_se"] + 0.02
    assert rw["sd_ratio"] == pytest.approx(np.sqrt(C1[0, 0] / C0[0, 0]), rel=0.05)
    # the brute-force form: the same estimator, fresh inner draws per outer sample
    m = 400
    inner = rng.multivariate_normal(np.zeros(d), C0, size=(200, m))
    lp = multivariate_normal(np.zeros(2), Sig)
    t = [lp.logpdf(y[i] - mean[i]) - (np.log(np.mean(np.exp(
        norm.logpdf(y[i], inner[i] @ A.T, s).sum(-1))))) for i in range(200)]
    assert abs(np.mean(t) - r["nmc"]) < 3 * np.hypot(np.std(t) / np.sqrt(200), r["nmc_se"])


# --- realised gains: kNN entropy and KL (eqs. X10-X11) against known entropies --------------
def _banana(rng, n, C, b):
    """Draws of N(0, C) bent by x₂ += b(x₁² − 1): volume-preserving, so the entropy is the
    Gaussian's, but the covariance (and ½ ln det(2πe Cov)) grows with b."""
    x = rng.multivariate_normal(np.zeros(C.shape[0]), C, size=n)
    x[:, 1] += b * (x[:, 0] ** 2 - C[0, 0])
    return x


def test_knn_entropy_recovers_known_entropies_where_the_gaussian_proxy_fails():
    rng = np.random.default_rng(5)
    d = 5  # the validation's block
    C = _spd(rng, d, 0.1)
    H = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * C)[1]
    assert knn_entropy(rng.multivariate_normal(np.zeros(d), C, size=400)) == pytest.approx(
        H, abs=0.2)
    # curved: the proxy is ≈ 1.07 nats too high; kNN ≈ 0.2 (biased up when curved, so a
    # negentropy it finds is if anything too small; measured over 10 seeds, 2000 draws)
    x = _banana(rng, 2000, C, 1.5 / np.sqrt(C[0, 0]))
    proxy = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * np.cov(x.T))[1]
    assert proxy - H > 0.9
    assert knn_entropy(x) == pytest.approx(H, abs=0.45)


def test_knn_window_removes_the_bias_of_autocorrelated_draws():
    rng = np.random.default_rng(6)
    d, n, phi = 5, 1500, 0.9
    e = rng.normal(size=(n, d))
    z = np.empty((n, d))
    z[0] = e[0]
    for i in range(1, n):  # an AR(1) "chain" with unit marginal variance
        z[i] = phi * z[i - 1] + np.sqrt(1 - phi**2) * e[i]
    H = 0.5 * d * np.log(2 * np.pi * np.e)
    assert knn_entropy(z) < H - 0.25  # neighbours along the chain: entropy too small
    assert knn_entropy(z, window=40) == pytest.approx(H, abs=0.15)


def test_knn_kl_matches_the_gaussian_closed_form():
    rng = np.random.default_rng(7)
    d, n = 5, 400
    C1 = _spd(rng, d)
    C2 = 0.2 * _spd(rng, d)
    mu = 0.3 * rng.normal(size=d)
    C1i = np.linalg.inv(C1)
    kl = 0.5 * (np.trace(C1i @ C2) + mu @ C1i @ mu - d + np.linalg.slogdet(C1)[1]
                - np.linalg.slogdet(C2)[1])
    p = rng.multivariate_normal(mu, C2, size=n)
    q = rng.multivariate_normal(np.zeros(d), C1, size=n)
    assert knn_kl(p, q) == pytest.approx(kl, abs=0.4)
    q2 = rng.multivariate_normal(np.zeros(d), C1, size=n)  # an independent sample of q's
    assert abs(knn_kl(q2, q)) < 0.3  # a distribution against itself
    with pytest.raises(ValueError, match="repeated draws"):
        knn_kl(q, q, k=1)  # each draw of q is its own nearest neighbour among q's
    with pytest.raises(ValueError, match="repeated draws"):
        knn_entropy(np.repeat(q[:50], 6, axis=0))


def test_knn_kl_bias_at_the_validations_sizes():
    """The validation's sizes (2000 draws of p₁, 800 of p₂, d = 5), p₁ bent (eq. X11 is
    invariant under the volume-preserving bend, so the Gaussians' KL 1.72 is exact): the
    estimate is biased up by ≈ 0.1–0.2 nats (docs/design.md §9.6)."""
    d, shrink = 5, 0.5
    mu = np.zeros(d)
    mu[0] = 0.5
    kl = 0.5 * (d * shrink**2 + mu @ mu - d - 2 * d * np.log(shrink))
    err = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        p1 = rng.normal(size=(2000, d))
        p2 = mu + shrink * rng.normal(size=(800, d))
        for x in (p1, p2):
            x[:, 1] += 1.5 * (x[:, 0] ** 2 - 1.0)
        err.append(knn_kl(p2, p1) - kl)
    assert 0.0 < np.mean(err) < 0.3


# --- the calibration's forward model: gradient in the times ---------------------------------
def _idata(n_chain=2, n_draw=24, seed=1, **attrs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(seed)
    sh = (n_chain, n_draw)
    post = {"i_T": rng.uniform(0.85, 0.92, sh), "k": rng.uniform(25.0, 40.0, sh),
            "D_mm2_per_h": rng.lognormal(np.log(17.0), 0.15, sh + (1,)),
            "t_T_h": rng.lognormal(np.log(9.0), 0.1, sh + (1,)),
            "sigma_L_kPa": rng.uniform(0.8, 1.2, sh),
            "sigma_Ic": np.full(sh + (1,), 0.01), "sigma_log": np.full(sh, 0.15),
            "clock_sd": np.full(sh, 0.05), "outlier_frac": np.full(sh, 0.05)}
    dims = {v: ["series"] for v in ("D_mm2_per_h", "t_T_h", "sigma_Ic")}
    return az.from_dict(posterior=post, coords={"series": ["s1"]}, dims=dims,
                        attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43, "clock_nodes": 3,
                               "n_nodes": 8, "synthetic": 1, **attrs})


@pytest.fixture(scope="module")
def model():
    return eig_model(posterior_from_idata(_idata()), n_draws=4, seed=0)


def test_model_reads_the_measurement_model(model):
    assert model.names == ("i_T", "D", "t_T", "k", "sigma_L")
    assert model.s_I == pytest.approx(0.01) and model.s_y == pytest.approx(0.15)
    assert model.pi == pytest.approx(0.05) and model.tau == pytest.approx(0.05)
    assert model.nodes.shape == (3,) and model.n_nodes == 8


def test_model_reads_the_rounding_of_the_calibration():
    """A run with ``rounding_components = 3`` and a balance floor (eq. L7): the design
    scores records with the same mixture (its density differs from the one Gaussian's)."""
    m3 = eig_model(posterior_from_idata(_idata(rounding_components=3, ic_sd_floor=0.009)),
                   n_draws=4, seed=0)
    assert m3.rounding == 3 and m3.floor == pytest.approx(0.009)
    assert m3.s_I == pytest.approx(math.hypot(0.01, 0.009))
    I = np.full((1, 3), 0.95)
    y = np.log(np.full((1, 3), 20.0))
    val = np.array([[0.965, 21.0]])
    r3, r1 = m3._records(I, y), dataclasses.replace(m3, rounding=1)._records(I, y)
    assert r3.rounding == 3 and r1.rounding == 1
    assert abs(float(r3.log_prob(val)[0]) - float(r1.log_prob(val)[0])) > 1e-3


def test_gradient_in_times_matches_finite_differences(model):
    def gain(t):
        return model.laplace(t[:2], t[2:], None)

    vg = jax.jit(jax.value_and_grad(gain))  # one compilation for the gradient and the FDs
    t = jnp.array([2.0, 12.0, 5.0])  # a record before and after onset, a weighing
    g = np.asarray(vg(t)[1])
    fd = []
    for i in range(t.size):
        h = 1e-4 * float(t[i])
        e = jnp.zeros(t.size).at[i].set(h)
        fd.append((float(vg(t + e)[0]) - float(vg(t - e)[0])) / (2 * h))
    assert np.all(np.abs(g) > 1e-6)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


# --- CLI -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def post_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("post") / "posterior.nc"
    _idata().to_netcdf(str(path))
    return path


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--budget", "0"], "--budget must be >= 1"),
        (["--budget", "-2"], "--budget must be >= 1"),
        ([], "needs --budget"),
        (["--budget", "2", "--times", "3,100"], "drying time 100 h is outside the model's range"),
        (["--budget", "2", "--bounds", "time=0.01:24"], "outside the model's range 0.1-72 h"),
        (["--budget", "2", "--times", "3"], "1 times for a --budget of 2"),
        (["--budget", "2", "--target", "design"], "needs a strength target"),
        (["--budget", "2", "--ic-budget", "-1"], "--ic-budget must be >= 0"),
        (["--budget", "2", "--condition", "T_C=30"], "needs a posterior of the conditions "
                                                     "hierarchy"),
        (["--budget", "2", "--condition", "T_C=30", "--oven-runs", "2"],
         "more than the 1 candidate"),
        (["--budget", "2", "--condition", "T_C=30", "--oven-runs", "0"],
         "--oven-runs must be >= 1"),
        (["--budget", "2", "--oven-runs", "2"], "--oven-runs is for candidate conditions"),
        (["--budget", "2", "--oven-days", "0"], "--oven-days must be >= 1"),
        (["--budget", "2", "--oven-days", "1", "--bounds", "time=30:60"],
         "start at 30 h, after the 24 h"),
        (["--budget", "2", "--oven-days", "1", "--times", "3,30"], "a time after the 24 h"),
    ],
)
def test_cli_errors(post_path, tmp_path, capsys, args, msg):
    out = tmp_path / "next.json"
    rc = main(["design", "--objective", "next-experiment", "--posterior", str(post_path),
               "--out", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and err.startswith("error: ") and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("cond, msg", [("T_C=30", "T_C is a design variable here"),
                                       ("w_L=0.05", "needs a posterior of the conditions")])
def test_condition_of_another_objective_names_a_new_series(post_path, tmp_path, capsys,
                                                            cond, msg):
    out = tmp_path / "d.json"
    rc = main(["design", "--objective", "min-time", "--posterior", str(post_path),
               "--target-ratio", "10", "--out", str(out), "--condition", cond])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err
    assert err.count("\n") == 1 and not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("target", [["params"], ["i_T,k"], ["design", "--target-ratio", "10"]])
def test_cli_round_trip(post_path, tmp_path, capsys, target):
    out = tmp_path / "n" / "next.json"
    rc = main(["design", "--objective", "next-experiment", "--posterior", str(post_path),
               "--budget", "2", "--ic-budget", "1", "--draws", "4", "--mc-draws", "16",
               "--iters", "3", "--starts", "2", "--n-nodes", "8", "--times", "2,8",
               "--out", str(out), "--target", *target])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert (out.parent / "next.png").stat().st_size > 1000
    c = res["candidates"]
    assert [r["rank"] for r in c] == list(range(1, len(c) + 1))
    assert [r["mc_gain"] for r in c] == sorted((r["mc_gain"] for r in c), reverse=True)
    assert {"uniform", "given (--times)"} <= {r["label"] for r in c}
    assert all(r["mc_se"] > 0 and len(r["t_strength_h"]) == 2 for r in c)
    assert all(("sd_ratio" in r) == (target[0] != "params") for r in c)
    assert "expected gain" in capsys.readouterr().out


def test_too_few_draws_for_the_covariance_are_refused():
    from cembond_jax import UserError

    with pytest.raises(UserError, match="5 posterior draws do not determine the covariance"):
        eig_model(posterior_from_idata(_idata(n_chain=1, n_draw=5)))


# --- a new drying condition (conditions hierarchy, §9.7) ------------------------------------
def _hierarchical(sd: float, n_chain=2, n_draw=24, seed=3):
    """The posterior of ``_idata`` as if calibrated under the conditions hierarchy (one
    calibrated series at 20 °C / 43 %, glass beads), with series spread ``sd``."""
    import dataclasses

    post = posterior_from_idata(_idata(n_chain, n_draw))
    rng = np.random.default_rng(seed)
    n = post.n
    draws = {"D0_mm2_per_h": rng.lognormal(np.log(17.0), 0.1, (n, 1)),
             "t_T0_h": rng.lognormal(np.log(9.0), 0.05, (n, 1)),
             "gamma": rng.uniform(0.8, 1.0, n), "water_exp": rng.uniform(0.9, 1.1, n),
             "sd_log_D": np.full(n, sd), "sd_log_tT": np.full(n, sd)}
    ref = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5}
    hier = {"materials": ["glass beads"], "reference": ref, "d_law": "vapour_pressure",
            "series": {"s1": {**ref, "material": "glass beads"}}, "draws": draws}
    return dataclasses.replace(post, hierarchy=hier)


def test_a_new_condition_borrows_the_noise_and_carries_the_between_series_spread():
    import equinox as eqx

    from cembond_jax.design._cli_next import _new_conditions

    cond = "T_C=30,RH=0.3,w_L=0.05"
    gains, var_lnD = [], []
    laplace = eqx.filter_jit(lambda m, t: m.laplace(t, jnp.zeros(0), None))  # one compile
    for sd in (0.0, 0.3):
        post = _hierarchical(sd)
        ((label, post_c, nearest, outside),) = _new_conditions(post, [cond])
        assert nearest == "s1" and label.startswith("new T_C=30 RH=0.3")
        assert any(o.startswith("T_C=30") for o in outside)  # 30 °C was never dried
        model = eig_model(post_c, series=label, n_draws=16, noise_from=(post, nearest))
        assert model.s_I == pytest.approx(0.01) and model.tau == pytest.approx(0.05)
        var_lnD.append(float(model.C0[1, 1]))
        gains.append(float(laplace(model, jnp.array([3.0, 9.0, 15.0]))))
    # the new series' ln D varies by the map's uncertainty plus sd² = 0.09 of its own effect
    assert 0.045 < var_lnD[1] - var_lnD[0] < 0.14, var_lnD
    # and the same three samples teach more about a series the population leaves open
    assert gains[1] > gains[0] > 0.0, gains


# --- the oven budget (eq. X12) --------------------------------------------------------------
def test_oven_days_of_a_run():
    from cembond_jax.design._plan import run_days

    assert [run_days(t) for t in ([3.0], [24.0], [24.5, 2.0], [71.0], [])] == [1, 1, 2, 3, 1]


def test_plan_is_the_best_within_the_oven_budget():
    import itertools

    from cembond_jax.design._plan import choose_plan

    rng = np.random.default_rng(4)
    cands = {f"c{i}": [{"id": (i, j), "gain": float(rng.uniform(0, 2)),
                        "days": int(rng.integers(1, 4))} for j in range(rng.integers(1, 4))]
             for i in range(5)}
    for runs, days in ((None, None), (1, None), (2, None), (None, 3), (2, 4), (None, 1)):
        plan = choose_plan(cands, max_runs=runs, max_days=days)
        # brute force over every subset of candidates, at most one per condition
        best = 0.0
        flat = [x for c in cands.values() for x in c]
        for k in range(len(flat) + 1):
            for sub in itertools.combinations(flat, k):
                conds = [x["id"][0] for x in sub]
                if len(set(conds)) < len(conds) or (runs is not None and len(sub) > runs) \
                        or (days is not None and sum(x["days"] for x in sub) > days):
                    continue
                best = max(best, sum(x["gain"] for x in sub))
        assert sum(x["gain"] for x in plan) == pytest.approx(best)
        assert len({x["id"][0] for x in plan}) == len(plan)
        assert days is None or sum(x["days"] for x in plan) <= days
        assert runs is None or len(plan) <= runs
    # without a day budget and one run: the best experiment of the best condition
    (top,) = choose_plan(cands, max_runs=1, max_days=None)
    assert top["gain"] == max(x["gain"] for c in cands.values() for x in c)
    assert choose_plan({"a": [{"gain": 1.0, "days": 3}]}, max_runs=None, max_days=2) == []
    # a failed (non-finite) estimate is never planned
    nan = {"a": [{"gain": float("nan"), "days": 1}], "b": [{"gain": 0.5, "days": 1}]}
    assert [x["gain"] for x in choose_plan(nan, max_runs=None, max_days=None)] == [0.5]


def test_each_run_length_gets_its_own_time_bounds():
    from cembond_jax.design._plan import day_bounds

    assert day_bounds((0.25, 24.0), None) == [(0.25, 24.0)]
    assert day_bounds((0.25, 24.0), 3) == [(0.25, 24.0)]  # every length: the same bounds
    assert day_bounds((0.25, 60.0), 3) == [(0.25, 24.0), (0.25, 48.0), (0.25, 60.0)]
    assert day_bounds((30.0, 60.0), 3) == [(30.0, 48.0), (30.0, 60.0)]  # a day is too short
