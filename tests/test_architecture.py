"""One source per equation (issue 9): predict, simulate and the exact/diffrax paths agree.

The predictive band of a one-draw posterior is that draw's curve, so every band column must
equal ``simulate`` for the same parameters, for each strength law of the registry. Synthetic
parameters (no data).
"""

import numpy as np
import pytest

import cembond_jax as cj
from cembond_jax import UserError
from cembond_jax.calibration import Posterior, RunSettings, profile_bands, time_bands
from cembond_jax.kinetics import SOLVERS, PaperSurface, SurfaceLaw, mol_field, radial_operator
from cembond_jax.strength import STRENGTH_LAWS

T_H = np.array([0.5, 2.0, 6.0, 9.0, 14.0, 30.0])
I_T, K, R, N = 0.82, 9.0, 11.0, 12
D_S, TT_S = np.array([14.0, 30.0]), np.array([6.0, 11.0])  # two series (synthetic)


def _one_draw(law: str) -> Posterior:
    params = cj.Params(np.array([I_T]), D_S[None], TT_S[None], np.array([K]), R)
    settings = RunSettings(series=("a", "b"), R_mm=R, n_nodes=N, law=law)
    return Posterior(params, np.array([1.7]), None, settings, {})


@pytest.mark.parametrize("law", sorted(STRENGTH_LAWS))
def test_one_draw_band_is_simulate(law):
    bands = time_bands(_one_draw(law), T_H)
    for s in range(2):
        sim = cj.simulate(cj.Params(I_T, D_S[s], TT_S[s], K, R), T_H, n_nodes=N, law=law)
        want = {"I_c": sim.I_c, "sigma_ratio": sim.sigma_ratio, "r_T_mm": sim.r_T,
                "sigma_kPa": 1.7 * sim.sigma_ratio}
        for q, v in want.items():
            # all seven band columns of one draw are that draw's curve
            np.testing.assert_allclose(bands[q][:, s], np.broadcast_to(v, (7, T_H.size)),
                                       rtol=1e-12, atol=1e-14, err_msg=f"{law} {q}")
    prof = profile_bands(_one_draw(law), [6.0])
    sim = cj.simulate(cj.Params(I_T, D_S[0], TT_S[0], K, R), [6.0], n_nodes=N)
    np.testing.assert_allclose(prof["i_c"][3, 0], sim.field, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(prof["r_mm"], sim.r, rtol=1e-14)


H_S = np.array([1.5, 4.0])  # the flux law's h per series (mm/h)


@pytest.mark.parametrize("law", sorted(STRENGTH_LAWS))
def test_one_draw_band_is_simulate_under_the_flux_law(law):
    """The same for a flux-law posterior (``surface = "flux"``, ``h`` per series, no t_T)."""
    from cembond_jax.kinetics import FluxSurface

    params = cj.Params(np.array([I_T]), D_S[None], None, np.array([K]), R)
    settings = RunSettings(series=("a", "b"), R_mm=R, n_nodes=N, law=law, surface="flux")
    post = Posterior(params, None, None, settings, {}, h=H_S[None])
    bands, prof = time_bands(post, T_H), profile_bands(post, [6.0])
    for s in range(2):
        p = cj.Params(I_T, D_S[s], None, K, R)
        sim = cj.simulate(p, T_H, n_nodes=N, law=law, surface=FluxSurface(H_S[s]))
        # rtol 1e-10: the front position r_T inverts the field near the onset found by a
        # root search, so the batched (jit, lax.map) and the single evaluation differ by
        # rounding amplified to ~1e-12 relative (an h 0.1 % off moves r_T by 1 %)
        for q, v in {"I_c": sim.I_c, "sigma_ratio": sim.sigma_ratio, "r_T_mm": sim.r_T}.items():
            np.testing.assert_allclose(bands[q][:, s], np.broadcast_to(v, (7, T_H.size)),
                                       rtol=1e-10, atol=1e-12, err_msg=f"{law} {q}")
        sim = cj.simulate(p, [6.0], n_nodes=N, law=law, surface=FluxSurface(H_S[s]))
        np.testing.assert_allclose(prof["i_c"][3, s], sim.field, rtol=1e-12, atol=1e-14)


def test_laws_differ():
    """The law name is threaded: field (S1) and front (S2) give different curves."""
    a = time_bands(_one_draw("field"), T_H)["sigma_ratio"]
    b = time_bands(_one_draw("front"), T_H)["sigma_ratio"]
    assert np.max(np.abs(a - b)) > 0.05


def test_surface_law_protocol():
    """The exact kernel takes any SurfaceLaw: several pieces (eq. SC3) with equal rates equal
    one piece (eq. E1), two different formulas; tests/test_kinetics.py checks SC3 against a
    SciPy BDF solve of a two-rate law."""
    p = cj.Params(I_T, 20.0, 7.0, K, R)
    surf = cj.PiecewiseRateSurface([3.0, 8.0], [p.beta, 3.0 * p.beta, 0.5 * p.beta])
    assert isinstance(surf, SurfaceLaw)
    np.testing.assert_array_equal(surf.jump_times(), [3.0, 8.0])
    assert cj.ExponentialSurface(p.beta).jump_times() is None
    t = np.linspace(0.5, 20.0, 9)
    op = radial_operator(N)
    same = cj.PiecewiseRateSurface([3.0, 8.0], [p.beta] * 3)
    np.testing.assert_allclose(cj.solve_exact(p, t, op, surface=same).field,
                               cj.solve_exact(p, t, op).field, rtol=1e-12, atol=1e-14)
    # the kernel is dimensionless: the law rescaled by R²/D, at s = t D/R²
    np.testing.assert_allclose(mol_field(surf.rescaled(p.time_scale), p.s(t), op),
                               cj.solve_exact(p, t, op, surface=surf).field, rtol=1e-13,
                               atol=1e-15)
    np.testing.assert_allclose(surf.rescaled(p.time_scale)(p.s(t)), surf(t), rtol=1e-14)
    # the default law in s reads b = βR²/D from the parameters: the paper's law (K2, K5)
    paper = PaperSurface(p)
    np.testing.assert_allclose(paper(p.s(t)), cj.ExponentialSurface(p.beta)(t), rtol=1e-14)
    np.testing.assert_allclose(mol_field(paper, p.s(t), op),
                               mol_field(cj.ExponentialSurface(p.b), p.s(t), op), rtol=1e-14)


def test_registries_validate_names():
    assert set(SOLVERS) == {"exact", "diffrax"} and set(STRENGTH_LAWS) == {"field", "front"}
    p = cj.Params(I_T, 20.0, 7.0, K, R)
    with pytest.raises(UserError, match="law must be one of field, front"):
        cj.simulate(p, [1.0], law="nope")
    with pytest.raises(UserError, match="solver must be one of exact, diffrax"):
        cj.simulate(p, [1.0], solver="nope")
    with pytest.raises(UserError, match="need solver='diffrax'"):
        cj.simulate(p, [1.0], rtol=1e-6)


def test_one_posterior_reader(tmp_path):
    """predict and design read posterior.nc through one reader: same draws, same settings,
    and design evaluates on the calibration's grid. Synthetic draws (no calibration run)."""
    import json
    import warnings

    from cembond_jax.calibration import load_posterior as predict_posterior
    from cembond_jax.calibration import read_posterior
    from cembond_jax.design import DesignProblem, DesignSpace
    from cembond_jax.design import load_posterior as design_posterior

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    rng = np.random.default_rng(3)
    sh = (2, 5)
    post = {"i_T": rng.uniform(0.85, 0.9, sh), "k": rng.uniform(20, 30, sh),
            "D_mm2_per_h": rng.uniform(10, 20, sh + (2,)), "t_T_h": rng.uniform(5, 9, sh + (2,))}
    w = np.where(np.arange(2)[:, None] == 0, 3.0, 1.0) * np.ones(sh)  # chain 0 weighs 3x
    attrs = {"R_mm": 11.0, "T_C": 25.0, "RH": 0.3, "n_nodes": 12, "smoothing": 0.004,
             "synthetic": 1, "run_config": json.dumps({"law": "field", "n_nodes": 12})}
    idata = az.from_dict(posterior=post, sample_stats={"mode_weight": w},
                         coords={"series": ["a", "b"]},
                         dims={"D_mm2_per_h": ["series"], "t_T_h": ["series"]}, attrs=attrs)
    path = tmp_path / "posterior.nc"
    idata.to_netcdf(str(path))

    full = read_posterior(path)
    st = full.settings
    assert (st.series, st.R_mm, st.T_C, st.RH, st.n_nodes, st.smoothing, st.law, st.synthetic) \
        == (("a", "b"), 11.0, 25.0, 0.3, 12, 0.004, "field", True)
    assert full.params.D.shape == (10, 2) and full.params.i_T.shape == (10,)
    np.testing.assert_allclose(full.weights, w.ravel() / w.sum())
    np.testing.assert_array_equal(full.params.D[:, 1], post["D_mm2_per_h"][..., 1].ravel())
    # predict: draws resampled by the mode weights (chain 0 three times as often)
    pred = predict_posterior(path)
    from_chain0 = np.isin(pred.params.i_T, post["i_T"][0])
    assert pred.weights is None and abs(from_chain0.sum() - 0.75 * pred.n) <= 1  # systematic
    # design: one series, seeded draws, the calibration's grid and smoothing by default
    d = design_posterior(path, series="b", n_draws=4, seed=0)
    assert (d.R_ref, d.T_ref, d.RH_ref, d.series, d.n_nodes) == (11.0, 25.0, 0.3, "b", 12)
    assert np.all(np.isin(np.asarray(d.params.D), post["D_mm2_per_h"][..., 1]))
    prob = DesignProblem(d, DesignSpace(("RH",)), "min-time", target_ratio=5.0)
    assert prob.op.n == 12 and prob.smoothing == 0.004
    with pytest.raises(UserError, match="no such file"):
        read_posterior(tmp_path / "missing.nc")


def test_adding_a_strength_law_is_one_entry(monkeypatch):
    """docs/architecture.md §6: one function and one registry entry (here eq. S3)."""
    from cembond_jax.strength import StrengthLaw, third_regime_ratio

    def _linear_law(field, weights, rho, i_T, k, *, I_T, smoothing):
        return third_regime_ratio(field @ weights, i_T, k)

    monkeypatch.setitem(STRENGTH_LAWS, "linear", StrengthLaw(_linear_law, False, "S3"))
    p = cj.Params(I_T, 20.0, 7.0, K, R)
    sim = cj.simulate(p, T_H, n_nodes=N, law="linear")
    np.testing.assert_allclose(sim.sigma_ratio, 1 + (K - 1) / (1 - I_T) * (sim.I_c - I_T),
                               rtol=1e-13)


def test_simulate_and_solve_exact_compile_once_for_new_values():
    """``simulate`` and ``solve_exact`` run as one compiled program per call signature
    (docs/performance.md §9): other parameter values, a FluxSurface of another h, Python
    or NumPy numbers all reuse it; another number of times compiles a second one. Settings
    given as NumPy scalars (``n_nodes``, ``smoothing``) are fixed in the program as the
    Python ones are, with the same curves."""
    import numpy as np

    from cembond_jax._simulate import _simulate
    from cembond_jax.kinetics import FluxSurface, radial_operator
    from cembond_jax.kinetics._exact import _solve_exact

    t = np.array([1.0, 4.0, 12.0])
    op = radial_operator(8)
    before = _simulate._cached._cache_size(), _solve_exact._cached._cache_size()
    a = cj.simulate(cj.Params(i_T=0.9, D=17.0, k=7.0), t, n_nodes=8,
                    surface=FluxSurface(2.0))
    b = cj.simulate(cj.Params(i_T=0.85, D=np.float64(20.0), k=9), t, n_nodes=8,
                    surface=FluxSurface(3.0))
    cj.solve_exact(cj.Params(i_T=0.9, D=17.0, t_T=9.0), t, op)
    cj.solve_exact(cj.Params(i_T=0.8, D=np.float64(25.0), t_T=6), t, op)
    assert (_simulate._cached._cache_size() - before[0],
            _solve_exact._cached._cache_size() - before[1]) == (1, 1)
    assert not np.allclose(a.I_c, b.I_c)
    cj.solve_exact(cj.Params(i_T=0.9, D=17.0, t_T=9.0), t[:2], op)  # another shape
    assert _solve_exact._cached._cache_size() - before[1] == 2
    p = cj.Params(i_T=0.9, D=17.0, t_T=9.0, k=7.0)
    ref = cj.simulate(p, t, n_nodes=8, smoothing=0.002)
    got = cj.simulate(p, t, n_nodes=np.int64(8), smoothing=np.float64(0.002))
    np.testing.assert_array_equal(got.sigma_ratio, ref.sigma_ratio)


def test_nothing_private_crosses_a_subpackage():
    """docs/architecture.md §1: a module of one subpackage imports another subpackage only
    through its ``__init__`` or ``calibration/internal.py``; the one exception is ``cli.py``
    registering each subpackage's ``_cli``. (Found broken 2026-12-25: ``design/_eig.py`` and
    ``data/_make_conditions.py`` imported the calibration's private modules.)"""
    import ast
    import pathlib

    root = pathlib.Path(cj.__file__).parent
    subs = {p.name for p in root.iterdir() if (p / "__init__.py").exists()}
    bad = []
    for f in sorted(root.rglob("*.py")):
        parts = f.relative_to(root.parent).with_suffix("").parts
        pkg = parts[:-1]
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):  # import cembond_jax.sub._mod
                targets = [a.name.split(".") for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    mod = [*pkg[: len(pkg) - node.level + 1],
                           *(node.module.split(".") if node.module else [])]
                else:
                    mod = node.module.split(".")
                # from ..sub._mod import x, and from ..sub import _mod / _name
                targets = [mod + [a.name] for a in node.names]
            else:
                continue
            for t in targets:
                if (len(t) >= 3 and t[0] == "cembond_jax" and t[1] in subs
                        and parts[1:2] != (t[1],) and t[2].startswith("_")
                        and not (parts == ("cembond_jax", "cli") and t[2] == "_cli")):
                    bad.append(f"{f.relative_to(root)}:{node.lineno} {'.'.join(t)}")
    assert not bad, bad
