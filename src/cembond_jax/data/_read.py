"""Readers and writers of the CSV formats (docs/data.md): numpy and the standard library only.

Readers validate everything before they return (:mod:`._validate`) and raise
:class:`~cembond_jax.data.DataError` (a :class:`~cembond_jax.UserError`) naming file, row,
column and value. Suspicious but legal data gives a :class:`~cembond_jax.DataWarning`.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np

from .._io import atomic_files
from .._limits import limit
from ._tables import IcTable, SampleTable, StrengthTable
from ._validate import (
    IC_SCHEMA,
    SAMPLES_SCHEMA,
    STRENGTH_SCHEMA,
    Problems,
    Schema,
    check_header,
    fail,
    parse_rows,
    warn,
    warn_suspicious,
)

MAX_LINE = 100_000
"""Longest line (characters) of a data file; a longer one is no table of ours."""

DEFAULT_SERIES = "all"
"""Series name of every row of a file without a ``series`` column."""

PathLike = str | os.PathLike


def _display(path: PathLike) -> str:
    return os.fspath(path)


MAX_BYTES = 1 << 30


def check_regular(p: Path, name: str) -> None:
    """Refuse a device, a pipe or a file of over 1 GiB before reading it."""
    if not p.is_file():
        fail(name, "is not a regular file (a device, a pipe or a socket)")
    size = p.stat().st_size
    if size > MAX_BYTES:
        fail(name, f"is {size / 2**30:.1f} GiB: larger than any data table (at most 1 GiB)")


def read_csv_rows(path: PathLike) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """Split a CSV file into (header line number, header names, [(line number, cells)]).

    Lines starting with ``#`` and blank lines are skipped (they still count in the line
    numbers). Cells cannot contain line breaks. Trailing empty header cells (spreadsheet
    exports) are dropped, and so are the matching empty cells of the rows.
    """
    name = _display(path)
    p = Path(path)
    if p.is_dir():
        fail(name, "is a folder, not a CSV file")
    if not p.exists():
        fail(name, "no such file")
    check_regular(p, name)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        fail(name, "not UTF-8 text: export the sheet as CSV (UTF-8, comma-separated)")
    header_line, header, rows = None, None, []
    max_rows = limit("rows")
    for lineno, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if stripped == "" or stripped.startswith("#"):
            continue
        if len(raw) > MAX_LINE:
            fail(name, f"{len(raw)} characters on one line (at most {MAX_LINE}): not a "
                 "data table", row=lineno)
        try:
            cells = next(csv.reader(io.StringIO(raw)))
        except csv.Error as exc:
            fail(name, f"not readable as CSV ({exc})", row=lineno)
        if header is None:
            header_line = lineno
            header = [c.strip() for c in cells]
            if len(header) == 1:
                seps = [s for s in (";", "\t", "|") if s in raw]
                if seps:
                    fail(
                        name,
                        f"no comma in the header but {seps[0]!r} found: the file must be "
                        "comma-separated (wrong delimiter?)",
                        row=lineno,
                        value=seps[0],
                    )
            while header and header[-1] == "":
                header.pop()
            continue
        while len(cells) > len(header) and cells[-1].strip() == "":
            cells.pop()
        rows.append((lineno, cells))
        if len(rows) > max_rows:
            fail(name, f"more than {max_rows:g} data rows: over the limit of rows of one CSV "
                 "file; lift it knowingly with `cembond --limit rows=N …`", row=lineno)
    if header is None:
        fail(name, "empty file (no header row)")
    if not rows:
        fail(name, f"no data rows after the header (row {header_line})", row=header_line)
    return header_line, header, rows


def _read(path: PathLike, schema: Schema):
    """Header and cell checks for one file; returns per-column values and line numbers."""
    name = _display(path)
    header_line, header, rows = read_csv_rows(path)
    problems = Problems(name)
    check_header(schema, header, header_line, problems)
    problems.raise_if_any()
    for lineno, cells in rows:
        if len(cells) != len(header):
            seps = [s for s in (";", "\t") if any(s in c for c in cells)]
            hint = f" ({seps[0]!r} found: wrong delimiter?)" if seps else ""
            problems.add(
                lineno,
                None,
                f"{len(cells)} cells, but the header (row {header_line}) "
                f"has {len(header)} columns{hint}",
            )
    problems.raise_if_any()
    values = parse_rows(schema, header, rows, problems)
    problems.raise_if_any()
    lines = np.array([r[0] for r in rows], dtype=np.int64)
    warn_repeats(name, rows, values.get("series"))
    return name, values, lines, problems


def warn_repeats(name: str, rows, series) -> None:
    """Warn of rows repeated cell for cell, and of series names that differ only in case."""
    first: dict[tuple, int] = {}
    dup = []
    for line, cells in rows:
        key = tuple(c.strip() for c in cells)
        if key in first:
            dup.append((line, first[key]))
        else:
            first[key] = line
    if dup:
        pairs = ", ".join(f"{a} (= row {b})" for a, b in dup[:3])
        more = f" and {len(dup) - 3} more" if len(dup) > 3 else ""
        verb = "repeat earlier rows" if len(dup) > 1 else "repeats an earlier row"
        warn(f"{name}: row{'s' if len(dup) > 1 else ''} {pairs}{more} {verb} exactly: "
             "entered twice? Each row counts as a measurement")
    if series:
        by_fold: dict[str, set] = {}
        for s in series:
            if s is not None:
                by_fold.setdefault(s.casefold(), set()).add(s)
        for names in by_fold.values():
            if len(names) > 1:
                warn(f"{name}: series {', '.join(repr(x) for x in sorted(names))} differ only "
                     "in case: they are treated as different series")


def _floats(values, key, n):
    return np.asarray(values[key], dtype=float) if key in values else np.full(n, np.nan)


def _ints(values, key, n):
    return np.asarray(values[key], dtype=np.int64) if key in values else np.ones(n, np.int64)


def _series(values, n):
    if "series" in values:
        return np.asarray(values["series"], dtype=str)
    return np.full(n, DEFAULT_SERIES)


def read_ic(path: PathLike) -> IcTable:
    """Read and validate an ``ic_time.csv`` table of ``I_c(t)`` (docs/data.md §1).

    Columns: ``t_h``, ``I_c``; optional ``I_c_sd``, ``n``, ``series``. Empty optional cells
    mean unknown (sd NaN, n 1).

    Raises:
        DataError: naming file, row, column and value of the first problems.

    Warns:
        DataWarning: a series with a single time, ``I_c`` falling with time, an sd of 0.
    """
    name, v, lines, _ = _read(path, IC_SCHEMA)
    n = len(lines)
    table = IcTable(
        t_h=_floats(v, "t_h", n),
        I_c=_floats(v, "I_c", n),
        I_c_sd=_floats(v, "I_c_sd", n),
        n=_ints(v, "n", n),
        series=_series(v, n),
        source=name,
    )
    check_ic(table, lines)
    return table


def check_ic(table: IcTable, lines, sd_name: str = "column I_c_sd") -> None:
    """Warnings for a valid ``I_c(t)`` table (see :func:`read_ic`); ``lines`` number its rows
    in messages."""
    warn_suspicious(
        table.source,
        "drying",
        x=table.t_h,
        y=table.I_c,
        sd=table.I_c_sd,
        series=table.series,
        lines=lines,
        x_name="t_h",
        y_name="I_c",
        sd_name=sd_name,
    )


def read_strength(path: PathLike) -> StrengthTable:
    """Read and validate a ``strength.csv`` table of ``σ^Y(I_c)`` (docs/data.md §2).

    Columns: ``I_c`` and one of ``sigma_ratio`` (σ^Y/σ^Y_L) or ``sigma_kPa``; optional
    ``sigma_sd`` (in the unit of the sigma column), ``t_h``, ``n``, ``series``.

    Raises:
        DataError: naming file, row, column and value of the first problems.

    Warns:
        DataWarning: a series with a single I_c value, strength falling with I_c, an sd of 0.
    """
    name, v, lines, _ = _read(path, STRENGTH_SCHEMA)
    n = len(lines)
    key = "sigma_ratio" if "sigma_ratio" in v else "sigma_kPa"
    table = StrengthTable(
        I_c=_floats(v, "I_c", n),
        sigma=_floats(v, key, n),
        unit="ratio" if key == "sigma_ratio" else "kPa",
        sigma_sd=_floats(v, "sigma_sd", n),
        t_h=_floats(v, "t_h", n),
        n=_ints(v, "n", n),
        series=_series(v, n),
        source=name,
    )
    check_strength(table, lines)
    return table


def check_strength(table: StrengthTable, lines, sd_name: str = "column sigma_sd") -> None:
    """Warnings for a valid strength table (see :func:`read_strength`); ``lines`` number its
    rows in messages."""
    warn_suspicious(
        table.source,
        "strength",
        x=table.I_c,
        y=table.sigma,
        sd=table.sigma_sd,
        series=table.series,
        lines=lines,
        x_name="I_c",
        y_name="strength",
        sd_name=sd_name,
    )


def read_samples(path: PathLike) -> SampleTable:
    """Read and validate a ``samples.csv`` file of raw records (docs/data.md §3).

    Checks cells, ranges and duplicate ``sample_id``; the mass balance (final mass below
    initial mass, evaporated water below the initial water) is checked by
    :func:`convert_samples`, which needs the solubility.
    """
    name, v, lines, problems = _read(path, SAMPLES_SCHEMA)
    n = len(lines)
    first: dict[str, int] = {}
    for sid, line in zip(v["sample_id"], lines.tolist(), strict=True):
        if sid in first:
            problems.add(
                line, "sample_id", f"duplicate id {sid!r} (first at row {first[sid]})", sid
            )
        else:
            first[sid] = line
    problems.raise_if_any()
    w_L = _floats(v, "w_L", n) if "w_L" in v else _floats(v, "w_L_pct", n) / 100.0
    return SampleTable(
        sample_id=np.asarray(v["sample_id"], dtype=str),
        series=np.asarray(v["series"], str),
        t_h=_floats(v, "t_h", n),
        m_grains_g=_floats(v, "m_grains_g", n),
        w_L=w_L,
        m_initial_g=_floats(v, "m_initial_g", n),
        m_final_g=_floats(v, "m_final_g", n),
        F_N=_floats(v, "F_N", n),
        diameter_mm=_floats(v, "diameter_mm", n),
        T_C=_floats(v, "T_C", n),
        line=lines,
        source=name,
    )


def sniff_kind(path: PathLike) -> str:
    """Which format a CSV file is in, from its header: ``samples``, ``strength`` or
    ``ic_time``."""
    name = _display(path)
    header_line, header, _ = read_csv_rows(path)
    cols = set(header)
    if cols & {"sample_id", "F_N", "m_initial_g", "m_final_g", "m_grains_g"}:
        return "samples"
    if any(c.startswith("sigma") for c in cols):
        return "strength"
    if "t_h" in cols or "I_c" in cols:
        return "ic_time"
    # The header is not echoed: a file with none of our columns may be anything at all.
    fail(
        name,
        f"cannot tell the format from the header ({len(header)} columns, none of them "
        "known): expected the columns of ic_time.csv, strength.csv "
        "or samples.csv (docs/data.md)",
        row=header_line,
    )


# ---------------------------------------------------------------------------- writers


def _fmt(x) -> str:
    """Fixed float formatting (6 significant digits; NaN as an empty cell): the same bytes
    on every run."""
    x = float(x)
    return "" if math.isnan(x) else format(x, ".6g")


def _render(header_lines, columns, rows) -> str:
    buf = io.StringIO()
    for line in header_lines:
        buf.write(f"# {line}".rstrip() + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    w.writerows(rows)
    return buf.getvalue()


def _write(path: PathLike, header_lines, columns: list[str], rows) -> None:
    write_texts({path: _render(header_lines, columns, rows)})


def write_texts(texts: dict) -> None:
    """Write several files so that either all of them are replaced or none (each through a
    temporary file; the renames happen only once every file is written)."""
    with atomic_files(list(texts)) as tmps:
        for path, text in texts.items():
            tmps[Path(path)].write_bytes(text.encode("utf-8"))


def ic_rows(table: IcTable):
    return [
        [_fmt(t), _fmt(i), _fmt(sd), str(int(n)), s]
        for t, i, sd, n, s in zip(
            table.t_h, table.I_c, table.I_c_sd, table.n, table.series, strict=True
        )
    ]


def render_ic(table: IcTable, header=()) -> str:
    """The text of an ``ic_time.csv`` for ``table``."""
    return _render(header, ["t_h", "I_c", "I_c_sd", "n", "series"], ic_rows(table))


def write_ic(table: IcTable, path: PathLike, *, header: tuple[str, ...] | list[str] = ()) -> None:
    """Write an ``ic_time.csv`` (atomically), with ``header`` as ``#`` comment lines."""
    write_texts({path: render_ic(table, header)})


