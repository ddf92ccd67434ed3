"""diffrax forward + gradient options on the pore-clogging system, against scipy BDF.

What is timed, at N = 32 cells (``--n`` adds grids), on the bundled campaign's generator
parameters (i_T = 0.92, D₀ = 25 mm²/h, t_T = 8 h, R = 12.5 mm) with the clogging law of
eq. K11 (i_max = 1.5, m = 2): I_c at 13 times in 0.25–24 h, and the gradient of
``L = Σ_t I_c(t)²`` with respect to (D₀, t_T, i_max, m), returned together ("fwd+grad").

* scipy: ``solve_ivp(method="BDF")`` on the same system (eq. M8, its analytic tridiagonal
  Jacobian as a dense matrix), gradient by central finite differences (2·4 + 1 = 9 solves):
  the baseline of the ratios;
* diffrax on eq. M8 (``kinetics.mol_clogging``): the gradient by forward sensitivities
  integrated with the state (eq. M9, the default), by ForwardMode or by
  RecursiveCheckpointAdjoint through the solver; Kvaerno5/4/3 with a chord root finder;
  tridiagonal or dense (LU) stage solves (LU only for ForwardMode: on the augmented
  state of M9 it factorises an N(1 + p) matrix and took 2.4 s); tolerances (rtol, atol)
  (1e-7, 1e-10) (default), (1e-7, 1e-8), (1e-6, 1e-8); an explicit solver (Tsit5);
* fixed steps (``mol_clogging(steps=n)``, the geometric grid of ``geometric_steps``, no
  error control) with Kvaerno5, Kvaerno3 and implicit Euler, and ``--profile``: how many
  times one solve evaluates the right-hand side of eq. M8 (counted by a
  ``jax.debug.callback`` wrapped around ``_rhs``; a sensitivity evaluation, vmapped over
  the parameters, counts once) and what one evaluation costs, which is where the adaptive
  default's time goes;
* the constant-D system (m = 0) for comparison: ``solve_diffrax`` (modal basis, eq. M5) in
  forward and reverse mode, and eq. M8 with ``ConstantDiffusion``-equivalent m = 0.

Every JAX function is jitted and compiled first. Each time is the minimum and the median of
repeats (``block_until_ready`` included); the ratio ``×scipy`` is the scipy median over the
option's median, measured in the same process (the machine is shared, so absolute numbers
move with the load, printed at the start and the end). The gradient error is against the
default option's gradient; ``max|ΔI|`` against a tight (rtol 1e-10) solve.

Run: ``python benchmarks/bench_diffrax.py`` (a few minutes on 2 cores, mostly compiling);
``--quick`` times only the default option, ForwardMode and scipy; ``--fixed`` the default,
the fixed-step options and scipy; ``--profile`` only the profile.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from scipy.integrate import solve_ivp

import cembond_jax as cj
from cembond_jax.kinetics import CloggingDiffusion, ExponentialSurface, mol_clogging

jax.config.update("jax_enable_x64", True)

I_T, R = 0.92, 12.5
X0 = np.array([25.0, 8.0, 1.5, 2.0])  # D₀ (mm²/h), t_T (h), i_max, m
TIMES = np.linspace(0.25, 24.0, 13)
RTOL, ATOL = 1e-7, 1e-10


def timings(fn, min_time, min_reps=5):
    """(best, median) wall time of ``fn()`` in ms."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times), 1e3 * statistics.median(times)


def scipy_value_and_grad(op):
    """Eq. M8 in hours with scipy's BDF, its gradient by central differences."""
    rho, w = np.asarray(op.rho), np.asarray(op.weights)
    c = 0.5 * (rho[:-1] + rho[1:]) * op.n
    V = 0.5 * w[:-1]
    n = op.n

    def index(x):
        D, t_T, i_max, m = x
        beta, ts = -np.log1p(-I_T) / t_T, R**2 / D

        def faces(t, y):
            u = np.append(y, -np.expm1(-beta * t))
            ubar = 0.5 * (u[:-1] + u[1:])
            base = np.maximum(1.0 - ubar / i_max, 1e-12)
            return u, base**m, -m * base ** (m - 1) / i_max if m else 0.0 * base

        def rhs(t, y):
            u, d, _ = faces(t, y)
            F = c * d * np.diff(u)
            return (F - np.append(0.0, F[:-1])) / V / ts

        def jac(t, y):
            u, d, dd = faces(t, y)
            du = np.diff(u)
            # ∂F_{j+1/2}/∂u_j and ∂/∂u_{j+1}
            a = c * (-d + 0.5 * dd * du)
            b = c * (d + 0.5 * dd * du)
            main = (a[:n] - np.append(0.0, b[: n - 1])) / V
            upper = b[: n - 1] / V[:-1]
            lower = -a[: n - 1] / V[1:]
            return (np.diag(lower, -1) + np.diag(main) + np.diag(upper, 1)) / ts

        sol = solve_ivp(rhs, (0.0, TIMES[-1]), np.zeros(n), method="BDF", t_eval=TIMES,
                        rtol=RTOL, atol=ATOL, jac=jac)
        return w @ np.vstack([sol.y, -np.expm1(-beta * TIMES)])

    def value_and_grad(x, rel=1e-5):
        loss = lambda x_: np.sum(index(x_) ** 2)  # noqa: E731
        g = np.empty(4)
        for i in range(4):
            h = rel * max(abs(x[i]), 1.0)
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            g[i] = (loss(xp) - loss(xm)) / (2 * h)
        return loss(x), g

    return index, value_and_grad


