"""Leave-one-series-out validation of the conditions hierarchy (issue 11 item 5).

For each held-out series of a campaign (default: the bundled SYNTHETIC conditions
campaign, 24 series), the study

1. writes a copy of the campaign without that series (``campaign.toml`` without its
   ``[series.X]`` and ``[generator.series.X]`` tables, every data file without its rows;
   everything else byte for byte) and remembers the series' conditions and raw records
   (``heldout.json``);
2. calibrates the copy with ``[model] hierarchy = "conditions"`` (the calibrate command's
   own loaders and :func:`cembond_jax.calibration.calibrate`, in-process, one at a time;
   sampler and grid as the recovery study of docs/calibration.md §10);
3. predicts the held-out series as a **new series** at its conditions (eq. H4: a new series
   effect per draw, :func:`~cembond_jax.calibration.internal.new_series_posterior`, the path
   of ``cembond predict --condition``) and draws the **posterior predictive of its actual
   records** through the calibration's own measurement model (``calibration_model`` with
   the new series' ``D``, ``t_T`` per draw: the drying clock per sample (eq. L1), the
   clipping of a measured I_c at 1 (L2), the I_c noise and the strength mixture (L3–L4));
   the replicate noise ``sigma_Ic`` of the new series is borrowed, per draw, from the
   calibrated series of the same material with the nearest water content, then the nearest
   temperature and humidity (the rule of ``design --objective next-experiment`` for a new
   condition, with a tie-break: the balance floor in I_c units scales with the water), and
   its balance-resolution floor is its own (it follows from its samples' prepared water,
   known before drying);
4. scores each record's measured I_c and ln σ by its randomised PIT
   ``u = P(Y < y) + V·P(Y = y)``, ``V ~ U(0, 1)`` (a measured I_c clipped at 1 ties with
   the predictive draws clipped there; the uniforms seeded per series): the record lies
   inside the central ``p`` predictive interval when ``|u − ½| ≤ p/2``. Fractions inside
   the 50 % and 90 % intervals per series and pooled (I_c, ln σ and both), with 95 %
   Clopper–Pearson bands; records of one series share its effect and noise, so the pooled
   band is optimistic and the spread of the per-series fractions is reported beside it.

All data here are SYNTHETIC.

Usage (in-process, sequential; resumable: a finished run folder is reused)::

    python inference/leave_one_series_out.py [--series A,B,...] [--chains 2 --warmup 250
        --draws 250 --seed 1] [--work DIR] [--out inference/results/leave_one_series_out]

On many machines (``cembond batch``, as ``inference/lab_process.py``)::

    python inference/leave_one_series_out.py --campaigns /tmp/loso [--series ...]
    cembond batch /tmp/loso --out /tmp/loso-runs --config /tmp/loso/batch-config.toml \\
        --chains 2 --warmup 250 --draws 250 --seed 1 --no-figures
    python inference/leave_one_series_out.py --collect /tmp/loso-runs --campaigns /tmp/loso
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_process import clopper_pearson  # noqa: E402

LEVELS = (0.5, 0.9)
OBSERVABLES = ("I_c", "log_sigma")
HELDOUT_FILE = "heldout.json"
CONFIG_FILE = "batch-config.toml"
SYNTHETIC_NOTE = ("SYNTHETIC DATA, not measurements: a leave-one-series-out copy made by "
                  "inference/leave_one_series_out.py")
_HEADER = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")


# --------------------------------------------------------------------------- the copies


def _drop_tables(text: str, names: set[str]) -> str:
    """``text`` (TOML) without the tables whose header key is in ``names`` (each table runs
    from its header to the next header); every other line unchanged."""
    out, skip = [], False
    for line in text.splitlines(keepends=True):
        m = _HEADER.match(line)
        if m:
            skip = m.group(1).strip() in names
        if not skip:
            out.append(line)
    return "".join(out)


def _drop_rows(path: Path, series: str) -> tuple[str, int]:
    """The text of a campaign CSV without the data rows of ``series`` (comments, header and
    the other rows unchanged) and how many rows were dropped."""
    from cembond_jax.data._read import read_csv_rows

    _, header, rows = read_csv_rows(path)
    col = header.index("series")
    drop = {ln for ln, cells in rows if cells[col].strip() == series}
    lines = path.read_text(encoding="utf-8-sig").splitlines(keepends=True)
    return "".join(x for i, x in enumerate(lines, start=1) if i not in drop), len(drop)


def write_heldout_campaign(source, dest, series: str) -> dict:
    """Write campaign ``source`` without ``series`` into the new folder ``dest``.

    ``campaign.toml`` loses the ``[series.<series>]`` and ``[generator.series.<series>]``
    tables (a comment line is added at the top), each file of ``[files]`` the rows of
    ``series``; the rest is copied byte for byte. The copy is read back and checked: its
    metadata equal the source's minus the series' tables. Returns what ``heldout.json``
    records (the series, its conditions, its raw records, the source folder).
    """
    from cembond_jax._errors import UserError
    from cembond_jax.calibration._cli import load_inputs
    from cembond_jax.data import read_metadata, series_conditions

    src, dst = Path(source), Path(dest)
    meta, files = read_metadata(src)
    if series not in (meta.get("series") or {}):
        raise UserError(f"{src}: series {series!r} is not declared (declared: "
                        f"{', '.join(meta.get('series') or {})})")
    toml_text = (src / "campaign.toml").read_text(encoding="utf-8")
    new = _drop_tables(toml_text, {f"series.{series}", f'series."{series}"',
                                   f"generator.series.{series}",
                                   f'generator.series."{series}"'})
    texts = {"campaign.toml": f"# {SYNTHETIC_NOTE}: series {series} left out of "
                              f"{src.name}\n" + new}
    for kind, p in files.items():
        texts[p.name], n = _drop_rows(p, series)
        if n == 0:
            raise UserError(f"{p}: no rows of series {series} ({kind})")
    dst.mkdir(parents=True)
    for name, text in texts.items():
        (dst / name).write_text(text, encoding="utf-8")
    got, _ = read_metadata(dst)
    want = {k: v for k, v in meta.items() if k != "files"}
    want["series"] = {s: c for s, c in want["series"].items() if s != series}
    if "generator" in want and series in want["generator"].get("series", {}):
        want["generator"] = {**want["generator"], "series": {
            s: c for s, c in want["generator"]["series"].items() if s != series}}
    if got != want:
        raise UserError(f"{dst}/campaign.toml: the copy does not mean the source minus "
                        f"series {series} (a table header the copier did not recognise)")
    # the held-out series' own records, as the calibration reads them (raw records first)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, st, full, _ = load_inputs(str(src), None, None, None, None)
    m = np.asarray(st.series).astype(str) == series
    cond = series_conditions(meta, [series])[series]
    info = {"synthetic": bool(meta.get("synthetic", False)), "note": SYNTHETIC_NOTE,
            "series": series, "source": str(src.resolve()), "conditions": cond,
            "records": full.get("records", "tables"),
            "ic_sd_floor": float((full.get("ic_sd_floor") or {}).get(series, 0.0)),
            "t_h": np.asarray(st.t_h, float)[m].tolist(),
            "I_c": np.asarray(st.I_c, float)[m].tolist(),
            "sigma": np.asarray(st.sigma, float)[m].tolist(),
            "n": np.asarray(st.n, float)[m].tolist(), "unit": st.unit,
            "R_mm": float(meta.get("R_mm", 12.5)),
            "d_min_mm": meta.get("d_min_mm"), "d_max_mm": meta.get("d_max_mm")}
    (dst / HELDOUT_FILE).write_text(json.dumps(info, indent=1) + "\n")
    return info


def config_text(args) -> str:
    """The calibration config every held-out copy runs with (the recovery study's)."""
    return ("# leave-one-series-out (inference/leave_one_series_out.py)\n"
            f"[sampler]\ninit_candidates = {args.init_candidates}\n"
            f"init_steps = {args.init_steps}\n\n"
            f'[model]\nhierarchy = "conditions"\nn_nodes = {args.n_nodes}\n'
            f"clock_nodes = {args.clock_nodes}\n")


def write_campaigns(args, root: Path, names: list[str]) -> list[Path]:
    """The held-out copies ``root/<series>`` and ``root/batch-config.toml``; existing copies
    are kept (a rerun resumes)."""
    root.mkdir(parents=True, exist_ok=True)
    cfg = root / CONFIG_FILE
    text = config_text(args)
    if cfg.exists() and cfg.read_text() != text:
        raise SystemExit(f"error: {cfg}: written with other settings; use another folder")
    cfg.write_text(text)
    out = []
    for s in names:
        d = root / s
        if not (d / HELDOUT_FILE).is_file():
            write_heldout_campaign(args.campaign, d, s)
        out.append(d)
    return out


# --------------------------------------------------------------------------- prediction


def nearest_series(hier: dict, cond: dict) -> str:
    """The calibrated series whose replicate noise a new series at ``cond`` borrows: same
    material, nearest water content, then nearest temperature and humidity."""
    ser = hier["series"]
    same = [s for s, c in ser.items() if c["material"] == cond["material"]] or list(ser)
    return min(same, key=lambda s: (abs(ser[s]["w_L"] - cond["w_L"]),
                                    abs(ser[s]["T_C"] - cond["T_C"]),
                                    abs(ser[s]["RH"] - cond["RH"])))


def heldout_predictive(post, info: dict, *, seed: int = 0) -> dict:
    """Posterior predictive draws of the held-out records ``info`` (``heldout.json``) from a
    posterior without them: ``{"I_c": (n, m), "sigma": (n, m), "loglik": (n, m),
    "noise_from": series}``.

    Per draw, the new series' ``D``, ``t_T`` come from the map at its conditions with a new
    series effect (eq. H4, :func:`new_series_posterior`); the records are then drawn by
    :func:`~cembond_jax.calibration._model.calibration_model` (independent-series form, one
    series, every site substituted by the draw), i.e. by the calibration's own likelihood
    (eqs. L1–L4) — its ``sample`` for the predictive, its ``log_prob`` for the pointwise
    log predictive density.
    """
    import dataclasses

    import jax

    from cembond_jax.calibration._calibrate import (
        _loglik_and_predictive,
        empty_ic,
        model_inputs,
    )
    from cembond_jax.calibration._runner import RunConfig
    from cembond_jax.calibration.internal import new_series_posterior
    from cembond_jax.data import StrengthTable

    hier = post.hierarchy
    c = info["conditions"]
    cond = {k: (str(c[k]) if k == "material" else float(c[k]))
            for k in ("T_C", "RH", "flow", "w_L", "R_mm", "material")}
    new = new_series_posterior(post, [cond], seed=seed)
    src = nearest_series(hier, cond)
    j = post.series_index(src)
    m = len(info["t_h"])
    name = info["series"]
    st = StrengthTable(I_c=np.asarray(info["I_c"], float), sigma=np.asarray(info["sigma"], float),
                       unit=info["unit"], sigma_sd=np.full(m, np.nan),
                       t_h=np.asarray(info["t_h"], float), n=np.asarray(info["n"], float),
                       series=np.array([name] * m), source="heldout")
    meta = {"R_mm": info["R_mm"], "ic_sd_floor": {name: info["ic_sd_floor"]},
            **{k: info[k] for k in ("d_min_mm", "d_max_mm") if info.get(k) is not None}}
    data, priors, _, _ = model_inputs(empty_ic(), st, metadata=meta, config={},
                                      surface="dirichlet", hierarchy="independent")
    rc = json.loads(post.attrs["run_config"]) if isinstance(post.attrs.get("run_config"), str) \
        else dict(post.attrs.get("run_config", {}))
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    run = RunConfig(**{"clock_refine": 1, **{k: v for k, v in rc.items() if k in fields},
                       "hierarchy": "independent", "progress_bar": False})  # 1: runs before it
    flat = {"i_T": post.i_T, "D_mm2_per_h": new.D, "t_T_h": new.t_T, "k": post.k,
            "sigma_Ic": post.noise["sigma_Ic"][:, j:j + 1]}
    if post.sigma_L is not None:
        flat["sigma_L_kPa"] = post.sigma_L
    for k in ("sigma_log", "clock_sd", "outlier_frac"):
        if k in post.noise:
            flat[k] = post.noise[k]
    ll, pp, _ = _loglik_and_predictive(data, priors, run.model_kwargs(), flat,
                                       jax.random.PRNGKey(seed))
    return {"I_c": np.asarray(pp["Ic_sample_obs"], float),
            "sigma": np.asarray(pp["sigma_obs"], float),
            "loglik": np.asarray(ll["samples_obs"], float), "noise_from": src}


# --------------------------------------------------------------------------- coverage


def pit(draws, obs, rng) -> np.ndarray:
    """Randomised PIT of each observation among its predictive draws: ``draws`` (n, m),
    ``obs`` (m,) → ``u`` (m,), ``P(Y < y) + V·P(Y = y)`` with ``V ~ U(0, 1)`` (exact ties:
    a measured I_c clipped at 1 against draws clipped there)."""
    draws, obs = np.asarray(draws, float), np.asarray(obs, float)
    below = (draws < obs[None, :]).mean(axis=0)
    tie = (draws == obs[None, :]).mean(axis=0)
    return below + rng.uniform(size=obs.shape) * tie


def inside(u, level: float) -> np.ndarray:
    """Whether each PIT value lies in the central ``level`` interval."""
    return np.abs(np.asarray(u, float) - 0.5) <= level / 2


def _fraction(hits) -> dict:
    hits = np.asarray(hits, bool).ravel()
    k, n = int(hits.sum()), int(hits.size)
    return {"inside": k, "of": n, "fraction": k / n if n else float("nan"),
            "band95": list(clopper_pearson(k, n)) if n else [float("nan")] * 2}


def coverage(pits: dict) -> dict:
    """Fractions inside the central 50 % and 90 % intervals from per-series PIT values
    ``{series: {"I_c": (m,), "log_sigma": (m,)}}``: per series, pooled (with 95 %
    Clopper–Pearson bands) and the spread of the per-series fractions."""
    out = {"per_series": {}, "pooled": {}, "spread": {}}
    for s, u in pits.items():
        row = {}
        for lev in LEVELS:
            key = f"{round(100 * lev)}"
            for ob in OBSERVABLES:
                row[f"{ob}_{key}"] = _fraction(inside(u[ob], lev))
            row[f"both_{key}"] = _fraction(np.concatenate([inside(u[ob], lev)
                                                           for ob in OBSERVABLES]))
        out["per_series"][s] = row
    for name in next(iter(out["per_series"].values())):
        ob, key = name.rsplit("_", 1)
        obs = OBSERVABLES if ob == "both" else (ob,)
        lev = int(key) / 100
        out["pooled"][name] = _fraction(np.concatenate(
            [inside(u[o], lev) for u in pits.values() for o in obs]))
        f = np.array([r[name]["fraction"] for r in out["per_series"].values()])
        out["spread"][name] = {"mean": float(f.mean()), "sd": float(f.std(ddof=1))
                               if f.size > 1 else float("nan"),
                               "min": float(f.min()), "max": float(f.max())}
    return out


# --------------------------------------------------------------------------- runs


def _series_list(args, source) -> list[str]:
    from cembond_jax.data import read_metadata

    declared = list(read_metadata(source)[0].get("series") or {})
    if not args.series:
        return declared
    names = [s.strip() for s in args.series.split(",") if s.strip()]
    bad = [s for s in names if s not in declared]
    if bad:
        raise SystemExit(f"error: --series: {bad[0]!r} is not a series of {source}")
    return names


def calibrate_one(folder: Path, run_dir: Path, args) -> dict:
    """``cembond calibrate --campaign folder --config batch-config.toml`` in-process; writes
    the run folder (no figures). Returns its wall time and diagnostics."""
    import warnings

    from cembond_jax.calibration import calibrate, write_outputs
    from cembond_jax.calibration._calibrate import run_config
    from cembond_jax.calibration._cli import load_inputs

    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ic, st, meta, cfg = load_inputs(str(folder), None, None, None,
                                        str(folder.parent / CONFIG_FILE))
        rc = run_config(cfg, chains=args.chains, warmup=args.warmup, draws=args.draws,
                        seed=args.seed)
        cal = calibrate(ic, st, metadata=meta, config=cfg, run=rc)
        write_outputs(cal, run_dir, figures=False)
    n = cal.numbers
    return {"wall_s": float(cal.result.wall_s), "total_s": time.perf_counter() - t0,
            "load_avg_start": load0, "load_avg_end": os.getloadavg()[0],
            **{k: n.get(k) for k in ("divergences", "max_r_hat", "min_ess_bulk")}}


def collect(campaigns: Path, runs: Path, names=None, *, seed: int = 0) -> dict:
    """Predictive, PIT and coverage of every held-out copy under ``campaigns`` whose run
    folder ``runs/<series>`` is finished."""
    from scipy.special import logsumexp

    from cembond_jax.calibration import read_posterior

    pits, per, missing = {}, {}, []
    folders = sorted(p.parent for p in campaigns.glob(f"*/{HELDOUT_FILE}"))
    for d in folders:
        if names is not None and d.name not in names:
            continue
        post_file = runs / d.name / "posterior.nc"
        if not post_file.is_file():
            missing.append(d.name)
            continue
        info = json.loads((d / HELDOUT_FILE).read_text())
        post = read_posterior(post_file).resampled()
        pred = heldout_predictive(post, info, seed=seed)
        I_obs, sig = np.asarray(info["I_c"], float), np.asarray(info["sigma"], float)
        # the ties' uniforms per series: a series' PITs do not depend on the others collected
        rng = np.random.default_rng([seed, zlib.crc32(info["series"].encode())])
        u = {"I_c": pit(pred["I_c"], I_obs, rng),
             "log_sigma": pit(np.log(pred["sigma"]), np.log(sig), rng)}
        pits[info["series"]] = u
        ll = pred["loglik"]
        lpd = logsumexp(ll, axis=0) - np.log(ll.shape[0])
        run_json = runs / d.name / "run.json"
        diag = json.loads(run_json.read_text()).get("diagnostics", {}) \
            if run_json.is_file() else {}
        per[info["series"]] = {
            "conditions": info["conditions"], "noise_from": pred["noise_from"],
            "n_records": len(I_obs), "n_censored": int((I_obs >= 1.0).sum()),
            "n_draws": int(ll.shape[0]), "elpd": float(lpd.sum()),
            "pit_I_c": u["I_c"].tolist(), "pit_log_sigma": u["log_sigma"].tolist(),
            "t_h": info["t_h"],
            **{k: diag.get(k) for k in ("divergences", "max_r_hat", "min_ess_bulk", "wall_s")}}
    if not pits:
        raise SystemExit(f"error: {runs}: no finished run for the copies in {campaigns}")
    return {"synthetic": True, "coverage": coverage(pits), "series": per,
            "missing_runs": missing}


def figure(result: dict, path: Path) -> None:
    """Per-series fractions inside the 50 % and 90 % intervals, and the PIT histograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per = result["coverage"]["per_series"]
    names = list(per)
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2), gridspec_kw={"width_ratios": [2, 1, 1]})
    x = np.arange(len(names))
    for k, (ob, mk) in enumerate((("I_c", "o"), ("log_sigma", "s"), ("both", "^"))):
        for lev, col in ((50, "C0"), (90, "C3")):
            f = [per[s][f"{ob}_{lev}"]["fraction"] for s in names]
            ax[0].plot(x + (k - 1) * 0.2, f, mk, color=col, ms=5,
                       label=f"{ob} {lev} %", alpha=0.85 if ob != "both" else 0.5)
    for lev in (0.5, 0.9):
        ax[0].axhline(lev, color="k", lw=0.8, ls="--")
    ax[0].set_xticks(x, names, rotation=40, ha="right", fontsize=7)
    ax[0].set_ylabel("fraction inside the central interval")
    ax[0].set_ylim(-0.02, 1.02)
    ax[0].legend(fontsize=6, ncol=3, loc="lower left")
    ax[0].set_title("held-out series (SYNTHETIC campaign)", fontsize=9)
    for a, ob in zip(ax[1:], ("I_c", "log_sigma"), strict=True):
        u = np.concatenate([r[f"pit_{ob}"] for r in result["series"].values()])
        a.hist(u, bins=10, range=(0, 1), color="C2", edgecolor="k")
        a.axhline(u.size / 10, color="k", ls="--", lw=0.8)
        a.set_title(f"PIT of {ob} (pooled, {u.size} records)", fontsize=9)
        a.set_xlabel("u")
    fig.suptitle("Leave-one-series-out, conditions hierarchy - SYNTHETIC data", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_result(result: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "leave_one_series_out.json.tmp"
    tmp.write_text(json.dumps(result, indent=1, default=float) + "\n")
    tmp.replace(out / "leave_one_series_out.json")
    figure(result, out / "leave_one_series_out.png")


def report(result: dict) -> None:
    cov = result["coverage"]
    for s, row in cov["per_series"].items():
        print(f"{s}: " + ", ".join(f"{k} {v['inside']}/{v['of']}" for k, v in row.items()
                                   if not k.startswith("both")))
    for k, v in cov["pooled"].items():
        sp = cov["spread"][k]
        print(f"pooled {k}: {v['inside']}/{v['of']} = {v['fraction']:.3f} (95 % band "
              f"{v['band95'][0]:.3f}-{v['band95'][1]:.3f}); per-series sd {sp['sd']:.3f}, "
              f"range {sp['min']:.2f}-{sp['max']:.2f}")


def main(argv=None) -> None:
    from cembond_jax.data import conditions_campaign_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default=str(conditions_campaign_path()),
                    help="the campaign (default: the bundled SYNTHETIC conditions campaign)")
    ap.add_argument("--series", default=None, help="comma-separated held-out series "
                    "(default: every series)")
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=250)
    ap.add_argument("--draws", type=int, default=250)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n-nodes", type=int, default=16)
    ap.add_argument("--clock-nodes", type=int, default=3)
    ap.add_argument("--init-candidates", type=int, default=64)
    ap.add_argument("--init-steps", type=int, default=200)
    ap.add_argument("--pred-seed", type=int, default=0,
                    help="seed of the new series effects, predictive draws and PIT ties")
    ap.add_argument("--work", default=None, help="folder of the copies (campaigns/) and "
                    "runs (runs/); default OUT/work")
    ap.add_argument("--out", default="inference/results/leave_one_series_out")
    ap.add_argument("--campaigns", default=None, help="only write the held-out copies here "
                    "for `cembond batch` (with --collect: read them from here)")
    ap.add_argument("--collect", default=None, help="coverage from this `cembond batch` "
                    "output folder")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.collect:
        if not args.campaigns:
            raise SystemExit("error: --collect needs --campaigns (the held-out copies)")
        result = collect(Path(args.campaigns), Path(args.collect), seed=args.pred_seed)
        result["settings"] = vars(args)
        write_result(result, out)
        report(result)
        return
    names = _series_list(args, args.campaign)
    if args.campaigns:
        root = Path(args.campaigns)
        write_campaigns(args, root, names)
        print(f"wrote {len(names)} SYNTHETIC held-out copies to {root}; next:\n"
              f"  cembond batch {root} --out RUNS --config {root / CONFIG_FILE} "
              f"--chains {args.chains} --warmup {args.warmup} --draws {args.draws} "
              f"--seed {args.seed} --no-figures\n"
              f"  python {sys.argv[0]} --collect RUNS --campaigns {root} --out DIR")
        return

    from cembond_jax.calibration import configure_devices

    configure_devices(args.chains)
    work = Path(args.work) if args.work else out / "work"
    camps, runs = work / "campaigns", work / "runs"
    folders = write_campaigns(args, camps, names)
    timing_file = work / "timings.json"
    timings = json.loads(timing_file.read_text()) if timing_file.is_file() else {}
    t0 = time.perf_counter()
    for i, d in enumerate(folders):
        if not (runs / d.name / "posterior.nc").is_file():
            timings[d.name] = calibrate_one(d, runs / d.name, args)
            timing_file.write_text(json.dumps(timings, indent=1) + "\n")
        print(f"{i + 1}/{len(folders)} {d.name}: {timings.get(d.name, {})} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    result = collect(camps, runs, set(names), seed=args.pred_seed)
    for s, r in result["series"].items():
        r["timing"] = timings.get(s)
    result["settings"] = vars(args)
    write_result(result, out)
    report(result)


if __name__ == "__main__":
    main()
