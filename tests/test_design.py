"""Design of drying conditions (cembond_jax.design, docs/design.md).

Compile budget: every problem below with the min-time objective over (T, RH) has the same
structure (draws, bounds, target), so the optimiser, grid, report and CLI share one set of
compilations within the test process.
"""

import json
import warnings

import numpy as np
import pytest

from cembond_jax import Params, UserError, radial_operator, solve_exact
from cembond_jax.cli import main
from cembond_jax.design import (
    DesignProblem,
    DesignSpace,
    DryingMap,
    Schedule,
    draws_from_inference_data,
    grid_search,
    load_posterior,
    optimize_design,
    soft_quantile,
    solve_schedule,
    solve_schedule_exact,
)
from cembond_jax.design._optimize import value_and_grad

N_DRAWS = 16
TARGET = 10.0


def fake_idata(n_chain=2, n_draw=40, seed=1, sigma_L=True, series=("s1", "s2"), drop=()):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(seed)
    sh = (n_chain, n_draw)
    post = {
        "i_T": rng.uniform(0.85, 0.92, sh),
        "k": rng.uniform(25.0, 40.0, sh),
        "D_mm2_per_h": rng.lognormal(np.log(17.0), 0.15, sh + (len(series),)),
        "t_T_h": rng.lognormal(np.log(9.0), 0.1, sh + (len(series),)),
    }
    if sigma_L:
        post["sigma_L_kPa"] = rng.uniform(0.8, 1.2, sh)
    for v in drop:
        post.pop(v)
    dims = {v: ["series"] for v in ("D_mm2_per_h", "t_T_h") if v in post}
    return az.from_dict(
        posterior=post,
        coords={"series": list(series)},
        dims=dims,
        attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43},
    )


@pytest.fixture(scope="module")
def post_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("post") / "posterior.nc"
    fake_idata().to_netcdf(str(path))
    return path


@pytest.fixture(scope="module")
def draws(post_path):
    return load_posterior(post_path, n_draws=N_DRAWS, seed=0)


@pytest.fixture(scope="module")
def mintime(draws):
    """The shared structure: min-time over (T, RH), target ratio 10 with p = 0.9."""
    return DesignProblem(draws, DesignSpace(("T", "RH")), "min-time", target_ratio=TARGET, prob=0.9)


@pytest.fixture(scope="module")
def optimum(mintime):
    return optimize_design(mintime, progress=False)


def fd_check(problem, u, h=1e-4, rtol=2e-5):
    val, g = value_and_grad(problem, u)
    fd = []
    for i in range(u.size):
        e = np.zeros(u.size)
        e[i] = h
        fp = float(value_and_grad(problem, u + e)[0])
        fm = float(value_and_grad(problem, u - e)[0])
        fd.append((fp - fm) / (2 * h))
    fd = np.array(fd)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), fd, rtol=rtol, atol=rtol * np.abs(fd).max())
    return np.asarray(g)


# --- posterior contract ----------------------------------------------------------------------
def test_load_posterior(post_path, draws):
    assert draws.n == N_DRAWS and draws.series == "s1"
    assert (draws.T_ref, draws.RH_ref, draws.R_ref) == (20.0, 0.43, 12.5)
    other = load_posterior(post_path, n_draws=N_DRAWS, seed=0, series="s2")
    assert not np.allclose(np.asarray(other.params.D), np.asarray(draws.params.D))
    with pytest.raises(UserError, match="series 'nope' not found"):
        load_posterior(post_path, series="nope")
    with pytest.raises(UserError, match="lacks variable"):
        draws_from_inference_data(fake_idata(drop=("k",)))
    kpa = DesignProblem(draws, DesignSpace(("RH",)), "min-time", target_kPa=5.0)
    np.testing.assert_allclose(kpa.targets(), 5.0 / np.asarray(draws.sigma_L_kPa))
    no_sl = draws_from_inference_data(fake_idata(sigma_L=False), n_draws=4)
    with pytest.raises(UserError, match="needs sigma_L_kPa"):
        DesignProblem(no_sl, DesignSpace(("RH",)), "min-time", target_kPa=5.0)
    with pytest.raises(UserError, match="no such file"):
        load_posterior(post_path.parent / "missing.nc")


