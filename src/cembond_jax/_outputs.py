"""The output policy of every command (docs/data.md §8): nothing of the user's is lost.

- An output that exists is replaced only when it is an earlier output of the **same**
  command, unchanged since: a folder with the marker file :data:`MARKER` whose listed files
  are all there is in it, with the checksums it recorded; a file listed, with its checksum,
  in the :data:`REGISTRY` beside it. ``--overwrite`` also replaces a regular file, or an
  output folder whose files changed or that another command wrote; a folder cembond did not
  write (or one holding files it did not write), a symbolic link, a device or any other
  non-regular file is never replaced.
- An output never equals, contains or sits inside an input (data files, campaign folder,
  config, posterior), and no two outputs of one run share a path.
- Every output path is checked, and locked against a second run, **before** any work: a
  second run into the same place fails at once. The locks are ``flock`` locks on files in
  the temporary folder, released by the operating system when the process ends, however it
  ends.

:class:`OutputPlan` applies all of this; the writers themselves (:mod:`cembond_jax._io`)
are atomic and interrupt-safe.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import json
import os
import stat
import tempfile
from pathlib import Path

from ._errors import UserError
from ._io import atomic_dir, atomic_files

MARKER = ".cembond-output.json"
"""Marker file of an output folder: the command that wrote it and its files' checksums."""
REGISTRY = ".cembond-outputs.json"
"""Beside file outputs: ``{file name: {"command", "sha256"}}`` of the files cembond wrote."""

_HELD: dict = {}  # lock key -> open lock file of this process (the flock lives with it)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolved(path) -> Path:
    """A path as the output policy sees it: absolute, with the links of its existing part
    resolved (an output's own final link is kept, to be refused)."""
    return _absolute(Path(path))


def _absolute(path: Path) -> Path:
    """``path`` made absolute with its existing part's symbolic links resolved."""
    p = Path(os.path.abspath(path))
    head, tail = p, []
    while not head.exists() and head != head.parent:
        tail.append(head.name)
        head = head.parent
    if p.is_symlink():  # the output itself: keep it visible as a link (refused below)
        return p.parent.resolve() / p.name
    return head.resolve().joinpath(*reversed(tail))


def inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies below it."""
    return a == b or b in a.parents


def _lock(target: Path, display: str, option: str, *, wait: bool = False) -> None:
    """Take this process's exclusive lock on ``target``; a second run fails at once (or,
    with ``wait``, waits for it: the registry beside file outputs, held for milliseconds).

    The locks are files in the temporary folder: they exclude runs on one host that share
    ``TMPDIR`` (docs/data.md §8), not jobs on different cluster nodes."""
    key = _key(target)
    if key in _HELD:
        return
    d = Path(tempfile.gettempdir()) / f"cembond-locks-{os.getuid()}"
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        f = open(d / f"{key}.lock", "a+")  # noqa: SIM115 - held until the process ends
    except OSError as exc:
        raise UserError(f"{option} {display}: cannot create its lock in {d} "
                        f"({exc.strerror})") from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise UserError(f"{option} {display}: another cembond run is writing there now; "
                        "wait for it or choose another path") from None
    _HELD[key] = f


def _read_json(p: Path):
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _folder_owner(p: Path, command: str) -> str | None:
    """Why the existing folder ``p`` may not be replaced as an output of ``command`` (None:
    it may)."""
    names = sorted(x.name for x in p.iterdir())
    if not names:
        return None
    marker = _read_json(p / MARKER) if MARKER in names else None
    if not isinstance(marker, dict) or not isinstance(marker.get("files"), dict):
        return "never"
    files = marker["files"]
    extra = [n for n in names if n != MARKER and n not in files]
    if extra:  # someone else's files: not even --overwrite deletes them
        return f"extra:holds files cembond did not write ({', '.join(extra[:3])})"
    if marker.get("command") != command:
        return f"holds the output of `cembond {marker.get('command')}`"
    for name, digest in files.items():
        q = p / name
        if not q.is_file() or q.is_symlink() or sha256_file(q) != digest:
            return f"holds {name}, changed since cembond wrote it"
    return None


def _file_owner(p: Path, command: str) -> str | None:
    reg = _read_json(p.parent / REGISTRY)
    entry = reg.get(p.name) if isinstance(reg, dict) else None
    if not isinstance(entry, dict):
        return "was not written by cembond"
    if entry.get("command") != command:
        return f"was written by `cembond {entry.get('command')}`"
    if entry.get("sha256") != sha256_file(p):
        return "was changed since cembond wrote it"
    return None


class OutputPlan:
    """The outputs of one command run: checked and locked up front, written atomically.

    Args:
        command: the command's name (``"calibrate"``, ``"simulate"``, …), recorded in the
            markers so that only the same command replaces its own outputs.
        overwrite: ``--overwrite`` was given.
        inputs: the paths the run reads; no output may equal, contain or sit inside one.
    """

    def __init__(self, command: str, *, overwrite: bool = False, inputs=()):
        self.command = command
        self.overwrite = overwrite
        # inputs resolved fully: an input reached through a link is still protected
        self.inputs = [(os.fspath(i), Path(os.path.abspath(i)).resolve())
                       for i in inputs if i is not None]
        self._paths: dict[Path, tuple[str, tuple]] = {}  # target -> (option, suffixes)

    # ---------------------------------------------------------------- checks
    def _common(self, path, option: str, suffixes) -> tuple[Path, str]:
        if path is None or str(path).strip() == "":
            raise UserError(f"{option}: empty path")
        display = os.fspath(path)
        if "\x00" in display:
            raise UserError(f"{option}: the path contains a NUL character")
        target = _absolute(Path(display))
        cwd = Path.cwd().resolve()
        if inside(cwd, target):
            raise UserError(f"{option} {display} is the current folder or one above it: "
                            "name a new file or folder")
        if suffixes and target.suffix.lower() not in suffixes:
            raise UserError(f"{option} {display}: must end in {' or '.join(suffixes)}")
        head = target.parent
        while not head.exists():
            head = head.parent
        if not head.is_dir():
            raise UserError(f"{option} {display}: {head} is a file, not a folder")
        if not os.access(head, os.W_OK | os.X_OK):
            raise UserError(f"{option} {display}: cannot write in {head} (permission denied)")
        for shown, inp in self.inputs:
            if inside(target, inp) or inside(inp, target):
                rel = "is" if target == inp else ("contains" if inside(inp, target)
                                                  else "lies inside")
                raise UserError(f"{option} {display} {rel} the input {shown}: "
                                "choose an output outside the inputs")
        for other, (opt, _) in self._paths.items():
            if inside(target, other) or inside(other, target):
                raise UserError(f"{option} {display} collides with {opt} {other}: "
                                "give the outputs different paths")
        return target, display

    def folder(self, path, option: str = "--out") -> Path:
        """Check and lock an output folder; returns its absolute path."""
        target, display = self._common(path, option, ())
        if target.is_symlink():
            raise UserError(f"{option} {display} is a symbolic link: never replaced")
        if target.exists():
            if not target.is_dir():
                raise UserError(f"{option} {display} exists and is not a folder: "
                                f"`cembond {self.command}` writes a folder")
            why = _folder_owner(target, self.command)
            if why == "never":
                raise UserError(f"{option} {display} is a folder that cembond did not write: "
                                "it is never replaced; choose a new folder")
            if why is not None and why.startswith("extra:"):
                raise UserError(f"{option} {display} {why[6:]}: they are never deleted; move "
                                "them out, or choose a new folder")
            if why is not None and not self.overwrite:
                raise UserError(f"{option} {display} {why}: give --overwrite to replace it, "
                                "or choose a new folder")
        _lock(target, display, option)
        self._paths[target] = (option, ())
        return target

    def file(self, path, option: str = "--out", suffixes=(".csv",)) -> Path:
        """Check and lock an output file; returns its absolute path."""
        target, display = self._common(path, option, suffixes)
        if target.is_symlink():
            raise UserError(f"{option} {display} is a symbolic link: never replaced")
        if target.exists():
            mode = target.stat().st_mode
            if stat.S_ISDIR(mode):
                raise UserError(f"{option} {display} is a folder: give a file name")
            if not stat.S_ISREG(mode):
                raise UserError(f"{option} {display} is not a regular file (a device or "
                                "pipe): never replaced")
            why = _file_owner(target, self.command)
            if why is not None and not self.overwrite:
                raise UserError(f"{option} {display} exists and {why}: give --overwrite to "
                                "replace it, or choose another name")
        _lock(target, display, option)
        self._paths[target] = (option, tuple(suffixes))
        return target

    def release(self) -> None:
        """Give up this plan's locks (a library writer that made its own plan)."""
        for t in self._paths:
            _release(t)

    # ---------------------------------------------------------------- writing
    @contextlib.contextmanager
    def write_folder(self, target: Path):
        """Yield a temporary folder; on success it replaces ``target`` with a marker."""
        self._recheck(target, folder=True)

        def still_ours():  # under the commit lock, just before the swap
            why = _folder_owner(target, self.command) if target.is_dir() else None
            if why is not None and (why == "never" or why.startswith("extra:")
                                    or not self.overwrite):
                raise UserError(f"{target} changed while this run was working "
                                f"({why.removeprefix('extra:')}): nothing replaced")

        with atomic_dir(target, before_swap=still_ours) as tmp:
            yield tmp
            files = {p.name: sha256_file(p) for p in sorted(tmp.iterdir()) if p.is_file()}
            marker = {"command": self.command, "files": files, "written":
                      datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
            (tmp / MARKER).write_text(json.dumps(marker, indent=1) + "\n")

    def write_files(self, contents: dict) -> list[Path]:
        """Write ``{target: text | bytes | callable(tmp_path)}`` (all or none), registered."""
        for t in contents:
            self._recheck(t, folder=False)
        with atomic_files(list(contents)) as tmps:
            for t, c in contents.items():
                if callable(c):
                    c(tmps[t])
                else:
                    tmps[t].write_bytes(c.encode("utf-8") if isinstance(c, str) else c)
            digests = {t: sha256_file(tmps[t]) for t in contents}
        self._register(digests)
        return list(contents)

    def _recheck(self, target: Path, *, folder: bool) -> None:
        """The checks again at writing time: something may have appeared meanwhile."""
        if target not in self._paths:
            raise RuntimeError(f"{target} was not planned")  # a programming error
        if target.exists() or target.is_symlink():
            opt, suffixes = self._paths.pop(target)
            if folder:
                self.folder(target, opt)
            else:
                self.file(target, opt, suffixes)

    def _register(self, digests: dict) -> None:
        by_dir: dict[Path, dict] = {}
        for t, d in digests.items():
            by_dir.setdefault(t.parent, {})[t.name] = {"command": self.command, "sha256": d}
        for parent, entries in by_dir.items():
            reg_path = parent / REGISTRY
            _lock(reg_path, str(reg_path), "registry", wait=True)  # one writer at a time
            reg = _read_json(reg_path) if reg_path.is_file() else None
            reg = reg if isinstance(reg, dict) else {}
            reg = {k: v for k, v in reg.items() if (parent / k).is_file()}
            reg.update(entries)
            with atomic_files([reg_path]) as tmps:
                tmps[reg_path].write_text(json.dumps(reg, indent=1, sort_keys=True) + "\n")
            _release(reg_path)


def _key(target: Path) -> str:
    return hashlib.sha256(os.fsencode(target)).hexdigest()[:32]


def _release(target: Path) -> None:
    f = _HELD.pop(_key(target), None)
    if f is not None:
        f.close()


def release_all() -> None:
    """Give up every lock of this process (the end of a run inside a longer process)."""
    for f in _HELD.values():
        f.close()
    _HELD.clear()


def check_output_file(folder: Path, name: str, *, overwrite: bool = False):
    """Whether ``folder/name`` may be (re)written by :func:`update_output_file`; raises a
    UserError when not. Returns (target, marker path, marker or None, files it lists)."""
    target = folder / name
    marker_path = folder / MARKER
    marker = _read_json(marker_path) if marker_path.is_file() else None
    listed = (marker or {}).get("files", {}) if isinstance(marker, dict) else {}
    if target.is_symlink() or (target.exists() and not target.is_file()):
        raise UserError(f"{target}: not a regular file: never replaced")
    if target.exists() and not overwrite:
        if name not in listed or listed[name] != sha256_file(target):
            raise UserError(f"{target} exists and was not written (or was changed since) by "
                            "cembond: give --overwrite to replace it")
    return target, marker_path, marker, listed


def update_output_file(folder, name: str, write, *, overwrite: bool = False,
                       option: str = "RUN_DIR") -> Path:
    """Write (or rewrite) the file ``name`` inside an output folder, keeping its marker true.

    For ``cembond report RUN_DIR``: the folder is locked; an existing ``name`` is replaced
    only when the folder's marker lists it unchanged (or with ``overwrite``); the marker is
    then updated with the new checksum, so that the folder stays an unchanged output of the
    command that made it. A folder without a marker (made before markers existed) gets the
    file only when it has none of that name yet (or with ``overwrite``). ``write(tmp_path)``
    writes the content.
    """
    folder = _absolute(Path(folder))
    _lock(folder, os.fspath(folder), option)
    target, marker_path, marker, listed = check_output_file(folder, name, overwrite=overwrite)
    with atomic_files([target] + ([marker_path] if isinstance(marker, dict) else [])) as tmps:
        write(tmps[target])
        if isinstance(marker, dict):
            marker = {**marker, "files": {**listed, name: sha256_file(tmps[target])}}
            tmps[marker_path].write_text(json.dumps(marker, indent=1) + "\n")
    return target


def claim_container(folder, command: str, *, inputs=(), option: str = "--out") -> Path:
    """Check, lock and (when new) create a folder that a command fills over time (``cembond
    batch``: one output folder per job, written by those jobs, plus a summary).

    It may be new, empty, or made earlier by the same command (its marker says so); files
    in it are never removed. Returns its absolute path.
    """
    plan = OutputPlan(command, inputs=inputs)
    target, display = plan._common(folder, option, ())
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise UserError(f"{option} {display} is not a folder: `cembond {command}` fills one")
    marker = _read_json(target / MARKER) if (target / MARKER).is_file() else None
    if target.is_dir() and any(target.iterdir()) and not (
            isinstance(marker, dict) and marker.get("command") == command):
        raise UserError(f"{option} {display} is a folder that `cembond {command}` did not make: "
                        "choose a new folder (nothing in it is touched)")
    _lock(target, display, option)
    target.mkdir(parents=True, exist_ok=True)
    if marker is None:
        with atomic_files([target / MARKER]) as tmps:
            tmps[target / MARKER].write_text(json.dumps(
                {"command": command, "files": {}}, indent=1) + "\n")
    return target
