"""Raw samples → I_c(t) and strength tables, against values computed by hand."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from cembond_jax._errors import DataWarning
from cembond_jax.data import (
    DataError,
    convert_samples,
    initial_water_g,
    nacl_mass_fraction,
    nacl_solubility,
    read_ic,
    read_strength,
    strength_kPa,
)
from cembond_jax.data._convert import write_conversion

HEADER = "sample_id,series,t_h,m_grains_g,w_L,m_initial_g,m_final_g,F_N,diameter_mm,T_C"
# Two series at two temperatures; two replicates at t = 2 h in series A.
SAMPLES = (
    HEADER
    + """
A-1,A,2,12.50,0.05,13.13,12.90,2.00,25,20
A-2,A,2,12.40,0.05,13.02,12.81,2.50,25,20
A-3,A,18,12.60,0.05,13.23,12.77,30.00,25,20
B-1,B,4,13.00,0.07,13.91,13.50,1.00,24.5,40
B-2,B,10,13.20,0.07,14.12,13.55,9.00,24.5,40
"""
)


def write(tmp_path, text, name="samples.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def by_hand_solubility(T):
    w = 0.2628 + 62.75e-6 * T + 1.084e-6 * T**2  # physics-notes §3 (Sparrow 2003)
    return w / (1 - w)


@pytest.fixture
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        yield


def test_solubility_formula_at_two_temperatures():
    # 20 °C: w = 0.2628 + 0.001255 + 0.0004336 = 0.2644886; s = w/(1 − w)
    assert nacl_mass_fraction(20.0) == pytest.approx(0.2644886, abs=1e-12)
    assert nacl_solubility(20.0) == pytest.approx(0.2644886 / 0.7355114, rel=1e-12)
    assert nacl_solubility(20.0) == pytest.approx(0.3596, abs=1e-4)  # physics-notes §3
    # 40 °C: w = 0.2628 + 0.00251 + 0.0017344 = 0.2670444
    assert nacl_solubility(40.0) == pytest.approx(0.2670444 / 0.7329556, rel=1e-12)
    # 0 °C: the paper's 35.6 g per 100 g of water (physics-notes §2.6)
    assert nacl_solubility(0.0) == pytest.approx(0.356, abs=1e-3)
    np.testing.assert_allclose(
        nacl_solubility(np.array([20.0, 40.0])), [by_hand_solubility(20), by_hand_solubility(40)]
    )


def test_conversion_by_hand(tmp_path, no_warnings):
    conv = convert_samples(write(tmp_path, SAMPLES))
    s20, s40 = by_hand_solubility(20.0), by_hand_solubility(40.0)
    # initial water = w_L m_grains / (1 + s); I_c = (m_i − m_f) / water
    water = [
        0.05 * 12.50 / (1 + s20),
        0.05 * 12.40 / (1 + s20),
        0.05 * 12.60 / (1 + s20),
        0.07 * 13.00 / (1 + s40),
        0.07 * 13.20 / (1 + s40),
    ]
    lost = [13.13 - 12.90, 13.02 - 12.81, 13.23 - 12.77, 13.91 - 13.50, 14.12 - 13.55]
    I_c = [dm / w for dm, w in zip(lost, water, strict=True)]
    assert water[0] == pytest.approx(0.45970, abs=1e-5)  # 0.625 g / 1.3596
    assert I_c[0] == pytest.approx(0.50033, abs=1e-5)
    np.testing.assert_allclose(conv.water_g, water, rtol=1e-12)
    np.testing.assert_allclose(conv.I_c, I_c, rtol=1e-12)
    np.testing.assert_allclose(
        conv.water_g,
        initial_water_g(conv.samples.m_grains_g, conv.samples.w_L, conv.samples.T_C),
        rtol=1e-15,
    )
    # σ = 4F/(πd²) in kPa: 2 N on a 25 mm cylinder is 4.0744 kPa
    sigma = [
        4 * F / (math.pi * d**2) * 1e3
        for F, d in [(2.0, 25), (2.5, 25), (30.0, 25), (1.0, 24.5), (9.0, 24.5)]
    ]
    assert sigma[0] == pytest.approx(4.07437, abs=1e-5)
    np.testing.assert_allclose(conv.sigma_kPa, sigma, rtol=1e-12)
    np.testing.assert_allclose(strength_kPa(2.0, 25.0), sigma[0], rtol=1e-15)

    ic = conv.ic  # groups: A@2 (2 replicates), A@18, B@4, B@10
    assert ic.series.tolist() == ["A", "A", "B", "B"] and ic.t_h.tolist() == [2, 18, 4, 10]
    assert ic.n.tolist() == [2, 1, 1, 1]
    np.testing.assert_allclose(ic.I_c, [(I_c[0] + I_c[1]) / 2, I_c[2], I_c[3], I_c[4]])
    assert ic.I_c_sd[0] == pytest.approx(abs(I_c[0] - I_c[1]) / math.sqrt(2), rel=1e-12)
    assert np.isnan(ic.I_c_sd[1:]).all()

    st = conv.strength  # one row per sample by default, with its own t_h
    assert st.unit == "kPa" and st.n.tolist() == [1] * 5 and st.t_h.tolist() == [2, 2, 18, 4, 10]
    np.testing.assert_allclose(st.sigma, sigma)
    np.testing.assert_allclose(st.I_c, I_c)


def test_conversion_matches_cembond_physics():
    from cembond_jax import sigma_from_load_kPa

    np.testing.assert_allclose(
        strength_kPa([2.0, 9.0], [25.0, 24.5]),
        sigma_from_load_kPa(np.array([2.0, 9.0]), np.array([25.0, 24.5])),
    )


def test_strength_rows_mean(tmp_path, no_warnings):
    conv = convert_samples(write(tmp_path, SAMPLES), strength_rows="mean")
    st = conv.strength
    s0 = [4 * F / (math.pi * 25**2) * 1e3 for F in (2.0, 2.5)]
    assert st.n.tolist() == [2, 1, 1, 1]
    assert st.sigma[0] == pytest.approx(np.mean(s0)) and st.sigma_sd[0] == pytest.approx(
        np.std(s0, ddof=1)
    )
    assert st.I_c[0] == pytest.approx(conv.ic.I_c[0])


def test_written_tables_read_back(tmp_path, no_warnings):
    conv = convert_samples(write(tmp_path, SAMPLES))
    ic_path, st_path = write_conversion(conv, tmp_path / "out")
    ic, st = read_ic(ic_path), read_strength(st_path)
    np.testing.assert_allclose(ic.I_c, conv.ic.I_c, rtol=1e-5)
    np.testing.assert_allclose(st.sigma, conv.strength.sigma, rtol=1e-5)
    assert ic_path.read_text().startswith("# I_c(t): replicate means")


def test_final_mass_above_initial(tmp_path):
    p = write(
        tmp_path,
        SAMPLES.replace("B-1,B,4,13.00,0.07,13.91,13.50", "B-1,B,4,13.00,0.07,13.91,13.95"),
    )
    with pytest.raises(
        DataError,
        match=r"samples.csv: row 5, column m_final_g: final mass 13.95 g "
        r"above the initial mass 13.91 g",
    ) as exc:
        convert_samples(p)
    assert (exc.value.row, exc.value.column) == (5, "m_final_g")


def test_evaporated_water_above_initial_water(tmp_path):
    # initial water 0.05·12.60/1.3596 = 0.4634 g; losing 0.53 g is impossible
    p = write(
        tmp_path,
        SAMPLES.replace("A-3,A,18,12.60,0.05,13.23,12.77", "A-3,A,18,12.60,0.05,13.23,12.70"),
    )
    with pytest.raises(
        DataError,
        match=r"row 4, column m_final_g: evaporated water 0.53 g "
        r".* above the initial water 0.4634 g",
    ) as exc:
        convert_samples(p)
    assert (exc.value.row, exc.value.column) == (4, "m_final_g")
    assert "solubility 0.3596 at 20 °C" in str(exc.value)


def test_initial_mass_below_grains(tmp_path):
    p = write(tmp_path, SAMPLES.replace("A-2,A,2,12.40,0.05,13.02,", "A-2,A,2,12.40,0.05,12.30,"))
    with pytest.raises(DataError, match=r"row 3, column m_initial_g: initial mass 12.3 g below"):
        convert_samples(p)


def test_rounding_excess_is_clipped_with_a_note(tmp_path, no_warnings):
    # A-3 loses 0.47 g vs 0.4634 g of water: 0.0066 g over, within 1.5 × 0.01 g
    p = write(
        tmp_path,
        SAMPLES.replace("A-3,A,18,12.60,0.05,13.23,12.77", "A-3,A,18,12.60,0.05,13.23,12.76"),
    )
    conv = convert_samples(p)
    assert conv.I_c[2] == 1.0 and conv.ic.I_c[1] == 1.0
    assert len(conv.notes) == 1 and "row 4" in conv.notes[0] and "set to 1" in conv.notes[0]
    with pytest.raises(DataError, match="evaporated water"):  # a finer balance: no tolerance
        convert_samples(p, mass_resolution_g=0.001)


def test_missing_temperature_warns_and_defaults_to_20C(tmp_path):
    text = "\n".join(line.rsplit(",", 1)[0] for line in SAMPLES.splitlines()) + "\n"
    p = write(tmp_path, text)
    with pytest.warns(DataWarning, match=r"no column T_C: NaCl solubility taken at 20 °C"):
        conv = convert_samples(p)
    assert conv.T_C.tolist() == [20.0] * 5
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        assert convert_samples(p, T_C=40.0).T_C.tolist() == [40.0] * 5


def test_tare_in_initial_mass_warns(tmp_path):
    p = write(
        tmp_path,
        SAMPLES.replace("A-1,A,2,12.50,0.05,13.13,12.90", "A-1,A,2,12.50,0.05,23.13,22.90"),
    )
    with pytest.warns(DataWarning, match=r"row 2: m_initial_g − m_grains_g disagrees"):
        convert_samples(p)


def test_identical_replicates_warn(tmp_path):
    p = write(
        tmp_path,
        SAMPLES.replace(
            "A-2,A,2,12.40,0.05,13.02,12.81,2.50", "A-2,A,2,12.50,0.05,13.13,12.90,2.00"
        ),
    )
    with pytest.warns(DataWarning, match="identical I_c in the replicate group"):
        convert_samples(p)


def test_bad_options(tmp_path):
    from cembond_jax import UserError

    p = write(tmp_path, SAMPLES)
    with pytest.raises(UserError, match="strength rows"):
        convert_samples(p, strength_rows="median")
    with pytest.raises(UserError, match="T_C"):
        convert_samples(p, T_C=150.0)
