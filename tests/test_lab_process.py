"""The truth checks of the validation studies (inference/lab_process.py ``check``/``checks``,
shared with inference/reference_recovery.py): coverage, z and the PIT against hand-made
posteriors, the PIT weighed by mode as the summary is (eq. W2)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lab():
    spec = importlib.util.spec_from_file_location("lab_process", ROOT / "inference" /
                                                  "lab_process.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _idata(draws: dict, mode_weight=None):
    import arviz

    stats = None if mode_weight is None else {"mode_weight": mode_weight}
    return arviz.from_dict(posterior=draws, sample_stats=stats,
                           coords={"series": ["a", "b"]},
                           dims={"D_mm2_per_h": ["series"], "t_T_h": ["series"]})


def test_check_gives_coverage_z_and_the_pit(lab):
    rng = np.random.default_rng(0)
    d = rng.normal(10.0, 2.0, (2, 500))
    sm = pd.DataFrame({"mean": [10.0], "sd": [2.0], "hdi_5%": [6.7], "hdi_95%": [13.3]},
                      index=["k"])
    c = lab.check(sm, "k", 14.0, _idata({"k": d}))
    assert not c["covered"] and c["z"] == pytest.approx(-2.0)
    assert c["pit"] == pytest.approx(np.mean(d < 14.0)) and c["pit"] > 0.95
    assert lab.check(sm, "k", 9.0)["covered"] and "pit" not in lab.check(sm, "k", 9.0)


def test_a_posterior_that_never_moved_has_no_z_and_is_counted_apart(lab):
    """sd 0 (a chain stuck at its start): z is NaN, not a ZeroDivisionError, and the
    study's summary leaves it out of mean_z and counts it as undefined."""
    sm = pd.DataFrame({"mean": [3.0], "sd": [0.0], "hdi_5%": [3.0], "hdi_95%": [3.0]},
                      index=["k"])
    c = lab.check(sm, "k", 3.5)
    assert np.isnan(c["z"]) and not c["covered"]
    recs = [{"covers": {g: [True] for g in ("i_T", "D", "t_T", "k")},
             "z": {"i_T": [1.0], "D": [-1.0], "t_T": [0.5], "k": [c["z"]]}},
            {"covers": {g: [False] for g in ("i_T", "D", "t_T", "k")},
             "z": {"i_T": [3.0], "D": [1.0], "t_T": [0.5], "k": [2.0]}}]
    cov = lab.summarise(recs, {})["coverage"]
    assert cov["k"]["mean_z"] == pytest.approx(2.0) and cov["k"]["z_undefined"] == 1
    assert cov["i_T"]["mean_z"] == pytest.approx(2.0) and cov["i_T"]["z_undefined"] == 0


def test_checks_select_each_series_and_weigh_modes(lab):
    """Per-series draws are picked by coordinate; with two modes of weight 0.9 / 0.1 (one
    chain each) the PIT is the weighted fraction, not the plain one."""
    D = np.stack([np.full((1, 4, 2), 1.0)[0], np.full((4, 2), 3.0)])  # chain 0: 1, chain 1: 3
    D[..., 1] += 10.0  # series b
    draws = {"i_T": np.full((2, 4), 0.9), "k": np.full((2, 4), 30.0), "D_mm2_per_h": D,
             "t_T_h": np.full((2, 4, 2), 8.0)}
    w = np.array([[0.9] * 4, [0.1] * 4])
    names = ["i_T", "k", "D_mm2_per_h[a]", "D_mm2_per_h[b]", "t_T_h[a]", "t_T_h[b]"]
    sm = pd.DataFrame({"mean": 1.0, "sd": 1.0, "hdi_5%": 0.0, "hdi_95%": 100.0}, index=names)
    truth = {"i_T": 0.95, "k": 20.0, "series": {"a": {"D": 2.0, "t_T": 8.5},
                                                "b": {"D": 11.0, "t_T": 7.0}}}
    out = lab.checks(sm, truth, _idata(draws, w))
    assert out["pit"]["D"] == pytest.approx([0.9, 0.0])  # a: only chain 0's 1.0 < 2
    assert out["pit"]["i_T"] == [1.0] and out["pit"]["k"] == [0.0]
    assert out["pit"]["t_T"] == [1.0, 0.0]
    plain = lab.checks(sm, truth, _idata(draws))
    assert plain["pit"]["D"] == pytest.approx([0.5, 0.0])
    assert out["covers"]["D"] == [True, True] and len(out["z"]["t_T"]) == 2


