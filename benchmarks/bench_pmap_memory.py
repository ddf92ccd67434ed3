"""Memory of the calibration's potential in a long loop: pmap over 4 CPU devices against one
device (issue 13's memory, issue 16's 5 000 samples; docs/performance.md §5).

A ``lax.fori_loop`` of ``--iters`` value + gradient evaluations of the calibration's
potential (the bundled campaign's raw records repeated ``--tile`` times, SYNTHETIC; 13 gives
5 070 samples), the loop run as NUTS runs its chains:

* ``pmap``: one loop per device on 4 CPU devices (``chain_method="parallel"``, the CLI's
  choice on the exact solver);
* ``vmap``: the 4 loops vectorized on one device (``"vectorized"``);
* ``jit``: one loop on one device (a chain of ``"sequential"``).

Each variant runs in its own process (the device count is fixed when JAX starts); its RSS is
read every second. Printed per variant: RSS after compiling, at the end, the growth per
second over the loop's second half, and the wall time of the loop. Steps of length 1e-9
along the gradient keep every iteration near the start point (checked: the loop's mean
potential within 1 % of the start's; ``potential_drift`` in the row), so that every
iteration does the same work and nothing can be hoisted out of the loop. The processes are
plain Python, so glibc's allocator runs at its defaults (not the ``cembond`` script's arena
cap) unless ``MALLOC_ARENA_MAX`` or another allocator setting is in the environment, which
they inherit. The 5 070 samples are the bundled 390 records repeated 13 times (as in
``bench_likelihood.py``), not the ``bench_mainjob.py --scale 65`` campaign.

Usage::

    python benchmarks/bench_pmap_memory.py [--tile 13] [--iters 3000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        return int(fh.read().split("VmRSS:")[1].split()[0]) / 1024


def child(variant: str, tile: int, iters: int) -> dict:
    import jax

    jax.config.update("jax_num_cpu_devices", 4 if variant == "pmap" else 1)
    sys.path.insert(0, str(Path(__file__).parent))
    import jax.flatten_util as fu
    import jax.numpy as jnp
    import numpy as np
    from bench_likelihood import _inputs, compile_potential

    f, u, _ = compile_potential(*_inputs(tile))
    flat, unravel = fu.ravel_pytree(u)

    def loop(x):
        def body(_, c):
            x, acc = c
            v, g = f(unravel(x))
            g = fu.ravel_pytree(g)[0]
            # a step of 1e-9 in the unconstrained space, whatever |g|: the point moves, so
            # nothing can be hoisted, and stays put, so every iteration does the same work
            return x - 1e-9 * g / (1e-300 + jnp.linalg.norm(g)), acc + v
        return jax.lax.fori_loop(0, iters, body, (x, 0.0))

    xs = jnp.stack([flat] * 4)
    run = {"pmap": jax.pmap(loop), "vmap": jax.jit(jax.vmap(loop)),
           "jit": jax.jit(loop)}[variant]
    arg = flat if variant == "jit" else xs
    run = run.lower(arg).compile()
    trace, done = [], threading.Event()

    def watch():
        t0 = time.perf_counter()
        while not done.is_set():
            trace.append((time.perf_counter() - t0, _rss_mb()))
            done.wait(1.0)

    compiled_mb = _rss_mb()
    th = threading.Thread(target=watch, daemon=True)
    t0 = time.perf_counter()
    th.start()
    _, acc = jax.block_until_ready(run(arg))
    wall = time.perf_counter() - t0
    mean_v = float(np.mean(np.asarray(acc))) / iters
    v0 = float(f(u)[0])
    drift = abs(mean_v - v0) / max(1.0, abs(v0))
    if not (np.isfinite(mean_v) and drift <= 0.01):
        raise SystemExit(f"the loop left its start point: mean potential {mean_v} vs {v0}")
    done.set()
    th.join()
    half = [p for p in trace if p[0] >= wall / 2] or trace[-1:]
    slope = ((half[-1][1] - half[0][1]) / (half[-1][0] - half[0][0])
             if len(half) > 1 and half[-1][0] > half[0][0] else 0.0)
    return {"variant": variant, "loops": 1 if variant == "jit" else 4, "iters": iters,
            "samples": 390 * tile, "compiled_MB": compiled_mb, "end_MB": _rss_mb(),
            "MB_per_s_second_half": slope, "loop_wall_s": wall, "potential_drift": drift}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tile", type=int, default=13)
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.tile, args.iters)))
        return 0
    rows = []
    for variant in ("pmap", "vmap", "jit"):
        proc = subprocess.run([sys.executable, __file__, "--child", variant, "--tile",
                               str(args.tile), "--iters", str(args.iters)], env=os.environ,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"{variant}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{variant:4s}: {row['samples']} samples, {row['loops']} x {row['iters']} "
              f"gradients in {row['loop_wall_s']:.1f} s; RSS {row['compiled_MB']:.0f} MB "
              f"compiled, {row['end_MB']:.0f} MB at the end, "
              f"{row['MB_per_s_second_half']:+.1f} MB/s over the second half "
              f"(potential drift {row['potential_drift']:.1e})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
