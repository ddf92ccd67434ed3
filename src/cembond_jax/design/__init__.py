"""Gradient-based design of drying conditions (docs/design.md).

Conditions → kinetics (:class:`DryingMap`, eqs. D1–D7), piecewise schedules solved with
diffrax or the exact piecewise propagator, objectives over fixed posterior draws (min-time,
max-strength, uniform), an optax optimiser and a brute-force grid for checks; the expected
information gain of the next experiment (drying times of new samples, eqs. X1–X11; the
oven budget of a plan, X12).

Names load on first use, so that ``cembond --help`` (which registers ``design._cli``) does
not start JAX.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

_API = {
    "DryingMap": "..physics",
    "check_drying": "..physics",
    "drive_ratio": "..physics",
    "DEFAULT_BOUNDS": "._conditions",
    "VARIABLES": "._conditions",
    "DesignSpace": "._conditions",
    "OBJECTIVES": "._objectives",
    "DesignProblem": "._objectives",
    "soft_quantile": "._objectives",
    "Experiment": "._eig",
    "EigModel": "._eig",
    "eig_model": "._eig",
    "crossing_target": "._eig",
    "target_matrix": "._eig",
    "gaussian_fisher": "._eig",
    "laplace_gain": "._eig",
    "nested_mc": "._eig",
    "reweighted_gain": "._eig",
    "knn_entropy": "._eig",
    "knn_kl": "._eig",
    "optimize_experiment": "._eig",
    "uniform_experiment": "._eig",
    "rank_experiments": "._eig",
    "gain_curve": "._eig",
    "DesignResult": "._optimize",
    "grid_search": "._optimize",
    "optimize_design": "._optimize",
    "PosteriorDraws": "._posterior",
    "draws_from_inference_data": "._posterior",
    "load_posterior": "._posterior",
    "Schedule": "._schedule",
    "PiecewiseStates": "._schedule",
    "piecewise_states": "._schedule",
    "schedule_clock": "._schedule",
    "flux_schedule_clock": "._schedule",
    "solve_schedule": "._schedule",
    "solve_schedule_exact": "._schedule",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _API, globals())


if TYPE_CHECKING:
    from ..physics import DryingMap as DryingMap
    from ..physics import check_drying as check_drying
    from ..physics import drive_ratio as drive_ratio
    from ._conditions import DEFAULT_BOUNDS as DEFAULT_BOUNDS
    from ._conditions import VARIABLES as VARIABLES
    from ._conditions import DesignSpace as DesignSpace
    from ._eig import EigModel as EigModel
    from ._eig import Experiment as Experiment
    from ._eig import crossing_target as crossing_target
    from ._eig import eig_model as eig_model
    from ._eig import gain_curve as gain_curve
    from ._eig import gaussian_fisher as gaussian_fisher
    from ._eig import knn_entropy as knn_entropy
    from ._eig import knn_kl as knn_kl
    from ._eig import laplace_gain as laplace_gain
    from ._eig import nested_mc as nested_mc
    from ._eig import optimize_experiment as optimize_experiment
    from ._eig import rank_experiments as rank_experiments
    from ._eig import reweighted_gain as reweighted_gain
    from ._eig import target_matrix as target_matrix
    from ._eig import uniform_experiment as uniform_experiment
    from ._objectives import OBJECTIVES as OBJECTIVES
    from ._objectives import DesignProblem as DesignProblem
    from ._objectives import soft_quantile as soft_quantile
    from ._optimize import DesignResult as DesignResult
    from ._optimize import grid_search as grid_search
    from ._optimize import optimize_design as optimize_design
    from ._posterior import PosteriorDraws as PosteriorDraws
    from ._posterior import draws_from_inference_data as draws_from_inference_data
    from ._posterior import load_posterior as load_posterior
    from ._schedule import PiecewiseStates as PiecewiseStates
    from ._schedule import Schedule as Schedule
    from ._schedule import flux_schedule_clock as flux_schedule_clock
    from ._schedule import piecewise_states as piecewise_states
    from ._schedule import schedule_clock as schedule_clock
    from ._schedule import solve_schedule as solve_schedule
    from ._schedule import solve_schedule_exact as solve_schedule_exact
