"""Expected information gain (EIG) of the next experiment (docs/design.md §9, eqs. X1–X8).

An experiment ``ξ`` is a set of drying times in the calibration's condition for one series:
``t_record`` for strength samples (each record is the sample's measured I_c and strength,
eq. L3) and ``t_ic`` for samples that are only weighed (I_c alone). Its value is the
information it is expected to bring about a target — the series' parameters ``θ = (logit
i_T, ln D, ln t_T, ln k[, ln σ_L])`` or the design objective's crossing time ``ln t_c(θ)``
(eq. O3) — averaged over the calibration's posterior, which is the prior of the next
experiment. Two estimators:

* :func:`laplace_gain` (eqs. X2–X4): the Fisher information of the Gaussian moment form of
  the measurement model at each posterior draw, added to the posterior precision; fast,
  smooth in the times, used by :func:`optimize_experiment`;
* :func:`nested_mc` (eqs. X5–X6) and :func:`reweighted_gain` (eq. X7): Monte Carlo with the
  calibration's exact likelihood (:class:`~cembond_jax.calibration._likelihood.SampleRecords`,
  clocks, censoring at 1, outlier mixture), with a reported Monte Carlo error; used to rank
  the candidates.

The physics is the calibration's :func:`~cembond_jax.calibration.forward` (one
implementation); the noise model is the calibration's (eqs. L1–L7).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from ._conditions import DEFAULT_BOUNDS

PARAM_NAMES = ("i_T", "D", "t_T", "k", "sigma_L")
"""The target block of one series, in the unconstrained coordinates of eq. X1; under the
flux law (``--surface flux``) ``h`` takes the place of ``t_T`` (:data:`SURFACE_NAMES`)."""
SURFACE_NAMES = {"dirichlet": "t_T", "flux": "h"}
"""The block's surface parameter of each surface law (eq. X1)."""
TIME_RANGE = DEFAULT_BOUNDS["time"]
"""Drying times an experiment may ask for (h): the design's time bounds (eq. O1)."""
DEFAULT_TIMES = (0.25, 24.0)
"""Default bounds of the next experiment's times (h): the bundled campaign's window
(15 min – 18 h) and a little beyond."""


# --------------------------------------------------------------------------- estimators
def gaussian_fisher(moments, theta):
    """Fisher information of independent Gaussian observations ``y_j ~ N(m_j(θ), Σ_j(θ))``
    (eq. X2): ``F_ab = Σ_j ∂_a m_jᵀ Σ_j⁻¹ ∂_b m_j + ½ tr(Σ_j⁻¹ ∂_a Σ_j Σ_j⁻¹ ∂_b Σ_j)``.

    Args:
        moments: ``θ (d,) -> (m (J, q), Σ (J, q, q))``, differentiable.
        theta: the point (d,).

    Returns:
        ``F`` (d, d).

    Examples:
        >>> import jax.numpy as jnp
        >>> A = jnp.array([[1.0, 2.0]])
        >>> f = lambda th: ((A @ th)[None], 4.0 * jnp.ones((1, 1, 1)))
        >>> gaussian_fisher(f, jnp.zeros(2)).tolist()   # AᵀA/4
        [[0.25, 0.5], [0.5, 1.0]]
    """
    _, S = moments(theta)
    Jm, JS = jax.jacfwd(moments)(theta)  # (J, q, d), (J, q, q, d)
    Sinv = jnp.linalg.inv(S)  # (J, q, q)
    F_mean = jnp.einsum("jpa,jpr,jrb->ab", Jm, Sinv, Jm)
    X = jnp.einsum("jpr,jrsa->jpsa", Sinv, JS)  # Σ⁻¹ ∂_a Σ
    F_cov = 0.5 * jnp.einsum("jpsa,jspb->ab", X, X)
    return F_mean + F_cov


def laplace_gain(C0, F, G=None):
    """Gain of the Gaussian (Laplace) update ``C1 = (C0⁻¹ + F)⁻¹`` about ``Gθ`` (eqs. X3–X4).

    ``G = None``: all of θ, ``½ ln det(I + C0 F)`` (X3); otherwise ``½ [ln det(G C0 Gᵀ) −
    ln det(G C1 Gᵀ)]`` (X4), for a subset (rows of the identity) or the linearised design
    target (``G = ∇φ(θ)ᵀ``). In nats; exact for a linear-Gaussian model.

    Args:
        C0: prior (current posterior) covariance (d, d).
        F: Fisher information of the experiment (d, d).
        G: (m, d) or ``None``.
    """
    L = jnp.linalg.cholesky(C0)
    M = jnp.eye(C0.shape[0]) + L.T @ F @ L
    if G is None:
        return 0.5 * jnp.linalg.slogdet(M)[1]
    C1 = L @ jnp.linalg.solve(M, L.T)
    return 0.5 * (jnp.linalg.slogdet(G @ C0 @ G.T)[1] - jnp.linalg.slogdet(G @ C1 @ G.T)[1])


