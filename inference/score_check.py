"""Is the lab likelihood right, to first order, on the bundled campaign's generator? The score
at the truth over many draws (issue 16; all data SYNTHETIC).

For a correct likelihood the score ``s = ∇ log L(θ₀)`` at the true ``θ₀`` has mean 0 and
covariance ``J`` equal to the Fisher information ``I = −E[∇² log L(θ₀)]`` (the information
identity). This script draws ``--n`` campaigns from the bundled campaign's own generator
(:func:`cembond_jax.data._make_reference.draw_samples`, seeds 1…n: the same design, 390
samples of 6 series, and the same truth as the bundled files, which are seed 2011), converts
them as a user's records are converted, and evaluates the calibration's log-likelihood
(the observed sites of :func:`~cembond_jax.calibration._model.calibration_model`, priors
left out) at the generator's truth. Per parameter, in units of the one-campaign sd
``√(I⁻¹)ⱼⱼ``, it reports:

* ``bias``: ``(I⁻¹ E[s])ⱼ``, the first-order shift of the maximum-likelihood estimate from
  the truth (0 for a correct likelihood), with its Monte Carlo se;
* ``width²``: ``(I⁻¹ J I⁻¹)ⱼⱼ / (I⁻¹)ⱼⱼ``, the sandwich variance over the model's (1 when
  the information identity holds; above 1 the likelihood's intervals are too narrow by its
  square root);
* ``one-step coverage``: the fraction of campaigns whose one-step estimate
  ``θ₀ + I⁻¹ s`` lies within ±1.645 sd of the truth — the coverage of a 90 % interval of a
  Gaussian posterior around it, priors ignored;
* how many of the 15 generator parameters (i_T, k, σ_L and each series' D and t_T) that
  covers per campaign, and the fraction of campaigns covering all 15;
* the one-step ``z`` of the bundled campaign itself (seed 2011), to set beside the posterior
  ``z`` of ``inference/reference_recovery.py``.

``--generator model`` is the control: the campaigns are drawn from the likelihood's own
sampler (``calibration_model(observe=False)`` at the same truth and design, the bundled
campaign's floors), where the bias must vanish within its se and ``width²`` be 1 up to the
Monte Carlo error of a variance (about ``√(2/n)``). The sampler and the density agree
exactly but for one approximation, the censored samples' clock (eqs. L2–L3: the sampler
clips the exact interpolated curve), which the control therefore also tests.

Scores, the information and the sds are in the unconstrained coordinates NUTS samples
(logit i_T, log or log-interval of the positive parameters); ``sd_one_campaign`` in the
JSON is on that scale. Biases, ``width²`` and z are ratios, the same on any smooth scale to
first order.

``I`` is minus the mean Hessian over the first ``--hessians`` campaigns; ``J`` the
covariance of the ``n`` scores. Two nuisances are held at the truth and left out of ``θ``:
``sigma_Ic`` (the generator adds no I_c noise beyond the balance's rounding: held at 1e-4)
and ``outlier_frac`` (no broken samples: held at 1e-3) — at a boundary, where their
information is degenerate. ``clock_sd`` is the generator's per-sample clock spread around
the nominal one, ``√(0.05² + 0.02² + (0.005/0.6)²)`` (its rate, liquid-content and packing
draws); ``sigma_log`` its load scatter, 0.15.

Usage::

    python inference/score_check.py [--n 200] [--hessians 20] [--config FILE]
        [--mass-resolution 0.0001] [--json OUT]

``--config``'s ``[model]`` picks the likelihood's settings (``clock_refine = 0``, the
default, is resolved at the true ``clock_sd`` as ``calibrate`` resolves it at its starts).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_recovery import truth_of  # noqa: E402

FIXED = {"sigma_Ic": 1e-4, "outlier_frac": 1e-3}
"""Nuisances held at (near) their boundary truth, left out of θ."""


def clock_sd_truth() -> float:
    """The generator's log-sd of a sample's clock around its series' nominal clock."""
    from cembond_jax.data import _make_reference as ref

    return math.sqrt(ref.RATE_LOG_SD**2 + ref.W_REL_SD**2 + (ref.PHI_SD / ref.PHI) ** 2)


def truth(series) -> dict:
    """The generator's parameters by model site (per-series arrays in ``series`` order):
    ``campaign.toml [generator]`` as :func:`reference_recovery.truth_of` reads it, and the
    generator's noise constants."""
    from cembond_jax.data import _make_reference as ref
    from cembond_jax.data import reference_campaign_path

    g = truth_of(Path(reference_campaign_path()))
    return {"i_T": g["i_T"], "k": g["k"], "sigma_L_kPa": g["sigma_L_kPa"],
            **{site: np.array([g[f"{site}[{s}]"] for s in series])
               for site in ("D_mm2_per_h", "t_T_h")},
            "sigma_log": ref.LOAD_LOG_SD, "clock_sd": clock_sd_truth()}


