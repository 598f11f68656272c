"""The one guard of every command's folder, and files written without following a link.

A folder is *ours* if it holds a record of :data:`RECORDS` (a regular file, JSON, whose
``versions`` name needle_dolfinx); only the files of the command that claims it are ever
removed from it, and a folder that is not ours and not empty is never written into
(:func:`check_out_dir`, :func:`claim`). Every file is created under a fresh name in the
folder and renamed onto its own (:func:`replacing`), so a planted link is replaced, never
followed. Under MPI an error of rank 0's files is agreed on by every rank (:func:`agreed`).
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import json
import os
import platform
import stat
import tempfile
from pathlib import Path
from typing import Iterator, TextIO

import numpy as np

from needle_dolfinx import __version__
from needle_dolfinx.signals import critical

__all__ = ["FILES", "RECORDS", "LOCK", "OutputError", "FolderClaim", "agree", "agreed", "check_out_dir",
           "claim", "free_name", "is_ours", "replacing", "write_file", "create_stream", "versions",
           "marker", "now"]

#: The files a run writes; ``overwrite`` removes these (and only these) from a folder of ours.
FILES = ("run.json", "scene.toml", "timeseries.csv", "fields.xdmf", "fields.h5", "snapshots.npz",
         "fig9_snapshots.png", "fig10.png", "fig11.png", "needle.xdmf")
#: DOLFINx's own XDMF pair while a run writes it (see :meth:`ResultsFolder.open_fields`).
FIELDS_WORK = (".fields.xdmf", ".fields.h5")
#: The records that make a folder ours, one a command.
RECORDS = ("run.json", "fit.json", "compare.json", "bench.json", "plot.json")
#: The lock file held while a command writes a folder (kept afterwards: removing it would
#: let two later commands each lock a different file).
LOCK = "run.lock"
#: The largest record read to decide whether a folder is ours, bytes.
RECORD_MAX = 1 << 20


class OutputError(ValueError):
    """A results folder that cannot be used or written; one line, naming the folder."""


def marker() -> dict:
    """The ``versions`` entry that makes a record ours (the package alone: no DOLFINx needed)."""
    return {"needle_dolfinx": __version__}


def versions() -> dict:
    """Versions of this package and of the stack under it."""
    import dolfinx
    import petsc4py
    from mpi4py import MPI
    return {**marker(), "dolfinx": dolfinx.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__,
            "python": platform.python_version(),
            "mpi": MPI.Get_library_version().replace("\x00", "").splitlines()[0].strip().rstrip(",")}


def is_ours(p: Path) -> bool:
    """Whether ``p`` holds one of :data:`RECORDS` written by needle-dolfinx (a lock file
    alone, or a link named like a record, does not count)."""
    for name in RECORDS:
        f = p / name
        try:
            st = os.lstat(f)
            if not stat.S_ISREG(st.st_mode) or st.st_size > RECORD_MAX:
                continue
            info = json.loads(f.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            continue
        if isinstance(info, dict) and "needle_dolfinx" in (info.get("versions") or {}):
            return True
    return False


def _shown(path) -> str:
    """A path as an error line shows it: quoted, cut to 200 characters."""
    s = repr(str(path))
    return s if len(s) <= 200 else s[:197] + "...'"


def free_name(path: str | Path) -> Path | None:
    """The first of ``path-2``, ``path-3``, ... that does not exist (absolute when ``path``
    has no name of its own: ``.``, ``..``); None for the root."""
    p = Path(path)
    if p.name in ("", ".", ".."):
        p = p.absolute().resolve()
        if p == p.parent:
            return None
    k = 2
    while p.with_name(f"{p.name}-{k}").exists():
        k += 1
    return p.with_name(f"{p.name}-{k}")


def _suggest(p: Path) -> str:
    free = free_name(p)
    return "choose a new or empty folder" + ("" if free is None else f", e.g. --out {_shown(free)}")


def check_out_dir(path: str | Path, overwrite: bool = False, strict: bool = True,
                  files: tuple[str, ...] = FILES) -> Path:
    """Check that ``path`` can take a command's folder, leaving nothing behind (the guard
    of every command, run before any work; a new folder's parent is probed by making and
    removing a folder in it).

    Args:
        path: the folder.
        overwrite: accept a folder of ours (its ``files`` are then replaced).
        strict: refuse every non-empty folder that is not ours (the command line); else
            (the Python API) only one that holds one of ``files``.
        files: the names the command writes.

    Returns:
        ``path`` as a Path.

    Raises:
        OutputError: an empty path or one with a NUL byte; a file; a non-empty folder that
            is not ours (even with ``overwrite``); one of ours without ``overwrite``; a
            name of ``files`` there that is a folder (it could not be replaced); or a
            parent that cannot be written.
    """
    if str(path) == "":
        raise OutputError("--out '': an empty path; name a folder")
    if "\x00" in str(path):
        raise OutputError(f"--out {_shown(path)}: a path cannot hold a NUL byte")
    p = Path(path)
    try:
        if p.exists() and not p.is_dir():
            raise OutputError(f"--out {_shown(path)}: exists and is not a directory")
        if p.is_dir():
            entries = [e for e in p.iterdir() if e.name != LOCK]
            clash = entries if strict else [e for e in entries if e.name in files + FIELDS_WORK]
            if clash and not is_ours(p):
                raise OutputError(f"--out {_shown(path)}: exists, is not empty and is not a results folder "
                                  f"(no record of needle-dolfinx: {', '.join(RECORDS)}), so it is never "
                                  f"written into, even with --overwrite; {_suggest(p)}")
            if clash and not overwrite:
                raise OutputError(f"--out {_shown(path)}: holds the results of an earlier run; pass --overwrite "
                                  f"to replace them, or {_suggest(p)}")
            for name in files:
                if (p / name).is_dir() and not (p / name).is_symlink():
                    raise OutputError(f"--out {_shown(path)}: {name!r} is a directory, so it cannot be "
                                      f"replaced; nothing was removed")
    except OSError as e:
        raise OutputError(f"--out {_shown(path)}: cannot be read ({e.strerror or e})") from None
    for parent in [p.absolute()] + list(p.absolute().parents):
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"--out {_shown(path)}: {_shown(parent)} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"--out {_shown(path)}: {_shown(parent)} is not writable")
            if parent != p.absolute():
                _probe(path, parent)
            break
    return p


def _probe(path, parent: Path) -> None:
    """Whether a folder can be made in ``parent`` (a file system that refuses, as /proc
    does, is found before any work): a fresh one made and removed at once."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".needle-probe-", dir=parent))
    except OSError as e:
        raise OutputError(f"--out {_shown(path)}: cannot be created in {_shown(parent)} "
                          f"({e.strerror or e})") from None