def test_collect_merges_an_earlier_study_by_seed_and_checks_its_truth(lab, tmp_path):
    """``--collect RUNS --merge EARLIER.json``: a campaign without a finished job in RUNS
    counts from the earlier collect; a job finished in RUNS replaces the earlier record;
    an earlier record whose truth differs from the campaign's is refused."""
    import argparse
    import json

    names = ["i_T", "k", "D_mm2_per_h[a]", "t_T_h[a]"]
    campaigns, runs = tmp_path / "campaigns", tmp_path / "runs"
    truths = {}
    for seed in (0, 1, 2):
        truths[seed] = {"seed": seed, "synthetic": True, "i_T": 0.9, "k": 30.0 + seed,
                        "series": {"a": {"D": 10.0, "t_T": 5.0}}}
        (campaigns / f"c{seed}").mkdir(parents=True)
        (campaigns / f"c{seed}" / "truth.json").write_text(json.dumps(truths[seed]))
    # c0 finished here, with an interval that misses k; c1 and c2 have no job here
    (runs / "c0").mkdir(parents=True)
    pd.DataFrame({"mean": 1.0, "sd": 1.0, "hdi_5%": [0.0, 0.0, 0.0, 0.0],
                  "hdi_95%": [100.0, 1.0, 100.0, 100.0]}, index=names).to_csv(
        runs / "c0" / "summary.csv")
    (runs / "c0" / "run.json").write_text(json.dumps({"wall_s": 1.0}))
    earlier = {"campaigns": [
        {"seed": 0, "truth": truths[0], "covers": {"i_T": [True], "k": [True], "D": [True],
                                                   "t_T": [True]}},
        {"seed": 1, "truth": truths[1], "covers": {"i_T": [False], "k": [True], "D": [True],
                                                   "t_T": [True]}}]}
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    args = argparse.Namespace(campaigns=str(campaigns), collect=str(runs),
                              merge=str(tmp_path / "earlier.json"))
    out = lab.collect(args)
    assert [r["seed"] for r in out["campaigns"]] == [0, 1]
    assert out["settings"]["merged_jobs"] == ["c1"] and out["settings"]["missing_jobs"] == ["c2"]
    assert out["coverage"]["k"]["covered"] == 1  # c0's job here (a miss) replaced the earlier
    assert out["coverage"]["i_T"]["covered"] == 1 and out["coverage"]["i_T"]["of"] == 2
    # an in-process record carries the generator's truth without truth.json's labels and
    # seed, and a seed twice in the earlier file counts once
    bare = {k: v for k, v in truths[1].items() if k not in ("seed", "synthetic")}
    earlier["campaigns"].append({**earlier["campaigns"][1], "truth": bare})
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    again = lab.collect(args)
    assert [r["seed"] for r in again["campaigns"]] == [0, 1]
    assert again["coverage"]["i_T"]["of"] == 2
    for bad, match in [({**truths[1], "k": 99.0}, "truth of seed 1 differs"),
                       (None, r"campaigns\[1\] has no seed and truth")]:
        earlier["campaigns"][1]["truth"] = bad
        (tmp_path / "earlier.json").write_text(json.dumps(earlier))
        with pytest.raises(SystemExit, match=match):
            lab.collect(args)
    earlier["campaigns"][1] = {"seed": 7, "truth": truths[1]}
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    with pytest.raises(SystemExit, match="seed 7 is not among the campaigns"):
        lab.collect(args)
    with pytest.raises(SystemExit, match="--merge goes with --collect"):
        lab.main(["--merge", str(tmp_path / "earlier.json")])


def test_in_process_runs_read_the_configs_model_and_sampler_keys(lab):
    """``--config`` reaches the in-process calibrations as ``cembond calibrate --config``
    reads it: its [model] and [sampler] keys are used, the script's options win, and a
    config value outside its range is refused with the CLI's message."""
    from cembond_jax import UserError

    args = lab.argparse.Namespace(chains=2, warmup=10, draws=20)
    cfg = {"model": {"clock_nodes": 3, "n_nodes": 6}, "sampler": {"target_accept": 0.9,
                                                                   "chains": 7}}
    run = lab.study_run(cfg, args, {}, 100_001)
    assert (run.clock_nodes, run.n_nodes, run.target_accept) == (3, 6, 0.9)
    assert (run.chains, run.warmup, run.draws, run.seed) == (2, 10, 20, 100_001)
    assert lab.study_run(cfg, args, {"clock_nodes": 5}, 0).clock_nodes == 5
    with pytest.raises(UserError, match="clock_nodes"):
        lab.study_run({"model": {"clock_nodes": 99}}, args, {}, 0)
