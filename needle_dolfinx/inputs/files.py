"""Reading a user's files safely, and echoing what they hold in one short line.

Every file a command reads for a user goes through :func:`read_bytes`: regular files only
(a FIFO is refused without blocking, devices and ``/proc`` files too), at most a stated
size; error lines quote content only through :func:`excerpt` and values through
:func:`shown`. More in docs/design.md, "Module notes".
"""
from __future__ import annotations

import io
import os
import reprlib
import stat
from pathlib import Path

__all__ = ["FileError", "MAX_SCENE_BYTES", "MAX_DATA_BYTES", "read_bytes", "read_text", "excerpt", "printable",
           "shown"]

#: The largest scene file (TOML) read, bytes.
MAX_SCENE_BYTES = 1 << 20
#: The largest data file (a motion table, a recording, a results folder's time series or
#: snapshots) read, bytes: about 4e7 rows of a two-column table.
MAX_DATA_BYTES = 1 << 30

#: The kinds of files that are not regular, by their ``stat`` test.
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class FileError(ValueError):
    """A file that cannot be read as a user's input; one line naming it, never its content."""


def shown(value, limit: int = 60) -> str:
    """A repr of ``value`` for an error line: strings and other values cut to about
    ``limit`` characters, lists to their first 6 items and 3 levels of nesting.

    Never raises: an integer too long for ``repr`` (Python's digit limit) is described.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 200:
        return f"<an integer of about {int(value.bit_length() * 0.30103) + 1} digits>"
    r = reprlib.Repr()
    r.maxstring = r.maxother = r.maxlong = limit
    r.maxlevel = 3
    try:
        return r.repr(value)
    except (RecursionError, ValueError, MemoryError):
        return f"<a {type(value).__name__} too large to show>"


def printable(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters (``...`` after a cut), every character that is
    not printable (a newline, a control code, an escape) shown as ``?``."""
    clean = "".join(ch if ch.isprintable() else "?" for ch in text[:limit])
    return clean + ("..." if len(text) > limit else "")


def excerpt(text: str, limit: int = 40) -> str:
    """A file's content as a short quoted excerpt (:func:`printable`, quoted)."""
    clean = "".join(ch if ch.isprintable() else "?" for ch in text[:limit])
    return repr(clean) + ("..." if len(text) > limit else "")


def read_bytes(path: str | Path, what: str, limit: int = MAX_DATA_BYTES) -> bytes:
    """The whole content of a regular file of at most ``limit`` bytes.

    Args:
        path: the file (a symbolic link is followed to its target, which must be regular).
        what: what the file is, for messages (``recording``, ``scene file``, ...).
        limit: the largest size accepted, bytes.

    Returns:
        The bytes.

    Raises:
        FileError: the file is missing or unreadable, not a regular file, larger than
            ``limit``, or not as long as its size says (a file of /proc or /sys, or one
            written to while it is read). One line, no content.
    """
    name = f"{what} {shown(str(path))}"
    try:
        # O_NONBLOCK: opening a FIFO without a writer returns at once (it is refused below)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except FileNotFoundError:
        raise FileError(f"{name} not found") from None
    except OSError as e:
        raise FileError(f"{name} cannot be read ({e.strerror or e})") from None
    except ValueError:
        raise FileError(f"{name} cannot be read (a NUL byte in its path)") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = next((k for test, k in _KINDS if test(st.st_mode)), "not a regular file")
            raise FileError(f"{name} is {kind}, not a regular file")
        if st.st_size > limit:
            raise FileError(f"{name} has {st.st_size} bytes, more than the {limit} bytes a {what} may have")
        with io.open(fd, "rb", closefd=False) as f:
            data = f.read(st.st_size + 1)
    except OSError as e:
        raise FileError(f"{name} cannot be read ({e.strerror or e})") from None
    finally:
        os.close(fd)
    if len(data) != st.st_size:
        raise FileError(f"{name} is not an ordinary file: it says {st.st_size} bytes and holds "
                        f"{'more' if len(data) > st.st_size else 'fewer'} (a file of /proc or /sys, "
                        f"or one being written)")
    return data


def read_text(path: str | Path, what: str, limit: int = MAX_DATA_BYTES, encoding: str = "utf-8") -> str:
    """The content of a regular text file (:func:`read_bytes`), decoded.

    Raises:
        FileError: as :func:`read_bytes`; a file that holds NUL bytes (binary) or is not
            text in ``encoding``.
    """
    data = read_bytes(path, what, limit)
    if b"\0" in data:
        raise FileError(f"{what} {shown(str(path))} cannot be read: a binary file (it holds NUL bytes), "
                        f"not text")
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as e:
        raise FileError(f"{what} {shown(str(path))} cannot be read: not {encoding} text "
                        f"(byte {e.start})") from None
