"""A lab process the calibration model does not assume (issue 16), and a coverage study.

The generator is written apart from the likelihood on purpose. Each campaign draws its own
truth, then makes raw ``samples.csv`` records the way a lab does:

- every sample has its own drying clock (log-sd ``--clock-sd``, 5 %) and liquid content
  (2 % relative), on top of the series' nominal clock (``c ∝`` initial water, as in the
  bundled campaign);
- masses are read from a 0.01 g balance and loads from a 0.01 N press (rounded), so a
  sample that has lost its water shows I_c = 1 exactly after the conversion (clipped);
- 3 to 5 replicates per drying time, each weighed and crushed (so every I_c row is a mean
  of few samples with their sample sd);
- about 2.5 % of the samples break early (failure load × U(0.1, 0.5));
- the failure load scatters lognormally (log-sd 0.15) around the model.

The records go through the same conversion (:func:`cembond_jax.data.convert_samples`) and
the same calibration (:func:`cembond_jax.calibration.calibrate` on the raw records, as
``cembond calibrate`` does with a campaign's ``samples.csv``; ``--tables``: on the
replicate-mean tables instead; the CLI defaults unless ``--warmup/--draws/--chains`` say
otherwise) that a user runs. For each of ``i_T``, ``D``,
``t_T`` (per series) and ``k`` the study records whether the 90 % interval of
``summary.csv`` covers the truth, and reports the fraction with its 95 % Clopper–Pearson
band. All data here are SYNTHETIC.

Usage::

    python inference/lab_process.py [--n 100] [--seed 0] [--out inference/results/lab_coverage]

On many machines (issue 13): ``--campaigns DIR`` writes the campaigns as campaign folders
(``campaign.toml``, ``samples.csv``, ``truth.json``; SYNTHETIC on every file) instead of
calibrating them; ``cembond batch DIR --out RUNS`` calibrates them on Dask (resumable, a
failed job does not stop the others); ``--collect RUNS --campaigns DIR`` then computes the
same coverage from the jobs' ``summary.csv``::

    python inference/lab_process.py --n 100 --campaigns /tmp/lab
    cembond batch /tmp/lab --out /tmp/lab-runs [--config /tmp/lab/batch-config.toml]
    python inference/lab_process.py --collect /tmp/lab-runs --campaigns /tmp/lab --out DIR

``--merge EARLIER.json`` adds the campaigns of an earlier collect that have no finished job
in RUNS (a study continued on another machine, or after its run folders were lost).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

TIMES_H = (0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 18.0)
R_MM, HEIGHT_MM = 12.5, 17.0
W_L = (0.03, 0.05, 0.07)
RHO, PHI = 2.50, 0.60
MASS_RES_G, LOAD_RES_N = 0.01, 0.01
LOAD_LOG_SD = 0.15


def draw_truth(rng) -> dict:
    """The campaign's parameters at the reference water (w_L = 5 %)."""
    return {"i_T": float(rng.uniform(0.85, 0.95)), "k": float(rng.uniform(20.0, 60.0)),
            "D_ref": float(math.exp(rng.uniform(math.log(10.0), math.log(40.0)))),
            "t_T_ref": float(rng.uniform(5.0, 12.0))}


