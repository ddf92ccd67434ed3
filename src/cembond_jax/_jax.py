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
    """``tree`` with its Python ``float`` and ``int`` leaves (not ``bool``) as float64 arrays.

    The public solvers and :func:`~cembond_jax.simulate` run as one compiled program per
    call signature (``equinox.filter_jit``), which traces arrays and keys the program on
    everything else: a parameter passed as a Python number would compile a new program for
    every value. Their numeric arguments (``Params``, surface and diffusion laws) go
    through here first; names, options and tolerances stay static.
    """
    return jax.tree.map(
        lambda x: jnp.asarray(x, dtype=float) if type(x) in (float, int) else x, tree)
