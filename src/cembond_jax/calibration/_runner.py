"""NUTS runner: chains, seeding, robust initialisation, failed solves rejected.

``jax_num_cpu_devices`` must be set before JAX's backend starts, so the CLI calls
:func:`configure_devices` first thing; library users who want parallel chains call it
before any JAX computation (otherwise the chains run vectorized on one device).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from .._errors import UserError
from ..data import in_range
from ..kinetics import SOLVERS
from ..physics import D_LAWS
from ..strength import STRENGTH_LAWS
from ._compiled import curvature_points, descender, inverse_mass_from, pick_starts
from ._hierarchy import BOND_SITES, BONDS, HIERARCHIES, check_hierarchy, latent_names
from ._likelihood import CLOCK_NODES, CLOCK_REFINE_MAX, ROUNDING, ROUNDING_MAX
from ._model import (
    DEFAULT_N_NODES,
    DIFFUSION_SITES,
    SURFACE_SITES,
    ModelData,
    calibration_model,
)

CHAIN_METHODS = ("auto", "parallel", "vectorized", "sequential")
INIT_MASS = ("curvature", "identity")


def _int(lo, hi=None):
    def ok(v):
        return (not isinstance(v, bool) and isinstance(v, int) and v >= lo
                and (hi is None or v <= hi))
    return ok, (f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}")


def real_in(lo, hi, lo_open=False, hi_open=False):
    """``(check, what)`` for a finite number in the interval (ends closed by default)."""
    ok = in_range(lo, hi, lo_open=lo_open, hi_open=hi_open)
    return ok, f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _choice(*names):
    return (lambda v: v in names), f"one of {', '.join(names)}"


class _OneOf:
    """The names of a registry, read when a value is checked (a law or solver registered
    after this module was imported counts too)."""

    def __init__(self, registry):
        self.registry = registry

    def __call__(self, v) -> bool:
        return isinstance(v, str) and v in self.registry

    def __str__(self) -> str:
        return f"one of {', '.join(self.registry)}"


FIELD_CHECKS = {
    "chains": _int(1),
    "warmup": _int(0),
    "draws": _int(1),
    "seed": _int(0, 2**31 - 1),
    "target_accept": real_in(0.5, 1.0, hi_open=True),
    "max_tree_depth": _int(1, 15),
    "dense_mass": ((lambda v: isinstance(v, bool)), "true or false"),
    "chain_method": _choice(*CHAIN_METHODS),
    "n_nodes": _int(4),
    "smoothing": real_in(0.0, 0.1, hi_open=True),
    "solver": (_OneOf(SOLVERS), _OneOf(SOLVERS)),
    "law": (_OneOf(STRENGTH_LAWS), _OneOf(STRENGTH_LAWS)),
    "surface": (_OneOf(SURFACE_SITES), _OneOf(SURFACE_SITES)),
    "diffusion": (_OneOf(DIFFUSION_SITES), _OneOf(DIFFUSION_SITES)),
    "rtol": real_in(0.0, 1.0, lo_open=True, hi_open=True),
    "atol": real_in(0.0, 1.0, lo_open=True, hi_open=True),
    "clock_nodes": _int(1, 21),
    "clock_refine": _int(0, CLOCK_REFINE_MAX),
    "outliers": ((lambda v: isinstance(v, bool)), "true or false"),
    "rounding_components": _int(1, ROUNDING_MAX),
    "hierarchy": _choice(*HIERARCHIES),
    "d_law": _choice(*D_LAWS),
    "size_exponent": ((lambda v: isinstance(v, bool)), "true or false"),
    "bonds": _choice(*BONDS),
    "init_candidates": _int(1),
    "init_steps": _int(0),
    "init_mass": _choice(*INIT_MASS),
    "progress_bar": ((lambda v: v is None or isinstance(v, bool)), "true, false or unset"),
}
"""What each :class:`RunConfig` field must be: ``(check, what)``; config files and CLI
options are validated against the same table."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Sampler and forward-model settings (all recorded with the run), checked when made.

    Raises:
        UserError: a field outside :data:`FIELD_CHECKS` (or over a resource limit).
    """

    chains: int = 4
    warmup: int = 1000
    draws: int = 1000
    seed: int = 0
    target_accept: float = 0.8
    max_tree_depth: int = 10
    dense_mass: bool = False  # dense: faster on the reference campaign, but see docs §3
    chain_method: str = "auto"
    n_nodes: int = DEFAULT_N_NODES
    smoothing: float = 0.002
    solver: str = "exact"
    law: str = "field"  # a name of strength.STRENGTH_LAWS
    surface: str = "dirichlet"  # a key of _model.SURFACE_SITES: "dirichlet" | "flux"
    diffusion: str = "constant"  # a key of _model.DIFFUSION_SITES: "constant" | "clogging"
    rtol: float = 1e-7
    atol: float = 1e-10
    clock_nodes: int = CLOCK_NODES  # Gauss–Hermite nodes of the sample clocks (1: none)
    clock_refine: int = 0  # parts per gap of the clock curves' nodes (0: from the start, eq. L1)
    outliers: bool = True  # the outlier component of the strength likelihood (eq. L4)
    rounding_components: int = ROUNDING  # per weighing's rounding error (eq. L7; 1: Gaussian)
    hierarchy: str = "independent"  # _hierarchy.HIERARCHIES: "independent" | "conditions"
    d_law: str = "vapour_pressure"  # D's temperature law under "conditions" (eqs. D7-D8)
    size_exponent: bool = False  # sample ρ of eq. H2 (default: R only through s = Dt/R²)
    bonds: str = "shared"  # _hierarchy.BONDS: i_T and k shared or per material (eq. H5)
    init_candidates: int = 256
    init_steps: int = 300
    init_mass: str = "curvature"  # NUTS's first inverse mass matrix (start_inverse_mass)
    progress_bar: bool | None = None  # None: sys.stderr.isatty()

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        from .._limits import check_limit

        for f in dataclasses.fields(self):
            ok, what = FIELD_CHECKS[f.name]
            v = getattr(self, f.name)
            if not ok(v):
                raise UserError(f"{f.name} must be {what}, got {v!r}")
        check_hierarchy(self.hierarchy, self.surface, self.bonds)
        check_diffusion(self.diffusion, self.solver, self.hierarchy)
        check_limit("chains", self.chains, "chains")
        check_limit("samples", self.warmup + self.draws, "warmup + draws")
        check_limit("n_nodes", self.n_nodes, "n_nodes")

    @property
    def n_opt(self) -> int:
        """How many of the best start candidates the start search descends."""
        return max(2 * self.chains, 8)

    def model_kwargs(self) -> dict:
        """The keywords of :func:`calibration_model` for this configuration.

        ``clock_refine = 0`` (auto, not yet resolved) gives the clock nodes alone (1): the
        start search scores and descends on them, and :func:`resolve_clock_refine` makes
        the value concrete before the sampler's model is built (eq. L1)."""
        kw = dict(n_nodes=self.n_nodes, smoothing=float(self.smoothing), solver=self.solver,
                  law=self.law, surface=self.surface, clock_nodes=self.clock_nodes,
                  clock_refine=max(self.clock_refine, 1), outliers=self.outliers,
                  rounding=self.rounding_components)
        if self.hierarchy != "independent":
            kw.update(hierarchy=self.hierarchy, d_law=self.d_law,
                      size_exponent=self.size_exponent, bonds=self.bonds)
        if self.diffusion != "constant":  # eq. M8: gradients by its sensitivities (eq. M9)
            kw["diffusion"] = self.diffusion
            kw["solver_opts"] = {"rtol": float(self.rtol), "atol": float(self.atol)}
        elif self.solver == "diffrax":
            kw["solver_opts"] = {"rtol": float(self.rtol), "atol": float(self.atol),
                                 "adjoint": "forward"}
        return kw