def nested_mc(L):
    """Nested Monte Carlo EIG from a log-likelihood matrix (eqs. X5–X6).

    ``L[n, m] = ln p(y_n | θ_m)`` where ``y_n`` was simulated from ``θ_n`` and the ``θ`` are
    draws of the prior (here: the posterior). Per outer sample, the NMC term (X5) contrasts
    ``ln p(y_n|θ_n)`` with the mean likelihood of the other ``M − 1`` draws; the PCE term
    (X6) includes ``θ_n`` itself. In expectation PCE ≤ EIG ≤ NMC (both biases O(1/M));
    the errors are the outer standard errors ``sd/√M``.

    Returns:
        dict with ``nmc``, ``nmc_se``, ``pce``, ``pce_se`` (nats).
    """
    L = jnp.asarray(L)
    n = L.shape[0]
    diag = jnp.diag(L)
    off = jnp.where(jnp.eye(n, dtype=bool), -jnp.inf, L)
    t_nmc = diag - (jax.scipy.special.logsumexp(off, axis=1) - math.log(n - 1))
    t_pce = diag - (jax.scipy.special.logsumexp(L, axis=1) - math.log(n))
    se = lambda t: jnp.std(t, ddof=1) / math.sqrt(n)  # noqa: E731
    return {"nmc": jnp.mean(t_nmc), "nmc_se": se(t_nmc), "pce": jnp.mean(t_pce),
            "pce_se": se(t_pce)}


def reweighted_gain(L, phi):
    """Expected log-variance ratio of a target by reweighting the draws (eq. X7).

    For outer sample ``n`` the other draws ``m ≠ n``, weighted by ``p(y_n|θ_m)``, are the
    posterior after the experiment; the gain is ``½ [ln det Cov₀(φ) − ln det Cov_n(φ)]``,
    averaged over ``n`` (exact likelihood; Gaussian summary of the target's posterior).

    Args:
        L: log-likelihood matrix (n, n) as in :func:`nested_mc`.
        phi: target values per draw (n, q).

    Returns:
        dict with ``gain``, ``gain_se`` (nats), ``sd_ratio`` (mean posterior/prior sd of
        the first target component) and ``ess_min`` (smallest effective sample size).
    """
    L, phi = jnp.asarray(L), jnp.atleast_2d(jnp.asarray(phi).T).T
    n = L.shape[0]
    off = jnp.where(jnp.eye(n, dtype=bool), -jnp.inf, L)
    w = jax.nn.softmax(off, axis=1)  # (n, n)
    mu = w @ phi
    dev = phi[None, :, :] - mu[:, None, :]
    cov = jnp.einsum("nm,nmp,nmq->npq", w, dev, dev)
    cov0 = jnp.cov(phi.T, ddof=1).reshape(phi.shape[1], phi.shape[1])
    g = 0.5 * (jnp.linalg.slogdet(cov0)[1] - jnp.linalg.slogdet(cov)[1])
    ess = 1.0 / jnp.sum(w**2, axis=1)
    return {"gain": jnp.mean(g), "gain_se": jnp.std(g, ddof=1) / math.sqrt(n),
            "sd_ratio": jnp.mean(jnp.sqrt(cov[:, 0, 0] / cov0[0, 0])),
            "ess_min": jnp.min(ess)}


def _whitener(ref):
    """Affine map ``x ↦ L⁻¹(x − mean)`` with ``L Lᵀ = Cov(ref)``, and ``ln |det L|``."""
    ref = np.asarray(ref, float)
    L = np.linalg.cholesky(np.atleast_2d(np.cov(ref.T)))
    mu = ref.mean(0)
    return (lambda x: np.linalg.solve(L, (np.asarray(x, float) - mu).T).T,
            float(np.sum(np.log(np.diag(L)))))


