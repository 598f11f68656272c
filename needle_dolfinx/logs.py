"""Logging for the command line and the demos: one handler on the ``needle_dolfinx`` logger.

Messages go to stderr as ``needle-dolfinx: <message>`` (warnings and errors with their
level). Under MPI only rank 0 speaks below WARNING. The FFCx/cffi JIT noise is silenced
without switching off this package's own INFO messages (see :func:`silence_jit`).
"""
from __future__ import annotations

import logging
import sys

LOGGER_NAME = "needle_dolfinx"
log = logging.getLogger(LOGGER_NAME)


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.name == "py.warnings":  # "file:line: Category: text" and the source line: the first
            msg = msg.strip().split("\n", 1)[0]
        if record.levelno >= logging.WARNING:
            return f"needle-dolfinx: {record.levelname.lower()}: {msg}"
        return f"needle-dolfinx: {msg}"


class _TqdmHandler(logging.StreamHandler):
    """Writes through tqdm when a progress bar is open, so lines do not break the bar."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            from tqdm import tqdm
            if getattr(tqdm, "_instances", None):
                tqdm.write(self.format(record), file=self.stream)
                self.flush()
                return
        except Exception:  # pragma: no cover - tqdm missing or closing
            pass
        super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        """A closed stderr (EPIPE) or a full one: drop the message, never a traceback on
        the same broken stream, and never a stop of the run."""


def silence_jit() -> None:
    """Silence the JIT (FFCx, cffi, DOLFINx's C++ log); this package's INFO messages stay
    (see :func:`needle_dolfinx.compat.silence_jit`)."""
    from needle_dolfinx import compat
    compat.silence_jit()


def setup(quiet: bool = False, verbose: bool = False, rank: int = 0, jit: bool = True) -> logging.Logger:
    """Configure the package logger: INFO (DEBUG with ``verbose``, WARNING with ``quiet``,
    ERROR on ranks other than 0, whose warnings rank 0 gives once), one stderr handler, no
    propagation to the root logger; with ``jit`` also silence the JIT (this imports DOLFINx)."""
    level = logging.DEBUG if verbose else logging.INFO
    if quiet:
        level = logging.WARNING
    if rank != 0:
        level = logging.ERROR
    for h in list(log.handlers):
        log.removeHandler(h)
    handler = _TqdmHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    # ffcx turns Python warnings into records of "py.warnings" (captureWarnings): give
    # them this handler rather than the root's "WARNING:py.warnings:" format.
    pyw = logging.getLogger("py.warnings")
    for h in list(pyw.handlers):
        pyw.removeHandler(h)
    pyw.addHandler(handler)
    pyw.propagate = False
    if jit:
        silence_jit()
    return log
