"""Validated measurement tables: what the readers return and the calibration consumes.

Units are in the names: hours, kPa, grams, newtons, millimetres. Optional columns that a
file does not have are NaN (floats) so that downstream code needs no special cases.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True)
class IcTable:
    """I_c(t) data: one row per time (and series).

    ``I_c_sd`` is the replicate sd of the row (NaN if unknown); ``n`` the number of
    replicates behind the row (1 if unknown). The standard error of the row mean is
    ``I_c_sd/√n``.
    """

    t_h: np.ndarray
    I_c: np.ndarray
    I_c_sd: np.ndarray
    n: np.ndarray
    series: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.t_h)


@dataclasses.dataclass(frozen=True)
class StrengthTable:
    """σ^Y(I_c) data: one row per sample or per replicate group.

    ``sigma`` is in the unit ``unit``: ``"ratio"`` (σ^Y/σ^Y_L) or ``"kPa"``. ``t_h`` is the
    drying time of the row when known (NaN otherwise); ``sigma_sd`` the replicate sd (NaN if
    unknown); ``n`` the number of samples behind the row.
    """

    I_c: np.ndarray
    sigma: np.ndarray
    unit: str
    sigma_sd: np.ndarray
    t_h: np.ndarray
    n: np.ndarray
    series: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.I_c)


@dataclasses.dataclass(frozen=True)
class Campaign:
    """A measurement campaign: its tables and metadata (from ``campaign.toml``).

    ``metadata`` keys (all optional except where the calibration needs them): ``name``,
    ``material``, ``synthetic`` (bool), ``d_min_mm``, ``d_max_mm``, ``R_mm``, ``T_C``,
    ``RH``, ``w_L`` (list per series), ``description``.
    """

    path: Path | None
    metadata: dict
    ic: IcTable
    strength: StrengthTable
    samples: SampleTable | None = None  # the raw records, when the campaign has them

    @property
    def conditions(self) -> dict[str, dict]:
        """The drying conditions of each series, ``{series: {T_C, RH, flow, R_mm,
        height_mm, w_L, material}}`` (``[series.X]``, else the campaign level, else the
        reference conditions: ``data._campaign.series_conditions``); the series are those
        declared, then those of the tables."""
        from ._campaign import series_conditions

        names = list(self.metadata.get("series", {}) or {})
        for s in list(self.ic.series) + list(self.strength.series):
            if str(s) not in names:
                names.append(str(s))
        return series_conditions(self.metadata, names)


@dataclasses.dataclass(frozen=True)
class SampleTable:
    """Raw laboratory records, one row per tested sample (``samples.csv``).

    Masses in g, load in N, diameter in mm, time in h, temperature in °C; ``w_L`` is the
    initial liquid content (brine mass / grain mass) as a fraction. ``T_C`` is NaN where the
    file has no temperature column. ``line`` holds the line number of each row in the file
    (for messages).
    """

    sample_id: np.ndarray
    series: np.ndarray
    t_h: np.ndarray
    m_grains_g: np.ndarray
    w_L: np.ndarray
    m_initial_g: np.ndarray
    m_final_g: np.ndarray
    F_N: np.ndarray
    diameter_mm: np.ndarray
    T_C: np.ndarray
    line: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.t_h)
