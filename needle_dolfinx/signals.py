"""The one stop path of every command: stop signals, closed streams, deferred sections,
the watchdog and the policy of worker processes.

More in docs/design.md, "Module notes", `needle_dolfinx.signals`.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from typing import Callable, Iterator

from needle_dolfinx import stops

__all__ = ["STOP_SIGNALS", "STOP_GRACE", "Interrupted", "StopWatch", "critical", "deliver", "deliver_later",
           "checkpoint", "hold_compilations", "recording", "watchdog", "stop_inside", "signal_name",
           "streams_to_devnull", "worker_init", "say"]

#: The signals that stop a command (SIGXCPU: the soft CPU-time limit; SIGQUIT: Ctrl-\).
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGXCPU", "SIGUSR1", "SIGUSR2")
#: Seconds between a stop signal and the watcher's own record of it, if the main thread
#: has not recorded it by then (mpirun sends SIGKILL 1 s after its SIGTERM).
STOP_GRACE = 0.5


class Interrupted(KeyboardInterrupt):
    """A stop signal, raised in the main thread; ``signal_name`` says which."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


def signal_name(e: BaseException) -> str:
    """The stop's signal as run.json and the messages name it."""
    return getattr(e, "signal_name", None) or "the user (SIGINT)"


# -- deferred sections (on core's counter, which numba's compile hold shares) ---------------
@contextlib.contextmanager
def critical() -> Iterator[None]:
    """Defer stops (:func:`deliver`) to the end of the block, where the outermost block
    raises the first one kept."""
    stops.enter()
    try:
        yield
    finally:
        stops.leave()


def deliver(exc: BaseException) -> None:
    """Raise ``exc`` (a stop, from a signal handler) now, or keep it if a section is open."""
    if stops.keep(exc):
        return
    raise exc


def deliver_later(exc: BaseException) -> None:
    """Keep ``exc`` (a stop that could not be raised where it arrived: inside a finalizer)
    for the next :func:`checkpoint` or the end of a :func:`critical` block."""
    stops.keep(exc, always=True)


def checkpoint() -> None:
    """Raise a kept stop, if no section is open."""
    stops.checkpoint()


def hold_compilations() -> None:
    """Make numba's compilations sections in which stops wait (installed by the commands
    before they build: llvmlite must not be cut half-way, see docs/design.md "Stops")."""
    if os.environ.get("NEEDLE_JIT", "1") == "0":
        return
    try:
        import numba.core.event
    except ImportError:  # no numba: nothing is compiled
        return
    stops.hold_during_compilation(numba.core.event)


