"""The priors table: one entry per parameter, physically bounded and weakly informative.

Every prior is a named family with its numbers and, for the physical parameters, hard
bounds (physics-notes §5). Bounded positive parameters use a *bounded lognormal*: a
lognormal truncated to ``[low, high]``, sampled by NUTS in the unconstrained coordinate
``u = logit((ln x − ln low)/(ln high − ln low))`` so that the sampler sees a log scale.

A TOML config overrides entries::

    [priors.D_mm2_per_h]
    dist = "lognormal"     # lognormal | normal | uniform | loguniform | beta | halfnormal
    median = 12.0
    sd_log = 1.0
    low = 0.36
    high = 360.0

Unknown parameter names, families or keys raise :class:`UserError`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import UserError

# family -> (required keys, optional keys)
FAMILIES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "lognormal": (("median", "sd_log"), ("low", "high")),
    "normal": (("mean", "sd"), ("low", "high")),
    "uniform": (("low", "high"), ()),
    "loguniform": (("low", "high"), ()),
    "beta": (("a", "b"), ()),
    "halfnormal": (("scale",), ()),
}


@dataclasses.dataclass(frozen=True)
class Prior:
    """A prior: ``dist`` (a family of :data:`FAMILIES`) and its numbers ``args``."""

    dist: str
    args: dict
    unit: str = ""
    note: str = ""

    def describe(self) -> str:
        a = ", ".join(f"{k}={_fmt(v)}" for k, v in self.args.items())
        return f"{self.dist}({a})"

    def to_dict(self) -> dict:
        return {"dist": self.dist, **{k: float(v) for k, v in self.args.items()}}


def _fmt(v) -> str:
    return f"{float(v):.4g}"


# Parameter names as they appear in the posterior (the design engineer reads these).
PHYSICAL = ("i_T", "D_mm2_per_h", "t_T_h", "k")
PER_SERIES = ("D_mm2_per_h", "t_T_h")


def default_priors(sigma_L_center_kPa: float | None = None) -> dict[str, Prior]:
    """The default priors table (docs/calibration.md §2 reproduces it).

    Args:
        sigma_L_center_kPa: micromechanical σ^Y_L of the campaign's grains (eq. U3), the
            median of the ``sigma_L_kPa`` prior; ``None`` uses 1 kPa with a wider spread
            (physics-notes §5: 0.6 – 2 kPa).
    """
    if sigma_L_center_kPa is None:
        sl = Prior("lognormal", {"median": 1.0, "sd_log": 1.0, "low": 0.01, "high": 100.0},
                   "kPa", "no grain data: centred on 1 kPa (physics-notes §5)")
    else:
        c = float(sigma_L_center_kPa)
        sl = Prior("lognormal", {"median": c, "sd_log": 0.5, "low": c / 30.0, "high": c * 30.0},
                   "kPa", "centred on the micromechanical σY_L of the grains (eq. U3)")
    return {
        "i_T": Prior("beta", {"a": 2.0, "b": 1.5}, "-",
                     "bond index at which a bond turns solid; bounded in (0, 1)"),
        "D_mm2_per_h": Prior(
            "lognormal", {"median": 12.0, "sd_log": 1.0, "low": 0.36, "high": 360.0}, "mm^2/h",
            "physics-notes §5: 3.6 – 36 mm²/h; bounds 10x wider"),
        "t_T_h": Prior("lognormal", {"median": 5.0, "sd_log": 1.0, "low": 0.1, "high": 100.0},
                       "h", "surface reaches i_T; drying window 0.25 – 18 h"),
        "k": Prior("lognormal", {"median": 10.0, "sd_log": 1.0, "low": 1.0, "high": 300.0}, "-",
                   "effective f_S/f_L (physics-notes §2.4: may reach ~35)"),
        "sigma_L_kPa": sl,
        "sigma_Ic": Prior("halfnormal", {"scale": 0.05}, "-",
                          "I_c noise sd, only when the data give no replicate sd"),
        "sigma_log": Prior("halfnormal", {"scale": 0.5}, "-",
                           "lognormal strength scatter (sd of ln σ)"),
    }


def _check_prior(name: str, spec: dict, default: Prior | None) -> Prior:
    if not isinstance(spec, dict):
        raise UserError(f"config [priors.{name}] must be a table, got {spec!r}")
    spec = dict(spec)
    dist = spec.pop("dist", default.dist if default else None)
    if dist not in FAMILIES:
        raise UserError(
            f"config [priors.{name}] dist must be one of {', '.join(FAMILIES)}, got {dist!r}"
        )
    req, opt = FAMILIES[dist]
    if default is not None and dist == default.dist:
        args = {**default.args}
    else:
        args = {}
    for key, val in spec.items():
        if key not in req + opt:
            raise UserError(
                f"config [priors.{name}]: unknown key {key!r} for dist {dist!r} "
                f"(allowed: {', '.join(req + opt)})"
            )
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise UserError(f"config [priors.{name}].{key} must be a finite number, got {val!r}")
        args[key] = float(val)
    missing = [k for k in req if k not in args]
    if missing:
        raise UserError(f"config [priors.{name}] needs {', '.join(missing)} for dist {dist!r}")
    lo, hi = args.get("low"), args.get("high")
    positive = ("sd_log", "sd", "scale", "a", "b", "median")
    for k in positive:
        if k in args and args[k] <= 0:
            raise UserError(f"config [priors.{name}].{k} must be > 0, got {args[k]:g}")
    if (lo is None) != (hi is None) and dist in ("lognormal", "normal"):
        raise UserError(f"config [priors.{name}] needs both low and high, or neither")
    if lo is not None and hi is not None and not lo < hi:
        raise UserError(f"config [priors.{name}] needs low < high, got {lo:g}, {hi:g}")
    if dist in ("lognormal", "loguniform") and lo is not None and lo <= 0:
        raise UserError(f"config [priors.{name}].low must be > 0 for dist {dist!r}, got {lo:g}")
    # physical bounds the model cannot leave
    phys = {"i_T": (0.0, 1.0), "k": (1.0, math.inf)}
    plo, phi = phys.get(name, (0.0, math.inf))
    if dist == "beta" and name != "i_T":
        raise UserError(f"config [priors.{name}]: dist 'beta' is only for i_T")
    if dist in ("normal",) and (lo is None or lo < plo or hi > phi):
        raise UserError(
            f"config [priors.{name}]: a normal prior needs low >= {plo:g} and high <= {phi:g}"
        )
    if lo is not None and (lo < plo or hi > phi):
        raise UserError(
            f"config [priors.{name}]: bounds [{lo:g}, {hi:g}] leave the physical range "
            f"[{plo:g}, {phi:g}]"
        )
    if dist == "halfnormal" and name in ("i_T", "k"):
        raise UserError(f"config [priors.{name}]: dist 'halfnormal' is not bounded for {name}")
    if lo is not None and default is not None and dist == "lognormal":
        if not lo < args["median"] < hi:
            raise UserError(f"config [priors.{name}]: median must lie inside [low, high]")
    return Prior(dist, args, default.unit if default else "", "from config")


def build_priors(overrides: dict | None, sigma_L_center_kPa: float | None = None) -> dict:
    """The default table with the TOML ``[priors]`` overrides applied (checked)."""
    table = default_priors(sigma_L_center_kPa)
    for name, spec in (overrides or {}).items():
        if name not in table:
            raise UserError(
                f"config [priors]: unknown parameter {name!r} (known: {', '.join(table)})"
            )
        table[name] = _check_prior(name, spec, table[name])
    return table


def prior_table_markdown(table: dict[str, Prior]) -> str:
    rows = ["| parameter | prior | unit | note |", "|---|---|---|---|"]
    for name, p in table.items():
        rows.append(f"| `{name}` | {p.describe()} | {p.unit} | {p.note} |")
    return "\n".join(rows)


# --------------------------------------------------------------------------- numpyro side


def _numpyro_dist(p: Prior):
    """The NumPyro distribution of a prior (imported lazily: numpyro starts JAX)."""
    import numpyro.distributions as dist

    from ._bounded import BoundedLogNormal

    a = p.args
    if p.dist == "lognormal":
        lo = a.get("low", 0.0)
        hi = a.get("high", math.inf)
        if lo > 0 and math.isfinite(hi):
            return BoundedLogNormal(math.log(a["median"]), a["sd_log"], lo, hi)
        return dist.LogNormal(math.log(a["median"]), a["sd_log"])
    if p.dist == "normal":
        return dist.TruncatedNormal(a["mean"], a["sd"], low=a["low"], high=a["high"])
    if p.dist == "uniform":
        return dist.Uniform(a["low"], a["high"])
    if p.dist == "loguniform":
        return BoundedLogNormal(0.5 * (math.log(a["low"]) + math.log(a["high"])), 1e6,
                                a["low"], a["high"])
    if p.dist == "beta":
        from ._bounded import ConstBeta

        return ConstBeta(a["a"], a["b"])
    if p.dist == "halfnormal":
        return dist.HalfNormal(a["scale"])
    raise UserError(f"unknown prior family {p.dist!r}")  # pragma: no cover


def numpyro_dist(p: Prior):
    return _numpyro_dist(p)


def prior_draws(p: Prior, n: int, seed: int = 0) -> np.ndarray:
    """``n`` draws of a prior (NumPy), for the simulation-based calibration."""
    import jax

    d = _numpyro_dist(p)
    return np.asarray(d.sample(jax.random.PRNGKey(seed), (n,)))


def numpy_draws(p: Prior, shape, rng: np.random.Generator) -> np.ndarray:
    """Draws of a prior with NumPy (no JAX compilation), for starting points and SBC."""
    from scipy.special import ndtr, ndtri

    a = p.args
    if p.dist in ("lognormal", "normal"):
        loc, sc = ((math.log(a["median"]), a["sd_log"]) if p.dist == "lognormal"
                   else (a["mean"], a["sd"]))
        lo, hi = a.get("low"), a.get("high")
        tr = (math.log if p.dist == "lognormal" else float)
        za = -np.inf if lo is None else (tr(lo) - loc) / sc
        zb = np.inf if hi is None else (tr(hi) - loc) / sc
        u = rng.uniform(ndtr(za), ndtr(zb), size=shape)
        z = loc + sc * ndtri(np.clip(u, 1e-15, 1 - 1e-15))
        x = np.exp(z) if p.dist == "lognormal" else z
        if lo is not None:
            x = np.clip(x, lo, hi)
        return x
    if p.dist == "uniform":
        return rng.uniform(a["low"], a["high"], size=shape)
    if p.dist == "loguniform":
        return np.exp(rng.uniform(math.log(a["low"]), math.log(a["high"]), size=shape))
    if p.dist == "beta":
        return np.clip(rng.beta(a["a"], a["b"], size=shape), 1e-9, 1 - 1e-9)
    if p.dist == "halfnormal":
        return np.abs(rng.normal(0.0, a["scale"], size=shape)) + 1e-12
    raise UserError(f"unknown prior family {p.dist!r}")  # pragma: no cover


def numpy_unconstrain(p: Prior, x) -> np.ndarray:
    """The unconstrained coordinate NUTS uses for a prior's values (NumPy)."""
    a = p.args
    x = np.asarray(x, float)

    def logit(y):
        y = np.clip(y, 1e-12, 1 - 1e-12)
        return np.log(y) - np.log1p(-y)

    if p.dist == "lognormal":
        lo, hi = a.get("low", 0.0), a.get("high", math.inf)
        if lo > 0 and math.isfinite(hi):
            return logit((np.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo)))
        return np.log(x)
    if p.dist == "loguniform":
        return logit((np.log(x) - math.log(a["low"])) / (math.log(a["high"]) - math.log(a["low"])))
    if p.dist in ("uniform", "normal"):
        return logit((x - a["low"]) / (a["high"] - a["low"]))
    if p.dist == "beta":
        return logit(x)
    if p.dist == "halfnormal":
        return np.log(x)
    raise UserError(f"unknown prior family {p.dist!r}")  # pragma: no cover