def lab_campaign(seed: int, *, clock_sd: float = 0.05, broken: float = 0.025,
                 mass_res: float = MASS_RES_G, rounding: str = "balance"):
    """Raw records of one synthetic campaign and the truth per series (``mass_res``: the
    balance's resolution in g; the random draws do not depend on it). ``rounding =
    "gaussian"`` replaces the rounding of the final weighing by a Gaussian error of the
    same variance for the loss, ``δ²/6`` (a diagnostic: the shape of the error without its
    discreteness; extra draws from a second stream, the rest unchanged)."""
    from cembond_jax import Grains, Packing, Params, sigma_L_kPa, simulate
    from cembond_jax.data import SampleTable, nacl_solubility
    from cembond_jax.data._make_reference import gaussian_final_mass

    rng = np.random.default_rng(seed)
    truth = draw_truth(rng)
    vol = math.pi * (R_MM / 10) ** 2 * (HEIGHT_MM / 10)

    def water(m, w):
        return w * m / (1.0 + nacl_solubility(20.0))

    water_ref = water(PHI * vol * RHO, 0.05)
    rows = [(w, t) for w in W_L for t in TIMES_H for _ in range(int(rng.integers(3, 6)))]
    n = len(rows)
    w_nom = np.array([r[0] for r in rows])
    t = np.array([r[1] for r in rows])
    m_grains = PHI * vol * RHO * (1 + 0.005 / PHI * rng.standard_normal(n))
    w_true = w_nom * (1 + 0.02 * rng.standard_normal(n))
    wat = water(m_grains, w_true)
    clock = wat / water_ref * np.exp(clock_sd * rng.standard_normal(n))
    params = Params(i_T=truth["i_T"], D=truth["D_ref"], t_T=truth["t_T_ref"], k=truth["k"],
                    R=R_MM)
    sim = simulate(params, t / clock)  # same dimensionless history on each sample's clock
    I_c, ratio = np.asarray(sim.I_c), np.asarray(sim.sigma_ratio)
    sigma_L = float(sigma_L_kPa(Packing(grains=Grains.sieve(0.4, 0.8))))
    area = math.pi * (2 * R_MM) ** 2 / 4
    F = ratio * sigma_L * 1e-3 * area * np.exp(LOAD_LOG_SD * rng.standard_normal(n))
    bad = rng.random(n) < broken
    F[bad] *= rng.uniform(0.1, 0.5, bad.sum())

    def rec(x, res):
        return np.maximum(np.round(x / res) * res, res)

    series = np.array([f"w{round(w * 100)}" for w in w_nom])
    m_initial = m_grains + w_true * m_grains
    if rounding == "balance":
        m_final = rec(m_initial - I_c * wat, mass_res)
    else:  # the loss exact up to a Gaussian error of the rounding's variance δ²/6
        m_final = gaussian_final_mass(rec(m_initial, mass_res), I_c * wat, mass_res, seed)
    table = SampleTable(
        sample_id=np.array([f"S{j + 1:04d}" for j in range(n)]), series=series, t_h=t,
        m_grains_g=rec(m_grains, mass_res), w_L=np.round(w_true, 5),
        m_initial_g=rec(m_initial, mass_res), m_final_g=m_final,
        F_N=rec(F, LOAD_RES_N), diameter_mm=np.full(n, 2 * R_MM), T_C=np.full(n, 20.0),
        line=np.arange(n) + 2, source=f"lab-process seed {seed} (SYNTHETIC)")
    per_series = {}
    for w in W_L:
        c = water(PHI * vol * RHO, w) / water_ref
        per_series[f"w{round(w * 100)}"] = {"D": truth["D_ref"] / c,
                                           "t_T": truth["t_T_ref"] * c}
    return table, {**truth, "series": per_series, "n_samples": n, "n_broken": int(bad.sum()),
                   "mass_resolution_g": mass_res, "rounding": rounding}


def parameters_of(truth) -> dict[str, tuple[str, float]]:
    """``summary.csv`` name → (group, true value) of the parameters the study checks: i_T, k
    and each series' D and t_T."""
    out = {"i_T": ("i_T", truth["i_T"]), "k": ("k", truth["k"])}
    for s, v in truth["series"].items():
        out[f"D_mm2_per_h[{s}]"] = ("D", v["D"])
        out[f"t_T_h[{s}]"] = ("t_T", v["t_T"])
    return out


def _draws(posterior, name: str) -> np.ndarray:
    """The draws of a ``summary.csv`` name (``var`` or ``var[coord]``) in an ArviZ group,
    flattened in (chain, draw) order."""
    var, _, coord = name.partition("[")
    x = posterior[var]
    if coord:
        dim = next(d for d in x.dims if d not in ("chain", "draw"))
        x = x.sel({dim: coord.rstrip("]")})
    return np.asarray(x.transpose("chain", "draw")).ravel()


