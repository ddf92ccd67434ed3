"""Bayesian calibration of the model on drying and strength data (docs/calibration.md).

``calibrate(ic, strength, metadata=..., config=...)`` runs NUTS on the joint model and
returns a :class:`Calibration` (ArviZ InferenceData, summary, diagnostics);
``write_outputs`` writes posterior.nc, summary.csv, diagnostics.txt and figures.
``read_posterior`` is the one reader of ``posterior.nc`` (predict and design use it);
``load_posterior`` + ``time_bands`` / ``sigma_vs_ic_band`` / ``profile_bands`` give
prediction bands; ``compare_runs`` / ``pointwise_loglik`` compare runs on the same data
(PSIS-LOO, grouped K-fold). Submodules load on first use (NumPyro and ArviZ are heavy).
"""

from __future__ import annotations

from .._lazy import lazy_exports

_API = {
    "calibrate": "._calibrate",
    "record_inputs": "._calibrate",
    "write_outputs": "._calibrate",
    "load_config": "._calibrate",
    "Calibration": "._calibrate",
    "RunConfig": "._runner",
    "configure_devices": "._runner",
    "run_nuts": "._runner",
    "calibration_model": "._model",
    "forward": "._model",
    "prepare_data": "._model",
    "ModelData": "._model",
    "default_priors": "._priors",
    "build_priors": "._priors",
    "Prior": "._priors",
    "Posterior": "._posterior",
    "RunSettings": "._posterior",
    "read_posterior": "._posterior",
    "posterior_from_idata": "._posterior",
    "load_posterior": "._predict",
    "time_bands": "._predict",
    "sigma_vs_ic_band": "._predict",
    "profile_bands": "._predict",
    "write_predictions": "._predict",
    "synthetic_tables": "._synthetic",
    "pointwise_loglik": "._compare",
    "kfold_pointwise": "._compare",
    "compare_runs": "._compare",
    "write_comparison": "._compare",
    "Comparison": "._compare",
    "Pointwise": "._compare",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _API, globals())