def check_diffusion(diffusion: str, solver: str, hierarchy: str = "independent") -> None:
    """A diffusion law other than constant ``D`` (pore clogging, eq. K11) is solved by
    diffrax only (eq. M8 is nonlinear) and is not built into the conditions hierarchy."""
    from .._cli_simulate import check_diffusion as solver_of

    solver_of(diffusion, solver, "diffusion")  # the one check of a law's solver
    if diffusion != "constant" and hierarchy != "independent":
        raise UserError(f"diffusion {diffusion!r} is not built into the {hierarchy} "
                        "hierarchy yet: calibrate it with independent series")


def configure_devices(chains: int, solver: str = "exact") -> int:
    """Ask JAX for ``chains`` CPU devices (parallel chains); call before JAX computes.

    Returns the number of devices JAX will have. With the exact path 4 devices on 2 cores
    time-share and still beat vectorized chains (docs/calibration.md §3); the diffrax path
    cannot run under ``pmap`` (diffrax #765) and needs one device.
    """
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    import jax

    n = max(1, int(chains)) if solver == "exact" else 1
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backend already started: keep what it has
        pass
    return n


def chain_method_for(cfg: RunConfig) -> str:
    """How the chains of ``cfg`` run: ``cfg.chain_method``, or for ``"auto"`` ``"parallel"``
    (``pmap``, one chain per CPU device) where the exact solver has a device per chain
    (:func:`configure_devices`), else ``"sequential"`` (the CLI's sampler and the studies'
    compiled one, :func:`~._compiled.compiled_sampler`, alike)."""
    import jax

    if cfg.chain_method != "auto":
        if cfg.chain_method == "parallel" and cfg.solver == "diffrax":
            raise UserError("chain_method 'parallel' does not work with --solver diffrax "
                            "(diffrax issue #765): use 'vectorized' or 'sequential'")
        return cfg.chain_method
    # Measured (docs/calibration.md §3): pmap over chains (4 CPU devices time-sharing 2
    # cores) is ~3x faster than vectorized chains, whose NUTS trees run in lock-step; without
    # enough devices (or with diffrax, which breaks under pmap) chains run one after another.
    if cfg.chains > 1 and cfg.solver == "exact" and jax.local_device_count() >= cfg.chains:
        return "parallel"
    return "sequential"


