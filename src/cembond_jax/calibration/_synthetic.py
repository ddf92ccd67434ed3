"""Synthetic drying + strength tables drawn from the model itself (tests, studies, benchmarks).

Not the bundled reference campaign (that one lives in ``cembond_jax.data``); this is the
calibration's own stand-in with a known truth, used for parameter recovery and SBC.
"""

from __future__ import annotations

import numpy as np

from ..data import IcTable, StrengthTable

DEFAULT_TIMES = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 18.0)
STRENGTH_TIMES = (1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0, 18.0)


def synthetic_tables(
    *,
    i_T: float = 0.9,
    D: dict | float = 17.0,
    t_T: dict | float = 9.0,
    h: dict | float | None = None,
    k: float = 20.0,
    sigma_L_kPa: float | None = 1.0,
    R_mm: float = 12.5,
    ic_times=DEFAULT_TIMES,
    strength_times=STRENGTH_TIMES,
    reps: int = 2,
    ic_sd: float = 0.01,
    ic_known_sd: bool = True,
    sigma_log: float = 0.1,
    sample_ic_sd: float = 0.01,
    with_t_h: bool = True,
    n_nodes: int = 64,
    seed: int = 0,
) -> tuple[IcTable, StrengthTable]:
    """Tables simulated with the exact solver and the model's noise.

    ``D`` and ``t_T`` may be dicts ``{series: value}`` for several series. The I_c rows are
    means of 3 replicates (sd known when ``ic_known_sd``); strength rows are single samples
    (``reps`` per time) with lognormal scatter; in kPa when ``sigma_L_kPa`` is given.

    With ``h`` (mm/h, a number or a dict like ``D``) the tables follow the flux surface law
    (eq. K8, ``FluxSurface(h)``; ``t_T`` is then not used: the onset follows from the model)
    with the same noise model.
    """
    from ._model import simulate_series

    rng = np.random.default_rng(seed)
    if not isinstance(D, dict):
        D = {"s1": D}
    if not isinstance(t_T, dict):
        t_T = dict.fromkeys(D, t_T)
    surface, x = ("dirichlet", t_T) if h is None else ("flux", h)
    if not isinstance(x, dict):
        x = dict.fromkeys(D, x)
    rows_ic, rows_st = [], []
    for name in D:
        t_ic = np.asarray(ic_times, float)
        t_st = np.repeat(np.asarray(strength_times, float), reps)
        sim = simulate_series(i_T, D[name], x[name], k, np.concatenate([t_ic, t_st]),
                              R_mm=R_mm, surface=surface, n_nodes=n_nodes)
        I = np.asarray(sim.I_c)
        r = np.asarray(sim.sigma_ratio)
        n_rep = 3
        se = ic_sd / np.sqrt(n_rep)
        for t, I_t in zip(t_ic, I[: t_ic.size], strict=True):
            rows_ic.append((t, I_t + se * rng.standard_normal(), ic_sd if ic_known_sd else np.nan,
                            n_rep if ic_known_sd else 1, name))
        for t, I_t, r_t in zip(t_st, I[t_ic.size:], r[t_ic.size:], strict=True):
            scale = 1.0 if sigma_L_kPa is None else sigma_L_kPa
            sig = scale * r_t * np.exp(sigma_log * rng.standard_normal())
            rows_st.append((I_t + sample_ic_sd * rng.standard_normal(), sig,
                            t if with_t_h else np.nan, name))
    ic = IcTable(
        t_h=np.array([r[0] for r in rows_ic]),
        I_c=np.array([r[1] for r in rows_ic]),
        I_c_sd=np.array([r[2] for r in rows_ic], float),
        n=np.array([r[3] for r in rows_ic], float),
        series=np.array([r[4] for r in rows_ic]),
        source="synthetic",
    )
    st = StrengthTable(
        I_c=np.array([r[0] for r in rows_st]),
        sigma=np.array([r[1] for r in rows_st]),
        unit="ratio" if sigma_L_kPa is None else "kPa",
        sigma_sd=np.full(len(rows_st), np.nan),
        t_h=np.array([r[2] for r in rows_st], float),
        n=np.ones(len(rows_st)),
        series=np.array([r[3] for r in rows_st]),
        source="synthetic",
    )
    return ic, st


CLOCK_TIMES = (1.0, 2.0, 4.0, 6.0, 7.0, 8.0, 9.0, 10.0, 12.0, 15.0)


def clock_spread_tables(
    *,
    seed: int = 11,
    clock_sd: float = 0.10,
    reps: int = 5,
    times=CLOCK_TIMES,
    i_T: float = 0.9,
    D: float = 25.0,
    t_T: float = 8.0,
    k: float = 40.0,
    R_mm: float = 12.5,
    ic_sd: float = 0.005,
    sigma_log: float = 0.1,
    with_clocks: bool = False,
):
    """SYNTHETIC samples of one series, each on its own drying clock (log-sd ``clock_sd``):
    ``reps`` samples per time, each with its measured I_c (noise ``ic_sd``, clipped at 1)
    and its strength ratio (load scatter ``sigma_log``), and no I_c table. The known-spread
    test (tests/test_likelihood.py) and ``inference/clock_spread.py`` draw from it.

    Returns ``(ic, strength)``, and with ``with_clocks`` also the samples' log-clocks
    (the drawn ``ln c``, sample j at ``t_j / c_j``). ``R_mm`` must be the calibration's
    (``metadata={"R_mm": …}``; 12.5 is its default)."""
    from .._params import Params
    from .._simulate import simulate

    rng = np.random.default_rng(seed)
    t = np.repeat(np.asarray(times, float), reps)
    log_clock = clock_sd * rng.standard_normal(t.size)
    clock = np.exp(log_clock)
    sim = simulate(Params(i_T=i_T, D=D, t_T=t_T, k=k, R=R_mm), t / clock)
    I = np.minimum(np.asarray(sim.I_c) + ic_sd * rng.standard_normal(t.size), 1.0)
    sig = np.asarray(sim.sigma_ratio) * np.exp(sigma_log * rng.standard_normal(t.size))
    e = np.zeros(0)
    st = StrengthTable(I_c=I, sigma=sig, unit="ratio", sigma_sd=np.full(t.size, np.nan),
                       t_h=t, n=np.ones(t.size, np.int64), series=np.full(t.size, "s1"),
                       source="synthetic")
    ic = IcTable(e, e, e, e, np.zeros(0, dtype=str))
    return (ic, st, log_clock) if with_clocks else (ic, st)
