"""Memory of the calibration's potential in a long loop: pmap over 4 CPU devices against one
device (issue 13's memory, issue 16's 5 000 samples; docs/performance.md §5).

A ``lax.fori_loop`` of ``--iters`` value + gradient evaluations of the calibration's
potential (the bundled campaign's raw records repeated ``--tile`` times, SYNTHETIC; 13 gives
5 070 samples), the loop run as NUTS runs its chains:

* ``pmap``: one loop per device on 4 CPU devices (``chain_method="parallel"``, the CLI's
  choice on the exact solver);
* ``vmap``: the 4 loops vectorized on one device (``"vectorized"``);
* ``jit``: one loop on one device (a chain of ``"sequential"``).

Each variant runs in its own process (the device count is fixed when JAX starts); its RSS
is read every second. Printed per variant: RSS after compiling, at the end, the growth per
second over the loop's second half, and the wall time of the loop. Gradient steps of 1e-9
keep every iteration at the same point. ``MALLOC_ARENA_MAX`` and other allocator settings
of the environment pass to the processes.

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
    from bench_likelihood import _inputs, compile_potential

    f, u, _ = compile_potential(*_inputs(tile))
    flat, unravel = fu.ravel_pytree(u)

    def loop(x):
        def body(_, c):
            x, acc = c
            v, g = f(unravel(x))
            return x - 1e-9 * fu.ravel_pytree(g)[0], acc + v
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
    jax.block_until_ready(run(arg))
    wall = time.perf_counter() - t0
    done.set()
    th.join()
    half = [p for p in trace if p[0] >= wall / 2] or trace[-1:]
    slope = ((half[-1][1] - half[0][1]) / (half[-1][0] - half[0][0])
             if len(half) > 1 and half[-1][0] > half[0][0] else 0.0)
    return {"variant": variant, "loops": 1 if variant == "jit" else 4, "iters": iters,
            "samples": 390 * tile, "compiled_MB": compiled_mb, "end_MB": _rss_mb(),
            "MB_per_s_second_half": slope, "loop_wall_s": wall}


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
        out = subprocess.run([sys.executable, __file__, "--child", variant, "--tile",
                              str(args.tile), "--iters", str(args.iters)], env=os.environ,
                             capture_output=True, text=True, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        rows.append(row)
        print(f"{variant:4s}: {row['samples']} samples, {row['loops']} x {row['iters']} "
              f"gradients in {row['loop_wall_s']:.1f} s; RSS {row['compiled_MB']:.0f} MB "
              f"compiled, {row['end_MB']:.0f} MB at the end, "
              f"{row['MB_per_s_second_half']:+.1f} MB/s over the second half", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