def check(summary, name: str, value: float, idata=None) -> dict:
    """One parameter against its true ``value``: the posterior mean and sd and the 90 %
    interval of ``summary`` (a DataFrame indexed by name), ``z = (mean − truth)/sd`` (a bias
    shows as z of one sign across campaigns, an interval too narrow as |z| large), whether
    the interval covers the truth, and with the draws of ``idata`` (ArviZ) the posterior CDF
    at the truth (PIT): uniform on (0, 1) over campaigns when the intervals are right,
    whatever the shape of each posterior (unlike z). Where the chains found several modes
    the PIT weighs the draws by mode as the summary does (eq. W2). A posterior of sd 0
    (chains that never moved) has no z: it is NaN, and :func:`summarise` counts it apart."""
    r = summary.loc[name]
    lo, hi, mean, sd = (float(r[c]) for c in ("hdi_5%", "hdi_95%", "mean", "sd"))
    z = (mean - value) / sd if sd > 0 else math.nan
    out = {"parameter": name, "truth": float(value), "mean": mean, "sd": sd, "lo90": lo,
           "hi90": hi, "z": z, "covered": bool(lo <= value <= hi)}
    if idata is not None:
        out["pit"] = pit(idata, name, value)
    return out


def pit(idata, name: str, value: float) -> float:
    """The posterior CDF at ``value`` of a ``summary.csv`` name, the draws weighed by mode
    where the chains found several (eq. W2), as the summary weighs them."""
    from cembond_jax.calibration._arviz import draw_weights

    below = _draws(idata.posterior, name) < value
    w = draw_weights(idata)
    return float(np.mean(below) if w is None else np.sum(w * below))


def checks(summary, truth, idata=None) -> dict:
    """:func:`check` of every parameter of :func:`parameters_of`, grouped: ``{"covers":
    {group: [bool, …]}, "z": {…}}`` and, with ``idata``, ``"pit"``."""
    rows = summary.set_index("parameter") if "parameter" in summary.columns else summary
    groups = ("i_T", "k", "D", "t_T")
    out = {"covers": {g: [] for g in groups}, "z": {g: [] for g in groups}}
    if idata is not None:
        out["pit"] = {g: [] for g in groups}
    for name, (group, value) in parameters_of(truth).items():
        c = check(rows, name, value, idata)
        out["covers"][group].append(c["covered"])
        out["z"][group].append(c["z"])
        if idata is not None:
            out["pit"][group].append(c["pit"])
    return out


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    from scipy import stats

    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def summarise(records, settings) -> dict:
    """Coverage per parameter (with its 95 % Clopper–Pearson band) over ``records``."""
    result = {"settings": settings, "synthetic": True, "coverage": {}}
    for name in ("i_T", "D", "t_T", "k"):
        hits = [h for r in records for h in r["covers"][name]]
        k, n = sum(hits), len(hits)
        every_z = [v for r in records for v in r.get("z", {}).get(name, [])]
        z = [v for v in every_z if v is not None and math.isfinite(v)]
        result["coverage"][name] = {"covered": k, "of": n, "fraction": k / max(n, 1),
                                    "band95": clopper_pearson(k, n),
                                    "mean_z": float(np.mean(z)) if z else None,
                                    "sd_z": float(np.std(z)) if z else None,
                                    "z_undefined": len(every_z) - len(z)}
        u = np.array([v for r in records for v in r.get("pit", {}).get(name, [])])
        if u.size:  # expected: 0.10 outside the central 90 %, 0.50 inside the central 50 %
            result["coverage"][name].update(
                {"pit_outside_central90": float(np.mean((u < 0.05) | (u > 0.95))),
                 "pit_inside_central50": float(np.mean((u > 0.25) & (u < 0.75))),
                 "pit_sd": float(np.std(u))})  # 1/√12 = 0.289 for a uniform
    # the clock refinement each calibration chose (eq. L1): paired studies compare like
    # with like only where it agrees; None for runs made before clock_refine existed
    refine = [r.get("clock_refine") for r in records]
    result["clock_refine_counts"] = {str(v): refine.count(v) for v in sorted(
        set(refine), key=lambda v: -1 if v is None else v)}
    result["campaigns"] = records
    return result


def write_result(result, out: Path) -> None:
    from cembond_jax._io import atomic_write_text, strict_json

    out.mkdir(parents=True, exist_ok=True)  # strict JSON: a NaN z (sd 0) is null
    atomic_write_text(out / "lab_coverage.json", strict_json(result, indent=1) + "\n")


