"""Kinetics: MOL operator, exact propagator, diffrax, continuum series, product form, front.

Every reference here is computed independently of the code path under test: the continuum
Duhamel series is re-evaluated in numpy from physics-notes §2.2 (physical units, scipy Bessel
roots); the MOL system is re-built from eq. M1 and integrated with a matrix exponential of
an augmented linear system or with scipy's BDF; the paper's product form is re-evaluated from
its printed formula.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.optimize as sopt
import scipy.special as sp
from scipy.integrate import solve_ivp

import cembond_jax as cj
from cembond_jax.kinetics import exact_field

# One XLA compile per grid instead of op-by-op dispatch (several times cheaper on 2 cores).
solve_exact = jax.jit(cj.solve_exact)
field_exact = jax.jit(exact_field)

PAPER = dict(i_T=0.9, D=17.0, t_T=9.0, k=7.0, R=12.5)  # mm²/h, h, mm
TIMES = np.linspace(0.25, 18.0, 36)  # h: the paper's drying window
N_DEFAULT = 64
N_CONV = (16, 32, 64, 128)
# Series truncation: the I_c tail is ~4b/(3π⁴ n³) ≈ 4e-12 at 2000 terms; the field tail at the
# nodes is < 1e-9 at 4000 terms (checked against 8000 terms below). Both are >1000× below the
# smallest MOL error of the convergence study (~6e-6 at N = 128), so truncation is negligible.
N_TERMS_INDEX = 2000
N_TERMS_FIELD = 4000


def _beta(p):
    return -np.log1p(-p["i_T"]) / p["t_T"]


def _duhamel_numpy(p, t_h, r_mm, n_terms):
    """Exact continuum field and index from physics-notes §2.2, in physical units (numpy).

    ``i = g − (2/R) Σ J₀(α r)/(α J₁(α R)) β (e^{−βt} − e^{−λt})/(λ − β)``, ``λ = D α²``.
    """
    R, D = p["R"], p["D"]
    beta = _beta(p)
    alpha = sp.jn_zeros(0, n_terms) / R
    lam = D * alpha**2
    t = np.asarray(t_h, dtype=float)[:, None]
    kern = beta * (np.exp(-beta * t) - np.exp(-lam * t)) / (lam - beta)  # (T, n)
    g = 1.0 - np.exp(-beta * t[:, 0])
    coef = (2.0 / R) * sp.j0(np.outer(np.asarray(r_mm, float), alpha)) / (alpha * sp.j1(alpha * R))
    field = g[:, None] - kern @ coef.T
    index = g - kern @ (4.0 / (alpha * R) ** 2)
    return field, index


def _mol_rhs_numpy(u, g, n):
    """Right-hand side of eq. M1 built from the finite-volume formulas, node by node."""
    h = 1.0 / n
    half = lambda j: (j + 0.5) * h  # noqa: E731  ρ_{j+1/2}
    V = np.empty(n)
    V[0] = 0.5 * (0.5 * h) ** 2
    for j in range(1, n):
        V[j] = 0.5 * (half(j) ** 2 - half(j - 1) ** 2)
    full = np.concatenate([u, [g]])
    F = np.array([half(j) * (full[j + 1] - full[j]) / h for j in range(n)])  # F_{j+1/2}
    F_minus = np.concatenate([[0.0], F[:-1]])  # F_{-1/2} = 0 (symmetry)
    return (F - F_minus) / V, V, F[-1]


def _mol_expm(op, p, t_h):
    """MOL field at times ``t_h`` via expm of the augmented system [u, e^{−bs}, 1] (no eigens)."""
    A, e, n = np.asarray(op.A), np.asarray(op.e), op.n
    b = _beta(p) * p["R"] ** 2 / p["D"]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A
    M[:n, n] = -e  # − e·e^{−bs}
    M[:n, n + 1] = e  # + e·1
    M[n, n] = -b
    y0 = np.zeros(n + 2)
    y0[n] = y0[n + 1] = 1.0
    out = []
    for t in np.atleast_1d(t_h):
        y = sla.expm(M * (t * p["D"] / p["R"] ** 2)) @ y0
        out.append(np.concatenate([y[:n], [1.0 - y[n]]]))
    return np.array(out)


@pytest.fixture(scope="module")
def params():
    return cj.Params(**PAPER)


@pytest.fixture(scope="module")
def ops():
    return {n: cj.radial_operator(n) for n in (*N_CONV, 32)}


@pytest.fixture(scope="module")
def reference(params, ops):
    """Continuum series (the code's) at the times: the index, and the field at the N = 128
    nodes, which contain the nodes of every coarser grid (ρ = j/N)."""
    index = np.asarray(
        jax.jit(cj.series_index, static_argnames="n_terms")(params, TIMES, n_terms=N_TERMS_INDEX)
    )
    fine = np.asarray(
        cj.series_field(params, TIMES, np.asarray(ops[128].rho) * PAPER["R"], n_terms=N_TERMS_FIELD)
    )
    fields = {n: fine[:, :: 128 // n] for n in N_CONV}
    return index, fields


@pytest.fixture(scope="module")
def mol(params, ops):
    """Exact-propagator solutions on every grid."""
    return {n: solve_exact(params, TIMES, ops[n]) for n in N_CONV}


# ---------------------------------------------------------------- continuum reference


def test_series_matches_independent_numpy_duhamel(reference):
    index, fields = reference
    r = np.arange(17) / 16 * PAPER["R"]
    f_np, i_np = _duhamel_numpy(PAPER, TIMES, r, N_TERMS_FIELD)
    _, i_np = _duhamel_numpy(PAPER, TIMES, r[:1], N_TERMS_INDEX)
    np.testing.assert_allclose(index, i_np, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fields[16], f_np, rtol=0, atol=1e-12)
    # The surface value is the boundary law.
    np.testing.assert_allclose(fields[16][:, -1], 1 - (1 - 0.9) ** (TIMES / 9.0), atol=1e-12)
    # Truncation is negligible: doubling the number of terms changes nothing that matters.
    f_2, _ = _duhamel_numpy(PAPER, TIMES, r, 2 * N_TERMS_FIELD)
    _, i_2 = _duhamel_numpy(PAPER, TIMES, r[:1], 2 * N_TERMS_INDEX)
    assert np.max(np.abs(f_2 - f_np)) < 1e-8
    assert np.max(np.abs(i_2 - i_np)) < 1e-10


def _order(ns, errs):
    return -np.polyfit(np.log(ns), np.log(errs), 1)[0]


def test_mol_index_converges_second_order(mol, reference):
    index, _ = reference
    errs = [np.max(np.abs(np.asarray(mol[n].I_c) - index)) for n in N_CONV]
    assert _order(N_CONV, errs) == pytest.approx(2.0, abs=0.1), errs


def test_mol_field_converges_second_order(mol, reference):
    _, fields = reference
    errs = [np.max(np.abs(np.asarray(mol[n].field) - fields[n])) for n in N_CONV]
    assert _order(N_CONV, errs) == pytest.approx(2.0, abs=0.1), errs


def test_default_grid_index_error_below_1e4(params, reference):
    index, _ = reference
    sol = solve_exact(params, TIMES)  # default operator
    assert sol.field.shape[-1] == N_DEFAULT + 1
    assert np.max(np.abs(np.asarray(sol.I_c) - index)) <= 1e-4


# ---------------------------------------------------------------- operator and conservation


def test_operator_matches_finite_volume_formulas(ops):
    rng = np.random.default_rng(0)
    for n in (16, 64):
        op = ops[n]
        u, g = rng.uniform(size=n), 0.7
        rhs, V, _ = _mol_rhs_numpy(u, g, n)
        np.testing.assert_allclose(
            np.asarray(op.A) @ u + np.asarray(op.e) * g, rhs, rtol=1e-12, atol=1e-10
        )
        np.testing.assert_allclose(np.asarray(op.weights)[:n], 2 * V, rtol=1e-13)
        np.testing.assert_allclose(np.asarray(op.rho), np.arange(n + 1) / n)
        # Eigen data: A P = −P diag(μ), P a = 1.
        A, P, mu, a = (np.asarray(x) for x in (op.A, op.P, op.mu, op.a))
        np.testing.assert_allclose(A @ P, -P * mu, atol=1e-9 * mu.max())
        np.testing.assert_allclose(P @ a, np.ones(n), atol=1e-11)
        assert np.all(mu > 0) and np.all(np.diff(mu) > 0)


def test_weights_sum_to_one(ops):
    for op in ops.values():
        assert float(np.sum(op.weights)) == pytest.approx(1.0, abs=1e-14)
        assert np.all(np.asarray(op.weights) > 0)


def test_mass_conservation_identity_on_operator(ops):
    """V·(A u + e g) = F_{N−1/2} for any u, g (the interior fluxes telescope)."""
    rng = np.random.default_rng(1)
    for n in (16, 64):
        op = ops[n]
        V = 0.5 * np.asarray(op.weights)[:n]
        h = 1.0 / n
        for _ in range(3):
            u, g = rng.uniform(size=n), rng.uniform()
            flux = (1.0 - 0.5 * h) * (g - u[-1]) / h
            dM = V @ (np.asarray(op.A) @ u + np.asarray(op.e) * g)
            assert dM == pytest.approx(flux, rel=1e-12, abs=1e-12)


def test_mass_conservation_on_exact_solution(params, ops):
    """Central difference in time of Σ_{j<N} V_j u_j equals the surface flux F_{N−1/2}."""
    n = 64
    op = ops[n]
    V = 0.5 * np.asarray(op.weights)[:n]
    h = 1.0 / n
    dt = 1e-4  # h; O(dt²) truncation and O(ε/dt) rounding are both ~1e-10 relative here
    ts = np.array([0.5, 3.0, 9.0, 14.0])
    for t in ts:
        f = np.asarray(field_exact(params, np.array([t - dt, t, t + dt]), op))
        ds = 2 * dt * PAPER["D"] / PAPER["R"] ** 2
        dM = (V @ f[2, :n] - V @ f[0, :n]) / ds
        flux = (1.0 - 0.5 * h) * (f[1, n] - f[1, n - 1]) / h
        assert dM == pytest.approx(flux, rel=1e-8)


def test_exact_propagator_matches_matrix_exponential(params, ops):
    op = ops[32]
    ts = np.array([0.25, 4.0, 9.0, 18.0])
    np.testing.assert_allclose(
        np.asarray(solve_exact(params, ts, op).field), _mol_expm(op, PAPER, ts), rtol=0, atol=1e-12
    )


def _phi_decimal(b, s, mu):
    """φ (eq. E1) and its derivatives in b and s, in 60-digit decimal arithmetic."""
    import decimal

    with decimal.localcontext() as ctx:
        ctx.prec = 60
        b, s, mu = (decimal.Decimal(float(v)) for v in (b, s, mu))
        eb, em = (-b * s).exp(), (-mu * s).exp()
        F = (eb - em) / (mu - b)
        dF_db = (-s * eb * (mu - b) + (eb - em)) / (mu - b) ** 2
        return float(b * F), float(F + b * dF_db), float(b * (-b * eb + mu * em) / (mu - b))


def test_duhamel_phi_and_its_gradient_against_60_digit_arithmetic():
    """Eq. E1's φ where the rate meets a mode (|μ − b| s from 1e-16 to 1e3, on both sides
    of the ``expm1`` ratio's switch at 1e-8), at small and large s, against exact decimal
    arithmetic: values to 3e-13 relative plus the ulps of ``e^{−bs}`` itself (its argument's
    rounding, ``bs`` ulps, as in any formula); the derivatives to 1e-12 where ``|y| ≥ 1e-4``
    or ``≤ 1e-12``, and to 3e-8 only between: there the ratio's derivative is good to about
    ``max(y/3, ε/y)`` (1.6e-8 at ``y`` = 1.01e-8, just above its switch, measured)."""
    mu = 7.5
    cases = [(mu * (1 + d), s) for d in (1e-13, -1e-11, 1.5e-10, 3e-9, -4e-4, 6.6e-3, -6.7e-3, 0.02,
                                         -0.1, -0.3, 2.0, 12.0) for s in (1e-3, 0.13, 1.0, 9.0)]
    cases += [(mu * 0.3, 90.0), (mu * 3.0, 30.0)]  # e^{−μs}, e^{−bs} near underflow
    b, s = (np.array(v) for v in zip(*cases, strict=True))
    f = lambda b, s: cj.kinetics.duhamel_phi(b, s, jax.numpy.asarray([mu]))[..., 0]  # noqa: E731
    got = np.asarray(f(b, s))
    gb, gs = (np.asarray(jax.vmap(jax.grad(f, argnums=i))(b, s)) for i in (0, 1))
    want = np.array([_phi_decimal(*c, mu) for c in cases])
    for j, name in enumerate(("phi", "d/db", "d/ds")):
        mine = (got, gb, gs)[j]
        ref = want[:, j]
        rel = np.abs(mine - ref) / np.maximum(np.abs(ref), 1e-300)
        ay = np.abs(mu - b) * s
        tol = (3e-13 + 2.3e-16 * b * s if j == 0
               else np.where((ay >= 1e-4) | (ay <= 1e-12), 1e-12, 3e-8))
        assert np.all(rel < tol), (name, float((rel / tol).max()), cases[int((rel / tol).argmax())])


# ---------------------------------------------------------------- diffrax and surfaces


@pytest.mark.parametrize("basis", ["nodal", "modal"])
def test_exact_vs_diffrax(params, mol, basis):
    # "nodal" integrates the dense operator A and shares nothing with the eigen propagator;
    # "modal" integrates the diagonalised system (the fast default).
    ex = mol[N_DEFAULT]
    op = cj.radial_operator(N_DEFAULT)
    dx = cj.solve_diffrax(params, TIMES, op, rtol=1e-10, atol=1e-12, basis=basis)
    assert bool(dx.ok)
    assert np.max(np.abs(np.asarray(dx.I_c) - np.asarray(ex.I_c))) <= 1e-8
    assert np.max(np.abs(np.asarray(dx.field) - np.asarray(ex.field))) <= 1e-8


@pytest.fixture(scope="module")
def piecewise_times():
    return np.linspace(0.5, 18.0, 18)


def test_piecewise_surface_values():
    beta = _beta(PAPER)
    t = np.linspace(0, 20, 41)
    one = cj.PiecewiseRateSurface([], [beta])
    np.testing.assert_allclose(np.asarray(one(t)), 1 - (1 - 0.9) ** (t / 9.0), atol=1e-15)
    two = cj.PiecewiseRateSurface([5.0], [beta, 2.5 * beta])
    B = beta * np.minimum(t, 5.0) + 2.5 * beta * np.maximum(t - 5.0, 0.0)
    np.testing.assert_allclose(np.asarray(two(t)), 1 - np.exp(-B), atol=1e-15)


def test_piecewise_equal_rates_equals_exact(params, ops, piecewise_times):
    beta = _beta(PAPER)
    surf = cj.PiecewiseRateSurface([6.0], [beta, beta])
    dx = cj.solve_diffrax(params, piecewise_times, ops[32], surface=surf, rtol=1e-10, atol=1e-12)
    ex = solve_exact(params, piecewise_times, ops[32])
    assert bool(dx.ok)
    assert np.max(np.abs(np.asarray(dx.I_c) - np.asarray(ex.I_c))) <= 1e-8
    assert np.max(np.abs(np.asarray(dx.field) - np.asarray(ex.field))) <= 1e-8


def test_piecewise_two_rates_matches_scipy_bdf(params, ops, piecewise_times):
    beta, tb, b2 = _beta(PAPER), 5.0, 2.5 * _beta(PAPER)
    op = ops[32]
    surf = cj.PiecewiseRateSurface([tb], [beta, b2])
    dx = cj.solve_diffrax(params, piecewise_times, op, surface=surf, rtol=1e-10, atol=1e-12)
    assert bool(dx.ok)

    A, e = np.asarray(op.A), np.asarray(op.e)
    scale = PAPER["D"] / PAPER["R"] ** 2  # ds/dt (1/h): integrate in hours

    def g(t):
        return 1 - np.exp(-(beta * min(t, tb) + b2 * max(t - tb, 0.0)))

    def rhs(t, u):
        return scale * (A @ u + e * g(t))

    kw = dict(method="BDF", rtol=1e-12, atol=1e-14, jac=scale * A)
    t1 = piecewise_times[piecewise_times <= tb]
    t2 = piecewise_times[piecewise_times > tb]
    s1 = solve_ivp(rhs, (0.0, tb), np.zeros(op.n), t_eval=np.append(t1, tb), **kw)
    s2 = solve_ivp(rhs, (tb, t2[-1]), s1.y[:, -1], t_eval=t2, **kw)
    u = np.concatenate([s1.y[:, :-1], s2.y], axis=1).T
    field = np.concatenate([u, [[g(t)] for t in piecewise_times]], axis=1)
    I_ref = field @ np.asarray(op.weights)
    assert np.max(np.abs(np.asarray(dx.field) - field)) <= 1e-8
    assert np.max(np.abs(np.asarray(dx.I_c) - I_ref)) <= 1e-8
    # The exact kernel takes the same surface law (eq. SC3): against the same reference.
    pw = solve_exact(params, piecewise_times, op, surface=surf)
    assert np.max(np.abs(np.asarray(pw.field) - field)) <= 1e-9
    # And the history matters: the faster second piece is far from the one-rate solution.
    ex = solve_exact(params, piecewise_times, op)
    assert np.max(np.abs(np.asarray(ex.I_c) - I_ref)) > 1e-2


# ---------------------------------------------------------------- paper's product form


def test_product_form_reproduces_paper_formula(params):
    r = np.linspace(0, PAPER["R"], 11)
    R, D = PAPER["R"], PAPER["D"]
    alpha = sp.jn_zeros(0, N_TERMS_FIELD) / R
    t = TIMES[:, None]
    g = 1 - (1 - PAPER["i_T"]) ** (TIMES / PAPER["t_T"])
    decay = np.exp(-D * alpha**2 * t)  # (T, n)
    I_P = g * (1 - 4 / R**2 * decay[:, :N_TERMS_INDEX] @ (1 / alpha[:N_TERMS_INDEX] ** 2))
    coef = sp.j0(np.outer(r, alpha)) / (alpha * sp.j1(alpha * R))  # (r, n)
    i_P = g[:, None] * (1 - 2 / R * decay @ coef.T)
    np.testing.assert_allclose(np.asarray(cj.product_index(params, TIMES)), I_P, atol=1e-12)
    np.testing.assert_allclose(np.asarray(cj.product_field(params, TIMES, r)), i_P, atol=1e-12)


def test_product_form_differs_from_exact_and_overestimates(params, reference):
    index, _ = reference
    r = np.linspace(0, PAPER["R"], 26)
    I_P = np.asarray(cj.product_index(params, TIMES))
    assert np.max(np.abs(I_P - index)) > 0.05
    f_exact, _ = _duhamel_numpy(PAPER, TIMES, r, N_TERMS_FIELD)
    over = np.asarray(cj.product_field(params, TIMES, r)) - f_exact
    assert over.max() > 0.1
    assert over.min() > -1e-8  # an upper bound, as physics-notes §2.2 says


# ---------------------------------------------------------------- cementation front


@pytest.fixture(scope="module")
def t_axis(params, ops):
    return float(jax.jit(cj.axis_time)(params, ops[N_DEFAULT]))


def test_axis_time_is_when_axis_reaches_iT(params, ops, t_axis):
    op = ops[N_DEFAULT]
    assert t_axis > PAPER["t_T"]
    axis = float(field_exact(params, np.array([t_axis]), op)[0, 0])
    assert axis == pytest.approx(PAPER["i_T"], abs=1e-12)
    # Independent root of the matrix-exponential axis value.
    root = sopt.brentq(
        lambda t: _mol_expm(op, PAPER, t)[0, 0] - PAPER["i_T"], PAPER["t_T"], 40.0, xtol=1e-13
    )
    assert t_axis == pytest.approx(root, rel=1e-10)


def test_axis_time_gradient_vs_finite_differences(ops):
    op = ops[32]
    names = ("i_T", "D", "t_T", "R")
    x0 = np.array([PAPER[k] for k in names])

    def f(x):
        return cj.axis_time(cj.Params(i_T=x[0], D=x[1], t_T=x[2], R=x[3]), op)

    grad = np.asarray(jax.jit(jax.jacfwd(f))(x0))
    f = jax.jit(f)
    fd = np.empty(4)
    for i in range(4):
        h = 1e-5 * x0[i]
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        fd[i] = (float(f(xp)) - float(f(xm))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    assert grad[0] > 0 and grad[1] < 0 and grad[2] > 0 and grad[3] > 0  # physical signs


def test_front_radius_regimes(params, ops, t_axis):
    op = ops[N_DEFAULT]
    R = PAPER["R"]
    t_T = PAPER["t_T"]
    before = np.linspace(0.25, t_T - 0.05, 8)
    during = np.linspace(t_T + 0.05, t_axis - 0.05, 10)
    after = np.linspace(t_axis + 0.05, 30.0, 8)
    sol, r_T = jax.jit(lambda p, t: (s := cj.solve_exact(p, t, op), s.front_radius(p.i_T)))(
        params, np.concatenate([before, during, after])
    )
    r_T = np.asarray(r_T)
    nb, nd = len(before), len(during)
    assert np.all(r_T[:nb] == R)
    assert np.all(r_T[nb + nd :] == 0.0)
    mid = r_T[nb : nb + nd]
    assert np.all((mid > 0) & (mid < R))
    assert np.all(np.diff(mid) < 0)  # the front moves inwards
    r = np.asarray(sol.r)
    field = np.asarray(sol.field)[nb : nb + nd]
    at_front = [np.interp(rt, r, row) for rt, row in zip(mid, field, strict=True)]
    np.testing.assert_allclose(at_front, PAPER["i_T"], atol=1e-12)
    # front_position on a synthetic linear profile: ρ_T known in closed form.
    rho = np.linspace(0, 1, 11)
    prof = 0.5 + 0.5 * rho  # i = i_T at ρ = 2 i_T − 1
    np.testing.assert_allclose(float(cj.front_position(prof, rho, 0.83)), 0.66, atol=1e-12)