def _knn_self(z, k, window=0):
    """Distance of each draw ``z_i`` (n, d) to its k-th neighbour among the other draws;
    neighbours fewer than ``window + 1`` positions apart in the chain do not count."""
    from scipy.spatial import cKDTree

    w = max(int(window), 0)
    if k + 2 * w + 1 > z.shape[0]:
        raise ValueError(f"{z.shape[0]} draws are too few for k = {k} with a chain window "
                         f"of {w}")
    dist, idx = cKDTree(z).query(z, k + 2 * w + 1)
    far = np.abs(idx - np.arange(z.shape[0])[:, None]) > w  # the draw itself is never far
    kth = np.argmax(np.cumsum(far, axis=1) == k, axis=1)
    eps = np.take_along_axis(dist, kth[:, None], axis=1)[:, 0]
    _check_distinct(eps, "draws")
    return eps


def _check_distinct(eps, what: str) -> None:
    """A k-th neighbour at distance 0 (k + 1 equal draws: a stuck chain, repeated draws)
    makes the kNN estimates infinite: refuse it."""
    if not np.all(eps > 0.0):
        raise ValueError(f"{int(np.sum(eps <= 0.0))} {what} have their k-th neighbour at "
                         "distance 0 (repeated draws): the kNN estimate is undefined; thin "
                         "or deduplicate the draws")


def knn_entropy(x, k: int = 5, window: int = 0) -> float:
    """Differential entropy (nats) of the distribution of draws ``x`` (n, d) by the
    Kozachenko–Leonenko k-nearest-neighbour estimate (eq. X10), on the whitened draws:

        H = ψ(n) − ψ(k) + ln V_d + (d/n) Σ_i ln ε_i + ½ ln det Cov(x),

    ``ε_i`` the distance of draw i to its k-th neighbour, ``V_d`` the unit ball's volume.
    ``window``: ignore neighbours fewer than ``window + 1`` positions apart in the chain
    (MCMC draws are autocorrelated; neighbours along the chain make ``ε`` too small), and
    ``n`` becomes the ``n − 2·window`` draws a neighbour may be. Unlike
    the Gaussian ``½ ln det(2πe Cov)``, an upper bound, it sees skew and curvature; on
    Gaussian draws (d = 5, n = 400) it is within 0.1–0.2 nats (tests/test_eig.py).
    """
    from scipy.special import digamma, gammaln

    x = np.asarray(x, float)
    n, d = x.shape
    white, half_logdet = _whitener(x)
    z = white(x)
    eps = _knn_self(z, k, window)
    log_vd = 0.5 * d * math.log(math.pi) - float(gammaln(0.5 * d + 1.0))
    n_pool = n - 2 * max(int(window), 0)  # the draws a neighbour may be (interior draws)
    return float(digamma(n_pool) - digamma(k) + log_vd + d * np.mean(np.log(eps))
                 + half_logdet)


def knn_kl(p, q, k: int = 5, window: int = 0) -> float:
    """``KL(p ‖ q)`` (nats) from draws ``p`` (n, d) and ``q`` (m, d) by the k-nearest-
    neighbour estimate of Wang, Kulkarni and Verdú (2009) (eq. X11):

        KL = (d/n) Σ_i ln(ν_i/ρ_i) + ln(m/(n − 1)),

    ``ρ_i`` the distance of ``p_i`` to its k-th neighbour among the other ``p`` draws,
    ``ν_i`` to its k-th neighbour among the ``q`` draws, both whitened by ``q``'s
    covariance. With ``p`` the posterior after an experiment and ``q`` the one before, it is
    the realised information gain, whose expectation over the experiment's data is the EIG
    (X5–X6). ``window``: as :func:`knn_entropy`, for ``p``'s own chain.
    """
    from scipy.spatial import cKDTree

    p, q = np.asarray(p, float), np.asarray(q, float)
    (n, d), m = p.shape, q.shape[0]
    white, _ = _whitener(q)
    zp, zq = white(p), white(q)
    rho = _knn_self(zp, k, window)
    nu = cKDTree(zq).query(zp, k)[0].reshape(n, -1)[:, k - 1]
    _check_distinct(nu, "draws of p (among those of q)")
    n_pool = n - 1 - 2 * max(int(window), 0)
    return float(d * np.mean(np.log(nu / rho)) + math.log(m / n_pool))


# --------------------------------------------------------------------------- the model
@dataclasses.dataclass(frozen=True)
class Experiment:
    """A candidate next experiment: drying times (h) of strength samples (``t_record``,
    each with its measured I_c) and of weighed-only samples (``t_ic``)."""

    t_record: tuple = ()
    t_ic: tuple = ()

    @property
    def n(self) -> int:
        return len(self.t_record) + len(self.t_ic)

    def to_dict(self) -> dict:
        return {"t_strength_h": sorted(float(t) for t in self.t_record),
                "t_ic_h": sorted(float(t) for t in self.t_ic)}


