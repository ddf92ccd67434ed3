"""One call from data tables to a calibrated posterior, and the output folder.

TOML config (all sections optional; unknown sections or keys are errors)::

    [sampler]   chains, warmup, draws, seed, target_accept, max_tree_depth, dense_mass,
                chain_method ("auto" | "parallel" | "vectorized" | "sequential"),
                init_candidates
    [model]     n_nodes, smoothing, solver ("exact" | "diffrax"), rtol, atol,
                sample_ic_sd (sd of one strength sample's measured I_c),
                ic_sd_floor (floor of the I_c standard errors; default from the balance
                resolution of the campaign's samples),
                sample_ic ("auto" | "all" | "none": which measured I_c of strength
                samples are observed; "auto" avoids counting the weighings behind an
                I_c table twice, see prepare_data)
    [campaign]  R_mm, T_C, RH, d_min_mm, d_max_mm, z, phi, friction_deg, gamma, theta_deg
    [priors.<name>]  see cembond_jax.calibration._priors
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import time
from pathlib import Path

import numpy as np

from .._errors import UserError
from ._model import ModelData, prepare_data
from ._priors import build_priors
from ._runner import RunConfig

CONFIG_KEYS = {
    "sampler": {"chains", "warmup", "draws", "seed", "target_accept", "max_tree_depth",
                "dense_mass", "chain_method", "init_candidates", "init_steps"},
    "model": {"n_nodes", "smoothing", "solver", "rtol", "atol", "sample_ic_sd",
              "ic_sd_floor", "sample_ic"},
    "campaign": {"R_mm", "T_C", "RH", "d_min_mm", "d_max_mm", "z", "phi", "friction_deg",
                 "gamma", "theta_deg"},
    "priors": None,
}
_TYPES = {
    "chains": int, "warmup": int, "draws": int, "seed": int, "max_tree_depth": int,
    "n_nodes": int, "init_candidates": int, "init_steps": int, "dense_mass": bool,
    "chain_method": str,
    "solver": str,
    "sample_ic": str,
}


def load_config(path) -> dict:
    """Read and check a TOML config (see the module docstring)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such config file")
    try:
        cfg = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{p}: not valid TOML ({str(exc).splitlines()[0]})") from None
    check_config(cfg, str(p))
    return cfg


def check_config(cfg: dict, where: str = "config") -> None:
    for sec, val in cfg.items():
        if sec not in CONFIG_KEYS:
            raise UserError(f"{where}: unknown section [{sec}] (known: {', '.join(CONFIG_KEYS)})")
        if not isinstance(val, dict):
            raise UserError(f"{where}: [{sec}] must be a table")
        keys = CONFIG_KEYS[sec]
        if keys is None:
            continue
        for k, v in val.items():
            if k not in keys:
                raise UserError(f"{where}: unknown key {k!r} in [{sec}] "
                                f"(known: {', '.join(sorted(keys))})")
            want = _TYPES.get(k, float)
            if want is float:
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            elif want is int:
                ok = isinstance(v, int) and not isinstance(v, bool)
            else:
                ok = isinstance(v, want)
            if not ok:
                raise UserError(f"{where}: [{sec}] {k} must be {want.__name__}, got {v!r}")


def run_config(cfg: dict, **overrides) -> RunConfig:
    """RunConfig from the config's [sampler] and [model] (explicit ``overrides`` win)."""
    kw = {}
    for sec in ("sampler", "model"):
        for k, v in cfg.get(sec, {}).items():
            if k not in ("sample_ic_sd", "ic_sd_floor", "sample_ic"):
                kw[k] = v
    kw.update({k: v for k, v in overrides.items() if v is not None})
    rc = RunConfig(**kw)
    rc.check()
    return rc


def sigma_L_center(meta: dict) -> float | None:
    """Micromechanical σ^Y_L (kPa) of the campaign's grains (eq. U3), or None without them."""
    from .._params import Grains, Packing
    from ..physics import sigma_L_kPa

    dmin, dmax = meta.get("d_min_mm"), meta.get("d_max_mm")
    if dmin is None and dmax is None:
        return None
    dmin = float(dmin if dmin is not None else dmax)
    dmax = float(dmax if dmax is not None else dmin)
    grains = Grains.single(dmin) if math.isclose(dmin, dmax) else Grains.sieve(dmin, dmax)
    pk = {k: float(meta[k]) for k in ("z", "phi", "friction_deg", "gamma", "theta_deg")
          if k in meta}
    return float(sigma_L_kPa(Packing(grains=grains, **pk)))


