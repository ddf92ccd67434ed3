"""The NumPyro model: drying I_c(t) and strength σ^Y data of several series, jointly.

Sites (docs/calibration.md §1):

* ``i_T``, ``k`` and (strength in kPa) ``sigma_L_kPa`` are shared by all series (same brine,
  same bond law, same grains); ``D_mm2_per_h``, the surface site (``t_T_h`` under the
  paper's law, ``h_mm_per_h`` under the flux law: :data:`SURFACE_SITES`) and ``sigma_Ic``
  (the replicate noise of one measured I_c, above the balance resolution) live on the
  ``series`` plate.
* ``i_max``, ``m`` (``diffusion = "clogging"`` only, :data:`DIFFUSION_SITES`): the
  pore-clogging law ``D(i) = D₀ (1 − i/i_max)^m`` of eq. K11, shared by all series (same
  grains, same brine); ``D_mm2_per_h`` is then ``D₀``.
* ``clock_sd``: log-sd of the sample-to-sample drying clock (eq. L1), integrated out by
  Gauss–Hermite quadrature; ``sigma_log``: the lognormal load scatter of the strength;
  ``outlier_frac``: the weight of the outlier component (eq. L4).
* ``I_c_true`` (plate ``latent_obs``): the true index of each strength sample whose drying
  time is unknown (errors in variables, see :func:`calibration_model`).
* Observations: ``Ic_obs`` (plate ``ic_obs``: replicate means of an I_c table, eq. L6),
  ``Ic_var_obs`` (their sample variances, eq. L5) and ``samples_obs`` (plate
  ``strength_obs``: each strength sample's measured I_c and σ together, eq. L3).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import UserError
from ..data import IcTable, StrengthTable

DEFAULT_N_NODES = 32
TAU_MAX = 3.0
"""Largest clock log-sd the model evaluates (eq. L1); a proposal beyond it is rejected."""
CURVE_J0_ROOT_SQ = 5.78
"""``j₁² ≈ 5.7832`` (the first root of ``J₀`` squared, the slowest continuum decay rate),
rounded as it always was: :func:`curve_grid` needs only its scale ``R²/(j₁² D)``, and the
rounded value keeps the grid, hence the likelihood, unchanged."""
GRID = 128  # times of the per-series I_c → σ curve used for samples of unknown drying time
SURFACE_SITES = {"dirichlet": "t_T_h", "flux": "h_mm_per_h"}
"""The surface laws the calibration takes (``RunConfig.surface``, ``--surface``) and the
per-series site of each: the paper's prescribed surface (eq. K2, the onset time ``t_T``) or
the flux law (eq. K8, the mass-transfer coefficient ``h``; the onset follows, eq. K10)."""
DIFFUSION_SITES = {"constant": (), "clogging": ("i_max", "m")}
"""The diffusion laws the calibration takes (``RunConfig.diffusion``, ``--diffusion``; the
names of ``kinetics.DIFFUSION_LAWS``) and their shared sites, in the order the law takes
them: constant ``D`` (eq. K1, none) or pore clogging (eq. K11, ``i_max`` and ``m``)."""


def diffusion_of(name: str, values=()):
    """The :class:`~cembond_jax.kinetics.DiffusionLaw` ``name`` of
    :data:`DIFFUSION_SITES` with its sites' ``values`` (eq. K11), or ``None`` for constant
    ``D`` (the exact path then solves it)."""
    if not DIFFUSION_SITES[name]:
        return None
    from ..kinetics import diffusion_law

    return diffusion_law(name, *values)


@dataclasses.dataclass(frozen=True)
class ModelData:
    """Data arrays ready for the model (NumPy; built by :func:`prepare_data`)."""

    series: tuple[str, ...]
    R_mm: float
    unit: str  # "ratio" or "kPa"
    times: np.ndarray  # (T,) sorted unique drying times needed by the likelihood
    # I_c(t) rows (replicate means)
    ic_t: np.ndarray
    ic_series: np.ndarray
    ic_tidx: np.ndarray
    ic_obs: np.ndarray
    ic_row_sd: np.ndarray  # sample sd of the row's replicates, NaN where not given
    ic_n: np.ndarray  # replicates behind the row mean (1 where not given)
    # strength rows
    st_t: np.ndarray  # NaN where unknown
    st_series: np.ndarray
    st_tidx: np.ndarray  # index into times (0 where t unknown)
    st_has_t: np.ndarray
    st_ic_obs: np.ndarray
    st_sigma: np.ndarray
    st_n: np.ndarray
    st_ic_rows: np.ndarray  # strength rows with a measured I_c that is observed
    latent_rows: np.ndarray  # strength rows with unknown t (need a latent true I_c)
    floor: np.ndarray  # (S,) balance-resolution sd of one measured I_c, per series
    sample_ic_sd: float | None  # known sd of one measured I_c; None: infer sigma_Ic
    conditions: object = None  # _hierarchy.Conditions of the series (hierarchy "conditions")

    @property
    def infer_sigma_Ic(self) -> bool:
        return self.sample_ic_sd is None and (self.ic_obs.size + self.st_ic_rows.size) > 0

    @property
    def var_rows(self) -> np.ndarray:
        """I_c rows whose replicate sd is observed (n ≥ 2 and a finite sd, eq. L5)."""
        return np.flatnonzero((self.ic_n >= 2) & np.isfinite(self.ic_row_sd)).astype(np.int32)

    @property
    def ic_se(self) -> np.ndarray:
        """The row sd over √n (NaN where not given): what a plot's error bar shows."""
        return self.ic_row_sd / np.sqrt(self.ic_n)