def check_times(times, bounds=TIME_RANGE, option: str = "--times") -> None:
    """Every time within ``bounds`` (h), else a one-line :class:`UserError`."""
    lo, hi = bounds
    for t in times:
        if not (math.isfinite(t) and lo <= t <= hi):
            raise UserError(f"{option}: drying time {t:g} h is outside the model's range "
                            f"{lo:g}-{hi:g} h")


class EigModel(eqx.Module):
    """The measurement model of one series with the draws of its parameter block.

    Attributes:
        theta: draws in the coordinates of eq. X1 (n, d), ``d = len(names)``.
        C0: their covariance over the whole posterior (d, d): the Gaussian prior of X3.
        names: the block's parameters (:data:`PARAM_NAMES`, ``h`` for ``t_T`` under the
            flux law).
        s_I: sd of one measured I_c (replicate noise and balance floor, eq. L3).
        s_y: sd of ln σ in the load scatter; pi: outlier weight (eq. L4).
        tau: clock log-sd (eq. L1); nodes, weights: its Gauss–Hermite rule.
        R_mm, n_nodes, smoothing, law, surface: the calibration's forward model
            (``surface``: ``"dirichlet"`` or ``"flux"``; the block's third parameter is
            then ``t_T`` or ``h``).
        floor, rounding: the balance floor inside ``s_I`` and the components of its
            rounding error (eq. L7), as the calibration ran (the records' likelihood).
    """

    theta: jax.Array
    C0: jax.Array
    nodes: jax.Array
    weights: jax.Array
    names: tuple = eqx.field(static=True)
    s_I: float = eqx.field(static=True)
    s_y: float = eqx.field(static=True)
    pi: float = eqx.field(static=True)
    tau: float = eqx.field(static=True)
    R_mm: float = eqx.field(static=True)
    n_nodes: int = eqx.field(static=True)
    smoothing: float = eqx.field(static=True)
    law: str = eqx.field(static=True)
    surface: str = eqx.field(static=True, default="dirichlet")
    floor: float = eqx.field(static=True, default=0.0)
    rounding: int = eqx.field(static=True, default=1)

    @property
    def n(self) -> int:
        return int(self.theta.shape[0])

    def physical(self, th):
        """θ (…, d) → dict of physical values (eq. X1); ``sigma_L`` is 1 for ratio data."""
        out = {"i_T": jax.nn.sigmoid(th[..., 0])}
        for j, name in enumerate(self.names[1:], 1):
            out[name] = jnp.exp(th[..., j])
        out.setdefault("sigma_L", jnp.ones_like(out["i_T"]))
        return out

    def curves(self, th, t):
        """True I_c and ``ln`` median strength of one draw at times ``t`` (N,) on the clock
        nodes: two arrays (N, K) (eq. L1, the calibration's :func:`forward`)."""
        from ..calibration import forward

        p = self.physical(th)
        t = jnp.atleast_1d(t)
        tk = (t[:, None] * jnp.exp(self.tau * self.nodes)[None, :]).ravel()
        I, r, _, _ = forward(p["i_T"], p["D"][None], p[SURFACE_NAMES[self.surface]][None],
                             p["k"], tk, R_mm=self.R_mm, n_nodes=self.n_nodes,
                             smoothing=self.smoothing, solver="exact", law=self.law,
                             surface=self.surface)
        shape = (t.shape[0], self.nodes.shape[0])
        return I[0].reshape(shape), jnp.log(p["sigma_L"] * jnp.maximum(r[0], 1e-12)).reshape(shape)

    # --- the Gaussian moment form (eq. X2) -------------------------------------------
    def moments(self, th, t_record, t_ic):
        """Means and covariances of the observations of one experiment at θ (eq. X2):
        records (I_c, ln σ) as 2-vectors, weighed samples as 1-vectors padded to 2
        (a unit-variance dummy that carries no θ)."""
        w = self.weights
        parts_m, parts_S = [], []
        if len(t_record):
            I, y = self.curves(th, jnp.asarray(t_record))
            f = jnp.stack([I, y], axis=-1)  # (N, K, 2)
            m = jnp.einsum("k,nkq->nq", w, f)
            d = f - m[:, None, :]
            S = jnp.einsum("k,nkp,nkq->npq", w, d, d)
            S = S + jnp.diag(jnp.array([self.s_I**2, self.s_y**2 / (1.0 - self.pi)]))
            parts_m.append(m)
            parts_S.append(S)
        if len(t_ic):
            I, _ = self.curves(th, jnp.asarray(t_ic))
            m = I @ w
            v = ((I - m[:, None]) ** 2) @ w + self.s_I**2
            M = m.shape[0]
            parts_m.append(jnp.stack([m, jnp.zeros(M)], axis=-1))
            S = jnp.zeros((M, 2, 2)).at[:, 0, 0].set(v).at[:, 1, 1].set(1.0)
            parts_S.append(S)
        return jnp.concatenate(parts_m), jnp.concatenate(parts_S)

    def fisher(self, th, t_record, t_ic):
        """Fisher information (d, d) of one experiment at θ (eq. X2)."""
        return gaussian_fisher(lambda x: self.moments(x, t_record, t_ic), th)

    def laplace(self, t_record, t_ic, G=None, n_draws: int | None = None):
        """Laplace EIG (eqs. X3–X4) averaged over the first ``n_draws`` draws; ``G``: None,
        a matrix (m, d) or per draw (n, m, d)."""
        th = self.theta if n_draws is None else self.theta[:n_draws]
        F = jax.vmap(lambda x: self.fisher(x, t_record, t_ic))(th)
        if G is None or G.ndim == 2:
            return jnp.mean(jax.vmap(lambda f: laplace_gain(self.C0, f, G))(F))
        return jnp.mean(jax.vmap(lambda f, g: laplace_gain(self.C0, f, g))(F, G[: th.shape[0]]))

    # --- the exact likelihood (eqs. L3, L6) ------------------------------------------
    def _records(self, I, y):
        from ..calibration.internal import SampleRecords

        n = I.shape[0]
        return SampleRecords(I, y, self.nodes, self.weights, jnp.full(n, self.s_I),
                             jnp.full(n, self.s_y), self.pi, jnp.ones(n, bool),
                             sd_round=jnp.full(n, self.floor), rounding=self.rounding)

    def simulate(self, key, curves):
        """Data of one experiment from one draw's curves (records: clock, outliers, I_c
        clipped at 1, as :class:`SampleRecords` samples them; weighed samples: the
        replicate-row form of eq. L6 with n = 1)."""
        (I_r, y_r), (I_i, _) = curves
        k1, k2 = jax.random.split(key)
        rec = self._records(I_r, y_r).sample(k1) if I_r.shape[0] else jnp.zeros((0, 2))
        m, v = self._ic_moments(I_i)
        ic = m + jnp.sqrt(v) * jax.random.normal(k2, m.shape)
        return rec, ic

    def _ic_moments(self, I):
        m = I @ self.weights
        return m, ((I - m[:, None]) ** 2) @ self.weights + self.s_I**2

    def loglik(self, data, curves):
        """``ln p(data | θ)`` from one draw's curves (exact L3 for records, L6 for I_c)."""
        rec, ic = data
        (I_r, y_r), (I_i, _) = curves
        out = jnp.sum(self._records(I_r, y_r).log_prob(rec)) if I_r.shape[0] else 0.0
        m, v = self._ic_moments(I_i)
        return out + jnp.sum(jax.scipy.stats.norm.logpdf(ic, m, jnp.sqrt(v)))

    def loglik_matrix(self, key, tr, ti):
        """``L[n, m] = ln p(y_n | θ_m)`` with ``y_n`` simulated from draw n (eqs. X5–X7) for
        the experiment of record times ``tr`` and weighed-sample times ``ti``."""
        cv = jax.vmap(lambda th: (self.curves(th, tr) if tr.size else _empty(self.nodes),
                                  self.curves(th, ti) if ti.size else _empty(self.nodes)))(
            self.theta)
        keys = jax.random.split(key, self.n)
        data = jax.vmap(self.simulate)(keys, cv)
        return jax.lax.map(lambda d: jax.vmap(lambda c: self.loglik(d, c))(cv), data)