# --- soft quantile -----------------------------------------------------------------------------
def test_soft_quantile():
    import jax

    x = np.random.default_rng(0).normal(size=200)
    vg = jax.jit(jax.value_and_grad(lambda v, tau: soft_quantile(v, 0.9, tau)))
    q = float(vg(x, 1e-3)[0])
    assert q == pytest.approx(np.quantile(x, 0.9), abs=0.02)
    g = np.asarray(vg(x, 0.05)[1])
    assert g.sum() == pytest.approx(1.0)  # shifting all draws shifts the quantile
    e = np.zeros_like(x)
    e[3] = 1e-5
    fd = (float(vg(x + e, 0.05)[0]) - float(vg(x - e, 0.05)[0])) / 2e-5
    assert g[3] == pytest.approx(fd, rel=1e-5, abs=1e-9)


# --- schedules -----------------------------------------------------------------------------------
P0 = Params(0.9, 17.0, 9.0, 30.0, 12.5)
T_OUT = np.array([0.5, 2.0, 4.0, 7.0, 10.0, 16.0])


def test_constant_schedule_is_constant_solution():
    import equinox as eqx

    dm = DryingMap()
    exact = solve_exact(dm.kinetics(P0, 30.0, 0.3, 1.5, R=8.0), T_OUT)
    run = eqx.filter_jit(
        lambda T, RH: (
            solve_schedule_exact(
                P0, Schedule.equal_steps(10.0, T, RH, 1.5), T_OUT, dmap=dm, R=8.0
            ).field
        )
    )
    np.testing.assert_allclose(run(np.full(3, 30.0), np.full(3, 0.3)), exact.field, atol=1e-12)


def test_schedule_diffrax_matches_exact():
    """diffrax through the general surface history: constant schedule = constant solution,
    and a varying schedule = the exact piecewise propagator (one compilation)."""
    import equinox as eqx

    dm = DryingMap()

    op = radial_operator(16)  # any grid: both sides solve the same semi-discrete system

    @eqx.filter_jit
    def run(T, RH):
        s = Schedule.equal_steps(10.0, T, RH, 1.5)
        ref = solve_schedule_exact(P0, s, T_OUT, dmap=dm, R=8.0, op=op).field
        return solve_schedule(P0, s, T_OUT, dmap=dm, R=8.0, op=op, rtol=1e-9, atol=1e-12).field, ref

    const, _ = run(np.full(3, 30.0), np.full(3, 0.3))
    exact = solve_exact(dm.kinetics(P0, 30.0, 0.3, 1.5, R=8.0), T_OUT, op)
    np.testing.assert_allclose(const, exact.field, atol=1e-7)
    varying, ref = run(np.array([15.0, 30.0, 40.0]), np.array([0.6, 0.3, 0.2]))
    np.testing.assert_allclose(varying, ref, atol=1e-7)
    assert np.abs(varying - const).max() > 1e-2  # the schedule does change the kinetics


def test_schedule_refuses_no_drying_step():
    with pytest.raises(UserError, match="does not dry"):
        Schedule.equal_steps(6.0, [20.0, 20.0], [0.4, 0.76])


# --- gradients vs finite differences -------------------------------------------------------
def test_gradient_min_time(mintime):
    g = fd_check(mintime, np.array([0.3, -0.4]))
    assert g[0] < -1e-3 and g[1] > 1e-3  # warmer and drier is faster


def test_gradient_max_strength(draws):
    pr = DesignProblem(
        draws, DesignSpace(("RH", "R", "time"), fixed={"time": 6.0}), "max-strength", prob=0.9
    )
    # Past onset (the strength quantile) and before it (the extension below onset).
    assert np.abs(fd_check(pr, np.array([-0.5, -0.3, 1.0]))).min() > 1e-4
    g = fd_check(pr, np.array([0.2, 0.3, -1.0]))  # before onset R does not matter yet
    assert abs(g[0]) > 1e-4 and abs(g[2]) > 1e-4 and abs(g[1]) < 1e-12


