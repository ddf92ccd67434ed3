"""Property-based fuzzing (hypothesis) of the CSV readers and the config loader (issue 14).

The contract: whatever the bytes, a reader returns a table or raises a ``UserError``, and
``cembond data check`` exits 0 or 2 with at most one ``error:`` line, never a traceback.
"""

from __future__ import annotations

import string
import tempfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from cembond_jax import UserError  # noqa: E402
from cembond_jax.calibration._calibrate import check_config, load_config, run_config  # noqa: E402
from cembond_jax.cli import main  # noqa: E402
from cembond_jax.data import read_ic, read_samples, read_strength  # noqa: E402

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

COLUMNS = ["t_h", "I_c", "I_c_sd", "n", "series", "sigma_kPa", "sigma_ratio", "sigma_sd",
           "sample_id", "m_grains_g", "w_L", "w_L_pct", "m_initial_g", "m_final_g", "F_N",
           "diameter_mm", "T_C", "sigma_MPa", "t_min", "", "Series", "x"]
CELL = st.one_of(
    st.sampled_from(["", "nan", "inf", "-inf", "1e300", "1e-300", "-0", "0", "1", "0.5",
                     "1,5", "1e20", "abc", '"q"', "A", "a", " 3 ", "9" * 400, "1e999"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**30, 10**30).map(str),
    st.text(alphabet=string.printable + "é°µ\x00", max_size=12),
)


SCHEMAS = {
    "ic": (["t_h", "I_c"], ["I_c_sd", "n", "series"]),
    "strength": (["I_c", "sigma_kPa"], ["sigma_sd", "t_h", "n", "series", "sigma_ratio"]),
    "samples": (["sample_id", "series", "t_h", "m_grains_g", "w_L", "m_initial_g",
                 "m_final_g", "F_N", "diameter_mm"], ["T_C", "w_L_pct"]),
}
GOOD = st.one_of(st.floats(0, 1).map(lambda x: f"{x:.3g}"), st.integers(1, 30).map(str),
                 st.sampled_from(["A", "B", "a", "s1", "s2"]))


@st.composite
def csv_text(draw):
    """Mostly well-formed tables of one format, with a few cells, columns or rows wrong:
    enough of them get past the header and the cell counts to reach every check."""
    required, optional = SCHEMAS[draw(st.sampled_from(sorted(SCHEMAS)))]
    header = required + draw(st.lists(st.sampled_from(optional), unique=True, max_size=3))
    if draw(st.integers(0, 9)) == 0:  # now and then a wrong, missing or repeated column
        header = draw(st.permutations(header + [draw(st.sampled_from(COLUMNS))]))[1:]
    header = draw(st.permutations(header))
    width = len(header)
    cell = st.one_of(GOOD, GOOD, GOOD, CELL)
    rows = draw(st.lists(st.lists(cell, min_size=width, max_size=width), min_size=1,
                         max_size=6))
    if rows and draw(st.integers(0, 9)) == 0:
        rows[-1] = rows[-1][:-1]  # a short row
    lines = [",".join(header)] + [",".join(r) for r in rows]
    junk = draw(st.sampled_from(["", "# comment\n", "\n\n", "\ufeff", ";;\n"]))
    return junk + "\n".join(lines) + draw(st.sampled_from(["", "\n", "\r\n"]))


_DIR = tempfile.TemporaryDirectory(prefix="cembond-fuzz-")  # removed at interpreter exit


def _file(text: str | bytes, name: str = "f.csv") -> Path:
    p = Path(_DIR.name) / name
    p.write_bytes(text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text)
    return p


@FUZZ
@given(text=st.one_of(csv_text(), st.binary(max_size=200).map(lambda b: b)))
def test_readers_return_or_raise_user_errors(text):
    import warnings

    p = _file(text)
    for reader in (read_ic, read_strength, read_samples):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                reader(p)
            except UserError:
                pass


@FUZZ
@given(text=csv_text())
def test_data_check_exits_0_or_2_in_one_line(text):
    import contextlib
    import io

    p = _file(text)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["data", "check", str(p)])
    assert rc in (0, 2)
    errors = [ln for ln in err.getvalue().splitlines() if not ln.startswith("warning: ")]
    if rc == 2:
        assert len(errors) == 1 and errors[0].startswith("error: "), err.getvalue()
    else:
        assert errors == [], err.getvalue()


KEYS = ["chains", "warmup", "draws", "seed", "target_accept", "max_tree_depth", "dense_mass",
        "chain_method", "init_candidates", "init_steps", "n_nodes", "smoothing", "solver",
        "rtol", "atol", "sample_ic_sd", "ic_sd_floor", "sample_ic", "R_mm", "T_C", "RH",
        "d_min_mm", "d_max_mm", "z", "phi", "friction_deg", "gamma", "theta_deg", "bogus"]
VALUE = st.one_of(st.integers(-10**20, 10**20), st.floats(allow_nan=True),
                  st.booleans(), st.text(max_size=8),
                  st.sampled_from(["exact", "diffrax", "auto", "parallel", "all", "none"]),
                  st.lists(st.integers(), max_size=2), st.none())


@FUZZ
@given(cfg=st.dictionaries(
    st.sampled_from(["sampler", "model", "campaign", "priors", "other"]),
    st.one_of(st.dictionaries(st.sampled_from(KEYS), VALUE, max_size=5), VALUE),
    max_size=4))
def test_config_values_give_a_config_or_a_user_error(cfg):
    try:
        check_config(cfg)
        run_config(cfg, chains=None)
    except UserError:
        pass


@FUZZ
@given(text=st.text(max_size=120))
def test_config_files_give_a_config_or_a_user_error(text):
    p = _file(text, "c.toml")
    try:
        load_config(p)
    except UserError:
        pass
