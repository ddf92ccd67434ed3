"""The flux (Robin) surface law (docs/model.md eqs. K8–K10, M6–M7, E3–E4, C5–C6).

Each solver is checked against something independent: the MOL against the continuum
series (observed order), the eigen propagator against SciPy's matrix exponential and
against diffrax in the nodal basis, gradients against finite differences, the large-Biot
limit against the Dirichlet system with ``g ≡ 1``, the onset against a Brent root.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
import scipy.optimize as sopt

from cembond_jax import Params, simulate
from cembond_jax.cli import main
from cembond_jax.kinetics import (
    FluxSurface,
    radial_operator,
    robin_roots,
    robin_series,
    solve_diffrax,
    solve_exact,
)

PAR = dict(i_T=0.9, D=17.0, k=7.0, R=12.5)
H = 2.0  # mm/h: Bi = hR/D = 1.47
TIMES = np.linspace(0.5, 18.0, 12)
TIGHT = dict(rtol=1e-11, atol=1e-13)


def _params(**kw):
    return Params(**{**PAR, **kw})


def _robin_expm(n, biot, s):
    """Independent field: ``u(s) = 1 − expm(A s) 1`` with ``A = M⁻¹K_Bi`` built in NumPy."""
    h = 1.0 / n
    half = np.concatenate([[0.0], (np.arange(n) + 0.5) * h, [1.0]])
    V = 0.5 * (half[1:] ** 2 - half[:-1] ** 2)
    K = np.zeros((n + 1, n + 1))
    for j in range(n):  # conductance ρ_{j+1/2}/h between nodes j and j + 1
        c = half[j + 1] / h
        K[j, j] -= c
        K[j + 1, j + 1] -= c
        K[j, j + 1] += c
        K[j + 1, j] += c
    K[n, n] -= biot
    A = K / V[:, None]
    return np.array([1.0 - sl.expm(A * si) @ np.ones(n + 1) for si in np.atleast_1d(s)])


# ---------------------------------------------------------------- the continuum limit


def test_robin_roots_solve_the_eigencondition():
    import scipy.special as sp

    for biot in (0.05, 1.0, 20.0, 1e4):
        beta = robin_roots(biot, 50)
        res = beta * sp.j1(beta) - biot * sp.j0(beta)
        assert np.max(np.abs(res)) < 1e-9 * max(1.0, biot)
        assert np.all(np.diff(beta) > 0)
    # Crank's table 5.2 (cylinder): Bi = 1 -> 1.2558, Bi = 10 -> 2.1795.
    assert robin_roots(1.0, 1)[0] == pytest.approx(1.2558, abs=1e-4)
    assert robin_roots(10.0, 1)[0] == pytest.approx(2.1795, abs=1e-4)


# Bi = 0.22 (18 s: the slow suite, the CI budget), 1.47, 22
@pytest.mark.parametrize("h", [pytest.param(0.3, marks=pytest.mark.slow), 2.0, 30.0])
def test_mol_converges_to_series_at_order_two(h):
    params = _params()
    t = np.geomspace(0.05, 18.0, 40)
    biot = h * PAR["R"] / PAR["D"]
    ns = np.array([16, 32, 64, 128])
    err_I, err_f = [], []
    for n in ns:
        op = radial_operator(int(n))
        sol = solve_exact(params, t, op, surface=FluxSurface(h))
        field, index = robin_series(biot, np.asarray(params.s(t)), np.asarray(op.rho))
        err_I.append(np.max(np.abs(np.asarray(sol.I_c) - index)))
        err_f.append(np.max(np.abs(np.asarray(sol.field) - field)))
    order_I = -np.polyfit(np.log(ns), np.log(err_I), 1)[0]
    order_f = -np.polyfit(np.log(ns), np.log(err_f), 1)[0]
    assert abs(order_I - 2.0) <= 0.1, (order_I, err_I)
    assert abs(order_f - 2.0) <= 0.1, (order_f, err_f)


# ---------------------------------------------------------------- the exact propagator


@pytest.fixture(scope="module")
def exact32():
    return solve_exact(_params(), TIMES, radial_operator(32), surface=FluxSurface(H))


def test_exact_equals_matrix_exponential(exact32):
    params = _params()
    ref = _robin_expm(32, H * PAR["R"] / PAR["D"], np.asarray(params.s(TIMES)))
    np.testing.assert_allclose(np.asarray(exact32.field), ref, rtol=0, atol=1e-12)


def test_index_is_conserving(exact32):
    """``dI/ds = 2 Bi (1 − u_N)`` exactly (eq. M6 with the quadrature M3)."""
    from cembond_jax.kinetics import robin_field

    op = radial_operator(32)
    biot = H * PAR["R"] / PAR["D"]
    s = np.asarray(_params().s(TIMES))
    index, slope = jax.jvp(
        lambda x: robin_field(biot, x, op) @ op.weights, (s,), (np.ones_like(s),)
    )
    np.testing.assert_allclose(np.asarray(index), np.asarray(exact32.I_c), atol=1e-14)
    surface = np.asarray(exact32.field[:, -1])
    np.testing.assert_allclose(np.asarray(slope), 2 * biot * (1 - surface), rtol=1e-10, atol=1e-13)


def test_onset_is_where_the_surface_reaches_iT(exact32):
    params = _params()
    biot = H * PAR["R"] / PAR["D"]
    scale = float(params.time_scale)
    root = sopt.brentq(lambda t: _robin_expm(32, biot, t / scale)[0, -1] - PAR["i_T"],
                       0.1, 40.0, xtol=1e-13)
    assert float(exact32.t_onset) == pytest.approx(root, rel=1e-10)
    I_root = _robin_expm(32, biot, root / scale)[0] @ np.asarray(radial_operator(32).weights)
    assert float(exact32.I_onset) == pytest.approx(I_root, abs=1e-12)


# ---------------------------------------------------------------- diffrax


@pytest.mark.parametrize("basis", ["nodal", "modal"])
def test_exact_equals_diffrax(exact32, basis):
    # "nodal" integrates the dense Robin operator and shares nothing with the eigenbasis.
    dx = solve_diffrax(_params(), TIMES, radial_operator(32), surface=FluxSurface(H),
                       basis=basis, **TIGHT)
    assert bool(dx.ok)
    assert np.max(np.abs(np.asarray(dx.field) - np.asarray(exact32.field))) <= 1e-8
    assert np.max(np.abs(np.asarray(dx.I_c) - np.asarray(exact32.I_c))) <= 1e-8
    # The onset comes from the dense output (cubic interpolation): looser.
    assert float(dx.t_onset) == pytest.approx(float(exact32.t_onset), abs=1e-6)
    assert float(dx.I_onset) == pytest.approx(float(exact32.I_onset), abs=1e-8)


# ---------------------------------------------------------------- gradients


def _observables(solver, **options):
    """(D, h, i_T, k) -> I_c, field-law and front-law ratios at late times, onset time."""
    t = np.array([6.0, 9.0, 14.0])

    def f(x):
        params = Params(i_T=x[2], D=x[0], k=x[3], R=PAR["R"])
        surf = FluxSurface(x[1])
        field = simulate(params, t, n_nodes=16, solver=solver, surface=surf, **options)
        front = simulate(params, t, n_nodes=16, solver=solver, surface=surf, law="front",
                         **options)
        return jnp.concatenate([field.I_c, field.sigma_ratio, front.sigma_ratio,
                                jnp.atleast_1d(front.t_onset)])

    return f


@pytest.mark.parametrize("solver, rtol", [  # diffrax's (20 s) in the slow suite: CI budget
    ("exact", 1e-6), pytest.param("diffrax", 1e-4, marks=pytest.mark.slow)])
def test_gradients_match_finite_differences(solver, rtol):
    options = TIGHT if solver == "diffrax" else {}
    f = _observables(solver, **options)
    x0 = np.array([PAR["D"], H, PAR["i_T"], PAR["k"]])
    jac = np.asarray(jax.jit(jax.jacfwd(f))(x0))
    f = jax.jit(f)
    fd = np.empty_like(jac)
    for i in range(4):
        step = 1e-5 * x0[i]
        xp, xm = x0.copy(), x0.copy()
        xp[i] += step
        xm[i] -= step
        fd[:, i] = (np.asarray(f(xp)) - np.asarray(f(xm))) / (2 * step)
    assert np.all(np.isfinite(jac))
    scale = np.max(np.abs(fd), axis=0)  # columns with exact zeros (k in I_c) compare by size
    bad = np.abs(jac - fd) > rtol * np.abs(fd) + 1e-3 * rtol * scale
    assert not bad.any(), (np.argwhere(bad), jac[bad], fd[bad])
    assert jac[-1, 1] < 0 and jac[-1, 2] > 0  # faster exchange: earlier onset; higher i_T: later


# ---------------------------------------------------------------- limits and the API


def test_large_biot_is_the_dirichlet_system_with_unit_surface():
    op = radial_operator(32)
    params = _params()
    s = params.s(TIMES)
    dirichlet = 1.0 - (jnp.exp(-s[:, None] * op.mu) * op.a) @ op.P.T  # u' = Au + e, u(0) = 0
    diffs = []
    for h in (1e5, 1e7):  # Bi = 7.4e4, 7.4e6
        sol = solve_exact(params, TIMES, op, surface=FluxSurface(h))
        diffs.append(float(jnp.max(jnp.abs(sol.field[:, :-1] - dirichlet))))
        assert float(jnp.max(jnp.abs(1.0 - sol.field[:, -1]))) <= 3.0 / (h * 12.5 / 17.0)
    assert diffs[0] < 1e-4 and diffs[1] < 1e-6
    assert 80 < diffs[0] / diffs[1] < 120  # O(1/Bi)


def test_simulate_checks_t_T():
    with pytest.raises(ValueError, match="no t_T"):
        simulate(_params(t_T=9.0), TIMES, surface=FluxSurface(H))
    with pytest.raises(ValueError, match="needs t_T"):
        simulate(_params(), TIMES)
    with pytest.raises(ValueError, match="h must be > 0"):
        FluxSurface(0.0)


def test_simulate_front_law_before_and_after_onset(exact32):
    sim = simulate(_params(), TIMES, n_nodes=32, surface=FluxSurface(H), law="front")
    before = TIMES < float(exact32.t_onset)
    assert np.all(np.asarray(sim.sigma_ratio)[before] == 1.0)
    assert np.all(np.asarray(sim.r_T)[before] == PAR["R"])
    assert np.all(np.diff(np.asarray(sim.sigma_ratio)[~before]) > 0)
    # the same root solve in two programs (simulate builds the operator inside its own,
    # solve_exact takes it as an argument): the last bits differ
    assert float(sim.t_onset) == pytest.approx(float(exact32.t_onset), rel=1e-10)


# ---------------------------------------------------------------- the CLI

FLUX = ["simulate", "--iT", "0.9", "--D", "17", "--k", "7", "--R", "12.5", "--surface", "flux",
        "--h", "2", "--times", "2,9,14", "--n-nodes", "16"]


def _rows(text):
    lines = text.splitlines()
    return lines[0], np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])


@pytest.mark.parametrize("extra", [[], ["--law", "front", "--smoothing", "0"],
                                   ["--solver", "diffrax"]])
def test_cli_flux_matches_api(capsys, extra):
    assert main(FLUX + extra) == 0
    header, rows = _rows(capsys.readouterr().out)
    assert header == "t_h,I_c,sigma_ratio,r_T_mm"
    opts = dict(law="field", smoothing=0.002, solver="exact")
    for a, b in zip(extra[::2], extra[1::2], strict=True):
        opts[a[2:]] = b if a != "--smoothing" else float(b)
    sim = simulate(_params(), rows[:, 0], n_nodes=16, surface=FluxSurface(2.0), **opts)
    np.testing.assert_allclose(rows[:, 1], sim.I_c, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 2], sim.sigma_ratio, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 3], sim.r_T, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "args, needle",
    [
        (FLUX + ["--tT", "9"], "--tT is for --surface dirichlet"),
        (FLUX[:11] + ["--times", "1"], "needs --h"),
        (FLUX[:9] + ["--h", "2", "--tT", "9", "--times", "1"], "--h needs --surface flux"),
        (FLUX[:9] + ["--times", "1"], "needs --tT"),
        (FLUX[:9] + ["--surface", "robin", "--tT", "9", "--times", "1"], "--surface"),
        (FLUX[:12] + ["-1", "--times", "1"], "--h must be > 0"),
    ],
)
def test_cli_surface_errors(tmp_path, capsys, args, needle):
    out = tmp_path / "o.csv"
    rc = main(args + ["--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()