def draw(seed: int, mass_res: float):
    """One campaign of the bundled generator, converted as ``cembond calibrate`` converts a
    campaign's ``samples.csv``: its ModelData."""
    from cembond_jax.calibration._calibrate import record_inputs
    from cembond_jax.calibration._model import prepare_data
    from cembond_jax.data import _make_reference as ref
    from cembond_jax.data import convert_samples

    table, _ = ref.draw_samples(int(seed), mass_res)
    conv = convert_samples(table, mass_resolution_g=mass_res)
    ic, st, meta = record_inputs(conv.ic, conv.strength, table, mass_resolution_g=mass_res,
                                 T_C=ref.T_C)
    return prepare_data(ic, st, R_mm=ref.R_MM, ic_sd_floor=meta["ic_sd_floor"])


def model_draws(data, priors, kw, params, n: int) -> list[dict]:
    """``n`` campaigns of observed values drawn from the likelihood's own sampler at
    ``params`` (the control of ``--generator model``), PRNG keys 1…n."""
    from numpyro import handlers

    from cembond_jax._jax import jax, jnp  # float64
    from cembond_jax.calibration._model import calibration_model, observed_values

    p = {k: jnp.full(len(data.series), v) if k == "sigma_Ic" else jnp.asarray(v)
         for k, v in params.items()}
    base = observed_values(data)

    @jax.jit
    def one(key):
        model = handlers.substitute(handlers.seed(calibration_model, key), p)
        tr = handlers.trace(model).get_trace(data, priors, observe=False, **kw)
        return {k: tr[k]["value"] for k in base if k in tr}

    return [base | {k: np.asarray(v) for k, v in one(jax.random.PRNGKey(i + 1)).items()}
            for i in range(n)]