def _series_index(names: tuple[str, ...], col) -> np.ndarray:
    lookup = {s: i for i, s in enumerate(names)}
    return np.array([lookup[str(s)] for s in col], dtype=np.int32)


def prepare_data(
    ic: IcTable,
    strength: StrengthTable,
    *,
    R_mm: float = 12.5,
    sample_ic_sd: float | None = None,
    ic_sd_floor: float | dict | None = None,
    sample_ic: str = "auto",
) -> ModelData:
    """Check the tables and build the model arrays.

    Args:
        ic: I_c(t) table of replicate means (may be empty: raw records carry their own I_c).
        strength: strength table (``sigma`` in ``"ratio"`` or ``"kPa"``); one row per sample
            when the campaign has raw records.
        R_mm: sample radius.
        sample_ic_sd: a known sd of one sample's measured I_c (above the resolution floor);
            default None: inferred per series (``sigma_Ic``), informed by the replicate sds
            of the I_c table (eq. L5) and the scatter of the records.
        ic_sd_floor: the balance-resolution sd of one measured I_c (a number or
            ``{series: number}``, :func:`resolution_floor`): it adds to each sample's noise
            in quadrature, and it does not average out in a replicate mean (replicates
            whose true values are within a resolution round alike).
        sample_ic: which measured I_c of strength samples enter the likelihood.
            ``"auto"`` (default): those without a drying time (they need it to place the
            sample on its curve), and all of them when the I_c table is empty (raw
            records) — but not those with a drying time when an I_c table is given,
            because such a table is normally the replicate means of the same weighings
            (``data convert``) and using both would count every weighing twice. ``"all"``:
            every finite one (when the I_c table comes from other samples). ``"none"``:
            only the latent rows.
    """
    if sample_ic not in ("auto", "all", "none"):
        raise UserError(f"[model] sample_ic must be auto, all or none, got {sample_ic!r}")
    if strength.unit not in ("ratio", "kPa"):
        raise UserError(f"strength unit must be 'ratio' or 'kPa', got {strength.unit!r}")
    if len(ic) == 0 and len(strength) == 0:
        raise UserError("no data: the I_c and strength tables are both empty")
    if len(strength) == 0:
        raise UserError("no strength data: i_T and k cannot be identified from I_c(t) alone")
    if not (np.isfinite(R_mm) and R_mm > 0):
        raise UserError(f"sample radius R_mm must be > 0, got {R_mm}")
    names: list[str] = []
    for s in list(ic.series) + list(strength.series):
        if str(s) not in names:
            names.append(str(s))
    series = tuple(names)

    ic_t = np.asarray(ic.t_h, float)
    ic_obs = np.asarray(ic.I_c, float)
    if np.any(~np.isfinite(ic_t)) or np.any(ic_t < 0):
        raise UserError("I_c table: drying times must be finite and >= 0 h")
    if np.any(~np.isfinite(ic_obs)):
        raise UserError("I_c table: I_c values must be finite")
    n_ic = np.where(np.isfinite(ic.n) & (np.asarray(ic.n) >= 1), ic.n, 1).astype(float)
    sd = np.asarray(ic.I_c_sd, float)
    if ic_sd_floor is None:
        floor = np.zeros(len(series))
    elif isinstance(ic_sd_floor, dict):
        floor = np.array([float(ic_sd_floor.get(s, 0.0)) for s in series])
    else:
        floor = np.full(len(series), float(ic_sd_floor))
    if np.any(~np.isfinite(floor)) or np.any(floor < 0):
        raise UserError("ic_sd_floor must be finite and >= 0")

    st_t = np.asarray(strength.t_h, float)
    st_sigma = np.asarray(strength.sigma, float)
    st_ic = np.asarray(strength.I_c, float)
    if np.any(~np.isfinite(st_sigma)) or np.any(st_sigma <= 0):
        raise UserError("strength table: sigma values must be finite and > 0")
    has_t = np.isfinite(st_t)
    if np.any(st_t[has_t] < 0):
        raise UserError("strength table: drying times must be >= 0 h")
    if np.any(~has_t & ~np.isfinite(st_ic)):
        raise UserError("strength table: each row needs a drying time t_h or a measured I_c")
    st_n = np.where(np.isfinite(strength.n) & (np.asarray(strength.n) >= 1), strength.n, 1)

    times = np.unique(np.concatenate([ic_t, st_t[has_t], [0.0]]))
    ic_tidx = np.searchsorted(times, ic_t).astype(np.int32)
    st_tidx = np.where(has_t, np.searchsorted(times, np.where(has_t, st_t, 0.0)), 0)

    return ModelData(
        series=series,
        R_mm=float(R_mm),
        unit=strength.unit,
        times=times,
        ic_t=ic_t,
        ic_series=_series_index(series, ic.series),
        ic_tidx=ic_tidx,
        ic_obs=ic_obs,
        ic_row_sd=np.where(np.isfinite(sd) & (sd >= 0), sd, np.nan),
        ic_n=n_ic,
        st_t=st_t,
        st_series=_series_index(series, strength.series),
        st_tidx=st_tidx.astype(np.int32),
        st_has_t=has_t,
        st_ic_obs=st_ic,
        st_sigma=st_sigma,
        st_n=st_n.astype(float),
        st_ic_rows=_sample_ic_rows(st_ic, has_t, sample_ic, len(ic) > 0),
        latent_rows=np.flatnonzero(~has_t).astype(np.int32),
        floor=floor,
        sample_ic_sd=None if sample_ic_sd is None else float(sample_ic_sd),
    )


