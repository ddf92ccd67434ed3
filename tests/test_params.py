"""Parameter groups: validation (UserError naming the parameter), derived rates, grains."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cembond_jax as cj

GOOD = dict(i_T=0.9, D=17.0, t_T=9.0, k=7.0, R=12.5)

BAD = [
    ("i_T", 0.0),
    ("i_T", 1.0),
    ("i_T", -0.2),
    ("i_T", 1.3),
    ("D", 0.0),
    ("D", -1.0),
    ("t_T", 0.0),
    ("t_T", -3.0),
    ("k", 0.999),
    ("k", -2.0),
    ("R", 0.0),
    ("R", -12.5),
] + [(name, v) for name in GOOD for v in (math.nan, math.inf, -math.inf)]


@pytest.mark.parametrize(("name", "value"), BAD)
def test_bad_parameter_raises_user_error_naming_it(name, value):
    with pytest.raises(cj.UserError, match=rf"\b{name}\b"):
        cj.Params(**{**GOOD, name: value})


@pytest.mark.parametrize("name", list(GOOD))
def test_bad_entry_in_an_array_field_raises(name):
    bad = {"i_T": 1.2, "D": -1.0, "t_T": 0.0, "k": 0.5, "R": math.nan}[name]
    arr = np.array([GOOD[name], bad, GOOD[name]])
    with pytest.raises(cj.UserError, match=rf"\b{name}\b"):
        cj.Params(**{**GOOD, name: arr})


def test_user_error_is_a_value_error():
    assert issubclass(cj.UserError, ValueError)


def test_edges_that_are_allowed():
    cj.Params(**{**GOOD, "k": 1.0})  # k ≥ 1: a purely capillary sample is legal
    cj.Params(**{**GOOD, "i_T": 1e-9})
    cj.Params(**{**GOOD, "i_T": 1 - 1e-9})
    cj.Params(**{name: jnp.asarray([v, v]) for name, v in GOOD.items()})


def test_traced_values_are_not_checked():
    def beta(i_T):
        return cj.Params(i_T=i_T, D=17.0, t_T=9.0).beta

    # i_T = 1.5 is invalid, but inside jit/vmap/grad it is a tracer: no error, the number is NaN.
    assert np.isnan(float(jax.jit(beta)(1.5)))
    assert np.all(np.isnan(np.asarray(jax.vmap(beta)(jnp.array([1.5, 2.0])))))
    jax.grad(beta)(1.5)

    def make(D):
        return cj.Params(i_T=0.9, D=D, t_T=9.0).time_scale

    assert float(jax.jit(make)(-1.0)) == pytest.approx(-(12.5**2))


def test_derived_rates_by_hand():
    p = cj.Params(**GOOD)
    beta = -math.log(1 - 0.9) / 9.0
    assert float(p.beta) == pytest.approx(beta, rel=1e-15)
    assert float(p.time_scale) == pytest.approx(12.5**2 / 17.0, rel=1e-15)
    assert float(p.b) == pytest.approx(beta * 12.5**2 / 17.0, rel=1e-15)
    assert float(p.s(3.0)) == pytest.approx(3.0 * 17.0 / 12.5**2, rel=1e-15)
    # The surface law reaches i_T at t_T (paper eq. icR2).
    assert 1 - math.exp(-float(p.beta) * 9.0) == pytest.approx(0.9, rel=1e-14)


# ---------------------------------------------------------------- grains


@pytest.mark.parametrize(("a", "b"), [(0.4, 0.8), (0.1, 2.0), (0.5, 0.63)])
def test_sieve_moments_by_number(a, b):
    g = cj.Grains.sieve(a, b, by="number")
    assert g.mean_d == pytest.approx((a + b) / 2, rel=1e-12)
    assert g.mean_d3 == pytest.approx((b**4 - a**4) / (4 * (b - a)), rel=1e-12)
    assert float(np.sum(g.w)) == pytest.approx(1.0, rel=1e-14)
    assert g.d.min() >= a and g.d.max() <= b


@pytest.mark.parametrize(("a", "b"), [(0.4, 0.8), (0.1, 2.0), (0.5, 0.63)])
def test_sieve_moments_by_mass(a, b):
    # Uniform by mass: number density ∝ d⁻³ on [a, b], so that
    # ⟨d⟩ = ∫d⁻² / ∫d⁻³ = 2ab/(a + b) and ⟨d³⟩ = ∫1 / ∫d⁻³ = 2a²b²/(a + b).
    g = cj.Grains.sieve(a, b)  # by mass is the default
    assert g.mean_d == pytest.approx(2 * a * b / (a + b), rel=1e-10)
    assert g.mean_d3 == pytest.approx(2 * a**2 * b**2 / (a + b), rel=1e-10)


def test_weighted_and_single_grains():
    d = np.array([0.3, 0.6, 1.2])
    m = np.array([1.0, 2.0, 1.0])
    g = cj.Grains.weighted(d, m, by="mass")
    n = m / d**3
    n /= n.sum()
    np.testing.assert_allclose(g.w, n, rtol=1e-14)
    assert g.mean_d3 == pytest.approx(np.sum(n * d**3), rel=1e-14)
    one = cj.Grains.single(0.6)
    assert one.mean_d == 0.6 and one.mean_d3 == pytest.approx(0.216, rel=1e-15)


@pytest.mark.parametrize(
    "make",
    [
        lambda: cj.Grains.sieve(0.8, 0.4),
        lambda: cj.Grains.sieve(0.0, 0.4),
        lambda: cj.Grains.sieve(0.4, 0.8, by="volume"),
        lambda: cj.Grains.weighted([0.4, -0.1], [1, 1]),
        lambda: cj.Grains.weighted([0.4, 0.8], [0, 0]),
        lambda: cj.Grains.weighted([0.4, 0.8], [1, 1], by="size"),
        lambda: cj.Packing(grains=cj.Grains.single(0.6), phi=1.2),
        lambda: cj.Packing(grains=cj.Grains.single(0.6), friction_deg=90.0),
    ],
)
def test_bad_grains_and_packing_raise(make):
    with pytest.raises(cj.UserError):
        make()