@dataclasses.dataclass
class Calibration:
    idata: object
    summary: object  # pandas DataFrame
    diagnostics: str
    numbers: dict
    result: object  # RunResult
    data: ModelData
    priors: dict
    attrs: dict


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("jax", "numpyro", "arviz", "diffrax", "cembond_jax"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def calibrate(ic, strength, *, metadata: dict | None = None, config: dict | None = None,
              run: RunConfig | None = None, predictive: bool = True) -> Calibration:
    """Calibrate the model on I_c(t) and strength tables; returns posterior + diagnostics.

    ``predictive=False`` skips the pointwise log-likelihood and posterior-predictive groups
    (one compiled program less; the CLI's default, ``--save-predictive`` keeps them).
    """
    import jax

    from ._arviz import build_idata, diagnostics_text, summary_frame
    from ._runner import run_nuts

    config = dict(config or {})
    check_config(config)
    meta = {**(metadata or {}), **config.get("campaign", {})}
    run = run or run_config(config)
    center = sigma_L_center(meta) if strength.unit == "kPa" else None
    priors = build_priors(config.get("priors"), center)
    mcfg = config.get("model", {})
    floor = mcfg.get("ic_sd_floor", meta.get("ic_sd_floor"))
    data = prepare_data(ic, strength, R_mm=float(meta.get("R_mm", 12.5)),
                        sample_ic_sd=mcfg.get("sample_ic_sd"), ic_sd_floor=floor,
                        sample_ic=mcfg.get("sample_ic", "auto"))
    res = run_nuts(data, priors, run)

    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in res.samples.items()}
    kw = run.model_kwargs()
    t_post = time.perf_counter()
    ll, pp = (_loglik_and_predictive(data, priors, kw, flat, jax.random.PRNGKey(run.seed + 1))
              if predictive else ({}, {}))
    C, Dn = run.chains, run.draws
    ll = {k: np.asarray(v).reshape((C, Dn) + np.shape(v)[1:]) for k, v in ll.items()}
    pp = {k: np.asarray(v).reshape((C, Dn) + np.shape(v)[1:]) for k, v in pp.items()}

    attrs = {
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "campaign": str(meta.get("name", "")),
        "synthetic": bool(meta.get("synthetic", False)),
        "R_mm": data.R_mm,
        **{k: float(meta[k]) for k in ("T_C", "RH") if meta.get(k) is not None},
        "series": list(data.series),
        "strength_unit": data.unit,
        "n_nodes": run.n_nodes,
        "smoothing": float(run.smoothing),
        "solver": run.solver,
        "seed": run.seed,
        "chains": run.chains,
        "warmup": run.warmup,
        "draws": run.draws,
        "chain_method": res.chain_method,
        "sigma_L_prior_center_kPa": float("nan") if center is None else center,
        "sample_ic_sd": "sigma_Ic" if data.sample_ic_sd is None else data.sample_ic_sd,
        "ic_sd_floor": floor if floor is not None else 0.0,
        "sample_ic": mcfg.get("sample_ic", "auto"),
        "n_sample_ic_observed": int(data.st_ic_rows.size),
        "run_config": dataclasses.asdict(run),
        "config": config,
        "priors": {k: p.to_dict() for k, p in priors.items()},
        "versions": _versions(),
        "wall_s": res.wall_s,
        "init_s": res.init_s,
    }
    idata = build_idata(res, log_lik=ll, post_pred=pp, attrs=attrs)
    summary = summary_frame(idata)
    attrs["postprocess_s"] = time.perf_counter() - t_post
    text, nums = diagnostics_text(idata, summary, wall_s=res.wall_s,
                                  chain_method=res.chain_method, cfg=run)
    return Calibration(idata, summary, text, nums, res, data, priors, attrs)


OBS_SITES = ("Ic_obs", "Ic_sample_obs", "sigma_obs")


def _loglik_and_predictive(data, priors, kw, flat, key):
    """Pointwise log-likelihood and posterior-predictive draws of the observed sites (jit).

    One traced model run per draw gives both: each observed site's distribution scores the
    data (log-likelihood) and draws a replicate (predictive), so the forward model runs
    once per draw instead of once for ``log_likelihood`` and again for ``Predictive``.
    """
    import jax
    from numpyro import handlers

    from ._model import calibration_model

    def one(sample, k):
        k_model, k_pred = jax.random.split(k)
        model = handlers.substitute(handlers.seed(calibration_model, k_model), sample)
        tr = handlers.trace(model).get_trace(data, priors, **kw)
        names = [n for n in OBS_SITES if n in tr and tr[n]["is_observed"]]
        keys = jax.random.split(k_pred, len(names))
        ll = {n: tr[n]["fn"].log_prob(tr[n]["value"]) for n in names}
        pp = {n: tr[n]["fn"].sample(kk) for n, kk in zip(names, keys, strict=True)}
        return ll, pp

    @jax.jit
    def both(samples, key):
        n = jax.tree.leaves(samples)[0].shape[0]
        return jax.vmap(one)(samples, jax.random.split(key, n))

    return both(flat, key)


def write_outputs(cal: Calibration, out_dir, *, figures: bool = True,
                  save_predictive: bool = False) -> Path:
    """Write posterior.nc, summary.csv, diagnostics.txt, run.json and figures atomically.

    posterior.nc holds the log-likelihood and posterior-predictive groups only with
    ``save_predictive`` (they are ~85 % of the file: docs/calibration.md §6)."""
    from .._io import atomic_dir
    from ._arviz import to_netcdf

    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        to_netcdf(cal.idata, tmp / "posterior.nc", predictive=save_predictive)
        cal.summary.to_csv(tmp / "summary.csv", float_format="%.6g")
        (tmp / "diagnostics.txt").write_text(cal.diagnostics)
        (tmp / "run.json").write_text(json.dumps(
            {**{k: v for k, v in cal.attrs.items()}, "diagnostics": cal.numbers},
            indent=2, default=_json_default))
        if figures:
            from ._plots import calibration_figures

            calibration_figures(cal, tmp)
    return out_dir


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