def _sample_ic_rows(st_ic, has_t, mode, have_ic_table) -> np.ndarray:
    """Strength rows whose measured I_c is observed (see ``prepare_data(sample_ic=…)``)."""
    use = np.isfinite(st_ic)
    if mode == "none" or (mode == "auto" and have_ic_table):
        use &= ~has_t
    return np.flatnonzero(use).astype(np.int32)


def resolution_floor(samples, resolution_g: float, T_C: float = 20.0) -> dict:
    """Per-series floor ``δm/(√6 · median m_water,0)`` of the I_c standard error.

    ``I_c = Δm/m_water,0`` with both weighings rounded to ``δm``: the rounding error of Δm has
    sd ``δm/√6``, and replicates whose true values are within ``δm`` round alike, so it does
    not average out in a replicate mean.
    """
    from ..data import initial_water_g

    T = np.where(np.isfinite(samples.T_C), samples.T_C, T_C)
    water = np.asarray(initial_water_g(samples.m_grains_g, samples.w_L, T), float)
    out = {}
    for s in dict.fromkeys(samples.series.tolist()):
        m = samples.series == s
        out[str(s)] = float(resolution_g / math.sqrt(6.0) / np.median(water[m]))
    return out


# --------------------------------------------------------------------------- forward model


def simulate_series(i_T, D, x, k, t_h, *, R_mm, surface="dirichlet", **options):
    """One series' :func:`~cembond_jax.simulate` under a surface law of
    :data:`SURFACE_SITES`: ``x`` is ``t_T`` (h) for ``"dirichlet"`` (eq. K2), ``h`` (mm/h)
    for ``"flux"`` (eq. K8: ``FluxSurface(h)``, ``Params`` without ``t_T``). ``options``
    go to ``simulate`` (``diffusion=`` a diffusion law, eq. K11, with ``D`` its ``D₀``)."""
    from .._params import Params
    from .._simulate import simulate

    if surface == "flux":
        from ..kinetics import FluxSurface

        return simulate(Params(i_T=i_T, D=D, k=k, R=R_mm), t_h, surface=FluxSurface(x),
                        **options)
    return simulate(Params(i_T=i_T, D=D, t_T=x, k=k, R=R_mm), t_h, **options)