def _empty(nodes):
    z = jnp.zeros((0, nodes.shape[0]))
    return z, z


# --------------------------------------------------------------------------- building it
def eig_model(post, *, series: str | None = None, n_draws: int = 256, seed: int = 0,
              n_nodes: int | None = None, source: str = "posterior",
              noise_from: tuple | None = None) -> EigModel:
    """The :class:`EigModel` of one series of a calibration :class:`Posterior`.

    The block θ (eq. X1) is that series' ``i_T, D, t_T, k`` (``h`` in place of ``t_T``
    under the flux law) and ``σ_L`` for kPa data; its
    ``n_draws`` draws are chosen with ``seed`` (following the mode weights) and ``C0`` is
    its covariance over all draws. The measurement model's sites (``sigma_Ic``,
    ``sigma_log``, ``clock_sd``, ``outlier_frac``) are fixed at their posterior medians.

    ``noise_from = (posterior, series)``: take the per-series noise (``sigma_Ic`` and the
    balance floor) from that calibrated series instead — for a new, undried series of the
    conditions hierarchy (:func:`~cembond_jax.calibration.internal.new_series_posterior`),
    which has no noise of its own (§9.7).
    """
    from ..calibration.internal import clock_nodes, decode_attr
    from ._posterior import refuse_diffusion_law

    refuse_diffusion_law(post, source)

    j = post.series_index(series, source)
    p, st = post.params, post.settings
    i_T, k = (x if np.ndim(x) == 1 else x[:, j] for x in (p.i_T, p.k))  # eq. H5: per series
    surface = post.settings.surface
    cols = [np.log(i_T) - np.log1p(-i_T), np.log(p.D[:, j]),
            np.log(post.surface_values[:, j]), np.log(k)]
    names = ("i_T", "D", SURFACE_NAMES[surface], "k")
    if post.sigma_L is not None:
        cols.append(np.log(post.sigma_L))
        names = names + ("sigma_L",)
    th_all = np.stack(cols, axis=-1)
    w = post.weights
    C0 = np.cov(th_all.T, aweights=w)
    if post.n <= 2 * len(names) or np.any(np.linalg.eigvalsh(C0) <= 1e-12 * np.trace(C0)):
        raise UserError(f"{source}: {post.n} posterior draws do not determine the covariance "
                        f"of the {len(names)} parameters {', '.join(names)}; calibrate with "
                        "more draws")
    rng = np.random.default_rng(seed)
    idx = rng.choice(post.n, size=n_draws, replace=n_draws > post.n, p=w)
    npost = post if noise_from is None else noise_from[0]
    jn = j if noise_from is None else npost.series_index(noise_from[1], source)
    nz, attrs = npost.noise, npost.attrs

    def med(name, default, col=None):
        if name not in nz:
            return default
        v = nz[name] if col is None else nz[name][:, col]
        return float(np.median(v))

    fixed_sd = decode_attr(attrs.get("sample_ic_sd", "sigma_Ic"))
    sI = med("sigma_Ic", float(fixed_sd) if isinstance(fixed_sd, (int, float)) else 0.0, jn)
    floor = decode_attr(attrs.get("ic_sd_floor", 0.0))
    floor = (float(floor.get(npost.settings.series[jn], 0.0)) if isinstance(floor, dict)
             else float(floor))
    K = int(np.asarray(attrs.get("clock_nodes", 1)).ravel()[0]) if "clock_sd" in nz else 1
    refine = int(np.asarray(attrs.get("clock_refine", 1)).ravel()[0])
    x, wk = clock_nodes(K, max(refine, 1))  # the calibration's nodes (eq. L1)
    s_I = math.sqrt(sI**2 + floor**2)
    s_y = med("sigma_log", 0.15)
    if s_I <= 0:
        raise UserError(f"{source}: no I_c noise in the posterior (sigma_Ic); cannot score "
                        "a measured I_c")
    return EigModel(jnp.asarray(th_all[idx]), jnp.asarray(C0), jnp.asarray(x), jnp.asarray(wk),
                    names, s_I, s_y, med("outlier_frac", 0.0), med("clock_sd", 0.0), st.R_mm,
                    int(st.n_nodes if n_nodes is None else n_nodes), st.smoothing, st.law,
                    surface, floor, int(np.asarray(attrs.get("rounding_components", 1)).ravel()[0]))