def clogging_index(op, **options):
    def index(x):
        D, t_T, i_max, m = x[0], x[1], x[2], x[3]
        p = cj.Params(i_T=I_T, D=D, t_T=t_T, R=R)
        law = CloggingDiffusion(i_max, m)
        return mol_clogging(ExponentialSurface(p.beta), jnp.asarray(TIMES), p.time_scale,
                            law, op, **options).I_c

    return index


def modal_index(op, adjoint):
    def index(x):
        p = cj.Params(i_T=I_T, D=x[0], t_T=x[1], R=R)
        return cj.solve_diffrax(p, jnp.asarray(TIMES), op, adjoint=adjoint).I_c

    return index


def _solver(cls, linear="tridiagonal"):
    from cembond_jax.kinetics._clogging import _TridiagonalColumns

    ls = _TridiagonalColumns() if linear == "tridiagonal" else None
    rf = diffrax.with_stepsize_controller_tols(optx.Chord)(
        **({"linear_solver": ls} if ls is not None else {}))
    return cls(root_finder=rf) if cls is not diffrax.Tsit5 else cls()


def _solver_fixed(cls):
    """``cls`` with a chord root finder of fixed tolerances (no step-size controller)."""
    from cembond_jax.kinetics._clogging import _TridiagonalColumns

    return cls(root_finder=optx.Chord(rtol=RTOL, atol=ATOL, linear_solver=_TridiagonalColumns()))