def forward(i_T, D, x, k, t_h, *, R_mm, n_nodes, smoothing, solver, solver_opts=None,
            law="field", surface="dirichlet", diffusion=None):
    """I_c, σ/σ_L and r_T of every series at times ``t_h``: arrays (S, T) and ok (S,).

    ``D`` and ``x`` have one entry per series: ``x`` is the surface parameter of
    ``surface`` (``t_T`` in h for ``"dirichlet"``, ``h`` in mm/h for ``"flux"``,
    :func:`simulate_series`); ``i_T`` and ``k`` are shared (scalars) or per series (S,)
    (bonds per material, eq. H5); ``law`` and ``solver`` are names
    of the registries (``STRENGTH_LAWS``, ``SOLVERS``); ``diffusion`` a
    :class:`~cembond_jax.kinetics.DiffusionLaw` shared by the series (eq. K11, ``D`` then
    ``D₀``; :func:`diffusion_of`) or ``None`` (constant ``D``). One
    :func:`~cembond_jax.simulate` per series: the calibration, predict and their tests share
    it. Differentiable; jit/vmap friendly.
    """
    import jax
    import jax.numpy as jnp

    opts = dict(solver_opts or {})
    if diffusion is not None:
        opts["diffusion"] = diffusion

    def one(D_s, x_s, i_s, k_s):
        sim = simulate_series(i_s, D_s, x_s, k_s, t_h, R_mm=R_mm, surface=surface,
                              n_nodes=n_nodes, solver=solver, law=law, smoothing=smoothing,
                              **opts)
        return sim.I_c, sim.sigma_ratio, sim.r_T, sim.ok

    D = jnp.asarray(D)
    args = (D, x, jnp.broadcast_to(i_T, D.shape), jnp.broadcast_to(k, D.shape))
    if solver == "diffrax":
        # one series after another: a vmapped diffrax loop runs every series to the longest
        # one's steps with both branches of its conditionals; six clogging solves with
        # their forward-mode gradient took 8.2× one solve vmapped and 6.0× by lax.map
        # (benchmarks/bench_diffrax.py --profile; benchmarks/README.md)
        return jax.lax.map(lambda a: one(*a), args)
    return jax.vmap(one)(*args)


def curve_grid(i_T, D, x, R_mm, surface="dirichlet", diffusion=None):
    """A time grid per series (S, GRID) spanning the whole I_c rise (to I_c ≈ 1): the slowest
    diffusion time ``R²/(j₁² D)`` plus the surface time: ``1/β`` (β of eq. K2, ``x = t_T``)
    for the paper's law, ``R/h`` for the flux law (``x = h``; the slowest Robin mode decays
    at ``2Bi·D/R² = 2h/R`` for small Bi, eq. M7). Under a diffusion law (eq. K11) the
    diffusion time uses ``D₀ · D(0.9)/D₀`` (at least ``D₀/1000``): the late rise is slowed by
    the clogged pores."""
    import jax.numpy as jnp

    from .._params import Params

    if diffusion is not None:
        D = D * jnp.maximum(diffusion.relative(0.9), 1e-3)

    if surface == "flux":
        t_surface = R_mm / x
    else:
        t_surface = 1.0 / Params(i_T=i_T, D=D, t_T=x).beta
    tau = R_mm**2 / (CURVE_J0_ROOT_SQ * D) + t_surface
    g = jnp.geomspace(1e-3, 40.0, GRID)
    return tau[:, None] * g[None, :]


