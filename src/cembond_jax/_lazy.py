"""Lazy re-exports for the package ``__init__`` files (PEP 562).

Each public name maps to the private module that defines it; the module is imported on
first access, so importing a package (and ``cembond --help``) does not start JAX.
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, table: dict[str, str], namespace: dict):
    """Return ``(__getattr__, __dir__, __all__)`` for ``package`` serving ``table``."""
    public = sorted(table)

    def __getattr__(name: str):
        mod = table.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__, public
