"""One compiled NUTS pipeline for many data sets of the same design (SBC, recovery studies),
and the curvature start of NUTS's mass matrix that it and the CLI's runner share
(:func:`curvature_points`, :func:`inverse_mass_from`).

``numpyro.infer.MCMC.run`` recompiles its collection loop on every call (its transform is a
new closure each time, so NumPyro's cache misses: ~3–4 s of XLA compilation per data set
here, and the process's memory maps grow until the kernel's map-count limit kills it). The
functions below build the whole pipeline — the start search of :func:`search_starts` and
the NUTS chains (NumPyro's functional ``hmc`` kernels under ``lax.scan``) — as one jitted
function of ``(key, obs, candidates)``, compiled once per design.
"""

from __future__ import annotations

import functools

import numpy as np

CURVATURE_STEP = 1e-3
"""Step of the curvature start's central differences in each unconstrained coordinate
(:func:`~._runner.start_inverse_mass`): 0.2 posterior sd of the tightest coordinate of the
bundled campaign (~0.005 in ``u``), so that the truncation error stays small, while the
rounding error, about ``4·1e-16·|U|/h²``, is ``4e-6`` for a potential of ``10⁴``."""
INV_MASS_RANGE = (1e-8, 1e2)
"""The inverse masses the curvature start may give: a curvature below ``0.01`` (a flat
coordinate) gives 100, one above ``1e8`` (a kink of the potential within the step, read as
a huge curvature) gives ``1e-8``."""


def curvature_points(flat, xp=np):
    """The points of the central differences about ``flat`` (d,): ``(2d + 1, d)``, the
    point itself, then ``+h`` along each coordinate, then ``−h`` (h: :data:`CURVATURE_STEP`)."""
    step = CURVATURE_STEP * xp.eye(flat.shape[0])
    return xp.concatenate([flat[None], flat[None] + step, flat[None] - step])


def inverse_mass_from(pe, xp=np):
    """``1/∂²U/∂u_i²`` from the potentials ``pe`` (2d + 1,) at :func:`curvature_points`,
    clipped to :data:`INV_MASS_RANGE`; 1 (numpyro's default) where the curvature is not
    positive or not finite."""
    d = (pe.shape[0] - 1) // 2
    curv = (pe[1:d + 1] + pe[d + 1:] - 2.0 * pe[0]) / CURVATURE_STEP**2
    ok = xp.isfinite(curv) & (curv > 0.0)
    inv = xp.clip(1.0 / xp.where(ok, curv, 1.0), *INV_MASS_RANGE)
    return xp.where(ok, inv, 1.0)


def compiled_inverse_mass(potential, best: dict):
    """:func:`~._runner.start_inverse_mass` inside a compiled program: the reciprocal
    curvature of ``potential`` at ``best`` (a dict of unconstrained sites), all
    :func:`curvature_points` in one vectorised call, in numpyro's order (the sites sorted,
    each flattened: ``ravel_pytree``'s order for a dict)."""
    import jax
    import jax.flatten_util as fu
    import jax.numpy as jnp

    flat, unravel = fu.ravel_pytree(best)
    pe = jax.vmap(lambda x: potential(unravel(x)))(curvature_points(flat, xp=jnp))
    return inverse_mass_from(pe, xp=jnp)


def descender(potential, *, steps: int, forward_mode: bool = False, lr: float = 0.05):
    """``descend(u) -> (u, potential)``: ``steps`` Adam steps on one start (pure JAX)."""
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.adam(lr)
    grad = jax.jacfwd(potential) if forward_mode else jax.grad(potential)

    def descend(u):
        def step(_, carry):
            u, state = carry
            g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), grad(u))
            upd, state = opt.update(g, state)
            return optax.apply_updates(u, upd), state

        u, _ = jax.lax.fori_loop(0, steps, step, (u, opt.init(u)))
        pe = potential(u)
        return u, jnp.where(jnp.isfinite(pe), pe, jnp.inf)

    return descend


