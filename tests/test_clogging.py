"""Pore-clogging diffusion (docs/model.md eqs. K11, M8, M9): the nonlinear MOL system,
with a prescribed surface (K2) and with the flux law (K8).

One small grid (N = 16) and, for each surface law, one jitted function of the parameters
(prescribed: x = (D₀, t_T, i_max, m); flux: x = (D₀, h, i_max, m, i_T)), compiled once for
the module. The independent references: the exact propagators of the constant-D systems
at m = 0 (E1; the flux law's E3, itself checked against Crank's series in test_flux.py),
a SciPy BDF solve of the flux system written in NumPy for m > 0, central differences for
the gradients.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cembond_jax as cj
from cembond_jax.kinetics import (
    CloggingDiffusion,
    DirichletClosure,
    ExponentialSurface,
    FluxSurface,
    PiecewiseRateSurface,
    RobinClosure,
    mol_clogging,
    robin_matrix,
    solve_diffrax,
)
from cembond_jax.kinetics._clogging import (
    FIRST_STEP,
    _Grid,
    _rhs,
    geometric_steps,
    surface_flux,
)

N = 16
I_T, R = 0.92, 12.5
TIMES = jnp.linspace(0.25, 24.0, 13)
X0 = np.array([25.0, 8.0, 1.5, 2.0])  # D₀ (mm²/h), t_T (h), i_max, m
TIGHT = dict(rtol=1e-10, atol=1e-13)


def _model(x):
    p = cj.Params(i_T=I_T, D=x[0], t_T=x[1], R=R)
    return p, ExponentialSurface(p.beta), CloggingDiffusion(x[2], x[3])


def _index(x):
    p, surface, law = _model(x)
    return mol_clogging(surface, TIMES, p.time_scale, law, cj.radial_operator(N), **TIGHT).I_c


@pytest.fixture(scope="module")
def index():
    return jax.jit(_index)


@pytest.fixture(scope="module")
def grad():
    return jax.jit(jax.grad(lambda x: jnp.sum(_index(x) ** 2)))


def test_m0_equals_constant_D_exact_propagator(index):
    # m = 0 is eq. K1: the exact propagator (E1) on the same grid is the independent answer.
    p = cj.Params(i_T=I_T, D=X0[0], t_T=X0[1], R=R)
    exact = cj.solve_exact(p, TIMES, cj.radial_operator(N)).I_c
    x = X0.copy()
    x[3] = 0.0
    assert np.max(np.abs(np.asarray(index(jnp.asarray(x))) - np.asarray(exact))) <= 1e-8


@pytest.mark.slow  # test_m0_equals_constant_D_exact_propagator stays default (CI budget)
def test_m0_through_the_cli_equals_exact_field_and_strength(tmp_path):
    # `cembond simulate --diffusion clogging --m 0` (diffrax, eq. M8) against the API's
    # exact path (E1, constant D): the curves and the profiles.
    from cembond_jax.cli import main

    p = cj.Params(i_T=I_T, D=X0[0], t_T=X0[1], k=7.0, R=R)
    ex = cj.simulate(p, TIMES, n_nodes=N)
    times = ",".join(f"{t:.17g}" for t in np.asarray(TIMES))
    out, prof = tmp_path / "c.csv", tmp_path / "p.csv"
    assert main(["simulate", "--iT", str(I_T), "--D", str(X0[0]), "--tT", str(X0[1]),
                 "--k", "7", "--R", str(R), "--n-nodes", str(N), "--times", times,
                 "--diffusion", "clogging", "--i-max", "1.5", "--m", "0",
                 "--rtol", str(TIGHT["rtol"]), "--atol", str(TIGHT["atol"]),
                 "--out", str(out), "--profile-times", times, "--profile-out", str(prof)]) == 0
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    field = np.loadtxt(prof, delimiter=",", skiprows=1)[:, 2].reshape(TIMES.size, N + 1)
    assert np.max(np.abs(field - np.asarray(ex.field))) <= 1e-8
    assert np.max(np.abs(rows[:, 1] - np.asarray(ex.I_c))) <= 1e-8
    assert np.max(np.abs(rows[:, 2] - np.asarray(ex.sigma_ratio))) <= 1e-6


def _assert_central_differences(g, loss, x0, rel, floor):
    """``g`` equals central differences of ``loss`` (steps ``rel · x0``) to 1e-4 of the
    largest component, and every component exceeds ``floor``: the check is not vacuous."""
    fd = np.empty(x0.size)
    for i in range(x0.size):
        step = rel * x0[i]
        xp, xm = x0.copy(), x0.copy()
        xp[i] += step
        xm[i] -= step
        fd[i] = (float(loss(jnp.asarray(xp))) - float(loss(jnp.asarray(xm)))) / (2 * step)
    assert np.all(np.abs(g - fd) <= 1e-4 * np.max(np.abs(fd))), (g, fd)
    assert np.all(np.abs(g) > floor), g


def test_gradients_vs_central_differences(index, grad):
    _assert_central_differences(np.asarray(grad(jnp.asarray(X0))),
                                lambda x: jnp.sum(index(x) ** 2), X0, 1e-4, 1e-3)


def test_forward_mode_equals_reverse_mode(grad):
    # the custom_jvp's tangent is linear in the inputs: jacfwd and grad must agree.
    jf = jax.jit(jax.jacfwd(lambda x: jnp.sum(_index(x) ** 2)))
    np.testing.assert_allclose(np.asarray(jf(jnp.asarray(X0))), np.asarray(grad(jnp.asarray(X0))),
                               rtol=1e-12, atol=1e-12)


def test_vector_field_conserves_mass():
    # Eq. M3: Σ_{j<N} w_j du_j/ds telescopes to 2 F_{N−1/2} at any state and any law.
    op = cj.radial_operator(N)
    p, surface, law = _model(X0)
    model = (DirichletClosure(surface), law, p.time_scale)
    y = np.random.default_rng(0).uniform(0.0, 0.9, N)
    for t in (0.5, 3.0, 12.0):
        du_ds = np.asarray(_rhs(t, jnp.asarray(y), model, _Grid.of(op))) * p.time_scale
        lhs = float(np.asarray(op.weights[:-1]) @ du_ds)
        assert lhs == pytest.approx(float(surface_flux(t, jnp.asarray(y), model, op)), rel=1e-12)


def test_interior_mass_is_integrated_surface_flux():
    # Integrated form: Σ_{j<N} w_j u_j(s) = ∫₀ˢ 2 F_{N−1/2} ds' on the solution itself.
    op = cj.radial_operator(N)
    p, surface, law = _model(X0)
    t = 6.0 * jnp.linspace(0.0, 1.0, 801) ** 3  # fine steps where the flux changes fast
    sol = mol_clogging(surface, t, p.time_scale, law, op, **TIGHT)
    model = (DirichletClosure(surface), law, p.time_scale)
    flux = np.asarray(jax.vmap(lambda t_, u: surface_flux(t_, u[:-1], model, op))(t, sol.field))
    s = np.asarray(t) / float(p.time_scale)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (flux[1:] + flux[:-1]) * np.diff(s))])
    mass = np.asarray(sol.field[:, :-1]) @ np.asarray(op.weights[:-1])
    assert np.max(np.abs(mass - integral)) <= 1e-6
    assert mass[-1] > 0.3


def test_drying_slows_monotonically_as_m_grows(index):
    curves = []
    for m in (0.0, 0.5, 1.0, 2.0, 4.0):
        x = X0.copy()
        x[3] = m
        curves.append(np.asarray(index(jnp.asarray(x))))
    curves = np.array(curves)
    assert np.all(np.diff(curves, axis=0) < 0.0)
    assert np.all(np.diff(curves, axis=1) > 0.0)  # and each curve still rises in time


def test_clogging_law_checks_and_exact_refuses():
    with pytest.raises(cj.UserError, match="i_max"):
        CloggingDiffusion(1.0, 2.0)
    with pytest.raises(cj.UserError, match="m must be"):
        CloggingDiffusion(1.5, -0.5)
    with pytest.raises(cj.UserError, match="solver='diffrax'"):
        cj.simulate(cj.Params(i_T=I_T, D=25.0, t_T=8.0), TIMES,
                    diffusion=CloggingDiffusion(1.5, 2.0))
    with pytest.raises(cj.UserError, match="diffusion must be one of"):
        cj.kinetics.diffusion_law("sticky")


def test_fixed_steps_converge_to_the_adaptive_solve(index):
    """``mol_clogging(steps=n)`` (a measured option of benchmarks/bench_diffrax.py): Kvaerno5
    on the geometric grid converges to the tight adaptive solve as the steps grow (order ≥ 3
    between 20 and 40 steps), and the grid is what its docstring says."""
    g = geometric_steps(30)
    assert g[0] == 0.0 and g[-1] == 1.0 and np.all(np.diff(g) > 0)
    np.testing.assert_allclose(g[1], FIRST_STEP, rtol=1e-9)
    assert np.all(np.diff(g, 2) > 0)  # each step longer than the last
    np.testing.assert_allclose(geometric_steps(4, 0.25), np.linspace(0, 1, 5))
    ref = np.asarray(index(jnp.asarray(X0)))
    p, surface, law = _model(X0)
    err = []
    for n in (20, 40):
        I = mol_clogging(surface, TIMES, p.time_scale, law, cj.radial_operator(N), steps=n).I_c
        err.append(np.max(np.abs(np.asarray(I) - ref)))
    assert err[1] < 1e-4 and err[0] / err[1] > 2**3, err
    np.testing.assert_array_equal(geometric_steps(1), [0.0, 1.0])
    for bad, match in ((dict(steps=0), "steps must be"), (dict(steps=2.5), "integer"),
                       (dict(steps=True), "integer"), (dict(steps=10, first=0.5), "first")):
        with pytest.raises(cj.UserError, match=match):
            geometric_steps(bad["steps"], bad.get("first", FIRST_STEP))
    jumps = PiecewiseRateSurface(jnp.asarray([4.0]), jnp.asarray([0.3, 0.1]))
    with pytest.raises(cj.UserError, match="without jumps"):
        mol_clogging(jumps, TIMES, p.time_scale, law, cj.radial_operator(N), steps=20)


def test_forward_solves_diffrax_series_one_after_another_as_vmap_would():
    """``calibration._model.forward`` maps the series one after another on the diffrax path
    (``lax.map``: cheaper than a vmapped loop, benchmarks/README.md); the curves are those of
    the vmapped per-series solves."""
    from cembond_jax.calibration._model import forward, simulate_series

    t = TIMES[:6]
    D, x = jnp.asarray([20.0, 30.0]), jnp.asarray([8.0, 6.0])
    opts = dict(R_mm=R, n_nodes=N, smoothing=0.01, solver="diffrax")
    law = CloggingDiffusion(1.5, 2.0)
    I, r, _, ok = jax.jit(lambda D: forward(0.9, D, x, 20.0, t, diffusion=law, **opts))(D)
    sims = jax.jit(jax.vmap(lambda D_s, x_s: simulate_series(
        0.9, D_s, x_s, 20.0, t, law="field", surface="dirichlet", diffusion=law, **opts)))(D, x)
    assert bool(np.all(ok))
    np.testing.assert_allclose(I, sims.I_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r, sims.sigma_ratio, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ with the flux law (K8)

XF = np.array([25.0, 2.0, 1.5, 2.0, I_T])  # D₀ (mm²/h), h (mm/h), i_max, m, i_T


def _flux(x, **options):
    p = cj.Params(i_T=x[4], D=x[0], R=R)
    return solve_diffrax(p, TIMES, cj.radial_operator(N), surface=FluxSurface(x[1]),
                         diffusion=CloggingDiffusion(x[2], x[3]), **{**TIGHT, **options})


def _flux_loss(x, **options):
    sol = _flux(x, **options)
    return jnp.sum(sol.I_c**2) + 0.1 * sol.t_onset + sol.I_onset


@pytest.fixture(scope="module")
def flux_loss():
    return jax.jit(_flux_loss)


@pytest.mark.slow  # ~35 s (the flux system's diffrax compile): the CI budget; the paper's
# law at m = 0 (test_m0_equals_constant_D_exact_propagator) stays default
def test_flux_m0_equals_exact_robin_propagator():
    # m = 0 is the constant-D flux system (M6): its eigen propagator (E3, E4, K10) is the
    # independent answer, field, onset and both strength laws.
    x = XF.copy()
    x[3] = 0.0
    sol = _flux(x)
    p = cj.Params(i_T=I_T, D=XF[0], k=7.0, R=R)
    exact = cj.solve_exact(p, TIMES, cj.radial_operator(N), surface=FluxSurface(XF[1]))
    assert bool(sol.ok)
    assert np.max(np.abs(np.asarray(sol.field) - np.asarray(exact.field))) <= 1e-8
    assert float(sol.t_onset) == pytest.approx(float(exact.t_onset), rel=1e-7)
    assert float(sol.I_onset) == pytest.approx(float(exact.I_onset), abs=1e-8)
    for law in ("field", "front"):
        ex = cj.simulate(p, TIMES, n_nodes=N, surface=FluxSurface(XF[1]), law=law)
        dx = cj.simulate(p, TIMES, n_nodes=N, solver="diffrax", surface=FluxSurface(XF[1]),
                         diffusion=CloggingDiffusion(XF[2], 0.0), law=law, **TIGHT)
        assert np.max(np.abs(np.asarray(dx.sigma_ratio) - np.asarray(ex.sigma_ratio))) <= 1e-6
        assert float(dx.t_onset) == pytest.approx(float(ex.t_onset), rel=1e-7)


def _scipy_flux(x, t_eval):
    """Eq. M8 with the Robin face of M6, in NumPy (hours), by SciPy's BDF."""
    D0, h, i_max, m, _ = x
    n, biot, time_scale = N, h * R / D0, R**2 / D0
    half = np.concatenate([[0.0], (np.arange(n) + 0.5) / n, [1.0]])
    V = 0.5 * (half[1:] ** 2 - half[:-1] ** 2)

    def rhs(t, u):
        d = np.maximum(1.0 - 0.5 * (u[:-1] + u[1:]) / i_max, 1e-12) ** m
        flux = np.concatenate([[0.0], half[1:-1] * n * d * np.diff(u), [biot * (1.0 - u[-1])]])
        return np.diff(flux) / V / time_scale

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), np.zeros(n + 1), method="BDF", t_eval=t_eval,
                    rtol=1e-11, atol=1e-13)
    return sol.y.T


