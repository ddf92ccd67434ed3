"""Forward model and gradient timings: scipy BDF vs diffrax (forward/reverse) vs exact.

What is timed, at N = 64 (default) and N = 32 cells, for I_c(t) at 20 times and the gradient
of the scalar loss ``L = Σ_t I_c(t)²`` w.r.t. (i_T, D, t_T):

* scipy: ``solve_ivp(method="BDF")`` on the same MOL system (A, e from the operator,
  analytic Jacobian A), gradient by central finite differences (2·3 + 1 = 7 solves);
* diffrax: Kvaerno5 through ``solve_diffrax`` in the modal basis (default; diagonal implicit
  solves) and the nodal basis (dense A); gradient by ``jax.jacfwd`` (ForwardMode) and by
  ``jax.grad`` (``adjoint="reverse"``), each returning I_c as well;
* exact: the eigen propagator, through ``solve_exact`` (which builds the whole nodal field
  and averages it) and through ``kinetics.exact_index`` (eq. E2, I_c only: the cheapest
  path); gradient by ``jax.grad`` (and I_c as well).

scipy and diffrax use the same tolerances (rtol 1e-7, atol 1e-10: solve_diffrax's default).
Every JAX function is jitted and compiled before timing; each number is the median over many
repeats of one call (``block_until_ready`` included). Accuracy against the exact propagator on
the same grid is printed beside the times, so that speed is not bought with error.

Run: ``python benchmarks/bench_forward.py`` (about a minute on 2 cores, mostly compilation).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import cembond_jax as cj
from cembond_jax.kinetics import exact_index

X0 = np.array([0.9, 17.0, 9.0])  # i_T, D (mm²/h), t_T (h)
R = 12.5
TIMES = np.linspace(0.25, 18.0, 20)
RTOL, ATOL = 1e-7, 1e-10
TARGET_EXACT_US = 100.0  # exact forward + gradient
TARGET_DIFFRAX_US = 5000.0  # diffrax gradient at N = 64


def _params(x):
    return cj.Params(i_T=x[0], D=x[1], t_T=x[2], R=R)


def median_us(fn, min_time, min_reps=7, max_reps=5000):
    """Median wall time of ``fn()`` in µs over repeats filling about ``min_time`` seconds.

    The best repeat is recorded too (``BEST``): on a shared machine it shows what the code
    costs when it has a core to itself."""
    for _ in range(2):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or (
        time.perf_counter() - start < min_time and len(times) < max_reps
    ):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    BEST[fn] = 1e6 * min(times)
    return 1e6 * statistics.median(times)


BEST = {}


def _block(out):
    return jax.block_until_ready(out)


def scipy_solver(op):
    A, e, w = np.asarray(op.A), np.asarray(op.e), np.asarray(op.weights)

    def index(x):
        i_T, D, t_T = x
        b = -np.log1p(-i_T) / t_T * R**2 / D
        s = TIMES * D / R**2

        def rhs(s_, u):
            return A @ u + e * (-np.expm1(-b * s_))

        sol = solve_ivp(
            rhs, (0.0, s[-1]), np.zeros(op.n), method="BDF", t_eval=s, rtol=RTOL, atol=ATOL, jac=A
        )
        field = np.vstack([sol.y, -np.expm1(-b * s)])
        return w @ field

    def value_and_grad(x, rel=1e-4):
        I = index(x)
        g = np.empty(3)
        for i in range(3):
            h = rel * x[i]
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            g[i] = (np.sum(index(xp) ** 2) - np.sum(index(xm) ** 2)) / (2 * h)
        return I, g

    return index, value_and_grad


def jax_solvers(op):
    t = jnp.asarray(TIMES)

    def idx_exact(x):
        return cj.solve_exact(_params(x), t, op).I_c

    def idx_exact_index(x):
        return exact_index(_params(x), t, op)

    def idx_diffrax(x, adjoint="forward", basis="modal"):
        return cj.solve_diffrax(
            _params(x), t, op, rtol=RTOL, atol=ATOL, adjoint=adjoint, basis=basis
        ).I_c

    def idx_nodal(x):
        return idx_diffrax(x, basis="nodal")

    def with_aux(f):
        def loss(x):
            I = f(x)
            return jnp.sum(I**2), I

        return loss

    def fwd_grad(f):  # jacfwd of a scalar: the gradient, in forward mode, I_c as aux
        g = jax.jacfwd(with_aux(f), has_aux=True)
        return lambda x: g(x)[::-1]

    def rev_grad(f):
        g = jax.grad(with_aux(f), has_aux=True)
        return lambda x: g(x)[::-1]

    return {
        "exact (solve_exact)": (jax.jit(idx_exact), jax.jit(rev_grad(idx_exact))),
        "exact (exact_index)": (jax.jit(idx_exact_index), jax.jit(rev_grad(idx_exact_index))),
        "diffrax fwd (jacfwd)": (jax.jit(idx_diffrax), jax.jit(fwd_grad(idx_diffrax))),
        "diffrax nodal (jacfwd)": (jax.jit(idx_nodal), jax.jit(fwd_grad(idx_nodal))),
        "diffrax rev (grad)": (
            None,
            jax.jit(rev_grad(lambda x: idx_diffrax(x, adjoint="reverse"))),
        ),
    }


def run(n, min_time):
    op = cj.radial_operator(n)
    x0 = jnp.asarray(X0)
    rows = []
    # Reference: the exact propagator on the same grid, and its gradient.
    jax_fns = jax_solvers(op)
    I_ref, g_ref = (np.asarray(v) for v in _block(jax_fns["exact (solve_exact)"][1](x0)))

    index, value_and_grad = scipy_solver(op)
    t_f = median_us(lambda: index(X0), min_time, min_reps=5)
    fn_g = lambda: value_and_grad(X0)  # noqa: E731
    t_g = median_us(fn_g, min_time, min_reps=3)
    I, g = value_and_grad(X0)
    rows.append(("scipy BDF (FD grad)", t_f, t_g, BEST[fn_g], np.max(np.abs(I - I_ref)), g, None))

    for name, (f, vg) in jax_fns.items():
        t0 = time.perf_counter()
        _block(vg(x0))
        if f is not None:
            _block(f(x0))
        compile_s = time.perf_counter() - t0
        t_f = median_us(lambda f=f: _block(f(x0)), min_time) if f is not None else float("nan")
        fn_g = lambda vg=vg: _block(vg(x0))  # noqa: E731
        t_g = median_us(fn_g, min_time)
        I, g = (np.asarray(v) for v in vg(x0))
        rows.append((name, t_f, t_g, BEST[fn_g], np.max(np.abs(I - I_ref)), g, compile_s))

    base_f, base_g = rows[0][1], rows[0][2]
    print(f"\nN = {n} cells, {len(TIMES)} output times; times in µs (median; best repeat)")
    head = (
        f"{'method':<24}{'forward':>11}{'fwd+grad':>11}{'best f+g':>11}{'×scipy f':>10}"
        f"{'×scipy g':>10}{'max|ΔI_c|':>11}{'grad rel err':>14}{'compile s':>11}"
    )
    print(head)
    print("-" * len(head))
    for name, t_f, t_g, best_g, dI, g, comp in rows:
        comp = f"{comp:11.1f}" if comp is not None else f"{'':>11}"
        rel = np.max(np.abs(g - g_ref)) / np.max(np.abs(g_ref))
        rf = base_f / t_f if np.isfinite(t_f) else float("nan")
        print(
            f"{name:<24}{t_f:11.1f}{t_g:11.1f}{best_g:11.1f}{rf:10.1f}{base_g / t_g:10.1f}"
            f"{dI:11.1e}{rel:14.1e}{comp}"
        )
    print("(×scipy: how many times faster than scipy; errors against the exact propagator)")
    return {row[0]: row for row in rows}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--min-time",
        type=float,
        default=0.4,
        help="seconds of repeats per timed function (default 0.4)",
    )
    args = ap.parse_args()
    start = time.perf_counter()
    print(
        f"cembond_jax {cj.__version__}, jax {jax.__version__}, {jax.devices()[0].platform}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, float64; "
        f"load average {os.getloadavg()[0]:.1f} (other processes share the CPUs)"
    )
    res = {n: run(n, args.min_time) for n in (64, 32)}

    r64 = res[64]
    print("\nTargets (N = 64; verdict on the median, best repeat in brackets):")
    checks = [
        ("exact (solve_exact)", "exact (solve_exact) forward+gradient", TARGET_EXACT_US),
        ("exact (exact_index)", "exact (exact_index) forward+gradient", TARGET_EXACT_US),
        ("diffrax fwd (jacfwd)", "diffrax gradient, forward mode", TARGET_DIFFRAX_US),
        ("diffrax rev (grad)", "diffrax gradient, reverse mode", TARGET_DIFFRAX_US),
    ]
    for key, label, target in checks:
        t, best = r64[key][2], r64[key][3]
        verdict = "MET" if t <= target else f"MISSED by {t / target:.1f}x"
        print(f"  {label} <= {target:.0f} µs: {t:.1f} µs [{best:.1f}]  {verdict}")
    print(
        f"\ntotal wall time {time.perf_counter() - start:.0f} s, "
        f"load average {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
