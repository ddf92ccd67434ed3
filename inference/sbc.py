"""Simulation-based calibration (Talts et al. 2018) of the calibration model.

For each of ``--n`` data sets: draw θ from the prior (every global latent site of the
model: the physical parameters, ``sigma_L_kPa``, ``sigma_log``, the clock spread
``clock_sd`` and the outlier weight ``outlier_frac``), simulate one series of data from the
model's own measurement model at θ (its prior predictive conditioned on θ, eqs. L1–L7 of
docs/calibration.md: replicate means ``Ic_obs`` and their sample variances ``Ic_var_obs``
of an I_c table of 13 drying times, 3 replicates per row; one joint ``[I_c, σ]`` record
``samples_obs`` per strength sample, 2 per time, each on its own drying clock, with outliers
and the censoring at I_c = 1), run the calibration's pipeline — the start search of the
CLI (prior candidates scored, the best descended by Adam) and ``--chains`` NUTS chains —
and record the rank of each true parameter among ``--thin`` posterior draws thinned evenly
from the pooled chains. If the inference is calibrated the ranks are uniform; a χ² test
per parameter (``--bins`` bins) checks it. Per data set the truth, the ranks, R-hat, ESS
and divergences are kept in ``sbc.json``.

The sd of one measured I_c is known (``sample_ic_sd = 0.01``, no ``sigma_Ic`` site) and the
balance-resolution floor is 0, as in the design this study had before the lab likelihood
(issue 16); ``--clock-nodes 1`` and ``--no-outliers`` switch the clock and the mixture off
(``RunConfig.clock_nodes``, ``outliers``), which also removes their sites from θ.

Resumable: each finished data set is appended to ``OUT/datasets.jsonl`` (its first line
records the settings and the code's version, ``git describe`` where the package is a
checkout); a rerun with the same settings skips the data sets already there (``--n`` may
grow) and a rerun with other settings or other code into the same folder is refused.
Every data set draws from its own generator (``numpy.random.default_rng([seed, i])``, JAX
key ``seed·100003 + i``), so a resumed study equals an uninterrupted one.

The pipeline is compiled once (:mod:`cembond_jax.calibration._compiled`) as a function of
(key, observations, start candidates): the start search jitted, then the chains by ``pmap``,
one per CPU device (``--chain-method parallel``, the CLI's choice, which ``auto`` takes:
the script asks JAX for ``--chains`` devices before it starts), or all of it in one jitted
program with the chains one after another (``--chain-method sequential``, the only way
before 2026-12-25: 7–67 s per data set at the defaults on a 2-core machine, ``--n 10``
254.7 s in all, the first data set with the compilation). The
observations are drawn by one more jitted function, the model run with ``observe=False``
under NumPyro's ``condition`` handler at θ.

Usage::

    python inference/sbc.py [--n 200] [--chains 4] [--warmup 500] [--draws 500]
                            [--thin 99] [--bins 10] [--seed 0] [--out inference/results/sbc]
                            [--clock-nodes 5] [--no-outliers]
                            [--init-mass curvature|identity]
                            [--chain-method auto|parallel|sequential]

NUTS starts from the reciprocal curvature at the search's best point, as the CLI does
(``--init-mass identity``: numpyro's unit matrix, as before 2026-12-25).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

import numpy as np

OBS_SITES = ("Ic_obs", "Ic_var_obs", "samples_obs")
TIMES = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--thin", type=int, default=99, help="posterior draws kept for the rank")
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--dense-mass", action="store_true",
                    help="dense mass matrix (the CLI's default is diagonal)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clock-nodes", type=int, default=None,
                    help="Gauss-Hermite nodes of the sample clocks (1: no clock; default: "
                    "the CLI's)")
    ap.add_argument("--init-mass", choices=("curvature", "identity"), default="curvature",
                    help="NUTS's first inverse mass matrix (the CLI's [sampler] init_mass)")
    ap.add_argument("--no-outliers", action="store_true",
                    help="no outlier component in the strength likelihood (eq. L4)")
    ap.add_argument("--chain-method", choices=("auto", "parallel", "sequential"),
                    default="auto", help="how the chains run (the CLI's --chain-method; "
                    "auto: parallel on a CPU device per chain)")
    ap.add_argument("--out", default="inference/results/sbc")
    args = ap.parse_args()

    from cembond_jax.calibration import configure_devices

    configure_devices(args.chains)  # before JAX starts: a device per chain for pmap
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from scipy import stats

    import cembond_jax._jax  # noqa: F401  (float64)
    from cembond_jax import calibration as cal

    # the sampler's internals this study reuses (one compiled sampler for every data set)
    from cembond_jax.calibration._compiled import compiled_sampler
    from cembond_jax.calibration._modes import flatten_draws, mode_weights, weighted_resample

    # the CLI's settings (RunConfig defaults: N = 32, exact path, 5 clock nodes, outliers,
    # 256 start candidates, the best max(2·chains, 8) descended for 300 steps) with this
    # study's chain lengths, except clock_refine: one compiled sampler serves every data
    # set, so the clock curves stay on the 5 nodes (refine 1; the data are simulated from
    # that same model, so the SBC is exact for it)
    extra = {} if args.clock_nodes is None else {"clock_nodes": args.clock_nodes}
    cfg = cal.RunConfig(chains=args.chains, warmup=args.warmup, draws=args.draws,
                        dense_mass=args.dense_mass, outliers=not args.no_outliers,
                        init_mass=args.init_mass, chain_method=args.chain_method, **extra)
    outdir = Path(args.out)
    settings = {k: getattr(args, k) for k in ("chains", "warmup", "draws", "thin",
                                                "dense_mass", "seed", "no_outliers")}
    settings["clock_nodes"] = cfg.clock_nodes
    settings["init_mass"] = cfg.init_mass
    settings["cembond_jax"] = _code_version()
    records = _resume(outdir / "datasets.jsonl", settings)[: args.n]
    study = Study(cfg, args.seed)
    params = study.params

    run = compiled_sampler(lambda obs: study.model(obs=obs), cfg)
    print(f"chains: {run.chain_method}", flush=True)
    t0 = time.perf_counter()
    idx = np.linspace(0, args.chains * args.draws - 1, args.thin).astype(int)
    for i in range(args.n):
        if i < len(records):
            continue
        t_i = time.perf_counter()
        th, key, obs, cand, rng = study.dataset(i)
        out = run(key, obs, cand)
        s = {p: np.asarray(out["samples"][p]).reshape(args.chains, args.draws) for p in params}
        rec = {"index": i, "truth": th, "rank": {}, "r_hat": {}, "ess_bulk": {},
               "divergences": int(np.asarray(out["diverging"]).sum()),
               "mean_steps": float(np.asarray(out["num_steps"]).mean()),
               "n_censored_Ic": int(np.sum(np.asarray(obs["samples_obs"])[:, 0] >= 1.0)),
               "chain_means": {p: s[p].mean(axis=1).tolist() for p in params},
               "init_pe": np.asarray(out["init_pe"]).tolist()}
        modes = mode_weights(flatten_draws(out["z"]), np.asarray(out["potential_energy"]))
        w = modes.draw_weights(args.draws)
        rec["modes"] = {"n": modes.n_modes, "share": modes.share.tolist(),
                        "labels": modes.labels.tolist()}
        rec["rank_equal"] = {}
        for p in params:
            x = s[p].reshape(-1)
            rec["rank"][p] = int(np.sum(weighted_resample(x, w, args.thin, rng) < th[p]))
            rec["rank_equal"][p] = int(np.sum(x[idx] < th[p]))
            rec["r_hat"][p] = float(split_gelman_rubin(s[p])) if args.chains > 1 else None
            rec["ess_bulk"][p] = float(effective_sample_size(s[p]))
        rec["chain_method"] = run.chain_method  # how this data set's chains ran
        rec["wall_s"] = time.perf_counter() - t_i
        records.append(rec)
        with open(outdir / "datasets.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")
        if (i + 1) % 10 == 0:
            print(f"{i + 1}/{args.n} data sets, {time.perf_counter() - t0:.0f} s", flush=True)
    # the study's time: the data sets' own, a resumed study's earlier processes included
    # (each process's first data set includes the pipeline's compilation)
    wall = float(sum(r.get("wall_s", 0.0) for r in records))
    print(f"this process: {time.perf_counter() - t0:.0f} s", flush=True)
    ranks = {p: [r["rank"][p] for r in records] for p in params}
    ranks_equal = {p: [r["rank_equal"][p] for r in records] for p in params}
    L = args.thin + 1  # possible ranks 0..thin
    rhat = [max(v for v in r["r_hat"].values() if v is not None) for r in records] \
        if args.chains > 1 else []
    result = {"n": args.n, "chains": args.chains, "dense_mass": args.dense_mass,
              "warmup": args.warmup, "draws": args.draws,
              "clock_nodes": cfg.clock_nodes, "outliers": cfg.outliers,
              "rounding_components": cfg.rounding_components,
              "thin": args.thin, "bins": args.bins, "seed": args.seed, "wall_s": wall,
              # per data set in its record: a resumed study may mix them (the same
              # computation, chains scheduled apart), so it is not a resume setting
              "chain_methods": sorted({r["chain_method"] for r in records
                                       if "chain_method" in r}),
              "datasets_with_divergences": int(sum(r["divergences"] > 0 for r in records)),
              "datasets_rhat_over_1.01": int(sum(x > 1.01 for x in rhat)),
              "datasets_min_ess_under_thin": int(sum(
                  min(r["ess_bulk"].values()) < args.thin for r in records)),
              "params": {}}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result["datasets_with_2+_modes"] = int(sum(r["modes"]["n"] > 1 for r in records))
    result["params_equal_chain_weights"] = {}
    fig, axes = plt.subplots(2, len(params), figsize=(3 * len(params), 5.0), squeeze=False)
    rows = (("params", ranks, "mode-weighted"),
            ("params_equal_chain_weights", ranks_equal, "chains weighed equally"))
    lo, hi = stats.binom.ppf([0.005, 0.995], args.n, 1 / args.bins)
    for ax, (key, rks, label) in zip(axes, rows, strict=True):
        for a, p in zip(ax, params, strict=True):
            counts, _ = np.histogram(np.asarray(rks[p]), bins=args.bins, range=(0, L))
            chi2, pval = stats.chisquare(counts)
            result[key][p] = {"counts": counts.tolist(), "chi2": float(chi2),
                              "p_value": float(pval)}
            a.bar(np.arange(args.bins), counts, color="C0" if key == "params" else "C1")
            a.axhspan(lo, hi, color="0.85", zorder=0)
            a.axhline(args.n / args.bins, color="k", lw=0.8)
            a.set_title(f"{p} ({label})\np = {pval:.2g}", fontsize=8)
            a.set_xticks([])
    fig.suptitle(f"SBC rank histograms, synthetic data ({args.n} data sets drawn from the "
                 "prior; grey: 99 % band of a uniform bin)")
    fig.tight_layout()
    fig.savefig(outdir / "sbc_ranks.png", dpi=100)
    result["datasets"] = records
    (outdir / "sbc.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "datasets"}, indent=2))


class Study:
    """The SBC design (one series, SYNTHETIC: 13 drying times, 2 strength samples per time,
    every record's I_c observed) and its data sets, shared by this study and
    ``benchmarks/bench_sbc_vmap.py``.

    ``Study(cfg, seed).dataset(i)`` is data set ``i``: θ drawn from the prior by its own
    generator (``default_rng([seed, i])``), the observed sites simulated by the model at θ
    (JAX key ``seed·100003 + i``), and the start candidates of the CLI's search.
    """

    def __init__(self, cfg, seed: int):
        import jax
        from numpyro import handlers

        from cembond_jax import calibration as cal

        self.cfg, self.seed = cfg, seed
        self.priors = cal.build_priors(None, 1.0)
        ic, st = cal.synthetic_tables(ic_times=TIMES, strength_times=TIMES, reps=2)
        # independent samples, each with its measured I_c
        self.data = cal.prepare_data(ic, st, sample_ic_sd=0.01, sample_ic="all")
        self.model = functools.partial(cal.calibration_model, self.data, self.priors,
                                       **cfg.model_kwargs())
        # every global latent site of the model: θ
        params = ["i_T", "D_mm2_per_h", "t_T_h", "k", "sigma_L_kPa", "sigma_log"]
        if self.data.infer_sigma_Ic:
            params.insert(5, "sigma_Ic")
        if cfg.clock_nodes > 1:
            params.append("clock_sd")
        if cfg.outliers:
            params.append("outlier_frac")
        self.params = params

        @jax.jit
        def simulate(key, theta):
            """The observed sites drawn from the model's measurement model at ``theta``."""
            tr = handlers.trace(handlers.seed(handlers.condition(self.model, data=theta), key)
                                ).get_trace(observe=False)
            return {k: tr[k]["value"] for k in OBS_SITES if k in tr}

        self._simulate = simulate

    def dataset(self, i: int):
        """``(truth, key, obs, candidates, rng)`` of data set ``i``: ``truth`` θ as floats,
        ``key`` the sampler's, ``rng`` the data set's generator after its draws (the
        study's resampling goes on from it)."""
        import jax
        import jax.numpy as jnp

        from cembond_jax.calibration._priors import PER_SERIES, numpy_draws
        from cembond_jax.calibration._runner import start_candidates

        rng = np.random.default_rng([self.seed, i])
        S = len(self.data.series)  # 1
        theta = {p: numpy_draws(self.priors[p], (S,) if p in PER_SERIES else (), rng)
                 for p in self.params}
        truth = {p: float(np.ravel(v)[0]) for p, v in theta.items()}
        key = jax.random.PRNGKey(self.seed * 100003 + i)
        obs = self._simulate(jax.random.fold_in(key, 1),
                             {p: jnp.asarray(v) for p, v in theta.items()})
        # the [I_c, σ] records mark an unobserved I_c by NaN; the model's value by 0
        # (sample_values): every record's I_c is observed here (sample_ic="all")
        obs["samples_obs"] = jnp.nan_to_num(obs["samples_obs"], nan=0.0)
        cand = {k: jnp.asarray(v) for k, v in start_candidates(
            self.data, self.priors, self.cfg.init_candidates, rng, self.cfg).items()}
        return truth, key, obs, cand, rng


def _resume(path: Path, settings: dict) -> list[dict]:
    """The data sets already in ``path`` (creating it, with ``settings`` as its first line,
    when absent); a file made with other settings is refused rather than mixed in."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"settings": settings}) + "\n", encoding="utf-8")
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    check_settings(path, json.loads(lines[0]).get("settings") if lines else None, settings)
    records = []
    for line in lines[1:]:
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut off by a kill: that data set reruns
            break
        if records[-1].get("index", len(records) - 1) != len(records) - 1:
            raise SystemExit(f"error: {path}: line {len(records) + 1} holds data set "
                             f"{records[-1]['index']}, not {len(records) - 1}")
    if len(records) < len(lines) - 1:  # drop the cut-off tail, atomically
        tmp = path.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(x + "\n" for x in lines[: 1 + len(records)]), encoding="utf-8")
        os.replace(tmp, path)
    print(f"{path}: {len(records)} data sets done, resuming", flush=True)
    return records


def check_settings(path: Path, theirs: dict | None, ours: dict, free=()) -> None:
    """Refuse a study file made with other settings than ``ours`` (those in ``free`` aside):
    one ``error:`` line naming the settings that differ, and the file left as it is (its
    results are someone's, neither to be mixed with these nor overwritten). Shared by the
    resumable studies (this one and ``model_choice.py``)."""
    a = {k: v for k, v in (theirs or {}).items() if k not in free}
    b = {k: v for k, v in ours.items() if k not in free}
    if a != b:
        diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
        raise SystemExit(f"error: {path}: made with other settings ({', '.join(diff)}); "
                         "choose another --out")


def _code_version() -> str:
    """The package version and, in a git checkout, its commit (a dirty tree marked): a
    resumed study must not mix results of two versions of the code."""
    import subprocess

    import cembond_jax

    here = Path(cembond_jax.__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "describe", "--always", "--dirty"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{cembond_jax.__version__} {commit}".strip()


if __name__ == "__main__":
    main()