def initial_values(data: ModelData, priors: dict, cfg: RunConfig, key):
    """Unconstrained starting points, one per chain, robust to bad starts, and NUTS's first
    inverse mass matrix (:func:`start_inverse_mass`; None: numpyro's unit matrix).

    ``init_candidates`` prior draws (NumPy) are scored by their potential (a failed solve
    scores +∞), the best ``cfg.n_opt`` (``max(2·chains, 8)``) descended by Adam for
    ``init_steps`` steps (:func:`~._compiled.descender`), and the chains started in
    distinct basins within 10 nats of the best where the search found several
    (:func:`~._compiled.pick_starts`), so that a second mode gets a chain and
    :func:`~._modes.mode_weights` can weigh it.
    """
    import jax
    import jax.numpy as jnp
    from numpyro.infer.util import potential_energy

    kw = cfg.model_kwargs()
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    unc = start_candidates(data, priors, cfg.init_candidates, rng, cfg)

    def potential(u):
        return potential_energy(calibration_model, (data, priors), kw, u)

    # two small compiled functions (scoring, one descent) and a NumPy pick compile faster
    # here than search_starts as one program (reference campaign: 4.8 s vs 8.8 s)
    t0 = time.perf_counter()
    score = jax.jit(jax.vmap(potential))
    pe0 = np.asarray(score({k: jnp.asarray(v) for k, v in unc.items()}))
    pe0 = np.where(np.isfinite(pe0), pe0, np.inf)
    _log(f"init scoring: {time.perf_counter() - t0:.1f} s")
    if not np.any(np.isfinite(pe0)):
        raise UserError("no valid starting point: every prior draw gives a non-finite "
                        "likelihood (check the data units and the priors)")
    top = np.argsort(pe0)[:cfg.n_opt]
    top = top[np.isfinite(pe0[top])]
    descend = jax.jit(descender(potential, steps=cfg.init_steps,
                                forward_mode=cfg.solver == "diffrax"))
    res = [descend({k: jnp.asarray(v[i]) for k, v in unc.items()}) for i in top]
    u = {k: np.stack([np.asarray(r[0][k]) for r in res]) for k in unc}
    pe = np.array([float(r[1]) for r in res])
    best = {k: v[int(np.argmin(pe))] for k, v in u.items()}  # pe: finite or +inf (descender)
    noise = {k: rng.standard_normal((cfg.chains,) + v.shape[1:]) for k, v in u.items()}
    starts, pe = pick_starts(u, pe, noise, chains=cfg.chains, xp=np)
    starts = {k: jnp.asarray(v) for k, v in starts.items()}
    _log(f"init search: {time.perf_counter() - t0:.1f} s; potentials {pe[:8]}")
    if not np.isfinite(pe[0]):
        raise UserError("no valid starting point: the optimisation from every start failed")
    if cfg.init_mass == "curvature" and cfg.solver == "exact":
        return starts, start_inverse_mass(score, best, cfg.init_candidates)
    return starts, None


