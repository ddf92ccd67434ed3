"""A measurement campaign: a folder with a ``campaign.toml`` naming its files and metadata
(docs/data.md §4), and the bundled synthetic reference campaign."""

from __future__ import annotations

import os
import sys
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

from .._outputs import inside
from ._convert import Conversion, convert_samples
from ._read import check_regular, read_csv_rows, read_ic, read_samples, read_strength
from ._tables import Campaign
from ._validate import CAMPAIGN_CHECKS, DataError, fail, in_range, warn

CAMPAIGN_FILE = "campaign.toml"
FILE_KINDS = ("samples", "ic_time", "strength")


def _str(v):
    return isinstance(v, str)


_num = in_range


def _fraction(v):
    return _num(0.0, 1.0, lo_open=True, hi_open=True)(v)


def _str_or_list(v):
    return _str(v) or (isinstance(v, list) and v and all(_str(x) for x in v))


def _fraction_or_list(v):
    return _fraction(v) or (isinstance(v, list) and v and all(_fraction(x) for x in v))


# key: (check, what it must be)
TOP_KEYS = {
    "name": (_str, "a string"),
    "description": (_str, "a string"),
    "synthetic": (lambda v: isinstance(v, bool), "true or false"),
    "material": (_str_or_list, "a string or a list of strings"),
    "d_min_mm": CAMPAIGN_CHECKS["d_min_mm"],
    "d_max_mm": CAMPAIGN_CHECKS["d_max_mm"],
    "R_mm": CAMPAIGN_CHECKS["R_mm"],
    "height_mm": CAMPAIGN_CHECKS["height_mm"],
    "T_C": CAMPAIGN_CHECKS["T_C"],
    "RH": CAMPAIGN_CHECKS["RH"],
    "RH_pct": (_num(0.0, 100.0, lo_open=False), "a percentage in [0, 100]"),
    "flow": CAMPAIGN_CHECKS["flow"],
    "w_L": (_fraction_or_list, "a fraction in (0, 1) or a list of them (0.05 for 5 %)"),
    "mass_resolution_g": (_num(0.0), "a number > 0 (g)"),
    "load_resolution_N": (_num(0.0), "a number > 0 (N)"),
    "sigma_L_kPa": (_num(0.0), "a number > 0 (kPa)"),
    "files": (lambda v: isinstance(v, dict), "a table"),
    "series": (lambda v: isinstance(v, dict), "a table of tables"),
    "generator": (lambda v: isinstance(v, dict), "a table"),
}
SERIES_KEYS = {
    "material": (_str, "a string"),
    "w_L": (_fraction, "a fraction in (0, 1)"),
    "description": (_str, "a string"),
    "d_min_mm": CAMPAIGN_CHECKS["d_min_mm"],
    "d_max_mm": CAMPAIGN_CHECKS["d_max_mm"],
    **{k: TOP_KEYS[k] for k in ("T_C", "RH", "RH_pct", "flow", "R_mm", "height_mm")},
}
CONDITION_KEYS = ("T_C", "RH", "flow", "R_mm", "height_mm", "w_L", "material")
"""The drying conditions each series records (docs/data.md §4): ``[series.X]`` values,
else the campaign-level ones."""
CONDITION_DEFAULTS = {"T_C": 20.0, "RH": 0.43, "flow": 1.0, "R_mm": 12.5, "height_mm": 17.0}
"""Where neither the series nor the campaign gives a value: the reference conditions of
the drying map (``physics.DryingMap``) and the paper's cylinder; ``w_L`` and ``material``
have none (``None``)."""


def _rh_fraction(name: str, table: dict, where: str) -> None:
    """``RH_pct`` → ``RH`` (a fraction) in place; both given is an error."""
    if "RH" in table and "RH_pct" in table:
        _tfail(name, f"{where}give RH (a fraction) or RH_pct, not both", column="RH_pct")
    if "RH_pct" in table:
        table["RH"] = table.pop("RH_pct") / 100.0


