"""Import JAX configured for this package: float64 everywhere.

Every computational module imports ``jax`` through here, so that the 1e-8 agreement between
solvers and the finite-difference checks hold whatever the caller configured. (The XLA
flags are set earlier, on the package's import: :mod:`._xla`.)
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp", "traced_floats"]


def traced_floats(tree):
    """``tree`` with its Python ``float`` and ``int`` leaves (not ``bool``) and its NumPy
    scalars as float64 arrays.

    :func:`~cembond_jax.simulate` and :func:`~cembond_jax.solve_exact` run as one compiled
    program per call signature (``equinox.filter_jit``), which traces arrays and keys the
    program on everything else: a parameter passed as a Python number would compile a new
    program for every value. Their numeric arguments (``Params``, surface and diffusion
    laws) go through here first; names, options and tolerances stay static. So every field
    of a surface or diffusion law is traced there: a field that fixes a shape, a loop count
    or a Python ``if`` must be declared ``eqx.field(static=True)`` (docs/architecture.md,
    "adding a surface law").
    """
    import numpy as np

    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float)
                        if type(x) in (float, int) or isinstance(x, np.number) else x, tree)
