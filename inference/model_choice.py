"""Model choice between the two surface laws by PSIS-LOO (issue 10, "Done when" item 3).

All data here are SYNTHETIC. For each of ``--n`` campaigns per generating law (the
paper's prescribed surface, eq. K2, ``dirichlet``; the flux (Robin) law, eq. K8,
``flux``) the study

1. draws a truth (:func:`draw_truth`: shared ``i_T`` ~ U(0.85, 0.95), ``k`` ~ U(20, 60);
   per series ``D`` log-uniform on 10–40 mm²/h and ``t_T`` ~ U(4, 12) h (dirichlet) or
   ``h`` log-uniform on 1.5–5 mm/h (flux: Biot numbers hR/D 0.47–6.3, onsets ≈ 2.5–15 h
   by eq. K10); σ_L = 1 kPa, load scatter 0.1) and simulates a small campaign with
   :func:`cembond_jax.calibration.synthetic_tables` (``h=`` for the flux law): two series,
   I_c means of 3 replicates (sd 0.01) at :data:`IC_TIMES` (dense early times, where the
   laws differ most: the flux law's I_c rises linearly from t = 0, the prescribed surface's
   more slowly), and 2 strength samples (each with its measured I_c) at
   :data:`STRENGTH_TIMES`;
2. calibrates the campaign with **both** surface laws (``RunConfig(surface=...)``, the
   calibration model of docs/calibration.md §1 with the settings recorded in the JSON;
   the measurement model is the one the tables were drawn from: known I_c sd, no sample
   clocks, no outlier mixture), each law's pipeline — the CLI's start search and NUTS —
   compiled once for every campaign (:mod:`cembond_jax.calibration._compiled`, as
   ``sbc.py``; the shapes are the same in every campaign);
3. scores both posteriors by PSIS-LOO on the pointwise log-likelihood of ``cembond
   compare`` (eq. MC1; its functions: ``_site_loglik``, ``unit_loglik``, ``_loo_input``
   (the mode-weight resampling, eq. W2), ``psis_loo``, ``relative_eff``, ``compare_elpd``,
   ``k_counts``, ``k_high``), and records Δelpd = elpd(flux) − elpd(dirichlet), its
   standard error se(Δ) (``az.compare``'s paired se) and the Pareto k̂ counts.

A campaign's verdict: ``flux`` when Δelpd > 2 se(Δ), ``dirichlet`` when Δelpd < −2 se(Δ),
``neither`` otherwise. The counts asked for: flux-generated campaigns won by flux;
dirichlet-generated campaigns where flux wins (a false rejection of the paper's law) and
where dirichlet wins.

Resumable: ``model_choice.json`` is rewritten after every campaign and a rerun with the
same settings skips the campaigns it holds (campaign ``i`` of a law always has the same
truth and data for a given ``--seed``) and keeps every campaign the file holds (a smaller
``--n`` runs none and drops none); one with other settings into the same folder is refused
(``error: …``), not started afresh over the study there. Campaigns
alternate between the laws, so a partial run has both.

The chains run as the CLI's (``--chain-method``, default ``auto``: one chain per CPU device
by ``pmap``, the script asking JAX for ``--chains`` devices before it starts; ``sequential``:
one after another in one compiled program, the only way before 2026-12-25); each fit
records which (``chain_method``).

Usage::

    python inference/model_choice.py [--n 20] [--seed 0] [--chains 2] [--warmup 300]
        [--draws 300] [--chain-method auto|parallel|sequential]
        [--out inference/results/model_choice]
    python inference/model_choice.py --smoke --out DIR      # 1 + 1 tiny campaigns, seconds of NUTS
    python inference/model_choice.py --dry-run --out DIR    # truths and data only, no NUTS
                                                            # (other campaigns in DIR: refused)
    python inference/model_choice.py --report --out DIR     # figure + counts of DIR's JSON

``--laws flux`` (or ``dirichlet``) runs the campaigns of one generating law only (a rerun
with both completes the other; the JSON pools whatever it holds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sbc import check_settings  # noqa: E402  (the studies' one refusal of other settings)

LAWS = ("flux", "dirichlet")
SERIES = ("s1", "s2")
IC_TIMES = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 9.0, 12.0, 18.0)
STRENGTH_TIMES = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 18.0)
REPS = 2
IC_SD = 0.01
SIGMA_LOG = 0.1
SIGMA_L_KPA = 1.0
R_MM = 12.5
THRESHOLD = 2.0  # Δelpd in units of se(Δ)
EARLY_H = 3.0  # "early" units (drying time <= 3 h) in the split of Δelpd
SYNTHETIC_NOTE = ("SYNTHETIC DATA, not measurements: campaigns simulated by "
                  "inference/model_choice.py with calibration.synthetic_tables")


def draw_truth(law: str, i: int, seed: int) -> dict:
    """The truth of campaign ``i`` of ``law`` (the same for a given seed, whatever else ran):
    shared ``i_T``, ``k``; per series ``D`` and ``t_T`` (dirichlet) or ``h`` (flux)."""
    rng = np.random.default_rng([seed, LAWS.index(law), i])
    truth = {"i_T": float(rng.uniform(0.85, 0.95)), "k": float(rng.uniform(20.0, 60.0)),
             "D": {s: float(np.exp(rng.uniform(np.log(10.0), np.log(40.0)))) for s in SERIES}}
    if law == "flux":
        truth["h"] = {s: float(np.exp(rng.uniform(np.log(1.5), np.log(5.0)))) for s in SERIES}
        truth["biot"] = {s: truth["h"][s] * R_MM / truth["D"][s] for s in SERIES}
    else:
        truth["t_T"] = {s: float(rng.uniform(4.0, 12.0)) for s in SERIES}
    truth["data_seed"] = int(rng.integers(2**31 - 1))
    return truth


def campaign_tables(law: str, truth: dict):
    """The SYNTHETIC tables of one campaign (``synthetic_tables``, the flux law via ``h=``)."""
    from cembond_jax import calibration as cal

    extra = {"h": truth["h"]} if law == "flux" else {"t_T": truth["t_T"]}
    return cal.synthetic_tables(i_T=truth["i_T"], D=truth["D"], k=truth["k"],
                                sigma_L_kPa=SIGMA_L_KPA, R_mm=R_MM, ic_times=IC_TIMES,
                                strength_times=STRENGTH_TIMES, reps=REPS, ic_sd=IC_SD,
                                sigma_log=SIGMA_LOG, sample_ic_sd=IC_SD,
                                seed=truth["data_seed"], **extra)


def model_data(ic, st):
    """What the model sees: the known I_c sd of the generator, every sample's measured I_c
    observed (the samples are independent of the I_c table, as in ``sbc.py``)."""
    from cembond_jax import calibration as cal

    return cal.prepare_data(ic, st, R_mm=R_MM, sample_ic_sd=IC_SD, sample_ic="all")


class Law:
    """One surface law's compiled pipeline (start search + NUTS) and its LOO scoring."""

    def __init__(self, surface: str, template, cfg_kw: dict):
        import functools

        from cembond_jax import calibration as cal
        from cembond_jax.calibration._compiled import compiled_sampler

        self.surface = surface
        self.cfg = cal.RunConfig(surface=surface, **cfg_kw)
        self.kw = self.cfg.model_kwargs()
        self.priors = cal.build_priors(None, SIGMA_L_KPA, surface)
        self.template = template
        model = functools.partial(cal.calibration_model, template, self.priors, **self.kw)
        self.run = compiled_sampler(lambda obs: model(obs=obs), self.cfg)

    def fit(self, data, rng, key) -> dict:
        """NUTS on ``data`` (same shapes as the template): samples, stats and modes."""
        import jax.numpy as jnp

        from cembond_jax.calibration._model import observed_values
        from cembond_jax.calibration._modes import flatten_draws, mode_weights
        from cembond_jax.calibration._runner import start_candidates

        cand = {k: jnp.asarray(v) for k, v in
                start_candidates(data, self.priors, self.cfg.init_candidates, rng,
                                 self.cfg).items()}
        obs = {k: jnp.asarray(v) for k, v in observed_values(data).items()}
        out = self.run(key, obs, cand)
        out = {k: (np.asarray(v) if not isinstance(v, dict) else
                   {s: np.asarray(x) for s, x in v.items()}) for k, v in out.items()}
        out["modes"] = mode_weights(flatten_draws(out["z"]), out["potential_energy"])
        return out

    def idata(self, fit):
        """A minimal InferenceData (posterior, mode weights) for compare's LOO helpers."""
        from cembond_jax.calibration._arviz import DIMS, PARAM_ORDER, az

        post = {k: v for k, v in fit["samples"].items() if k in PARAM_ORDER}
        C, Dn = fit["diverging"].shape
        w = np.repeat(fit["modes"].chain_weight[:, None] * C, Dn, axis=1)  # as build_idata
        return az().from_dict(posterior=post, sample_stats={"mode_weight": w},
                              dims={k: v for k, v in DIMS.items() if k in post},
                              coords={"series": list(self.template.series)})

    def loo(self, data, fit, seed: int):
        """PSIS-LOO of ``fit`` on ``data`` through ``cembond compare``'s functions (eq.
        MC1, MC2): ``(ELPDData, Pointwise, summary dict)``."""
        from cembond_jax.calibration._arviz import psis_loo, relative_eff
        from cembond_jax.calibration._compare import (
            Pointwise,
            _flat_posterior,
            _loo_input,
            _site_loglik,
            k_counts,
            k_high,
            unit_loglik,
        )

        idata = self.idata(fit)
        ll = _site_loglik(data, self.priors, self.kw, _flat_posterior(idata))
        C, Dn = fit["diverging"].shape
        u = unit_loglik(ll, data.var_rows, data.ic_obs.size, data.st_sigma.size)
        n_ic = data.ic_obs.size
        pw = Pointwise(u.reshape(C, Dn, -1),
                       np.asarray(data.series)[np.concatenate([data.ic_series,
                                                               data.st_series])],
                       np.array(["ic_row"] * n_ic + ["sample"] * data.st_sigma.size),
                       np.concatenate([np.arange(n_ic), np.arange(data.st_sigma.size)]),
                       "recomputed")
        if not np.all(np.isfinite(pw.values)):
            raise RuntimeError(f"{self.surface}: a non-finite pointwise log-likelihood")
        e = psis_loo(_loo_input(pw, idata, seed), reff=relative_eff(idata))
        summ = {"elpd": float(e["elpd_loo"]), "se": float(e["se"]),
                "p_loo": float(e["p_loo"]), "good_k": float(e["good_k"]),
                "k_high": k_high(e), **k_counts(e.pareto_k)}
        return e, pw, summ


