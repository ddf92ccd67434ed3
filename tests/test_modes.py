"""Mode weighting of chains stuck in separate modes (eqs. W1-W2) and the compiled sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cembond_jax.calibration._compiled import compiled_sampler, search_starts
from cembond_jax.calibration._modes import (
    gelfand_dey_log_mass,
    mode_weights,
    systematic_index,
)
from cembond_jax.calibration._runner import RunConfig

D = 3


def _log_mixture(x, w=0.7):
    a = np.log(w) - 0.5 * np.sum(x**2, -1) - D / 2 * np.log(2 * np.pi)
    b = (np.log(1 - w) - 0.5 * np.sum(((x - 5.0) / 0.5) ** 2, -1) - D / 2 * np.log(2 * np.pi)
         - D * np.log(0.5))
    return np.logaddexp(a, b)


def test_gelfand_dey_recovers_a_known_normaliser():
    rng = np.random.default_rng(1)
    z = 2.0 + 0.3 * rng.standard_normal((4000, D))
    log_c = 7.5  # unnormalised density c·N(2, 0.3²)
    pe = -(log_c - 0.5 * np.sum(((z - 2.0) / 0.3) ** 2, -1) - D / 2 * np.log(2 * np.pi)
           - D * np.log(0.3))
    assert gelfand_dey_log_mass(z, pe) == pytest.approx(log_c, abs=0.03)


@pytest.mark.parametrize("w", [0.7, 0.2])
def test_mode_weights_give_each_mode_its_mass_not_its_chain_count(w):
    rng = np.random.default_rng(0)
    N = 1000
    # three chains in mode A, one in mode B: equal chain weights would give A 3/4
    z = np.stack([rng.standard_normal((N, D)), rng.standard_normal((N, D)),
                  5 + 0.5 * rng.standard_normal((N, D)), rng.standard_normal((N, D))])
    m = mode_weights(z, -(_log_mixture(z, w) + 3.0))
    assert m.n_modes == 2
    share_A = m.chain_weight[[0, 1, 3]].sum()
    assert share_A == pytest.approx(w, abs=0.03)
    assert m.chain_weight.sum() == pytest.approx(1.0)
    assert m.draw_weights(N).sum() == pytest.approx(1.0)


def test_one_mode_means_equal_weights():
    rng = np.random.default_rng(2)
    z = rng.standard_normal((4, 500, D))
    m = mode_weights(z, 0.5 * np.sum(z**2, -1))
    assert m.n_modes == 1
    np.testing.assert_allclose(m.chain_weight, 0.25)


def test_systematic_index_follows_the_weights():
    w = np.array([0.1, 0.0, 0.6, 0.3])
    idx = systematic_index(w, 1000, np.random.default_rng(0))
    np.testing.assert_allclose(np.bincount(idx, minlength=4) / 1000, w, atol=2e-3)


def test_search_starts_gives_a_second_basin_a_chain():
    # a double well in x (minima at ±2, the one at +2 deeper by 1 nat), quadratic in y
    def potential(u):
        x, y = u["x"], u["y"]
        return (x**2 - 4.0) ** 2 / 4.0 - 0.25 * x + 0.5 * y**2

    rng = np.random.default_rng(0)
    cand = {"x": jnp.asarray(rng.uniform(-4, 4, 64)), "y": jnp.asarray(rng.normal(size=64))}
    starts, pe, best = jax.jit(lambda c, k: search_starts(
        potential, c, k, chains=4, n_opt=8, steps=300, lr=0.05, jitter=0.0))(
        cand, jax.random.PRNGKey(0))
    x = np.asarray(starts["x"])
    assert np.all(np.isfinite(np.asarray(pe)))
    assert np.any(np.abs(x - 2) < 0.1) and np.any(np.abs(x + 2) < 0.1)
    assert np.abs(x[0] - 2) < 0.1  # the deepest basin first
    assert abs(float(best["x"]) - 2.0) < 0.1 and abs(float(best["y"])) < 0.1  # before jitter


def test_compiled_sampler_compiles_once_and_recovers_a_normal_mean():
    import numpyro
    import numpyro.distributions as dist

    def model(obs):
        mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
        with numpyro.plate("n", obs.shape[0]):
            numpyro.sample("y", dist.Normal(mu, 1.0), obs=obs)

    # one jitted program (the chains one after another), whatever devices this process has
    run = compiled_sampler(model, RunConfig(chains=2, warmup=200, draws=400, init_steps=50,
                                            chain_method="sequential"))
    rng = np.random.default_rng(0)
    cand = {"mu": jnp.asarray(rng.normal(0, 10, 16))}
    for i, true in enumerate((1.5, -3.0)):
        y = jnp.asarray(true + rng.standard_normal(50))
        out = run(jax.random.PRNGKey(i), y, cand)
        mu = np.asarray(out["samples"]["mu"])
        assert mu.shape == (2, 400)
        # posterior N(ȳ, 1/50) (prior sd 10 is negligible)
        assert mu.mean() == pytest.approx(float(y.mean()), abs=0.05)
        assert mu.std() == pytest.approx(50**-0.5, rel=0.15)
    assert run._cache_size() == 1  # the second data set reused the compiled pipeline


_PARALLEL_SCRIPT = """
import json, sys
import numpy as np
from cembond_jax.calibration import configure_devices
configure_devices(2)
import jax, jax.numpy as jnp
import numpyro, numpyro.distributions as dist
from cembond_jax.calibration._compiled import compiled_sampler
from cembond_jax.calibration._runner import RunConfig

