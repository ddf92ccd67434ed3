"""Readers of ic_time.csv / strength.csv / samples.csv: one test per error class, each
checking that the message names the right file, row and column (rows = file line numbers)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from cembond_jax import UserError
from cembond_jax._errors import DataWarning
from cembond_jax.data import (
    DataError,
    read_ic,
    read_samples,
    read_strength,
    sniff_kind,
    write_ic,
    write_strength,
)

IC_OK = """\
# kinetics of series A, two comment lines
# t in hours
t_h,I_c,I_c_sd,n,series
0.5,0.10,0.01,5,A
2,0.45,0.02,5,A
6,0.85,0.02,5,A
18,0.99,0.005,5,A
"""

STRENGTH_OK = """\
I_c,sigma_kPa,sigma_sd,t_h,n,series
0.30,1.0,0.1,1,5,A
0.85,1.1,0.2,6,5,A
0.95,12.0,2.0,10,5,A
0.99,33.0,5.0,18,5,A
"""

SAMPLES_HEADER = "sample_id,series,t_h,m_grains_g,w_L,m_initial_g,m_final_g,F_N,diameter_mm"
SAMPLES_OK = (
    SAMPLES_HEADER
    + """
A-1,A,1,12.50,0.05,13.13,13.00,0.50,25
A-2,A,1,12.48,0.05,13.10,12.98,0.45,25
A-3,A,18,12.52,0.05,13.15,12.70,15.2,25
A-4,A,18,12.51,0.05,13.14,12.69,17.9,25
"""
)


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def replace_line(text: str, lineno: int, new: str) -> str:
    lines = text.splitlines()
    lines[lineno - 1] = new
    return "\n".join(lines) + "\n"


def raises_at(fn, path, row, column, match):
    """Assert a DataError naming ``path``, ``row`` and ``column`` (in text and attributes)."""
    with pytest.raises(DataError, match=match) as exc:
        fn(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: "), msg
    where = f"row {row}" + (f", column {column}" if column else "")
    assert where in msg, msg
    assert (exc.value.row, exc.value.column) == (row, column), msg
    assert "\n" not in msg
    return msg


@pytest.fixture
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        yield


# ------------------------------------------------------------------ valid files


def test_valid_ic(tmp_path, no_warnings):
    t = read_ic(write(tmp_path, "ic_time.csv", IC_OK))
    np.testing.assert_array_equal(t.t_h, [0.5, 2, 6, 18])
    np.testing.assert_array_equal(t.I_c, [0.10, 0.45, 0.85, 0.99])
    assert t.n.dtype.kind == "i" and t.n.tolist() == [5] * 4
    assert t.series.tolist() == ["A"] * 4 and len(t) == 4
    assert t.source.endswith("ic_time.csv")


def test_optional_columns_default(tmp_path, no_warnings):
    t = read_ic(write(tmp_path, "ic.csv", "t_h,I_c\n1,0.2\n2,0.4\n3,0.5\n4,0.7\n"))
    assert np.isnan(t.I_c_sd).all() and t.n.tolist() == [1] * 4
    assert t.series.tolist() == ["all"] * 4
    # an empty optional cell means unknown
    t = read_ic(write(tmp_path, "ic2.csv", "t_h,I_c,I_c_sd,n\n1,0.2,,\n2,0.4,0.01,3\n"))
    assert np.isnan(t.I_c_sd[0]) and t.n.tolist() == [1, 3]


def test_valid_strength_ratio_and_kpa(tmp_path, no_warnings):
    s = read_strength(write(tmp_path, "strength.csv", STRENGTH_OK))
    assert s.unit == "kPa" and s.sigma.tolist() == [1.0, 1.1, 12.0, 33.0]
    assert s.t_h.tolist() == [1, 6, 10, 18]
    r = read_strength(write(tmp_path, "s2.csv", "I_c,sigma_ratio\n0.5,1\n0.9,1.2\n0.95,8\n1,30\n"))
    assert r.unit == "ratio" and np.isnan(r.t_h).all() and np.isnan(r.sigma_sd).all()


def test_valid_samples_and_pct(tmp_path, no_warnings):
    s = read_samples(write(tmp_path, "samples.csv", SAMPLES_OK))
    assert s.sample_id.tolist() == ["A-1", "A-2", "A-3", "A-4"]
    assert s.line.tolist() == [2, 3, 4, 5] and np.isnan(s.T_C).all()
    pct = SAMPLES_OK.replace(",w_L,", ",w_L_pct,").replace(",0.05,", ",5,")
    s2 = read_samples(write(tmp_path, "pct.csv", pct))
    np.testing.assert_allclose(s2.w_L, 0.05)


def test_write_read_round_trip(tmp_path, no_warnings):
    t = read_ic(write(tmp_path, "ic_time.csv", IC_OK))
    write_ic(t, tmp_path / "out" / "ic.csv", header=["a comment"])
    t2 = read_ic(tmp_path / "out" / "ic.csv")
    for f in ("t_h", "I_c", "I_c_sd", "n"):
        np.testing.assert_array_equal(getattr(t, f), getattr(t2, f))
    s = read_strength(write(tmp_path, "strength.csv", STRENGTH_OK))
    write_strength(s, tmp_path / "out" / "s.csv")
    assert read_strength(tmp_path / "out" / "s.csv").sigma.tolist() == s.sigma.tolist()


def test_sniff_kind(tmp_path):
    assert sniff_kind(write(tmp_path, "a.csv", IC_OK)) == "ic_time"
    assert sniff_kind(write(tmp_path, "b.csv", STRENGTH_OK)) == "strength"
    assert sniff_kind(write(tmp_path, "c.csv", SAMPLES_OK)) == "samples"


def test_bom_and_trailing_empty_columns(tmp_path, no_warnings):
    text = "\ufefft_h,I_c,,\n1,0.2,,\n2,0.4,,\n"
    assert read_ic(write(tmp_path, "ic.csv", text)).I_c.tolist() == [0.2, 0.4]


# ------------------------------------------------------------------ error classes


def test_missing_column(tmp_path):
    p = write(tmp_path, "ic_time.csv", IC_OK.replace("t_h,I_c,I_c_sd", "t_h,I_c_sd"))
    p.write_text(
        p.read_text()
        .replace(",0.10,", ",")
        .replace(",0.45,", ",")
        .replace(",0.85,", ",")
        .replace(",0.99,", ",")
    )
    raises_at(read_ic, p, 3, "I_c", "missing column")


def test_missing_sigma_column(tmp_path):
    p = write(tmp_path, "strength.csv", "I_c,t_h\n0.5,1\n")
    raises_at(read_strength, p, 1, None, "give one of sigma_ratio, sigma_kPa")


def test_unknown_column(tmp_path):
    p = write(tmp_path, "ic_time.csv", IC_OK.replace("I_c_sd", "Ic_sd"))
    msg = raises_at(read_ic, p, 3, "Ic_sd", "unknown column")
    assert "did you mean I_c_sd?" in msg


def test_unknown_unit(tmp_path):
    p = write(tmp_path, "strength.csv", STRENGTH_OK.replace("sigma_kPa", "sigma_MPa"))
    msg = raises_at(read_strength, p, 1, "sigma_MPa", "unknown unit 'MPa'")
    assert "sigma_kPa" in msg
    p = write(tmp_path, "ic_time.csv", IC_OK.replace("t_h,", "t_min,"))
    raises_at(read_ic, p, 3, "t_min", "unknown unit 'min' .use t_h.")
    p = write(tmp_path, "samples.csv", SAMPLES_OK.replace("F_N", "F_kN"))
    raises_at(read_samples, p, 1, "F_kN", "unknown unit 'kN'")


def test_both_sigma_columns(tmp_path):
    p = write(tmp_path, "strength.csv", "I_c,sigma_kPa,sigma_ratio\n0.5,1,1\n")
    raises_at(read_strength, p, 1, "sigma_ratio", "only one of")


def test_duplicate_column(tmp_path):
    p = write(tmp_path, "ic_time.csv", "t_h,I_c,I_c\n1,0.1,0.1\n")
    raises_at(read_ic, p, 1, "I_c", "appears twice")


def test_non_numeric_cell(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 5, "2,abc,0.02,5,A"))
    raises_at(read_ic, p, 5, "I_c", "'abc' is not a number")


def test_decimal_comma_hint(tmp_path):
    p = write(tmp_path, "ic_time.csv", 't_h,I_c\n1,"0,5"\n')
    raises_at(read_ic, p, 2, "I_c", "decimal comma")


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-Infinity", "1e999"])
def test_nan_inf(tmp_path, bad):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 6, f"6,{bad},0.02,5,A"))
    raises_at(read_ic, p, 6, "I_c", "not finite")


def test_empty_required_cell(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 4, ",0.10,0.01,5,A"))
    raises_at(read_ic, p, 4, "t_h", "empty cell")


def test_negative_time(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 4, "-0.5,0.10,0.01,5,A"))
    raises_at(read_ic, p, 4, "t_h", r"value -0.5 is negative \(a time\)")


@pytest.mark.parametrize(
    ("column", "old", "new"),
    [
        ("m_grains_g", "A-2,A,1,12.48,", "A-2,A,1,-12.48,"),
        ("m_initial_g", "0.05,13.10,", "0.05,-13.10,"),
        ("m_final_g", "13.10,12.98,", "13.10,-12.98,"),
        ("F_N", "12.98,0.45,", "12.98,-0.45,"),
        ("diameter_mm", "0.45,25\n", "0.45,-25\n"),
        ("t_h", "A-2,A,1,", "A-2,A,-1,"),
    ],
)
def test_negative_masses_loads_diameters(tmp_path, column, old, new):
    assert old in SAMPLES_OK
    p = write(tmp_path, "samples.csv", SAMPLES_OK.replace(old, new))
    raises_at(read_samples, p, 3, column, "value -")


def test_zero_load(tmp_path):
    p = write(tmp_path, "samples.csv", SAMPLES_OK.replace("12.98,0.45,", "12.98,0,"))
    raises_at(read_samples, p, 3, "F_N", r"value 0 must be > 0 \(a failure load\)")


@pytest.mark.parametrize("value", ["1.3", "-0.1"])
def test_ic_outside_unit_interval(tmp_path, value):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 4, f"0.5,{value},0.01,5,A"))
    raises_at(read_ic, p, 4, "I_c", rf"value {value} outside \[0, 1\]")
    p = write(tmp_path, "strength.csv", replace_line(STRENGTH_OK, 3, f"{value},1.1,0.2,6,5,A"))
    raises_at(read_strength, p, 3, "I_c", r"outside \[0, 1\]")


def test_liquid_content_as_percent_in_w_L(tmp_path):
    p = write(
        tmp_path, "samples.csv", SAMPLES_OK.replace("A-3,A,18,12.52,0.05", "A-3,A,18,12.52,5")
    )
    raises_at(read_samples, p, 4, "w_L", r"value 5 outside \(0, 1\).*0.05 for 5 %")


def test_bad_count(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 5, "2,0.45,0.02,2.5,A"))
    raises_at(read_ic, p, 5, "n", "not a whole number")
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 5, "2,0.45,0.02,0,A"))
    raises_at(read_ic, p, 5, "n", "must be >= 1")


def test_negative_sd(tmp_path):
    p = write(tmp_path, "strength.csv", replace_line(STRENGTH_OK, 4, "0.95,12.0,-2.0,10,5,A"))
    raises_at(read_strength, p, 4, "sigma_sd", "is negative")


def test_duplicate_sample_id(tmp_path):
    p = write(tmp_path, "samples.csv", SAMPLES_OK.replace("A-4,", "A-2,"))
    msg = raises_at(read_samples, p, 5, "sample_id", "duplicate id 'A-2'")
    assert "first at row 3" in msg


def test_empty_file(tmp_path):
    for text in ("", "# only a comment\n\n"):
        p = write(tmp_path, "ic_time.csv", text)
        with pytest.raises(DataError, match=r"ic_time.csv: empty file \(no header row\)"):
            read_ic(p)
    p = write(tmp_path, "strength.csv", "# c\nI_c,sigma_kPa\n")
    raises_at(read_strength, p, 2, None, r"no data rows after the header \(row 2\)")


@pytest.mark.parametrize("sep", [";", "\t"])
def test_wrong_delimiter(tmp_path, sep):
    p = write(tmp_path, "ic_time.csv", IC_OK.replace(",", sep))
    raises_at(read_ic, p, 3, None, "wrong delimiter")


def test_wrong_cell_count(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 6, "6;0.85;0.02;5;A"))
    msg = raises_at(read_ic, p, 6, None, "1 cells, but the header")
    assert "wrong delimiter" in msg


def test_several_problems_are_listed_and_counted(tmp_path):
    text = "t_h,I_c\n-1,0.1\n1,2\n2,x\n3,nan\n4,-3\n"
    with pytest.raises(DataError) as exc:
        read_ic(write(tmp_path, "ic.csv", text))
    msg = str(exc.value)
    assert "row 2, column t_h" in msg and "row 3, column I_c" in msg and "row 4, column I_c" in msg
    assert msg.endswith("(and 2 more problems)") and exc.value.row == 2


def test_no_such_file_and_folder(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        read_ic(tmp_path / "nope.csv")
    with pytest.raises(UserError, match="is a folder"):
        read_ic(tmp_path)


def test_not_text(tmp_path):
    p = tmp_path / "ic.csv"
    p.write_bytes(b"PK\x03\x04\xff\xfe\x00binary")
    with pytest.raises(DataError, match="not UTF-8 text"):
        read_ic(p)


# ------------------------------------------------------------------ warnings


def test_warning_single_time_point(tmp_path):
    p = write(tmp_path, "ic_time.csv", "t_h,I_c,series\n6,0.8,A\n1,0.2,B\n3,0.5,B\n")
    with pytest.warns(DataWarning, match=r"series 'A' has a single t_h value \(6, row 2\)"):
        t = read_ic(p)
    assert len(t) == 3


def test_warning_strength_falling(tmp_path):
    text = "I_c,sigma_ratio\n0.90,30\n0.93,20\n0.96,10\n0.99,2\n"
    with pytest.warns(DataWarning, match="strength falls as I_c rises"):
        read_strength(write(tmp_path, "strength.csv", text))


def test_warning_ic_falling_with_time(tmp_path):
    text = "t_h,I_c\n1,0.9\n2,0.7\n3,0.5\n4,0.2\n"
    with pytest.warns(DataWarning, match="I_c falls as t_h rises"):
        read_ic(write(tmp_path, "ic_time.csv", text))


def test_warning_sd_zero(tmp_path):
    p = write(tmp_path, "ic_time.csv", replace_line(IC_OK, 5, "2,0.45,0,5,A"))
    with pytest.warns(DataWarning, match=r"ic_time.csv: row 5, column I_c_sd: sd of 0"):
        read_ic(p)