def crossing_target(model: EigModel, post, *, target_ratio=None, target_kPa=None,
                    conditions: dict | None = None, source: str = "posterior"):
    """The design target φ(θ) = ln t_c(θ) (eq. X8) at the draws of ``model``: values (n,)
    and gradients (n, d), from the min-time objective's crossing times (eq. O3)."""
    from .._params import Params
    from ._conditions import DesignSpace
    from ._objectives import DesignProblem
    from ._posterior import PosteriorDraws

    st = post.settings
    if target_ratio is None and target_kPa is None:
        raise UserError("--target design needs a strength target: --target-ratio or "
                        "--target-kpa")
    if target_kPa is not None and "sigma_L" not in model.names:
        raise UserError(f"{source}: a target in kPa needs sigma_L_kPa in the posterior; use "
                        "--target-ratio")
    fixed = {"T": st.T_C, "RH": st.RH, "R": st.R_mm, "flow": 1.0, **(conditions or {})}
    space = DesignSpace(("T",), fixed=fixed)

    flux = model.surface == "flux"

    def draws_at(th):
        p = model.physical(th)
        n = th.shape[0]
        params = Params(p["i_T"], p["D"], None if flux else p["t_T"], p["k"],
                        jnp.full(n, st.R_mm))
        return params, p["sigma_L"], p["h"] if flux else None

    params0, sL0, h0 = draws_at(model.theta)
    draws = PosteriorDraws(params0, sL0 if "sigma_L" in model.names else None, st.T_C, st.RH,
                           st.R_mm, "", st.synthetic, model.n_nodes, model.smoothing, model.law,
                           h=h0)
    problem = DesignProblem(draws, space, "min-time", target_ratio=target_ratio,
                            target_kPa=target_kPa)
    x = space.complete({})

    def phi(th):
        params, sL, h = draws_at(th)
        pr = eqx.tree_at(lambda q: q.draws.params, problem, params)
        if flux:
            pr = eqx.tree_at(lambda q: q.draws.h, pr, h)
        if problem.draws.sigma_L_kPa is not None:
            pr = eqx.tree_at(lambda q: q.draws.sigma_L_kPa, pr, sL)
        return pr.log_crossing_times(x)

    val, vjp = jax.vjp(jax.jit(phi), model.theta)
    return val, vjp(jnp.ones_like(val))[0]  # φ_i depends on θ_i only