def pick_starts(u: dict, pe, noise: dict, *, chains: int, basin_nats: float = 10.0,
                basin_sep: float = 0.5, jitter: float = 0.05, xp=None):
    """Chain starts from descended candidates ``u`` (leading axis n) with potentials ``pe``.

    Distinct basins first (greedy in potential order: a candidate within ``basin_nats`` of
    the best and farther than ``basin_sep`` from every picked one in some unconstrained
    coordinate), then the picked ones again in turn; each start is moved by
    ``jitter · noise[site]`` (standard normals shaped like the starts). Works on NumPy
    (``xp=numpy``, no compilation) and on JAX arrays (``xp=jax.numpy``, default).
    Returns ``(starts, pe_sorted)``.
    """
    if xp is None:
        import jax.numpy as xp
    order = xp.argsort(pe)
    n = pe.shape[0]
    flat = xp.concatenate([xp.reshape(x, (n, -1)) for _, x in sorted(u.items())], axis=1)
    slot = xp.arange(chains)
    picked = xp.where(slot == 0, order[0], 0)
    count = 1
    for j in range(1, n):
        c = order[j]
        dist = xp.max(xp.abs(flat[c][None, :] - flat[picked]), axis=1)
        far = xp.all((dist > basin_sep) | (slot >= count))
        take = (pe[c] <= pe[order[0]] + basin_nats) & far & (count < chains)
        picked = xp.where(take & (slot == count), c, picked)
        count = count + take.astype(int)
    picks = xp.where(slot < count, picked, picked[slot % count])
    starts = {name: x[picks] + jitter * noise[name] for name, x in u.items()}
    return starts, pe[order]


def search_starts(potential, cand: dict, key, *, chains: int, n_opt: int, steps: int,
                  forward_mode: bool = False, lr: float = 0.05, basin_nats: float = 10.0,
                  basin_sep: float = 0.5, jitter: float = 0.05):
    """Chain starts robust to bad prior draws, in one pure-JAX function (jit-friendly).

    The candidates ``cand`` (unconstrained prior draws, leading axis n) are scored by their
    potential (a failed solve scores +∞); the best ``n_opt`` are descended by Adam for
    ``steps`` steps (:func:`descender`, vectorised); :func:`pick_starts` starts the chains,
    distinct basins first, so that a second mode found by the search gets a chain.

    Returns ``(starts, pe, best)``: starts with leading axis ``chains``, the potentials of
    the descended candidates in increasing order (all +∞: no valid start), and the best
    descended candidate (before the chains' jitter).
    """
    import jax
    import jax.numpy as jnp

    pe0 = jax.vmap(potential)(cand)
    pe0 = jnp.where(jnp.isfinite(pe0), pe0, jnp.inf)
    top = jnp.argsort(pe0)[:n_opt]
    u0 = jax.tree.map(lambda x: x[top], cand)
    u, pe = jax.vmap(descender(potential, steps=steps, forward_mode=forward_mode, lr=lr))(u0)
    # a candidate that started invalid stays invalid (its gradient was zeroed)
    pe = jnp.where(jnp.isfinite(pe0[top]), pe, jnp.inf)
    keys = jax.random.split(key, len(u))
    noise = {name: jax.random.normal(k, (chains,) + x.shape[1:])
             for (name, x), k in zip(sorted(u.items()), keys, strict=True)}
    best = jax.tree.map(lambda x: x[jnp.argmin(pe)], u)
    starts, pe = pick_starts(u, pe, noise, chains=chains, basin_nats=basin_nats,
                             basin_sep=basin_sep, jitter=jitter)
    return starts, pe, best