def profile(op, min_time):
    """Where the default's time goes: right-hand-side evaluations per solve (value only and
    value + gradient), solver steps (``sol.stats``), the cost of one evaluation, and six
    solves vmapped against one after another (``lax.map``), in reverse and forward mode."""
    from cembond_jax.kinetics import _clogging

    calls, steps = [0], []
    rhs, solve = _clogging._rhs, diffrax.diffeqsolve

    def counted(t, y, model, grid):
        jax.debug.callback(lambda _: calls.__setitem__(0, calls[0] + 1), y[0])
        return rhs(t, y, model, grid)

    def with_stats(*args, **kwargs):  # the solver's own step counts, as the solve ran
        sol = solve(*args, **kwargs)
        jax.debug.callback(lambda a, r: steps.append((int(a), int(r))),
                           sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"])
        return sol

    x = jnp.asarray(X0)
    print(f"\nprofile, N = {op.n} (load {os.getloadavg()[0]:.1f})")
    rows = [("default (adaptive Kvaerno5)", {}), ("Kvaerno5, 30 fixed steps", {"steps": 30})]
    for label, kw in rows:
        value = jax.jit(clogging_index(op, **kw))
        both = grad_fn(clogging_index(op, **kw), "grad")
        counts = []
        _clogging._rhs, diffrax.diffeqsolve = counted, with_stats
        try:
            for fn in (value, both):
                jax.block_until_ready(fn(x))
                calls[0] = 0
                steps.clear()
                jax.block_until_ready(fn(x))
                counts.append(calls[0])
        finally:
            _clogging._rhs, diffrax.diffeqsolve = rhs, solve
        print(f"{label}: {steps[0][0]} steps accepted, {steps[0][1]} rejected")
        value, both = jax.jit(clogging_index(op, **kw)), grad_fn(clogging_index(op, **kw), "grad")
        t_v = timings(lambda f=value: jax.block_until_ready(f(x)), min_time)[0]
        t_b = timings(lambda f=both: jax.block_until_ready(f(x)), min_time)[0]
        print(f"{label:<30} value: {counts[0]:5d} rhs calls, best {t_v:6.2f} ms "
              f"({1e3 * t_v / counts[0]:.2f} µs per call); value + gradient: {counts[1]:5d} "
              f"calls, best {t_b:6.2f} ms ({1e3 * t_b / counts[1]:.2f} µs per call)")
    # six solves in one vmapped loop (the calibration's six series) against one
    xs = jnp.asarray(X0) * jnp.asarray([[1.0 + 0.1 * k, 1.0 - 0.05 * k, 1.0, 1.0]
                                        for k in range(6)])
    one = grad_fn(clogging_index(op), "grad")
    six = jax.jit(jax.vmap(jax.value_and_grad(lambda x: jnp.sum(clogging_index(op)(x) ** 2))))
    seq = jax.jit(lambda xs: jax.lax.map(
        jax.value_and_grad(lambda x: jnp.sum(clogging_index(op)(x) ** 2)), xs))

    def loss(x):
        return jnp.sum(clogging_index(op)(x) ** 2)

    # forward mode, as the diffrax calibration differentiates (NUTS forward_mode_differentiation)
    one_f = jax.jit(jax.jacfwd(loss))
    six_f = jax.jit(jax.vmap(jax.jacfwd(loss)))
    seq_f = jax.jit(lambda xs: jax.lax.map(jax.jacfwd(loss), xs))
    for mode, f1, fv, fm in (("reverse (grad)", one, six, seq),
                             ("forward (jacfwd)", one_f, six_f, seq_f)):
        t_one = timings(lambda f=f1: jax.block_until_ready(f(xs[0])), min_time)[0]
        t_six = timings(lambda f=fv: jax.block_until_ready(f(xs)), min_time)[0]
        t_seq = timings(lambda f=fm: jax.block_until_ready(f(xs)), min_time)[0]
        print(f"value + gradient, default, {mode}: one solve best {t_one:.2f} ms; six vmapped "
              f"in one call best {t_six:.2f} ms ({t_six / t_one:.2f}× one); six by lax.map "
              f"best {t_seq:.2f} ms ({t_seq / t_one:.2f}× one)")
    p = cj.Params(i_T=I_T, D=X0[0], t_T=X0[1], R=R)
    model = _clogging._floats((_clogging.DirichletClosure(ExponentialSurface(p.beta)),
                               CloggingDiffusion(X0[2], X0[3]), p.time_scale))
    grid = _clogging._Grid.of(op)
    y0 = jnp.linspace(0.0, 0.5, op.n)

    @jax.jit
    def many(y):  # 1000 evaluations in one compiled loop: the arithmetic, no dispatch
        return jax.lax.fori_loop(0, 1000, lambda i, y: y + 1e-9 * _clogging._rhs(
            1.0 + 1e-6 * i, y, model, grid), y)

    t_many = timings(lambda: jax.block_until_ready(many(y0)), min_time)[0]
    print(f"one rhs evaluation inside a compiled loop of 1000: {1e3 * t_many / 1000:.3f} µs")
    print("(the solver's per-call cost above includes its stage and root-finding machinery: "
          "Jacobian products, tridiagonal solves, convergence tests, interpolation)")


def grad_fn(index, mode):
    """jit of (L, ∇L): reverse mode through ``jax.value_and_grad``, or ``jacfwd``."""
    def loss(x):
        return jnp.sum(index(x) ** 2)

    if mode == "jacfwd":
        return jax.jit(lambda x: (loss(x), jax.jacfwd(loss)(x)))
    return jax.jit(jax.value_and_grad(loss))


def options(op, quick):
    """(label, index function, gradient mode, x) of every option timed."""
    x4 = jnp.asarray(X0)
    rows = [
        ("M9 sensitivities, Kvaerno5, tridiag (default)", clogging_index(op), "grad", x4),
        ("ForwardMode (jacfwd), Kvaerno5, tridiag",
         clogging_index(op, gradient="forward"), "jacfwd", x4),
    ]
    if quick:
        return rows
    rows += [
        ("M9 sensitivities, error on sens. too", clogging_index(op, error_on="all"), "grad",
         x4),
        ("M9 sensitivities, atol 1e-8", clogging_index(op, atol=1e-8), "grad", x4),
        ("M9 sensitivities, rtol 1e-6, atol 1e-8", clogging_index(op, rtol=1e-6, atol=1e-8),
         "grad", x4),
        ("M9 sensitivities, Kvaerno4", clogging_index(op, solver=_solver(diffrax.Kvaerno4)),
         "grad", x4),
        ("M9 sensitivities, Kvaerno3", clogging_index(op, solver=_solver(diffrax.Kvaerno3)),
         "grad", x4),
        ("ForwardMode (jacfwd), Kvaerno5, dense LU",
         clogging_index(op, gradient="forward", linear="dense"), "jacfwd", x4),
        ("RecursiveCheckpoint (grad), Kvaerno5, tridiag",
         clogging_index(op, gradient="reverse"), "grad", x4),
        *[(f"M9 sensitivities, Kvaerno5, {n} fixed steps", clogging_index(op, steps=n), "grad",
           x4) for n in (20, 30, 50)],
        *[(f"M9 sensitivities, Kvaerno3, {n} fixed steps",
           clogging_index(op, steps=n, solver=_solver_fixed(diffrax.Kvaerno3)), "grad", x4)
          for n in (50, 100)],
        *[(f"M9 sensitivities, implicit Euler, {n} fixed steps",
           clogging_index(op, steps=n, solver=_solver_fixed(diffrax.ImplicitEuler)), "grad", x4)
          for n in (100, 400)],
        ("Tsit5 explicit, ForwardMode (jacfwd)",
         clogging_index(op, gradient="forward", solver=diffrax.Tsit5(), max_steps=100000),
         "jacfwd", x4),
    ]
    return rows


def constant_rows(op):
    """The constant-D system: today's modal path and eq. M8 at m = 0, gradient in (D, t_T)."""
    x2 = jnp.asarray(X0[:2])
    m0 = clogging_index(op)
    return [
        ("const D: modal, ForwardMode (jacfwd)", modal_index(op, "forward"), "jacfwd", x2),
        ("const D: modal, RecursiveCheckpoint", modal_index(op, "reverse"), "grad", x2),
        ("const D: M8 m=0, M9 sensitivities",
         lambda x: m0(jnp.concatenate([x, jnp.asarray([1.5, 0.0])])), "grad", x2),
    ]


def run(n, min_time, quick, fixed=False):
    op = cj.radial_operator(n)
    index_scipy, value_and_grad = scipy_value_and_grad(op)
    best_s, med_s = timings(lambda: value_and_grad(X0), min_time, min_reps=3)
    _, g_scipy = value_and_grad(X0)
    I_tight = np.asarray(jax.jit(clogging_index(op, rtol=1e-10, atol=1e-13))(jnp.asarray(X0)))
    print(f"\nN = {n}: fwd+grad of L = Σ I_c² over {len(TIMES)} times, ms (load "
          f"{os.getloadavg()[0]:.1f})")
    head = (f"{'option':<48}{'best':>9}{'median':>9}{'×scipy':>8}{'max|ΔI|':>10}"
            f"{'grad err':>10}{'compile s':>10}")
    print(head)
    print("-" * len(head))
    dI_s = np.max(np.abs(index_scipy(X0) - I_tight))
    print(f"{'scipy BDF + central FD (9 solves), 4 params':<48}{best_s:9.2f}{med_s:9.2f}"
          f"{1.0:8.1f}{dI_s:10.1e}{'':>10}{'':>10}")
    g_ref = None
    rows = options(op, quick)
    if fixed:
        rows = [r for r in rows if "fixed" in r[0] or "(default)" in r[0]]
    for label, index, mode, x in rows + ([] if quick or fixed else constant_rows(op)):
        fn = grad_fn(index, mode)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        compile_s = time.perf_counter() - t0
        best, med = timings(lambda fn=fn, x=x: jax.block_until_ready(fn(x)), min_time)
        g = np.asarray(fn(x)[1])
        if g_ref is None:
            g_ref = g
        if x.shape[0] == 4:
            dI = np.max(np.abs(np.asarray(jax.jit(index)(x)) - I_tight))
            err = np.max(np.abs(g - g_ref)) / np.max(np.abs(g_ref))
            extra = f"{dI:10.1e}{err:10.1e}"
        else:
            extra = f"{'':>10}{'':>10}"
        print(f"{label:<48}{best:9.2f}{med:9.2f}{med_s / med:8.1f}{extra}{compile_s:10.1f}")
    err_scipy = np.max(np.abs(g_scipy - g_ref)) / np.max(np.abs(g_ref))
    print(f"(scipy FD gradient vs the default's: rel. err {err_scipy:.1e}; ×scipy: times "
          "faster than scipy, medians)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[32], help="grids (default 32)")
    ap.add_argument("--min-time", type=float, default=0.5,
                    help="seconds of repeats per option (default 0.5)")
    ap.add_argument("--quick", action="store_true",
                    help="only the default, ForwardMode and scipy")
    ap.add_argument("--profile", action="store_true",
                    help="only the profile: rhs evaluations per solve and their cost")
    ap.add_argument("--fixed", action="store_true",
                    help="only the default, the fixed-step options and scipy")
    args = ap.parse_args()
    start = time.perf_counter()
    print(f"cembond_jax {cj.__version__}, jax {jax.__version__}, diffrax "
          f"{diffrax.__version__}, {os.cpu_count()} CPUs, float64; load average "
          f"{os.getloadavg()[0]:.1f} (other processes share the CPUs)")
    for n in args.n:
        if args.profile:
            profile(cj.radial_operator(n), args.min_time)
        else:
            run(n, args.min_time, args.quick, args.fixed)
    print(f"\ntotal wall time {time.perf_counter() - start:.0f} s, load average "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