SYNTHETIC_LINE = ("SYNTHETIC DATA, not measurements: a lab-process campaign of "
                  "inference/lab_process.py (seed {seed}), generated from the project's model.")


def write_campaign(folder: Path, seed: int, table, truth: dict) -> None:
    """One generated campaign as a campaign folder that ``cembond calibrate --campaign``
    reads the way :func:`main` calibrates it in-process (raw records, the same metadata)."""
    from cembond_jax.data import write_samples

    res = truth.get("mass_resolution_g", MASS_RES_G)
    # the Gaussian variant's final masses are off the balance's grid: written to 1e-9 g
    exact = {} if truth.get("rounding", "balance") == "balance" else {"m_final_g": 9}
    folder.mkdir(parents=True)
    line = SYNTHETIC_LINE.format(seed=seed)
    toml = [f"# {line}", f'name = "lab-process-{seed}"', "synthetic = true",
            f'description = "{line}"', "d_min_mm = 0.4", "d_max_mm = 0.8",
            f"R_mm = {R_MM}", f"height_mm = {HEIGHT_MM}", "T_C = 20.0",
            f"mass_resolution_g = {res}", f"load_resolution_N = {LOAD_RES_N}", "",
            "[files]", 'samples = "samples.csv"']
    (folder / "campaign.toml").write_text("\n".join(toml) + "\n")
    write_samples(table, folder / "samples.csv", header=[line], mass_resolution_g=res,
                  decimals={"F_N": 2, "w_L": 5, "diameter_mm": 2, "T_C": 1, **exact})
    (folder / "truth.json").write_text(json.dumps(
        {"synthetic": True, "note": line, "seed": seed, **truth}, indent=1, default=float) + "\n")


def write_campaigns(args, model: dict) -> None:
    """``--campaigns DIR``: write the campaigns for ``cembond batch`` instead of running them."""
    root = Path(args.campaigns)
    if root.exists() and any(root.iterdir()):
        raise SystemExit(f"error: {root}: exists and is not empty (nothing written)")
    for i in range(args.n):
        seed = args.seed * 100_000 + i
        table, truth = lab_campaign(seed, clock_sd=args.clock_sd, broken=args.broken,
                                    mass_res=args.mass_resolution,
                                    rounding=args.rounding)
        write_campaign(root / f"c{seed}", seed, table, truth)
    opts = ""
    if model:
        cfg = root / "batch-config.toml"
        cfg.write_text("[model]\n" + "".join(
            f"{k} = {str(v).lower() if isinstance(v, bool) else v}\n" for k, v in model.items()))
        opts = f" --config {cfg}"
    sampler = "".join(f" --{k} {getattr(args, k)}" for k in ("chains", "warmup", "draws"))
    print(f"wrote {args.n} SYNTHETIC campaigns to {root}; next:\n"
          f"  cembond batch {root} --out RUNS{opts}{sampler}\n"
          f"  python inference/lab_process.py --collect RUNS --campaigns {root} --out DIR")


def _generator_truth(truth: dict) -> dict:
    """A campaign's truth without what ``write_campaign`` adds to ``truth.json`` (the
    labels and the seed), so that in-process records and batch records compare alike."""
    return {k: v for k, v in truth.items() if k not in ("synthetic", "note", "seed")}


