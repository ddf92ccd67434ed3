"""How far are the clock-node curves of eq. L1 from the curves themselves? (issue 16;
the bundled reference campaign's generator parameters, SYNTHETIC)

For every series of the bundled campaign (its generator's i_T, k, D, t_T: each series is
the reference parameters on its nominal clock) and every drying time, the strength ratio
and I_c on a fine grid of the clock ε ∈ [−2.5, 2.5] at clock spread ``--tau`` against the
piecewise-linear interpolation through the ``clock_nodes(5, refine)`` nodes that the
likelihood uses (eq. L1), for each ``--refine``. Prints the largest error in ``ln σ`` and in
I_c per series (also within |ε| < 1.5, where 87 % of the samples lie), to compare with the
load scatter (``sigma_log`` ≈ 0.15) and the I_c noise (≥ 0.006).

Usage::

    python inference/clock_interpolation.py [--tau 0.054] [--refine 1 2 4] [--json FILE]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

CLOCK_NODES = 5


def _curves(params, t_h, n_nodes):
    """ln σ/σ_L and I_c at the times ``t_h`` (any shape; solved at the sorted times)."""
    from cembond_jax import simulate

    flat = np.asarray(t_h, float).ravel()
    order = np.argsort(flat)
    sim = simulate(params, flat[order], n_nodes=n_nodes)
    inv = np.argsort(order)
    y = np.log(np.asarray(sim.sigma_ratio))[inv].reshape(np.shape(t_h))
    i = np.asarray(sim.I_c)[inv].reshape(np.shape(t_h))
    return y, i


def interpolation_errors(tau: float, refines: list[int], n_nodes: int = 32) -> list[dict]:
    """Per series and refinement: max |Δ ln σ| and max |Δ I_c| over the drying times and
    ε ∈ [−2.5, 2.5], and max |Δ ln σ| within |ε| < 1.5."""
    from cembond_jax import Params
    from cembond_jax.calibration._likelihood import clock_nodes
    from cembond_jax.data._make_reference import (
        D_REF,
        I_T,
        R_MM,
        T_T_REF,
        TIMES_H,
        K,
        _nominal_clock,
        _series,
    )

    t = np.asarray(TIMES_H, float)
    eps = np.linspace(-2.5, 2.5, 401)
    inner = np.abs(eps) < 1.5
    params = Params(i_T=I_T, D=D_REF, t_T=T_T_REF, k=K, R=R_MM)
    rows = []
    for name, _, _, rho, _, w in _series():
        c = _nominal_clock(rho, w)
        y_f, i_f = _curves(params, t[:, None] / c * np.exp(tau * eps)[None, :], n_nodes)
        for r in refines:
            x, _ = clock_nodes(CLOCK_NODES, r)
            y_n, i_n = _curves(params, t[:, None] / c * np.exp(tau * x)[None, :], n_nodes)
            y_i = np.array([np.interp(eps, x, y_n[k]) for k in range(t.size)])
            i_i = np.array([np.interp(eps, x, i_n[k]) for k in range(t.size)])
            dy = np.abs(y_i - y_f)
            rows.append({"series": name, "refine": r, "curve_nodes": int(x.size),
                         "max_dlog_sigma": float(dy.max()),
                         "max_dlog_sigma_inner": float(dy[:, inner].max()),
                         "max_dI_c": float(np.abs(i_i - i_f).max())})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tau", type=float, default=0.054,
                    help="clock log-sd (default 0.054: the bundled campaign's clocks)")
    ap.add_argument("--refine", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = interpolation_errors(args.tau, args.refine)
    print(f"clock spread {args.tau:g}, {CLOCK_NODES} clock nodes (SYNTHETIC reference "
          "parameters)")
    print(f"{'series':>10} {'refine':>6} {'nodes':>5} {'max dln σ':>10} {'|ε|<1.5':>8} "
          f"{'max dI_c':>9}")
    for r in rows:
        print(f"{r['series']:>10} {r['refine']:>6} {r['curve_nodes']:>5} "
              f"{r['max_dlog_sigma']:>10.3f} {r['max_dlog_sigma_inner']:>8.3f} "
              f"{r['max_dI_c']:>9.1e}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"tau": args.tau, "rows": rows, "synthetic": True}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
