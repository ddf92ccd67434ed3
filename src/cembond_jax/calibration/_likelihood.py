"""The measurement model of the calibration: one lab sample, one replicate table row
(docs/calibration.md §1, eqs. L1–L7).

Two NumPyro distributions, each with one implementation of its log-density that the
sampler, the pointwise log-likelihood (LOO) and the tests share:

* :class:`SampleRecords` — the joint density of one sample's measured ``I_c`` and strength
  ``σ`` (eq. L3): the sample dried on its own clock (eq. L1), integrated over in closed
  form on the piecewise-linear curves between the clock nodes; the measured ``I_c`` is
  censored at 1 (the conversion clips it there, eq. L2); ``ln σ`` is a two-component
  mixture, the load scatter and a broad outlier component for samples that broke early
  (eq. L4).
* :class:`ReplicateVariance` — the sample variance ``s²`` of ``n`` replicates,
  ``(n − 1)s²/v ~ χ²ₙ₋₁`` (eq. L5), left-censored below the balance resolution, where
  replicates that rounded alike show ``s = 0``.
"""

from __future__ import annotations

import functools

import numpy as np
import numpyro.distributions as dist

OUTLIER_SD_LOG = 1.0
"""sd of ln σ in the outlier component (eq. L4): a sample that broke at a tenth of its
strength (ln 0.1 ≈ −2.3) is 2.3 sd out, against ~15 sd in the load scatter (~0.15)."""
CLOCK_NODES = 5
"""Gauss–Hermite nodes of the clock (eq. L1): the curves are evaluated at these clock values
per measured time (and at ``clock_refine − 1`` more in every gap between them; the cost of
the likelihood grows with both) and interpolated linearly between them
(docs/calibration.md §1)."""
SD_CENSOR_MIN = 1e-4
"""Smallest censoring threshold of a replicate sd (I_c units) when no resolution is known."""


CLOCK_GAP_MAX = 0.09
"""Widest gap between clock nodes, in ``ln t`` (``τ·Δx``), that :func:`clock_refinement`
allows: the curves' onset kink and steep rise are features in log time, and a coarser
piecewise-linear curve gave the clock spread spurious information (docs/calibration.md §8:
posterior sds below the bound of exactly known clocks at τ = 0.1 on 5 nodes)."""


