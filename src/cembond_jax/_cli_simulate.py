"""``cembond simulate``: the forward model from the command line (CLI contract of issue 2)."""

from __future__ import annotations

import math
import sys

import typer

from ._errors import UserError
from ._limits import check_limit


def parse_times(text: str, option: str) -> list[float]:
    """``"0.5,1,2"`` or an even grid ``"start:stop:n"`` (hours)."""
    text = text.strip()
    if text.count(":") == 2 and "," not in text:
        a, b, n = text.split(":")
        try:
            a, b, n = float(a), float(b), int(n)
        except ValueError:
            raise UserError(f"{option}: {text!r} is not start:stop:n") from None
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b and n >= 2):
            raise UserError(f"{option}: need 0 <= start < stop and n >= 2, got {text!r}")
        check_limit("times", n, option)
        check_limit("t_h", b, option)
        return [a + (b - a) * i / (n - 1) for i in range(n)]
    out = []
    items = text.split(",")
    for item in items:
        item = item.strip()
        if not item:
            raise UserError(f"{option}: empty item in {text!r} (two commas in a row?)")
        try:
            v = float(item)
        except ValueError:
            raise UserError(f"{option}: {item!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise UserError(f"{option}: times must be finite and >= 0 h, got {item}")
        check_limit("t_h", v, option)
        out.append(v)
    if not out:
        raise UserError(f"{option}: no times given")
    check_limit("times", len(out), option)
    return out


MIN_NODES = 4


def check_n_nodes(n_nodes: int, option: str = "--n-nodes") -> None:
    """The radial grid of every command: N >= 4 cells, at most the ``n_nodes`` limit."""
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or n_nodes < MIN_NODES:
        raise UserError(f"{option} must be an integer >= {MIN_NODES}, got {n_nodes!r}")
    check_limit("n_nodes", n_nodes, option)


SURFACES = ("dirichlet", "flux")
"""``--surface``: the paper's prescribed surface law (eq. K2) or the flux law (eq. K8)."""


def _check_surface(surface: str, tT, h) -> None:
    """``--tT`` belongs to the Dirichlet law, ``--h`` to the flux law: one of them, never both."""
    if surface not in SURFACES:
        raise UserError(f"--surface must be one of {', '.join(SURFACES)}, got {surface!r}")
    if surface == "flux":
        if tT is not None:
            raise UserError("--tT is for --surface dirichlet: under the flux law the onset "
                            "time follows from the model (give --h)")
        if h is None:
            raise UserError("--surface flux needs --h (mass-transfer coefficient, mm/h)")
        if not math.isfinite(h) or h <= 0:
            raise UserError(f"--h must be > 0 mm/h, got {h}")
    else:
        if h is not None:
            raise UserError("--h needs --surface flux (the paper's law takes --tT)")
        if tT is None:
            raise UserError("--surface dirichlet needs --tT (surface onset time, h)")


DIFFUSIONS = ("constant", "clogging")
"""``--diffusion``: constant ``D`` (eq. K1) or pore clogging (eq. K11, ``--i-max``, ``--m``);
the names of :data:`cembond_jax.kinetics.DIFFUSION_LAWS`."""


def check_diffusion(diffusion: str, solver: str | None, where: str = "--diffusion") -> str:
    """The solver a diffusion law runs on: ``solver`` or, when not given, the default
    (``exact``; ``diffrax`` for a law the exact path cannot solve, eq. K11). A
    :class:`UserError` for an unknown law or ``exact`` with pore clogging."""
    if diffusion not in DIFFUSIONS:
        raise UserError(f"{where} must be one of {', '.join(DIFFUSIONS)}, got {diffusion!r}")
    if diffusion == "constant":
        return "exact" if solver is None else solver
    if solver == "exact":
        raise UserError(f"{where} {diffusion} has no exact solution (its MOL system, eq. M8, "
                        "is nonlinear): use --solver diffrax or leave --solver out")
    return "diffrax" if solver is None else solver


def _clogging_law(diffusion: str, i_max, m):
    """``--i-max`` and ``--m`` belong to ``--diffusion clogging`` (eq. K11): both, checked."""
    if diffusion != "clogging":
        given = [o for o, v in (("--i-max", i_max), ("--m", m)) if v is not None]
        if given:
            raise UserError(f"{' and '.join(given)} need --diffusion clogging")
        return None
    if i_max is None or m is None:
        raise UserError("--diffusion clogging needs --i-max (index at which the pores "
                        "close, > 1) and --m (cementation exponent, >= 0)")
    if not math.isfinite(i_max) or i_max <= 1:
        raise UserError(f"--i-max must be > 1, got {i_max}")
    if not math.isfinite(m) or m < 0:
        raise UserError(f"--m must be >= 0, got {m}")
    from .kinetics import CloggingDiffusion

    return CloggingDiffusion(i_max=i_max, m=m)


def _tolerances(solver: str, **tol) -> dict:
    """``--rtol``/``--atol``: the diffrax step control's tolerances, each in (0, 1)."""
    tol = {k: v for k, v in tol.items() if v is not None}
    for k, v in tol.items():
        if solver != "diffrax":
            raise UserError(f"--{k} needs --solver diffrax (the exact path has no tolerance)")
        if not (math.isfinite(v) and 0 < v < 1):
            raise UserError(f"--{k} must be in (0, 1), got {v}")
    return tol


def _format_rows(header: str, rows) -> str:
    lines = [header]
    lines += [",".join(f"{v:.10g}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def simulate_cmd(
    iT: float = typer.Option(..., "--iT", help="Bond transition index i_T, in (0, 1)."),
    D: float = typer.Option(..., "--D", help="Diffusion coefficient D (mm^2/h), > 0."),
    tT: float = typer.Option(
        None, "--tT", help="Surface onset time t_T (h), > 0 (--surface dirichlet)."
    ),
    surface: str = typer.Option(
        "dirichlet", "--surface", help="dirichlet (paper's law, needs --tT) | flux (needs --h)"
    ),
    h: float = typer.Option(
        None, "--h", help="Mass-transfer coefficient h (mm/h), > 0 (--surface flux)."
    ),
    k: float = typer.Option(7.0, "--k", help="Bond strength ratio k = f_S/f_L, >= 1."),
    R: float = typer.Option(12.5, "--R", help="Sample radius R (mm), > 0."),
    times: str = typer.Option(None, "--times", help="Output times (h), comma-separated."),
    t_end: float = typer.Option(None, "--t-end", help="End of an even time grid (h)."),
    n_times: int = typer.Option(50, "--n-times", help="Points of the even grid (with --t-end)."),
    n_nodes: int = typer.Option(64, "--n-nodes", help="Radial cells N of the MOL grid."),
    solver: str = typer.Option(
        None, "--solver", help="exact (default) | diffrax (the default under --diffusion "
        "clogging)"),
    diffusion: str = typer.Option(
        "constant", "--diffusion", help="constant (eq. K1) | clogging (pore clogging, eq. "
        "K11: D = D0 (1 - i/i_max)^m, with --i-max and --m; diffrax only)"),
    i_max: float = typer.Option(
        None, "--i-max", help="Index at which the pores would close, > 1 (--diffusion "
        "clogging)."),
    m: float = typer.Option(
        None, "--m", help="Cementation exponent m, >= 0 (--diffusion clogging; 0 is "
        "constant D)."),
    rtol: float = typer.Option(None, "--rtol", help="diffrax relative tolerance (default "
                               "1e-7; --solver diffrax)."),
    atol: float = typer.Option(None, "--atol", help="diffrax absolute tolerance (default "
                               "1e-10; --solver diffrax)."),
    law: str = typer.Option("field", "--law", help="field (exact average) | front (paper)"),
    smoothing: float = typer.Option(
        0.002, "--smoothing", help="Heaviside smoothing width eps (0 = sharp)."
    ),
    out: str = typer.Option(None, "--out", help="Output CSV (stdout when absent)."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing file that cembond did not write."
    ),
    profile_times: str = typer.Option(
        None, "--profile-times", help="Times (h) of radial profiles i_c(r)."
    ),
    profile_out: str = typer.Option(None, "--profile-out", help="CSV for the profiles."),
) -> None:
    """Simulate I_c(t), the strength ratio sigma/sigma_L and the front radius r_T(t).

    Writes columns t_h,I_c,sigma_ratio,r_T_mm (one row per time); with --profile-times and
    --profile-out also t_h,r_mm,i_c. The surface follows the paper's law (--surface
    dirichlet, with --tT) or exchanges with the air (--surface flux, with --h; the onset
    time then follows from the model). --diffusion clogging lets D fall as crystals fill
    the pores (eq. K11, with --i-max and --m; --D is then D0, solved by diffrax).
    """
    if (times is None) == (t_end is None):
        raise UserError("give exactly one of --times or --t-end")
    if times is not None:
        t = parse_times(times, "--times")
    else:
        if not math.isfinite(t_end) or t_end <= 0:
            raise UserError(f"--t-end must be > 0 h, got {t_end}")
        if n_times < 2:
            raise UserError(f"--n-times must be >= 2, got {n_times}")
        check_limit("t_h", t_end, "--t-end")
        check_limit("times", n_times, "--n-times")
        t = [t_end * i / (n_times - 1) for i in range(n_times)]
    from .kinetics import SOLVERS
    from .strength import STRENGTH_LAWS

    solver = check_diffusion(diffusion, solver)
    if solver not in SOLVERS:
        raise UserError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if law not in STRENGTH_LAWS:
        raise UserError(f"--law must be one of {', '.join(STRENGTH_LAWS)}, got {law!r}")
    _check_surface(surface, tT, h)
    law_d = _clogging_law(diffusion, i_max, m)
    tolerances = _tolerances(solver, rtol=rtol, atol=atol)
    if not math.isfinite(smoothing) or smoothing < 0:
        raise UserError(f"--smoothing must be >= 0, got {smoothing}")
    check_n_nodes(n_nodes)
    if (profile_times is None) != (profile_out is None):
        raise UserError("--profile-times and --profile-out go together")
    t_prof = parse_times(profile_times, "--profile-times") if profile_times else None
    if solver == "diffrax":
        t = sorted(t)
    from ._outputs import OutputPlan

    plan = OutputPlan("simulate", overwrite=overwrite)
    out_p = plan.file(out, "--out") if out is not None else None
    prof_p = plan.file(profile_out, "--profile-out") if profile_out is not None else None

    import numpy as np

    from ._params import Params
    from ._simulate import simulate

    params = Params(i_T=iT, D=D, t_T=tT, k=k, R=R)
    opts = dict(n_nodes=n_nodes, solver=solver, law=law, smoothing=smoothing, **tolerances)
    if surface == "flux":
        from .kinetics import FluxSurface

        opts["surface"] = FluxSurface(h=h)
    if law_d is not None:
        opts["diffusion"] = law_d
    sim = simulate(params, np.asarray(t), **opts)
    if not bool(sim.ok):
        raise UserError("the diffrax solve failed (step budget exceeded); try "
                        + ("a smaller --m or a larger --i-max" if law_d is not None
                           else "--solver exact"))
    rows = np.column_stack([sim.t, sim.I_c, sim.sigma_ratio, sim.r_T])
    text = _format_rows("t_h,I_c,sigma_ratio,r_T_mm", rows)

    prof_text = None
    if t_prof is not None:
        ps = simulate(params, np.asarray(sorted(t_prof)), **opts)
        prows = [
            (ti, ri, ui)
            for ti, f in zip(np.asarray(ps.t), np.asarray(ps.field), strict=True)
            for ri, ui in zip(np.asarray(ps.r), f, strict=True)
        ]
        prof_text = _format_rows("t_h,r_mm,i_c", prows)

    # Write only after everything is computed: an error leaves no output file.
    files = {}
    if out_p is None:
        sys.stdout.write(text)
    else:
        files[out_p] = text
    if prof_p is not None:
        files[prof_p] = prof_text
    if files:
        plan.write_files(files)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate_cmd)
