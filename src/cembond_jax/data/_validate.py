"""Column schemas, cell parsing and checks for the CSV formats (docs/data.md).

Every problem is reported as ``<file>: row <r>, column <c>: <what> <value>``. Rows are the
line numbers of the file as a text editor or a spreadsheet shows them: the first line is
row 1, and comment lines, blank lines and the header count.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import warnings

import numpy as np

from .._errors import DataWarning, UserError

MAX_LISTED = 3  # problems spelled out in one message; the rest are counted


class DataError(UserError):
    """A bad data file. The message names file, row, column and value; so do the attributes
    (of the first problem found, rows counted as in docs/data.md)."""

    def __init__(self, message: str, *, file=None, row=None, column=None, value=None):
        super().__init__(message)
        self.file, self.row, self.column, self.value = file, row, column, value


@dataclasses.dataclass(frozen=True)
class Column:
    """One column of a format: its type, whether it is required, and its legal range."""

    name: str
    kind: str = "float"  # "float", "int" or "str"
    required: bool = True
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    what: str = ""  # what the value is, for messages ("a time", "a mass")


@dataclasses.dataclass(frozen=True)
class Schema:
    """A file format: its columns, and the alternatives of which exactly one must be present
    (``sigma_ratio`` / ``sigma_kPa``)."""

    kind: str
    columns: tuple[Column, ...]
    one_of: tuple[tuple[str, ...], ...] = ()

    def column(self, name: str) -> Column:
        return next(c for c in self.columns if c.name == name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)


def in_range(lo=None, hi=None, lo_open=True, hi_open=False):
    """A check that a TOML value is a finite number (not a bool) in the given range."""

    def ok(v):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        if lo is not None and (v <= lo if lo_open else v < lo):
            return False
        return not (hi is not None and (v >= hi if hi_open else v > hi))

    return ok


CAMPAIGN_CHECKS = {
    "R_mm": (in_range(0.0, 1.0e4), "a radius in (0, 10000] mm"),
    "height_mm": (in_range(0.0, 1.0e4), "a height in (0, 10000] mm"),
    "T_C": (in_range(0.0, 100.0, lo_open=False), "a temperature in [0, 100] °C"),
    "RH": (in_range(0.0, 1.0, lo_open=False), "a fraction in [0, 1] (0.43 for 43 %)"),
    "flow": (in_range(0.0, 100.0), "an air-flow factor in (0, 100] (1: the reference flow)"),
    "d_min_mm": (in_range(0.0, 100.0), "a grain size in (0, 100] mm"),
    "d_max_mm": (in_range(0.0, 100.0), "a grain size in (0, 100] mm"),
    "z": (in_range(1.0, 14.0, lo_open=False), "a coordination number in [1, 14]"),
    "phi": (in_range(0.0, 1.0, hi_open=True), "a solid fraction in (0, 1)"),
    "friction_deg": (in_range(0.0, 90.0, lo_open=False, hi_open=True),
                     "an angle in [0, 90) degrees"),
    "gamma": (in_range(0.0, 1.0), "a surface tension in (0, 1] N/m (0.082 for brine)"),
    "theta_deg": (in_range(0.0, 90.0, lo_open=False), "a contact angle in [0, 90] degrees"),
}
"""Physical ranges of the campaign quantities, ``key: (check, what it must be)``: shared by
``campaign.toml`` and the ``[campaign]`` section of a calibration config."""


MAX_TIME_H = 1.0e4  # over a year of drying
MAX_KPA = 1.0e6  # 1 GPa: far above any salt-cemented granular sample


def _time(required=True):
    return Column("t_h", required=required, lo=0.0, hi=MAX_TIME_H, what="a time")


def _positive(name, what, required=True, hi=None):
    return Column(name, required=required, lo=0.0, lo_open=True, hi=hi, what=what)


_COUNT = Column("n", "int", required=False, lo=1.0, hi=1.0e6, what="a replicate count")
_SERIES = Column("series", "str", required=False)
_INDEX = Column("I_c", lo=0.0, hi=1.0, what="a crystallization index")

IC_SCHEMA = Schema(
    "ic_time",
    (
        _time(),
        _INDEX,
        Column("I_c_sd", required=False, lo=0.0, hi=1.0, what="a standard deviation"),
        _COUNT,
        _SERIES,
    ),
)

STRENGTH_SCHEMA = Schema(
    "strength",
    (
        _INDEX,
        _positive("sigma_ratio", "a strength ratio", required=False, hi=1.0e4),
        _positive("sigma_kPa", "a strength", required=False, hi=MAX_KPA),
        Column("sigma_sd", required=False, lo=0.0, hi=MAX_KPA, what="a standard deviation"),
        _time(required=False),
        _COUNT,
        _SERIES,
    ),
    one_of=(("sigma_ratio", "sigma_kPa"),),
)

SAMPLES_SCHEMA = Schema(
    "samples",
    (
        Column("sample_id", "str"),
        Column("series", "str"),
        _time(),
        _positive("m_grains_g", "a mass", hi=1.0e5),
        Column(
            "w_L",
            required=False,
            lo=0.0,
            lo_open=True,
            hi=1.0,
            hi_open=True,
            what="a liquid content (mass fraction: 0.05 for 5 %)",
        ),
        Column(
            "w_L_pct",
            required=False,
            lo=0.0,
            lo_open=True,
            hi=100.0,
            hi_open=True,
            what="a liquid content in %",
        ),
        _positive("m_initial_g", "a mass", hi=1.0e5),
        _positive("m_final_g", "a mass", hi=1.0e5),
        _positive("F_N", "a failure load", hi=1.0e6),
        _positive("diameter_mm", "a diameter", hi=1.0e4),
        Column(
            "T_C",
            required=False,
            lo=0.0,
            hi=100.0,
            what="a temperature in the range of the solubility fit",
        ),
    ),
    one_of=(("w_L", "w_L_pct"),),
)

# Quantities whose unit is part of the column name: a known base with another suffix is an
# unknown unit (sigma_MPa, t_min), not merely an unknown column.
UNIT_BASES = {
    "t": ("t_h",),
    "sigma": ("sigma_kPa", "sigma_ratio"),
    "F": ("F_N",),
    "diameter": ("diameter_mm",),
    "d": ("diameter_mm",),
    "m_grains": ("m_grains_g",),
    "m_initial": ("m_initial_g",),
    "m_final": ("m_final_g",),
    "T": ("T_C",),
    "w_L": ("w_L", "w_L_pct"),
}

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_NONFINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)


def short(text: str, width: int = 40) -> str:
    """``text`` cut to ``width`` characters (a number written with thousands of digits)."""
    return text if len(text) <= width else text[:width] + f"… ({len(text)} chars)"


def shown(text: str, width: int = 40) -> str:
    """``repr(text)``, cut to ``width`` characters: a message stays one readable line."""
    return repr(text) if len(text) <= width else repr(text[:width]) + f"… ({len(text)} chars)"


def fmt_rows(rows) -> str:
    rows = list(rows)
    shown = ", ".join(str(r) for r in rows[:6])
    more = f" and {len(rows) - 6} more" if len(rows) > 6 else ""
    return f"row{'s' if len(rows) > 1 else ''} {shown}{more}"


class Problems:
    """Collects the problems of one file, then raises them as one :class:`DataError`."""

    def __init__(self, file: str):
        self.file = file
        self.items: list[tuple[int | None, str | None, str, str | None]] = []

    def add(self, row: int | None, column: str | None, msg: str, value=None) -> None:
        self.items.append((row, column, msg, value))

    def __bool__(self) -> bool:
        return bool(self.items)

    def raise_if_any(self) -> None:
        if not self.items:
            return
        parts = []
        for row, column, msg, _ in self.items[:MAX_LISTED]:
            where = []
            if row is not None:
                where.append(f"row {row}")
            if column is not None:
                where.append(f"column {column}")
            parts.append(f"{', '.join(where)}: {msg}" if where else msg)
        more = len(self.items) - MAX_LISTED
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more > 0 else ""
        row, column, _, value = self.items[0]
        raise DataError(
            f"{self.file}: " + "; ".join(parts) + tail,
            file=self.file,
            row=row,
            column=column,
            value=value,
        )


def fail(file: str, msg: str, *, row=None, column=None, value=None):
    """Raise one problem at once."""
    p = Problems(file)
    p.add(row, column, msg, value)
    p.raise_if_any()


def _bound_text(col: Column, above: bool = False) -> str:
    if col.lo is not None and col.hi is not None and col.hi <= 100.0:
        left, right = "(" if col.lo_open else "[", ")" if col.hi_open else "]"
        return f"outside {left}{col.lo:g}, {col.hi:g}{right}"
    if above:  # a physical ceiling far above any measurement (a unit or typing error)
        return f"must be {'<' if col.hi_open else '<='} {col.hi:g}"
    if col.lo == 0.0 and not col.lo_open:
        return "is negative"
    return f"must be {'>' if col.lo_open else '>='} {col.lo:g}"


def parse_cell(text: str, col: Column, row: int, problems: Problems):
    """Parse one cell; on a problem, record it and return None. Empty optional → NaN/1/""."""
    t = text.strip()
    if t == "":
        if col.required or col.kind == "str":
            problems.add(row, col.name, "empty cell", "")
            return None
        return 1 if col.kind == "int" else math.nan
    if col.kind == "str":
        return t
    if _NONFINITE.fullmatch(t):
        problems.add(row, col.name, f"value {short(t)} is not finite", t)
        return None
    if not _NUMBER.fullmatch(t):
        hint = " (decimal comma? use a point)" if re.fullmatch(r"[+-]?\d+,\d+", t) else ""
        problems.add(row, col.name, f"{shown(t)} is not a number{hint}", t)
        return None
    v = float(t)
    if not math.isfinite(v):  # overflow, e.g. 1e999
        problems.add(row, col.name, f"value {short(t)} is not finite", t)
        return None
    if col.kind == "int" and v != int(v):
        problems.add(row, col.name, f"value {short(t)} is not a whole number", t)
        return None
    below = col.lo is not None and (v <= col.lo if col.lo_open else v < col.lo)
    above = col.hi is not None and (v >= col.hi if col.hi_open else v > col.hi)
    if below or above:
        what = f" ({col.what})" if col.what else ""
        problems.add(row, col.name, f"value {short(t)} {_bound_text(col, above)}{what}", t)
        return None
    return int(v) if col.kind == "int" else v


def check_header(schema: Schema, header: list[str], header_row: int, problems: Problems):
    """Unknown, duplicated, missing and unknown-unit columns."""
    known = set(schema.names)
    bases = {b for b in UNIT_BASES if any(n in known for n in UNIT_BASES[b])}
    if not any(h in known or h.rpartition("_")[0] in bases for h in header):
        # nothing of ours in it: say so without echoing the file's content
        problems.add(header_row, None, f"none of the {len(header)} header cells is a column of "
                     f"a {schema.kind} file (known: {', '.join(schema.names)}; docs/data.md)")
        return
    seen: set[str] = set()
    stands_in: set[str] = set()  # known columns that a column with a wrong unit stands for
    for name in header:
        if name == "":
            problems.add(header_row, None, "empty column name in the header")
            continue
        if name in seen:
            problems.add(header_row, name, "column appears twice in the header", name)
        seen.add(name)
        if name in known:
            continue
        base, _, unit = name.rpartition("_")
        if base in UNIT_BASES and unit != "sd" and any(n in known for n in UNIT_BASES[base]):
            use = [n for n in UNIT_BASES[base] if n in known]
            problems.add(header_row, name, f"unknown unit {unit!r} (use {' or '.join(use)})", name)
            stands_in.update(use)
            continue
        close = difflib.get_close_matches(name, schema.names, n=1, cutoff=0.7)
        close += [n for n in schema.names if n.lower() == name.lower()]
        hint = f"; did you mean {close[-1]}?" if close else ""
        problems.add(
            header_row,
            name,
            f"unknown column for a {schema.kind} file (known: {', '.join(schema.names)}){hint}",
            name,
        )
    for col in schema.columns:
        if col.required and col.name not in seen and col.name not in stands_in:
            problems.add(header_row, col.name, "missing column", None)
    for group in schema.one_of:
        present = [h for h in dict.fromkeys(header) if h in group]  # in header order
        if not present and not stands_in & set(group):
            problems.add(header_row, None, f"missing column: give one of {', '.join(group)}")
        elif len(present) > 1:
            problems.add(
                header_row, present[1], f"give only one of {', '.join(group)}, not both", present[1]
            )


def parse_rows(schema: Schema, header, rows, problems: Problems) -> dict[str, list]:
    """Parse all data rows into per-column lists (only for the columns in ``header``)."""
    cols = [schema.column(h) for h in header]
    out: dict[str, list] = {h: [] for h in header}
    for line, cells in rows:
        for col, cell in zip(cols, cells, strict=True):
            out[col.name].append(parse_cell(cell, col, line, problems))
    return out


def warn(msg: str) -> None:
    warnings.warn(msg, DataWarning, stacklevel=3)


def _spearman(x, y) -> float:
    """Rank correlation (ties broken by order; enough for a warning)."""
    rx = np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(float)
    ry = np.argsort(np.argsort(y, kind="stable"), kind="stable").astype(float)
    rx -= rx.mean()
    ry -= ry.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry) / den if den > 0 else 0.0


def warn_suspicious(file: str, kind: str, *, x, y, sd, series, lines, x_name, y_name, sd_name):
    """Legal but suspicious data: a single point, ``y`` falling as ``x`` rises, sds of 0."""
    for s in dict.fromkeys(series.tolist()):
        m = series == s
        label = f"series {s!r}" if s != "all" else "the data"
        xs, ys = x[m], y[m]
        distinct = np.unique(xs[np.isfinite(xs)])
        if len(distinct) == 1:
            warn(
                f"{file}: {label} has a single {x_name} value ({distinct[0]:g}, "
                f"{fmt_rows(lines[m])}): a curve cannot be fitted to one point"
            )
        elif len(distinct) >= 4:
            rho = _spearman(xs, ys)
            if rho < -0.5:
                warn(
                    f"{file}: {label}: {y_name} falls as {x_name} rises (rank correlation "
                    f"{rho:.2f} over {int(m.sum())} rows); {kind} data should rise"
                )
    zero = np.flatnonzero(sd == 0.0)
    if zero.size:
        use = ("replicates that rounded alike? cembond calibrate takes it as below the "
               "balance resolution, eq. L5" if "I_c" in sd_name else
               "cembond calibrate does not use this column")
        warn(
            f"{file}: {fmt_rows(lines[zero])}, {sd_name}: sd of 0 ({use}; a fit that took it "
            "as a known standard error would give these rows infinite weight)"
        )
