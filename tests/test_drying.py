"""Drying conditions → kinetics (physics/_drying.py, docs/design.md eqs. D1–D7)."""

import numpy as np
import pytest

from cembond_jax import Params, UserError
from cembond_jax.physics._drying import (
    DryingMap,
    check_drying,
    drive_ratio,
    evaporation_flux,
    p_sat_pa,
    vapour_diffusivity,
    water_activity_nacl,
)


def test_buck_saturation_pressure():
    assert float(p_sat_pa(20.0)) == pytest.approx(2338.0, abs=1.0)  # physics-notes §4
    # Independent check: CRC Handbook table of the vapour pressure of water (Pa).
    for T, table in ((10.0, 1228.1), (30.0, 4246.0), (40.0, 7384.9)):
        assert float(p_sat_pa(T)) == pytest.approx(table, rel=1e-3)


def test_water_activity_of_saturated_nacl():
    got = [float(water_activity_nacl(T)) for T in (10.0, 20.0, 40.0)]
    assert got == pytest.approx([0.756, 0.754, 0.750], abs=1e-3)


def test_vapour_diffusivity():
    assert float(vapour_diffusivity(0.0)) == pytest.approx(2.178e-5)
    assert float(vapour_diffusivity(20.0)) == pytest.approx(2.178e-5 * (293.15 / 273.15) ** 1.81)


def test_drive_ratios_against_notes():
    got = [float(drive_ratio(T, 0.43)) for T in (10.0, 30.0, 40.0)]
    assert got == pytest.approx([0.51, 1.85, 3.29], abs=0.006)
    assert float(drive_ratio(20.0, 0.43)) == pytest.approx(1.0)
    # Linear in (a_w − RH) and in the flow factor at fixed T.
    aw = float(water_activity_nacl(20.0))
    assert float(drive_ratio(20.0, 0.2, 2.0)) == pytest.approx(2 * (aw - 0.2) / (aw - 0.43))


def test_flux_magnitude():
    # J = h_m M_w p_sat (a_w − RH)/(R T), δ = 1 mm: of order 1e-4 kg/m²/s at 20 °C, 43 %.
    J = float(evaporation_flux(20.0, 0.43))
    expect = (
        2.178e-5
        * (293.15 / 273.15) ** 1.81
        / 1e-3
        * 0.018015
        * 2338.34
        * (float(water_activity_nacl(20.0)) - 0.43)
        / (8.314462618 * 293.15)
    )
    assert J == pytest.approx(expect, rel=1e-6)


@pytest.mark.parametrize("RH", [0.754, 0.80, 0.99])
def test_rh_above_water_activity_is_refused(RH):
    with pytest.raises(UserError, match="does not dry"):
        check_drying(20.0, RH)
    with pytest.raises(UserError, match=r"a_w\(20 °C\)=0.754"):
        DryingMap().kinetics(Params(0.9, 17.0, 9.0), 20.0, RH)


def test_bad_conditions():
    for T, RH, flow in ((80.0, 0.4, 1.0), (20.0, -0.1, 1.0), (20.0, 0.4, 0.0)):
        with pytest.raises(UserError):
            check_drying(T, RH, flow)
    with pytest.raises(UserError, match="d_law"):
        DryingMap(d_law="nope")


def test_mapping_scales_beta_and_D():
    p = Params(0.9, 17.0, 9.0, 30.0, 12.5)
    m = DryingMap()
    same = m.kinetics(p, 20.0, 0.43)
    assert float(same.beta) == pytest.approx(float(p.beta))
    assert float(same.D) == pytest.approx(17.0)
    q = m.kinetics(p, 30.0, 0.30, 2.0, R=8.0)
    f = float(drive_ratio(30.0, 0.30, 2.0))
    assert float(q.beta) == pytest.approx(float(p.beta) * f)
    dv = float(vapour_diffusivity(30.0) / vapour_diffusivity(20.0))
    assert float(q.D) == pytest.approx(17.0 * dv)
    assert float(q.R) == 8.0 and float(q.i_T) == 0.9
    # "drive": b = βR²/D is unchanged (conditions only rescale time); γ is an exponent.
    r = DryingMap(d_law="drive").kinetics(p, 30.0, 0.30, 2.0)
    assert float(r.b) == pytest.approx(float(p.b))
    g = DryingMap(sensitivity=0.6).kinetics(p, 30.0, 0.30, 2.0)
    assert float(g.beta) == pytest.approx(float(p.beta) * f**0.6)
    assert float(DryingMap(d_law="fixed").kinetics(p, 40.0, 0.2).D) == 17.0


def test_mapping_is_differentiable():
    import jax

    p = Params(0.9, 17.0, 9.0, 30.0, 12.5)
    m = DryingMap()
    g = jax.grad(lambda T: m.kinetics(p, T, 0.43).beta)(25.0)
    h = 1e-4
    fd = (float(m.kinetics(p, 25.0 + h, 0.43).beta) - float(m.kinetics(p, 25.0 - h, 0.43).beta)) / (
        2 * h
    )
    assert float(g) == pytest.approx(fd, rel=1e-6)
    assert np.isfinite(float(g)) and float(g) > 0