@pytest.mark.slow  # ~15-30 s each: the CI budget
def test_flux_clogging_equals_scipy_bdf():
    u_ref = _scipy_flux(XF, np.asarray(TIMES))
    sol = _flux(XF)
    assert np.max(np.abs(np.asarray(sol.field) - u_ref)) <= 1e-7
    # the onset on the dense output is where the reference's surface value reaches i_T
    t_T = float(sol.t_onset)
    assert _scipy_flux(XF, np.array([t_T]))[0, -1] == pytest.approx(I_T, abs=1e-8)
    x = XF.copy()
    x[3] = 0.0
    assert abs(t_T - float(_flux(x).t_onset)) > 0.01  # the law changes the onset


@pytest.mark.slow  # ~15-30 s each: the CI budget
def test_flux_gradients_vs_central_differences(flux_loss):
    # D₀, h, i_max, m and i_T (through the onset only) all matter
    g = np.asarray(jax.jit(jax.grad(_flux_loss))(jnp.asarray(XF)))
    _assert_central_differences(g, flux_loss, XF, 1e-5, 1e-2)
    # ForwardMode through the solver (diffrax differentiates the dense output) agrees
    gf = jax.jit(jax.jacfwd(functools.partial(_flux_loss, gradient="forward")))(jnp.asarray(XF))
    np.testing.assert_allclose(np.asarray(gf), g, rtol=1e-5, atol=1e-8)


