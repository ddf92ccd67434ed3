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
from collections.abc import Callable

import numpy as np

from .._errors import UserError
from ._hierarchy import EFFECTS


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
PHYSICAL = ("i_T", "D_mm2_per_h", "t_T_h", "h_mm_per_h", "k")
PER_SERIES = ("D_mm2_per_h", "t_T_h", "h_mm_per_h", "sigma_Ic", "z_D", "z_tT", "z_h")
SURFACE_PRIORS = {
    "t_T_h": Prior("lognormal", {"median": 5.0, "sd_log": 1.0, "low": 0.1, "high": 100.0},
                   "h", "surface reaches i_T; drying window 0.25 – 18 h"),
    "h_mm_per_h": Prior(
        "lognormal", {"median": 2.0, "sd_log": 1.0, "low": 0.05, "high": 50.0}, "mm/h",
        "flux law (eq. K8): onsets of 4 – 15 h (K10) need h ≈ 1 – 5 mm/h at i_T = 0.9 for "
        "D 3.6 – 36 mm²/h, R = 12.5 mm (0.7 – 8 over i_T 0.8 – 0.95); 90 % in 0.4 – 10; "
        "bounds 0.05 – 50 (onsets ≈ 0.02 – 1000 h)"),
}
"""The per-series surface prior of each surface law (``_model.SURFACE_SITES``): ``t_T_h``
for the paper's law, ``h_mm_per_h`` for the flux law; a table holds one of them."""
D_PRIOR = Prior("lognormal", {"median": 12.0, "sd_log": 1.0, "low": 0.36, "high": 360.0},
                "mm^2/h", "physics-notes §5: 3.6 – 36 mm²/h; bounds 10x wider")
DIFFUSION_PRIORS = {
    "i_max": Prior(
        "lognormal", {"median": 3.0, "sd_log": 1.0, "low": 1.0, "high": 100.0}, "-",
        "pore clogging (eq. K11): index at which the pores would close, > 1; the crystals of "
        "a saturated NaCl brine fill ~15 % of its volume, so pores full of brine close near "
        "i ≈ 7 and the throats where the bonds form sooner; 90 % in 1.2 – 17 (truncated at "
        "1)"),
    "m": Prior(
        "normal", {"mean": 0.0, "sd": 2.0, "low": 0.0, "high": 10.0}, "-",
        "pore clogging (eq. K11): cementation exponent of Archie's law (sandstones 1.3 – "
        "2.5); a half-normal(2) with its mode at 0, the constant-D model (in its support), "
        "so the data must show the slowing; 90 % below 3.3; truncated at 10"),
}
"""The shared priors of each diffusion law's sites (``_model.DIFFUSION_SITES``): none for
constant ``D``, ``i_max`` and ``m`` for pore clogging (eq. K11)."""
PER_MATERIAL = ("D0_mm2_per_h", "t_T0_h", "h0_mm_per_h")
_Z = Prior("normal", {"mean": 0.0, "sd": 1.0, "low": -10.0, "high": 10.0}, "-",
           "standardised series effect (non-centred, eq. H3)")
HIERARCHY_PRIORS = {
    "D0_mm2_per_h": dataclasses.replace(
        D_PRIOR, note="per material: D at the map's reference (20 °C, 43 % RH, flow 1, "
        "w_L = 5 %); the independent model's D prior"),
    "t_T0_h": dataclasses.replace(
        SURFACE_PRIORS["t_T_h"], note="per material: t_T at the map's reference; the "
        "independent model's t_T prior"),
    "h0_mm_per_h": dataclasses.replace(
        SURFACE_PRIORS["h_mm_per_h"], note="flux law, per material: h at the map's "
        "reference (eq. H6); the independent model's h prior"),
    "gamma": Prior("lognormal", {"median": 1.0, "sd_log": 0.5, "low": 0.05, "high": 5.0}, "-",
                   "drive exponent of eq. D6 (1: the isothermal flux; 90 % in 0.44–2.3)"),
    "water_exp": Prior("normal", {"mean": 1.0, "sd": 1.0, "low": -3.0, "high": 5.0}, "-",
                       "ω of eq. H1: t_T ∝ (w_L/w_ref)^ω, D ∝ (w_L/w_ref)^-ω (1: the drying "
                       "clock runs in proportion to the initial water)"),
    "size_exp": Prior("normal", {"mean": 0.0, "sd": 1.0, "low": -4.0, "high": 4.0}, "-",
                      "ρ of eq. H2: D ∝ (R/R_ref)^ρ (0: R enters through s = Dt/R² only); "
                      "sampled only with size_exponent = true"),
    "sd_log_D": Prior("halfnormal", {"scale": 0.2}, "-",
                      "between-series log-sd of D around the map (eq. H3)"),
    "sd_log_tT": Prior("halfnormal", {"scale": 0.2}, "-",
                       "between-series log-sd of t_T around the map (eq. H3)"),
    "sd_log_h": Prior("halfnormal", {"scale": 0.2}, "-",
                      "flux law: between-series log-sd of h around the map (eq. H6)"),
    "z_D": _Z,
    "z_tT": _Z,
    "z_h": _Z,
}
"""The priors of the conditions hierarchy (eqs. H1–H3), in place of the per-series
``D_mm2_per_h`` and ``t_T_h`` of the independent model."""


