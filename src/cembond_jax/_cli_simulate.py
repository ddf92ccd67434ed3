"""``cembond simulate``: the forward model from the command line (CLI contract of issue 2)."""

from __future__ import annotations

import math
import sys

import typer

from ._errors import UserError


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
        return [a + (b - a) * i / (n - 1) for i in range(n)]
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            v = float(item)
        except ValueError:
            raise UserError(f"{option}: {item!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise UserError(f"{option}: times must be finite and >= 0 h, got {item}")
        out.append(v)
    if not out:
        raise UserError(f"{option}: no times given")
    return out


def _format_rows(header: str, rows) -> str:
    lines = [header]
    lines += [",".join(f"{v:.10g}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def simulate_cmd(
    iT: float = typer.Option(..., "--iT", help="Bond transition index i_T, in (0, 1)."),
    D: float = typer.Option(..., "--D", help="Diffusion coefficient D (mm^2/h), > 0."),
    tT: float = typer.Option(..., "--tT", help="Surface onset time t_T (h), > 0."),
    k: float = typer.Option(7.0, "--k", help="Bond strength ratio k = f_S/f_L, >= 1."),
    R: float = typer.Option(12.5, "--R", help="Sample radius R (mm), > 0."),
    times: str = typer.Option(None, "--times", help="Output times (h), comma-separated."),
    t_end: float = typer.Option(None, "--t-end", help="End of an even time grid (h)."),
    n_times: int = typer.Option(50, "--n-times", help="Points of the even grid (with --t-end)."),
    n_nodes: int = typer.Option(64, "--n-nodes", help="Radial cells N of the MOL grid."),
    solver: str = typer.Option("exact", "--solver", help="exact | diffrax"),
    law: str = typer.Option("field", "--law", help="field (exact average) | front (paper)"),
    smoothing: float = typer.Option(
        0.002, "--smoothing", help="Heaviside smoothing width eps (0 = sharp)."
    ),
    out: str = typer.Option(None, "--out", help="Output CSV (stdout when absent)."),
    profile_times: str = typer.Option(
        None, "--profile-times", help="Times (h) of radial profiles i_c(r)."
    ),
    profile_out: str = typer.Option(None, "--profile-out", help="CSV for the profiles."),
) -> None:
    """Simulate I_c(t), the strength ratio sigma/sigma_L and the front radius r_T(t).

    Writes columns t_h,I_c,sigma_ratio,r_T_mm (one row per time); with --profile-times and
    --profile-out also t_h,r_mm,i_c.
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
        t = [t_end * i / (n_times - 1) for i in range(n_times)]
    from .kinetics import SOLVERS
    from .strength import STRENGTH_LAWS

    if solver not in SOLVERS:
        raise UserError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if law not in STRENGTH_LAWS:
        raise UserError(f"--law must be one of {', '.join(STRENGTH_LAWS)}, got {law!r}")
    if not math.isfinite(smoothing) or smoothing < 0:
        raise UserError(f"--smoothing must be >= 0, got {smoothing}")
    if n_nodes < 2:
        raise UserError(f"--n-nodes must be an integer >= 2, got {n_nodes}")
    if (profile_times is None) != (profile_out is None):
        raise UserError("--profile-times and --profile-out go together")
    t_prof = parse_times(profile_times, "--profile-times") if profile_times else None
    if solver == "diffrax":
        t = sorted(t)

    import numpy as np

    from ._io import atomic_write_text
    from ._params import Params
    from ._simulate import simulate

    params = Params(i_T=iT, D=D, t_T=tT, k=k, R=R)
    opts = dict(n_nodes=n_nodes, solver=solver, law=law, smoothing=smoothing)
    sim = simulate(params, np.asarray(t), **opts)
    if not bool(sim.ok):
        raise UserError("the diffrax solve failed (step budget exceeded); try --solver exact")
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
    if out is None:
        sys.stdout.write(text)
    else:
        atomic_write_text(out, text)
    if prof_text is not None:
        atomic_write_text(profile_out, prof_text)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate_cmd)
