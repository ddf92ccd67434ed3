"""Campaign folders (campaign.toml) and the bundled synthetic reference campaign."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest

from cembond_jax._errors import DataWarning
from cembond_jax.data import (
    Campaign,
    DataError,
    load_reference,
    read_campaign,
    read_samples,
    reference_campaign_path,
)
from cembond_jax.data import _make_reference as gen

SAMPLES = """\
sample_id,series,t_h,m_grains_g,w_L,m_initial_g,m_final_g,F_N,diameter_mm
A-1,A,1,12.50,0.05,13.13,13.00,0.50,25
A-2,A,1,12.48,0.05,13.10,12.98,0.45,25
A-3,A,6,12.50,0.05,13.13,12.80,0.52,25
A-4,A,18,12.52,0.05,13.15,12.70,15.2,25
A-5,A,18,12.51,0.05,13.14,12.69,17.9,25
"""

TOML = """\
name = "tiny"
material = "glass beads"
d_min_mm = 0.4
d_max_mm = 0.8
R_mm = 12.5
T_C = 25.0
RH_pct = 43
w_L = 0.05

[files]
samples = "samples.csv"

[series.A]
material = "glass beads"
w_L = 0.05
"""


def make(tmp_path, toml=TOML, samples=SAMPLES):
    d = tmp_path / "camp"
    d.mkdir(exist_ok=True)
    (d / "campaign.toml").write_text(toml, encoding="utf-8")
    (d / "samples.csv").write_text(samples, encoding="utf-8")
    return d


@pytest.fixture
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        yield


def test_campaign_from_samples(tmp_path, no_warnings):
    c = read_campaign(make(tmp_path))
    assert isinstance(c, Campaign) and c.path == tmp_path / "camp"
    assert c.metadata["RH"] == pytest.approx(0.43) and "RH_pct" not in c.metadata
    assert c.metadata["R_mm"] == 12.5 and c.metadata["series"]["A"]["w_L"] == 0.05
    assert c.metadata["files"]["samples"] == tmp_path / "camp" / "samples.csv"
    assert len(c.ic) == 3 and len(c.strength) == 5 and len(c.samples) == 5
    # the campaign's T_C is the solubility temperature of rows without T_C
    s25 = 0.2628 + 62.75e-6 * 25 + 1.084e-6 * 625
    water = 0.05 * 12.50 / (1 + s25 / (1 - s25))
    assert c.ic.I_c[0] == pytest.approx(
        ((13.13 - 13.00) / water + 0.12 / (0.05 * 12.48 / (1 + s25 / (1 - s25)))) / 2
    )
    # the toml file itself works too
    assert len(read_campaign(tmp_path / "camp" / "campaign.toml").ic) == 3


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            ("R_mm = 12.5", "R_mm = -1"),
            r"campaign.toml: key R_mm must be a radius in \(0, 10000\] mm, got -1",
        ),
        (("R_mm = 12.5", "radius = 12.5"), r"unknown key 'radius'"),
        (("RH_pct = 43", "RH = 43"), r"key RH must be a fraction in \[0, 1\] \(0.43 for 43 %\)"),
        (
            ('samples = "samples.csv"', 'samples = "nope.csv"'),
            r"\[files\] samples = 'nope.csv': no such file",
        ),
        (('samples = "samples.csv"', 'ic_time = "samples.csv"'), r"must name samples, or both"),
        (("d_min_mm = 0.4", "d_min_mm = 0.9"), r"d_min_mm = 0.9 must be below d_max_mm = 0.8"),
        (("w_L = 0.05\n\n[files]", "w_L = 5\n\n[files]"), r"key w_L must be a fraction"),
        (('name = "tiny"', "name = tiny"), r"invalid TOML"),
        (
            ('material = "glass beads"\nw_L', 'colour = "red"\nw_L'),
            r"\[series.A\] unknown key 'colour'",
        ),
    ],
)
def test_campaign_toml_errors(tmp_path, edit, match):
    old, new = edit
    assert old in TOML
    d = make(tmp_path, TOML.replace(old, new, 1))
    with pytest.raises(DataError, match=match):
        read_campaign(d)


def test_campaign_undeclared_series(tmp_path):
    d = make(tmp_path, samples=SAMPLES.replace("A-5,A,", "A-5,B,"))
    with pytest.raises(
        DataError,
        match=r"samples.csv: row 6, column series: series 'B' is not "
        r"declared in campaign.toml",
    ) as exc:
        read_campaign(d)
    assert (exc.value.row, exc.value.column) == (6, "series")


def test_campaign_errors_in_files_name_the_file(tmp_path):
    d = make(tmp_path, samples=SAMPLES.replace("0.45,25", "abc,25"))
    with pytest.raises(DataError, match=r"samples.csv: row 3, column F_N: 'abc' is not a number"):
        read_campaign(d)


def test_folder_without_toml(tmp_path):
    with pytest.raises(DataError, match="needs a campaign.toml"):
        read_campaign(tmp_path)


# ------------------------------------------------------------------ the reference campaign


def test_reference_loads_clean(no_warnings):
    ref = load_reference()
    md = ref.metadata
    assert md["synthetic"] is True and md["R_mm"] == 12.5 and md["T_C"] == 20.0
    assert md["RH"] == 0.43 and md["w_L"] == [0.03, 0.05, 0.07]
    series = list(dict.fromkeys(ref.ic.series.tolist()))
    assert series == ["glass-w3", "glass-w5", "glass-w7", "sand-w3", "sand-w5", "sand-w7"]
    assert len(ref.samples) == 390 and len(ref.ic) == 78 and len(ref.strength) == 390
    assert ref.ic.n.tolist() == [5] * 78 and ref.strength.n.tolist() == [1] * 390
    assert ref.strength.unit == "kPa" and np.isfinite(ref.strength.t_h).all()
    assert set(ref.ic.t_h.tolist()) == set(gen.TIMES_H)


def test_reference_reproduces_the_papers_text():
    ref = load_reference()
    g = ref.metadata["generator"]
    assert 0.86 < g["I_T"] < 0.92  # onset near I_c ≈ 0.9
    ratio = ref.strength.sigma / g["sigma_L_kPa"]
    early, late = ref.strength.t_h <= 1.0, ref.strength.t_h == 18.0
    assert abs(np.mean(ratio[early]) - 1.0) < 0.05  # capillary plateau
    assert 30 < np.mean(ratio[late]) < 40  # "as high as 35 times" by 18 h
    # replicate scatter of the strength on the plateau: 10–20 %
    assert 0.10 < np.std(np.log(ratio[early])) < 0.20
    # a real front: the axis is reached well after t_T in every series
    for s in g["series"].values():
        assert s["t_axis_h"] - s["t_T_h"] > 1.0 and s["t_T_h"] > 2.0
    # masses to 0.01 g in the raw records
    m = ref.samples.m_final_g
    np.testing.assert_allclose(m, np.round(m, 2), atol=1e-9)


def test_reference_files_are_marked_synthetic_and_small():
    d = reference_campaign_path()
    total = 0
    for name in gen.FILES:
        text = (d / name).read_text(encoding="utf-8")
        first = text.splitlines()[0]
        assert "SYNTHETIC" in first and "paper's figures carry no data" in first, name
        total += (d / name).stat().st_size
    assert total < 100_000


def test_reference_regenerates_byte_for_byte_and_passes_check(tmp_path, capsys):
    from cembond_jax.cli import main

    out = tmp_path / "ref"
    assert gen.main(["--out", str(out), "--seed", str(gen.SEED)]) == 0
    ref = reference_campaign_path()
    for name in gen.FILES:
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    capsys.readouterr()
    assert main(["data", "check", str(out)]) == 0
    o = capsys.readouterr()
    assert "SYNTHETIC" in o.out and o.out.rstrip().endswith(f"ok: {out} is valid")
    assert "warning" not in o.err
    # the converted tables are what the converter makes of samples.csv
    assert len(read_samples(out / "samples.csv")) == 390


def test_generator_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert gen.main(["--out", str(tmp_path)]) == 2
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_reference_copy_is_a_campaign(tmp_path, no_warnings):
    d = tmp_path / "copy"
    shutil.copytree(reference_campaign_path(), d)
    assert len(read_campaign(d).ic) == 78


def test_campaign_without_temperature_warns(tmp_path):
    d = make(tmp_path, TOML.replace("T_C = 25.0\n", ""))
    with pytest.warns(DataWarning, match="no column T_C: NaCl solubility taken at 20 °C"):
        c = read_campaign(d)
    assert c.samples is not None and len(c.ic) == 3


def test_campaign_with_tables_only(tmp_path, no_warnings):
    d = tmp_path / "tables"
    d.mkdir()
    (d / "campaign.toml").write_text(
        'R_mm = 12.5\n[files]\nic_time = "ic.csv"\nstrength = "s.csv"\n'
    )
    (d / "ic.csv").write_text("t_h,I_c\n1,0.2\n4,0.6\n8,0.9\n18,0.99\n")
    (d / "s.csv").write_text("I_c,sigma_ratio\n0.2,1\n0.6,1\n0.9,3\n0.99,30\n")
    c = read_campaign(d)
    assert c.samples is None and c.strength.unit == "ratio" and c.metadata["notes"] == []


def test_reference_on_a_finer_balance_keeps_the_draws():
    """The variant of inference/reference_recovery.py: the same samples, masses recorded on a
    0.0001 g balance; the coarse records are the fine ones rounded again."""
    coarse, truth_c = gen.draw_samples()
    fine, truth_f = gen.draw_samples(mass_resolution_g=1e-4)
    np.testing.assert_array_equal(truth_c["clock"], truth_f["clock"])
    for col in ("m_grains_g", "m_initial_g", "m_final_g"):
        f, c = getattr(fine, col), getattr(coarse, col)
        assert np.abs(f - c).max() <= 0.005 + 1e-9, col
        assert np.abs(f - np.round(f, 4)).max() < 1e-9 and np.abs(f - np.round(f, 2)).max() > 1e-3
    texts = gen.render(mass_resolution_g=1e-4)
    assert "mass_resolution_g = 0.0001" in texts["campaign.toml"]
    assert "0.0001 g balance" in texts["samples.csv"].splitlines()[1]



@pytest.mark.filterwarnings("ignore:.*identical I_c")  # 2 replicates that rounded alike
def test_reference_with_more_replicates_has_the_same_design():
    """The campaign of ``bench_mainjob.py --scale``: R samples in each (series, time) cell
    of the bundled design; R = 5 is the bundled campaign, byte for byte."""
    from collections import Counter

    big, truth = gen.draw_samples(replicates=7)
    bundled, _ = gen.draw_samples()
    cells = Counter(zip(big.series, big.t_h, strict=True))
    assert set(cells) == set(zip(bundled.series, bundled.t_h, strict=True))
    assert set(cells.values()) == {7} and len(truth["I_c"]) == len(big)
    assert len(set(big.sample_id)) == len(big)
    assert gen.render(replicates=5) == gen.render()
    texts = gen.render(replicates=2)
    assert "replicates=2" in texts["campaign.toml"]
    assert "2 replicates per time" in texts["README.md"]
    assert "from the 2\nreplicates at 18 h" in texts["README.md"]
    with pytest.raises(ValueError, match="replicates"):
        gen.draw_samples(replicates=1)


def test_reference_with_a_gaussian_rounding_keeps_the_draws_and_the_variance():
    """The diagnostic variant ``rounding="gaussian"``: every record but the final weighing is
    the bundled one; the loss's error against the true loss has the rounding's variance δ²/6
    and none of its discreteness."""
    coarse, truth = gen.draw_samples()
    gauss, _ = gen.draw_samples(rounding="gaussian")
    for col in ("m_grains_g", "m_initial_g", "F_N", "w_L", "t_h"):
        np.testing.assert_array_equal(getattr(gauss, col), getattr(coarse, col), err_msg=col)
    # the true loss: I_c times the true initial water (not recorded; from the exact records of
    # the fine variant, whose m_grains and w_L are the bundled draws to 1e-4 g)
    fine, _ = gen.draw_samples(mass_resolution_g=1e-4)
    water = fine.w_L * fine.m_grains_g / (1 + gen.nacl_solubility(gen.T_C))
    err = (gauss.m_initial_g - gauss.m_final_g) - truth["I_c"] * water
    n = len(err)
    expected = 0.01 / np.sqrt(6) * np.random.default_rng([gen.SEED, 1]).standard_normal(n)
    np.testing.assert_allclose(err, expected, rtol=0, atol=1e-4)  # water from w_L to 1e-5
    coarse_err = (coarse.m_initial_g - coarse.m_final_g) - truth["I_c"] * water
    assert np.abs(coarse_err - expected).max() > 1e-3  # the bundled records are another thing
    with pytest.raises(ValueError, match="rounding"):
        gen.draw_samples(rounding="floor")
    texts = gen.render(rounding="gaussian")
    assert "Diagnostic variant" in texts["samples.csv"].splitlines()[2]
    assert "variant = " in texts["campaign.toml"] and "A variant" in texts["README.md"]
    assert "variant" not in gen.render()["campaign.toml"]

def test_masses_are_written_with_the_balances_decimals(tmp_path):
    """``write_samples(mass_resolution_g=)``: the mass columns show every multiple of the
    resolution exactly (its shortest decimal form), ``decimals`` wins where both are given."""
    from cembond_jax.data import read_samples, write_samples
    from cembond_jax.data._read import resolution_decimals

    assert [resolution_decimals(r) for r in (1.0, 0.01, 1e-4, 0.005, 0.25)] == [0, 2, 4, 3, 2]
    table, _ = gen.draw_samples()
    path = tmp_path / "samples.csv"
    write_samples(table, path, mass_resolution_g=0.001, decimals={"m_final_g": 2})
    row = path.read_text().splitlines()[1].split(",")
    header = path.read_text().splitlines()[0].split(",")
    cells = dict(zip(header, row, strict=True))
    assert len(cells["m_initial_g"].split(".")[1]) == 3
    assert len(cells["m_final_g"].split(".")[1]) == 2
    back = read_samples(path)
    np.testing.assert_allclose(back.m_initial_g, table.m_initial_g, atol=5e-4)