def model(obs):
    mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
    with numpyro.plate("n", obs.shape[0]):
        numpyro.sample("y", dist.Normal(mu, 1.0), obs=obs)

compiles = []  # XLA compilations, as JAX reports them
jax.monitoring.register_event_duration_secs_listener(
    lambda name, *a, **k: compiles.append(name) if "backend_compile" in name else None)
y = jnp.asarray(1.5 + np.random.default_rng(1).standard_normal(50))
y2 = jnp.asarray(-3.0 + np.random.default_rng(3).standard_normal(50))
cand = {"mu": jnp.asarray(np.random.default_rng(2).normal(size=16))}
out = {}
for method in ("auto", "sequential"):
    run = compiled_sampler(model, RunConfig(chains=2, warmup=200, draws=400, init_steps=50,
                                            chain_method=method))
    r = run(jax.random.PRNGKey(0), y, cand)
    mu = np.asarray(r["samples"]["mu"])
    n0 = len(compiles)
    mu2 = np.asarray(run(jax.random.PRNGKey(1), y2, cand)["samples"]["mu"])
    out[method] = {"method": run.chain_method, "shape": list(mu.shape),
                   "mean": float(mu.mean()), "sd": float(mu.std()),
                   "init_pe": np.asarray(r["init_pe"]).tolist(),
                   "inv": np.asarray(r["inverse_mass"]).tolist(),
                   "steps_shape": list(np.shape(r["num_steps"])),
                   "first_compiles": n0, "recompiles": len(compiles) - n0,
                   "mean2": float(mu2.mean())}
out["ybar"], out["ybar2"] = float(y.mean()), float(y2.mean())
print(json.dumps(out))
"""


def test_compiled_sampler_runs_chains_in_parallel_on_the_devices_it_has():
    """With a CPU device per chain (``configure_devices``, in a fresh process) the compiled
    pipeline's ``auto`` runs the chains by ``pmap`` (the CLI's ``parallel``), the start search
    and the first mass matrix as one after another (``sequential``) computes them, the
    draws have the posterior N(ȳ, 1/50) either way, and a second data set of the same
    shapes compiles nothing (the pipeline compiled once per design, as the studies need)."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _PARALLEL_SCRIPT], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    par, seq = out["auto"], out["sequential"]
    assert par["method"] == "parallel" and seq["method"] == "sequential"
    assert par["shape"] == seq["shape"] == [2, 400]
    assert par["steps_shape"] == seq["steps_shape"] == [2, 400]
    # two programs compiled apart, the same arithmetic: equal to rounding
    np.testing.assert_allclose(par["init_pe"], seq["init_pe"], rtol=1e-8)
    np.testing.assert_allclose(par["inv"], seq["inv"], rtol=1e-8)
    for r in (par, seq):
        assert r["first_compiles"] > 0  # the listener sees compilations
        assert r["recompiles"] == 0
        assert r["mean"] == pytest.approx(out["ybar"], abs=0.05)
        assert r["mean2"] == pytest.approx(out["ybar2"], abs=0.05)
        assert r["sd"] == pytest.approx(50**-0.5, rel=0.15)


@pytest.mark.parametrize(("init_mass", "dense"),
                         [("curvature", False), ("identity", False), ("curvature", True)])