def diagnostics(fit, params) -> dict:
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin

    C = fit["diverging"].shape[0]
    rhat, ess = [], []
    for p in params:
        x = np.asarray(fit["samples"][p])
        x = x.reshape(x.shape[0], x.shape[1], -1)
        for j in range(x.shape[-1]):
            if C > 1:
                rhat.append(float(split_gelman_rubin(x[..., j])))
            ess.append(float(effective_sample_size(x[..., j])))
    return {"divergences": int(fit["diverging"].sum()),
            "max_r_hat": max(rhat) if rhat else None, "min_ess_bulk": min(ess),
            "n_modes": fit["modes"].n_modes,
            "mode_shares": fit["modes"].share.tolist(),
            "mean_steps": float(np.mean(fit["num_steps"]))}


def verdict(d: float, se: float) -> str:
    if d > THRESHOLD * se:
        return "flux"
    if d < -THRESHOLD * se:
        return "dirichlet"
    return "neither"


def counts(records: list[dict]) -> dict:
    out = {}
    for law in LAWS:
        rs = [r for r in records if r["generated_by"] == law]
        out[law] = {"campaigns": len(rs),
                    **{f"{v}_wins": sum(r["verdict"] == v for r in rs)
                       for v in ("flux", "dirichlet", "neither")},
                    "flux_higher_elpd": sum(r["d_elpd"] > 0 for r in rs),
                    "campaigns_with_k_high": sum(
                        r["models"]["flux"]["k_high"] + r["models"]["dirichlet"]["k_high"] > 0
                        for r in rs)}
    return out


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = result["campaigns"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, law in zip(axes, LAWS, strict=True):
        rs = [r for r in recs if r["generated_by"] == law]
        if law == "flux":
            x = [float(np.mean(list(r["truth"]["biot"].values()))) for r in rs]
            ax.set_xlabel("true Biot number hR/D (mean of the two series)")
            ax.set_xscale("log")
        else:
            x = [float(np.mean(list(r["truth"]["t_T"].values()))) for r in rs]
            ax.set_xlabel("true t_T (h, mean of the two series)")
        z = [r["d_elpd"] / r["d_se"] if r["d_se"] > 0 else 0.0 for r in rs]
        col = ["C3" if r["models"]["flux"]["k_high"] + r["models"]["dirichlet"]["k_high"]
               else "C0" for r in rs]
        ax.scatter(x, z, c=col, s=20)
        for y in (THRESHOLD, -THRESHOLD):
            ax.axhline(y, color="0.5", ls="--", lw=0.8)
        ax.axhline(0, color="k", lw=0.6)
        c = result["counts"][law]
        ax.set_title(f"generated by {law}: {c['campaigns']} campaigns\nflux wins "
                     f"{c['flux_wins']}, dirichlet wins {c['dirichlet_wins']}, neither "
                     f"{c['neither_wins']}", fontsize=9)
    axes[0].set_ylabel("Δelpd / se(Δ)  (elpd flux − elpd dirichlet, PSIS-LOO)")
    fig.suptitle("SYNTHETIC campaigns: LOO model choice between the surface laws "
                 "(red: some unit with Pareto k̂ above good_k)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(result: dict) -> str:
    """model_choice.md: one row per campaign and the counts (SYNTHETIC)."""
    lines = [f"# {SYNTHETIC_NOTE}", "",
             "| generated by | # | true Bi (s1, s2) or t_T h (s1, s2) | Δelpd (flux − "
             "dirichlet) | se(Δ) | Δ/se | verdict | k̂ > good_k: flux, dirichlet | max R-hat: "
             "flux, dirichlet | divergences: flux, dirichlet |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["campaigns"]:
        x = r["truth"]["biot" if r["generated_by"] == "flux" else "t_T"]
        f, d = r["models"]["flux"], r["models"]["dirichlet"]

        def rh(m):
            return "–" if m["max_r_hat"] is None else f"{m['max_r_hat']:.3f}"

        lines.append(
            f"| {r['generated_by']} | {r['index']} | {', '.join(f'{v:.2f}' for v in x.values())} "
            f"| {r['d_elpd']:+.1f} | {r['d_se']:.1f} | {r['d_elpd'] / r['d_se']:+.1f} | "
            f"{r['verdict']} | {f['k_high']}, {d['k_high']} | {rh(f)}, {rh(d)} | "
            f"{f['divergences']}, {d['divergences']} |")
    lines += ["", "| generated by | campaigns | flux wins (> 2 se) | dirichlet wins | neither | "
              "campaigns with some k̂ > good_k |", "|---|---|---|---|---|---|"]
    for law, c in result["counts"].items():
        lines.append(f"| {law} | {c['campaigns']} | {c['flux_wins']} | {c['dirichlet_wins']} "
                     f"| {c['neither_wins']} | {c['campaigns_with_k_high']} |")
    return "\n".join(lines) + "\n"


def _other_campaigns(path: Path):
    raise SystemExit(f"error: {path}: holds other campaigns (another --seed, --n or --laws, "
                     "or other code); choose another --out")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20, help="campaigns per generating law")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--init-candidates", type=int, default=256)
    ap.add_argument("--init-steps", type=int, default=300)
    ap.add_argument("--smoke", action="store_true",
                    help="1 + 1 campaigns, 1 chain x (10 + 10), 8 candidates x 5 steps")
    ap.add_argument("--dry-run", action="store_true",
                    help="draw the truths and simulate the campaigns only (no NUTS)")
    ap.add_argument("--report", action="store_true",
                    help="only redraw the figure and table, print the counts of --out's JSON "
                    "(e.g. of a stopped run)")
    ap.add_argument("--laws", default=",".join(LAWS),
                    help="generating laws to run (comma-separated; default both)")
    ap.add_argument("--chain-method", choices=("auto", "parallel", "sequential"),
                    default="auto", help="how the chains run (RunConfig.chain_method; "
                    "auto: parallel on a CPU device per chain)")
    ap.add_argument("--out", default="inference/results/model_choice")
    args = ap.parse_args()
    laws = [x.strip() for x in args.laws.split(",") if x.strip()]
    if not laws or any(x not in LAWS for x in laws):
        raise SystemExit(f"error: --laws takes {' and/or '.join(LAWS)}, got {args.laws!r}")
    if args.smoke:
        args.n, args.chains, args.warmup, args.draws = 1, 1, 10, 10
        args.init_candidates, args.init_steps = 8, 5
    out = Path(args.out)
    if args.report:
        result = json.loads((out / "model_choice.json").read_text())
        result["counts"] = counts(result["campaigns"])
        figure(result, out / "model_choice.png")
        (out / "model_choice.md").write_text(table(result))
        print(json.dumps(result["counts"], indent=1))
        return
    out.mkdir(parents=True, exist_ok=True)

    from cembond_jax.calibration import configure_devices

    configure_devices(args.chains)  # before JAX starts: a device per chain for pmap
    import cembond_jax._jax  # noqa: F401  (float64)

    order = [(law, i) for i in range(args.n) for law in laws]  # alternate the laws
    if args.dry_run:
        path = out / "campaigns.json"
        if path.exists():  # refused before anything is simulated: someone's file
            try:
                old = json.loads(path.read_text())
                theirs = [[c.get("generated_by"), c.get("index")] for c in old["campaigns"]]
                same = old.get("seed") == args.seed and theirs == [list(o) for o in order]
            except (ValueError, KeyError, TypeError, AttributeError):  # not a campaigns file
                same = False
            if not same:
                _other_campaigns(path)
        rows = []
        for law, i in order:
            truth = draw_truth(law, i, args.seed)
            ic, st = campaign_tables(law, truth)
            data = model_data(ic, st)
            rows.append({"generated_by": law, "index": i, "truth": truth,
                         "n_units": int(data.ic_obs.size + data.st_sigma.size),
                         "I_c": np.asarray(ic.I_c).round(5).tolist()})
        text = json.dumps({"synthetic": True, "note": SYNTHETIC_NOTE, "seed": args.seed,
                           "campaigns": rows}, indent=1)
        if path.exists() and path.read_text() != text:  # the same design, other data
            _other_campaigns(path)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(text)
        tmp.replace(path)
        print(f"{len(rows)} SYNTHETIC campaigns written to {path}")
        return

    import jax

    from cembond_jax.calibration import RunConfig

    cfg_kw = dict(chains=args.chains, warmup=args.warmup, draws=args.draws,
                  clock_nodes=1, outliers=False, init_candidates=args.init_candidates,
                  init_steps=args.init_steps, seed=args.seed, progress_bar=False,
                  chain_method=args.chain_method)
    settings = {"n": args.n, "seed": args.seed,
                # how the chains run is recorded per fit (the same computation either way,
                # so a resumed study may mix them): not a setting
                **{k: v for k, v in cfg_kw.items() if k not in ("progress_bar", "chain_method")},
                "n_nodes": RunConfig(**cfg_kw).n_nodes, "solver": "exact", "law": "field",
                # NUTS's first mass matrix (the compiled sampler's, as the CLI's since
                # 2026-12-25): a resume does not mix unit-matrix fits with curvature ones
                "init_mass": RunConfig(**cfg_kw).init_mass,
                "series": list(SERIES), "ic_times": list(IC_TIMES),
                "ic_replicates": 3, "ic_sd": IC_SD, "strength_times": list(STRENGTH_TIMES),
                "strength_reps": REPS, "sigma_log": SIGMA_LOG, "sigma_L_kPa": SIGMA_L_KPA,
                "R_mm": R_MM, "threshold_se": THRESHOLD,
                "truth_ranges": {"i_T": "U(0.85, 0.95)", "k": "U(20, 60)",
                                 "D_mm2_per_h": "log-uniform 10-40 per series",
                                 "t_T_h": "U(4, 12) per series (dirichlet)",
                                 "h_mm_per_h": "log-uniform 1.5-5 per series (flux)"}}
    path = out / "model_choice.json"
    records = []
    if path.exists():
        old = json.loads(path.read_text())
        # refused, not overwritten: the study there is someone's result
        # (chain_method: a setting in files of 2026-12-25)
        check_settings(path, old.get("settings"), settings, free=("n", "chain_method"))
        # every finished campaign stays in the file, also those beyond a smaller --n
        records = list(old["campaigns"])
        settings["n"] = max(args.n, int(old.get("settings", {}).get("n", 0)))
        print(f"resuming: {len(records)} campaigns in {path}", flush=True)
    done = {(r["generated_by"], r["index"]) for r in records}

    from cembond_jax.calibration._arviz import PARAM_ORDER, compare_elpd

    template = model_data(*campaign_tables("flux", draw_truth("flux", 0, args.seed)))
    t0 = time.perf_counter()
    models = {law: Law(law, template, cfg_kw) for law in LAWS}
    t_compile = None
    for law, i in order:
        if (law, i) in done:
            continue
        tc = time.perf_counter()
        truth = draw_truth(law, i, args.seed)
        ic, st = campaign_tables(law, truth)
        data = model_data(ic, st)
        same_design = all(np.array_equal(getattr(data, f), getattr(template, f)) for f in
                          ("times", "ic_tidx", "ic_series", "st_tidx", "st_series",
                           "st_ic_rows", "var_rows"))
        if not same_design:
            raise RuntimeError("a campaign's design differs from the compiled template")
        rng = np.random.default_rng([args.seed, LAWS.index(law), i, 7])
        key = jax.random.PRNGKey(args.seed * 100003 + 2 * i + LAWS.index(law))
        rec = {"generated_by": law, "index": i, "truth": truth, "models": {},
               "n_units": int(data.ic_obs.size + data.st_sigma.size)}
        elpds = {}
        for name, m in models.items():
            ts = time.perf_counter()
            fit = m.fit(data, rng, key)
            t_fit = time.perf_counter() - ts
            e, pw, summ = m.loo(data, fit, args.seed)
            elpds[name] = e
            params = [p for p in PARAM_ORDER if p in fit["samples"]]
            post = {p: np.asarray(fit["samples"][p]).reshape(-1, *np.shape(
                fit["samples"][p])[2:]).mean(axis=0).tolist() for p in params}
            rec["models"][name] = {**summ, **diagnostics(fit, params),
                                   "posterior_mean": post, "fit_s": t_fit,
                                   "chain_method": m.run.chain_method,
                                   "loo_s": time.perf_counter() - ts - t_fit}
        # where the difference comes from: pointwise Δ by unit kind and drying time
        diff = np.asarray(elpds["flux"].loo_i.values) - np.asarray(elpds["dirichlet"].loo_i.values)
        t_u = np.concatenate([data.ic_t, data.st_t])
        n_ic = data.ic_obs.size
        is_ic = np.arange(diff.size) < n_ic
        early = t_u <= EARLY_H
        rec["d_elpd_parts"] = {f"{kind}_{when}": float(diff[m & e].sum())
                               for kind, m in (("ic_rows", is_ic), ("samples", ~is_ic))
                               for when, e in (("early", early), ("late", ~early))}
        rec["loo_i"] = {n: np.round(np.asarray(e.loo_i.values), 4).tolist()
                        for n, e in elpds.items()}
        cmp = compare_elpd(elpds)
        d = rec["models"]["flux"]["elpd"] - rec["models"]["dirichlet"]["elpd"]
        loser = cmp.index[1]
        rec["d_elpd"] = float(d)  # elpd(flux) - elpd(dirichlet)
        rec["d_se"] = float(cmp.loc[loser, "dse"])
        rec["verdict"] = verdict(rec["d_elpd"], rec["d_se"])
        rec["weights"] = {n: float(cmp.loc[n, "weight"]) for n in cmp.index}
        rec["wall_s"] = time.perf_counter() - tc
        if t_compile is None:
            t_compile = rec["wall_s"]
            rec["includes_compilation"] = True
        records.append(rec)
        records.sort(key=lambda r: (r["index"], LAWS.index(r["generated_by"])))
        result = {"synthetic": True, "note": SYNTHETIC_NOTE, "settings": settings,
                  "counts": counts(records), "campaigns": records}
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(path)
        print(f"{law} #{i}: d_elpd {rec['d_elpd']:+.2f} (se {rec['d_se']:.2f}) -> "
              f"{rec['verdict']}; k_high flux {rec['models']['flux']['k_high']}, dirichlet "
              f"{rec['models']['dirichlet']['k_high']}; {rec['wall_s']:.0f} s "
              f"(total {time.perf_counter() - t0:.0f} s)", flush=True)
    result = {"synthetic": True, "note": SYNTHETIC_NOTE, "settings": settings,
              "counts": counts(records), "campaigns": records}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)
    figure(result, out / "model_choice.png")
    (out / "model_choice.md").write_text(table(result))
    print(json.dumps(result["counts"], indent=1))


if __name__ == "__main__":
    main()