def write_strength(
    table: StrengthTable, path: PathLike, *, header: tuple[str, ...] | list[str] = ()
) -> None:
    """Write a ``strength.csv`` (atomically), with ``header`` as ``#`` comment lines."""
    write_texts({path: render_strength(table, header)})


def render_strength(table: StrengthTable, header=()) -> str:
    """The text of a ``strength.csv`` for ``table``."""
    sigma = "sigma_ratio" if table.unit == "ratio" else "sigma_kPa"
    rows = [
        [_fmt(i), _fmt(s), _fmt(sd), _fmt(t), str(int(n)), ser]
        for i, s, sd, t, n, ser in zip(
            table.I_c, table.sigma, table.sigma_sd, table.t_h, table.n, table.series, strict=True
        )
    ]
    return _render(header, ["I_c", sigma, "sigma_sd", "t_h", "n", "series"], rows)


SAMPLE_COLUMNS = (
    "sample_id",
    "series",
    "t_h",
    "m_grains_g",
    "w_L",
    "m_initial_g",
    "m_final_g",
    "F_N",
    "diameter_mm",
    "T_C",
)


def resolution_decimals(resolution: float) -> int:
    """Decimals that show every multiple of ``resolution`` exactly: those of its shortest
    decimal form (0.01 → 2, 0.005 → 3, 0.25 → 2, 2.0 → 0)."""
    from decimal import Decimal

    return max(0, -int(Decimal(repr(float(resolution))).normalize().as_tuple().exponent))