def test_gradient_uniform_with_constraint(draws):
    pr = DesignProblem(
        draws, DesignSpace(("T", "RH"), fixed={"time": 6.0}), "uniform", target_ratio=3.0, prob=0.8
    )
    u = np.array([-1.0, 1.5])  # a point where the strength penalty is active
    assert float(value_and_grad(pr, u)[0]) > 1.0
    assert np.abs(fd_check(pr, u)).min() > 1e-3


def test_gradient_schedule(draws):
    pr = DesignProblem(
        draws,
        DesignSpace(("RH",), fixed={"time": 8.0}, steps=3),
        "min-time",
        target_ratio=TARGET,
        prob=0.9,
    )
    g = fd_check(pr, np.array([0.4, -0.2, 0.1]))
    assert np.all(g > 1e-4)  # more humid in any step is slower


# --- optimiser ------------------------------------------------------------------------------------
def test_optimum_matches_grid_search(mintime, optimum):
    n = 21
    grid = grid_search(mintime, n=n)
    res = optimum
    assert res.converged and res.in_bounds
    # Within one grid cell of the brute-force optimum, and no worse than it.
    for name, key in (("T", "T_C"), ("RH", "RH")):
        lo, hi = mintime.space.bounds[name]
        assert abs(res.design[key] - grid["design"][name]) <= (hi - lo) / (n - 1)
    # The sigmoid keeps the optimiser a hair inside a bound, hence the 1e-4 slack.
    assert min(res.loss_history) <= grid["loss"] + 1e-4
    rep = res.report
    assert rep["constraints"][0]["holds"] and rep["constraints"][0]["value"] >= 0.9
    assert rep["value"] < res.reference["value"]  # faster than the calibration's conditions
    assert rep["band"][0] <= rep["band"][1] <= rep["band"][2]


def test_interior_optimum_matches_grid_search(draws):
    """A two-variable case whose optimum is interior (docs/design.md §5, "interior check").

    Min-time alone runs to the bounds (drier air and more flow are always faster), so a
    linear conditioning cost (eq. O8) on dry air and on air flow sets a trade-off: the
    optimum is where the marginal gain in ln t equals the cost. The optimiser must find it
    within one grid cell of the brute force, at least 2 cells away from every bound.
    """
    n = 21
    cost = {"RH": -2.5, "flow": 0.4}
    pr = DesignProblem(
        draws,
        DesignSpace(("RH", "flow")),
        "min-time",
        target_ratio=TARGET,
        prob=0.9,
        cost=cost,
        n_nodes=32,  # both sides minimise the same loss; a coarser MOL grid compiles faster
    )
    res = optimize_design(pr, progress=False)
    grid = grid_search(pr, n=n)
    assert res.converged and res.in_bounds
    (rh_lo, rh_hi), (f_lo, f_hi) = pr.space.bounds["RH"], pr.space.bounds["flow"]
    # Cells in grid units: RH on a linear grid, flow on a log grid (as the bijector, eq. O1).
    to_cells = {
        "RH": lambda v: (v - rh_lo) / ((rh_hi - rh_lo) / (n - 1)),
        "flow": lambda v: np.log(v / f_lo) / (np.log(f_hi / f_lo) / (n - 1)),
    }
    opt = {"RH": res.design["RH"], "flow": res.design["flow"]}
    for name, cells in to_cells.items():
        c_opt, c_grid = cells(opt[name]), cells(grid["design"][name])
        assert abs(c_opt - c_grid) <= 1.0, (name, c_opt, c_grid)
        for c in (c_opt, c_grid):
            assert 2.0 <= c <= n - 1 - 2.0, (name, c)  # interior: >= 2 cells from each bound
    assert min(res.loss_history) <= grid["loss"] + 1e-9  # no worse than the best node
    # Without the cost the same grid's optimum is the fast corner (RH 0.1, flow 4): the
    # interior optimum is the trade-off's, not the bounds'.
    rh = np.asarray(grid["grid"]["RH"])[:, None]
    fl = np.asarray(grid["grid"]["flow"])[None, :]
    free = grid["losses"] - cost["RH"] * rh - cost["flow"] * fl
    assert np.unravel_index(np.argmin(free), free.shape) == (0, n - 1)
    rep = res.report
    print(  # shown with pytest -s -n 0: the numbers quoted in docs/design.md §5
        f"\ninterior: optimiser RH {opt['RH']:.4f}, flow {opt['flow']:.4f} "
        f"(cells {to_cells['RH'](opt['RH']):.2f}, {to_cells['flow'](opt['flow']):.2f}; "
        f"{res.iterations} steps, loss {min(res.loss_history):.6f}, t_0.9 {rep['value']:.3f} h, "
        f"P {rep['constraints'][0]['value']:.3f}); grid RH {grid['design']['RH']:.4f}, "
        f"flow {grid['design']['flow']:.4f} (loss {grid['loss']:.6f}); cell RH "
        f"{(rh_hi - rh_lo) / (n - 1):.4f}, flow x{(f_hi / f_lo) ** (1 / (n - 1)):.4f}"
    )
    assert rep["constraints"][0]["holds"]
    assert rep["loss"] == pytest.approx(np.log(rep["soft_value"]) + rep["cost"])