def default_priors(sigma_L_center_kPa: float | None = None,
                   surface: str = "dirichlet",
                   hierarchy: str = "independent",
                   diffusion: str = "constant") -> dict[str, Prior]:
    """The default priors table (docs/calibration.md §2 reproduces it).

    Args:
        sigma_L_center_kPa: micromechanical σ^Y_L of the campaign's grains (eq. U3), the
            median of the ``sigma_L_kPa`` prior; ``None`` uses 1 kPa with a wider spread
            (physics-notes §5: 0.6 – 2 kPa).
        surface: ``"dirichlet"`` (the table has ``t_T_h``) or ``"flux"`` (``h_mm_per_h``).
        hierarchy: ``"independent"`` or ``"conditions"`` (the map's coefficients and
            series effects, :data:`HIERARCHY_PRIORS`, replace ``D_mm2_per_h`` and ``t_T_h``).
        diffusion: ``"constant"`` or ``"clogging"`` (the table adds ``i_max`` and ``m``,
            :data:`DIFFUSION_PRIORS`, eq. K11; ``D_mm2_per_h`` is then ``D₀``).
    """
    from ._model import DIFFUSION_SITES, SURFACE_SITES

    site = SURFACE_SITES[surface]
    if sigma_L_center_kPa is None:
        sl = Prior("lognormal", {"median": 1.0, "sd_log": 1.0, "low": 0.01, "high": 100.0},
                   "kPa", "no grain data: centred on 1 kPa (physics-notes §5)")
    else:
        c = float(sigma_L_center_kPa)
        sl = Prior("lognormal", {"median": c, "sd_log": 0.5, "low": c / 30.0, "high": c * 30.0},
                   "kPa", "centred on the micromechanical σY_L of the grains (eq. U3)")
    table = {
        "i_T": Prior("beta", {"a": 18.0, "b": 2.5}, "-",
                     "bond index at which a bond turns solid: onset near I_c ≈ 0.9 (paper "
                     "§3; 90 % in 0.74–0.96)"),
        "D_mm2_per_h": D_PRIOR,
        site: SURFACE_PRIORS[site],
        "k": Prior("lognormal", {"median": 35.0, "sd_log": 0.5, "low": 1.0, "high": 300.0}, "-",
                   "effective f_S/f_L: the paper's 30–40x rises need k ≳ 35 "
                   "(physics-notes §2.4; 90 % in 15–80)"),
        **{n: DIFFUSION_PRIORS[n] for n in DIFFUSION_SITES[diffusion]},
        "sigma_L_kPa": sl,
        "sigma_Ic": Prior("halfnormal", {"scale": 0.02}, "-",
                          "per series: sd of one measured I_c above the balance resolution "
                          "(eq. L3); replicate sds inform it (eq. L5)"),
        "sigma_log": Prior("halfnormal", {"scale": 0.5}, "-",
                           "lognormal load scatter (sd of ln σ) of an intact sample"),
        "clock_sd": Prior("halfnormal", {"scale": 0.1}, "-",
                          "log-sd of the sample-to-sample drying clock (eq. L1)"),
        "outlier_frac": Prior("beta", {"a": 1.0, "b": 19.0}, "-",
                              "share of strength samples in the outlier component (eq. L4; "
                              "prior mean 5 %)"),
    }
    if hierarchy == "conditions":
        from ._hierarchy import surface_sites

        for name in ("D_mm2_per_h", site):
            table.pop(name)
        used = {n for names in surface_sites(surface, True) for n in names}
        table = {"i_T": table.pop("i_T"),
                 **{k: v for k, v in HIERARCHY_PRIORS.items() if k in used}, **table}
    return table


