"""The counter of open sections in which a stop must wait, and numba's compile hold on it.

Core keeps only what core code needs: llvmlite hands the ownership of an LLVM object from
Python to LLVM in two statements, and an exception between them frees it twice. A
simulation's step is a section (a stop must not land inside a compiled kernel). The stop
path of the application (:mod:`needle_dolfinx.signals`) opens sections on this counter,
keeps a stop while one is open and installs the hold (:func:`hold_during_compilation`)
before a command builds. This module imports nothing of the package.
"""
from __future__ import annotations

import functools
import threading
from typing import Callable, TypeVar

__all__ = ["enter", "leave", "deferring", "keep", "checkpoint", "hold_during_compilation"]

_F = TypeVar("_F", bound=Callable)


class _Held:
    """The open sections of the main thread and the stop that waits for their end."""

    depth = 0
    pending: BaseException | None = None
    listener: object = None  # the numba listener, once registered


def enter() -> None:
    """Open a section."""
    _Held.depth += 1


def leave() -> None:
    """Close a section; the end of the outermost raises the stop kept, if any."""
    _Held.depth -= 1
    if _Held.depth == 0 and _Held.pending is not None:
        exc, _Held.pending = _Held.pending, None
        raise exc


def deferring(fn: _F) -> _F:
    """``fn`` as a section: a stop that arrives during a call is raised when it returns."""
    @functools.wraps(fn)
    def call(*args, **kwargs):
        enter()
        try:
            return fn(*args, **kwargs)
        finally:
            leave()
    return call  # type: ignore[return-value]


def keep(exc: BaseException, always: bool = False) -> bool:
    """Keep ``exc`` for the end of the open sections (or, with ``always``, for the next
    :func:`checkpoint`); returns whether it was kept (False: no section is open)."""
    if _Held.depth > 0 or always:
        if _Held.pending is None:
            _Held.pending = exc
        return True
    return False


def checkpoint() -> None:
    """Raise a kept stop, if no section is open."""
    if _Held.depth == 0 and _Held.pending is not None:
        exc, _Held.pending = _Held.pending, None
        raise exc


def hold_during_compilation(numba_event) -> bool:
    """Make every hold of numba's global compiler lock by the main thread a section
    (compilations, loads from its on-disk cache, nested ones included).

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
                enter()

        def on_end(self, event) -> None:
            if threading.current_thread() is threading.main_thread():
                leave()

    _Held.listener = _CompilerLockHold()
    numba_event.register("numba:compiler_lock", _Held.listener)
    return True
