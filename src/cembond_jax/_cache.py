"""Persistent JAX compilation cache: one per-user folder, one subfolder per package versions.

Most of a short run's wall time is XLA compilation of the same programs (start search,
sampler, log-likelihood and predictive), so every ``cembond`` command keeps the compiled
executables on disk and the next run loads them instead of compiling.

Layout::

    <user cache dir>/compilation/            (platformdirs: $XDG_CACHE_HOME/cembond_jax/...)
        CACHEDIR.TAG                         marks the folder as ours (and as a cache)
        cembond_jax-0.1.0_jax-..._jaxlib-..._numpyro-..._diffrax-.../   JAX's entries

* Invalidation: the subfolder is keyed by the versions of cembond_jax, jax, jaxlib, numpyro
  and diffrax, so an upgrade starts an empty subfolder (``cembond cache clear`` removes the
  old ones). Within a subfolder JAX keys each entry by the program's HLO, the compile
  options and the backend, so an edited model never loads a stale executable.
* Two runs at once: JAX (0.10) writes entries with a plain ``write_bytes`` and, with no size
  limit, takes no lock, so a reader could see a half-written entry (JAX then warns and
  recompiles). Setting a size limit (:data:`MAX_BYTES`) makes JAX take a ``filelock`` around
  every read and write (``jax._src.lru_cache.LRUCache``), so concurrent runs are safe, and
  the least recently used entries are evicted beyond the limit.
* Opt-out: ``CEMBOND_NO_CACHE=1`` or ``cembond --no-cache COMMAND``.
* Library use: importing ``cembond_jax`` does not touch the cache (no writes into the
  user's folders from an import); call :func:`enable_compilation_cache` once, before the
  first computation.

Only the standard library and platformdirs are imported here, so ``cembond cache info``
and the CLI's start do not import JAX.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
from importlib import metadata
from pathlib import Path

from ._errors import UserError

ENV_OFF = "CEMBOND_NO_CACHE"
APP = "cembond_jax"
MAX_BYTES = 2 * 1024**3  # a limit makes JAX lock its reads and writes (module docstring)
VERSIONED = ("cembond_jax", "jax", "jaxlib", "numpyro", "diffrax")
TAG_NAME = "CACHEDIR.TAG"
# https://bford.info/cachedir/: backup tools skip folders holding this tag.
TAG_TEXT = ("Signature: 8a477f597d28d172789f06886806bc55\n"
            "# cembond_jax persistent JAX compilation cache; `cembond cache clear` empties it.\n")
_KEY_RE = re.compile(r"^cembond_jax-[A-Za-z0-9.+_-]+$")


def cache_root() -> Path:
    """The per-user folder holding every versions subfolder (``$XDG_CACHE_HOME`` honoured)."""
    import platformdirs

    return Path(platformdirs.user_cache_dir(APP, appauthor=False)) / "compilation"


def versions_key() -> str:
    """Subfolder name from the installed versions of :data:`VERSIONED` (no import of JAX)."""
    parts = []
    for dist in VERSIONED:
        try:
            v = metadata.version(dist)
        except metadata.PackageNotFoundError:
            v = "none"
        parts.append(f"{dist}-{re.sub(r'[^A-Za-z0-9.+]', '.', v)}")
    return "_".join(parts)


def cache_dir() -> Path:
    """The folder this installation's compiled programs go to."""
    return cache_root() / versions_key()


def disabled_by_env() -> bool:
    return os.environ.get(ENV_OFF, "").strip().lower() not in ("", "0", "false", "no")


