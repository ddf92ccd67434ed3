"""Strength laws, bond law, smoothed Heaviside and upscaling, against hand computations."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cembond_jax as cj
from cembond_jax.physics import mean_capillary_force

PAPER = dict(i_T=0.9, D=17.0, t_T=9.0, k=7.0, R=12.5)
SLOPE = (PAPER["k"] - 1) / (1 - PAPER["i_T"])  # 60 (physics-notes §2.3)
N = 32  # small grid: these are identities of the laws, not accuracy checks

simulate = jax.jit(cj.simulate, static_argnames=("n_nodes", "solver", "law", "smoothing"))
solve_exact = jax.jit(cj.solve_exact)


@pytest.fixture(scope="module")
def params():
    return cj.Params(**PAPER)


@pytest.fixture(scope="module")
def op():
    return cj.radial_operator(N)


@pytest.fixture(scope="module")
def t_axis(params, op):
    return float(jax.jit(cj.axis_time)(params, op))


@pytest.fixture(scope="module")
def times(t_axis):
    """Regime 1 (before t_T), regime 2, regime 3 (after the axis time): slices of one array."""
    t_T = PAPER["t_T"]
    r1 = np.linspace(0.25, t_T - 0.01, 12)
    r2 = np.linspace(t_T + 0.05, t_axis - 0.05, 12)
    r3 = np.linspace(t_axis + 0.05, 40.0, 12)
    return dict(
        all=np.concatenate([r1, r2, r3]), r1=slice(0, 12), r2=slice(12, 24), r3=slice(24, 36)
    )


@pytest.fixture(scope="module")
def sims(params, times):
    """Simulations on the common time array, one compile per (law, smoothing), cached."""
    cache = {}

    def get(law="field", eps=0.0):
        if (law, eps) not in cache:
            cache[law, eps] = _sim(params, times["all"], law=law, smoothing=eps)
        return cache[law, eps]

    return get


def _sim(params, t, **kw):
    return simulate(params, jnp.asarray(t), n_nodes=N, **kw)


def test_strength_is_one_before_onset(sims, times):
    for law, eps in (
        ("field", 0.0),
        ("field", cj.DEFAULT_SMOOTHING),
        ("field", 1e-1),
        ("front", cj.DEFAULT_SMOOTHING),
    ):
        S = np.asarray(sims(law, eps).sigma_ratio)
        assert np.all(S[times["r1"]] == 1.0)
        assert np.all(S[times["r2"]] > 1.0)


def test_strength_tends_to_k(params):
    t = np.array([50.0, 100.0, 300.0, 1000.0])  # the surface lag decays like e^{−βt}
    for k in (1.0, 7.0, 35.0):
        p = cj.Params(**{**PAPER, "k": k})
        s = np.asarray(_sim(p, t, smoothing=0.0).sigma_ratio)
        assert np.all(np.diff(np.abs(s - k)[: 2 if k > 1 else 1]) < 0)
        np.testing.assert_allclose(s[2:], k, rtol=0, atol=1e-10)
    s = np.asarray(_sim(params, np.linspace(0.25, 60, 40), smoothing=0.0).sigma_ratio)
    assert np.all(np.diff(s) >= 0) and s.max() <= PAPER["k"] + 1e-12


def test_third_regime_is_linear_in_index(sims, times):
    s = sims("field", 0.0)
    I_c, S = np.asarray(s.I_c)[times["r3"]], np.asarray(s.sigma_ratio)[times["r3"]]
    slope, intercept = np.polyfit(I_c, S, 1)
    assert slope == pytest.approx(SLOPE, rel=1e-9)
    assert intercept == pytest.approx(1 - SLOPE * PAPER["i_T"], rel=1e-9)
    np.testing.assert_allclose(S, 1 + SLOPE * (I_c - 0.9), atol=1e-11)
    np.testing.assert_allclose(np.asarray(cj.third_regime_ratio(I_c, 0.9, 7.0)), S, atol=1e-11)
    # In regime 2 it is not: ⟨(i − i_T)⁺⟩ > ⟨i − i_T⟩ while some bonds are below i_T, so the
    # strength lies strictly above the regime-3 line (and meets it at the axis time).
    r2 = times["r2"]
    gap = np.asarray(s.sigma_ratio)[r2] - (1 + SLOPE * (np.asarray(s.I_c)[r2] - 0.9))
    assert gap.min() > 0 and np.all(np.diff(gap) < 0)


def test_field_law_matches_hand_average(params, op, sims, times):
    """S = 1 + slope Σ w_j (u_j − i_T)⁺ with the annulus weights from the node radii."""
    sol = solve_exact(params, jnp.asarray(times["all"]), op)
    field = np.asarray(sol.field)
    h = 1.0 / N
    w = np.array([(h / 2) ** 2] + [2 * j * h * h for j in range(1, N)] + [1 - (1 - h / 2) ** 2])
    S_hand = 1 + SLOPE * np.maximum(field - 0.9, 0) @ w
    np.testing.assert_allclose(np.asarray(sims("field", 0.0).sigma_ratio), S_hand, rtol=1e-13)


def test_smoothed_law_tends_to_sharp(sims):
    sharp = np.asarray(sims("field", 0.0).sigma_ratio)
    diffs = []
    for eps in (1e-1, 1e-2, cj.DEFAULT_SMOOTHING, 1e-4):
        smooth = np.asarray(sims("field", eps).sigma_ratio)
        d = sharp - smooth
        assert d.min() >= -1e-13  # one-sided smoothing only removes strength
        assert d.max() <= SLOPE * eps
        diffs.append(d.max())
    assert np.all(np.diff(diffs) < 0) and diffs[-1] < 1e-3


def test_smooth_heaviside_is_c1_and_sharp_at_zero():
    eps = 0.01
    x = np.linspace(-eps, 2 * eps, 3001)
    H = np.asarray(cj.smooth_heaviside(jnp.asarray(x), eps))
    y = np.clip(x / eps, 0, 1)
    np.testing.assert_allclose(H, 3 * y**2 - 2 * y**3, atol=1e-15)
    dH_fn = jax.jit(jax.vmap(jax.grad(lambda v: cj.smooth_heaviside(v, eps))))
    dH = np.asarray(dH_fn(jnp.asarray(x)))
    np.testing.assert_allclose(dH, 6 * y * (1 - y) / eps, atol=1e-10)
    # C¹: H and H′ are continuous (H″ is bounded by 6/ε², so neighbours differ by ≤ that·dx).
    dx = x[1] - x[0]
    assert np.max(np.abs(np.diff(H))) <= 1.5 / eps * dx * 1.001
    assert np.max(np.abs(np.diff(dH))) <= 6 / eps**2 * dx * 1.001
    # One-sided derivatives vanish at both joins.
    joins = np.array([-1e-12, 1e-12, eps - 1e-12, eps + 1e-12])
    assert np.max(np.abs(np.asarray(dH_fn(jnp.asarray(joins))))) < 1e-6
    xs = np.array([-1.0, -1e-12, 0.0, 1e-12, 0.3])
    np.testing.assert_array_equal(
        np.asarray(cj.smooth_heaviside(jnp.asarray(xs), 0.0)), np.heaviside(xs, 0.0)
    )


def test_bond_force_limits():
    f_L, f_S, i_T = 155e-6, 7 * 155e-6, 0.9
    for eps in (0.0, cj.DEFAULT_SMOOTHING):
        assert float(cj.bond_force(i_T, i_T, f_L, f_S, eps)) == f_L
        assert float(cj.bond_force(0.3, i_T, f_L, f_S, eps)) == f_L
        assert float(cj.bond_force(1.0, i_T, f_L, f_S, eps)) == pytest.approx(f_S, rel=1e-14)
    mid = float(cj.bond_force(0.95, i_T, f_L, f_S, 0.0))
    assert mid == pytest.approx(0.5 * (f_L + f_S), rel=1e-13)


def _front_hand(sol_t, field, r, I_c, I_T, i_T, k):
    """eq. S2 by hand, with r_T found by root finding on the piecewise-linear profile."""
    out = []
    for row, Ic in zip(field, I_c, strict=True):
        if row[0] >= i_T:
            rho_T = 0.0
        elif row[-1] < i_T:
            rho_T = 1.0
        else:
            rho_T = np.interp(i_T, row, r) / r[-1]  # profile increases outwards
        out.append(1 + (1 - rho_T**2) * (k - 1) / (1 - i_T) * (Ic - I_T))
    return np.array(out)


def test_front_law(params, op, sims, times):
    t = times["all"]
    front = np.asarray(sims("front", cj.DEFAULT_SMOOTHING).sigma_ratio)
    field = np.asarray(sims("field", 0.0).sigma_ratio)
    sol = solve_exact(params, jnp.asarray(t), op)
    I_T = float(solve_exact(params, jnp.asarray([PAPER["t_T"]]), op).I_c[0])
    assert I_T < PAPER["i_T"]
    hand = _front_hand(
        t, np.asarray(sol.field), np.asarray(sol.r), np.asarray(sol.I_c), I_T, 0.9, 7.0
    )
    np.testing.assert_allclose(front, hand, rtol=1e-12)
    n1, n2 = 12, 12
    # Regime 1: both laws are exactly 1.
    assert np.all(front[:n1] == 1.0) and np.all(field[:n1] == 1.0)
    # Onset: with I_T = I_c(t_T) the front law never dips below 1 (with i_T it would).
    assert np.all(front >= 1.0)
    at_onset = float(_sim(params, np.array([PAPER["t_T"]]), law="front").sigma_ratio[0])
    assert at_onset == pytest.approx(1.0, abs=1e-12)
    I_on = np.asarray(sol.I_c)[n1 : n1 + 3]
    assert np.all(cj.strength_ratio_front(I_on, 0.99, 0.9, 0.9, 7.0) < 1.0)
    # Regime 3 (r_T = 0): both laws are linear in I_c with the same slope; with I_T the front
    # law sits above the field law by the constant slope·(i_T − I_T), so it does not tend to k.
    # With i_T in place of I_T (the paper's first form) it would coincide with the field law.
    r3 = slice(n1 + n2, None)
    np.testing.assert_allclose(front[r3] - field[r3], SLOPE * (0.9 - I_T), rtol=1e-10)
    assert front[-1] > PAPER["k"] + 1.0  # ceiling 1 + slope·(1 − I_T), not k
    np.testing.assert_allclose(
        np.asarray(cj.strength_ratio_front(np.asarray(sol.I_c)[r3], 0.0, 0.9, 0.9, 7.0)),
        field[r3],
        atol=1e-11,
    )


# ---------------------------------------------------------------- upscaling


def test_upscaling_prefactor_paper_packing():
    pk = cj.Packing(grains=cj.Grains.single(0.6), z=6, phi=0.6, friction_deg=30.0)
    # ⟨d⟩/⟨d³⟩ = 1/d² for one size; the dimensionless part is (2/π)·6·0.6·(½/½) = 7.2/π.
    assert cj.upscaling_prefactor(pk) * 0.6**2 == pytest.approx(7.2 / math.pi, rel=1e-14)


def test_sigma_L_by_hand():
    d = 0.6e-3  # m
    gamma = 0.082  # N/m
    f_L = 2 * math.pi * gamma * math.cos(0.0) * (d / 2)  # N, equal spheres of radius d/2
    sigma_Pa = 7.2 / math.pi / d**2 * f_L  # ⟨d⟩/⟨d³⟩ = 1/d²
    pk = cj.Packing(grains=cj.Grains.single(0.6), gamma=gamma, theta_deg=0.0)
    assert cj.sigma_L_kPa(pk) == pytest.approx(sigma_Pa / 1e3, rel=1e-12)
    assert cj.sigma_L_kPa(pk) == pytest.approx(0.984, abs=5e-4)
    assert float(cj.capillary_force(gamma, 0.0, 0.3)) == pytest.approx(f_L, rel=1e-14)
    assert float(cj.capillary_force(gamma, 60.0, 0.3)) == pytest.approx(0.5 * f_L, rel=1e-12)


def test_sigma_L_polydisperse_by_hand():
    d = np.array([0.4, 0.8])  # mm, equal numbers
    pk = cj.Packing(grains=cj.Grains.weighted(d, [1, 1]))
    a = d / 2
    a_eff = np.mean([2 * ai * aj / (ai + aj) for ai in a for aj in a])  # pairs by number
    f = 2 * math.pi * 0.082 * a_eff * 1e-3
    assert mean_capillary_force(pk) == pytest.approx(f, rel=1e-13)
    pref = 2 / math.pi * 6 * 0.6 * 1.0 * np.mean(d) / np.mean(d**3)  # sin30/(1−sin30) = 1
    assert cj.sigma_L_kPa(pk) == pytest.approx(pref * f * 1e3, rel=1e-12)


def test_sigma_from_load():
    F, d = 12.0, 25.0  # N, mm
    sigma_Pa = 4 * F / (math.pi * (d * 1e-3) ** 2)
    assert float(cj.sigma_from_load_kPa(F, d)) == pytest.approx(sigma_Pa / 1e3, rel=1e-14)
    np.testing.assert_allclose(
        cj.sigma_from_load_kPa([F, 2 * F], [d, d]), [sigma_Pa / 1e3, 2 * sigma_Pa / 1e3], rtol=1e-14
    )