def start_inverse_mass(score, start: dict, batch: int) -> np.ndarray:
    """NUTS's first diagonal inverse mass matrix (with ``dense_mass``, the diagonal of its
    first dense one): ``1/∂²U/∂u_i²`` at ``start``, the best point of the start search
    (descended near a mode, before the chains' jitter), by central differences of the
    potential ``U`` along each unconstrained coordinate ``u_i``
    (:func:`~._compiled.curvature_points`, :func:`~._compiled.inverse_mass_from`), clipped to
    :data:`~._compiled.INV_MASS_RANGE`; 1 (numpyro's default) where the curvature is not
    positive or not finite. ``1/∂²U/∂u_i²`` is the conditional variance of ``u_i``, smaller than its
    marginal one where coordinates are correlated: a start that warmup then adapts. The
    potentials are those of the search's scoring program ``score`` (the clock curves
    unrefined, ``clock_refine`` 1, as the search runs) in calls of its own ``batch``, padded
    with the start, so nothing new is compiled. The order is numpyro's for a diagonal mass
    matrix: the sites sorted by name, each flattened.

    Why: from the unit matrix, NUTS's first adaptation window of the bundled campaign took
    trees of ~700 leapfrog steps (the posterior's scales in ``u`` span ~0.005 to 1), 70 000
    of a chain's 106 000 steps; from the curvature its trees stay near 25 steps
    (docs/calibration.md §3). The adaptation then proceeds as before."""
    names = sorted(start)
    shapes = [np.shape(start[k]) for k in names]
    flat = np.concatenate([np.ravel(np.asarray(start[k], float)) for k in names])
    points = curvature_points(flat)  # (2d + 1, d)
    cuts = np.cumsum([int(np.prod(sh)) for sh in shapes])[:-1]  # the sites' columns
    pe = []
    for i in range(0, len(points), batch):
        rows = points[i:i + batch]
        n = len(rows)
        rows = np.concatenate([rows, np.repeat(flat[None], batch - n, axis=0)])
        cols = np.split(rows, cuts, axis=1)
        u = {k: c.reshape((batch,) + sh) for k, c, sh in zip(names, cols, shapes, strict=True)}
        pe.append(np.asarray(score(u), float)[:n])
    return inverse_mass_from(np.concatenate(pe))


def resolve_clock_refine(cfg: RunConfig, priors: dict, init: dict) -> RunConfig:
    """``clock_refine = 0`` (auto) made concrete from the chains' starts: the
    :func:`~._likelihood.clock_refinement` of their median ``clock_sd``, so that the clock
    curves' nodes stay within :data:`~._likelihood.CLOCK_GAP_MAX` of each other in ``ln t``
    (the start search itself runs unrefined)."""
    if cfg.clock_refine > 0:
        return cfg
    refine = 1
    if cfg.clock_nodes > 1 and "clock_sd" in init:
        from numpyro.distributions.transforms import biject_to

        from ._likelihood import clock_refinement
        from ._priors import numpyro_dist

        to = biject_to(numpyro_dist(priors["clock_sd"]).support)
        tau = float(np.median(np.asarray(to(np.asarray(init["clock_sd"])))))
        refine = clock_refinement(tau, cfg.clock_nodes)
        _log(f"clock_sd at the starts {tau:.3g}: clock_refine {refine}")
    return dataclasses.replace(cfg, clock_refine=refine)


def _unconstrain(name: str, priors: dict, x) -> np.ndarray:
    """A latent site's values in the unconstrained coordinate NUTS samples."""
    from ._priors import numpy_unconstrain

    if name == "I_c_true":  # Uniform(0, 1): logit
        y = np.clip(np.asarray(x, float), 1e-12, 1 - 1e-12)
        return np.log(y) - np.log1p(-y)
    return numpy_unconstrain(priors[name], x)


def start_candidates(data: ModelData, priors: dict, n: int, rng,
                     cfg: RunConfig | None = None) -> dict:
    """``n`` unconstrained start candidates per latent site: prior draws (NumPy, no
    compilation), and the measured I_c of each sample for its latent true index."""
    from ._priors import PER_MATERIAL, PER_SERIES, numpy_draws

    S = len(data.series)
    M = len(data.conditions.materials) if data.conditions is not None else 0
    out = {}
    for name in _latent_sites(data, cfg):
        if name == "I_c_true":  # start near the measured I_c of each sample
            obs = np.clip(data.st_ic_obs[data.latent_rows], 0.02, 0.98)
            x = np.broadcast_to(obs, (n, obs.size)).copy()
        else:
            per_material = name in PER_MATERIAL or (cfg is not None and cfg.bonds == "material"
                                                    and name in BOND_SITES)
            shape = (n, S) if name in PER_SERIES else (n, M) if per_material else (n,)
            x = numpy_draws(priors[name], shape, rng)
        out[name] = _unconstrain(name, priors, x)
    return out