def series_conditions(meta: dict, names=None) -> dict[str, dict]:
    """The drying conditions of every series: ``{series: {key: value}}`` for the keys of
    :data:`CONDITION_KEYS`, each from ``[series.X]``, else the campaign level (a scalar
    ``w_L`` or ``material``, or a one-element list), else :data:`CONDITION_DEFAULTS`.

    Args:
        meta: a campaign's metadata (:func:`read_metadata`).
        names: the series to resolve (default: those declared in ``[series.*]``); a
            series not declared takes the campaign-level values.
    """
    declared = meta.get("series", {}) or {}
    names = list(declared) if names is None else [str(n) for n in names]
    top = {}
    for k in CONDITION_KEYS:
        v = meta.get(k, CONDITION_DEFAULTS.get(k))
        if isinstance(v, list):
            v = v[0] if len(v) == 1 else None
        top[k] = v
    return {s: {k: (declared.get(s) or {}).get(k, top[k]) for k in CONDITION_KEYS}
            for s in names}


def _tfail(name: str, msg: str, *, column=None, value=None):
    """A campaign.toml problem: ``<file>: <msg>``, the key in ``.column``."""
    raise DataError(f"{name}: {msg}", file=name, column=column, value=value)


def _check_keys(name: str, table: dict, spec: dict, where: str) -> None:
    for key, value in table.items():
        if key not in spec:
            _tfail(name, f"{where}unknown key {key!r} (known: {', '.join(spec)})", column=key)
        ok, what = spec[key]
        if not ok(value):
            _tfail(name, f"{where}key {key} must be {what}, got {value!r}", column=key, value=value)


def _find_toml(path: Path) -> Path:
    if path.is_dir():
        toml = path / CAMPAIGN_FILE
        if not toml.is_file():
            _tfail(os.fspath(path), f"a campaign folder needs a {CAMPAIGN_FILE} (docs/data.md §4)")
        return toml
    if not path.exists():
        _tfail(os.fspath(path), "no such file or folder")
    return path


