"""report.html of a calibration folder, ``cembond report``, and the report in a browser.

One tiny CLI calibration (SYNTHETIC reference campaign, conftest ``calibration_run``) serves
every test here.
"""

import json
import re
import shutil

import numpy as np
import pytest
from _browser import find_browser, open_page
from _markdown import python_blocks, run_block

from cembond_jax.cli import main
from cembond_jax.report import misfit_rows, provenance, sampler_verdicts
from cembond_jax.report._checks import outside_share

SECTIONS = ("data", "priors", "parameters", "sampler", "fit", "misfit", "bands", "provenance")
FIGURES = ("fig-priors", "fig-trace", "fig-pair", "fig-fit_Ic", "fig-fit_sigma", "fig-bands",
           "fig-fit_residuals", "fig-prior_predictive")


@pytest.fixture(scope="module")
def report(calibration_run):
    return (calibration_run / "report.html").read_text()


def test_calibrate_writes_a_self_contained_report(calibration_run, report):
    size = (calibration_run / "report.html").stat().st_size
    assert size < 4e6
    for s in SECTIONS:
        assert f'<section id="{s}">' in report
    for f in FIGURES:
        img = rf'<figure id="{f}"><img src="data:image/png;base64,[A-Za-z0-9+/=]{{1000,}}"'
        assert re.search(img, report), f
    # nothing is fetched: no src/href other than data: URIs and in-page anchors
    refs = re.findall(r'(?:src|href)="([^"]*)"', report)
    assert refs and all(r.startswith(("data:", "#")) for r in refs)
    assert "<link" not in report and "<script" not in report
    assert 'id="synthetic-banner"' in report  # the reference campaign is synthetic
    assert report.index("synthetic-banner") < report.index('<section id="data">')
    assert "not recorded" not in report.split('<section id="provenance">')[1].split(
        "input file checksums")[0]  # a new run records its provenance


def test_run_json_records_provenance(calibration_run, monkeypatch):
    run = json.loads((calibration_run / "run.json").read_text())
    prov = run["provenance"]
    assert prov["command"].startswith("Python API (process: ")  # made under pytest
    assert set(prov["versions"]) >= {"numpy", "matplotlib", "jinja2"}
    monkeypatch.setattr("sys.argv", ["/venv/bin/cembond", "calibrate", "--out", "my runs/a"])
    assert provenance()["command"] == "cembond calibrate --out 'my runs/a'"


def test_synthetic_label_clears_the_title():
    from cembond_jax.calibration._plots import _grid_axes, _plt, label_synthetic

    plt = _plt()
    fig, ax = _grid_axes(plt, 3)
    for a in ax:
        a.set_title("series")
    fig.suptitle("a long centred title that used to run into the label " * 2)
    fig.set_layout_engine("tight")  # as the figure functions do: laid out when drawn
    label_synthetic(fig, True)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    label = next(t for t in fig.texts if t.get_text().startswith("SYNTHETIC"))
    boxes = [fig._suptitle.get_window_extent(r), *(a.get_tightbbox(r) for a in ax)]
    lab = label.get_window_extent(r)
    assert not any(lab.overlaps(b) for b in boxes)
    assert not boxes[0].overlaps(boxes[1])  # the title clears the panels
    assert fig.bbox.contains(lab.x0, lab.y1 - 1)
    plt.close(fig)


def test_report_rebuilds_an_older_run_folder(calibration_run, tmp_path, capsys):
    old = tmp_path / "old"
    shutil.copytree(calibration_run, old)
    (old / "report.html").unlink()
    (old / "trace.png").unlink()
    run = json.loads((old / "run.json").read_text())
    for key in ("provenance", "priors", "config"):
        run.pop(key)
    (old / "run.json").write_text(json.dumps(run))
    from cembond_jax.calibration._arviz import from_netcdf, to_netcdf

    idata = from_netcdf(calibration_run / "posterior.nc")
    for group in (idata.posterior, idata.sample_stats):
        group.attrs.pop("priors", None)
    idata.posterior.attrs.pop("config", None)
    to_netcdf(idata, old / "posterior.nc")
    assert main(["report", str(old)]) == 0
    text = (old / "report.html").read_text()
    prov = text.split('<section id="provenance">')[1]
    assert prov.count("not recorded") >= 3  # command line, config, Python/platform
    assert "Priors: not recorded" in text
    assert "trace.png: not recorded" in text
    assert 'id="fig-fit_Ic"' in text
    assert f"wrote {old / 'report.html'}" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["empty", "missing", "file", "no_summary"])
