"""Atomic, interrupt-safe file output: write beside the target, then rename.

Every temporary file or folder made here is registered until it is renamed into place or
removed, and every rename into place happens under one commit lock. The CLI's interrupt
handler (:func:`cembond_jax.cli.main`) takes that lock, removes what is registered and
exits: a Ctrl-C or SIGTERM never leaves a partial output or a temporary file behind, and
never interrupts a replace halfway.

What may be replaced at all is the output policy of :mod:`cembond_jax._outputs`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

COMMIT_LOCK = threading.RLock()
"""Held while outputs are renamed into place; the interrupt handler waits for it."""

_LIVE: set[Path] = set()  # temporary files and folders not yet renamed or removed
_MADE_DIRS: list[Path] = []  # parent folders created for outputs that are not committed yet


@functools.lru_cache(maxsize=1)
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _drop(tmp: Path) -> None:
    """Remove the temporary ``tmp`` unless it was renamed into place."""
    if tmp in _LIVE:
        _remove(tmp)
        _LIVE.discard(tmp)


def _place(tmp: Path, target: Path) -> None:
    """Rename ``tmp`` onto ``target`` (caller holds :data:`COMMIT_LOCK`)."""
    os.replace(tmp, target)
    _LIVE.discard(tmp)


def cleanup_uncommitted(*, hold: bool = False) -> None:
    """Remove every registered temporary and the parents created for them (interrupts).

    Waits for a commit in progress. With ``hold`` it keeps :data:`COMMIT_LOCK`: the signal
    handler exits the process next, and no worker may start a commit in between.
    """
    COMMIT_LOCK.acquire()
    try:
        for p in list(_LIVE):
            _remove(p)
        _LIVE.clear()
        for d in reversed(_MADE_DIRS):
            with contextlib.suppress(OSError):
                d.rmdir()  # only if still empty
        _MADE_DIRS.clear()
    finally:
        if not hold:
            COMMIT_LOCK.release()


def _make_parents(target: Path) -> None:
    """Create ``target``'s missing parent folders, remembered until the output commits."""
    missing = []
    p = target.parent
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        d.mkdir()
        _MADE_DIRS.append(d)


def _committed(target: Path) -> None:
    """``target`` is in place: its new parents are no longer ours to remove."""
    target = Path(target)
    _MADE_DIRS[:] = [d for d in _MADE_DIRS if d not in target.parents]


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path; on success it is renamed onto ``target``, on error removed."""
    target = Path(target)
    _make_parents(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp)
    _LIVE.add(tmp)
    try:
        yield tmp
        # mkstemp creates 0600; give the result the permissions of a normally created file.
        os.chmod(tmp, 0o666 & ~_umask())
        with COMMIT_LOCK:
            _place(tmp, target)
            _committed(target)
    finally:
        _drop(tmp)


def atomic_write_text(target: str | os.PathLike, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text)


@contextlib.contextmanager
def atomic_files(targets) -> Iterator[dict]:
    """Temporary paths for several targets: all are renamed into place, or none.

    Yields ``{target: temporary path}``; after the block every target is replaced in one
    commit (under :data:`COMMIT_LOCK`), on an error every temporary is removed.
    """
    targets = [Path(t) for t in targets]
    tmps: dict[Path, Path] = {}
    try:
        for t in targets:
            _make_parents(t)
            fd, tmp = tempfile.mkstemp(prefix=f".{t.name}.", suffix=".tmp", dir=t.parent)
            os.close(fd)
            tmps[t] = Path(tmp)
            _LIVE.add(tmps[t])
        yield dict(tmps)
        with COMMIT_LOCK:
            for t, tmp in tmps.items():
                os.chmod(tmp, 0o666 & ~_umask())
                _place(tmp, t)
                _committed(t)
    finally:
        for tmp in tmps.values():
            _drop(tmp)


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike, *, before_swap=None) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``target`` only if the block succeeds.

    An existing ``target`` is replaced as a whole (its old content is removed after the new
    one is in place), so a failed run never leaves a half-written output folder. Whether
    ``target`` may be replaced is decided by :mod:`cembond_jax._outputs`: before the work,
    and again by ``before_swap()``, called under the commit lock just before the swap.
    """
    target = Path(target)
    _make_parents(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    _LIVE.add(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700
        with COMMIT_LOCK:
            if before_swap is not None:
                before_swap()  # a last check, no other commit in between
            if target.exists() and any(target.iterdir()):
                old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                            dir=target.parent))
                os.replace(target, old)  # rename onto the fresh empty folder
                _place(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                _place(tmp, target)  # a missing or empty target
            _committed(target)
    finally:
        _drop(tmp)


def strict_json(obj, **kw) -> str:
    """``json.dumps`` that writes strict JSON: NaN and ±inf become ``null``, NumPy scalars
    and arrays plain numbers and lists, anything else its ``str``."""
    import json
    import math

    import numpy as np

    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, (bool, np.bool_)):
            return bool(x)
        if isinstance(x, (int, np.integer)):
            return int(x)
        if isinstance(x, (float, np.floating)):
            return float(x) if math.isfinite(float(x)) else None
        if x is None or isinstance(x, str):
            return x
        return str(x)

    return json.dumps(clean(obj), allow_nan=False, **kw)
