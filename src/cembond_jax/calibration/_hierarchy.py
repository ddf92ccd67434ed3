"""The conditions-aware hierarchical model (docs/calibration.md §10, eqs. H1–H4).

Under ``hierarchy = "conditions"`` the kinetic parameters of series ``j`` are not free:
they follow the drying map (:class:`~cembond_jax.physics.DryingMap`, eqs. D5–D8) of its
conditions ``(T_j, RH_j, flow_j, w_j, R_j)`` and material ``m(j)``, with calibrated
coefficients, plus a non-centred series effect (eqs. H1–H2)::

    ln t_T,j = ln t_T0,m − γ ln q_j + ω ln(w_j/w_ref)                + s_t z_t,j
    ln D_j   = ln D0,m   + ln f_D(T_j, q_j) − ω ln(w_j/w_ref) + ρ ln(R_j/R_ref) + s_D z_D,j

with ``q_j = J(T_j, RH_j, flow_j)/J(T_ref, RH_ref, 1)`` (eq. D5), ``f_D`` the map's
``d_law`` (eq. D7/D8), ``z ~ N(0, 1)`` and half-normal spreads ``s_D, s_t`` (eq. H3).
``D_j`` and ``t_T,j`` are recorded as the deterministic sites ``D_mm2_per_h`` and
``t_T_h``, so that the forward model, the likelihood, the posterior reader, predict and
the figures are those of the independent-series model unchanged.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import UserError

HIERARCHIES = ("independent", "conditions")
"""``[model] hierarchy`` / ``calibrate --hierarchy``: free kinetics per series, or the
drying map with series effects (this module)."""
BONDS = ("shared", "material")
"""``[model] bonds`` / ``calibrate --bonds``: one ``i_T`` and one ``k`` for all series, or one
per material (conditions hierarchy only: it knows each series' material), eq. H5."""
BOND_SITES = ("i_T", "k")
W_REF = 0.05
"""Reference liquid content of the map (the coefficients ``D0``, ``t_T0`` are at it)."""
PER_MATERIAL = ("D0_mm2_per_h", "t_T0_h", "h0_mm_per_h")
SHARED = ("gamma", "water_exp", "size_exp", "sd_log_D", "sd_log_tT", "sd_log_h")
EFFECTS = ("z_D", "z_tT", "z_h")
SURFACE_MAP = {"dirichlet": ("t_T0_h", "sd_log_tT", "z_tT"),
               "flux": ("h0_mm_per_h", "sd_log_h", "z_h")}
"""The surface parameter's sites of each surface law: its value per material at the map's
reference, its between-series spread, its series effect (eqs. H1, H6)."""
MAP_SITES = PER_MATERIAL + SHARED
"""The coefficient sites of the map that a posterior keeps (``size_exp`` only with
``size_exponent``)."""


@dataclasses.dataclass(frozen=True)
class Conditions:
    """The drying conditions of the calibrated series (arrays (S,); built by
    :func:`conditions_for`) and the reference point of the map."""

    series: tuple[str, ...]
    T_C: np.ndarray
    RH: np.ndarray
    flow: np.ndarray
    w_L: np.ndarray
    R_mm: np.ndarray
    material: np.ndarray  # index into materials
    materials: tuple[str, ...]
    T_ref: float = 20.0
    RH_ref: float = 0.43
    w_ref: float = W_REF
    R_ref: float = 12.5

    def to_dict(self) -> dict:
        """What run.json and the posterior attrs record (``conditions``)."""
        return {
            "materials": list(self.materials),
            "reference": {"T_C": self.T_ref, "RH": self.RH_ref, "flow": 1.0,
                          "w_L": self.w_ref, "R_mm": self.R_ref},
            "series": {s: {"T_C": float(self.T_C[j]), "RH": float(self.RH[j]),
                           "flow": float(self.flow[j]), "w_L": float(self.w_L[j]),
                           "R_mm": float(self.R_mm[j]),
                           "material": self.materials[int(self.material[j])]}
                       for j, s in enumerate(self.series)},
        }


def conditions_for(series, per_series: dict, *, R_ref: float, where: str = "campaign",
                   materials=None) -> Conditions:
    """:class:`Conditions` of ``series`` from ``{series: {T_C, RH, flow, R_mm, w_L,
    material}}`` (``data.series_conditions``), checked: each series needs ``w_L`` and
    ``material``, drying conditions the map covers (``physics.check_drying``) and the
    campaign's one radius (the forward model takes one ``R`` per run)."""
    from ..physics import check_drying

    rows = []
    for s in series:
        c = per_series.get(s) or {}
        for key in ("w_L", "material"):
            if c.get(key) is None:
                raise UserError(f"{where}: series {s!r} has no {key}: the conditions "
                                f"hierarchy needs it ([series.{s}] {key} = ..., "
                                "docs/data.md §4)")
        try:
            check_drying(float(c["T_C"]), float(c["RH"]), float(c["flow"]))
        except UserError as exc:
            raise UserError(f"{where}: series {s!r}: {exc}") from None
        rows.append(c)
    R = np.array([float(c["R_mm"]) for c in rows])
    if np.any(R != R_ref):
        j = int(np.flatnonzero(R != R_ref)[0])
        raise UserError(f"{where}: series {series[j]!r} has R_mm = {R[j]:g}, not the "
                        f"campaign's {R_ref:g}: the calibration takes one radius per run")
    mats = tuple(sorted({str(c["material"]) for c in rows})) if materials is None \
        else tuple(materials)
    return Conditions(
        series=tuple(series),
        T_C=np.array([float(c["T_C"]) for c in rows]),
        RH=np.array([float(c["RH"]) for c in rows]),
        flow=np.array([float(c["flow"]) for c in rows]),
        w_L=np.array([float(c["w_L"]) for c in rows]),
        R_mm=R,
        material=np.array([mats.index(str(c["material"])) for c in rows], dtype=np.int32),
        materials=mats,
        R_ref=float(R_ref),
    )


def map_kinetics(coef: dict, cond: Conditions, *, d_law: str, z_D=0.0, z_tT=0.0, z_h=0.0):
    """``(D, t_T)`` — or ``(D, h)`` under the flux law — of every series of ``cond`` from the
    map coefficients (eqs. H1–H2, H6).

    Args:
        coef: ``D0_mm2_per_h`` and ``t_T0_h`` (the paper's law) or ``h0_mm_per_h`` (the
            flux law) (M,) per material; ``gamma``, ``water_exp``, ``sd_log_D`` and
            ``sd_log_tT`` or ``sd_log_h`` scalars; ``size_exp`` optional (default 0: ``R``
            enters through ``s = D t/R²`` only).
        cond: the series' conditions.
        d_law: the temperature law of ``D`` (``physics.DryingMap.d_law``).
        z_D, z_tT, z_h: the standardised series effects (S,); 0: the map itself.

    Returns:
        ``D`` (mm²/h) and ``t_T`` (h) or ``h`` (mm/h), arrays (S,). Differentiable in
        ``coef`` and ``z``.
    """
    import jax.numpy as jnp

    from ..physics import DryingMap

    dm = DryingMap(cond.T_ref, cond.RH_ref, 1.0, sensitivity=coef["gamma"], d_law=d_law)
    T, RH, flow = (jnp.asarray(x) for x in (cond.T_C, cond.RH, cond.flow))
    lw = jnp.log(jnp.asarray(cond.w_L) / cond.w_ref)
    lR = jnp.log(jnp.asarray(cond.R_mm) / cond.R_ref)
    m = jnp.asarray(cond.material)
    size = coef.get("size_exp", 0.0)
    ln_D = (jnp.log(jnp.asarray(coef["D0_mm2_per_h"])[m])
            + jnp.log(dm.diffusion_factor(T, RH, flow))
            - coef["water_exp"] * lw + size * lR + coef["sd_log_D"] * z_D)
    if "h0_mm_per_h" in coef:  # eq. H6: h follows the drive and the water like 1/t_T
        ln_h = (jnp.log(jnp.asarray(coef["h0_mm_per_h"])[m])
                + jnp.log(dm.rate_factor(T, RH, flow)) - coef["water_exp"] * lw
                + coef["sd_log_h"] * z_h)
        return jnp.exp(ln_D), jnp.exp(ln_h)
    ln_tT = (jnp.log(jnp.asarray(coef["t_T0_h"])[m]) - jnp.log(dm.rate_factor(T, RH, flow))
             + coef["water_exp"] * lw + coef["sd_log_tT"] * z_tT)
    return jnp.exp(ln_D), jnp.exp(ln_tT)


def map_kinetics_draws(coef: dict, cond: Conditions, z: dict, *, d_law: str):
    """:func:`map_kinetics` for many draws at once (one compiled program): ``coef`` and the
    effects ``z`` carry a leading draw axis; returns ``(D, t_T or h)``, each (n, S)."""
    import jax

    return jax.jit(jax.vmap(lambda c, zz: map_kinetics(c, cond, d_law=d_law, **zz)))(coef, z)


def surface_sites(surface: str, size_exponent: bool = False) -> tuple[tuple, tuple, tuple]:
    """``(per material, shared, per series)`` sites of the hierarchy under ``surface``."""
    other = {n for s, names in SURFACE_MAP.items() if s != surface for n in names}
    keep = lambda names: tuple(n for n in names if n not in other  # noqa: E731
                               and (n != "size_exp" or size_exponent))
    return keep(PER_MATERIAL), keep(SHARED), keep(EFFECTS)


def hierarchy_sites(cond: Conditions, priors: dict, *, d_law: str, size_exponent: bool,
                    surface: str = "dirichlet"):
    """The NumPyro sites of eqs. H1–H3 (H6 under the flux law) inside
    :func:`~._model.calibration_model`; returns the series' ``(D, t_T)`` or ``(D, h)``
    (also recorded as deterministic ``D_mm2_per_h`` and ``t_T_h`` or ``h_mm_per_h``)."""
    import numpyro

    from ._model import SURFACE_SITES
    from ._priors import numpyro_dist

    per_m, shared, effects = surface_sites(surface, size_exponent)
    with numpyro.plate("material", len(cond.materials)):
        coef = {n: numpyro.sample(n, numpyro_dist(priors[n])) for n in per_m}
    for n in shared:
        coef[n] = numpyro.sample(n, numpyro_dist(priors[n]))
    with numpyro.plate("series", len(cond.series)):
        z = {n: numpyro.sample(n, numpyro_dist(priors[n])) for n in effects}
        D, x = map_kinetics(coef, cond, d_law=d_law, **z)
        numpyro.deterministic("D_mm2_per_h", D)
        numpyro.deterministic(SURFACE_SITES[surface], x)
    return D, x


def latent_names(size_exponent: bool, surface: str = "dirichlet") -> list[str]:
    """The sampled sites of the hierarchy, in model order."""
    return [n for names in surface_sites(surface, size_exponent) for n in names]


def check_hierarchy(hierarchy: str, surface: str, bonds: str = "shared") -> None:
    """Bonds per material need the series' materials, which only the conditions hierarchy
    reads; the hierarchy covers both surface laws (``t_T``: eq. H1, ``h``: eq. H6)."""
    if bonds == "material" and hierarchy != "conditions":
        raise UserError("bonds material needs hierarchy conditions (the materials of the "
                        "series are read with their conditions)")


# --------------------------------------------------------------------------- a new series


CONDITION_RANGES = {
    "T_C": (0.0, 60.0, "a temperature in [0, 60] °C (the range of the fits, eq. D1–D3)"),
    "RH": (0.0, 1.0, "a fraction in [0, 1)"),
    "flow": (0.0, 100.0, "a flow factor in (0, 100]"),
    "w_L": (0.0, 1.0, "a fraction in (0, 1)"),
    "R_mm": (0.0, 1.0e4, "a radius in (0, 10000] mm"),
}
NEW_KEYS = (*CONDITION_RANGES, "material")


def parse_condition(text: str, *, defaults: dict, materials, where: str) -> dict:
    """One ``key=value,...`` condition of ``predict --condition`` (keys :data:`NEW_KEYS`),
    missing keys from ``defaults``; a one-line :class:`UserError` names a bad key or value."""
    out = dict(defaults)
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        key, sep, val = part.partition("=")
        key, val = key.strip(), val.strip()
        if not sep:
            raise UserError(f"{where}: {part!r} is not key=value")
        out[key] = val
    return check_condition(out, materials=materials, where=where)


def check_condition(c: dict, *, materials, where: str) -> dict:
    """A new series' conditions, checked (keys, numbers, ranges, a known material)."""
    from ..physics import check_drying

    unknown = [k for k in c if k not in NEW_KEYS]
    if unknown:
        raise UserError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(NEW_KEYS)})")
    out = {}
    for key, (lo, hi, what) in CONDITION_RANGES.items():
        v = c.get(key)
        if v is None or v == "":
            raise UserError(f"{where}: {key} is missing")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise UserError(f"{where}: {key} must be a number, got {v!r}") from None
        open_lo = key != "T_C" and key != "RH"
        if not (math.isfinite(x) and (x > lo if open_lo else x >= lo) and
                (x < hi if key in ("RH", "w_L") else x <= hi)):
            raise UserError(f"{where}: {key} must be {what}, got {v}")
        out[key] = x
    mat = c.get("material")
    if mat is None and len(materials) == 1:
        mat = materials[0]
    if mat is not None and str(mat) not in materials:  # a unique word: sand, glass
        hits = [m for m in materials if str(mat).lower() in m.lower().split()]
        mat = hits[0] if len(hits) == 1 else mat
    if mat is None or str(mat) not in materials:
        raise UserError(f"{where}: material must be one of {', '.join(materials)}, got "
                        f"{mat!r}")
    out["material"] = str(mat)
    try:
        check_drying(out["T_C"], out["RH"], out["flow"])
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None
    return out


