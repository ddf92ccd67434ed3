"""The measurement model of the calibration, one component at a time (issue 16; eqs. L1–L7
of docs/calibration.md §1), each against an independent computation: SciPy's χ²,
a direct numerical integral of the censored density, SciPy's bivariate normal, and two
small calibrations on SYNTHETIC data with known per-sample clocks and a planted outlier
(those two are marked slow: ``pytest -m slow tests/test_likelihood.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from cembond_jax.calibration._likelihood import (
    CLOCK_GAP_MAX,
    OUTLIER_SD_LOG,
    ReplicateVariance,
    SampleRecords,
    _log_ndtr_diff,
    clock_nodes,
    clock_refinement,
)


def test_log_ndtr_diff_matches_scipy_and_its_closed_form_derivative():
    """The segment integrals' log(Φ(b) − Φ(a)) (eq. L3), from the centre to the far tails
    (the end segments' bounds of ±1e4 clock sd) and for narrow intervals: its value against
    SciPy's log_ndtr (and the midpoint rule where the identity cancels), its automatic
    derivative against the closed form ∂/∂a = −φ(a)/(Φ(b) − Φ(a)), ∂/∂b = φ(b)/(…)."""
    import jax
    import jax.numpy as jnp
    from scipy.special import log_ndtr

    rng = np.random.default_rng(3)
    a = np.concatenate([rng.uniform(-45.0, 45.0, 3000), -1e4 * rng.uniform(0.1, 10.0, 100),
                        rng.uniform(-3.0, 3.0, 300)])
    b = a + np.concatenate([10 ** rng.uniform(-6.0, 2.0, 3000), 10 ** rng.uniform(2.0, 5.0, 100),
                            10 ** rng.uniform(-9.0, -6.0, 300)])
    flip = a > 0
    lo, hi = np.where(flip, -b, a), np.where(flip, -a, b)
    la, lb = log_ndtr(lo), log_ndtr(hi)
    want = lb + np.log(-np.expm1(la - lb))
    # narrow intervals: the midpoint rule with its w² correction (error O(w⁴)), which
    # does not cancel as the identity does
    w, m = b - a, 0.5 * (a + b)
    narrow = w < 1e-6
    want[narrow] = (np.log(w) - 0.5 * m**2 - 0.5 * math.log(2 * math.pi)
                    + np.log1p((m**2 - 1) * w**2 / 24))[narrow]
    got = np.asarray(_log_ndtr_diff(jnp.asarray(a), jnp.asarray(b)))
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got[~narrow], want[~narrow], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[narrow], want[narrow], rtol=1e-6)  # cancellation in Φ
    ga, gb = (np.asarray(g) for g in
              jax.vmap(jax.grad(_log_ndtr_diff, argnums=(0, 1)))(jnp.asarray(a), jnp.asarray(b)))
    log_phi = stats.norm.logpdf  # (the far tails: `want` carries ~1e-6 of 4e9, hence 2e-5)
    wide = ~narrow
    np.testing.assert_allclose(ga[wide], -np.exp(log_phi(a) - want)[wide], rtol=2e-5, atol=1e-12)
    np.testing.assert_allclose(gb[wide], np.exp(log_phi(b) - want)[wide], rtol=2e-5, atol=1e-12)


def test_log_ndtr_matches_scipy_and_its_derivative_is_the_mills_ratio():
    """The censored term's log Φ (eq. L2), ``_log_ndtr_diff(−∞, x)``: SciPy's log_ndtr from
    −45 to 45 (across the switch to the asymptotic series at |x| = 30 and the sign change),
    and its derivative d/dx log Φ(x) = φ(x)/Φ(x)."""
    import jax
    import jax.numpy as jnp
    from scipy.special import log_ndtr

    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(-45.0, 45.0, 3000), [-30.0, -29.999, 0.0, 30.0, 31.0]])
    def _log_ndtr(v):
        return _log_ndtr_diff(-jnp.inf, v)

    got = np.asarray(_log_ndtr(jnp.asarray(x)))
    # (beyond 30 the tail Φ(−x) < 5e-198 is dropped: log Φ(31) = −4.9e-211 reads 0)
    np.testing.assert_allclose(got, log_ndtr(x), rtol=1e-12, atol=1e-190)
    g = np.asarray(jax.vmap(jax.grad(_log_ndtr))(jnp.asarray(x)))
    np.testing.assert_allclose(g, np.exp(stats.norm.logpdf(x) - log_ndtr(x)), rtol=1e-9,
                               atol=1e-190)


def test_log_ndtr_diff_at_infinite_bounds_empty_intervals_and_by_finite_differences():
    """Half-lines give log Φ (SciPy), (−∞, ∞) gives 0, an empty interval −∞; the gradient
    agrees with central differences (not the closed form it is built from) across the
    switch to the asymptotic series at |x| = 30, and is 0 at an infinite bound in forward
    mode even when that bound's tangent is infinite. The truncated log-normal prior's
    traced normaliser (its second caller) equals its NumPy constant."""
    import jax
    import jax.numpy as jnp
    from scipy.special import log_ndtr

    from cembond_jax.calibration._bounded import BoundedLogNormal

    f = _log_ndtr_diff
    x = np.array([-50.0, -31.0, -29.0, -2.0, 0.0, 1.5, 29.0, 31.0, 50.0])
    # (beyond 30 the tail Φ(−x) ≈ 1e-198 is dropped: log Φ(31) = −2.7e-211 reads 0)
    np.testing.assert_allclose(np.asarray(f(-jnp.inf, jnp.asarray(x))), log_ndtr(x),
                               rtol=1e-13, atol=1e-190)
    np.testing.assert_allclose(np.asarray(f(jnp.asarray(x), jnp.inf)), log_ndtr(-x),
                               rtol=1e-13, atol=1e-190)
    assert float(f(-jnp.inf, jnp.inf)) == 0.0
    assert float(f(1.0, 1.0)) == -np.inf and float(f(2.0, 1.0)) == -np.inf
    grad = jax.grad(f, argnums=(0, 1))
    h = 1e-6
    for a, b in [(-3.0, -1.0), (-30.5, -29.5), (29.5, 30.5), (-1.0, 2.0), (0.5, 4.0)]:
        num = ((f(a + h, b) - f(a - h, b)) / (2 * h), (f(a, b + h) - f(a, b - h)) / (2 * h))
        np.testing.assert_allclose(np.asarray(grad(a, b)), np.asarray(num), rtol=1e-7,
                                   atol=1e-8)
    # b = s·∞ moves at ∞ per unit of s: the tangent is φ(b)·∞ = 0·∞, which must read 0
    _, dt = jax.jvp(lambda s: f(-1.0, s * jnp.inf), (1.0,), (1.0,))
    assert float(dt) == 0.0
    args = (0.3, 0.8, 0.5, 4.0)
    const = BoundedLogNormal(*args)._log_mass
    traced = jax.jit(lambda *p: BoundedLogNormal(*p)._log_mass)(*args)
    np.testing.assert_allclose(float(traced), float(const), rtol=1e-13)


def _npdf(x, loc=0.0, scale=1.0):
    """Normal density at a scalar, from ``math`` (the quadratures' integrands call it ~10⁵
    times: scipy.stats' per-call overhead made those tests take half a minute)."""
    z = (x - loc) / scale
    return math.exp(-0.5 * z * z) / (scale * math.sqrt(2.0 * math.pi))


def _ncdf(x, loc=0.0, scale=1.0):
    """Normal CDF at a scalar, ``erfc`` from ``math`` (accurate in the lower tail)."""
    return 0.5 * math.erfc(-(x - loc) / (scale * math.sqrt(2.0)))


def _records(I_nodes, y_nodes, sd_I, sd_log, pi, has_I=True, K=5):
    x, w = clock_nodes(K)
    n = np.shape(I_nodes)[0]
    return SampleRecords(np.asarray(I_nodes, float), np.asarray(y_nodes, float), x, w,
                         np.full(n, sd_I), np.full(n, sd_log), pi, np.full(n, has_I))


def _direct(d, j, val, pi, has_I=True):
    """The record's density by direct quadrature over the clock ε (eq. L3 before any
    approximation): ∫ φ(ε) p(I_c | ε) p(σ | ε) dε, the curves interpolated between the
    nodes as the model defines them."""
    x = np.asarray(d.nodes)
    I_n, y_n = np.asarray(d.I_nodes[j]), np.asarray(d.log_mu_nodes[j])
    sI, sy = float(d.sd_I[j]), float(d.sd_log[j])
    I_obs, yv = val[0], math.log(val[1])

    def lin(e, f):
        k = int(np.clip(np.searchsorted(x, e) - 1, 0, x.size - 2))
        return f[k] + (f[k + 1] - f[k]) * (e - x[k]) / (x[k + 1] - x[k])

    def f(e):
        if not has_I:
            pI = 1.0
        elif I_obs >= 1.0:
            pI = _ncdf(-1.0, -lin(e, I_n), sI)  # P(I > 1)
        else:
            pI = _npdf(I_obs, lin(e, I_n), sI)
        m = lin(e, y_n)
        py = (1 - pi) * _npdf(yv, m, sy) + pi * _npdf(yv, m, OUTLIER_SD_LOG)
        return _npdf(e) * pI * py

    return integrate.quad(f, -9, 9, points=list(x), limit=400, epsabs=0, epsrel=1e-10)[0]


def test_replicate_variance_is_scipy_chi2():
    n = np.array([3.0, 4.0, 5.0, 5.0])
    v = np.array([1e-4, 4e-5, 2e-4, 1e-4])
    thr = np.full(4, 1e-3)
    s2 = np.array([2e-4, 1e-5, 3e-4, 4e-7])  # the last one below thr² = 1e-6: censored
    got = np.asarray(ReplicateVariance(n, v, thr).log_prob(s2))
    k = n - 1
    exact = stats.chi2.logpdf(k * s2 / v, k) + np.log(k / v)  # density of s², Jacobian k/v
    np.testing.assert_allclose(got[:3], exact[:3], rtol=1e-10)
    np.testing.assert_allclose(got[3], stats.chi2.logcdf(k[3] * thr[3] ** 2 / v[3], k[3]),
                               rtol=1e-10)


def test_replicate_variance_draws_follow_chi2():
    import jax

    d = ReplicateVariance(np.full(20000, 4.0), np.full(20000, 2e-4), np.full(20000, 1e-6))
    s2 = np.asarray(d.sample(jax.random.PRNGKey(0)))
    assert stats.kstest(3 * s2 / 2e-4, stats.chi2(3).cdf).pvalue > 1e-3


def test_linear_curves_give_scipys_bivariate_normal():
    """I_c = a + bε and ln σ = c + dε (straight curves): the measured pair is bivariate
    normal, ``[I, ln σ] ~ N([a, c], [[b² + s_I², bd], [bd, d² + s_y²]])`` — checked
    against SciPy for a sample whose I_c pins its clock, and with no I_c observed."""
    x, _ = clock_nodes(5)
    a, b, c, dd, s_I, s_y = 0.55, 0.03, math.log(3.0), 0.4, 0.004, 0.12
    d = _records(np.stack([a + b * x] * 2), np.stack([c + dd * x] * 2), s_I, s_y, 0.0,
                 has_I=True)
    d.has_I = np.array([True, False])
    val = np.array([[0.58, 3.9], [0.0, 2.2]])
    got = np.asarray(d.log_prob(val))
    cov = [[b**2 + s_I**2, b * dd], [b * dd, dd**2 + s_y**2]]
    ref0 = stats.multivariate_normal([a, c], cov).logpdf([0.58, math.log(3.9)])
    ref1 = stats.norm.logpdf(math.log(2.2), c, math.hypot(dd, s_y))
    np.testing.assert_allclose(got, [ref0 - math.log(3.9), ref1 - math.log(2.2)],
                               rtol=1e-9)
    assert clock_nodes(1)[0].tolist() == [0.0]


@pytest.mark.parametrize("pi", [0.0, 0.07])
def test_sample_records_match_the_direct_integral(pi):
    """The closed form vs direct quadrature over the clock: a sample in the steep regime
    whose measured I_c pins its clock (where fixed nodes fail), one at the onset kink
    where the clock's conditional is skewed, one without a measured I_c."""
    x, w = clock_nodes(5)
    I = np.stack([0.5 + 0.03 * x, 0.85 + 0.02 * x - 0.002 * x**2, 0.7 + 0.03 * x])
    y = np.stack([np.log(3.0) + 0.4 * x, np.log(2.0) + 0.5 * np.maximum(x, 0.0),
                  np.log(5.0) + 0.3 * x])
    has = np.array([True, True, False])
    d = SampleRecords(I, y, x, w, np.full(3, 0.006), np.full(3, 0.15), pi, has)
    val = np.array([[0.52, 3.4], [0.86, 2.3], [0.0, 4.1]])
    got = np.asarray(d.log_prob(val))
    for j in range(3):
        ref = math.log(_direct(d, j, val[j], pi, has_I=bool(has[j])) / val[j, 1])
        assert got[j] == pytest.approx(ref, abs=1e-7), (j, got[j], ref)


def _triangle_kernel(e, half, sig):
    """Density of a triangular error of half-width ``half`` (two weighings each rounded to
    ``half``) plus N(0, sig²) noise at ``e``: on each linear piece ``α + βu`` of the
    triangle, ∫ (α + βu) N(e − u; 0, sig) du = (α + βe)ΔΦ + β·sig·(φ(z0) − φ(z1))."""
    if sig == 0.0:
        return max(0.0, half - abs(e)) / half**2
    tot = 0.0
    for u0, u1, al, be in ((-half, 0.0, half, 1.0), (0.0, half, half, -1.0)):
        z0, z1 = (u0 - e) / sig, (u1 - e) / sig
        tot += ((al + be * e) * (_ncdf(z1) - _ncdf(z0))
                + be * sig * (_npdf(z0) - _npdf(z1)))
    return tot / half**2


def test_rounding_mixture_converges_to_the_triangular_error():
    """Eq. L7 against a direct integral of the exact rounded measurement: a recorded loss
    that is the difference of two weighings rounded to δ has a triangular error of
    half-width δ_I (plus the extra noise), integrated over the clock by quadrature. A
    sample in regime 2, whose strength pins its clock: the one Gaussian of the same
    variance (``rounding = 1``) is off by up to ~0.65 in log density where the measured
    I_c and strength disagree; the mixture's error falls with M, below 0.005 at M = 4."""
    import jax

    x, w = clock_nodes(5, 2)
    I_n = 0.93 + 0.04 * x + 0.003 * x**2
    y_n = math.log(20.0) + 1.4 * x
    floor, extra, s_y = 0.009, 0.001, 0.15
    half = math.sqrt(6.0) * floor
    vals = np.array([[0.94, 24.0], [0.95, 20.0], [0.91, 26.0], [0.96, 30.0]])

    def lin(e, f):  # the curves of eq. L1, linear beyond the end nodes
        k = int(np.clip(np.searchsorted(x, e) - 1, 0, x.size - 2))
        return f[k] + (f[k + 1] - f[k]) * (e - x[k]) / (x[k + 1] - x[k])

    def exact(I_obs, sigma):
        yv = math.log(sigma)

        def f(e):
            return (_npdf(e) * _triangle_kernel(I_obs - lin(e, I_n), half, extra)
                    * _npdf(yv, lin(e, y_n), s_y))

        return math.log(integrate.quad(f, -9, 9, points=list(x), limit=800, epsabs=0,
                                       epsrel=1e-10)[0] / sigma)

    ref = np.array([exact(*v) for v in vals])
    n = len(vals)
    err = {}
    log_prob = jax.jit(lambda d, v: d.log_prob(v))  # op by op it took ~5 s per M
    for M in (1, 2, 3, 4):
        d = SampleRecords(np.broadcast_to(I_n, (n, x.size)), np.broadcast_to(y_n, (n, x.size)),
                          x, w, np.full(n, math.hypot(extra, floor)), np.full(n, s_y), 0.0,
                          np.full(n, True), sd_round=np.full(n, floor), rounding=M)
        err[M] = float(np.max(np.abs(np.asarray(log_prob(d, vals)) - ref)))
    assert err[1] > 0.3
    assert err[1] > err[2] > err[3] > err[4]
    assert err[4] < 5e-3


def test_rounding_leaves_rows_without_a_measured_ic_and_draws_the_triangle():
    """The rounding only touches an observed, uncensored I_c: a sample without one, or
    censored at 1, has the same density for any M, and M = 1 with the floor given is L3's
    one Gaussian bit for bit; draws of the measured I_c follow the mixture of eq. L7 for
    each M (KS against its CDF, written out here), have the variance δ_I²/6 = floor², and at
    M = 8 with no extra noise follow the triangle (KS against SciPy's ``triang``)."""
    import jax

    x, w = clock_nodes(5)
    I = np.stack([0.7 + 0.03 * x, 0.985 + 0.01 * x])
    y = np.stack([np.log(5.0) + 0.3 * x, np.log(30.0) + 0.1 * x])
    val = np.array([[0.0, 4.1], [1.0, 31.0]])
    has = np.array([False, True])
    dens = [np.asarray(SampleRecords(I, y, x, w, np.full(2, 0.009), np.full(2, 0.15), 0.03,
                                     has, sd_round=np.full(2, 0.009), rounding=M)
                       .log_prob(val)) for M in (1, 3)]
    np.testing.assert_allclose(dens[0], dens[1], rtol=1e-12)
    I1 = np.stack([0.6 + 0.03 * x, 0.9 + 0.02 * x])
    v1 = np.array([[0.61, 4.0], [0.93, 20.0]])
    plain = SampleRecords(I1, y, x, w, np.full(2, 0.01), np.full(2, 0.15), 0.03, np.full(2, True))
    given = SampleRecords(I1, y, x, w, np.full(2, 0.01), np.full(2, 0.15), 0.03, np.full(2, True),
                          sd_round=np.full(2, 0.009), rounding=1)
    np.testing.assert_array_equal(np.asarray(plain.log_prob(v1)), np.asarray(given.log_prob(v1)))
    n, floor, extra = 20000, 0.009, 0.002
    half = math.sqrt(6.0) * floor
    for M in (1, 2, 3):
        d = SampleRecords(np.full((n, 5), 0.5), np.full((n, 5), 1.0), x, w,
                          np.full(n, math.hypot(extra, floor)), np.full(n, 0.1), 0.0,
                          np.full(n, True), sd_round=np.full(n, floor), rounding=M)
        e = np.asarray(d.sample(jax.random.PRNGKey(M)))[:, 0] - 0.5
        assert np.std(e) == pytest.approx(math.hypot(extra, floor), rel=0.03), M
        j = np.arange(-(M - 1), M)
        wj, sj = (M - np.abs(j)) / M**2, math.sqrt(extra**2 + (floor / M) ** 2)
        cdf = lambda v, j=j, wj=wj, sj=sj, M=M: np.sum(  # noqa: E731
            wj * stats.norm.cdf((np.asarray(v)[:, None] - j * half / M) / sj), axis=1)
        assert stats.kstest(e, cdf).pvalue > 1e-3, M
    d = SampleRecords(np.full((n, 5), 0.5), np.full((n, 5), 1.0), x, w, np.full(n, floor),
                      np.full(n, 0.1), 0.0, np.full(n, True), sd_round=np.full(n, floor),
                      rounding=8)
    e = np.asarray(d.sample(jax.random.PRNGKey(8)))[:, 0] - 0.5
    assert np.std(e) == pytest.approx(floor, rel=0.03)
    assert stats.kstest(e, stats.triang(0.5, loc=-half, scale=2 * half).cdf).pvalue > 1e-3


def test_refined_clock_nodes_keep_the_gauss_hermite_sums_and_straight_curves():
    """``clock_nodes(K, r)``: the K Gauss–Hermite nodes with ``r − 1`` more in every gap,
    weight 0 on the added ones, so the sums over the weights still integrate N(0, 1)'s
    moments exactly to degree 2K − 1; a straight curve is the same curve on any nodes (the
    density unchanged), a curve with a kink between two nodes is not."""
    x, w = clock_nodes(5, 3)
    x5, w5 = clock_nodes(5)
    assert x.size == 13 and np.all(np.diff(x) > 0)
    np.testing.assert_array_equal(x[::3], x5)
    np.testing.assert_array_equal(w[::3], w5)
    assert np.count_nonzero(w) == 5
    for k, m in ((0, 1.0), (2, 1.0), (4, 3.0), (6, 15.0), (8, 105.0), (3, 0.0), (9, 0.0)):
        assert float(w @ x**k) == pytest.approx(m, abs=1e-10), k
    a, b, c, dd = 0.55, 0.03, math.log(3.0), 0.4
    val = np.array([[0.58, 3.9], [0.50, 2.0]])

    def logp(xx, ww, kink=0.0):
        I = np.stack([a + b * xx] * 2)
        y = np.stack([c + dd * xx + kink * np.maximum(xx - 0.3, 0.0)] * 2)
        return np.asarray(SampleRecords(I, y, xx, ww, np.full(2, 0.004), np.full(2, 0.12),
                                        0.02, np.array([True, True])).log_prob(val))

    np.testing.assert_allclose(logp(x, w), logp(x5, w5), rtol=1e-12)
    assert np.max(np.abs(logp(x, w, kink=2.0) - logp(x5, w5, kink=2.0))) > 1e-3
    # a censored sample (I_c = 1): its P(I_c ≥ 1) and clock moments use the weighted sums
    # only, so the refined nodes of a bent curve give the same ones
    def censored(xx, ww):
        I = (0.985 + 0.01 * xx - 0.002 * np.maximum(xx, 0.0) ** 2)[None]
        d = SampleRecords(I, (np.log(30.0) + 0.1 * xx)[None], xx, ww, np.full(1, 0.009),
                          np.full(1, 0.15), 0.05, np.array([True]))
        return np.asarray(d.censored_clock()).ravel()

    np.testing.assert_allclose(censored(x, w), censored(x5, w5), rtol=1e-12)


@pytest.mark.parametrize("tau", [0.0, 0.02, 0.054, 0.06, 0.087, 0.1, 0.15, 0.3])
def test_clock_refinement_is_the_smallest_that_keeps_the_gaps_close(tau):
    """The rule of ``clock_refine = 0``: the fewest nodes per gap for which every gap within
    |ε| ≤ 2.5 spans ≤ CLOCK_GAP_MAX in ln t at clock spread τ."""
    def widest(r):
        x, _ = clock_nodes(5, r)
        mid = 0.5 * (x[1:] + x[:-1])
        return tau * np.max(np.diff(x)[np.abs(mid) <= 2.5])

    r = clock_refinement(tau, 5)
    assert widest(r) <= CLOCK_GAP_MAX + 1e-12
    assert r == 1 or widest(r - 1) > CLOCK_GAP_MAX
    assert clock_refinement(tau, 1) == 1


def test_auto_refinement_is_resolved_from_the_starts():
    """``RunConfig.clock_refine = 0`` becomes concrete from the chains' starting clock
    spread (median over chains); an explicit value and ``clock_nodes = 1`` are kept."""
    from cembond_jax.calibration import RunConfig, build_priors
    from cembond_jax.calibration._runner import resolve_clock_refine

    pri = build_priors(None, 1.0)
    init = {"clock_sd": np.log(np.array([0.09, 0.1, 0.11]))}  # halfnormal: log coordinate
    assert resolve_clock_refine(RunConfig(), pri, init).clock_refine == 2
    assert resolve_clock_refine(RunConfig(), pri,
                                {"clock_sd": np.log(np.full(2, 0.04))}).clock_refine == 1
    assert resolve_clock_refine(RunConfig(clock_refine=3), pri, init).clock_refine == 3
    assert resolve_clock_refine(RunConfig(clock_nodes=1), pri, {}).clock_refine == 1
    assert RunConfig().model_kwargs()["clock_refine"] == 1  # the start search: unrefined


def test_a_posterior_spread_beyond_the_nodes_is_reported():
    """``diagnostics.txt`` says so when the posterior clock spread needs more refinement
    than the start gave, and stays silent when it does not."""
    import arviz

    from cembond_jax.calibration import RunConfig
    from cembond_jax.calibration._calibrate import clock_lines

    def idata(tau):
        return arviz.from_dict(posterior={"clock_sd": np.full((2, 50), tau)})

    assert clock_lines(idata(0.05), RunConfig(clock_refine=1)) == []
    (line,) = clock_lines(idata(0.1), RunConfig(clock_refine=1))
    assert "clock_refine = 2" in line and "0.1" in line
    assert clock_lines(idata(0.1), RunConfig(clock_refine=2)) == []
    assert clock_lines(idata(0.1), RunConfig(clock_nodes=1, clock_refine=1)) == []


def test_censored_term_is_the_integral_above_one():
    """A measured I_c of 1 (clipped by the conversion) scores P(I_c,meas ≥ 1) and the
    strength given it: its I_c part is exact for I_c linear in the clock, and the whole
    matches the direct integral over the clock."""
    x, _ = clock_nodes(5)
    a, b, s_I = 0.985, 0.01, 0.009
    d = _records((a + b * x)[None], (np.log(30.0) + 0.1 * x)[None], s_I, 0.15, 0.05)
    l_I = float(np.asarray(d.censored_clock()[0])[0])
    p_cens = integrate.quad(lambda e: stats.norm.pdf(e) * stats.norm.sf(1.0, a + b * e, s_I),
                            -9, 9, epsabs=0, epsrel=1e-12)[0]
    assert l_I == pytest.approx(math.log(p_cens), rel=1e-9)
    val = np.array([1.0, 28.0])
    got = float(d.log_prob(val[None])[0])
    assert got == pytest.approx(math.log(_direct(d, 0, val, 0.05) / 28.0), abs=0.01)
    # and it is not the density just below 1: censoring changes the value
    assert abs(got - float(d.log_prob(np.array([[0.999999, 28.0]]))[0])) > 0.1


def test_outlier_probability_is_the_mixture_responsibility():
    x, _ = clock_nodes(5)
    I = np.stack([0.6 + 0.02 * x] * 2)
    y = np.stack([np.log(5.0) + 0.3 * x] * 2)
    d = _records(I, y, 0.006, 0.12, 0.03)
    p = np.asarray(d.outlier_prob(np.array([[0.6, 5.1], [0.6, 0.8]])))  # the second broke
    assert p[0] < 0.05 and p[1] > 0.95


def test_sample_records_draws_follow_the_density():
    """Predictive draws (a clock, the noise, clipping at 1) have the density's moments."""
    import jax

    x, _ = clock_nodes(5)
    n = 40000
    I = np.broadcast_to(0.6 + 0.03 * x, (n, 5))
    y = np.broadcast_to(np.log(4.0) + 0.3 * x, (n, 5))
    v = np.asarray(_records(I, y, 0.006, 0.12, 0.0).sample(jax.random.PRNGKey(1)))
    assert np.mean(v[:, 0]) == pytest.approx(0.6, abs=1e-3)
    assert np.std(v[:, 0]) == pytest.approx(math.hypot(0.03, 0.006), rel=0.02)
    assert np.corrcoef(v[:, 0], np.log(v[:, 1]))[0, 1] == pytest.approx(
        0.03 * 0.3 / math.hypot(0.03, 0.006) / math.hypot(0.3, 0.12), rel=0.03)


@pytest.mark.parametrize("rounding", [1, 3])
def test_sample_records_score_has_mean_zero_under_its_own_draws(rounding):
    """E[∇θ log p(v | θ)] = 0 when v is drawn by the distribution's own sampler, in the
    five directions of θ: the density (eqs. L1, L3, L4, L7) is normalised along them and
    agrees with the law ``sample`` draws (the shape of the rounding error is tested apart).
    θ: shifts of the two curves, log sds of I_c and ln σ, logit of the outlier weight;
    kinked curves on refined nodes (zero-weight nodes between the Gauss–Hermite ones), I_c
    below 1 (the censored clock is an approximation, checked elsewhere). The same identity
    on whole campaigns: ``inference/score_check.py --generator model``."""
    import jax
    import jax.numpy as jnp

    x, w = clock_nodes(5, 2)
    n = 20000
    I0 = 0.5 + 0.05 * x + 0.01 * x**2
    y0 = np.log(4.0) + 0.6 * np.maximum(x, 0.0)

    def dist(th):
        dI, dy, lsI, lsy, lpi = th
        sd_I = jnp.full(n, jnp.exp(lsI))
        return SampleRecords(jnp.broadcast_to(I0 + dI, (n, x.size)),
                             jnp.broadcast_to(y0 + dy, (n, x.size)), x, w, sd_I,
                             jnp.full(n, jnp.exp(lsy)), jax.nn.sigmoid(lpi),
                             np.ones(n, bool), sd_round=0.8 * sd_I, rounding=rounding)

    th0 = jnp.array([0.0, 0.0, np.log(0.01), np.log(0.15), -3.0])
    v = dist(th0).sample(jax.random.PRNGKey(3))
    assert float(jnp.max(v[:, 0])) < 1.0  # no censored record
    # (n, 5); compiled: op by op, the jvp of 20 000 records took ~20 s
    score = np.asarray(jax.jit(jax.jacfwd(lambda th: dist(th).log_prob(v)))(th0))
    mean, se = score.mean(0), score.std(0, ddof=1) / np.sqrt(n)
    assert np.all(np.isfinite(score))
    assert np.all(np.abs(mean) < 4.0 * se), (mean / se).round(2)


# --------------------------------------------------------------------------- calibrations

CLOCK_SD, K_TRUE = 0.10, 40.0
TRUE = {"i_T": 0.9, "D": 25.0, "t_T": 8.0}


@pytest.fixture(scope="module")
def fits():
    import dataclasses

    from cembond_jax.calibration import RunConfig, calibrate
    from cembond_jax.calibration._synthetic import clock_spread_tables

    ic, st, log_clock = clock_spread_tables(seed=11, clock_sd=CLOCK_SD, reps=5, k=K_TRUE,
                                            with_clocks=True, **TRUE)
    # the planted outlier: a sample in regime 2 that broke at a fifth of its strength
    j = int(np.flatnonzero(np.asarray(st.t_h) == 12.0)[0])
    sig = np.asarray(st.sigma).copy()
    sig[j] *= 0.2
    planted = dataclasses.replace(st, sigma=sig)
    run = RunConfig(chains=2, warmup=300, draws=300, seed=4, init_candidates=64,
                    progress_bar=False)
    meta = {"synthetic": True}
    clean = calibrate(ic, st, metadata=meta, run=run)
    # the same model for the pair: the refinement the clean fit chose (not chosen again)
    same = dataclasses.replace(run, clock_refine=int(clean.attrs["clock_refine"]))
    return {"clean": clean, "planted": calibrate(ic, planted, metadata=meta, run=same),
            "row": j, "log_clock": log_clock}


@pytest.mark.slow  # two calibrations, ~2 min on 2 cores
def test_per_sample_clocks_recover_a_known_spread(fits):
    """The spread is found (its 90 % interval covers the truth and excludes small values),
    and the posterior knows no more about it than exactly known clocks would tell: its sd is
    not below ``τ̂/√(2n)`` with τ̂ the realised spread of the n drawn clocks, the sd of the
    estimate from those clocks known exactly (less 10 % for the Monte Carlo error of an sd
    from 600 draws). The clock curves on the 5 nodes alone gave 0.0071 against 0.0086 here
    (docs/calibration.md §8); the automatic refinement splits every gap in 2 at this
    spread."""
    cal = fits["clean"]
    s = cal.summary.set_index("parameter") if "parameter" in cal.summary.columns \
        else cal.summary
    lo, hi = s.loc["clock_sd", "hdi_5%"], s.loc["clock_sd", "hdi_95%"]
    assert cal.attrs["clock_refine"] == 2
    assert lo <= CLOCK_SD <= hi, (lo, hi)
    assert lo > 0.03  # the spread is found, not just allowed
    lc = fits["log_clock"]
    bound = math.sqrt(np.mean(lc**2)) / math.sqrt(2 * lc.size)
    assert s.loc["clock_sd", "sd"] >= 0.9 * bound, (s.loc["clock_sd", "sd"], bound)
    assert cal.numbers["divergences"] == 0


@pytest.mark.slow
def test_a_planted_outlier_is_listed_and_barely_moves_k(fits):
    post = {n: fits[n].idata.posterior["k"].values.ravel() for n in ("clean", "planted")}
    shift = abs(post["planted"].mean() - post["clean"].mean())
    assert shift < 0.5 * post["clean"].std(), (shift, post["clean"].std())
    p = fits["planted"].idata.constant_data["outlier_prob"].values
    assert p[fits["row"]] > 0.5 and np.sum(p > 0.5) <= 2
    assert f"strength row {fits['row'] + 1}:" in fits["planted"].diagnostics


def test_clock_curve_check_finds_the_interpolation_error_and_the_refinement_that_fixes_it():
    """The posterior check of eq. L1's clock-node curves (``_clock_check``), on the bundled
    campaign's records with draws at its generator's values (SYNTHETIC): the interpolation
    error of ln σ falls as the nodes are refined (each doubling of the nodes per gap cuts
    it by > 1.5: the onset kink keeps it from second order), the 5 nodes alone miss by more
    than a quarter of the load scatter (the diagnostics line, with a refinement that
    passes), and 8 parts per gap pass."""
    import warnings

    import arviz as az
    import tomllib

    from cembond_jax.calibration import RunConfig
    from cembond_jax.calibration._calibrate import prepare_data
    from cembond_jax.calibration._cli import _campaign_inputs
    from cembond_jax.calibration._clock_check import (
        CLOCK_CURVE_TOL,
        clock_curve_errors,
        clock_curve_lines,
    )
    from cembond_jax.data import reference_campaign_path

    path = reference_campaign_path()
    ic, st, meta = _campaign_inputs(path)
    data = prepare_data(ic, st, R_mm=float(meta.get("R_mm", 12.5)),
                        ic_sd_floor=meta.get("ic_sd_floor"))
    g = tomllib.loads((path / "campaign.toml").read_text())["generator"]
    D = np.array([g["series"][s]["D_mm2_h"] for s in data.series])
    tT = np.array([g["series"][s]["t_T_h"] for s in data.series])
    kw = dict(n_nodes=32, smoothing=0.002, solver="exact", law="field", surface="dirichlet",
              R_mm=data.R_mm)
    err = clock_curve_errors(data, g["i_T"], D, tT, g["k"], 0.054, clock_nodes_n=5,
                             refines=[1, 2, 4, 8], model_kw=kw)
    dy = [err[r][0] for r in (1, 2, 4, 8)]
    assert dy[0] > 0.1 and all(a > 1.5 * b for a, b in zip(dy, dy[1:], strict=False))
    one = np.ones((1, 4))
    post = {"i_T": g["i_T"] * one, "k": g["k"] * one, "clock_sd": 0.054 * one,
            "sigma_log": 0.15 * one, "D_mm2_per_h": np.broadcast_to(D, (1, 4, D.size)),
            "t_T_h": np.broadcast_to(tT, (1, 4, D.size))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = az.from_dict(posterior=post, coords={"series": list(data.series)},
                             dims={"D_mm2_per_h": ["series"], "t_T_h": ["series"]})
    (line,) = clock_curve_lines(idata, RunConfig(clock_refine=1), data)
    need = int(line.split("clock_refine = ")[1].split()[0])
    err_need = clock_curve_errors(data, g["i_T"], D, tT, g["k"], 0.054, clock_nodes_n=5,
                                  refines=[need], model_kw=kw)[need][0]
    assert err_need <= CLOCK_CURVE_TOL * 0.15
    assert clock_curve_lines(idata, RunConfig(clock_refine=8), data) == []
    assert clock_curve_lines(idata, RunConfig(clock_nodes=1), data) == []