def target_matrix(model: EigModel, target: str, grad_phi=None):
    """``G`` of eq. X4: ``None`` (all parameters), rows of the identity (a subset such as
    ``"i_T,k"``) or per-draw gradients (n, 1, d) for ``"design"``."""
    if target == "design":
        return grad_phi[:, None, :]
    if target == "params":
        return None
    names = [s.strip() for s in target.split(",") if s.strip()]
    bad = [s for s in names if s not in model.names]
    if bad or not names:
        raise UserError(f"--target: expected params, design or a list of "
                        f"{', '.join(model.names)}, got {target!r}")
    return jnp.eye(len(model.names))[jnp.array([model.names.index(s) for s in names])]


# --------------------------------------------------------------------------- optimisation
def time_bijector(u, bounds):
    """Unconstrained ``u`` → times inside ``bounds`` on a log scale (eq. O1)."""
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    return jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(u))


def optimize_experiment(model: EigModel, n_record: int, n_ic: int = 0, *, G=None,
                        bounds=DEFAULT_TIMES, starts: int = 4, iters: int = 150,
                        lr: float = 0.1, n_draws: int = 64, seed: int = 0,
                        progress: bool | None = None) -> list[dict]:
    """Maximise the Laplace EIG (eqs. X3–X4) over the times of ``n_record`` strength
    samples and ``n_ic`` weighed samples, by Adam (optax) through the differentiable
    forward model from ``starts`` random starts (eq. X9).

    Returns:
        one dict per start: ``experiment`` (:class:`Experiment`), ``laplace`` (nats),
        ``history`` (the gain per step).
    """
    import optax

    if n_record < 0 or n_ic < 0 or n_record + n_ic < 1:
        raise UserError(f"--budget must be >= 1 sample, got {n_record} strength + {n_ic} I_c")
    check_times(bounds, TIME_RANGE, "--bounds time")
    if not bounds[0] < bounds[1]:
        raise UserError(f"--bounds time needs lo < hi, got {bounds[0]:g}:{bounds[1]:g}")
    show = sys.stderr.isatty() if progress is None else progress
    nt = n_record + n_ic
    Gd = None if G is None else (G if G.ndim == 2 else G[:n_draws])

    def gain(u):
        t = time_bijector(u, bounds)
        return model.laplace(t[:n_record], t[n_record:], Gd, n_draws)

    vg = jax.jit(jax.vmap(jax.value_and_grad(lambda u: -gain(u))))
    opt = optax.adam(lr)
    rng = np.random.default_rng(seed)
    u = jnp.asarray(rng.normal(0.0, 1.5, (starts, nt)))
    state = opt.init(u)
    step = jax.jit(lambda g, s, u: _adam_step(opt, g, s, u))
    best_u, best = u, np.full(starts, np.inf)
    hist = []
    for it in range(1, iters + 1):
        val, g = vg(u)
        val = np.asarray(val)
        if not np.all(np.isfinite(val)):
            raise UserError(f"next-experiment: the expected gain is not finite at step {it}")
        better = val < best
        best = np.where(better, val, best)
        best_u = jnp.where(jnp.asarray(better)[:, None], u, best_u)
        hist.append(-val)
        if show and (it % 5 == 0 or it == 1):
            print(f"\rnext-experiment: step {it:4d}/{iters}  best gain {-best.min():.4f} nats",
                  end="", file=sys.stderr, flush=True)
        u, state = step(g, state, u)
    if show:
        print(file=sys.stderr)
    t = np.asarray(time_bijector(best_u, bounds))
    return [{"experiment": Experiment(tuple(float(x) for x in np.sort(ts[:n_record])),
                                      tuple(float(x) for x in np.sort(ts[n_record:]))),
             "laplace": float(-best[i]), "history": [float(h[i]) for h in hist]}
            for i, ts in enumerate(t)]