def _prepare(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    tag = cache_root() / TAG_NAME
    if path.parent == cache_root() and not tag.exists():
        tag.write_text(TAG_TEXT)
    return path


def _settings(path: Path) -> dict:
    return {
        "jax_compilation_cache_dir": str(path),
        # JAX skips programs that compiled in under 1 s by default: most of ours do.
        "jax_persistent_cache_min_compile_time_secs": 0,
        "jax_persistent_cache_min_entry_size_bytes": -1,  # no size floor either
        "jax_compilation_cache_max_size": MAX_BYTES,
    }


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """Switch JAX's persistent compilation cache on for this process and return its folder.

    Args:
        path: the folder (default :func:`cache_dir`, the per-user, per-versions folder).

    Call it before the first computation: programs compiled earlier stay uncached. The
    ``cembond`` command calls it for every command unless ``--no-cache`` or
    ``CEMBOND_NO_CACHE=1``; importing the library does not.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    path = _prepare(Path(path) if path is not None else cache_dir())
    for name, value in _settings(path).items():
        jax.config.update(name, value)
    cc.reset_cache()  # forget a cache JAX opened before; the next compile opens ``path``
    return path


def configure_for_cli(no_cache: bool) -> Path | None:
    """The CLI's start: enable the cache unless opted out, without importing JAX.

    When JAX is not imported yet the settings go into ``JAX_*`` environment variables, which
    JAX reads at import (and child processes, such as batch workers, inherit); ``no_cache``
    sets ``CEMBOND_NO_CACHE=1`` for the same reason.
    """
    if no_cache:
        os.environ[ENV_OFF] = "1"  # processes this command starts (batch jobs) inherit it
    if no_cache or disabled_by_env():
        return None
    if "jax" in sys.modules:
        return enable_compilation_cache()
    path = _prepare(cache_dir())
    for name, value in _settings(path).items():
        os.environ[name.upper()] = str(value)
    return path


def _size(path: Path) -> tuple[int, int]:
    """(bytes, entries) under ``path``; an entry is one of JAX's ``*-cache`` files."""
    total = entries = 0
    for p in path.rglob("*"):
        if p.is_file() and not p.is_symlink():
            total += p.stat().st_size
            entries += p.name.endswith("-cache")
    return total, entries


def cache_info() -> dict:
    """Path, size and entries of the cache, per versions subfolder."""
    root = cache_root()
    current = versions_key()
    subs = []
    if root.is_dir():
        for p in sorted(root.iterdir()):
            if p.is_dir() and not p.is_symlink() and _KEY_RE.match(p.name):
                b, n = _size(p)
                subs.append({"name": p.name, "bytes": b, "entries": n,
                             "current": p.name == current})
    return {"root": str(root), "current": str(root / current),
            "disabled_by_env": disabled_by_env(), "subfolders": subs,
            "bytes": sum(s["bytes"] for s in subs),
            "entries": sum(s["entries"] for s in subs)}


def _check_ours(root: Path) -> None:
    """Refuse any folder that is not our tagged cache root at its platformdirs path."""
    if root.is_symlink():
        raise UserError(f"{root}: is a symbolic link; refusing to delete through it")
    if root.parts[-2:] != (APP, "compilation"):
        raise UserError(f"{root}: not a cembond_jax cache folder; refusing to delete")
    tag = root / TAG_NAME
    if not (tag.is_file() and tag.read_text().startswith(TAG_TEXT.splitlines()[0])):
        raise UserError(f"{root}: has no cembond_jax {TAG_NAME}; refusing to delete")


def clear_cache(root: str | os.PathLike | None = None) -> dict:
    """Delete every versions subfolder of our cache root; nothing else is ever removed.

    Args:
        root: the cache root (default :func:`cache_root`); must be ours (tagged, named
            ``cembond_jax/compilation``, not a link), otherwise :class:`UserError`.

    Returns ``{"root", "removed": [names], "bytes", "entries", "kept": [other names]}``.
    """
    root = Path(root) if root is not None else cache_root()
    out = {"root": str(root), "removed": [], "bytes": 0, "entries": 0, "kept": []}
    if not root.exists():
        return out
    _check_ours(root)
    for p in sorted(root.iterdir()):
        if p.name == TAG_NAME:
            continue
        if p.is_dir() and not p.is_symlink() and _KEY_RE.match(p.name):
            b, n = _size(p)
            shutil.rmtree(p)
            out["removed"].append(p.name)
            out["bytes"] += b
            out["entries"] += n
        else:
            out["kept"].append(p.name)
    return out
