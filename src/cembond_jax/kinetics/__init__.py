"""Drying kinetics of the bond crystallization index (docs/model.md §2–§4)."""

from ._boundary import ExponentialSurface as ExponentialSurface
from ._boundary import PaperSurface as PaperSurface
from ._boundary import PiecewiseRateSurface as PiecewiseRateSurface
from ._boundary import SurfaceLaw as SurfaceLaw
from ._diffrax import mol_diffrax as mol_diffrax
from ._diffrax import solve_diffrax as solve_diffrax
from ._exact import ModalStates as ModalStates
from ._exact import axis_time as axis_time
from ._exact import duhamel_phi as duhamel_phi
from ._exact import exact_field as exact_field
from ._exact import exact_index as exact_index
from ._exact import modal_states as modal_states
from ._exact import mol_field as mol_field
from ._exact import solve_exact as solve_exact
from ._operator import DEFAULT_N as DEFAULT_N
from ._operator import RadialOperator as RadialOperator
from ._operator import radial_operator as radial_operator
from ._registry import SOLVERS as SOLVERS
from ._registry import kinetics_solver as kinetics_solver
from ._series import bessel_roots as bessel_roots
from ._series import product_field as product_field
from ._series import product_index as product_index
from ._series import series_field as series_field
from ._series import series_index as series_index
from ._solution import KineticsSolution as KineticsSolution
from ._solution import front_position as front_position