def _adam_step(opt, g, state, u):
    import optax

    upd, state = opt.update(g, state, u)
    return optax.apply_updates(u, upd), state


def uniform_experiment(n_record: int, n_ic: int = 0, bounds=DEFAULT_TIMES) -> Experiment:
    """The comparison design: times evenly spaced over ``bounds`` (cell mid-points)."""
    def even(n):
        return tuple(float(bounds[0] + (bounds[1] - bounds[0]) * (j + 0.5) / n)
                     for j in range(n))

    return Experiment(even(n_record), even(n_ic))


def score(model: EigModel, exp: Experiment, *, G=None, phi=None, n_screen: int = 64,
          seed: int = 0) -> dict:
    """Laplace gain (X3/X4) and the Monte Carlo estimates (X5–X7) of one experiment.

    ``mc_gain`` is NMC (X5) for the whole block (``G is None``) and the reweighted gain
    (X7) of the target otherwise (``phi``: target values per draw, or ``None`` for a subset
    given by ``G``).
    """
    tr, ti = jnp.asarray(exp.t_record, float), jnp.asarray(exp.t_ic, float)
    Gs = None if G is None else (G if G.ndim == 2 else G[:n_screen])
    lap = float(_jit_laplace(model, tr, ti, Gs, n_screen))
    L = _jit_loglik(model, jax.random.PRNGKey(seed), tr, ti)
    nm = {k: float(v) for k, v in nested_mc(L).items()}
    out = {**exp.to_dict(), "laplace_gain": lap, "nmc_params": nm["nmc"],
           "nmc_params_se": nm["nmc_se"], "pce_params": nm["pce"], "pce_params_se": nm["pce_se"]}
    if G is None:
        out.update(mc_gain=nm["nmc"], mc_se=nm["nmc_se"])
        return out
    target = phi[:, None] if phi is not None else model.theta @ G.T
    rw = {k: float(v) for k, v in reweighted_gain(L, target).items()}
    out.update(mc_gain=rw["gain"], mc_se=rw["gain_se"], sd_ratio=rw["sd_ratio"],
               ess_min=rw["ess_min"])
    return out


_jit_laplace = eqx.filter_jit(lambda m, tr, ti, G, n: m.laplace(tr, ti, G, n))
_jit_loglik = eqx.filter_jit(lambda m, key, tr, ti: m.loglik_matrix(key, tr, ti))


def rank_experiments(model: EigModel, candidates: list[tuple[str, Experiment]], *, G=None,
                     phi=None, n_screen: int = 64, seed: int = 0,
                     progress: bool | None = None) -> list[dict]:
    """Score candidates (common random numbers: one seed for all) and rank them by the Monte
    Carlo gain (eqs. X5/X7), best first."""
    show = sys.stderr.isatty() if progress is None else progress
    rows = []
    t0 = time.perf_counter()
    for i, (label, exp) in enumerate(candidates, 1):
        if show:
            print(f"\rnext-experiment: scoring {i}/{len(candidates)}", end="", file=sys.stderr,
                  flush=True)
        rows.append({"label": label, **score(model, exp, G=G, phi=phi, n_screen=n_screen,
                                             seed=seed)})
    if show:
        print(f"  ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    rows.sort(key=lambda r: -r["mc_gain"])
    for r, row in enumerate(rows, 1):
        row["rank"] = r
    return rows


def gain_curve(model: EigModel, t, *, G=None, n_screen: int = 64) -> dict:
    """Laplace gain (X3/X4) of one added sample at each time ``t``: strength record and
    weighed sample (for the figure)."""
    Gs = None if G is None else (G if G.ndim == 2 else G[:n_screen])
    z = jnp.zeros(0)
    rec = jax.jit(jax.vmap(lambda s: model.laplace(s[None], z, Gs, n_screen)))
    ic = jax.jit(jax.vmap(lambda s: model.laplace(z, s[None], Gs, n_screen)))
    t = jnp.asarray(t, float)
    return {"record": np.asarray(rec(t)), "ic": np.asarray(ic(t))}