def _read_truth(f: Path) -> dict:
    try:
        truth = json.loads(f.read_text())
        int(truth["seed"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"error: {f}: not a campaign's truth.json ({exc!r})") from None
    return truth


def collect(args) -> dict:
    """``--collect RUNS --campaigns DIR``: coverage from the batch's output folders."""
    import arviz
    import pandas as pd

    root, runs = Path(args.campaigns), Path(args.collect)
    records, missing, truths = [], [], {}
    for truth_file in sorted(root.glob("*/truth.json")):
        name = truth_file.parent.name
        truth = _read_truth(truth_file)
        truths[truth["seed"]] = (name, _generator_truth(truth))  # for --merge
        summary, run_json = runs / name / "summary.csv", runs / name / "run.json"
        if not (summary.is_file() and run_json.is_file()):
            missing.append(name)
            continue
        sm = pd.read_csv(summary, index_col=0)
        info = json.loads(run_json.read_text())
        diag = info.get("diagnostics", {})
        nc = runs / name / "posterior.nc"
        idata = arviz.from_netcdf(nc) if nc.is_file() else None
        records.append({"seed": truth["seed"], "truth": truth,
                        **checks(sm, truth, idata), "wall_s": info.get("wall_s"),
                        "clock_refine": info.get("clock_refine"),
                        **{k: diag.get(k) for k in ("divergences", "max_r_hat",
                                                    "min_ess_bulk")}})
    merged = []
    if args.merge:  # an earlier collect's campaigns (its run folders may be gone)
        mfile = Path(args.merge)
        try:
            earlier = json.loads(mfile.read_text())["campaigns"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"error: --merge {mfile}: not a lab_coverage.json ({exc})") from None
        have = {r["seed"] for r in records}
        for i, r in enumerate(earlier):
            if not (isinstance(r, dict) and isinstance(r.get("truth"), dict)
                    and isinstance(r.get("seed"), int)):
                raise SystemExit(f"error: --merge {mfile}: campaigns[{i}] has no seed and "
                                 "truth (not a lab_coverage.json record)")
            known, truth = truths.get(r["seed"], (None, None))
            if known is None:
                raise SystemExit(f"error: --merge {mfile}: campaign seed {r['seed']} is not "
                                 f"among the campaigns in {root}")
            if truth != _generator_truth(r["truth"]):
                raise SystemExit(f"error: --merge {mfile}: the truth of seed {r['seed']} "
                                 f"differs from {root / known / 'truth.json'} (another "
                                 "generator or seed)")
            if r["seed"] not in have:  # a job finished here replaces the earlier record
                records.append(r)
                merged.append(known)
                have.add(r["seed"])  # (and a seed twice in the earlier file counts once)
        missing = [m for m in missing if m not in merged]
        records.sort(key=lambda r: r["seed"])
    if not records:
        raise SystemExit(f"error: {runs}: no finished job for the campaigns in {root}")
    settings = {**vars(args), "missing_jobs": missing, "merged_jobs": sorted(merged)}
    return summarise(records, settings)


def report(result) -> None:
    for name, c in result["coverage"].items():
        print(f"{name}: {c['covered']}/{c['of']} = {c['fraction']:.2f} of the 90 % intervals "
              f"cover the truth (95 % band {c['band95'][0]:.2f}–{c['band95'][1]:.2f})")


def study_run(user_config: dict, args, model: dict, seed: int):
    """The RunConfig of one in-process calibration: the ``--config`` file's [sampler] and
    [model] keys as ``cembond calibrate --config`` reads them, this script's sampler options
    and model options (where given) winning."""
    from cembond_jax.calibration._calibrate import run_config

    return run_config(user_config, chains=args.chains, warmup=args.warmup, draws=args.draws,
                      seed=seed % (2**31 - 1), progress_bar=False, **model)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="campaigns")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--clock-sd", type=float, default=0.05)
    ap.add_argument("--broken", type=float, default=0.025)
    ap.add_argument("--mass-resolution", type=float, default=MASS_RES_G,
                    help="balance resolution in g (default 0.01; a power of ten)")
    ap.add_argument("--rounding", choices=("balance", "gaussian"), default="balance",
                    help="gaussian: the final weighing's rounding replaced by a Gaussian error "
                         "of the same variance (a diagnostic)")
    ap.add_argument("--tables", action="store_true",
                    help="calibrate on the replicate-mean tables instead of the raw records")
    ap.add_argument("--clock-nodes", type=int, default=None,
                    help="Gauss-Hermite nodes of the sample clocks (default: the CLI's)")
    ap.add_argument("--clock-refine", type=int, default=None,
                    help="parts per gap of the clock curves' nodes (default: the CLI's 0, "
                         "chosen per campaign; pin it so that paired studies compare one "
                         "model)")
    ap.add_argument("--no-outliers", action="store_true",
                    help="without the outlier component of the strength likelihood")
    ap.add_argument("--config", default=None,
                    help="a `cembond calibrate --config` TOML: its [priors], [sampler] and "
                         "[model] as the CLI reads them, this script's --chains/--warmup/"
                         "--draws and the model options given here winning (in-process runs "
                         "only: with --campaigns pass it to `cembond batch --config`)")
    ap.add_argument("--out", default="inference/results/lab_coverage")
    ap.add_argument("--campaigns", default=None,
                    help="write the campaigns here for `cembond batch` (or, with --collect, "
                         "read their truth from here)")
    ap.add_argument("--rounding-components", type=int, default=None,
                    help="[model] rounding_components of the calibrations (eq. L7; default 1: "
                         "one Gaussian for the balance's rounding)")
    ap.add_argument("--collect", default=None,
                    help="coverage from this `cembond batch` output folder")
    ap.add_argument("--merge", default=None, metavar="JSON",
                    help="with --collect: also count the campaigns of this earlier "
                         "lab_coverage.json that have no finished job in the folder (a study "
                         "spread over machines or sessions; their truth must match; their "
                         "sampler and model settings are not checked: keep them the same)")
    args = ap.parse_args(argv)
    model = {k: v for k, v in (("clock_nodes", args.clock_nodes),
                               ("clock_refine", args.clock_refine),
                               ("rounding_components", args.rounding_components),
                               ("outliers", False if args.no_outliers else None))
             if v is not None}
    if args.merge and not args.collect:
        raise SystemExit("error: --merge goes with --collect (nothing written)")
    if args.collect:
        if not args.campaigns:
            raise SystemExit("error: --collect needs --campaigns (the folder of truth.json)")
        result = collect(args)
        write_result(result, Path(args.out))
        n_miss = len(result["settings"]["missing_jobs"])
        n_merged = len(result["settings"]["merged_jobs"])
        print(f"{len(result['campaigns']) - n_merged} finished jobs"
              + (f" and {n_merged} campaigns from --merge" if n_merged else "")
              + f", {n_miss} missing or failed")
        report(result)
        return
    if args.campaigns:
        if args.config:
            raise SystemExit("error: --config with --campaigns: give it to `cembond batch "
                             "--config` instead (nothing written)")
        write_campaigns(args, model)
        return
    from cembond_jax import UserError
    from cembond_jax.calibration import load_config

    try:
        user_config = load_config(args.config) if args.config else {}
    except UserError as exc:
        raise SystemExit(f"error: {exc}") from None

    import warnings

    from cembond_jax.calibration import calibrate, configure_devices, record_inputs
    from cembond_jax.data import convert_samples

    try:
        study_run(user_config, args, model, args.seed)  # refused before any work
    except UserError as exc:
        raise SystemExit(f"error: {exc}") from None
    configure_devices(args.chains)
    records, t0 = [], time.perf_counter()
    for i in range(args.n):
        seed = args.seed * 100_000 + i
        table, truth = lab_campaign(seed, clock_sd=args.clock_sd, broken=args.broken,
                                    mass_res=args.mass_resolution,
                                    rounding=args.rounding)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            conv = convert_samples(table, mass_resolution_g=args.mass_resolution)
            # what `cembond calibrate` does with a campaign's samples.csv (raw records)
            ic, st, extra = (record_inputs(conv.ic, conv.strength, table,
                                           mass_resolution_g=args.mass_resolution)
                             if not args.tables else (conv.ic, conv.strength, {}))
            run = study_run(user_config, args, model, seed)
            try:
                cal = calibrate(ic, st, metadata={"R_mm": R_MM, "T_C": 20.0, "d_min_mm": 0.4,
                                                  "d_max_mm": 0.8, **extra}, run=run,
                                config=user_config, predictive=False)
            except UserError as exc:  # the campaigns before it are in OUT already
                raise SystemExit(f"error: campaign seed {seed}: {exc}") from None
        rec = {"seed": seed, "truth": truth, **checks(cal.summary, truth, cal.idata),
               "wall_s": cal.result.wall_s, "clock_refine": int(cal.attrs["clock_refine"]),
               **{k: cal.numbers[k] for k in ("divergences", "max_r_hat", "min_ess_bulk")}}
        records.append(rec)
        write_result(summarise(records, vars(args)), Path(args.out))  # partial results
        print(f"campaign {i + 1}/{args.n}: {rec['covers']} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)

    result = summarise(records, vars(args))
    write_result(result, Path(args.out))
    report(result)


if __name__ == "__main__":
    main()