def stop_inside(err: BaseException) -> KeyboardInterrupt | None:
    """The stop (a KeyboardInterrupt) that ``err`` wraps, if any: a handler's exception
    raised while numba's compiled code runs comes out as a SystemError whose context is
    the stop; the command is then interrupted, not failed."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


# -- the watcher -----------------------------------------------------------------------------
#: What to record if the watcher must end the process: callables (status, error) -> bool.
_RECORDERS: list[Callable[[str, str], bool]] = []


@contextlib.contextmanager
def recording(record: Callable[[str, str], bool]) -> Iterator[None]:
    """Let the stop watcher call ``record(status, error)`` during the block (a runner's or a
    fit's record of a stop the main thread could not reach)."""
    _RECORDERS.append(record)
    try:
        yield
    finally:
        _RECORDERS.remove(record)


def _rank() -> int:
    """This process's MPI rank, from the launcher's environment (without starting MPI)."""
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 0


def say(line: str, any_rank: bool = False) -> None:
    """One line on stderr (rank 0 only, unless ``any_rank``); a closed stderr is not an error."""
    if _rank() != 0 and not any_rank:
        return
    try:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
    except (OSError, ValueError, AttributeError):
        pass


def _unraisable(unraisable) -> None:
    """A stop raised where Python cannot propagate it (a ``__del__``, a weakref or C
    callback: llvmlite's finalizers while numba compiles) is kept for the next checkpoint
    instead of printed as "Exception ignored" and lost."""
    exc = unraisable.exc_value
    if not isinstance(exc, Interrupted):
        _unraisable.previous(unraisable)  # type: ignore[attr-defined]
        return
    deliver_later(exc)


_unraisable.previous = sys.unraisablehook  # type: ignore[attr-defined]


class StopWatch:
    """Stop signals to exceptions in the main thread, and a watcher for when it is busy.

    Python runs a signal handler only between bytecodes of the main thread; inside a long
    call of C (gmsh meshing, an MPI call waiting for a rank that has gone) it waits. The C
    handler also writes the signal number to a pipe (``signal.set_wakeup_fd``): a daemon
    thread reads it and, if the main thread has not recorded the stop within
    :data:`STOP_GRACE` s, has the recorders (:func:`recording`) write it and ends the
    process with ``exit_code``.

    Args:
        exit_code: the watcher's exit code (130).
        prog: the program name of its one line.
    """

    def __init__(self, exit_code: int = 130, prog: str = "needle-dolfinx") -> None:
        self.signal: str | None = None
        self.exit_code, self.prog = exit_code, prog
        self.done = threading.Event()
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._r, self._w = r, w
        self._names = {int(getattr(signal, name)): name for name in STOP_SIGNALS}
        self._handlers = {name: signal.signal(getattr(signal, name), self._handler) for name in STOP_SIGNALS}
        self._wakeup = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        if sys.unraisablehook is not _unraisable:
            _unraisable.previous = sys.unraisablehook  # type: ignore[attr-defined]
            sys.unraisablehook = _unraisable
        self._thread = threading.Thread(target=self._watch, name="needle-stop-watch", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """The command is over: the handlers and wake-up fd it replaced back, the watcher
        woken and ended, the pipe closed."""
        self.done.set()
        signal.set_wakeup_fd(self._wakeup)
        for name, h in self._handlers.items():
            signal.signal(getattr(signal, name), h if h is not None else signal.SIG_DFL)
        try:
            os.write(self._w, b"\0")  # wakes the watcher; it sees done and returns
        except OSError:
            pass
        self._thread.join(timeout=1.0)
        if not self._thread.is_alive():
            os.close(self._r)
        os.close(self._w)

    def _handler(self, signum, frame):
        name = self._names.get(signum, "a signal")  # a dict, not the enum's Python-level lookup
        if self.signal is None:
            self.signal = name
        deliver(Interrupted(name))  # raised now, or after a step, collective calls or a compilation

    def _watch(self) -> None:
        while True:
            try:
                data = os.read(self._r, 16)
            except OSError:
                return
            if not data:
                return
            if self.done.wait(STOP_GRACE):
                return
            name = signal.Signals(data[-1]).name if data[-1] in signal.valid_signals() else "a signal"
            for record in list(_RECORDERS):
                record("interrupted", f"interrupted by {name} (recorded by the watcher: the process "
                                      f"was inside a call that could not be stopped)")
            say(f"{self.prog}: interrupted by {name}")
            os._exit(self.exit_code)


# -- streams ---------------------------------------------------------------------------------
def streams_to_devnull() -> None:
    """A closed stdin, stdout or stderr (``2>&-``) becomes /dev/null before any file is
    opened (else the next file opened would take its number and C libraries' messages
    would land in it), and Python's stream on it a silent one: a closed stream only
    silences the messages."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            opened = os.open(os.devnull, os.O_RDWR)
            if opened != fd:
                os.dup2(opened, fd)
                os.close(opened)
    for name, mode in (("stdin", "r"), ("stdout", "w"), ("stderr", "w")):
        if getattr(sys, name) is None:
            setattr(sys, name, open(os.devnull, mode))


# -- the watchdog ------------------------------------------------------------------------------
_WATCHDOG = r"""
import datetime, json, os, stat, sys, tempfile
path, who = sys.argv[1], sys.argv[2]
if sys.stdin.buffer.read().endswith(b"done\n"):
    sys.exit(0)
try:
    if not stat.S_ISREG(os.lstat(path).st_mode):
        sys.exit(0)
    with open(path) as f:
        info = json.load(f)
except (OSError, ValueError):
    sys.exit(0)
if not isinstance(info, dict) or info.get("status") != "running":
    sys.exit(0)
info["status"] = "failed"
info["error"] = (who + " ended without recording why (killed by SIGKILL, a native abort or the "
                 "CPU-time limit); recorded by its watchdog")
info["finished"] = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
d = os.path.dirname(path) or "."
fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp.json", dir=d)
with os.fdopen(fd, "w") as f:
    f.write(json.dumps(info, indent=2) + "\n")
os.chmod(tmp, 0o644)
os.replace(tmp, path)
"""


@contextlib.contextmanager
def watchdog(record, comm=None) -> Iterator[None]:
    """A small process that marks the JSON ``record`` ``failed`` if this process ends
    inside the block without changing its ``running`` status (kill -9, a native abort,
    ``ulimit -t``); one a rank, so that under MPI the rank that died is the one recorded
    (the others are then stopped by the launcher). It reads a pipe from this process: a
    clean end of the block writes ``done`` first, a death closes it bare."""
    who = "the process" if comm is None or comm.size == 1 else f"rank {comm.rank}"
    r, w = os.pipe()
    try:
        proc = subprocess.Popen([sys.executable, "-I", "-c", _WATCHDOG, os.fspath(record), who], stdin=r,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:  # no process to spare: the block runs unwatched
        os.close(r)
        os.close(w)
        yield
        return
    os.close(r)
    try:
        yield
    finally:
        try:
            os.write(w, b"done\n")
        except OSError:
            pass
        os.close(w)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


# -- worker processes --------------------------------------------------------------------------
def worker_init() -> None:
    """The policy of a command's worker processes: Ctrl-C and a hang-up reach the whole
    process group, but only the command stops (and ends its workers); a worker dies with
    its parent (``PR_SET_PDEATHSIG``), so a kill -9 of the command leaves no worker."""
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(sig, signal.SIG_IGN)
    parent = os.getppid()
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # not Linux: the pool's own checks remain
        return
    if os.getppid() != parent:  # the parent died before the death signal was set
        os._exit(1)
