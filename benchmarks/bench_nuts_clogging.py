"""NUTS on the pore-clogging law (eq. K11) on the bundled campaign: how long would it take?

A standalone NumPyro model of the campaign's I_c(t) table (only the I_c rows: the
calibration's own model, with its clock nodes and strength records, is timed by
``--calibration``): shared ``i_T``, ``i_max`` (> 1) and ``m``,
per-series ``D₀`` and ``t_T``, Normal likelihood with the table's standard errors. The
forward model is ``kinetics.mol_clogging`` (eq. M8, gradients by eq. M9) vmapped over the
six series at N = 32 cells (the calibration's default grid).

It runs one chain with small settings, counts the gradient evaluations (leapfrog steps) and
their mean cost, and prints the projection to the CLI defaults (4 chains × (1000 warmup +
1000 draws), chains one after another as the diffrax path runs them) from the measured
steps per iteration: a projection, not a measurement of the full run.

Run: ``python benchmarks/bench_nuts_clogging.py [--warmup 50 --draws 50]
[--max-tree-depth 10]``; it starts at the generator's values.

``--calibration``: instead, time one gradient of the calibration's own potential
(``cembond calibrate --diffusion clogging`` at the CLI defaults: the bundled campaign, N =
32, 5 clock nodes, forward mode as NUTS runs it) at ``--starts`` prior draws, the unit
of cost for projecting a real run from its steps per iteration (benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from numpyro.infer import MCMC, NUTS

import cembond_jax as cj
from cembond_jax.data import load_reference
from cembond_jax.kinetics import CloggingDiffusion, ExponentialSurface, mol_clogging

jax.config.update("jax_enable_x64", True)


def campaign():
    ref = load_reference()
    ic = ref.ic
    names = tuple(dict.fromkeys(ic.series))
    times = np.unique(ic.t_h)
    s_idx = np.array([names.index(s) for s in ic.series])
    t_idx = np.searchsorted(times, ic.t_h)
    return names, times, s_idx, t_idx, np.asarray(ic.I_c), np.asarray(ic.I_c_sd), \
        float(ref.metadata["R_mm"])


def model(times, s_idx, t_idx, obs, sd, R, n_series, op):
    i_T = numpyro.sample("i_T", dist.Uniform(0.5, 0.99))
    i_max = 1.0 + numpyro.sample("i_max_minus_1", dist.LogNormal(0.0, 1.0))
    m = numpyro.sample("m", dist.HalfNormal(2.0))
    with numpyro.plate("series", n_series):
        D = numpyro.sample("D", dist.LogNormal(jnp.log(25.0), 0.7))
        t_T = numpyro.sample("t_T", dist.LogNormal(jnp.log(8.0), 0.7))

    def one(D_s, tT_s):
        p = cj.Params(i_T=i_T, D=D_s, t_T=tT_s, R=R)
        return mol_clogging(ExponentialSurface(p.beta), times, p.time_scale,
                            CloggingDiffusion(i_max, m), op).I_c

    I_c = jax.vmap(one)(D, t_T)
    numpyro.sample("obs", dist.Normal(I_c[s_idx, t_idx], sd), obs=obs)


def calibration_gradient(n_starts: int, seed: int) -> None:
    """Time one forward-mode gradient of the calibration model's potential (CLI defaults)."""
    from numpyro.infer.util import potential_energy

    from cembond_jax.calibration._calibrate import model_inputs, run_config
    from cembond_jax.calibration._cli import load_inputs
    from cembond_jax.calibration._model import calibration_model
    from cembond_jax.calibration._runner import start_candidates

    ic, st, meta, cfg = load_inputs(None, None, None, None, None)  # the bundled campaign
    rc = run_config(cfg, diffusion="clogging")
    data, priors, _, _ = model_inputs(ic, st, metadata=meta, config=cfg, diffusion="clogging")
    kw = rc.model_kwargs()
    print(f"{len(data.series)} series, {data.ic_obs.size} I_c rows, {data.st_sigma.size} "
          f"strength rows, {data.times.size} times; N = {rc.n_nodes}, clock nodes "
          f"{rc.clock_nodes}, solver {rc.solver}; load average {os.getloadavg()[0]:.1f}")
    unc = start_candidates(data, priors, n_starts, np.random.default_rng(seed), rc)

    def pe(u):
        return potential_energy(calibration_model, (data, priors), kw, u)

    grad = jax.jit(jax.jacfwd(pe))  # NUTS(forward_mode_differentiation=True)
    for i in range(n_starts):
        u = {k: jnp.asarray(v[i]) for k, v in unc.items()}
        t0 = time.perf_counter()
        jax.block_until_ready(grad(u))
        first = time.perf_counter() - t0
        reps = []
        for _ in range(5):
            t0 = time.perf_counter()
            jax.block_until_ready(grad(u))
            reps.append(time.perf_counter() - t0)
        print(f"start {i}: first call {first:.1f} s; one gradient best "
              f"{1e3 * min(reps):.0f} ms, median {1e3 * float(np.median(reps)):.0f} ms; "
              f"load average {os.getloadavg()[0]:.1f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--n-nodes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-tree-depth", type=int, default=10)
    ap.add_argument("--calibration", action="store_true",
                    help="time the calibration model's gradient instead (see the docstring)")
    ap.add_argument("--starts", type=int, default=3)
    args = ap.parse_args()
    if args.calibration:
        return calibration_gradient(args.starts, args.seed)
    names, times, s_idx, t_idx, obs, sd, R = campaign()
    op = cj.radial_operator(args.n_nodes)
    print(f"{len(names)} series, {len(obs)} I_c rows, {len(times)} times; N = {op.n}; "
          f"load average {os.getloadavg()[0]:.1f}")
    margs = (jnp.asarray(times), s_idx, t_idx, jnp.asarray(obs), jnp.asarray(sd), R,
             len(names), op)
    # Start at the generator's values (the data were made with constant D: m near 0).
    gen = load_reference().metadata["generator"]
    start = {"i_T": gen["i_T"], "i_max_minus_1": 0.5, "m": 0.1,
             "D": jnp.asarray([gen["series"][s]["D_mm2_h"] for s in names]),
             "t_T": jnp.asarray([gen["series"][s]["t_T_h"] for s in names])}
    # One gradient of the potential, compiled, timed alone: the unit of NUTS's cost.
    pe = numpyro.infer.util.potential_energy
    unc = numpyro.infer.util.unconstrain_fn(model, margs, {}, start)
    grad = jax.jit(jax.value_and_grad(lambda u: pe(model, margs, {}, u)))
    jax.block_until_ready(grad(unc))
    reps = []
    for _ in range(10):
        t0 = time.perf_counter()
        jax.block_until_ready(grad(unc))
        reps.append(time.perf_counter() - t0)
    print(f"one potential gradient (6 series, vmapped): best {1e3 * min(reps):.1f} ms, "
          f"median {1e3 * float(np.median(reps)):.1f} ms", flush=True)
    kernel = NUTS(model, init_strategy=numpyro.infer.init_to_value(values=start),
                  max_tree_depth=args.max_tree_depth)
    mcmc = MCMC(kernel, num_warmup=args.warmup, num_samples=args.draws, num_chains=1,
                progress_bar=False)
    t0 = time.perf_counter()
    mcmc.warmup(jax.random.PRNGKey(args.seed), *margs, collect_warmup=True,
                extra_fields=("num_steps", "diverging"))
    warm = mcmc.get_extra_fields()
    t1 = time.perf_counter()
    print(f"warmup done: {t1 - t0:.1f} s (compile included), "
          f"{int(np.sum(warm['num_steps']))} steps", flush=True)
    mcmc.run(mcmc.post_warmup_state.rng_key, *margs, extra_fields=("num_steps", "diverging"))
    t2 = time.perf_counter()
    draws = mcmc.get_extra_fields()
    steps_w, steps_d = int(np.sum(warm["num_steps"])), int(np.sum(draws["num_steps"]))
    # The first call compiles: time the draws phase (compiled) per leapfrog step.
    per_step = (t2 - t1) / max(steps_d, 1)
    print(f"warmup {args.warmup} it: {t1 - t0:.1f} s (compile included), {steps_w} steps; "
          f"draws {args.draws} it: {t2 - t1:.1f} s, {steps_d} steps, "
          f"{int(np.sum(draws['diverging']))} divergent")
    print(f"cost per gradient evaluation (6 series): {1e3 * per_step:.1f} ms; "
          f"mean steps per iteration: warmup {steps_w / args.warmup:.1f}, draws "
          f"{steps_d / args.draws:.1f}")
    s = mcmc.get_samples()
    print("posterior means: " + ", ".join(
        f"{k}={np.round(np.asarray(v).mean(0), 3).tolist()}" for k, v in s.items()))
    per_chain = 1000 * (steps_w / args.warmup + steps_d / args.draws) * per_step
    print(f"projection to the CLI defaults (4 chains × (1000 + 1000), one after another): "
          f"{4 * per_chain / 60:.0f} min (per chain {per_chain / 60:.1f} min); load average "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
