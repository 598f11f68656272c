"""Stops that must wait: a signal's exception kept for the end of a section it must not cut.

The command line turns SIGINT, SIGTERM and SIGHUP into an exception raised in the main
thread (:class:`needle_dolfinx.cli.Interrupted`). Python raises it at whatever bytecode the
main thread is at, and two kinds of section must not be left half-way:

- a sequence of collective calls (an XDMF write and its close, an agreement of the ranks):
  one rank leaving it while the others go on would leave both waiting for ever;
- numba's compilation (and its loading of cached machine code). llvmlite hands the
  ownership of an LLVM object from Python to LLVM in two statements; an exception between
  them leaves an object that the garbage collector frees a second time ("free(): double
  free detected", SIGABRT) or a library without its compiled object ("no compiled object
  yet for <Library ...>").

Inside :func:`critical`, and while numba holds its compiler lock in the main thread
(:func:`hold_during_compilation`), :func:`deliver` keeps the stop; the end of the
outermost section raises it.

This module imports nothing of the package (the signal handler looks it up while other
modules may still be half imported).
"""
from __future__ import annotations

import contextlib
import threading

__all__ = ["critical", "deliver", "deliver_later", "checkpoint", "hold_during_compilation"]


class _Held:
    """The open sections of the main thread and the stop that waits for their end."""

    depth = 0
    pending: BaseException | None = None
    listener: object = None  # the numba listener, once registered


@contextlib.contextmanager
def critical():
    """Defer stops (:func:`deliver`) to the end of the block, where the outermost block
    raises the first one kept."""
    _Held.depth += 1
    try:
        yield
    finally:
        _leave()


def _leave() -> None:
    _Held.depth -= 1
    if _Held.depth == 0 and _Held.pending is not None:
        exc, _Held.pending = _Held.pending, None
        raise exc


def deliver(exc: BaseException) -> None:
    """Raise ``exc`` (a stop, from a signal handler) now, or keep it if a section is open."""
    if _Held.depth > 0:
        if _Held.pending is None:
            _Held.pending = exc
        return
    raise exc


def deliver_later(exc: BaseException) -> None:
    """Keep ``exc`` (a stop that could not be raised where it arrived: inside a finalizer)
    for the next :func:`checkpoint` or the end of a :func:`critical` block."""
    if _Held.pending is None:
        _Held.pending = exc


def checkpoint() -> None:
    """Raise a kept stop, if no section is open."""
    if _Held.depth == 0 and _Held.pending is not None:
        exc, _Held.pending = _Held.pending, None
        raise exc


def hold_during_compilation(numba_event) -> bool:
    """Make every hold of numba's global compiler lock by the main thread a section in
    which stops wait (compilations, loads from its on-disk cache, nested ones included).

    Args:
        numba_event: the module ``numba.core.event``.

    Returns:
        Whether the listener was registered now (False if it already was).

    Note:
        The kept stop is raised when the outermost hold ends, by numba's lock release
        (the lock itself released already): it comes out of the call that compiled, as
        if the signal had arrived just after it.
"""
    if _Held.listener is not None:
        return False

    class _CompilerLockHold(numba_event.Listener):
        def on_start(self, event) -> None:
            if threading.current_thread() is threading.main_thread():
                _Held.depth += 1

        def on_end(self, event) -> None:
            if threading.current_thread() is threading.main_thread():
                _leave()

    _Held.listener = _CompilerLockHold()
    numba_event.register("numba:compiler_lock", _Held.listener)
    return True