def _log(msg: str) -> None:
    if os.environ.get("CEMBOND_DEBUG"):
        print(msg, file=sys.stderr)


def _latent_sites(data: ModelData, cfg: RunConfig | None = None) -> list[str]:
    cfg = cfg or RunConfig()
    if cfg.hierarchy == "conditions":
        names = ["i_T", *latent_names(cfg.size_exponent, cfg.surface), "k"]
    else:
        names = ["i_T", "D_mm2_per_h", SURFACE_SITES[cfg.surface], "k"]
    names += DIFFUSION_SITES[cfg.diffusion]
    if data.unit == "kPa":
        names.append("sigma_L_kPa")
    if data.infer_sigma_Ic:
        names.append("sigma_Ic")
    names.append("sigma_log")
    if cfg.clock_nodes > 1:
        names.append("clock_sd")
    if cfg.outliers:
        names.append("outlier_frac")
    if data.latent_rows.size:
        names.append("I_c_true")
    return names


@dataclasses.dataclass
class RunResult:
    mcmc: object
    samples: dict  # site -> (chains, draws, ...)
    extra: dict  # sample stats -> (chains, draws)
    chain_method: str
    wall_s: float
    data: ModelData
    priors: dict
    cfg: RunConfig
    init_s: float = 0.0
    modes: object = None  # _modes.Modes (one mode: equal chain weights)


def run_nuts(data: ModelData, priors: dict, cfg: RunConfig) -> RunResult:
    """Run NUTS on the calibration model; same ``cfg.seed`` → same draws."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer import MCMC, NUTS

    cfg.check()
    method = chain_method_for(cfg)
    progress = sys.stderr.isatty() if cfg.progress_bar is None else cfg.progress_bar
    t0 = time.perf_counter()
    key = jax.random.PRNGKey(cfg.seed)
    k_init, k_run = jax.random.split(key)
    init, inv_mass = initial_values(data, priors, cfg, k_init)
    if inv_mass is None:  # record what ran: the unit matrix (diffrax, or asked for)
        cfg = dataclasses.replace(cfg, init_mass="identity")
    cfg = resolve_clock_refine(cfg, priors, init)
    init_s = time.perf_counter() - t0
    kernel = NUTS(
        calibration_model,
        target_accept_prob=float(cfg.target_accept),
        max_tree_depth=int(cfg.max_tree_depth),
        dense_mass=bool(cfg.dense_mass),
        inverse_mass_matrix=None if inv_mass is None else jnp.asarray(inv_mass),
        forward_mode_differentiation=cfg.solver == "diffrax",
    )
    mcmc = MCMC(
        kernel,
        num_warmup=cfg.warmup,
        num_samples=cfg.draws,
        num_chains=cfg.chains,
        chain_method=method,
        progress_bar=progress,
    )
    if cfg.chains == 1:
        init = {k: v[0] for k, v in init.items()}
    mcmc.run(
        k_run, data, priors, init_params=init,
        extra_fields=("diverging", "num_steps", "accept_prob", "energy", "potential_energy"),
        **cfg.model_kwargs(),
    )
    samples = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
    extra = {k: np.asarray(v) for k, v in mcmc.get_extra_fields(group_by_chain=True).items()}
    modes = find_modes(data, priors, samples, extra["potential_energy"], cfg)
    wall = time.perf_counter() - t0
    return RunResult(mcmc, samples, extra, method, wall, data, priors, cfg, init_s, modes)


def find_modes(data: ModelData, priors: dict, samples: dict, potential_energy,
               cfg: RunConfig | None = None):
    """Modes among the chains and their mass (eqs. W1–W2) from the constrained draws."""
    from ._modes import flatten_draws, mode_weights

    z = {name: _unconstrain(name, priors, samples[name])
         for name in _latent_sites(data, cfg)}
    return mode_weights(flatten_draws(z), np.asarray(potential_energy, float))