def compiled_sampler(model, cfg):
    """``run(key, obs, cand) -> dict`` for a NumPyro ``model(obs)`` of fixed shapes.

    ``cfg``: the CLI's :class:`~._runner.RunConfig` (chains, warmup, draws, target_accept,
    max_tree_depth, dense_mass, init_steps, n_opt, init_mass, chain_method; forward-mode
    gradients for diffrax), so that a study runs the calibration's own sampler settings: with
    ``init_mass = "curvature"`` (and the exact solver, as in the CLI) NUTS starts from the
    reciprocal curvature at the search's best point (:func:`compiled_inverse_mass`, the
    computation of :func:`~._runner.start_inverse_mass` inside the compiled program), else
    from numpyro's unit matrix.

    ``cand``: unconstrained start candidates (:func:`search_starts`). The result holds the
    constrained draws ``samples[site]`` (chains, draws, ...), ``diverging`` (chains, draws),
    ``num_steps``, the unconstrained draws ``z`` with their ``potential_energy`` (for
    :func:`~cembond_jax.calibration._modes.mode_weights`), the candidates' potentials
    ``init_pe``, the first ``inverse_mass`` (d,) (ones for the unit matrix) and the matrix
    each chain's warmup started from, ``nuts_inverse_mass`` (numpyro's ``adapt_state``:
    per chain (d,), or its diagonal matrix (d, d) with ``dense_mass``).

    The chains run as ``cfg.chain_method`` resolves (:func:`~._runner.chain_method_for`,
    the CLI's choice): ``"parallel"`` — one chain per CPU device by ``pmap`` (the caller
    asked JAX for the devices first, :func:`~._runner.configure_devices`), the start search
    in a jitted program of its own before it (docs/performance.md §8: 1.8× faster than one
    after another on 2 cores over 10 SBC data sets, 2.3× after the first);
    ``"sequential"`` — one after another inside one jitted program (``lax.map``), so that
    NUTS trees do not run in lock-step; ``"vectorized"`` —
    ``vmap`` over the chains (lock-step). ``run.chain_method`` says which.
    """
    import jax
    import jax.numpy as jnp
    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import constrain_fn, potential_energy

    from ._runner import chain_method_for

    cfg.check()  # the RunConfig's own field checks (init_mass among them), as run_nuts does
    forward_mode = cfg.solver == "diffrax"
    curvature = cfg.init_mass == "curvature" and not forward_mode
    method = chain_method_for(cfg)
    if method == "parallel" and jax.local_device_count() < cfg.chains:
        import warnings

        warnings.warn(f"chain_method 'parallel' needs {cfg.chains} devices, JAX has "
                      f"{jax.local_device_count()}: the chains run one after another",
                      stacklevel=2)
        method = "sequential"

    def potential_gen(obs):
        return lambda z: potential_energy(model, (obs,), {}, z)

    init_kernel, sample_kernel = hmc(potential_fn_gen=potential_gen, algo="NUTS")

    def start(key, obs, cand):
        k_init, k_chain = jax.random.split(key)
        starts, pe, best = search_starts(potential_gen(obs), cand, k_init, chains=cfg.chains,
                                         n_opt=cfg.n_opt, steps=cfg.init_steps,
                                         forward_mode=forward_mode)
        inv = (compiled_inverse_mass(potential_gen(obs), best) if curvature
               else jnp.ones(sum(int(np.size(x)) for x in jax.tree.leaves(best))))
        return starts, jax.random.split(k_chain, cfg.chains), inv, pe

    def chain(z0, k, inv, obs):
        state = init_kernel(z0, cfg.warmup, inverse_mass_matrix=inv,
                            target_accept_prob=cfg.target_accept,
                            max_tree_depth=cfg.max_tree_depth, dense_mass=cfg.dense_mass,
                            forward_mode_differentiation=forward_mode,
                            model_args=(obs,), rng_key=k)
        mass0 = state.adapt_state.inverse_mass_matrix  # what warmup starts from

        def step(s, _):
            s = sample_kernel(s, model_args=(obs,))
            return s, (s.z, s.potential_energy, s.diverging, s.num_steps)

        state, _ = jax.lax.scan(lambda s, _: (sample_kernel(s, model_args=(obs,)), None),
                                state, None, length=cfg.warmup)
        _, (z, pe, div, nsteps) = jax.lax.scan(step, state, None, length=cfg.draws)
        x = jax.vmap(lambda zz: constrain_fn(model, (obs,), {}, zz))(z)
        return x, z, pe, div, nsteps, mass0

    def result(pe, inv, chains):
        samples, z, pe_draws, div, nsteps, mass0 = chains
        return {"samples": samples, "z": z, "potential_energy": pe_draws, "diverging": div,
                "num_steps": nsteps, "init_pe": pe, "inverse_mass": inv,
                "nuts_inverse_mass": mass0}

    if method == "parallel":
        start_jit = jax.jit(start)
        chains_pmap = jax.pmap(chain, in_axes=(0, 0, None, None))

        def run(key, obs, cand):
            starts, keys, inv, pe = start_jit(key, obs, cand)
            return result(pe, inv, chains_pmap(starts, keys, inv, obs))

        run.chain_method = method
        return run

    def run_one(key, obs, cand):
        starts, keys, inv, pe = start(key, obs, cand)

        def one(a):
            return chain(*a, inv, obs)

        mapped = jax.vmap(one) if method == "vectorized" else functools.partial(jax.lax.map, one)
        return result(pe, inv, mapped((starts, keys)))

    run = jax.jit(run_one)
    run.chain_method = method
    return run