def calibration_model(
    data: ModelData,
    priors: dict,
    *,
    n_nodes: int = DEFAULT_N_NODES,
    smoothing: float = 0.002,
    solver: str = "exact",
    solver_opts: dict | None = None,
    law: str = "field",
    surface: str = "dirichlet",
    clock_nodes: int | None = None,
    clock_refine: int = 1,
    outliers: bool = True,
    rounding: int = 1,
    hierarchy: str = "independent",
    d_law: str = "vapour_pressure",
    size_exponent: bool = False,
    bonds: str = "shared",
    diffusion: str = "constant",
    observe: bool = True,
    obs: dict | None = None,
):
    """The joint model of I_c(t) and σ^Y data (NumPyro; ``observe=False`` for prior draws).

    The measurement model is that of a lab (docs/calibration.md §1, eqs. L1–L7):

    * every sample dries on its own clock around its series curve, ``t → t·e^{τε}``,
      ``ε ~ N(0, 1)``, integrated out by Gauss–Hermite quadrature on ``clock_nodes`` nodes
      (default :data:`~._likelihood.CLOCK_NODES`; 1: no clock spread, no ``clock_sd``),
      the curves piecewise linear between them and ``clock_refine − 1`` more nodes in
      every gap (:func:`~._likelihood.clock_nodes`);
    * one sample's measured I_c and strength move together along the curve
      (:class:`~._likelihood.SampleRecords`): the I_c is censored at 1, ``ln σ`` is a
      mixture of the load scatter and (``outliers``) a broad component for broken samples;
      the balance's rounding of its I_c is ``rounding`` Gaussians per weighing (eq. L7);
    * a replicate-mean row of an I_c table is Gaussian around the clock-averaged curve with
      the variance of its replicates over n plus the resolution floor, and its sample sd is
      data, not truth (:class:`~._likelihood.ReplicateVariance`).

    ``surface`` (a key of :data:`SURFACE_SITES`) picks the surface law and its per-series
    site: ``t_T_h`` (eq. K2) or ``h_mm_per_h`` (eq. K8); the rest of the model is the same.
    ``diffusion`` (a key of :data:`DIFFUSION_SITES`) likewise adds the diffusion law's shared
    sites (``"clogging"``: ``i_max``, ``m`` of eq. K11, solved by eq. M8 on diffrax).

    ``hierarchy`` (:data:`~._hierarchy.HIERARCHIES`): ``"independent"`` samples each
    series' ``D`` and surface parameter from its prior; ``"conditions"`` makes them follow
    the drying map of the series' conditions (``data.conditions``) with calibrated
    coefficients and series effects (:func:`~._hierarchy.hierarchy_sites`, eqs. H1–H3,
    ``d_law`` the temperature law of ``D``, ``size_exponent`` the optional ``ρ``);
    ``bonds = "material"`` gives each material its own ``i_T`` and ``k`` (eq. H5, sites on
    the ``material`` plate), shared by the series of that material.

    Errors in variables: when a strength sample's drying time is unknown, a latent true
    index ``I_c_true ~ U(0, 1)`` carries it along its series' parametric curve
    (I_c(t), σ(t)) and its measured I_c observes that index.

    ``obs`` optionally replaces the observed values (``Ic_obs``, ``Ic_var_obs``,
    ``samples_obs``; same shapes) so that one compiled sampler serves many data sets (SBC).
    """
    import jax
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    from ._likelihood import CLOCK_NODES, SD_CENSOR_MIN, ReplicateVariance, SampleRecords
    from ._likelihood import clock_nodes as gauss_hermite
    from ._priors import numpyro_dist

    K = CLOCK_NODES if clock_nodes is None else int(clock_nodes)
    S = len(data.series)
    vr = data.var_rows
    o = {**observed_values(data), **(obs or {})}
    if bonds == "material":  # eq. H5: one i_T and one k per material
        with numpyro.plate("material", len(data.conditions.materials)):
            i_T = numpyro.sample("i_T", numpyro_dist(priors["i_T"]))[data.conditions.material]
    else:
        i_T = numpyro.sample("i_T", numpyro_dist(priors["i_T"]))
    if hierarchy == "conditions":
        from ._hierarchy import check_hierarchy, hierarchy_sites

        check_hierarchy(hierarchy, surface, bonds)
        D, x_surf = hierarchy_sites(data.conditions, priors, d_law=d_law,
                                    size_exponent=size_exponent, surface=surface)
    with numpyro.plate("series", S):
        if hierarchy != "conditions":
            D = numpyro.sample("D_mm2_per_h", numpyro_dist(priors["D_mm2_per_h"]))
            site = SURFACE_SITES[surface]  # t_T_h or h_mm_per_h
            x_surf = numpyro.sample(site, numpyro_dist(priors[site]))
        if data.infer_sigma_Ic:
            sigma_Ic = numpyro.sample("sigma_Ic", numpyro_dist(priors["sigma_Ic"]))
        else:
            sigma_Ic = jnp.full(S, data.sample_ic_sd or 0.0)
    if bonds == "material":
        with numpyro.plate("material", len(data.conditions.materials)):
            k = numpyro.sample("k", numpyro_dist(priors["k"]))[data.conditions.material]
    else:
        k = numpyro.sample("k", numpyro_dist(priors["k"]))
    law_d = diffusion_of(diffusion, [numpyro.sample(n, numpyro_dist(priors[n]))
                                     for n in DIFFUSION_SITES[diffusion]])
    if data.unit == "kPa":
        sigma_L = numpyro.sample("sigma_L_kPa", numpyro_dist(priors["sigma_L_kPa"]))
    else:
        sigma_L = 1.0
    sigma_log = numpyro.sample("sigma_log", numpyro_dist(priors["sigma_log"]))
    tau = numpyro.sample("clock_sd", numpyro_dist(priors["clock_sd"])) if K > 1 else 0.0
    pi = numpyro.sample("outlier_frac", numpyro_dist(priors["outlier_frac"])) \
        if outliers else 0.0

    # ---- the series curves at every needed time on every clock node (eq. L1)
    x, w = gauss_hermite(K, clock_refine)
    Kf = x.size  # the curves' nodes (K Gauss–Hermite nodes, refined)
    T = data.times.size
    # τ beyond TAU_MAX (prior density < e^-400) is rejected below; the clamp keeps every
    # clock time finite (an infinite τ made NaN times that diffrax refuses as unordered)
    tau_ok = jnp.isfinite(tau) & (tau <= TAU_MAX)
    tau_c = jnp.where(tau_ok, tau, 0.0)
    tk = (jnp.asarray(data.times)[:, None] * jnp.exp(tau_c * jnp.asarray(x))[None, :]).ravel()
    kw = dict(R_mm=data.R_mm, n_nodes=n_nodes, smoothing=smoothing, solver=solver,
              solver_opts=solver_opts, law=law, surface=surface, diffusion=law_d)
    if solver != "exact":  # diffrax saves at ascending times; the exact path takes any order
        order = jnp.argsort(tk)
        I_f, r_f, _, ok = forward(i_T, D, x_surf, k, tk[order], **kw)
        inv = jnp.argsort(order)
        I_f, r_f = I_f[:, inv], r_f[:, inv]
    else:
        I_f, r_f, _, ok = forward(i_T, D, x_surf, k, tk, **kw)
    I_all = I_f.reshape(S, T, Kf)
    ratio_all = r_f.reshape(S, T, Kf)
    ok_all = jnp.all(ok) & jnp.all(jnp.isfinite(I_all)) & jnp.all(jnp.isfinite(ratio_all)) & tau_ok
    # A failed solve (diffrax only) rejects the proposal instead of crashing the run.
    numpyro.factor("solver_ok", jnp.where(ok_all, 0.0, -jnp.inf))
    I_all = jnp.where(ok_all, I_all, 0.5)
    ratio_all = jnp.where(ok_all, ratio_all, 1.0)
    sd2 = sigma_Ic**2  # (S,)
    floor2 = jnp.asarray(data.floor) ** 2

    # ---- I_c(t) rows: replicate means and their sample variances (eqs. L5, L6)
    if data.ic_obs.size:
        s_ = data.ic_series
        Ik = I_all[s_, data.ic_tidx]  # (R, Kf); the weights of the refined nodes are 0
        mean = Ik @ w
        var_clock = ((Ik - mean[:, None]) ** 2) @ w
        n = jnp.asarray(data.ic_n)
        se = jnp.sqrt((sd2[s_] + var_clock) / n + floor2[s_])
        with numpyro.plate("ic_obs", data.ic_obs.size):
            numpyro.sample("Ic_obs", dist.Normal(mean, se),
                           obs=jnp.asarray(o["Ic_obs"]) if observe else None)
        if vr.size:
            v1 = sd2[s_[vr]] + var_clock[vr] + floor2[s_[vr]]
            thr = np.maximum(data.floor[s_[vr]], SD_CENSOR_MIN)
            with numpyro.plate("ic_var_obs", vr.size):
                numpyro.sample("Ic_var_obs", ReplicateVariance(data.ic_n[vr], v1, thr),
                               obs=jnp.asarray(o["Ic_var_obs"]) if observe else None)

    # ---- strength samples: their true I_c and strength ratio at each clock node
    n_st = data.st_sigma.size
    if n_st == 0:  # I_c(t) only (identifiability study; the CLI requires strength data)
        return
    I_s = I_all[data.st_series, data.st_tidx]  # (n, Kf)
    r_s = ratio_all[data.st_series, data.st_tidx]
    if data.latent_rows.size:
        L = data.latent_rows.size
        with numpyro.plate("latent_obs", L):
            I_true = numpyro.sample("I_c_true", dist.Uniform(0.0, 1.0))
        tg = curve_grid(i_T, D, x_surf, data.R_mm, surface, law_d)
        grid_args = (tg, D, x_surf, jnp.broadcast_to(i_T, D.shape), jnp.broadcast_to(k, D.shape))

        def on_grid(a):
            tt, Ds, xs, i_s, k_s = a
            return forward(i_s, Ds[None], xs[None], k_s, tt, **kw)

        # each series on its own grid: diffrax one after another, as forward does
        Ig, rg, _, okg = (jax.lax.map(on_grid, grid_args) if solver == "diffrax"
                          else jax.vmap(on_grid)(grid_args))
        Ig, rg = Ig[:, 0], rg[:, 0]
        okg = jnp.all(okg) & jnp.all(jnp.isfinite(Ig)) & jnp.all(jnp.isfinite(rg))
        numpyro.factor("solver_ok_grid", jnp.where(okg, 0.0, -jnp.inf))
        Ig = jnp.where(okg, Ig, jnp.linspace(0.0, 1.0, Ig.shape[-1]))
        rg = jnp.where(okg, rg, 1.0)
        ser = data.st_series[data.latent_rows]
        r_lat = jax.vmap(jnp.interp)(I_true, Ig[ser], rg[ser])
        I_s = I_s.at[data.latent_rows].set(jnp.broadcast_to(I_true[:, None], (L, Kf)))
        r_s = r_s.at[data.latent_rows].set(jnp.broadcast_to(r_lat[:, None], (L, Kf)))

    has_I = np.zeros(n_st, bool)
    has_I[data.st_ic_rows] = True
    s_ = data.st_series
    log_mu = jnp.log(sigma_L * jnp.maximum(r_s, 1e-12))
    with numpyro.plate("strength_obs", n_st):
        numpyro.sample(
            "samples_obs",
            SampleRecords(I_s, log_mu, x, w, jnp.sqrt(sd2[s_] + floor2[s_]),
                          sigma_log / jnp.sqrt(jnp.asarray(data.st_n)), pi, has_I,
                          # a mean row's rounding is one Gaussian (eq. L7)
                          sd_round=jnp.where(jnp.asarray(data.st_n) > 1, 0.0,
                                             jnp.asarray(data.floor)[s_]),
                          rounding=rounding),
            obs=jnp.asarray(o["samples_obs"]) if observe else None,
        )


def observed_values(data: ModelData) -> dict:
    """The observed values of the model's sites, by name (what ``calibration_model(obs=…)``
    replaces): ``Ic_obs`` (eq. L6), ``Ic_var_obs`` (eq. L5) and ``samples_obs`` (eq. L3)."""
    return {"Ic_obs": data.ic_obs, "Ic_var_obs": data.ic_row_sd[data.var_rows] ** 2,
            "samples_obs": sample_values(data)}


def sample_values(data: ModelData) -> np.ndarray:
    """The observed value of ``samples_obs``: ``[I_c, σ]`` per strength row (n, 2), the
    I_c entry 0 where it is not observed (:attr:`ModelData.st_ic_rows`)."""
    I = np.zeros(data.st_sigma.size)
    I[data.st_ic_rows] = data.st_ic_obs[data.st_ic_rows]
    return np.stack([I, data.st_sigma], axis=-1)
