"""Design on a flux-law posterior (docs/design.md §11, eqs. D9, SC4, E5; issue 10).

The posteriors here are hand-made (SYNTHETIC draws written with ArviZ, not a calibration):
a few draws of ``i_T, D, h, k`` of one series at 20 °C / 43 % RH (independent series),
and a conditions hierarchy whose ``h`` follows eq. H6.

Compile budget: the gradient check and the CLI round trip share one problem structure
(max-strength over a 2-step RH schedule, the posterior's 8-cell grid), so the CLI's loss
and gradient are compiled once; the schedule's reference is SciPy's ``expm`` (no compile).
"""

import json
import warnings

import equinox as eqx
import jax
import numpy as np
import pytest
import scipy.linalg
from test_design import fd_check

from cembond_jax import Params, UserError, radial_operator, simulate
from cembond_jax.calibration import posterior_from_idata, read_posterior
from cembond_jax.calibration._hierarchy import Conditions, map_kinetics_draws
from cembond_jax.cli import main
from cembond_jax.design import (
    DesignProblem,
    DesignSpace,
    DryingMap,
    Schedule,
    flux_schedule_clock,
    load_posterior,
    solve_schedule_exact,
)
from cembond_jax.design._eig import eig_model
from cembond_jax.design._posterior import select_draws
from cembond_jax.kinetics import FluxSurface

N_DRAWS = 4
N_NODES = 8
X = {"T": 30.0, "RH": 0.3, "flow": 1.5, "R": 8.0}  # a design point away from the reference


def _az():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    return az


def flux_idata(n_draw=16, seed=2):
    rng = np.random.default_rng(seed)
    sh = (1, n_draw)
    post = {"i_T": rng.uniform(0.85, 0.92, sh), "k": rng.uniform(25.0, 40.0, sh),
            "D_mm2_per_h": rng.lognormal(np.log(17.0), 0.15, sh + (1,)),
            "h_mm_per_h": rng.lognormal(np.log(2.0), 0.1, sh + (1,)),
            "sigma_L_kPa": rng.uniform(0.8, 1.2, sh),
            "sigma_Ic": np.full(sh + (1,), 0.01), "sigma_log": np.full(sh, 0.15),
            "clock_sd": np.full(sh, 0.05), "outlier_frac": np.full(sh, 0.05)}
    return _az().from_dict(
        posterior=post, coords={"series": ["s1"]},
        dims={v: ["series"] for v in ("D_mm2_per_h", "h_mm_per_h", "sigma_Ic")},
        attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43, "surface": "flux", "n_nodes": N_NODES,
               "synthetic": 1, "clock_nodes": 3})


@pytest.fixture(scope="module")
def post_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("flux_post") / "posterior.nc"
    flux_idata().to_netcdf(str(path))
    return path


@pytest.fixture(scope="module")
def draws(post_path):
    return load_posterior(post_path, n_draws=N_DRAWS, seed=0)


def _design(space, x):
    return space.complete({k: np.atleast_1d(np.asarray(v, float)) if k in ("T", "RH") else
                           np.asarray(v, float) for k, v in x.items()})


@eqx.filter_jit
def _fields(pr, x, t):
    """Each draw's nodal fields under design ``x``, as the design's objectives see them."""
    return pr.over_draws(lambda p, dm, **h: pr.fields(p, x, t, dm, **h), x)


@jax.jit
def _simulated_arrays(i_T, D, R, h, t):
    def one(i_T, D, R, h):
        return simulate(Params(i_T=i_T, D=D, R=R), t, surface=FluxSurface(h),
                        n_nodes=N_NODES).field

    return jax.vmap(one)(i_T, D, R, h)


def _simulated(p, h, t):
    """The reference: ``simulate`` with the flux law, per draw (one compilation for the
    shapes (N_DRAWS,), (5,) of every test here)."""
    n = np.shape(h)[0]
    arr = lambda v: np.broadcast_to(np.asarray(v, float), (n,))  # noqa: E731
    return _simulated_arrays(arr(p.i_T), arr(p.D), arr(p.R), arr(h), np.asarray(t, float))


T_OUT = np.array([0.5, 2.0, 5.0, 9.0, 16.0])