def _check_prior(name: str, spec: dict, default: Prior | None) -> Prior:
    if not isinstance(spec, dict):
        raise UserError(f"config [priors.{name}] must be a table, got {spec!r}")
    spec = dict(spec)
    dist = spec.pop("dist", default.dist if default else None)
    if dist not in FAMILIES:
        raise UserError(
            f"config [priors.{name}] dist must be one of {', '.join(FAMILIES)}, got {dist!r}"
        )
    req, opt = FAMILIES[dist].required, FAMILIES[dist].optional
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
    phys = {"i_T": (0.0, 1.0), "k": (1.0, math.inf), "outlier_frac": (0.0, 1.0),
            "i_max": (1.0, math.inf),
            **{n: (-math.inf, math.inf) for n in ("water_exp", "size_exp", *EFFECTS)}}
    plo, phi = phys.get(name, (0.0, math.inf))
    if dist == "beta" and name not in ("i_T", "outlier_frac"):
        raise UserError(f"config [priors.{name}]: dist 'beta' is only for i_T and outlier_frac")
    if dist in ("normal",) and (lo is None or lo < plo or hi > phi):
        raise UserError(
            f"config [priors.{name}]: a normal prior needs low >= {plo:g} and high <= {phi:g}"
        )
    if lo is not None and (lo < plo or hi > phi):
        raise UserError(
            f"config [priors.{name}]: bounds [{lo:g}, {hi:g}] leave the physical range "
            f"[{plo:g}, {phi:g}]"
        )
    if dist == "halfnormal" and name in ("i_T", "k", "i_max"):
        raise UserError(f"config [priors.{name}]: dist 'halfnormal' is not bounded for {name}")
    if lo is not None and default is not None and dist == "lognormal":
        if not lo < args["median"] < hi:
            raise UserError(f"config [priors.{name}]: median must lie inside [low, high]")
    return Prior(dist, args, default.unit if default else "", "from config")


def build_priors(overrides: dict | None, sigma_L_center_kPa: float | None = None,
                 surface: str = "dirichlet", hierarchy: str = "independent",
                 diffusion: str = "constant") -> dict:
    """The default table of ``surface``, ``hierarchy`` and ``diffusion`` with the TOML
    ``[priors]`` overrides applied (checked; a prior of the other surface law's site, or of
    a diffusion law the run does not use, is an error)."""
    from ._model import SURFACE_SITES

    table = default_priors(sigma_L_center_kPa, surface, hierarchy, diffusion)
    for name, spec in (overrides or {}).items():
        if name in DIFFUSION_PRIORS and name not in table:
            raise UserError(f"config [priors.{name}] is for diffusion clogging; this run has "
                            f"diffusion {diffusion}")
        if name in SURFACE_PRIORS and name != SURFACE_SITES[surface]:
            law = next(k for k, v in SURFACE_SITES.items() if v == name)
            raise UserError(f"config [priors.{name}] is for surface {law}; this run has "
                            f"surface {surface} (its site is {SURFACE_SITES[surface]})")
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


# --------------------------------------------------------------------------- the families table
#
# One entry per family: its keys, its NumPyro distribution, its NumPy draw (start points and
# SBC without compiling) and the NumPy twin of its bijector ``biject_to(dist.support).inv``,
# the unconstrained coordinate NUTS samples (tests/test_calibration.py checks the twin
# against numpyro.distributions.biject_to).


def _logit(y):
    y = np.clip(y, 1e-12, 1 - 1e-12)
    return np.log(y) - np.log1p(-y)


def _bounded(a) -> bool:
    return a.get("low", 0.0) > 0 and math.isfinite(a.get("high", math.inf))


def _log_interval(x, lo, hi):
    """``logit`` of the position of ``ln x`` in ``[ln lo, ln hi]`` (bounded log scales)."""
    return _logit((np.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo)))


def _truncated_draw(loc, sc, lo, hi, tr, shape, rng):
    """Inverse-CDF draw of a normal (after ``tr``) truncated to ``[lo, hi]``."""
    from scipy.special import ndtr, ndtri

    za = -np.inf if lo is None else (tr(lo) - loc) / sc
    zb = np.inf if hi is None else (tr(hi) - loc) / sc
    u = rng.uniform(ndtr(za), ndtr(zb), size=shape)
    return loc + sc * ndtri(np.clip(u, 1e-15, 1 - 1e-15))


