"""The measurement model of the calibration: one lab sample, one replicate table row
(docs/calibration.md §1, eqs. L1–L6).

Two NumPyro distributions, each with one implementation of its log-density that the
sampler, the pointwise log-likelihood (LOO) and the tests share:

* :class:`SampleRecords` — the joint density of one sample's measured ``I_c`` and strength
  ``σ`` (eq. L3): the sample dried on its own clock, whose spread gives the clock moments
  of its true ``(I_c, ln σ)`` by Gauss–Hermite quadrature over the log-clock (eq. L1),
  matched by a bivariate Gaussian; the measured ``I_c`` is censored at 1 (the conversion
  clips it there, eq. L2); ``ln σ`` is a two-component mixture, the load scatter and a
  broad outlier component for samples that broke early (eq. L4).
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
CLOCK_NODES = 3
"""Gauss–Hermite nodes of the clock moments (eq. L1): exact for polynomials of degree 5
in the log-clock; each node is one more evaluation of the curves at every measured time,
so the cost of the likelihood grows with it (docs/calibration.md §1)."""
SD_CENSOR_MIN = 1e-4
"""Smallest censoring threshold of a replicate sd (I_c units) when no resolution is known."""


@functools.lru_cache(maxsize=8)
def clock_nodes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Probabilists' Gauss–Hermite nodes ``x_k`` and weights ``w_k`` (Σ w = 1) for
    ``E[f(ε)], ε ~ N(0, 1)`` (eq. L1); ``n = 1`` gives the single node 0 (no spread)."""
    if n <= 1:
        return np.zeros(1), np.ones(1)
    x, w = np.polynomial.hermite_e.hermegauss(int(n))
    return x, w / w.sum()


class SampleRecords(dist.Distribution):
    """Joint density of ``(I_c measured, σ measured)`` per sample (eqs. L1–L4).

    The sample's true ``(I_c, ln σ)`` moves along its series curve with its clock; its
    first two moments over the clock distribution come from Gauss–Hermite nodes (eq. L1),
    and the pair is taken as bivariate Gaussian with those moments (moment matching): the
    clock spread then correlates the two residuals and widens the strength scatter where
    the curve is steep (regime 2), and the measured I_c pins the sample's clock
    analytically, however precise it is. On top come the measurement noise of I_c
    (``sd_I``) and the load scatter of ``ln σ`` (``sd_log``), the latter mixed with a
    broad outlier component of weight ``outlier_frac`` (eq. L4); a measured ``I_c ≥ 1``
    is censored (eq. L2).

    Args:
        I_nodes: true index of each sample at each clock node, (n, K).
        log_mu_nodes: ``ln`` of its median strength at each node, (n, K).
        weights: the Gauss–Hermite weights (K,), Σ = 1.
        sd_I: sd of one measured I_c (n,): replicate noise and the balance resolution.
        sd_log: sd of ln σ in the load scatter (n,).
        outlier_frac: weight π of the outlier component (scalar; 0 switches it off).
        has_I: whether the sample's I_c is observed (n,) bool; the value's I_c entry is
            ignored where it is not.

    The value is an array (n, 2) of ``[I_c, σ]``.
    """

    arg_constraints: dict = {}
    pytree_data_fields = ("I_nodes", "log_mu_nodes", "weights", "sd_I", "sd_log",
                          "outlier_frac", "has_I")

    def __init__(self, I_nodes, log_mu_nodes, weights, sd_I, sd_log, outlier_frac, has_I,
                 *, validate_args=None):
        import jax.numpy as jnp

        self.I_nodes, self.log_mu_nodes = jnp.asarray(I_nodes), jnp.asarray(log_mu_nodes)
        self.weights = jnp.asarray(weights)
        self.sd_I, self.sd_log = jnp.asarray(sd_I), jnp.asarray(sd_log)
        self.outlier_frac = jnp.asarray(outlier_frac)
        self.has_I = jnp.asarray(has_I, bool)
        super().__init__(batch_shape=self.I_nodes.shape[:-1], event_shape=(2,),
                         validate_args=validate_args)

    @property
    def support(self):
        return dist.constraints.real_vector

    def moments(self):
        """Clock moments (eq. L1): means of I and ln μ, their variances and covariance."""
        w = self.weights
        mI, my = self.I_nodes @ w, self.log_mu_nodes @ w
        dI, dy = self.I_nodes - mI[..., None], self.log_mu_nodes - my[..., None]
        return mI, my, (dI**2) @ w, (dy**2) @ w, (dI * dy) @ w

    def _components(self, value):
        """Log-density of each sample under the inlier and the outlier component."""
        import jax.numpy as jnp
        from jax.scipy.special import log_ndtr
        from jax.scipy.stats import norm

        I_obs, y = value[..., 0], jnp.log(value[..., 1])
        mI, my, vI, vy, c = self.moments()
        SII = vI + self.sd_I**2
        censored = I_obs >= 1.0

        def comp(sd_y):
            Syy = vy + sd_y**2
            ly = norm.logpdf(y, my, jnp.sqrt(Syy))
            m_c = mI + c / Syy * (y - my)  # I given y
            v_c = jnp.maximum(SII - c**2 / Syy, 1e-30)
            l_I = jnp.where(censored, log_ndtr((m_c - 1.0) / jnp.sqrt(v_c)),
                            norm.logpdf(jnp.where(censored, m_c, I_obs), m_c, jnp.sqrt(v_c)))
            return ly + jnp.where(self.has_I, l_I, 0.0)

        return comp(self.sd_log), comp(jnp.full_like(self.sd_log, OUTLIER_SD_LOG)), y

    def log_prob(self, value):
        import jax.numpy as jnp

        l_in, l_out, y = self._components(value)
        pi = self.outlier_frac
        return jnp.logaddexp(jnp.log1p(-pi) + l_in, jnp.log(pi) + l_out) - y

    def outlier_prob(self, value):
        """Probability (given the parameters) that each sample's strength comes from the
        outlier component."""
        import jax

        l_in, l_out, _ = self._components(value)
        pi = self.outlier_frac
        return jax.nn.sigmoid(jax.numpy.log(pi) + l_out - jax.numpy.log1p(-pi) - l_in)

    def sample(self, key, sample_shape=()):
        """Records of new samples from the same Gaussian moments: the outlier indicator, the
        measured I_c clipped at 1 (as the conversion does; NaN where not observed)."""
        import jax
        import jax.numpy as jnp

        shape = tuple(sample_shape) + self.batch_shape
        k_out, k_c, k_I, k_s = jax.random.split(key, 4)
        mI, my, vI, vy, c = self.moments()
        # the clock part: a 2x2 Cholesky factor of [[vI, c], [c, vy]]
        l11 = jnp.sqrt(vI)
        l21 = jnp.where(l11 > 0, c / jnp.where(l11 > 0, l11, 1.0), 0.0)
        l22 = jnp.sqrt(jnp.maximum(vy - l21**2, 0.0))
        z1, z2 = jax.random.normal(k_c, (2,) + shape)
        out = jax.random.bernoulli(k_out, self.outlier_frac, shape)
        I_m = jnp.minimum(mI + l11 * z1 + self.sd_I * jax.random.normal(k_I, shape), 1.0)
        I_m = jnp.where(self.has_I, I_m, jnp.nan)
        y = (my + l21 * z1 + l22 * z2
             + jnp.where(out, OUTLIER_SD_LOG, self.sd_log) * jax.random.normal(k_s, shape))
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
