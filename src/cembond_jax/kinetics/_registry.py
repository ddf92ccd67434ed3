"""The kinetics solvers by name (the names the config, the CLIs and ``simulate`` accept).

Every entry has the signature ``solve(params, t_h, op, *, surface=None, **options) ->
KineticsSolution``; adding a solver is one function and one entry (docs/architecture.md).
"""

from __future__ import annotations

from .._errors import UserError
from ._diffrax import solve_diffrax
from ._exact import solve_exact

SOLVERS = {"exact": solve_exact, "diffrax": solve_diffrax}


def kinetics_solver(name: str):
    """The registered solver ``name``; a :class:`UserError` naming the choices otherwise."""
    if name not in SOLVERS:
        raise UserError(f"solver must be one of {', '.join(SOLVERS)}, got {name!r}")
    return SOLVERS[name]