def test_constant_conditions_are_the_flux_law_at_the_mapped_h_and_D(draws):
    """Eq. D9: at constant conditions each draw's kinetics are ``simulate(...,
    surface=FluxSurface(h))`` with ``h`` by the drive and ``D`` by the diffusion factor."""
    assert draws.surface == "flux" and draws.params.t_T is None
    pr = DesignProblem(draws, DesignSpace(("T",), fixed={"time": 8.0}), "max-strength")
    x = _design(pr.space, {**X, "time": 8.0})
    got = np.asarray(_fields(pr, x, T_OUT))
    dm = DryingMap()
    q = dm.kinetics(draws.params, X["T"], X["RH"], X["flow"], X["R"])
    h = dm.transfer_coefficient(draws.h, X["T"], X["RH"], X["flow"])
    np.testing.assert_allclose(got, _simulated(q, h, T_OUT), rtol=0, atol=1e-10)
    # h follows the drive (×(J/J_ref)^γ, γ = 1), D the vapour diffusivity only
    np.testing.assert_allclose(h / draws.h, float(dm.rate_factor(30.0, 0.3, 1.5)), rtol=1e-14)
    np.testing.assert_allclose(q.D / draws.params.D, float(dm.diffusion_factor(30.0, 0.3)))


def test_schedule_propagator_equals_the_piecewise_nodal_system():
    """Eqs. SC4, E5 against the nodal MOL system M6 in hours, stepped piece by piece by
    SciPy's matrix exponential (``Bi_k``, ``D_k`` from the map by hand: no clock, no
    eigenbasis)."""
    p = Params(i_T=0.9, D=17.0, R=12.5)
    h0, R, flow = 2.0, 8.0, 1.5
    dm = DryingMap(d_law="vapour_pressure")
    op = radial_operator(N_NODES)  # any grid: both sides solve the same semi-discrete system
    V = 0.5 * np.asarray(op.weights)
    t = np.array([0.7, 3.0, 3.5, 6.0, 7.9, 12.0])
    run = eqx.filter_jit(lambda s: solve_schedule_exact(p, s, t, dmap=dm, R=R, op=op,
                                                        h=h0).field)

    factors = jax.jit(lambda T, RH: (dm.diffusion_factor(T, RH, flow),
                                     dm.rate_factor(T, RH, flow)))
    # eq. M1's conductances ρ_{j+1/2}/h = j + 1/2 on the N + 1 nodes, no imposed node
    c = np.arange(op.n) + 0.5
    K0 = np.diag(c, 1) + np.diag(c, -1) - np.diag(np.r_[0.0, c] + np.r_[c, 0.0])

    def ref(T, RH, t_end):
        f_D, f_h = (np.asarray(f) for f in factors(np.array(T), np.array(RH)))
        D_k, h_k = 17.0 * f_D, h0 * f_h
        w, t0 = np.ones(op.n + 1), 0.0  # 1 − u, from u = 0
        for k, t1 in enumerate((3.0, 6.0, np.inf)):  # equal steps over 9 h, the last held
            Kb = K0.copy()
            Kb[-1, -1] -= h_k[k] * R / D_k[k]
            w = scipy.linalg.expm(Kb / V[:, None] * D_k[k] / R**2 * (min(t_end, t1) - t0)) @ w
            if t_end <= t1:
                return 1.0 - w
            t0 = t1

    fields = {}
    for T, RH in (([15.0, 35.0, 25.0], [0.6, 0.2, 0.4]), ([25.0] * 3, [0.4] * 3)):
        fields[T[0]] = got = np.asarray(run(Schedule.equal_steps(9.0, T, RH, flow)))
        expect = np.array([ref(T, RH, tt) for tt in t])
        np.testing.assert_allclose(got, expect, rtol=0, atol=1e-8)
        assert np.abs(got - expect).max() < 1e-11
    assert np.abs(fields[15.0] - fields[25.0]).max() > 1e-2  # the schedule matters


