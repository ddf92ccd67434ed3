"""What the other subpackages (``report``, ``design``, ``data``) use of the calibration's
insides.

Not public API: names here may change with the calibration. It exists so that no private
module or function is imported across subpackages (docs/architecture.md §1, checked by
``tests/test_architecture.py``): the report, the design CLI, the design's exact likelihood
(``design/_eig.py``) and the conditions campaign's generator take these from here, and this
module is the one place that knows where they live.
"""

from .._lazy import lazy_exports
from ._arviz import PARAM_ORDER as PARAM_ORDER
from ._arviz import depth_saturated as depth_saturated
from ._arviz import from_netcdf as from_netcdf
from ._arviz import predictive_ranks as predictive_ranks
from ._arviz import resample_index as resample_index
from ._hierarchy import EFFECTS as EFFECTS
from ._hierarchy import Conditions as Conditions
from ._hierarchy import condition_defaults as condition_defaults
from ._hierarchy import condition_label as condition_label
from ._hierarchy import map_kinetics as map_kinetics
from ._hierarchy import new_series_posterior as new_series_posterior
from ._hierarchy import outside_calibrated as outside_calibrated
from ._hierarchy import parse_condition as parse_condition
from ._plots import _grid_axes as grid_axes
from ._plots import _plt as plt
from ._plots import label_synthetic as label_synthetic
from ._plots import prediction_figure as prediction_figure
from ._plots import subsample as subsample
from ._posterior import decode_attr as decode_attr
from ._predict import draws_from_idata as draws_from_idata
from ._predict import sigma_vs_ic_band as sigma_vs_ic_band
from ._predict import time_bands as time_bands
from ._priors import Prior as Prior
from ._priors import numpy_draws as numpy_draws

# and, loaded on first use (the likelihood imports NumPyro; the report's readers need
# neither): SampleRecords, clock_nodes
__getattr__, __dir__, _LAZY = lazy_exports(__name__, {
    "SampleRecords": "cembond_jax.calibration._likelihood",
    "clock_nodes": "cembond_jax.calibration._likelihood"}, globals())

__all__ = ["EFFECTS", "PARAM_ORDER", "Conditions", "Prior", "condition_defaults",
           "condition_label", "decode_attr", "depth_saturated", "draws_from_idata",
           "from_netcdf", "grid_axes", "label_synthetic", "map_kinetics", "new_series_posterior",
           "numpy_draws", "outside_calibrated", "parse_condition", "plt", "prediction_figure",
           "predictive_ranks", "resample_index", "sigma_vs_ic_band", "subsample", "time_bands",
           *_LAZY]
