"""Pore-clogging diffusion (docs/model.md eqs. K8, M6, M7): the nonlinear MOL system.

One small grid (N = 16) and one jitted index function of x = (D₀, t_T, i_max, m), compiled
once for the module; every check reuses it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cembond_jax as cj
from cembond_jax.kinetics import (
    CloggingDiffusion,
    DirichletClosure,
    ExponentialSurface,
    mol_clogging,
)
from cembond_jax.kinetics._clogging import _Grid, _rhs, surface_flux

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


def test_m0_through_simulate_equals_exact_field_and_strength():
    p = cj.Params(i_T=I_T, D=X0[0], t_T=X0[1], k=7.0, R=R)
    ex = cj.simulate(p, TIMES, n_nodes=N)
    dx = cj.simulate(p, TIMES, n_nodes=N, solver="diffrax",
                     diffusion=CloggingDiffusion(1.5, 0.0), **TIGHT)
    assert bool(dx.ok)
    assert np.max(np.abs(np.asarray(dx.field) - np.asarray(ex.field))) <= 1e-8
    assert np.max(np.abs(np.asarray(dx.sigma_ratio) - np.asarray(ex.sigma_ratio))) <= 1e-6


def test_gradients_vs_central_differences(index, grad):
    g = np.asarray(grad(jnp.asarray(X0)))
    loss = lambda x: float(jnp.sum(index(jnp.asarray(x)) ** 2))  # noqa: E731
    fd = np.empty(4)
    for i in range(4):
        h = 1e-4 * X0[i]
        xp, xm = X0.copy(), X0.copy()
        xp[i] += h
        xm[i] -= h
        fd[i] = (loss(xp) - loss(xm)) / (2 * h)
    assert np.all(np.abs(g - fd) <= 1e-4 * np.max(np.abs(fd))), (g, fd)
    assert np.all(np.abs(g) > 1e-3)  # every parameter matters: the check is not vacuous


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