def test_flux_closure_is_the_robin_system_and_conserves_mass():
    # At m = 0 the vector field of M8 with the Robin closure is M⁻¹(K_Bi u + Bi e_N) of M6
    # (robin_matrix); at any m, Σ w_j du_j/ds over all N + 1 nodes is 2 Bi (1 − u_N).
    op = cj.radial_operator(N)
    p = cj.Params(i_T=I_T, D=XF[0], R=R)
    closure = RobinClosure.of(p, FluxSurface(XF[1]))
    biot = float(FluxSurface(XF[1]).biot(p))
    u = jnp.asarray(np.random.default_rng(1).uniform(0.0, 0.9, N + 1))
    V = 0.5 * op.weights
    linear = (robin_matrix(biot, op) @ u + jnp.zeros(N + 1).at[-1].set(biot)) / V
    model = (closure, CloggingDiffusion(XF[2], 0.0), p.time_scale)
    np.testing.assert_allclose(np.asarray(_rhs(0.0, u, model, _Grid.of(op))) * p.time_scale,
                               np.asarray(linear), rtol=1e-12, atol=1e-12)
    model = (closure, CloggingDiffusion(XF[2], XF[3]), p.time_scale)
    du_ds = np.asarray(_rhs(0.0, u, model, _Grid.of(op))) * p.time_scale
    assert float(np.asarray(op.weights) @ du_ds) == pytest.approx(
        2.0 * biot * (1.0 - float(u[-1])), rel=1e-12)
    assert float(surface_flux(0.0, u, model, op)) == pytest.approx(
        2.0 * biot * (1.0 - float(u[-1])), rel=1e-12)


def test_flux_clogging_refuses_t_T_and_exact():
    with pytest.raises(cj.UserError, match="no t_T"):
        cj.simulate(cj.Params(i_T=I_T, D=25.0, t_T=8.0), TIMES, solver="diffrax",
                    surface=FluxSurface(2.0), diffusion=CloggingDiffusion(1.5, 2.0))
    with pytest.raises(cj.UserError, match="solver='diffrax'"):
        cj.simulate(cj.Params(i_T=I_T, D=25.0), TIMES, surface=FluxSurface(2.0),
                    diffusion=CloggingDiffusion(1.5, 2.0))