def write_samples(
    table: SampleTable,
    path: PathLike,
    *,
    header: tuple[str, ...] | list[str] = (),
    decimals: dict[str, int] | None = None,
    mass_resolution_g: float | None = None,
) -> None:
    """Write a ``samples.csv`` (atomically). ``mass_resolution_g`` writes the three mass
    columns with the decimals that show the balance's resolution (:func:`resolution_decimals`:
    0.01 g → 2);
    ``decimals`` fixes the decimals of any column (e.g. ``{"F_N": 2}``; it wins over
    ``mass_resolution_g``); the others get 6 significant digits. The ``T_C`` column is
    written only when the table has temperatures."""
    masses = ("m_grains_g", "m_initial_g", "m_final_g")
    decimals = {**({c: resolution_decimals(mass_resolution_g) for c in masses}
                   if mass_resolution_g is not None else {}), **(decimals or {})}
    cols = [c for c in SAMPLE_COLUMNS if c != "T_C" or np.isfinite(table.T_C).any()]

    def cell(col, x):
        if col in ("sample_id", "series"):
            return str(x)
        return f"{float(x):.{decimals[col]}f}" if col in decimals else _fmt(x)

    rows = [[cell(c, getattr(table, c)[j]) for c in cols] for j in range(len(table))]
    _write(path, header, cols, rows)