@functools.lru_cache(maxsize=16)
def clock_nodes(n: int, refine: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Probabilists' Gauss–Hermite nodes ``x_k`` and weights ``w_k`` (Σ w = 1) for
    ``E[f(ε)], ε ~ N(0, 1)`` (eq. L1); ``n = 1`` gives the single node 0 (no spread).

    ``refine > 1`` splits every gap between the nodes into ``refine`` equal parts: the
    piecewise-linear curves of eq. L3 then have ``(n − 1)·refine + 1`` nodes, and the added
    nodes carry weight 0, so that the Gauss–Hermite sums over the weights (the replicate
    rows' mean and variance, eqs. L5–L6, the censored samples' moments) are unchanged."""
    if n <= 1:
        return np.zeros(1), np.ones(1)
    x, w = np.polynomial.hermite_e.hermegauss(int(n))
    w = w / w.sum()
    r = int(refine)
    if r <= 1:
        return x, w
    f = np.arange(r) / r
    xf = np.concatenate([(x[:-1, None] + np.diff(x)[:, None] * f[None, :]).ravel(), x[-1:]])
    wf = np.zeros(xf.size)
    wf[::r] = w
    return xf, wf


CLOCK_REFINE_MAX = 8
"""Largest ``clock_refine`` (the config's limit): the automatic choice stops there."""
ROUNDING = 1
"""Default components per weighing of the rounding error of a sample's measured I_c (eq. L7;
1: a Gaussian of the rounding's variance)."""
ROUNDING_MAX = 8
"""Largest ``rounding`` (``[model] rounding_components``' limit)."""


def clock_refinement(tau: float, n: int) -> int:
    """The smallest ``refine`` of :func:`clock_nodes` (at most :data:`CLOCK_REFINE_MAX`)
    whose gaps with their midpoint within ``|ε| ≤ 2.5`` (98.8 % of the samples) span at most
    :data:`CLOCK_GAP_MAX` in ``ln t`` at clock spread ``tau`` (1 for ``n = 1`` or a
    non-finite ``tau``)."""
    import math

    if n <= 1 or not np.isfinite(tau):
        return 1
    x, _ = clock_nodes(n)
    gaps, mids = np.diff(x), 0.5 * (x[1:] + x[:-1])
    g = float(np.max(gaps[np.abs(mids) <= 2.5], initial=float(gaps.min())))
    return min(max(1, math.ceil(float(tau) * g / CLOCK_GAP_MAX - 1e-9)), CLOCK_REFINE_MAX)


def _interp_lin(e, x, f):
    """Piecewise-linear interpolation of ``f`` (…, K) given at nodes ``x`` (K,) at points
    ``e`` (…, Q), extrapolated linearly beyond the end nodes."""
    import jax.numpy as jnp

    K = x.shape[0]
    if K == 1:
        return jnp.broadcast_to(f[..., :1], e.shape)
    j = jnp.clip(jnp.searchsorted(jnp.asarray(x), e) - 1, 0, K - 2)  # segment index
    x0, x1 = jnp.asarray(x)[j], jnp.asarray(x)[j + 1]
    f0 = jnp.take_along_axis(f, j, axis=-1)
    f1 = jnp.take_along_axis(f, j + 1, axis=-1)
    return f0 + (f1 - f0) * (e - x0) / (x1 - x0)


_FAR = 1e4
"""Stand-in for ±∞ at the outer ends of the end segments (in units of the clock's sd):
finite, so that the gradients of ``log Φ`` stay finite."""


def _segments(f, x):
    """Intercepts, slopes and bounds of the piecewise-linear curve through ``(x_k, f_k)``,
    (…, K) → (…, K−1) each; the end segments run on to ∓∞ (linear extrapolation, as
    :func:`_interp_lin`). ``K = 1`` gives one flat segment."""
    import jax.numpy as jnp

    K = x.shape[0]
    if K == 1:
        return f, jnp.zeros_like(f), jnp.array([-_FAR]), jnp.array([_FAR])
    slope = (f[..., 1:] - f[..., :-1]) / (x[1:] - x[:-1])
    icpt = f[..., :-1] - slope * x[:-1]
    lo = jnp.concatenate([jnp.array([-_FAR]), x[1:-1]])
    hi = jnp.concatenate([x[1:-1], jnp.array([_FAR])])
    return icpt, slope, lo, hi


_SERIES_AT = 30.0
"""``|x|`` beyond which :func:`_tail` takes the asymptotic series of ``log Φ(−|x|)``
(terms to ``x⁻¹⁰``: the first one left out, ``55205/6 x⁻¹²``, is 1.7·10⁻¹⁴ at 30) instead
of ``log erfc``, whose ``erfc`` would underflow near 38.5."""
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def _tail(x):
    """``Φ(−|x|)`` (0 where it underflows) and its log, from one ``erfc``; the log from the
    asymptotic series ``−x²/2 − ln(|x|√2π) − x⁻² + 5/2 x⁻⁴ − 37/3 x⁻⁶ + 353/4 x⁻⁸ −
    4081/5 x⁻¹⁰`` beyond :data:`_SERIES_AT`."""
    from .._jax import jax, jnp

    lax = jax.lax

    ax = jnp.abs(x)
    far = ax > _SERIES_AT
    q = 0.5 * lax.erfc(jnp.minimum(ax, _SERIES_AT) * np.sqrt(0.5))
    big = jnp.maximum(ax, _SERIES_AT)
    u = 1.0 / big**2
    log_ = jnp.log(jnp.where(far, big, q))  # one log per element: ln|x| far out, else ln q
    series = (-0.5 * big**2 - log_ - _LOG_SQRT_2PI
              + u * (-1.0 + u * (2.5 + u * (-37.0 / 3.0 + u * (88.25 - u * 816.2)))))
    return jnp.where(far, 0.0, q), jnp.where(far, series, log_)


def _log_ndtr_diff_jvp(primals, tangents):
    from .._jax import jnp

    (a, b), (da, db) = primals, tangents
    out = _log_ndtr_diff_impl(a, b)
    # at an infinite bound φ is 0 and its tangent may be infinite (a scale's): 0, not NaN
    wb = jnp.exp(-0.5 * b**2 - _LOG_SQRT_2PI - out)
    wa = jnp.exp(-0.5 * a**2 - _LOG_SQRT_2PI - out)
    return out, (jnp.where(wb == 0.0, 0.0, wb * db) - jnp.where(wa == 0.0, 0.0, wa * da))


def _log_ndtr_diff_impl(a, b):
    from .._jax import jnp

    flip = a > 0.0  # Φ(b) − Φ(a) = Φ(−a) − Φ(−b): the lower bound is then ≤ 0
    lo, hi = jnp.where(flip, -b, a), jnp.where(flip, -a, b)
    q_lo, l_lo = _tail(lo)  # Φ(lo) and its log
    q_hi, l_hi = _tail(hi)  # Φ(−|hi|) and its log
    # hi ≤ 0: Φ(hi)·(1 − Φ(lo)/Φ(hi)); hi > 0: 1 − Φ(−hi) − Φ(lo), which is at least
    # Φ(hi) − ½ (no cancellation: the bounds of a segment are never that close)
    across = hi > 0.0
    x = jnp.where(across, q_hi + q_lo, jnp.exp(jnp.minimum(l_lo - l_hi, -1e-300)))
    return jnp.where(across, 0.0, l_hi) + jnp.log1p(-x)


def _log_ndtr_diff(a, b):
    """``log(Φ(b) − Φ(a))`` for ``a < b``, accurate in both tails: two ``erfc`` (where
    ``log_ndtr`` twice took eight), and the closed-form derivative
    ``∂/∂a = −φ(a)/(Φ(b) − Φ(a))``, ``∂/∂b = φ(b)/(…)`` instead of differentiating the
    branches (0 at an infinite bound, whatever its tangent). ``a ≥ b`` gives ``−∞`` (its
    gradient ∓∞): an empty interval has no mass. Very close bounds lose relative
    precision (1e-6 at a width of 1e-9, tested; the callers' bounds, clock segments and
    censoring thresholds, are far wider)."""
    return _log_ndtr_diff_custom()(a, b)


@functools.lru_cache(maxsize=1)
def _log_ndtr_diff_custom():
    from .._jax import jax

    f = jax.custom_jvp(_log_ndtr_diff_impl)
    f.defjvp(_log_ndtr_diff_jvp)
    return f


class SampleRecords(dist.Distribution):
    """Joint density of ``(I_c measured, σ measured)`` per sample (eqs. L1–L4, L7).

    The sample's true ``(I_c, ln σ)`` moves along its series curve with its clock
    ε ~ N(0, 1) (eq. L1): the curves are known at the Gauss–Hermite nodes ``x_k`` of ε and
    linear between them (and beyond the end nodes). On each segment the measured I_c and
    ln σ are Gaussian and linear in ε, so the integral over the clock is a sum of closed
    forms, one per segment and mixture component (eq. L3): exact for the curves so
    interpolated, however sharply the measured I_c pins the clock. ``ln σ`` is a mixture
    of the load scatter (``sd_log``) and a broad outlier component of weight
    ``outlier_frac`` (eq. L4). A measured I_c of 1 is censored (the conversion clips it
    there, eq. L2): it scores ``P(I_c,meas ≥ 1)``, with the clock then approximated as
    Gaussian (truncated-normal moments) for the strength — the one approximation.

    Args:
        I_nodes: true index of each sample at each clock node, (n, K).
        log_mu_nodes: ``ln`` of its median strength at each node, (n, K).
        nodes: the clock nodes ``x_k`` (K,), ascending; ``weights``: their Gauss–Hermite
            weights, Σ = 1 (used for the censored samples' moments).
        sd_I: sd of one measured I_c (n,): replicate noise and the balance resolution.
        sd_log: sd of ln σ in the load scatter (n,).
        outlier_frac: weight π of the outlier component (scalar; 0 switches it off).
        has_I: whether the sample's I_c is observed (n,) bool; the value's I_c entry is
            ignored where it is not.
        sd_round: the part of ``sd_I`` that is the balance's rounding, ``δ_I/√6`` with
            ``δ_I`` the resolution in I_c units (n,); default 0.
        rounding: components ``M`` of each weighing's uniform rounding error (eq. L7):
            1 (the default) takes the rounding as Gaussian (``sd_round`` inside ``sd_I``);
            ``M > 1`` takes the recorded loss as the difference of two weighings each
            rounded to ``δ``, a triangular error of half-width ``δ_I``, as a mixture of
            ``2M − 1`` Gaussians (exact as ``M → ∞``).

    The value is an array (n, 2) of ``[I_c, σ]``.
    """

    arg_constraints: dict = {}
    pytree_data_fields = ("I_nodes", "log_mu_nodes", "nodes", "weights", "sd_I", "sd_log",
                          "outlier_frac", "has_I", "sd_round")
    pytree_aux_fields = ("rounding",)

    def __init__(self, I_nodes, log_mu_nodes, nodes, weights, sd_I, sd_log, outlier_frac,
                 has_I, sd_round=None, rounding: int = 1, *, validate_args=None):
        import jax.numpy as jnp

        self.I_nodes, self.log_mu_nodes = jnp.asarray(I_nodes), jnp.asarray(log_mu_nodes)
        self.nodes, self.weights = jnp.asarray(nodes), jnp.asarray(weights)
        self.sd_I, self.sd_log = jnp.asarray(sd_I), jnp.asarray(sd_log)
        self.outlier_frac = jnp.asarray(outlier_frac)
        self.has_I = jnp.asarray(has_I, bool)
        self.sd_round = (jnp.zeros_like(self.sd_I) if sd_round is None
                         else jnp.broadcast_to(jnp.asarray(sd_round, float), self.sd_I.shape))
        self.rounding = int(rounding)
        if not 1 <= self.rounding <= ROUNDING_MAX:
            raise ValueError(f"rounding must be in 1..{ROUNDING_MAX}, got {rounding}")
        super().__init__(batch_shape=self.I_nodes.shape[:-1], event_shape=(2,),
                         validate_args=validate_args)

    @property
    def support(self):
        return dist.constraints.real_vector

    def censored_clock(self):
        """``(ℓ, μ, v)`` of a censored measurement (``I_c,meas ≥ 1``): ``log P(I_c,meas ≥ 1)``
        and the mean and variance of the clock given it, from the statistical
        linearisation of I in ε over the nodes (exact when I is linear in ε)."""
        import jax.numpy as jnp

        w, x = self.weights, self.nodes
        mI = self.I_nodes @ w
        g = self.I_nodes @ (w * x)  # slope of I in ε (E[x²] = 1)
        resid = jnp.maximum((self.I_nodes - mI[..., None]) ** 2 @ w - g**2, 0.0)
        sd_tot = jnp.sqrt(g**2 + self.sd_I**2 + resid)
        z = (1.0 - mI) / sd_tot
        l_cens = _log_ndtr_diff(-jnp.inf, -z)  # log Φ(−z), with its closed-form derivative
        lam = jnp.exp(-0.5 * z**2 - _LOG_SQRT_2PI - l_cens)  # inverse Mills ratio φ/Φ
        rho = g / sd_tot
        return l_cens, rho * lam, jnp.maximum(1.0 - rho**2 * lam * (lam - z), 1e-6)

    def _terms(self, value):
        """log of the integral over each segment, per mixture component: (n, K−1) twice,
        plus ``−ln σ`` (the Jacobian of the strength)."""
        import jax.numpy as jnp
        from jax.scipy.special import logsumexp

        I_obs, y = value[..., 0], jnp.log(value[..., 1])
        censored = self.has_I & (I_obs >= 1.0)
        use_I = (self.has_I & ~censored)[..., None]
        l_c, mu_c, v_c = self.censored_clock()
        # the clock's distribution before the strength: N(0, 1), or given the censoring
        mu0 = jnp.where(censored, mu_c, 0.0)[..., None]
        v0 = jnp.where(censored, v_c, 1.0)[..., None]
        # (n, K−1, J): segments of the curves, J components of the rounding error (eq. L7)
        a, b, lo, hi = (u[..., None] for u in _segments(self.I_nodes, self.nodes))
        c, d, _, _ = (u[..., None] for u in _segments(self.log_mu_nodes, self.nodes))
        offset, log_wj, sI = self._rounding_mixture()
        mu0, v0, use_I = mu0[..., None], v0[..., None], use_I[..., None]
        I_o, y_o = I_obs[..., None, None] - offset, y[..., None, None]

        # eq. L3's closed form: the exponent −½(Pε² − 2hε + G) of the three Gaussians'
        # product, per part; the prior's and the measured I_c's parts do not depend on s_y
        p0, h0 = 1.0 / v0, mu0 / v0
        g0 = mu0 * h0
        qI = jnp.where(use_I, 1.0 / sI**2, 0.0)
        eI = I_o - a
        pI, hI, gI = qI * b**2, qI * b * eI, qI * eI**2
        log_n = (-0.5 * jnp.log(v0) - _LOG_SQRT_2PI
                 + jnp.where(use_I, log_wj - jnp.log(sI) - _LOG_SQRT_2PI, 0.0))
        e_y = y_o - c

        # a mixture axis before the segments': the load scatter and the outlier component
        s_y = jnp.stack([self.sd_log, jnp.full_like(self.sd_log, OUTLIER_SD_LOG)],
                        axis=-1)[..., None, None]  # (n, 2, 1, 1)
        p0, h0, g0, pI, hI, gI, log_n, e_y, d, lo, hi, use_I = (
            u[..., None, :, :] for u in (p0, h0, g0, pI, hI, gI, log_n, e_y, d, lo, hi, use_I))
        # ∫_lo^hi N(ε; μ0, v0) N(I; a + bε, s_I)^use_I N(y; c + dε, s_y) dε (closed form)
        q_y = 1.0 / s_y**2
        P = p0 + pI + q_y * d**2
        h = h0 + hI + q_y * d * e_y
        m = h / P
        G = g0 + gI + q_y * e_y**2
        # the √(2π/P) of the integral over ε cancels the strength's 1/√(2π)
        logC = log_n - jnp.log(s_y) - 0.5 * jnp.log(P) - 0.5 * (G - h * m)
        r = jnp.sqrt(P)
        out = logC + _log_ndtr_diff((lo - m) * r, (hi - m) * r)  # (n, 2, K−1, J)
        if self.rounding == 1:  # one component: L3 as it stands
            out = out[..., 0]
        else:  # without an observed I_c the J components are one and the same
            out = jnp.where(use_I[..., 0], logsumexp(out, axis=-1), out[..., 0])
        return jnp.where(censored, l_c, 0.0), out, y

    def _rounding_mixture(self):
        """Offsets (n, 1, J), log weights (J,) and sds (n, 1, 1) of the measured I_c's
        error components (eq. L7): each weighing's rounding error, uniform on ``[−δ/2, δ/2]``, is
        taken as ``M`` Gaussians of sd ``δ/(M√12)`` at the centres of ``M`` equal parts
        (the same variance ``δ²/12``), so the recorded loss's error, their difference,
        is ``2M − 1`` Gaussians at ``jδ/M`` with weights ``(M − |j|)/M²`` and sd
        ``δ/(M√6)``, each widened by the extra noise ``sigma_Ic``. ``M = 1`` is the one
        Gaussian of sd ``sd_I``."""
        import jax.numpy as jnp

        M = self.rounding
        if M == 1:  # L3's one Gaussian, bit for bit
            return jnp.zeros((1,)), jnp.zeros((1,)), self.sd_I[..., None, None]
        j = jnp.arange(-(M - 1), M, dtype=float)
        step, sI = (u[..., None, None] for u in self._rounding_step_sd())
        return j * step, jnp.log((M - jnp.abs(j)) / M**2), sI

    def _rounding_step_sd(self):
        """Per sample (n,): the spacing ``δ_I/M`` of eq. L7's components and their sd
        ``sqrt(sigma_Ic² + floor²/M²)`` (``floor = sd_round = δ_I/√6``)."""
        import jax.numpy as jnp

        M = self.rounding
        extra2 = jnp.maximum(self.sd_I**2 - self.sd_round**2, 0.0)
        return (jnp.sqrt(6.0) * self.sd_round / M,
                jnp.sqrt(extra2 + (self.sd_round / M) ** 2))

    def _mixture(self, value):
        """Per sample: the log density of each mixture component over each segment, with
        the component's weight (n, 2, K−1), the censoring term and ``ln σ``."""
        import jax.numpy as jnp

        l0, l_mix, y = self._terms(value)
        pi = self.outlier_frac
        log_w = jnp.stack(jnp.broadcast_arrays(jnp.log1p(-pi), jnp.log(pi)), axis=-1)
        return l_mix + log_w[..., None], l0, y

    def log_prob(self, value):
        from jax.scipy.special import logsumexp

        l_mix, l0, y = self._mixture(value)
        return l0 + logsumexp(l_mix, axis=(-2, -1)) - y

    def outlier_prob(self, value):
        """Probability (given the parameters) that each sample's strength comes from the
        outlier component."""
        import jax.numpy as jnp
        from jax.scipy.special import logsumexp

        l_mix, _, _ = self._mixture(value)
        by_component = logsumexp(l_mix, axis=-1)
        return jnp.exp(by_component[..., 1] - logsumexp(by_component, axis=-1))

    def sample(self, key, sample_shape=()):
        """Records of new samples: a clock ε ~ N(0, 1), the outlier indicator, the measured
        I_c clipped at 1 (as the conversion does; NaN where not observed)."""
        import jax
        import jax.numpy as jnp

        shape = tuple(sample_shape) + self.batch_shape
        k_e, k_out, k_I, k_s = jax.random.split(key, 4)
        e = jax.random.normal(k_e, shape)[..., None]
        full = shape + self.I_nodes.shape[-1:]
        I_t = _interp_lin(e, self.nodes, jnp.broadcast_to(self.I_nodes, full))[..., 0]
        y_t = _interp_lin(e, self.nodes, jnp.broadcast_to(self.log_mu_nodes, full))[..., 0]
        out = jax.random.bernoulli(k_out, self.outlier_frac, shape)
        if self.rounding == 1:
            err = self.sd_I * jax.random.normal(k_I, shape)
        else:  # eq. L7: the two weighings' components, a − b of M each, and their Gaussian
            M = self.rounding
            k_a, k_b, k_I = jax.random.split(k_I, 3)
            j = (jax.random.randint(k_a, shape, 0, M) - jax.random.randint(k_b, shape, 0, M))
            step, sI = self._rounding_step_sd()
            err = j * step + sI * jax.random.normal(k_I, shape)
        I_m = jnp.minimum(I_t + err, 1.0)
        I_m = jnp.where(self.has_I, I_m, jnp.nan)
        y = y_t + jnp.where(out, OUTLIER_SD_LOG, self.sd_log) * jax.random.normal(k_s, shape)
        return jnp.stack([I_m, jnp.exp(y)], axis=-1)


class ReplicateVariance(dist.Distribution):
    """Sample variance ``s²`` of ``n`` replicates of variance ``v``: ``(n−1)s²/v ~ χ²ₙ₋₁``
    (eq. L5), i.e. ``s² ~ Gamma((n−1)/2, rate (n−1)/(2v))``; below ``threshold²`` (the
    resolution of the weighings) it is censored: ``P(s² < threshold²)``."""

    arg_constraints: dict = {}
    pytree_data_fields = ("n", "var", "threshold")

    def __init__(self, n, var, threshold, *, validate_args=None):
        import jax.numpy as jnp

        self.n, self.var = jnp.asarray(n, float), jnp.asarray(var)
        self.threshold = jnp.asarray(threshold, float)
        super().__init__(batch_shape=jnp.shape(self.var), validate_args=validate_args)

    @property
    def support(self):
        return dist.constraints.nonnegative

    def log_prob(self, value):
        import jax.numpy as jnp
        from jax.scipy.special import gammainc, gammaln

        a = 0.5 * (self.n - 1.0)
        rate = a / self.var
        t2 = self.threshold**2
        below = value < t2
        x = jnp.where(below, t2, value)
        dens = a * jnp.log(rate) + (a - 1.0) * jnp.log(x) - rate * x - gammaln(a)
        cens = jnp.log(jnp.maximum(gammainc(a, rate * t2), 1e-300))
        return jnp.where(below, cens, dens)

    def sample(self, key, sample_shape=()):
        import jax

        shape = tuple(sample_shape) + self.batch_shape
        a = 0.5 * (self.n - 1.0)
        return jax.random.gamma(key, a, shape) * self.var / a