def test_compiled_sampler_starts_nuts_from_the_runners_curvature(init_mass, dense):
    """With ``init_mass = "curvature"`` the compiled pipeline (SBC, model choice) starts
    NUTS from the same inverse mass as the CLI's runner (``_runner.start_inverse_mass``;
    the potential is quadratic, so at any point): for independent normal sites of sds 0.02,
    3 and (0.5, 0.1),
    their variances, in numpyro's order (sites sorted, each flattened); ones for
    ``identity``. With ``dense_mass`` each chain's warmup starts from the diagonal matrix
    of that vector (``sbc.py --dense-mass``). The draws still have the posterior's sds."""
    import numpyro
    import numpyro.distributions as dist
    from numpyro.infer.util import potential_energy

    from cembond_jax.calibration._runner import start_inverse_mass

    sds = {"b": np.array([0.5, 0.1]), "a": 0.02, "c": 3.0}

    def model(obs):
        for name in sorted(sds, reverse=True):  # declared out of numpyro's order
            s = np.asarray(sds[name])
            numpyro.sample(name, dist.Normal(obs * np.ones(s.shape), s).to_event(s.ndim))

    cfg = RunConfig(chains=2, warmup=150, draws=300, init_steps=200, init_mass=init_mass,
                    dense_mass=dense)
    run = compiled_sampler(model, cfg)
    rng = np.random.default_rng(0)
    cand = {"a": jnp.asarray(rng.normal(size=16)), "b": jnp.asarray(rng.normal(size=(16, 2))),
            "c": jnp.asarray(rng.normal(size=16))}
    out = run(jax.random.PRNGKey(0), jnp.asarray(0.3), cand)
    inv = np.asarray(out["inverse_mass"])
    # what each chain's warmup started from (numpyro's adapt_state, sites in its order)
    nuts = np.concatenate([np.asarray(v) for v in jax.tree.leaves(out["nuts_inverse_mass"])],
                          axis=-1)
    np.testing.assert_array_equal(nuts, np.broadcast_to(np.diag(inv) if dense else inv,
                                                        (2, 4, 4) if dense else (2, 4)))
    if init_mass == "identity":
        np.testing.assert_array_equal(inv, np.ones(4))
    else:
        want = np.array([0.02, 0.5, 0.1, 3.0]) ** 2  # a, b[0], b[1], c
        np.testing.assert_allclose(inv, want, rtol=1e-4)
        # the runner's computation (central differences in batches of 4) at a draw
        best = {k: np.asarray(v[0, 0]) for k, v in out["z"].items()}
        score = jax.jit(jax.vmap(lambda u: potential_energy(model, (jnp.asarray(0.3),), {}, u)))
        np.testing.assert_allclose(start_inverse_mass(score, best, batch=4), want, rtol=1e-4)
    for name, sd in (("a", 0.02), ("c", 3.0)):
        assert np.std(np.asarray(out["samples"][name])) == pytest.approx(sd, rel=0.2)


def test_pick_starts_numpy_and_jax_agree():
    from cembond_jax.calibration._compiled import pick_starts

    rng = np.random.default_rng(3)
    u = {"a": rng.normal(size=(8,)), "b": rng.normal(size=(8, 2))}
    u["a"][[1, 2]] = u["a"][0] + 0.01  # three candidates in one basin
    u["b"][[1, 2]] = u["b"][0]
    pe = np.array([1.0, 1.2, 1.1, 30.0, 5.0, np.inf, 2.0, 9.0])
    noise = {"a": rng.normal(size=(4,)), "b": rng.normal(size=(4, 2))}
    s_np, pe_np = pick_starts(u, pe, noise, chains=4, xp=np)
    s_j, pe_j = pick_starts({k: jnp.asarray(v) for k, v in u.items()}, jnp.asarray(pe),
                            {k: jnp.asarray(v) for k, v in noise.items()}, chains=4)
    for k in u:
        np.testing.assert_allclose(np.asarray(s_j[k]), s_np[k])
    np.testing.assert_array_equal(np.asarray(pe_j), pe_np)
    # best first; the near-duplicates 1 and 2 are skipped for distinct basins 6 and 4;
    # candidate 3 (29 nats worse) is not used; the fourth chain reuses the best again
    base = u["a"][[0, 6, 4, 0]]
    np.testing.assert_allclose(s_np["a"] - 0.05 * noise["a"], base)


def test_compiled_sampler_runs_the_chains_in_turn_without_a_device_per_chain():
    """``chain_method = "parallel"`` with fewer CPU devices than chains (the caller did not
    ask JAX for them first) warns and runs the chains one after another."""
    import numpyro
    import numpyro.distributions as dist

    def model(obs):
        numpyro.sample("y", dist.Normal(numpyro.sample("mu", dist.Normal(0.0, 1.0)), 1.0),
                       obs=obs)

    chains = jax.local_device_count() + 1
    with pytest.warns(UserWarning, match=f"needs {chains} devices"):
        run = compiled_sampler(model, RunConfig(chains=chains, chain_method="parallel"))
    assert run.chain_method == "sequential"