def test_report_on_a_folder_that_is_not_a_run(case, calibration_run, tmp_path, capsys):
    target = tmp_path / "x"
    if case == "empty":
        target.mkdir()
    elif case == "file":
        target.write_text("not a folder")
    elif case == "no_summary":
        target.mkdir()
        shutil.copy(calibration_run / "posterior.nc", target)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(["report", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_outside_share_counts_observations_beyond_their_interval():
    # 1001 predictive draws 0..1000 for each observation; observations at 10, 500, 990 and
    # 950 -> outside, inside, outside, inside the central 90 % interval.
    # Ranks 10, 500, 990, 950 of 1001 draws against the cut-offs 50.05 and 950.95.
    pred = np.repeat(np.arange(1001.0)[:, None], 4, axis=1)
    out, expected = outside_share(pred, np.array([10.0, 500.0, 990.0, 950.0]), 0.9)
    np.testing.assert_array_equal(out, [1.0, 0.0, 1.0, 0.0])
    assert expected == pytest.approx(102 / 1002)  # ranks 0..50 and 951..1001 of 0..1001
    # 100 draws: 2 of the 101 equally likely ranks fall outside a "99 %" interval
    assert outside_share(pred[:100], np.zeros(4), 0.99)[1] == pytest.approx(2 / 101)


def test_misfit_rows_of_the_run_flag_a_shifted_observation(calibration_run):
    from cembond_jax.calibration._arviz import from_netcdf

    idata = from_netcdf(calibration_run / "posterior.nc")
    rows = misfit_rows(idata)
    # raw records first: the reference campaign's samples, no replicate-mean table
    assert {r["site"] for r in rows} == {"I_c of strength samples", "strength samples"}
    alls = [r for r in rows if r["series"] == "all"]
    assert all(0.0 <= r["out90"] <= 1.0 and r["out99"] <= r["out90"] for r in alls)
    # the CLI's posterior.nc keeps ranks, not draws: every I_c observation above all of its
    # predictive draws is outside every interval, and flagged
    assert "posterior_predictive" not in idata.groups()
    cd = idata.constant_data
    n = int(cd["rank_Ic_sample_obs"].attrs["n_draws"])
    cd["rank_Ic_sample_obs"][:] = n
    shifted = next(r for r in misfit_rows(idata)
                   if r["site"] == "I_c of strength samples" and r["series"] == "all")
    assert shifted["out90"] == 1.0 and shifted["out99"] == 1.0 and shifted["status"] == "warn"
    # every strength sample at the median of its predictive draws: none outside, noted
    cd["rank_sigma_obs"][:] = int(cd["rank_sigma_obs"].attrs["n_draws"]) // 2
    central = next(r for r in misfit_rows(idata)
                   if r["site"] == "strength samples" and r["series"] == "all")
    assert central["out90"] == 0.0 and central["status"] == "unknown"


def test_sampler_verdicts_follow_the_thresholds():
    good = {"divergences": 0, "transitions": 4000, "max_r_hat": 1.004, "worst_r_hat": "k",
            "min_ess_bulk": 900.0, "min_ess_tail": 800.0, "min_bfmi": 0.9,
            "tree_depth_saturated": 0, "n_modes": 1, "mode_shares": [1.0]}
    assert [v["status"] for v in sampler_verdicts(good)] == ["ok"] * 6
    bad = {**good, "divergences": 3, "max_r_hat": 1.05, "min_ess_tail": 120.0}
    assert [v["status"] for v in sampler_verdicts(bad)][:3] == ["warn"] * 3
    assert {v["status"] for v in sampler_verdicts({})} == {"unknown"}
    one_chain = sampler_verdicts({**good, "max_r_hat": float("nan")})[1]
    assert one_chain["status"] == "unknown" and "one chain" in one_chain["text"]


def test_saturation_is_recounted_from_the_draws():
    """An older run.json's tree-depth count (always 0 before 2026-12-25) is not trusted:
    the report counts the transitions of 2^max - 1 leapfrog steps itself."""
    import types

    import xarray as xr

    from cembond_jax.report._render import _depth_saturated

    steps = np.array([[3, 7, 7, 5], [1, 4, 7, 2]])
    idata = types.SimpleNamespace(sample_stats=xr.Dataset(
        {"n_steps": (("chain", "draw"), steps)}))
    attrs = {"run_config": {"max_tree_depth": 3}, "diagnostics": {"tree_depth_saturated": 0}}
    assert _depth_saturated(idata, attrs) == 3
    assert _depth_saturated(idata, {"run_config": {}}) is None
    assert _depth_saturated(types.SimpleNamespace(sample_stats=None), attrs) is None


def test_report_in_a_browser(calibration_run, tmp_path):
    browser = find_browser()
    if browser is None:
        pytest.skip("no Chromium/Chrome on PATH (.ci/run installs Debian's chromium)")
    # the check itself catches errors: a page with a console error and a broken image
    bad = tmp_path / "bad.html"
    bad.write_text('<title>bad</title><script>console.error("boom")</script>'
                   '<img src="data:image/png;base64,AAAA">')
    res = open_page(browser, bad)
    assert any("boom" in e for e in res["errors"]) and not res["images"][0]["loaded"]

    shot = tmp_path / "report_screenshot.png"  # not into the shared run folder
    res = open_page(browser, calibration_run / "report.html", screenshot=shot)
    assert res["errors"] == []
    assert res["title"].startswith("cembond calibration")
    assert sorted(i["figure"] for i in res["images"]) == sorted(FIGURES)
    assert all(i["loaded"] and i["width"] > 300 for i in res["images"])
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_report_failure_inside_calibrate_only_warns(tmp_path):
    from cembond_jax.report._render import write_report_or_warn

    with pytest.warns(RuntimeWarning, match="report.html not written"):
        assert write_report_or_warn(tmp_path) is None
    assert list(tmp_path.iterdir()) == []


def test_rebuilding_keeps_the_folder_an_unchanged_output(calibration_run, tmp_path, capsys):
    from cembond_jax._outputs import _folder_owner, release_all

    run = tmp_path / "run"
    shutil.copytree(calibration_run, run)
    assert _folder_owner(run, "calibrate") is None
    assert main(["report", str(run)]) == 0
    assert _folder_owner(run, "calibrate") is None  # the marker lists the new report
    (run / "report.html").write_text("my own edits")
    assert main(["report", str(run)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (run / "report.html").read_text() == "my own edits"
    assert main(["report", str(run), "--overwrite"]) == 0
    assert _folder_owner(run, "calibrate") is None
    release_all()


@pytest.mark.parametrize("code", list(python_blocks(needs_run=True)))
def test_markdown_examples_that_read_a_run_folder_run(code, request, tmp_path, monkeypatch):
    """The ```python blocks of README.md and docs/*.md that read a run folder (``run/`` or
    ``runs/reference``) run on the session's tiny calibration (the others:
    tests/test_doctests.py)."""
    run_block(code, request, tmp_path, monkeypatch)