def test_bounds_respected(mintime, optimum):
    sp = mintime.space
    for u in (np.full(2, 1e3), np.full(2, -1e3), np.array([50.0, -50.0])):
        x = sp.to_physical(u)
        assert sp.in_bounds({k: np.asarray(v) for k, v in x.items()})
    T, RH = optimum.design["T_C"], optimum.design["RH"]
    assert 10.0 <= T <= 40.0 and 0.10 <= RH <= 0.70
    np.testing.assert_allclose(
        sp.to_physical(sp.to_unconstrained({"T": 25.0, "RH": 0.3}))["T"], [25.0]
    )


def test_bounds_reaching_water_activity_are_refused():
    with pytest.raises(UserError, match=r"RH 0.76 ≥ water activity .* a_w\(40 °C\)=0.750"):
        DesignSpace(("T", "RH"), bounds={"RH": (0.2, 0.76)})
    with pytest.raises(UserError, match="does not dry"):
        DesignSpace(("T",), fixed={"RH": 0.752}, bounds={"T": (10.0, 40.0)})
    with pytest.raises(UserError, match="lo < hi"):
        DesignSpace(("T",), bounds={"T": (30.0, 20.0)})


# --- CLI ---------------------------------------------------------------------------------
def test_cli_round_trip(post_path, tmp_path, optimum, capsys):
    out = tmp_path / "d" / "design.json"
    rc = main(
        [
            "design",
            "--posterior",
            str(post_path),
            "--objective",
            "min-time",
            "--target-ratio",
            "10",
            "--prob",
            "0.9",
            "--vary",
            "T,RH",
            "--draws",
            str(N_DRAWS),
            "--out",
            str(out),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert (out.parent / "design.png").stat().st_size > 1000
    assert res["design"]["T_C"] == pytest.approx(optimum.design["T_C"], abs=1e-6)
    assert res["report"]["constraints"][0]["holds"] is True
    assert res["iterations"] == optimum.iterations and res["converged"] is True
    assert res["settings"]["series"] == "s1" and res["settings"]["vary"] == ["T", "RH"]
    assert "drying time" in capsys.readouterr().out
    page = (out.parent / "design.html").read_text()  # the design's page, self-contained
    assert 'id="fig-design" src="data:image/png;base64,' in page
    assert f"{res['design']['T_C']:.4g}" in page and "http" not in page.split("<body>")[1]


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--vary", "RH", "--bounds", "RH=0.2:0.8"], "does not dry"),
        (["--vary", "T", "--fix", "RH=0.80"], "does not dry"),
        (["--vary", "T,XX"], "unknown variable"),
        (["--objective", "fastest"], "--objective must be one of"),
        (["--target-kpa", "5", "--target-ratio", "3"], "at most one"),
        (["--cost", "XX=1"], "--cost: expected NAME=VALUE"),
    ],
)
def test_cli_errors(post_path, tmp_path, capsys, args, msg):
    out = tmp_path / "x.json"
    base = ["design", "--posterior", str(post_path), "--out", str(out), "--draws", "4"]
    if "--target-kpa" not in args:
        base += ["--target-ratio", "10"]
    rc = main(base + args)
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and err.startswith("error: ") and err.count("\n") == 1
    assert not out.exists()