class FolderClaim:
    """A folder held by this process (:func:`claim`): its lock, released by :meth:`release`."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        """Let go of the folder's lock."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "FolderClaim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def claim(path: str | Path, *, files: tuple[str, ...] = FILES, overwrite: bool = False,
          strict: bool = True, clear: bool = True) -> FolderClaim:
    """Create, lock and check a command's folder, then remove its earlier ``files``.

    The lock (:data:`LOCK`, ``flock``, opened without following a link) makes a second
    command into the same folder stop at once; the folder is checked again under it
    (:func:`check_out_dir`), so every name of ``files`` is known replaceable before
    any is removed.

    Args:
        path, files, overwrite, strict: as for :func:`check_out_dir`.
        clear: remove the earlier ``files`` and the temporaries a kill left (``bench
            --only`` keeps its folder's files).

    Raises:
        OutputError: the folder is refused, locked by another command, or cannot be made.
    """
    p = check_out_dir(path, overwrite, strict, files)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd = os.open(p / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise OutputError(f"--out {_shown(path)}: {LOCK} is a symbolic link; not a folder of "
                              f"needle-dolfinx, never written into") from None
        raise OutputError(f"--out {_shown(path)}: cannot be created ({e.strerror or e})") from None
    held = FolderClaim(p, fd)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OutputError(f"--out {_shown(path)}: {LOCK} is not a regular file")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(f"--out {_shown(path)}: another run is writing into this folder "
                              f"(it holds {LOCK}); choose another folder") from None
        check_out_dir(p, overwrite, strict, files)  # again, now that no one else can write
        if clear:
            for name in files + FIELDS_WORK:
                (p / name).unlink(missing_ok=True)
            for tmp in list(p.glob(".*.tmp*")) + list(p.glob("run.json.*.tmp")) + [p / "fields.xdmf.tmp"]:
                tmp.unlink(missing_ok=True)  # a kill -9 inside a replacement
    except OutputError:
        held.release()
        raise
    except OSError as e:
        held.release()
        raise OutputError(f"--out {_shown(path)}: cannot be cleared ({e.strerror or e})") from None
    return held


_UMASK = os.umask(0o022)
os.umask(_UMASK)


def fresh(path: Path) -> tuple[int, str]:
    """A new file beside ``path`` (``O_EXCL``: never a link, never an old file), readable
    as a file created by ``open`` would be."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.fchmod(fd, 0o666 & ~_UMASK)
    return fd, tmp


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A fresh temporary name beside ``path`` to write (by any library); renamed onto
    ``path`` at the end of the block (a link there is replaced, not followed); removed if
    the block fails. The temporary keeps ``path``'s suffix (savefig, savez read it)."""
    path = Path(path)
    fd, tmp = fresh(path)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_file(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (:func:`replacing`)."""
    with replacing(path) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)


def create_stream(path: str | Path) -> TextIO:
    """A new text file at ``path`` to append to (a fresh file renamed into place first)."""
    path = Path(path)
    fd, tmp = fresh(path)
    try:
        os.replace(tmp, path)
    except OSError:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return os.fdopen(fd, "w", newline="")


def agree(comm, error: str | None) -> str | None:
    """The first rank's error if any rank has one, on every rank (collective).

    Args:
        comm: the run's communicator.
        error: this rank's error line, or None.

    Returns:
        None if no rank failed, else the error line of the lowest failing rank.
    """
    if comm.size == 1:
        return error
    from mpi4py import MPI
    with critical():
        first = comm.allreduce(comm.rank if error is not None else comm.size, op=MPI.MIN)
        if first == comm.size:
            return None
        return comm.bcast(error, root=first)


@contextlib.contextmanager
def agreed(comm) -> Iterator[None]:
    """An :class:`OutputError` of the block on any rank raised on every rank at its end
    (collective; other exceptions pass unagreed)."""
    error = None
    try:
        yield
    except OutputError as e:
        error = str(e)
    error = agree(comm, error)
    if error is not None:
        raise OutputError(error)


def os_error(path: Path, e: OSError) -> str:
    return f"results folder {_shown(path)}: {e.strerror or e} (errno {errno.errorcode.get(e.errno, e.errno)})"


def now() -> str:
    """The local time, ISO 8601 to the second."""
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.10g}"
