"""From raw sample records to the I_c(t) and σ^Y tables (docs/data.md §3; physics-notes §3).

While the brine stays saturated the crystallized salt is ``s`` times the evaporated water, so
the global index is the fraction of the initial water lost (paper eq. Ic):

    I_c = (m_initial − m_final) / m_water,0,   m_water,0 = w_L m_grains / (1 + s(T)),

with ``w_L = (m_H2O + m_NaCl)/m_grains`` and ``s`` the solubility of NaCl (kg per kg of
water). The strength of a cylinder of diameter ``d`` failing under a load ``F`` is
``σ^Y = 4F/(πd²)`` (docs/model.md eq. U4).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from .._errors import UserError
from ._read import check_ic, check_strength, read_samples, render_ic, render_strength
from ._tables import IcTable, SampleTable, StrengthTable
from ._validate import Problems, fmt_rows, warn

DEFAULT_T_C = 20.0
"""Temperature used for the solubility when neither the file nor the caller gives one (the
paper's drying temperature)."""

MASS_TOLERANCE_FACTOR = 1.5
"""Evaporated water may exceed the computed initial water by this many balance resolutions:
``m_initial − m_final`` carries the rounding of two weighings (up to one resolution), and the
initial water that of ``m_grains_g`` and ``w_L``."""

STRENGTH_ROWS = ("sample", "mean")


def nacl_mass_fraction(T_C):
    """Mass fraction of NaCl in saturated brine, ``w_sat = 0.2628 + 62.75e-6 T + 1.084e-6 T²``
    (T in °C; Sparrow 2003, physics-notes §3).

    Examples:
        >>> round(nacl_mass_fraction(20.0), 5)
        0.26449
    """
    T = np.asarray(T_C, dtype=float)
    w = 0.2628 + 62.75e-6 * T + 1.084e-6 * T**2
    return float(w) if w.ndim == 0 else w


def nacl_solubility(T_C):
    """Solubility of NaCl in kg per kg of water, ``s = w_sat/(1 − w_sat)`` (physics-notes §3).

    Examples:
        >>> round(nacl_solubility(20.0), 4)
        0.3596
    """
    w = np.asarray(nacl_mass_fraction(T_C))
    s = w / (1.0 - w)
    return float(s) if s.ndim == 0 else s


def initial_water_g(m_grains_g, w_L, T_C):
    """Initial water mass ``w_L m_grains/(1 + s(T))`` in g (physics-notes §3)."""
    return np.asarray(w_L) * np.asarray(m_grains_g) / (1.0 + np.asarray(nacl_solubility(T_C)))


def strength_kPa(F_N, diameter_mm):
    """Unconfined compressive strength ``σ^Y = 4F/(πd²)`` in kPa (F in N, d in mm; eq. U4)."""
    return 4.0 * np.asarray(F_N, float) / (math.pi * np.asarray(diameter_mm, float) ** 2) * 1e3


@dataclasses.dataclass(frozen=True)
class Conversion:
    """The result of :func:`convert_samples`.

    Attributes:
        ic: replicate means of ``I_c`` per series and time, with sds and counts.
        strength: per-sample strength rows (``n = 1``, with ``t_h``) or replicate means.
        samples: the records that were converted.
        I_c: per-sample index, in the order of ``samples``.
        sigma_kPa: per-sample strength (kPa), in the order of ``samples``.
        water_g: per-sample initial water (g).
        T_C: per-sample temperature used for the solubility (°C).
        notes: what the conversion did that a reader should know (one line each).
    """

    ic: IcTable
    strength: StrengthTable
    samples: SampleTable
    I_c: np.ndarray
    sigma_kPa: np.ndarray
    water_g: np.ndarray
    T_C: np.ndarray
    notes: tuple[str, ...] = ()


def _groups(samples: SampleTable) -> list[np.ndarray]:
    """Indices of each replicate group: series in order of appearance, then ascending t_h."""
    out = []
    for s in dict.fromkeys(samples.series.tolist()):
        idx = np.flatnonzero(samples.series == s)
        for t in np.unique(samples.t_h[idx]):
            out.append(idx[samples.t_h[idx] == t])
    return out


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else math.nan


def convert_samples(
    samples: SampleTable | str | os.PathLike,
    *,
    T_C: float | None = None,
    mass_resolution_g: float = 0.01,
    strength_rows: str = "sample",
) -> Conversion:
    """Convert raw sample records into the ``I_c(t)`` and strength tables.

    Args:
        samples: a :class:`SampleTable` or the path of a ``samples.csv``.
        T_C: temperature (°C) for rows without a ``T_C`` value; default 20 °C with a warning.
        mass_resolution_g: balance resolution (g). Evaporated water may exceed the initial
            water by up to 1.5 resolutions (rounding); such samples get ``I_c = 1`` and a
            note. Beyond that it is an error.
        strength_rows: ``"sample"`` (one row per sample with its own ``I_c`` and ``t_h``,
            ``n = 1``) or ``"mean"`` (replicate means, sds and counts per series and time).

    Returns:
        A :class:`Conversion`.

    Raises:
        DataError: final mass above initial mass, initial mass below the grain mass,
            evaporated water above the initial water (each naming row and column).

    Examples:
        >>> round(float(initial_water_g(12.5, 0.05, 20.0)), 4)
        0.4597
    """
    if not isinstance(samples, SampleTable):
        samples = read_samples(samples)
    if strength_rows not in STRENGTH_ROWS:
        raise UserError(
            f"strength rows must be one of {', '.join(STRENGTH_ROWS)}, got {strength_rows!r}"
        )
    if not (math.isfinite(mass_resolution_g) and mass_resolution_g > 0):
        raise UserError(f"mass resolution must be > 0 g, got {mass_resolution_g}")
    if T_C is not None and not (0.0 <= T_C <= 100.0):
        raise UserError(f"temperature T_C must be in [0, 100] °C (the solubility fit), got {T_C}")
    name, lines = samples.source, samples.line
    notes: list[str] = []

    T = samples.T_C.copy()
    missing_T = ~np.isfinite(T)
    if missing_T.any():
        if T_C is None:
            where = (
                "no column T_C" if missing_T.all() else f"no T_C in {fmt_rows(lines[missing_T])}"
            )
            warn(f"{name}: {where}: NaCl solubility taken at {DEFAULT_T_C:g} °C")
        T[missing_T] = DEFAULT_T_C if T_C is None else T_C
    s = nacl_solubility(T)
    water = samples.w_L * samples.m_grains_g / (1.0 + s)
    lost = samples.m_initial_g - samples.m_final_g
    tol = MASS_TOLERANCE_FACTOR * mass_resolution_g

    problems = Problems(name)
    for j in range(len(samples)):
        row = int(lines[j])
        mi, mf, mg = samples.m_initial_g[j], samples.m_final_g[j], samples.m_grains_g[j]
        if mi < mg:
            problems.add(
                row,
                "m_initial_g",
                f"initial mass {mi:g} g below the grain mass m_grains_g = {mg:g} g",
                mi,
            )
        elif mf > mi:
            problems.add(
                row,
                "m_final_g",
                f"final mass {mf:g} g above the initial mass "
                f"{mi:g} g (a drying sample only loses mass)",
                mf,
            )
        elif lost[j] > water[j] + tol:
            problems.add(
                row,
                "m_final_g",
                f"evaporated water {lost[j]:.4g} g (m_initial_g − m_final_g) above the initial "
                f"water {water[j]:.4g} g (w_L = {samples.w_L[j]:g}, m_grains_g = {mg:g}, NaCl "
                f"solubility {s[j]:.4f} at {T[j]:g} °C)",
                mf,
            )
    problems.raise_if_any()

    over = lost > water
    if over.any():
        notes.append(
            f"{int(over.sum())} sample(s) lost up to {float(np.max(lost[over] - water[over])):.3g} "
            f"g more water than the initial water computed from w_L (within {tol:g} g, the "
            f"rounding of the weighings): their I_c is set to 1 ({fmt_rows(lines[over])})"
        )
    I_c = np.minimum(lost / water, 1.0)
    sigma = strength_kPa(samples.F_N, samples.diameter_mm)

    liquid = samples.m_initial_g - samples.m_grains_g
    expected = samples.w_L * samples.m_grains_g
    off = np.abs(liquid - expected) > np.maximum(3 * mass_resolution_g, 0.1 * expected)
    if off.any():
        j = int(np.flatnonzero(off)[0])
        warn(
            f"{name}: {fmt_rows(lines[off])}: m_initial_g − m_grains_g disagrees with "
            f"w_L × m_grains_g (row {lines[j]}: {liquid[j]:.3g} g vs {expected[j]:.3g} g); "
            "I_c uses w_L (is a tare included in m_initial_g?)"
        )

    groups = _groups(samples)
    ic = IcTable(
        t_h=np.array([samples.t_h[g[0]] for g in groups]),
        I_c=np.array([float(np.mean(I_c[g])) for g in groups]),
        I_c_sd=np.array([_sd(I_c[g]) for g in groups]),
        n=np.array([len(g) for g in groups], dtype=np.int64),
        series=np.array([samples.series[g[0]] for g in groups], dtype=str),
        source=name,
    )
    if strength_rows == "sample":
        order = np.concatenate(groups)
        strength = StrengthTable(
            I_c=I_c[order],
            sigma=sigma[order],
            unit="kPa",
            sigma_sd=np.full(len(order), np.nan),
            t_h=samples.t_h[order],
            n=np.ones(len(order), np.int64),
            series=samples.series[order],
            source=name,
        )
        strength_lines = lines[order]
    else:
        strength = StrengthTable(
            I_c=ic.I_c,
            sigma=np.array([float(np.mean(sigma[g])) for g in groups]),
            unit="kPa",
            sigma_sd=np.array([_sd(sigma[g]) for g in groups]),
            t_h=ic.t_h,
            n=ic.n,
            series=ic.series,
            source=name,
        )
        strength_lines = np.array([lines[g[0]] for g in groups], dtype=np.int64)
    first_lines = np.array([lines[g[0]] for g in groups])
    check_ic(ic, first_lines, sd_name="identical I_c in the replicate group starting there")
    check_strength(
        strength, strength_lines, sd_name="identical strength in the replicate group starting there"
    )
    return Conversion(
        ic=ic,
        strength=strength,
        samples=samples,
        I_c=I_c,
        sigma_kPa=sigma,
        water_g=water,
        T_C=T,
        notes=tuple(notes),
    )


def conversion_header(conversion: Conversion, what: str) -> list[str]:
    """Comment lines that say where a converted table comes from (no dates or paths, so the
    bytes depend only on the data)."""
    src = os.path.basename(conversion.samples.source) or "samples"
    lines = [
        f"{what}, converted from {src} by cembond_jax.data.convert_samples (docs/data.md §3).",
        "I_c = (m_initial_g - m_final_g) / m_water0; m_water0 = w_L m_grains_g / (1 + s(T)),",
        "s = NaCl solubility in kg/kg water (Sparrow 2003); sigma_kPa = 4 F_N / (pi d^2) * 1e3.",
    ]
    return lines + [f"note: {n}" for n in conversion.notes]


def render_conversion(conversion: Conversion, *, header: tuple[str, ...] | list[str] = ()):
    """The texts of ``ic_time.csv`` and ``strength.csv`` for a conversion: (ic, strength).
    ``header`` lines come first, then :func:`conversion_header`."""
    per = "one row per sample" if conversion.strength.n.max() == 1 else "replicate means"
    ic = render_ic(
        conversion.ic,
        [
            *header,
            *conversion_header(
                conversion, "I_c(t): replicate means, sds and counts per series and drying time"
            ),
        ],
    )
    st = render_strength(
        conversion.strength,
        [*header, *conversion_header(conversion, f"Compressive strength sigma^Y(I_c), {per}")],
    )
    return ic, st


def conversion_paths(out_dir: str | os.PathLike, plan) -> tuple[Path, Path]:
    """Check and lock ``out_dir``/ic_time.csv and strength.csv under ``plan`` (an
    :class:`~cembond_jax._outputs.OutputPlan`), before any work."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"{os.fspath(out)}: exists and is not a folder")
    return (plan.file(out / "ic_time.csv", "--out"), plan.file(out / "strength.csv", "--out"))


def write_conversion(
    conversion: Conversion, out_dir: str | os.PathLike, *, header: tuple[str, ...] = (),
    plan=None, overwrite: bool = False,
) -> tuple[Path, Path]:
    """Write ``ic_time.csv`` and ``strength.csv`` into ``out_dir`` (both or neither);
    other files in ``out_dir`` are left alone. Existing tables are replaced only under the
    output policy (:mod:`cembond_jax._outputs`: earlier, unchanged outputs of
    ``cembond data convert``, or ``overwrite``). Returns the two paths."""
    from .._outputs import OutputPlan, resolved

    own = plan is None
    if own:
        plan = OutputPlan("data convert", overwrite=overwrite,
                          inputs=[conversion.samples.source] if conversion.samples else [])
        paths = conversion_paths(out_dir, plan)
    else:  # checked by the caller's conversion_paths
        paths = (resolved(Path(out_dir) / "ic_time.csv"), resolved(Path(out_dir) / "strength.csv"))
    ic_text, st_text = render_conversion(conversion, header=header)
    try:
        plan.write_files({paths[0]: ic_text, paths[1]: st_text})
    finally:
        if own:
            plan.release()
    return paths
