"""Measurement data: CSV formats, validation, raw-lab conversion, campaigns, and the bundled
synthetic reference campaign (docs/data.md).

Readers return the validated tables the calibration consumes (:class:`IcTable`,
:class:`StrengthTable`, :class:`Campaign`). A bad file raises :class:`DataError` (a
:class:`~cembond_jax.UserError`) whose one-line message names file, row, column and value;
suspicious but legal data gives a :class:`~cembond_jax.DataWarning`. Only numpy and the
standard library are used (no JAX), so reading data is cheap; submodules load on first
use, so that ``cembond --help`` does not import numpy.

Examples:
    >>> from cembond_jax.data import load_reference
    >>> ref = load_reference()
    >>> ref.metadata["synthetic"], ref.strength.unit
    (True, 'kPa')
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

_API = {
    "Campaign": "._tables",
    "IcTable": "._tables",
    "SampleTable": "._tables",
    "StrengthTable": "._tables",
    "DataError": "._validate",
    "CAMPAIGN_CHECKS": "._validate",
    "in_range": "._validate",
    "DataWarning": ".._errors",
    "read_ic": "._read",
    "read_strength": "._read",
    "read_samples": "._read",
    "sniff_kind": "._read",
    "write_ic": "._read",
    "write_strength": "._read",
    "write_samples": "._read",
    "Conversion": "._convert",
    "convert_samples": "._convert",
    "write_conversion": "._convert",
    "nacl_mass_fraction": "._convert",
    "nacl_solubility": "._convert",
    "initial_water_g": "._convert",
    "strength_kPa": "._convert",
    "read_campaign": "._campaign",
    "read_metadata": "._campaign",
    "series_conditions": "._campaign",
    "CONDITION_KEYS": "._campaign",
    "reference_campaign_path": "._campaign",
    "conditions_campaign_path": "._campaign",
    "load_reference": "._campaign",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _API, globals())


if TYPE_CHECKING:  # static tools see the explicit re-exports
    from .._errors import DataWarning as DataWarning
    from ._campaign import CONDITION_KEYS as CONDITION_KEYS
    from ._campaign import conditions_campaign_path as conditions_campaign_path
    from ._campaign import load_reference as load_reference
    from ._campaign import read_campaign as read_campaign
    from ._campaign import read_metadata as read_metadata
    from ._campaign import reference_campaign_path as reference_campaign_path
    from ._campaign import series_conditions as series_conditions
    from ._convert import Conversion as Conversion
    from ._convert import convert_samples as convert_samples
    from ._convert import initial_water_g as initial_water_g
    from ._convert import nacl_mass_fraction as nacl_mass_fraction
    from ._convert import nacl_solubility as nacl_solubility
    from ._convert import strength_kPa as strength_kPa
    from ._convert import write_conversion as write_conversion
    from ._read import read_ic as read_ic
    from ._read import read_samples as read_samples
    from ._read import read_strength as read_strength
    from ._read import sniff_kind as sniff_kind
    from ._read import write_ic as write_ic
    from ._read import write_samples as write_samples
    from ._read import write_strength as write_strength
    from ._tables import Campaign as Campaign
    from ._tables import IcTable as IcTable
    from ._tables import SampleTable as SampleTable
    from ._tables import StrengthTable as StrengthTable
    from ._validate import CAMPAIGN_CHECKS as CAMPAIGN_CHECKS
    from ._validate import DataError as DataError
    from ._validate import in_range as in_range