def read_metadata(path: str | os.PathLike) -> tuple[dict, dict[str, Path]]:
    """Parse and validate a ``campaign.toml``: (metadata, {file kind: path})."""
    toml = _find_toml(Path(path))
    name = os.fspath(toml)
    check_regular(toml, name)
    try:
        meta = tomllib.loads(toml.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        _tfail(name, f"invalid TOML: {exc}")
    _check_keys(name, meta, TOP_KEYS, "")
    _rh_fraction(name, meta, "")
    if "d_min_mm" in meta and "d_max_mm" in meta and meta["d_min_mm"] >= meta["d_max_mm"]:
        _tfail(
            name,
            f"d_min_mm = {meta['d_min_mm']} must be below d_max_mm = {meta['d_max_mm']}",
            column="d_min_mm",
        )
    series = meta.get("series", {})
    for sname, sub in series.items():
        if not isinstance(sub, dict):
            _tfail(name, f"[series.{sname}] must be a table, got {sub!r}", column=sname)
        _check_keys(name, sub, SERIES_KEYS, f"[series.{sname}] ")
        _rh_fraction(name, sub, f"[series.{sname}] ")
    files_spec = meta.pop("files", {})
    files: dict[str, Path] = {}
    for kind, rel in files_spec.items():
        if kind not in FILE_KINDS:
            _tfail(
                name, f"[files] unknown key {kind!r} (known: {', '.join(FILE_KINDS)})", column=kind
            )
        if not _str(rel):
            _tfail(name, f"[files] {kind} must be a file name, got {rel!r}", column=kind)
        p = toml.parent / rel
        root = toml.parent.resolve()
        if not inside(p.resolve(), root):
            _tfail(name, f"[files] {kind} = {rel!r} points outside the campaign folder "
                   f"{toml.parent} (symbolic links resolved): campaign files must lie in it",
                   column=kind, value=rel)
        if not p.is_file():
            _tfail(name, f"[files] {kind} = {rel!r}: no such file in {toml.parent}", column=kind)
        files[kind] = p
    if "samples" not in files and not {"ic_time", "strength"} <= set(files):
        _tfail(name, "[files] must name samples, or both ic_time and strength")
    return meta, files


def read_campaign(path: str | os.PathLike) -> Campaign:
    """Read and validate a campaign: a folder with a ``campaign.toml`` (or that file).

    The tables named in ``[files]`` are read; a ``samples`` file is read as well and, where
    a table is not named, converted into it (:func:`convert_samples`, with the campaign's
    ``T_C`` and ``mass_resolution_g``). Every file is validated; series used by the tables
    must be declared when the TOML has ``[series.*]`` tables.

    Returns:
        A :class:`Campaign`; ``metadata`` holds the TOML keys (``RH`` as a fraction) plus
        ``files`` (kind → path) and ``notes`` (what the conversion did).
    """
    return read_campaign_full(path)[0]


def read_campaign_full(path: str | os.PathLike) -> tuple[Campaign, Conversion | None]:
    """:func:`read_campaign`, and the conversion of its samples (None without samples)."""
    toml = _find_toml(Path(path))
    meta, files = read_metadata(toml)
    samples = conversion = None
    declared = meta.get("series")

    def check_declared(table, lines):
        unknown = ~np.isin(table.series, list(declared))
        if unknown.any():
            j = int(np.flatnonzero(unknown)[0])
            name = str(table.series[j])
            fail(
                table.source,
                f"series {name!r} is not declared in {toml.name} (declared: {', '.join(declared)})",
                row=int(lines[j]),
                column="series",
                value=name,
            )

    if "samples" in files:
        samples = read_samples(files["samples"])
        if declared:
            check_declared(samples, samples.line)
        conversion = convert_samples(
            samples,
            T_C=meta.get("T_C"),
            mass_resolution_g=meta.get("mass_resolution_g", 0.01),
        )
    ic = read_ic(files["ic_time"]) if "ic_time" in files else conversion.ic
    strength = read_strength(files["strength"]) if "strength" in files else conversion.strength
    if declared:
        for kind, table in (("ic_time", ic), ("strength", strength)):
            if kind in files:  # read from its own file: number rows as in that file
                check_declared(table, [r[0] for r in read_csv_rows(files[kind])[2]])
        used = set(ic.series.tolist()) | set(strength.series.tolist())
        unused = [s for s in declared if s not in used]
        if unused:
            warn(f"{os.fspath(toml)}: series {', '.join(unused)} declared but not in the data")
    meta["files"] = files
    meta["notes"] = list(conversion.notes) if conversion is not None else []
    campaign = Campaign(path=toml.parent, metadata=meta, ic=ic, strength=strength, samples=samples)
    return campaign, conversion


def reference_campaign_path() -> Path:
    """Folder of the bundled synthetic reference campaign (package data)."""
    return Path(os.fspath(resources.files("cembond_jax.data") / "reference"))


def load_reference() -> Campaign:
    """The bundled **synthetic** reference campaign (see its README): the default data of the
    main job. Generated by ``python -m cembond_jax.data._make_reference`` from the forward
    model, as raw ``samples.csv`` records converted by :func:`convert_samples`."""
    return read_campaign(reference_campaign_path())


def conditions_campaign_path() -> Path:
    """Folder of the bundled **synthetic** conditions campaign (package data): 24 series at
    2 temperatures × 2 humidities × 3 liquid contents × 2 materials, for the conditions
    hierarchy (docs/calibration.md §10). Generated by ``python -m
    cembond_jax.data._make_conditions``; its README and ``[generator]`` table state the
    truth. Not the main job's data (that is :func:`load_reference`)."""
    return Path(os.fspath(resources.files("cembond_jax.data") / "conditions"))