def _schedule_problem(draws):
    """The structure the CLI test builds too (max-strength at 8 h over a 2-step RH
    schedule, the CLI's default map)."""
    space = DesignSpace(("RH",), fixed={"T": 20.0, "RH": 0.43, "R": 12.5, "flow": 1.0,
                                        "time": 8.0}, steps=2)
    return DesignProblem(draws, space, "max-strength", prob=0.9,
                         dmap=DryingMap(20.0, 0.43, 1.0, 1.0, "vapour"), cost={})


def test_gradient_of_a_flux_schedule_design(draws):
    """The gradient through the per-step eigenbases (eq. E5) equals finite differences."""
    pr = _schedule_problem(draws)
    g = fd_check(pr, np.array([0.3, -0.5]))
    assert np.all(g > 1e-4)  # more humid air in either step: less strength at 8 h


def test_cli_round_trip_records_the_surface_law(post_path, draws, tmp_path, capsys):
    out = tmp_path / "d" / "design.json"
    rc = main(["design", "--posterior", str(post_path), "--objective", "max-strength",
               "--vary", "RH", "--time", "8", "--schedule-steps", "2", "--draws",
               str(N_DRAWS), "--iters", "15", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(out.read_text())
    assert res["settings"]["surface"] == "flux"
    assert res["settings"]["mapping"]["surface_parameter"] == "h (eq. D9)"
    assert "flux surface law" in cap.out and "strength ratio" in cap.out
    assert (out.parent / "design.png").stat().st_size > 1000
    assert "flux" in (out.parent / "design.html").read_text()
    # the optimum's strength is what the API gives at that design
    pr = _schedule_problem(draws)
    assert res["report"]["value"] >= res["reference"]["value"]
    x = {"RH": np.asarray(res["design"]["RH"]), "T": np.full(2, 20.0), "time": 8.0}
    assert pr.report(x)["value"] == pytest.approx(res["report"]["value"], rel=1e-9)


def test_flux_errors_are_one_line(post_path, tmp_path, capsys):
    out = tmp_path / "x.json"
    rc = main(["design", "--posterior", str(post_path), "--target-ratio", "5", "--solver",
               "diffrax", "--draws", "4", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "exact propagator only" in err and err.count("\n") == 1
    rc = main(["design", "--posterior", str(post_path), "--objective", "next-experiment",
               "--budget", "2", "--target", "i_T,t_T", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "i_T, D, h, k, sigma_L" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.fixture(scope="module")
def eig(post_path):
    return eig_model(read_posterior(post_path), n_draws=N_DRAWS, seed=0)


def test_next_experiment_block_holds_h(post_path, eig):
    """Eq. X1 under the flux law: ``ln h`` in place of ``ln t_T``."""
    assert eig.names == ("i_T", "D", "h", "k", "sigma_L") and eig.surface == "flux"
    np.testing.assert_allclose(np.exp(np.asarray(eig.theta[:, 2])),
                               np.asarray(load_posterior(post_path, n_draws=N_DRAWS).h))


@pytest.mark.slow
def test_next_experiment_curves_are_the_flux_law(eig):
    """The next experiment's curves are the flux law's (the calibration's forward with
    ``surface="flux"``) at the clock nodes."""
    model = eig
    t = T_OUT
    I, _ = eqx.filter_jit(jax.vmap(lambda th: model.curves(th, t)))(model.theta)
    p = model.physical(model.theta)
    tk = (t[:, None] * np.exp(model.tau * np.asarray(model.nodes))).T  # (K, T)
    ref = np.stack([np.asarray(_simulated(Params(p["i_T"], p["D"], R=12.5), p["h"], tk[k]))
                    @ np.asarray(radial_operator(N_NODES).weights) for k in range(3)], -1)
    np.testing.assert_allclose(np.asarray(I), ref, rtol=0, atol=1e-10)


# --- the conditions hierarchy (eq. H6) ---------------------------------------------------
SERIES = {"a": {"T_C": 20.0, "RH": 0.30, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5,
                "material": "glass beads"},
          "b": {"T_C": 35.0, "RH": 0.55, "flow": 2.0, "w_L": 0.07, "R_mm": 12.5,
                "material": "glass beads"}}
REF = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "w_L": 0.05, "R_mm": 12.5}


def _cond(rows: dict) -> Conditions:
    col = lambda k: np.array([r[k] for r in rows.values()])  # noqa: E731
    return Conditions(series=tuple(rows), T_C=col("T_C"), RH=col("RH"), flow=col("flow"),
                      w_L=col("w_L"), R_mm=col("R_mm"), material=np.zeros(len(rows), np.int32),
                      materials=("glass beads",))


def hier_idata(n_draw=6, seed=5):
    """Flux-law map coefficients per draw, no series spread: each series' ``D``, ``h`` are
    the map's (eqs. H1, H6)."""
    rng = np.random.default_rng(seed)
    sh = (1, n_draw)
    coef = {"D0_mm2_per_h": rng.lognormal(np.log(20.0), 0.1, sh + (1,)),
            "h0_mm_per_h": rng.lognormal(np.log(2.0), 0.1, sh + (1,)),
            "gamma": rng.uniform(0.6, 1.0, sh), "water_exp": rng.uniform(0.8, 1.2, sh),
            "sd_log_D": np.zeros(sh), "sd_log_h": np.zeros(sh)}
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in coef.items()}
    D, h = map_kinetics_draws(flat, _cond(SERIES), {"z_h": np.zeros((n_draw, 2))},
                              d_law="vapour_pressure")
    D, h = (np.asarray(v).reshape(sh + (2,)) for v in (D, h))
    post = {"i_T": rng.uniform(0.86, 0.9, sh), "k": rng.uniform(30.0, 40.0, sh),
            "D_mm2_per_h": D, "h_mm_per_h": h, "z_D": np.zeros(sh + (2,)),
            "z_h": np.zeros(sh + (2,)), **coef}
    dims = {"D_mm2_per_h": ["series"], "h_mm_per_h": ["series"], "z_D": ["series"],
            "z_h": ["series"], "D0_mm2_per_h": ["material"], "h0_mm_per_h": ["material"]}
    conditions = {"materials": ["glass beads"], "reference": REF, "series": SERIES}
    return _az().from_dict(
        posterior=post, coords={"series": list(SERIES), "material": ["glass beads"]},
        dims=dims, attrs={"R_mm": 12.5, "T_C": 20.0, "RH": 0.43, "n_nodes": N_NODES,
                          "synthetic": 1, "hierarchy": "conditions", "surface": "flux",
                          "d_law": "vapour_pressure", "conditions": json.dumps(conditions)})


def test_hierarchy_designs_with_h_from_the_calibrated_map():
    """A new series (eq. H4 at no spread) designed at another condition: each draw's
    diffusion clock and Biot number (eq. SC4) are those of ``D`` and ``h`` from
    ``map_kinetics`` (eqs. H1, H6) at that condition, with the draw's own γ."""
    post = posterior_from_idata(hier_idata(), source="fake")
    assert post.surface == "flux"
    target = {"T_C": X["T"], "RH": X["RH"], "flow": X["flow"], "w_L": 0.07, "R_mm": 12.5,
              "material": "glass beads"}
    coef = {k: np.asarray(v) for k, v in post.hierarchy["draws"].items()}
    d = select_draws(post, n_draws=N_DRAWS, seed=1,
                     condition={"w_L": 0.07, "material": "glass beads"})
    pr = DesignProblem(d, DesignSpace(("T",), fixed={"time": 8.0}), "max-strength")
    x = _design(pr.space, {**X, "R": 12.5, "time": 8.0})
    rate, biot = eqx.filter_jit(lambda pr, x: pr.over_draws(
        lambda p, dm, h: flux_schedule_clock(p, h, pr.schedule(x), dm, x["R"])[:2], x))(pr, x)
    j = [int(np.flatnonzero(coef["gamma"] == g)[0]) for g in np.asarray(d.gamma)]
    D, h = map_kinetics_draws({k: v[j] for k, v in coef.items()}, _cond({"new": target}),
                              {"z_h": np.zeros((N_DRAWS, 1))}, d_law="vapour_pressure")
    np.testing.assert_allclose(np.asarray(rate.betas)[:, 0], D[:, 0] / 12.5**2, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(biot)[:, 0], h[:, 0] * 12.5 / D[:, 0], rtol=1e-13)


def test_reading_a_flux_posterior_keeps_h(post_path):
    post = read_posterior(post_path)
    d = select_draws(post, n_draws=3, seed=0)
    assert d.h.shape == (3,) and set(np.asarray(d.h)) <= set(post.h[:, 0])
    with pytest.raises(UserError, match="needs either --series"):
        select_draws(posterior_from_idata(hier_idata(), source="fake"), n_draws=2)


@pytest.mark.slow
def test_next_experiment_cli_on_a_flux_posterior(post_path, tmp_path, capsys):
    """The next experiment on the flux law: ranked candidates with finite gains, the
    surface and the block (``h``) recorded; ``--target design`` through the flux design."""
    for target in ("params", "design"):
        out = tmp_path / f"next-{target}.json"
        rc = main(["design", "--objective", "next-experiment", "--posterior", str(post_path),
                   "--budget", "2", "--target", target, "--target-ratio", "5", "--draws", "4",
                   "--mc-draws", "16", "--iters", "5", "--starts", "1", "--figure", "none",
                   "--out", str(out)])
        assert rc == 0, capsys.readouterr().err
        res = json.loads(out.read_text())
        assert res["surface"] == "flux" and res["target_parameters"][2] == "h"
        assert all(np.isfinite(c["mc_gain"]) for c in res["candidates"])


@pytest.mark.slow
def test_schedule_propagator_equals_diffrax_on_the_piecewise_system():
    """Eq. E5 against diffrax (Kvaerno5, nodal, steps to the breaks) on the same piecewise
    MOL system M6 in hours (the default suite checks it against SciPy's expm)."""
    import diffrax
    import jax.numpy as jnp

    p = Params(i_T=0.9, D=17.0, R=12.5)
    h0, R, flow = 2.0, 8.0, 1.5
    dm = DryingMap(d_law="vapour_pressure")
    op = radial_operator(16)
    T, RH = np.array([15.0, 35.0, 25.0]), np.array([0.6, 0.2, 0.4])
    sched = Schedule.equal_steps(9.0, T, RH, flow)
    t = np.array([0.7, 3.0, 3.5, 6.0, 7.9, 12.0])
    got = np.asarray(solve_schedule_exact(p, sched, t, dmap=dm, R=R, op=op, h=h0).field)
    D_k = 17.0 * dm.diffusion_factor(T, RH, flow)
    Bi_k = h0 * dm.rate_factor(T, RH, flow) * R / D_k
    V = 0.5 * op.weights
    c = jnp.arange(op.n) + 0.5
    K0 = jnp.diag(c, 1) + jnp.diag(c, -1) - jnp.diag(jnp.r_[0.0, c] + jnp.r_[c, 0.0])
    eN = jnp.zeros(op.n + 1).at[-1].set(1.0)
    breaks = jnp.array([3.0, 6.0])

    def rhs(tt, u, args):
        k = jnp.searchsorted(breaks, tt, side="right")
        Bi = Bi_k[k]
        return D_k[k] / R**2 * ((K0 @ u - Bi * eN * u) + Bi * eN) / V

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Kvaerno5(), t0=0.0, t1=float(t[-1]), dt0=1e-4,
        y0=jnp.zeros(op.n + 1), saveat=diffrax.SaveAt(ts=jnp.asarray(t)),
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-13, jump_ts=breaks),
        max_steps=100_000)
    np.testing.assert_allclose(got, np.asarray(sol.ys), rtol=0, atol=1e-8)
    print(f"\nE5 vs diffrax: max |du| = {np.abs(got - np.asarray(sol.ys)).max():.2e}")  # -s


@pytest.mark.slow
def test_gradient_of_min_time_on_the_flux_law(draws):
    """min-time (eq. O3: crossing times by bisection and the implicit-function step) over
    constant (T, RH) on the flux law: gradient = finite differences."""
    pr = DesignProblem(draws, DesignSpace(("T", "RH")), "min-time", target_ratio=5.0)
    g = fd_check(pr, np.array([0.3, -0.4]))
    assert g[0] < -1e-3 and g[1] > 1e-3  # warmer and drier is faster
