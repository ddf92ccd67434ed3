"""The one reader of a calibration's ``posterior.nc`` (predict, design and figures use it).

``posterior.nc`` is ArviZ InferenceData. Its ``posterior`` group holds ``i_T``, ``k``,
``D_mm2_per_h`` and the surface site (``t_T_h`` under the paper's law, ``h_mm_per_h`` under
the flux law; these two on the ``series`` dim), under pore clogging (eq. K11) the shared
``i_max`` and ``m``, and optionally ``sigma_L_kPa``;
``sample_stats.mode_weight`` weighs the draws when the chains found several modes (eq. W2);
the attrs hold the run's settings (grid, smoothing, law, surface, solver, R, drying
conditions, diffusion law). :func:`read_posterior` returns all of it as a :class:`Posterior`: the
parameters as a :class:`~cembond_jax.Params` pytree of arrays and the settings as a
:class:`RunSettings`, so that every consumer evaluates the model the calibration fitted.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

from .._errors import UserError
from .._params import Params
from ._hierarchy import BOND_SITES
from ._model import DEFAULT_N_NODES, DIFFUSION_SITES, SURFACE_SITES

REQUIRED = ("i_T", "D_mm2_per_h", "k")  # and the surface site of SURFACE_SITES
NOISE_SITES = ("sigma_Ic", "sigma_log", "clock_sd", "outlier_frac")
"""The measurement model's sites (eqs. L1–L5), read into :attr:`Posterior.noise` when
present (``sigma_Ic`` per series)."""


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """The settings a posterior was calibrated with (defaults: those of older files).

    Attributes:
        series: series names, in the order of the ``series`` dim.
        R_mm: sample radius; T_C, RH: reference drying conditions (°C, fraction).
        n_nodes: MOL cells; smoothing: Heaviside width (eq. B2).
        law, solver: names of ``STRENGTH_LAWS`` and ``SOLVERS``.
        surface: a key of ``SURFACE_SITES`` (``"dirichlet"``: older files).
        diffusion: a key of ``DIFFUSION_SITES`` (``"constant"``: older files).
        synthetic: calibrated on synthetic data (labelled in every output).
    """

    series: tuple[str, ...]
    R_mm: float = 12.5
    T_C: float = 20.0
    RH: float = 0.43
    n_nodes: int = DEFAULT_N_NODES
    smoothing: float = 0.002
    law: str = "field"
    solver: str = "exact"
    synthetic: bool = False
    surface: str = "dirichlet"
    diffusion: str = "constant"


@dataclasses.dataclass(frozen=True)
class Posterior:
    """Flattened posterior draws (chains × draws) with the run's settings.

    Attributes:
        params: :class:`Params` of arrays: ``i_T``, ``k`` (n,) (or (n, S) with bonds per
            material, eq. H5: each series its material's draws), ``D``, ``t_T`` (n, S;
            ``None`` under the flux law), ``R`` the radius (float).
        h: the flux law's mass-transfer coefficient (n, S) in mm/h, or ``None``.
        sigma_L: capillary strength σ^Y_L per draw (n,) in kPa, or ``None`` (ratio data).
        weights: normalised draw weights (n,) when several modes were found, else ``None``.
        settings: :class:`RunSettings`.
        attrs: the raw attrs of the posterior group (then of the file).
        noise: draws of the measurement model's sites present in the file
            (:data:`NOISE_SITES`: ``sigma_Ic`` (n, S), the others (n,)); empty for files
            without them.
        diffusion_draws: the diffusion law's sites (``DIFFUSION_SITES``: ``i_max``, ``m``
            (n,) under pore clogging, eq. K11); empty for constant ``D``.
        hierarchy: under the conditions hierarchy (eqs. H1–H3), ``{"d_law", "materials",
            "reference", "series": {name: conditions}, "draws": {site: (n,) or (n, M)}}``
            (the map's coefficient draws); ``None`` for independent series.
    """

    params: Params
    sigma_L: np.ndarray | None
    weights: np.ndarray | None
    settings: RunSettings
    attrs: dict
    h: np.ndarray | None = None
    noise: dict = dataclasses.field(default_factory=dict)
    hierarchy: dict | None = None
    diffusion_draws: dict = dataclasses.field(default_factory=dict)

    # views used by the prediction code
    i_T = property(lambda self: self.params.i_T)
    D = property(lambda self: self.params.D)
    t_T = property(lambda self: self.params.t_T)
    k = property(lambda self: self.params.k)
    series = property(lambda self: self.settings.series)
    R_mm = property(lambda self: self.settings.R_mm)
    n_nodes = property(lambda self: self.settings.n_nodes)
    smoothing = property(lambda self: self.settings.smoothing)
    law = property(lambda self: self.settings.law)
    surface = property(lambda self: self.settings.surface)
    diffusion = property(lambda self: self.settings.diffusion)

    @property
    def diffusion_values(self) -> tuple:
        """The diffusion law's draws in the order the law takes them (each (n,)): ``()``
        for constant ``D``, ``(i_max, m)`` under pore clogging (eq. K11)."""
        return tuple(self.diffusion_draws[n] for n in DIFFUSION_SITES[self.diffusion])

    @property
    def surface_values(self) -> np.ndarray:
        """The per-series surface parameter (n, S) of :func:`~._model.forward`: ``t_T``
        (h) under the paper's law, ``h`` (mm/h) under the flux law."""
        return self.h if self.surface == "flux" else self.params.t_T

    @property
    def n(self) -> int:
        return int(np.shape(self.params.i_T)[0])

    def take(self, idx) -> Posterior:
        """The draws ``idx`` (their weights renormalised)."""
        idx = np.asarray(idx)
        p = self.params
        w = None if self.weights is None else self.weights[idx] / self.weights[idx].sum()
        return dataclasses.replace(
            self,
            params=Params(p.i_T[idx], p.D[idx], None if p.t_T is None else p.t_T[idx],
                          p.k[idx], p.R),
            sigma_L=None if self.sigma_L is None else self.sigma_L[idx],
            weights=w,
            h=None if self.h is None else self.h[idx],
            noise={k: v[idx] for k, v in self.noise.items()},
            diffusion_draws={k: v[idx] for k, v in self.diffusion_draws.items()},
            hierarchy=None if self.hierarchy is None else {
                **self.hierarchy,
                "draws": {k: v[idx] for k, v in self.hierarchy["draws"].items()}},
        )

    def resampled(self) -> Posterior:
        """Draws that follow the mode weights (systematic resampling, eq. W2); equal weights:
        the draws themselves."""
        if self.weights is None:
            return self
        from ._modes import systematic_index

        idx = systematic_index(self.weights, self.n, np.random.default_rng(0))
        return dataclasses.replace(self.take(idx), weights=None)

    def series_index(self, series: str | None, source: str = "posterior") -> int:
        """Index of ``series`` (default: the first) on the ``series`` dim."""
        if series is None:
            return 0
        if series not in self.series:
            raise UserError(
                f"{source}: series {series!r} not found; available: {', '.join(self.series)}"
            )
        return self.series.index(series)


def _number(attrs, name, default):
    v = attrs.get(name, default)
    try:
        v = float(np.asarray(v).ravel()[0])
    except (TypeError, ValueError, IndexError):
        raise UserError(f"posterior attribute {name} is not a number: {v!r}") from None
    if not math.isfinite(v):
        raise UserError(f"posterior attribute {name} must be finite, got {v}")
    return v


def decode_attr(v):
    """An attribute as written (``build_idata`` JSON-encodes dicts and lists)."""
    if isinstance(v, str):
        try:
            return json.loads(v)
        except ValueError:
            return v
    return v


def posterior_from_idata(idata, *, source: str = "posterior") -> Posterior:
    """The :class:`Posterior` of an InferenceData (checked; :class:`UserError` otherwise)."""
    if not hasattr(idata, "posterior"):
        raise UserError(f"{source}: no posterior group")
    post = idata.posterior
    attrs = dict(getattr(post, "attrs", {}))
    for k, v in dict(getattr(idata, "attrs", {}) or {}).items():
        attrs.setdefault(k, v)
    run = decode_attr(attrs.get("run_config", {}))
    run = run if isinstance(run, dict) else {}
    surface = str(attrs.get("surface", run.get("surface", "dirichlet")))
    if surface not in SURFACE_SITES:
        raise UserError(f"{source}: unknown surface {surface!r} (known: "
                        f"{', '.join(SURFACE_SITES)})")
    site = SURFACE_SITES[surface]
    diffusion = str(attrs.get("diffusion", run.get("diffusion", "constant")))
    if diffusion not in DIFFUSION_SITES:
        raise UserError(f"{source}: unknown diffusion {diffusion!r} (known: "
                        f"{', '.join(DIFFUSION_SITES)})")
    required = REQUIRED[:2] + (site,) + REQUIRED[2:] + DIFFUSION_SITES[diffusion]
    missing = [v for v in required if v not in post.data_vars]
    if missing:
        raise UserError(f"{source}: posterior lacks variable(s) {', '.join(missing)} "
                        "(not a cembond calibration)")

    def flat(name):
        v = post[name]
        extra = [d for d in v.dims if d not in ("chain", "draw")]
        if extra not in ([], ["series"]) and not (extra == ["material"] and name in BOND_SITES):
            raise UserError(f"{source}: variable {name} has unexpected dims {extra}")
        v = v.stack(sample=("chain", "draw")).transpose("sample", *extra)
        x = np.asarray(v.values, float)
        if not np.all(np.isfinite(x)):
            raise UserError(f"{source}: variable {name} has non-finite draws")
        return x

    x = {v: flat(v) for v in required + ("sigma_L_kPa",) + NOISE_SITES if v in post.data_vars}
    if x["i_T"].size == 0:
        raise UserError(f"{source}: posterior has no draws")
    for v in ("i_T", "k", "sigma_L_kPa", *DIFFUSION_SITES[diffusion]):
        if v in x and x[v].ndim != 1 and "material" not in post[v].dims:
            raise UserError(f"{source}: variable {v} must not be per series")
    for v in ("D_mm2_per_h", site, "sigma_Ic"):
        if v in x and x[v].ndim == 1:  # a one-series file without the series dim
            x[v] = x[v][:, None]
    from ._arviz import draw_weights

    w = draw_weights(idata)
    if w is not None and w.size != x["i_T"].shape[0]:
        raise UserError(f"{source}: sample_stats.mode_weight does not match the draws")
    S = x["D_mm2_per_h"].shape[1]
    if "series" in post["D_mm2_per_h"].dims:
        series = tuple(str(s) for s in post["D_mm2_per_h"].coords["series"].values)
    else:
        series = tuple(f"s{i}" for i in range(S))
    R_mm = _number(attrs, "R_mm", 12.5)
    settings = RunSettings(
        series=series,
        R_mm=R_mm,
        T_C=_number(attrs, "T_C", 20.0),
        RH=_number(attrs, "RH", 0.43),
        n_nodes=int(_number(attrs, "n_nodes", DEFAULT_N_NODES)),
        smoothing=_number(attrs, "smoothing", 0.002),
        law=str(run.get("law", "field")),
        solver=str(attrs.get("solver", run.get("solver", "exact"))),
        synthetic=bool(np.asarray(attrs.get("synthetic", False)).ravel()[0]),
        surface=surface,
        diffusion=diffusion,
    )
    hier = _hierarchy(post, attrs, source)
    for v in BOND_SITES:  # per material (eq. H5): each series takes its material's draws
        if x[v].ndim == 2 and "material" in post[v].dims:
            if hier is None:
                raise UserError(f"{source}: {v} per material without the conditions hierarchy")
            mats = list(hier["materials"])
            idx = [mats.index(hier["series"][s]["material"]) for s in series]
            hier["draws"][v] = x[v]
            x[v] = x[v][:, idx]
    params = Params(i_T=x["i_T"], D=x["D_mm2_per_h"], t_T=x.get("t_T_h"), k=x["k"], R=R_mm)
    noise = {v: x[v] for v in NOISE_SITES if v in x}
    return Posterior(params, x.get("sigma_L_kPa"), w, settings, attrs, h=x.get("h_mm_per_h"),
                     noise=noise, hierarchy=hier,
                     diffusion_draws={v: x[v] for v in DIFFUSION_SITES[diffusion]})


def _hierarchy(post, attrs: dict, source: str) -> dict | None:
    """The map's coefficient draws and conditions of a conditions-hierarchy posterior."""
    if str(attrs.get("hierarchy", "independent")) != "conditions":
        return None
    from ._hierarchy import MAP_SITES

    cond = decode_attr(attrs.get("conditions"))
    if not isinstance(cond, dict) or not {"materials", "reference", "series"} <= set(cond):
        raise UserError(f"{source}: a conditions-hierarchy posterior without its conditions")
    draws = {}
    for name in MAP_SITES:
        if name in post.data_vars:
            v = post[name]
            extra = [d for d in v.dims if d not in ("chain", "draw")]
            draws[name] = np.asarray(
                v.stack(sample=("chain", "draw")).transpose("sample", *extra).values, float)
    return {**cond, "d_law": str(attrs.get("d_law", "vapour_pressure")), "draws": draws}


def read_posterior(path: str | os.PathLike) -> Posterior:
    """Read a calibration's ``posterior.nc`` (:class:`UserError` for a missing or bad file)."""
    from ._arviz import from_netcdf

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise UserError(f"{path}: no such file")
    try:
        idata = from_netcdf(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad file
        raise UserError(f"{path}: not a readable posterior.nc ({type(exc).__name__})") from None
    return posterior_from_idata(idata, source=path)
