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


def _root_jit_filter(record: logging.LogRecord) -> bool:
    # distutils (used by cffi to build the JIT modules) logs "running build_ext", the
    # compiler command lines etc. at INFO directly on the root logger, through the
    # handler ffcx installs with basicConfig; drop those, keep warnings and errors.
    return record.levelno >= logging.WARNING


def silence_jit() -> None:
    """Silence the JIT (FFCx, cffi, DOLFINx's C++ log) but keep this package's logging.

    :func:`needle_dolfinx.compat.silence_jit` does it with ``logging.disable(INFO)``,
    which also mutes every INFO message of this package; here the global switch is
    turned back off and the JIT's root-logger INFO records are filtered instead.
    Call it again after anything that calls ``compat.silence_jit`` (``Simulation``).
    """
    from needle_dolfinx import compat
    compat.silence_jit()
    logging.disable(logging.NOTSET)
    root = logging.getLogger()
    if _root_jit_filter not in root.filters:
        root.addFilter(_root_jit_filter)
    for name in ("ffcx", "UFL", "UFL_LEGACY", "FFC"):
        logging.getLogger(name).setLevel(logging.WARNING)


def setup(quiet: bool = False, verbose: bool = False, rank: int = 0) -> logging.Logger:
    """Configure the package logger: INFO (DEBUG with ``verbose``, WARNING with ``quiet``
    or on ranks other than 0), one stderr handler, no propagation to the root logger."""
    level = logging.DEBUG if verbose else logging.INFO
    if quiet or rank != 0:
        level = logging.WARNING
    for h in list(log.handlers):
        log.removeHandler(h)
    handler = _TqdmHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    silence_jit()
    return log
