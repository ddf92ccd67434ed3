"""Chains stuck in separate posterior modes: find the modes and weigh them by their mass.

One drying series often leaves two explanations of the same I_c(t) (slow surface + fast
diffusion, or fast surface + slow diffusion; docs/calibration.md §8). NUTS chains do not
cross between such modes, so equally weighted chains give each mode the share of the
chains that happened to land in it, not its posterior mass.

:func:`mode_weights` groups the chains by mode (eq. W1: chains whose means differ by less
than ``tol`` pooled posterior sds in every coordinate are one mode), estimates each mode's
mass ``Z_m`` from its own draws by the Gelfand–Dey identity (eq. W2)

    1/Z_m = E_{p_m}[ q_m(z) / p̃(z) ],

with ``q_m`` the Gaussian fitted to the mode's draws truncated to its ``level`` ellipsoid
(thin tails keep the estimator's variance finite), ``p̃ = exp(−potential energy)`` the
unnormalised posterior in NUTS's unconstrained coordinates, and weighs every draw of mode
m by ``Z_m / (Σ Z · n_m)``. Pure NumPy; runs after sampling.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Modes:
    """Modes found among the chains (eq. W1) and their estimated mass (eq. W2)."""

    labels: np.ndarray  # (chains,) mode of each chain, 0 = the heaviest
    log_mass: np.ndarray  # (modes,) log Z_m (Gelfand–Dey)
    share: np.ndarray  # (modes,) Z_m / Σ Z
    chain_weight: np.ndarray  # (chains,) weight of each chain; sums to 1

    @property
    def n_modes(self) -> int:
        return int(self.share.size)

    def draw_weights(self, draws: int) -> np.ndarray:
        """Weights (chains, draws) of the individual draws; they sum to 1."""
        return np.repeat(self.chain_weight[:, None] / draws, draws, axis=1)


def _clusters(z: np.ndarray, tol: float) -> np.ndarray:
    C = z.shape[0]
    mu = z.mean(axis=1)
    sd = z.std(axis=1) + 1e-12
    parent = list(range(C))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(C):
        for j in range(i + 1, C):
            gap = np.abs(mu[i] - mu[j]) / np.sqrt(sd[i] ** 2 + sd[j] ** 2)
            if np.all(gap < tol):
                parent[find(i)] = find(j)
    roots = [find(i) for i in range(C)]
    uniq = list(dict.fromkeys(roots))
    return np.array([uniq.index(r) for r in roots])


def gelfand_dey_log_mass(z: np.ndarray, pe: np.ndarray, level: float = 0.9) -> float:
    """log Z of the density ``exp(−pe)`` sampled by draws ``z`` (n, d) (eq. W2)."""
    from scipy import stats
    from scipy.special import logsumexp

    n, d = z.shape
    mu = z.mean(axis=0)
    cov = np.cov(z, rowvar=False).reshape(d, d) + 1e-12 * np.eye(d)
    L = np.linalg.cholesky(cov)
    w = np.linalg.solve(L, (z - mu).T)
    m2 = np.sum(w**2, axis=0)
    r2 = stats.chi2.ppf(level, d)
    logq = (-0.5 * m2 - 0.5 * d * np.log(2 * np.pi) - np.sum(np.log(np.diag(L)))
            - np.log(level))
    logq = np.where(m2 <= r2, logq, -np.inf)
    return float(-(logsumexp(logq + pe) - np.log(n)))


def mode_weights(z: np.ndarray, pe: np.ndarray, *, tol: float = 4.0,
                 level: float = 0.9) -> Modes:
    """Modes of chains ``z`` (chains, draws, d) with potential energies ``pe`` (chains, draws).

    One mode: every chain weighs the same (the usual pooled posterior).
    """
    z = np.asarray(z, float)
    pe = np.asarray(pe, float)
    C = z.shape[0]
    labels = _clusters(z, tol)
    M = int(labels.max()) + 1
    if M == 1:
        return Modes(np.zeros(C, int), np.array([0.0]), np.array([1.0]), np.full(C, 1.0 / C))
    logZ = np.array([
        gelfand_dey_log_mass(z[labels == m].reshape(-1, z.shape[2]), pe[labels == m].ravel(),
                             level)
        for m in range(M)
    ])
    share = np.exp(logZ - np.max(logZ))
    share /= share.sum()
    order = np.argsort(-share)
    rank = np.empty(M, int)
    rank[order] = np.arange(M)
    labels = rank[labels]
    logZ, share = logZ[order], share[order]
    counts = np.bincount(labels, minlength=M)
    return Modes(labels, logZ, share, share[labels] / counts[labels])


def flatten_draws(z: dict) -> np.ndarray:
    """A dict of unconstrained draws (chains, draws, ...) as one array (chains, draws, d)."""
    parts = []
    for _, v in sorted(z.items()):
        v = np.asarray(v)
        parts.append(v.reshape(v.shape[0], v.shape[1], -1))
    return np.concatenate(parts, axis=2)


def systematic_index(w: np.ndarray, n: int, rng) -> np.ndarray:
    """``n`` indices into ``w`` (flat weights) by systematic resampling."""
    c = np.cumsum(np.ravel(w) / np.sum(w))
    u = (rng.uniform() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u), c.size - 1)


def weighted_resample(x: np.ndarray, w: np.ndarray, n: int, rng) -> np.ndarray:
    """``n`` draws of ``x`` (flat) by systematic resampling with weights ``w`` (flat)."""
    return np.ravel(x)[systematic_index(w, n, rng)]
