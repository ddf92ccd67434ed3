"""One compiled NUTS pipeline for many data sets of the same design (SBC, recovery studies).

``numpyro.infer.MCMC.run`` recompiles its collection loop on every call (its transform is a
new closure each time, so NumPyro's cache misses: ~3–4 s of XLA compilation per data set
here, and the process's memory maps grow until the kernel's map-count limit kills it). The
functions below build the whole pipeline — the start search of :func:`search_starts` and
the NUTS chains (NumPyro's functional ``hmc`` kernels under ``lax.scan``) — as one jitted
function of ``(key, obs, candidates)``, compiled once per design.
"""

from __future__ import annotations

import dataclasses


def search_starts(potential, cand: dict, key, *, chains: int, n_opt: int, steps: int,
                  forward_mode: bool = False, lr: float = 0.05, basin_nats: float = 10.0,
                  basin_sep: float = 0.5, jitter: float = 0.05):
    """Chain starts robust to bad prior draws (pure JAX: jit- and vmap-friendly).

    The candidates ``cand`` (unconstrained prior draws, leading axis n) are scored by their
    potential (a failed solve scores +∞); the best ``n_opt`` are descended by Adam for
    ``steps`` steps (vectorised). Chains start, jittered, from descended candidates within
    ``basin_nats`` of the best, distinct basins first (candidates farther apart than
    ``basin_sep`` in some unconstrained coordinate), so that a second mode found by the
    search gets a chain; the picked starts are reused in turn where there are fewer.

    Returns ``(starts, pe)``: starts with leading axis ``chains``, and the potentials of the
    descended candidates in increasing order (all +∞: no valid start).
    """
    import jax
    import jax.numpy as jnp
    import optax

    def finite(x):
        return jnp.where(jnp.isfinite(x), x, jnp.inf)

    pe0 = finite(jax.vmap(potential)(cand))
    top = jnp.argsort(pe0)[:n_opt]
    u0 = jax.tree.map(lambda x: x[top], cand)
    opt = optax.adam(lr)
    grad = jax.jacfwd(potential) if forward_mode else jax.grad(potential)

    def descend(u):
        def step(_, carry):
            u, state = carry
            g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), grad(u))
            upd, state = opt.update(g, state)
            return optax.apply_updates(u, upd), state

        u, _ = jax.lax.fori_loop(0, steps, step, (u, opt.init(u)))
        return u, finite(potential(u))

    u, pe = jax.vmap(descend)(u0)
    # a candidate that started invalid stays invalid (its gradient was zeroed)
    pe = jnp.where(jnp.isfinite(pe0[top]), pe, jnp.inf)
    order = jnp.argsort(pe)
    n = top.shape[0]
    flat = jnp.concatenate([x.reshape(n, -1) for _, x in sorted(u.items())], axis=1)
    # distinct basins first (greedy in potential order), then the picked ones again in turn
    picked = jnp.zeros(chains, dtype=order.dtype).at[0].set(order[0])
    count = jnp.asarray(1)
    for j in range(1, n):
        c = order[j]
        dist = jnp.max(jnp.abs(flat[c][None, :] - flat[picked]), axis=1)
        far = jnp.all((dist > basin_sep) | (jnp.arange(chains) >= count))
        take = (pe[c] <= pe[order[0]] + basin_nats) & far & (count < chains)
        picked = jnp.where(take, picked.at[jnp.minimum(count, chains - 1)].set(c), picked)
        count = count + take.astype(count.dtype)
    slot = jnp.arange(chains)
    picks = jnp.where(slot < count, picked, picked[slot % count])
    keys = jax.random.split(key, len(jax.tree.leaves(u)))
    starts = {
        name: x[picks] + jitter * jax.random.normal(k, x[picks].shape)
        for (name, x), k in zip(sorted(u.items()), keys, strict=True)
    }
    return starts, pe[order]


@dataclasses.dataclass(frozen=True)
class SamplerSettings:
    chains: int = 2
    warmup: int = 300
    draws: int = 300
    target_accept: float = 0.8
    max_tree_depth: int = 10
    n_opt: int = 8
    init_steps: int = 300
    forward_mode: bool = False


def compiled_sampler(model, settings: SamplerSettings):
    """``run(key, obs, cand) -> dict`` for a NumPyro ``model(obs)`` of fixed shapes.

    ``cand``: unconstrained start candidates (:func:`search_starts`). The result holds the
    constrained draws ``samples[site]`` (chains, draws, ...), ``diverging`` (chains, draws),
    ``num_steps``, the unconstrained draws ``z`` with their ``potential_energy`` (for
    :func:`~cembond_jax.calibration._modes.mode_weights`) and the candidates' potentials
    ``init_pe``. Chains run one after another inside the compiled function (``lax.map``),
    so NUTS trees do not run in lock-step.
    """
    import jax
    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import constrain_fn, potential_energy

    st = settings

    def potential_gen(obs):
        return lambda z: potential_energy(model, (obs,), {}, z)

    init_kernel, sample_kernel = hmc(potential_fn_gen=potential_gen, algo="NUTS")

    def run(key, obs, cand):
        k_init, k_chain = jax.random.split(key)
        starts, pe = search_starts(potential_gen(obs), cand, k_init, chains=st.chains,
                                   n_opt=st.n_opt, steps=st.init_steps,
                                   forward_mode=st.forward_mode)

        def chain(args):
            z0, k = args
            state = init_kernel(z0, st.warmup, target_accept_prob=st.target_accept,
                                max_tree_depth=st.max_tree_depth,
                                forward_mode_differentiation=st.forward_mode,
                                model_args=(obs,), rng_key=k)

            def step(s, _):
                s = sample_kernel(s, model_args=(obs,))
                return s, (s.z, s.potential_energy, s.diverging, s.num_steps)

            state, _ = jax.lax.scan(lambda s, _: (sample_kernel(s, model_args=(obs,)), None),
                                    state, None, length=st.warmup)
            _, (z, pe, div, nsteps) = jax.lax.scan(step, state, None, length=st.draws)
            x = jax.vmap(lambda zz: constrain_fn(model, (obs,), {}, zz))(z)
            return x, z, pe, div, nsteps

        keys = jax.random.split(k_chain, st.chains)
        samples, z, pe_draws, div, nsteps = jax.lax.map(chain, (starts, keys))
        return {"samples": samples, "z": z, "potential_energy": pe_draws, "diverging": div,
                "num_steps": nsteps, "init_pe": pe}

    return jax.jit(run)

