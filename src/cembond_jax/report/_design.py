"""design.html: the page of a ``cembond design`` output, from its JSON and figure."""

from __future__ import annotations

import datetime
import json
import math
from pathlib import Path

from .._errors import UserError
from ._render import NOT_RECORDED, _environment

_LABELS = {"T_C": ("T", "temperature (°C)"), "RH": ("RH", "relative humidity"),
           "R_mm": ("R", "sample radius (mm)"), "flow": ("flow", "air flow (relative)"),
           "time_h": ("time", "drying time (h)")}


def _fmt(x) -> str:
    if x is None:
        return NOT_RECORDED
    if isinstance(x, list):
        return ", ".join(_fmt(v) for v in x)
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def design_context(d: dict, *, json_name: str, figure: str | None) -> dict:
    """Template variables for ``design.html`` from the dict of ``design.json``."""
    s = d.get("settings", {})
    vary, bounds = s.get("vary", []), s.get("bounds", {})
    rows = []
    for key, value in d["design"].items():
        short, label = _LABELS.get(key, (key, key))
        if key == "time_h" and s.get("objective") == "min-time":
            label = "time horizon (h)"  # the objective itself is the drying time
        rows.append({"name": label, "value": _fmt(value), "varied": "yes" if short in vary
                     else "fixed", "bounds": _fmt(bounds.get(short)) if short in vary else ""})
    draws = int(s.get("draws") or 0)
    rep, ref = d["report"], d["reference"]
    return {
        "title": f"cembond design: {s.get('objective', 'design')}",
        "generated": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "synthetic": bool(s.get("posterior_synthetic")),
        "json_name": json_name,
        "design_rows": rows,
        "in_bounds": bool(d.get("in_bounds", True)),
        "bounds_text": ("every variable inside its bounds" if d.get("in_bounds", True)
                        else "a variable sits outside its bounds"),
        "objective": s.get("objective", NOT_RECORDED),
        "report": rep,
        "objective_rows": [
            {"label": "optimum", "value": _fmt(rep.get("value")),
             "band": [_fmt(v) for v in rep.get("band", [None] * 3)]},
            {"label": "reference conditions", "value": _fmt(ref.get("value")),
             "band": [_fmt(v) for v in ref.get("band", [None] * 3)]},
        ],
        "draws": draws or NOT_RECORDED,
        "step": f"{1 / draws:.3g}" if draws else NOT_RECORDED,
        "constraints": [{"name": c["name"], "value": _fmt(c.get("value")),
                         "mc_se": _fmt(c.get("mc_se")),
                         "holds": bool(c.get("holds"))} for c in rep.get("constraints", [])],
        "outside": [{"variable": o["variable"], "value": _fmt(o["value"]),
                     "range": f"{o['calibrated'][0]:g}-{o['calibrated'][1]:g}",
                     "unit": o.get("unit", "")} for o in d.get("outside_calibrated", [])],
        "calibrated_map": bool(s.get("mapping", {}).get("calibrated")),
        "map_equations": map_equations(s.get("surface", "dirichlet")),
        "figure": figure,
        "not_recorded": NOT_RECORDED,
        "iterations": d.get("iterations", NOT_RECORDED),
        "converged": bool(d.get("converged")),
        "elapsed": _fmt(d.get("elapsed_s")),
        "settings": [(k, _fmt(v) if not isinstance(v, dict) else json.dumps(v))
                     for k, v in s.items()],
    }


def map_equations(surface: str) -> str:
    """The equations of the assumed drying map of a surface law (docs/design.md): β by
    D6 and D by D7 for the paper's law; h by D9 and D by D7 for the flux law."""
    return "D7, D9" if surface == "flux" else "D6-D7"


def render_design(d: dict, *, json_name: str, figure_png: bytes | Path | None) -> str:
    """The HTML of ``design.html`` (self-contained: the figure is embedded)."""
    fig = None
    if figure_png is not None:
        import base64

        raw = figure_png.read_bytes() if isinstance(figure_png, Path) else figure_png
        fig = "data:image/png;base64," + base64.b64encode(raw).decode("ascii")
    return _environment().get_template("design.html.j2").render(
        **design_context(d, json_name=json_name, figure=fig))


def read_design(path) -> dict:
    """The dict of a ``design.json``; a one-line UserError when it is not one."""
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        raise UserError(f"{p}: not a readable design.json") from None
    if not isinstance(d, dict) or not {"design", "report", "reference"} <= set(d):
        raise UserError(f"{p}: not the output of `cembond design`")
    return d

