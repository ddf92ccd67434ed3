"""mkdocs hook: the API reference page (docs/api.md) lists every public name.

The page holds the marker ``<!-- api-reference -->``; this hook replaces it with one
mkdocstrings block per public name of ``cembond_jax`` and of its public subpackages, read
from the packages themselves (``__all__`` of the lazy packages, the explicit re-exports of
the others), so the reference cannot fall behind the code.
"""

from __future__ import annotations

import importlib
import importlib.util

MARKER = "<!-- api-reference -->"
PACKAGES = ("cembond_jax", "cembond_jax.kinetics", "cembond_jax.physics", "cembond_jax.strength",
            "cembond_jax.data", "cembond_jax.calibration", "cembond_jax.design",
            "cembond_jax.report")


def public_names(package: str) -> dict[str, str]:
    """Public name -> identifier of the module that defines it (or of ``package``)."""
    mod = importlib.import_module(package)
    table = getattr(mod, "_API", None)
    if table is not None:  # lazy package: the table names the defining module
        return {n: f"{importlib.util.resolve_name(table[n], package)}.{n}"
                for n in sorted(mod.__all__)}
    names = getattr(mod, "__all__", None) or [
        n for n in vars(mod) if not n.startswith("_")
        and not isinstance(getattr(mod, n), type(mod))
        and getattr(getattr(mod, n), "__module__", package).startswith(package)]
    return {n: f"{package}.{n}" for n in sorted(names)}


def _canonical(loader, ident: str) -> str:
    """Where griffe finds ``ident`` defined (an alias followed to its target)."""
    try:
        obj = loader[ident.removeprefix("cembond_jax.")]
        return obj.final_target.path if obj.is_alias else obj.path
    except Exception:  # noqa: BLE001 - not statically visible (lazy): the table's path
        return ident


def reference_markdown() -> str:
    import griffe

    loader = griffe.load("cembond_jax", resolve_aliases=False, allow_inspection=False)
    seen: dict[str, str] = {}
    out = []
    for pkg in PACKAGES:
        out.append(f"## `{pkg}`\n")
        for name, ident in public_names(pkg).items():
            path = _canonical(loader, ident)
            if path in seen:
                out.append(f"- `{pkg}.{name}`: see [`{seen[path]}`][{path}]\n")
                continue
            seen[path] = f"{pkg}.{name}"
            out.append(f"::: {path}\n    options:\n      heading: \"{pkg}.{name}\"\n"
                       f"      show_root_full_path: false\n")
        out.append("")
    return "\n".join(out)


def on_page_markdown(markdown, page, **kwargs):
    if MARKER in markdown:
        return markdown.replace(MARKER, reference_markdown())
    return markdown
