"""Plain-text summaries of what was read (``cembond data check``)."""

from __future__ import annotations

import numpy as np

from ._convert import Conversion
from ._tables import Campaign, IcTable, StrengthTable


def _range(x, fmt="{:.3g}") -> str:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return "–"
    lo, hi = fmt.format(x.min()), fmt.format(x.max())
    return lo if lo == hi else f"{lo}–{hi}"


def _table(head: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)).rstrip()]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join("  " + line for line in lines)


def _series(table) -> list[str]:
    return list(dict.fromkeys(table.series.tolist()))


def summarize_ic(t: IcTable) -> str:
    rows = []
    for s in _series(t):
        m = t.series == s
        rows.append(
            [
                s,
                str(int(m.sum())),
                _range(t.t_h[m], "{:g}"),
                _range(t.I_c[m], "{:.3f}"),
                _range(t.I_c_sd[m], "{:.3f}"),
                str(int(t.n[m].sum())),
            ]
        )
    return f"{t.source}: I_c(t) table, {len(t)} rows, {len(rows)} series\n" + _table(
        ["series", "rows", "t_h", "I_c", "I_c_sd", "samples"], rows
    )


def summarize_strength(t: StrengthTable) -> str:
    unit = "sigma_ratio" if t.unit == "ratio" else "sigma_kPa"
    rows = []
    for s in _series(t):
        m = t.series == s
        rows.append(
            [
                s,
                str(int(m.sum())),
                _range(t.I_c[m], "{:.3f}"),
                _range(t.sigma[m]),
                _range(t.t_h[m], "{:g}"),
                str(int(t.n[m].sum())),
            ]
        )
    return f"{t.source}: strength table ({unit}), {len(t)} rows, {len(rows)} series\n" + _table(
        ["series", "rows", "I_c", unit, "t_h", "samples"], rows
    )


def summarize_conversion(c: Conversion) -> str:
    s_tab = c.samples
    rows = []
    for s in _series(s_tab):
        m = s_tab.series == s
        rows.append(
            [
                s,
                str(int(m.sum())),
                str(len(np.unique(s_tab.t_h[m]))),
                _range(s_tab.t_h[m], "{:g}"),
                _range(s_tab.w_L[m], "{:.4g}"),
                _range(c.water_g[m], "{:.3f}"),
                _range(c.I_c[m], "{:.3f}"),
                _range(c.sigma_kPa[m]),
            ]
        )
    text = (
        f"{s_tab.source}: raw samples, {len(s_tab)} rows, {len(rows)} series "
        f"(NaCl solubility at {_range(c.T_C, '{:g}')} °C)\n"
        + _table(["series", "samples", "times", "t_h", "w_L", "water_g", "I_c", "sigma_kPa"], rows)
    )
    return text + "".join(f"\n  note: {n}" for n in c.notes)


def summarize_campaign(c: Campaign, conversion: Conversion | None = None) -> str:
    md = c.metadata
    out = [f"campaign {md.get('name', c.path)} ({c.path})"]
    if md.get("synthetic"):
        out.append("  SYNTHETIC data (not measurements)")
    fields = [
        ("material", "material"),
        ("grains", None),
        ("R_mm", "R_mm"),
        ("height_mm", "height_mm"),
        ("T_C", "T_C"),
        ("RH", "RH"),
        ("w_L", "w_L"),
    ]
    for label, key in fields:
        if key is None:
            if "d_min_mm" in md or "d_max_mm" in md:
                out.append(f"  grains: {md.get('d_min_mm', '?')}–{md.get('d_max_mm', '?')} mm")
            continue
        if key in md:
            v = md[key]
            v = ", ".join(str(x) for x in v) if isinstance(v, list) else v
            out.append(f"  {label}: {v}")
    if conversion is not None:
        out.append(summarize_conversion(conversion))
    out.append(summarize_ic(c.ic))
    out.append(summarize_strength(c.strength))
    return "\n".join(out)