def condition_label(c: dict) -> str:
    """The series name of a new condition in the prediction tables."""
    return (f"new T_C={c['T_C']:g} RH={c['RH']:g} flow={c['flow']:g} w_L={c['w_L']:g} "
            f"R_mm={c['R_mm']:g} material={c['material']}")


def require_hierarchy(post) -> dict:
    """``post.hierarchy``, or the one-line error of a posterior with independent series."""
    if post.hierarchy is None:
        raise UserError("--condition needs a posterior of the conditions hierarchy "
                        "(calibrate --hierarchy conditions); this one has independent "
                        "series")
    return post.hierarchy


def condition_defaults(post) -> tuple[dict, dict]:
    """``(post.hierarchy, defaults)``: what a new condition leaves out is the map's
    reference ``T_C`` and ``RH``, flow 1 and the posterior's radius (the one-line error of
    :func:`require_hierarchy` for independent series)."""
    hier = require_hierarchy(post)
    ref = hier["reference"]
    return hier, {"T_C": ref["T_C"], "RH": ref["RH"], "flow": 1.0, "R_mm": post.R_mm}


def new_series_posterior(post, conditions: list[dict], *, seed: int = 0):
    """A :class:`~._posterior.Posterior` whose series are new, undried ones at
    ``conditions``: per draw, ``D`` and ``t_T`` (``h``: eq. H6) from the map (eqs. H1–H2) with a new
    series effect ``z ~ N(0, 1)`` drawn per draw and series (eq. H4), so the bands carry
    the between-series spread. All conditions share one radius (the grid's ``R``)."""
    import jax.numpy as jnp

    from .._params import Params

    hier = require_hierarchy(post)
    R = {c["R_mm"] for c in conditions}
    if len(R) > 1:
        raise UserError(f"--condition: one R_mm per prediction, got {sorted(R)}")
    R_mm = R.pop()
    ref = hier["reference"]
    cond = Conditions(
        series=tuple(condition_label(c) for c in conditions),
        T_C=np.array([c["T_C"] for c in conditions]), RH=np.array([c["RH"] for c in conditions]),
        flow=np.array([c["flow"] for c in conditions]),
        w_L=np.array([c["w_L"] for c in conditions]), R_mm=np.full(len(conditions), R_mm),
        material=np.array([hier["materials"].index(c["material"]) for c in conditions]),
        materials=tuple(hier["materials"]), T_ref=ref["T_C"], RH_ref=ref["RH"],
        w_ref=ref["w_L"], R_ref=ref["R_mm"])
    rng = np.random.default_rng(seed)
    n, S = post.n, len(conditions)
    z = {e: rng.standard_normal((n, S)) for e in EFFECTS}

    coef = {k: jnp.asarray(v) for k, v in hier["draws"].items()}
    D, x = map_kinetics_draws(coef, cond, {e: jnp.asarray(v) for e, v in z.items()},
                              d_law=hier["d_law"])
    flux = post.settings.surface == "flux"  # x is h (eq. H6), else t_T (eq. H1)
    settings = dataclasses.replace(post.settings, series=cond.series, R_mm=float(R_mm))
    # bonds per material (eq. H5): the new series takes its material's i_T and k
    bonds = {b: (hier["draws"][b][:, cond.material] if b in hier["draws"] else getattr(post, b))
             for b in BOND_SITES}
    params = Params(i_T=bonds["i_T"], D=np.asarray(D), t_T=None if flux else np.asarray(x),
                    k=bonds["k"], R=R_mm)
    # the per-series noise sites (sigma_Ic) belong to the calibrated series, not these
    noise = {k: v for k, v in post.noise.items() if np.ndim(v) == 1}
    return dataclasses.replace(post, params=params, settings=settings,
                               h=np.asarray(x) if flux else None, noise=noise)


def outside_calibrated(post, c: dict) -> list[str]:
    """The keys of a new condition outside the range of the calibrated series."""
    series = post.hierarchy["series"]
    out = []
    for key in CONDITION_RANGES:
        vals = [float(s[key]) for s in series.values()]
        if not min(vals) - 1e-12 <= c[key] <= max(vals) + 1e-12:
            out.append(f"{key}={c[key]:g} (calibrated {min(vals):g}-{max(vals):g})")
    return out
