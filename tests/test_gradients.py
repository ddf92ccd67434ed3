"""Derivatives of I_c and σ/σ_L through both solvers against central finite differences, and
jit/vmap against single calls.

The outputs are I_c(t) and the smoothed field-law strength S(t) at times spanning the three
regimes. Errors are measured column by column (one parameter at a time) relative to the
largest finite-difference value over the times, ``max|AD − FD| / max|FD|``: element-wise
relative errors are meaningless where a derivative is exactly 0 (S before onset, I_c w.r.t. k).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cembond_jax as cj

N = 16  # small grid: derivatives of the discrete model, not accuracy of the grid
T = np.array([2.0, 6.0, 9.5, 10.5, 11.2, 14.0, 18.0])  # h: regimes 1, 2 (t_T..≈11.7 h), 3
NAMES = ("i_T", "D", "t_T", "k")
X0 = np.array([0.9, 17.0, 9.0, 7.0])
EPS = cj.DEFAULT_SMOOTHING
TIGHT = dict(rtol=1e-12, atol=1e-14)  # diffrax: FD evaluations, vmap test and jacfwd
AD_TOL = dict(rtol=1e-10, atol=1e-12)  # diffrax: the reverse-mode solve (fewer steps)


def _params(x):
    return cj.Params(i_T=x[0], D=x[1], t_T=x[2], k=x[3], R=jnp.asarray(12.5))


def _solve(p, solver, **opts):
    """(I_c, S) at T for one parameter set; S is the smoothed field law (eq. S1)."""
    op = cj.radial_operator(N)
    if solver == "exact":
        sol = cj.solve_exact(p, T, op)
    else:
        sol = cj.solve_diffrax(p, T, op, **opts)
    S = cj.strength_ratio_field(sol.field, op.weights, p.i_T, p.k, EPS)
    return sol.I_c, S


def _outputs(x, solver, **opts):
    return jnp.concatenate(_solve(_params(x), solver, **opts))


def _central_fd(f, x0, rel_step):
    """Central differences of the vector function f, one column per parameter."""
    cols = []
    for i in range(len(x0)):
        h = rel_step * x0[i]
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (2 * h))
    return np.stack(cols, axis=-1)


def _check(jac, fd, tol):
    nt = len(T)
    for block, name in ((slice(0, nt), "I_c"), (slice(nt, 2 * nt), "S")):
        for i, p in enumerate(NAMES):
            a, f = jac[block, i], fd[block, i]
            if name == "I_c" and p == "k":
                assert np.max(np.abs(a)) <= 1e-14 and np.max(np.abs(f)) <= 1e-14
                continue
            scale = np.max(np.abs(f))
            assert scale > 0, (name, p)
            err = np.max(np.abs(a - f)) / scale
            assert err <= tol, f"d{name}/d{p}: relative error {err:.2e} > {tol:.0e}"


# ---------------------------------------------------------------- exact propagator


@pytest.fixture(scope="module")
def exact_fd():
    f = jax.jit(lambda x: _outputs(x, "exact"))
    return _central_fd(f, X0, 1e-5)


def test_exact_gradients_vs_finite_differences(exact_fd):
    # The largest FD error (~3e-7, dS/dt_T) comes from the C¹ smoothing: H_ε has a jump in
    # its second derivative at i_c = i_T + ε, which central differences see at O(step).
    jac = np.asarray(jax.jit(jax.jacfwd(lambda x: _outputs(x, "exact")))(X0))
    _check(jac, exact_fd, 1e-6)
    # The regimes show in the derivatives: S is flat before onset, rises with k after.
    nt = len(T)
    assert np.all(jac[nt, :] == 0.0)  # t = 2 h < t_T: S ≡ 1
    assert np.all(jac[nt + 2 :, 3] > 0)


def test_exact_reverse_mode_vs_finite_differences(exact_fd):
    """jax.grad (reverse mode, what a NUTS calibration uses) of a scalar loss of I_c and S."""
    f = jax.jit(lambda x: _outputs(x, "exact"))
    g = np.asarray(jax.jit(jax.grad(lambda x: jnp.sum(_outputs(x, "exact") ** 2)))(X0))
    g_fd = 2 * np.asarray(f(X0)) @ exact_fd  # chain rule on the FD Jacobian
    np.testing.assert_allclose(g, g_fd, rtol=1e-6)


# ---------------------------------------------------------------- diffrax
#
# Compiling diffrax dominates the run time, so three compiled functions serve every check:
# a batched (vmap, 3 parameter sets) tight-tolerance solve for the finite differences and the
# vmap test, a jacfwd that also returns the outputs (AD, and the single calls of the vmap
# test), and the reverse-mode gradient.


def _diffrax_outputs(p):
    return jnp.concatenate(_solve(p, "diffrax", **TIGHT))


def _stack_params(xs):
    xs = np.asarray(xs, dtype=float)
    cols = {n: jnp.asarray(xs[:, i]) for i, n in enumerate(NAMES)}
    return cj.Params(**cols, R=jnp.full(len(xs), 12.5))


@pytest.fixture(scope="module")
def diffrax_batch():
    """``xs (3, 4) -> outputs (3, 2T)`` with TIGHT tolerances: jit of vmap over Params."""
    f = jax.jit(jax.vmap(_diffrax_outputs))
    return lambda xs: np.asarray(f(_stack_params(xs)))


@pytest.fixture(scope="module")
def diffrax_jac_and_outputs():
    def f(x):
        y = _diffrax_outputs(_params(x))
        return y, y

    return jax.jit(jax.jacfwd(f, has_aux=True))  # ForwardMode (solve_diffrax's default)


@pytest.fixture(scope="module")
def diffrax_fd(diffrax_batch):
    """Central differences and the unperturbed outputs, three parameter sets at a time.

    Relative step 1e-5: with TIGHT tolerances the solver noise divided by the step is ~1e-7,
    and a larger step lets the O(step) error of the C¹ smoothing grow (2.7e-5 at 1e-4)."""
    step = 1e-5
    xs = [X0.copy()]
    for i in range(len(X0)):
        for sign in (1, -1):
            x = X0.copy()
            x[i] += sign * step * X0[i]
            xs.append(x)
    ys = np.concatenate([diffrax_batch(xs[j : j + 3]) for j in range(0, 9, 3)])
    fd = np.stack([(ys[1 + 2 * i] - ys[2 + 2 * i]) / (2 * step * X0[i]) for i in range(4)], -1)
    return fd, ys[0]


@pytest.mark.slow  # the reverse-mode check stays default (CI budget)
def test_diffrax_forward_mode_vs_finite_differences(diffrax_fd, diffrax_jac_and_outputs, exact_fd):
    fd, y0 = diffrax_fd
    jac, y = diffrax_jac_and_outputs(X0)
    jac = np.asarray(jac)
    np.testing.assert_allclose(np.asarray(y), y0, rtol=1e-12, atol=1e-14)
    _check(jac, fd, 1e-4)
    _check(jac, exact_fd, 1e-4)  # and the same discrete model as the exact propagator


def test_diffrax_reverse_mode_vs_finite_differences(diffrax_fd):
    fd, y0 = diffrax_fd

    def loss(x):
        return jnp.sum(_outputs(x, "diffrax", adjoint="reverse", **AD_TOL) ** 2)

    g = np.asarray(jax.jit(jax.grad(loss))(X0))
    g_fd = 2 * y0 @ fd  # chain rule on the FD Jacobian of the outputs
    np.testing.assert_allclose(g, g_fd, rtol=1e-4)


# ---------------------------------------------------------------- jit and vmap

BATCH = np.array([[0.85, 12.0, 7.0, 5.0], [0.9, 17.0, 9.0, 7.0], [0.95, 25.0, 11.0, 20.0]])


def test_jit_vmap_simulate_exact_matches_single_calls():
    t = jnp.asarray(T)
    R = [10.0, 12.5, 15.0]
    batch = cj.Params(
        **{n: jnp.asarray(BATCH[:, i]) for i, n in enumerate(NAMES)}, R=jnp.asarray(R)
    )
    f = lambda p: cj.simulate(p, t, n_nodes=N)  # noqa: E731
    batched = jax.jit(jax.vmap(f))(batch)
    assert batched.sigma_ratio.shape == (3, len(T))
    f = jax.jit(f)
    for i in range(3):
        single = f(cj.Params(*(float(v) for v in BATCH[i]), R=R[i]))
        for name in ("I_c", "sigma_ratio", "r_T", "field"):
            np.testing.assert_allclose(
                np.asarray(getattr(batched, name))[i],
                np.asarray(getattr(single, name)),
                rtol=1e-13,
                atol=1e-14,
            )
    assert np.ptp(np.asarray(batched.sigma_ratio)[:, -1]) > 1.0  # the sets really differ


def test_jit_vmap_solve_diffrax_matches_single_calls(diffrax_batch, diffrax_jac_and_outputs):
    batched = diffrax_batch(BATCH)
    assert np.all(np.isfinite(batched))  # ok = True (a failed solve gives NaN)
    for i in range(3):
        _, single = diffrax_jac_and_outputs(BATCH[i])
        np.testing.assert_allclose(batched[i], np.asarray(single), rtol=1e-12, atol=1e-13)
    assert np.ptp(batched[:, len(T) + 4]) > 1.0  # S at 11.2 h: the sets really differ
