"""What a run needs of the machine, checked before any work: memory and writable folders.

The free memory and the address-space limit (``ulimit -v``) bound the mesh; the JIT cache
(``$XDG_CACHE_HOME/fenics``) and ``$TMPDIR`` (Open MPI's session files) must be writable.
Each is one line with the fix before meshing, not an error deep in the set-up. More in
docs/design.md, "Module notes".
"""
from __future__ import annotations

import math
import os
import resource
import tempfile
from pathlib import Path

from needle_dolfinx.inputs.files import shown

__all__ = ["BASE_ADDRESS_SPACE", "WORKER_BYTES", "free_memory", "address_space", "memory_limit",
           "jit_cache_dir", "environment_errors"]

#: Address space of a run's process before its mesh, bytes (measured: VmPeak 661 MiB for the
#: paper scene, 3.7e3 cells; 837 MiB at 5.9e4 cells).
BASE_ADDRESS_SPACE = 700 * 2 ** 20
#: Resident memory of one forward-run worker of ``fit`` besides its mesh, bytes (measured:
#: 250 MiB resident for the paper scene's process; workers of the puncture scene ~315 MB).
WORKER_BYTES = 320 * 2 ** 20


def free_memory() -> float:
    """Available memory, bytes (MemAvailable of /proc/meminfo; inf if unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return math.inf


def address_space() -> float:
    """The address-space limit of this process (``ulimit -v``, RLIMIT_AS), bytes; inf if none."""
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return math.inf if soft == resource.RLIM_INFINITY else float(soft)


def memory_limit() -> tuple[float, str]:
    """(bytes a run's mesh and solver may take, what sets that bound): the free memory, or
    the address-space limit less :data:`BASE_ADDRESS_SPACE` if that is smaller (may be
    negative: the libraries alone do not fit)."""
    free, room = free_memory(), address_space() - BASE_ADDRESS_SPACE
    if room < free:
        return room, (f"the address-space limit (ulimit -v) of {address_space() / 2 ** 20:.0f} MiB less "
                      f"the {BASE_ADDRESS_SPACE / 2 ** 20:.0f} MiB of DOLFINx and its libraries")
    return free, "this machine's free memory"


def jit_cache_dir() -> Path:
    """The folder DOLFINx compiles its forms into, as DOLFINx 0.5 finds it (without
    importing it): ``$XDG_CACHE_HOME/fenics``, default ``~/.cache/fenics``."""
    return Path(os.getenv("XDG_CACHE_HOME", default=str(Path.home() / ".cache"))) / "fenics"


def _unwritable(folder: Path, create: bool) -> str | None:
    """Why no file can be made in ``folder`` (created first with ``create``), or None: a
    file is made and removed there (permissions alone do not tell, e.g. for root under
    /proc)."""
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=folder, prefix=".needle-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        return e.strerror or str(e)
    return None


def environment_errors() -> list[str]:
    """What keeps DOLFINx and MPI from starting here (one line each, with the fix)."""
    errors = []
    tmp = os.environ.get("TMPDIR") or "/tmp"
    why = _unwritable(Path(tmp), create=False)
    if why:
        errors.append(f"TMPDIR={shown(tmp)}: {why} (Open MPI keeps its session files there); set TMPDIR "
                      f"to a writable folder, e.g. TMPDIR=/tmp")
    try:
        cache = jit_cache_dir()
    except RuntimeError:  # no HOME and no user entry
        cache = Path("~/.cache/fenics")
    why = _unwritable(cache, create=True)
    if why:
        errors.append(f"the JIT cache {shown(str(cache))} cannot be created ({why}; DOLFINx compiles its "
                      f"forms there); set XDG_CACHE_HOME to a writable folder, e.g. XDG_CACHE_HOME=/tmp/cache")
    return errors