def _lognormal_dist(a):
    import numpyro.distributions as dist

    from ._bounded import BoundedLogNormal

    if _bounded(a):
        return BoundedLogNormal(math.log(a["median"]), a["sd_log"], a["low"], a["high"])
    return dist.LogNormal(math.log(a["median"]), a["sd_log"])


def _lognormal_draw(a, shape, rng):
    lo, hi = a.get("low"), a.get("high")
    x = np.exp(_truncated_draw(math.log(a["median"]), a["sd_log"], lo, hi, math.log, shape, rng))
    return x if lo is None else np.clip(x, lo, hi)


def _normal_dist(a):
    import numpyro.distributions as dist

    return dist.TruncatedNormal(a["mean"], a["sd"], low=a["low"], high=a["high"])


def _normal_draw(a, shape, rng):
    lo, hi = a.get("low"), a.get("high")
    x = _truncated_draw(a["mean"], a["sd"], lo, hi, float, shape, rng)
    return x if lo is None else np.clip(x, lo, hi)


def _uniform_dist(a):
    import numpyro.distributions as dist

    return dist.Uniform(a["low"], a["high"])


def _loguniform_dist(a):
    from ._bounded import BoundedLogNormal

    return BoundedLogNormal(0.5 * (math.log(a["low"]) + math.log(a["high"])), 1e6,
                            a["low"], a["high"])


def _beta_dist(a):
    from ._bounded import ConstBeta

    return ConstBeta(a["a"], a["b"])


def _halfnormal_dist(a):
    import numpyro.distributions as dist

    return dist.HalfNormal(a["scale"])


@dataclasses.dataclass(frozen=True)
class Family:
    """A prior family: its keys and its three faces (NumPyro, NumPy draw, bijector twin)."""

    required: tuple[str, ...]
    optional: tuple[str, ...]
    numpyro: Callable[[dict], object]
    draw: Callable[[dict, tuple, np.random.Generator], np.ndarray]
    unconstrain: Callable[[dict, np.ndarray], np.ndarray]


FAMILIES: dict[str, Family] = {
    "lognormal": Family(
        ("median", "sd_log"), ("low", "high"), _lognormal_dist, _lognormal_draw,
        lambda a, x: _log_interval(x, a["low"], a["high"]) if _bounded(a) else np.log(x)),
    "normal": Family(
        ("mean", "sd"), ("low", "high"), _normal_dist, _normal_draw,
        lambda a, x: _logit((x - a["low"]) / (a["high"] - a["low"]))),
    "uniform": Family(
        ("low", "high"), (), _uniform_dist,
        lambda a, shape, rng: rng.uniform(a["low"], a["high"], size=shape),
        lambda a, x: _logit((x - a["low"]) / (a["high"] - a["low"]))),
    "loguniform": Family(
        ("low", "high"), (), _loguniform_dist,
        lambda a, shape, rng: np.exp(
            rng.uniform(math.log(a["low"]), math.log(a["high"]), size=shape)),
        lambda a, x: _log_interval(x, a["low"], a["high"])),
    "beta": Family(
        ("a", "b"), (), _beta_dist,
        lambda a, shape, rng: np.clip(rng.beta(a["a"], a["b"], size=shape), 1e-9, 1 - 1e-9),
        lambda a, x: _logit(x)),
    "halfnormal": Family(
        ("scale",), (), _halfnormal_dist,
        lambda a, shape, rng: np.abs(rng.normal(0.0, a["scale"], size=shape)) + 1e-12,
        lambda a, x: np.log(x)),
}
"""Prior families by the name a TOML ``dist`` gives."""


def numpyro_dist(p: Prior):
    """The NumPyro distribution of a prior (imported lazily: numpyro starts JAX)."""
    return FAMILIES[p.dist].numpyro(p.args)


def prior_draws(p: Prior, n: int, seed: int = 0) -> np.ndarray:
    """``n`` draws of a prior (NumPy), for the simulation-based calibration."""
    import jax

    return np.asarray(numpyro_dist(p).sample(jax.random.PRNGKey(seed), (n,)))


def numpy_draws(p: Prior, shape, rng: np.random.Generator) -> np.ndarray:
    """Draws of a prior with NumPy (no JAX compilation), for starting points and SBC."""
    return FAMILIES[p.dist].draw(p.args, shape, rng)


def numpy_unconstrain(p: Prior, x) -> np.ndarray:
    """The unconstrained coordinate NUTS uses for a prior's values (NumPy)."""
    return FAMILIES[p.dist].unconstrain(p.args, np.asarray(x, float))