def one_step(scores, info) -> dict:
    """Bias, width² and one-step z from the scores (n, P) and the information (P, P)."""
    np.linalg.cholesky(info)  # LinAlgError unless positive definite
    C = np.linalg.inv(info)
    sd = np.sqrt(np.diag(C))
    sandwich = np.diag(C @ np.cov(scores.T) @ C)
    return {"bias": C @ scores.mean(0) / sd, "bias_se": np.sqrt(sandwich / len(scores)) / sd,
            "width2": sandwich / sd**2, "z": scores @ C / sd, "sd": sd, "C": C}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="campaigns drawn (seeds 1..n)")
    ap.add_argument("--hessians", type=int, default=20,
                    help="campaigns whose Hessian makes the information")
    ap.add_argument("--config", default=None, help="a `cembond calibrate --config` file")
    ap.add_argument("--mass-resolution", type=float, default=None,
                    help="the balance (g, a power of ten; default the bundled 0.01 g)")
    ap.add_argument("--generator", choices=("reference", "model"), default="reference",
                    help="draw the campaigns from the bundled generator (default) or from "
                         "the likelihood itself (the control)")
    ap.add_argument("--json", default=None, type=Path, help="write the results here")
    args = ap.parse_args(argv)
    if args.n < 2 or not 1 <= args.hessians <= args.n:
        print("error: --n must be >= 2 and --hessians in 1..n", file=sys.stderr)
        return 2
    if args.json is not None and args.json.exists():
        print(f"error: {args.json}: exists (nothing written)", file=sys.stderr)
        return 2
    if args.json is not None and not args.json.parent.is_dir():
        print(f"error: {args.json.parent}: no such folder (nothing written)", file=sys.stderr)
        return 2
    from cembond_jax._errors import UserError
    from cembond_jax._io import atomic_write_text, strict_json
    from cembond_jax.calibration._calibrate import build_priors, load_config, run_config
    from cembond_jax.calibration._likelihood import clock_refinement
    from cembond_jax.calibration._model import observed_values
    from cembond_jax.data import _make_reference as ref

    mass_res = ref.MASS_RES_G if args.mass_resolution is None else args.mass_resolution
    if not (mass_res > 0 and math.log10(mass_res) == round(math.log10(mass_res))):
        print(f"error: --mass-resolution must be a power of ten (g), got {mass_res!r}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        cfg = run_config(load_config(args.config) if args.config else {})
        base = draw(ref.SEED, mass_res)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    th = truth(base.series)
    refine = cfg.clock_refine or clock_refinement(th["clock_sd"], cfg.clock_nodes)
    kw = {**cfg.model_kwargs(), "clock_refine": refine}
    if cfg.clock_nodes <= 1:
        th.pop("clock_sd")
    if not cfg.outliers:
        fixed = {"sigma_Ic": FIXED["sigma_Ic"]}
    else:
        fixed = dict(FIXED)
    priors = build_priors(None, None if base.unit != "kPa" else th["sigma_L_kPa"])
    if args.generator == "model":
        obs = [observed_values(base)] + model_draws(base, priors, kw, {**th, **fixed}, args.n)
    else:
        obs = [observed_values(base)] + [observed_values(draw(s, mass_res))
                                         for s in range(1, args.n + 1)]
    for o in obs:
        for k, v in o.items():
            if np.shape(v) != np.shape(obs[0][k]):
                print(f"error: campaign shapes differ at {k}", file=sys.stderr)
                return 2
    t_data = time.perf_counter() - t0
    try:
        res = run(base, th, fixed, kw, obs, args.hessians, priors)
    except np.linalg.LinAlgError:
        print(f"error: the information from {args.hessians} Hessian(s) is not positive "
              "definite: use more (--hessians)", file=sys.stderr)
        return 2
    res.update(settings={"n": args.n, "hessians": args.hessians, "config": args.config,
                         "generator": args.generator,
                         "mass_resolution_g": mass_res, "model": kw, "fixed": fixed,
                         "truth": {k: np.asarray(v).tolist() for k, v in th.items()},
                         "seeds": f"1..{args.n}", "bundled_seed": ref.SEED},
               data_s=round(t_data, 1), wall_s=round(time.perf_counter() - t0, 1),
               synthetic=True)
    report(res)
    if args.json is not None:  # strict JSON (a NaN as null), written atomically
        atomic_write_text(args.json, strict_json(res, indent=1) + "\n")
    return 0


def run(data, th, fixed, kw, obs, n_hess, priors) -> dict:
    """The scores of every campaign in ``obs`` (the first the bundled one) and the
    information, at the truth ``th`` (held: ``fixed``), and what :func:`one_step` makes."""
    from numpyro import handlers
    from numpyro.distributions.transforms import biject_to

    from cembond_jax._jax import jax, jnp  # float64
    from cembond_jax.calibration._model import calibration_model
    from cembond_jax.calibration._priors import numpyro_dist

    names = list(th)
    to = {k: biject_to(numpyro_dist(priors[k]).support) for k in names}
    u0 = {k: to[k].inv(jnp.asarray(th[k], float)) for k in names}
    held = {k: jnp.full(len(data.series), v) if k == "sigma_Ic" else jnp.asarray(v)
            for k, v in fixed.items()}

    def observed_sites(u, o):
        p = {**held, **{k: to[k](u[k]) for k in names}}
        model = handlers.substitute(handlers.seed(calibration_model, 0), p)
        tr = handlers.trace(model).get_trace(data, priors, obs=o, **kw)
        return {k: site for k, site in tr.items()
                if site["type"] == "sample" and site["is_observed"]}

    def loglik(u, o):
        return sum(jnp.sum(site["fn"].log_prob(site["value"]))
                   for site in observed_sites(u, o).values())

    def loglik_each(u, o):  # per strength sample (raw records: the only observed site)
        site = observed_sites(u, o)["samples_obs"]
        return site["fn"].log_prob(site["value"])

    stacked = {k: jnp.asarray(np.stack([o[k] for o in obs])) for k in obs[0]}
    scores = jax.jit(jax.vmap(jax.grad(loglik), in_axes=(None, 0)))(u0, stacked)
    sizes = [int(np.size(th[k])) for k in names]
    S = np.concatenate([np.asarray(scores[k]).reshape(len(obs), -1) for k in names], axis=1)
    hess = jax.jit(jax.hessian(loglik))
    H = []
    for i in range(1, n_hess + 1):
        h = hess(u0, {k: v[i] for k, v in stacked.items()})
        H.append(np.block([[np.asarray(h[a][b]).reshape(na, nb)
                            for b, nb in zip(names, sizes, strict=True)]
                           for a, na in zip(names, sizes, strict=True)]))
    info = -np.mean(H, axis=0)
    labels = [k if np.ndim(th[k]) == 0 else f"{k}[{s}]" for k in names
              for s in (data.series if np.ndim(th[k]) else [None])]
    os_ = one_step(S[1:], info)
    z0 = S[0] @ os_["C"] / os_["sd"]
    split = bundled_split(data, obs[0], labels, lambda u: jax.jacrev(loglik_each)(u, {
        k: jnp.asarray(v) for k, v in obs[0].items()}), u0, names, os_)
    for lab, sp in split.items():  # the samples' parts add up to the campaign's z
        assert abs(sp["z"] - z0[labels.index(lab)]) < 1e-3, lab  # (rounded to 3 decimals)
    phys = [j for j, lab in enumerate(labels) if lab.split("[")[0] in
            ("i_T", "k", "sigma_L_kPa", "D_mm2_per_h", "t_T_h")]
    covered = np.abs(os_["z"]) < 1.645
    counts = covered[:, phys].sum(1)
    return {
        "parameters": [
            {"parameter": lab, "bias_sd": float(os_["bias"][j]),
             "bias_se": float(os_["bias_se"][j]), "width2": float(os_["width2"][j]),
             "one_step_coverage": float(covered[:, j].mean()),
             "sd_one_campaign": float(os_["sd"][j]), "z_bundled": float(z0[j])}
            for j, lab in enumerate(labels)],
        "physical": len(phys),
        "covered_counts": {str(c): int((counts == c).sum()) for c in range(len(phys) + 1)
                           if (counts == c).any()},
        "all_covered_fraction": float(np.mean(counts == len(phys))),
        "bundled_covered": int((np.abs(z0[phys]) < 1.645).sum()),
        "bundled_split": split,
        "z_one_step": {"seeds": "1..n, in order", "labels": labels,
                       "z": np.round(os_["z"], 3).tolist()},
    }


def bundled_split(data, o, labels, jac, u0, names, os_) -> dict:
    """The bundled campaign's one-step z of each parameter beyond ±1.645 split into its
    samples' parts: by series, by drying time, the censored samples' (I_c = 1) part and
    the largest one sample's."""
    J = jac(u0)
    n = data.st_sigma.size
    per = np.concatenate([np.asarray(J[k]).reshape(n, -1) for k in names], axis=1)
    part = per @ os_["C"] / os_["sd"]  # (samples, parameters): they sum to z
    z = part.sum(0)
    t = data.times[data.st_tidx]
    cens = np.asarray(o["samples_obs"])[:, 0] >= 1.0
    out = {}
    for j, lab in enumerate(labels):
        if abs(z[j]) < 1.645:
            continue
        out[lab] = {
            "z": round(float(z[j]), 3),
            "by_series": {s: round(float(part[data.st_series == i, j].sum()), 3)
                          for i, s in enumerate(data.series)},
            "by_time_h": {f"{x:g}": round(float(part[t == x, j].sum()), 3)
                          for x in np.unique(t)},
            "censored": round(float(part[cens, j].sum()), 3),
            "largest_sample": round(float(part[np.argmax(np.abs(part[:, j])), j]), 3)}
    return out


def report(res: dict) -> None:
    s = res["settings"]
    seed = s["bundled_seed"]
    what = "the bundled generator" if s["generator"] == "reference" else "the likelihood itself"
    print(f"score at the truth over {s['n']} campaigns of {what} (SYNTHETIC), "
          f"information from {s['hessians']}; clock_refine {s['model']['clock_refine']}, "
          f"n_nodes {s['model']['n_nodes']}, balance {s['mass_resolution_g']:g} g; "
          f"{res['wall_s']:.0f} s")
    print(f"{'parameter':24s} {'bias/sd':>8s} {'± se':>6s} {'width²':>7s} {'1-step cov':>10s} "
          f"{f'z seed {seed}':>11s}")
    for r in res["parameters"]:
        print(f"{r['parameter']:24s} {r['bias_sd']:8.2f} {r['bias_se']:6.2f} {r['width2']:7.2f} "
              f"{r['one_step_coverage']:10.2f} {r['z_bundled']:11.2f}")
    print(f"of the {res['physical']} generator parameters, covered per campaign (one step): "
          + ", ".join(f"{c}: {n}" for c, n in res["covered_counts"].items())
          + f"; all {res['physical']}: {res['all_covered_fraction']:.2f} of campaigns; "
          f"the bundled campaign (seed {seed}): {res['bundled_covered']}")
    for lab, sp in res["bundled_split"].items():
        top = sorted(sp["by_series"].items(), key=lambda kv: -abs(kv[1]))[:3]
        print(f"seed {seed}, {lab} z {sp['z']:+.2f}: series " +
              ", ".join(f"{k} {v:+.2f}" for k, v in top) +
              f"; censored samples {sp['censored']:+.2f}; largest one sample "
              f"{sp['largest_sample']:+.2f}")


if __name__ == "__main__":
    sys.exit(main())
