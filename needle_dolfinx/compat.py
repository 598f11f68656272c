"""Every call whose name or signature depends on the DOLFINx version, in one place.

Written for DOLFINx 0.5.2 (Debian 12). Moving to a newer DOLFINx should touch only
this file; the table in the DOLFINx notes lists the renames (0.7: ``bb_tree``,
``compute_collisions_points``, ``functionspace``, ``vtk_mesh``, ``default_scalar_type``;
0.8: ``x.petsc_vec``; 0.10: ``io.gmsh``, ``diag=``, ``create_vector(V)``).
"""
from __future__ import annotations

import fcntl
import functools
import hashlib
import logging
import os
import signal
import threading
from pathlib import Path

import numpy as np
import ufl
from petsc4py import PETSc

import dolfinx
import dolfinx.fem.petsc  # noqa: F401  (explicit import needed from 0.7 on)
from dolfinx import fem, geometry, plot


def _keeping_sigint(importer):
    """Run ``importer()`` with the SIGINT handler kept: gmsh's module (4.8) sets SIGINT to
    the default action at import, so that a Ctrl-C would kill the process at once and
    leave its run.json saying ``running``; and each ``gmsh.finalize()`` sets it back to
    the handler of import time (and raises outside the main thread), so that is switched
    off too (``gmsh.oldsig``)."""
    main = threading.current_thread() is threading.main_thread()
    handler = signal.getsignal(signal.SIGINT) if main else None
    try:
        return importer()
    finally:
        if handler is not None and signal.getsignal(signal.SIGINT) is not handler:
            signal.signal(signal.SIGINT, handler)


def _import_gmsh():
    import gmsh as _gmsh
    from dolfinx.io import gmshio as _gmshio
    _gmsh.oldsig = None  # finalize() leaves SIGINT alone
    return _gmsh, _gmshio


gmsh, gmshio = _keeping_sigint(_import_gmsh)

ScalarType = PETSc.ScalarType
DOLFINX_VERSION = dolfinx.__version__


def _below_warning_dropped(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.WARNING


def silence_jit() -> None:
    """Silence the FFCx/cffi JIT's INFO output and DOLFINx's C++ log.

    cffi builds the JIT modules with distutils, which logs "running build_ext", the
    compiler lines etc. at INFO straight on the root logger, through the handler that
    ffcx installs with basicConfig (so a root setLevel is not enough: distutils lowers
    it). A filter on the root logger drops those records; other loggers (this package's)
    keep their INFO messages, which ``logging.disable(logging.INFO)`` would also mute.
    """
    root = logging.getLogger()
    if _below_warning_dropped not in root.filters:
        root.addFilter(_below_warning_dropped)
    for name in ("ffcx", "UFL", "UFL_LEGACY"):
        logging.getLogger(name).setLevel(logging.WARNING)
    dolfinx.log.set_log_level(dolfinx.log.LogLevel.WARNING)


def jit_cache_dir() -> Path:
    """The folder of DOLFINx's JIT modules (``$XDG_CACHE_HOME/fenics`` by default)."""
    from dolfinx import jit
    return Path(jit.get_parameters()["cache_dir"])


#: Seconds after which a claimed JIT module that was never built, and whose claim has no
#: owner's lock (:data:`JIT_OWNER`), is taken for an orphan (the largest compilation of this
#: package's forms takes seconds).
STALE_JIT_S = 600.0
#: The lock file beside a JIT module's claim (``<module>.c``): the process that compiles the
#: module holds ``flock`` on it for the compilation, and the kernel lets go when that process
#: dies, so a claim whose owner's lock is free is an orphan at once (a ``kill -9`` inside the
#: compilation), whatever its age.
JIT_OWNER = ".c.owner"
#: The owner's locks this process holds, by module name (see :func:`_claiming`).
_JIT_CLAIMS: dict[str, int] = {}


def _claiming(get_cached_module):
    """FFCx's ``get_cached_module`` with the owner's lock: take it before claiming; a claim
    found without ``.c.cached`` whose lock is free (its owner died) is marked failed and
    claimed afresh; a lock held by a live process is waited on until that process lets go
    (FFCx's own wait gives up after ``timeout`` s, shorter than a large form's compilation on
    a loaded machine), and the module it built is then loaded."""
    def claim(module_name, object_names, cache_dir, timeout):
        folder = Path(cache_dir)
        folder.mkdir(parents=True, exist_ok=True)
        c = folder / f"{module_name}.c"
        owner = folder / f"{module_name}{JIT_OWNER}"
        known = owner.exists()  # a claim of a process that took the lock
        fd = os.open(owner, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # a live process compiles it: its death or its end frees the lock
            known = True
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
            except BaseException:
                os.close(fd)
                raise
        try:
            cached = c.with_suffix(".c.cached").exists()
            if known and c.exists() and not cached:
                os.replace(c, c.with_suffix(".c.failed"))  # its compiler died inside the compilation
            elif cached and not c.exists():  # built, its claim renamed since: FFCx would rebuild
                c.touch()                    # and fail on the existing .c.cached
            objects, module = get_cached_module(module_name, object_names, cache_dir, timeout)
        except BaseException:
            os.close(fd)
            raise
        if objects is not None:
            os.close(fd)  # built already
        else:
            _JIT_CLAIMS[module_name] = fd  # held until the compilation ends (_releasing)
        return objects, module
    claim.needle_owner = True
    return claim


def _releasing(compile_objects):
    """FFCx's ``_compile_objects`` letting go of the module's owner's lock when it ends."""
    def compile_(decl, ufl_objects, object_names, module_name, *args, **kwargs):
        try:
            return compile_objects(decl, ufl_objects, object_names, module_name, *args, **kwargs)
        finally:
            fd = _JIT_CLAIMS.pop(module_name, None)
            if fd is not None:
                os.close(fd)
    return compile_


def _own_jit_claims() -> None:
    """Install the owner's locks in FFCx 0.5's JIT (once a process)."""
    from ffcx.codegeneration import jit
    if getattr(jit.get_cached_module, "needle_owner", False):
        return
    jit.get_cached_module = _claiming(jit.get_cached_module)
    jit._compile_objects = _releasing(jit._compile_objects)


_own_jit_claims()


def release_unfinished_jit(since: float, cache_dir: Path | None = None) -> list[Path]:
    """Mark as failed the JIT modules whose compilation was stopped in this process.

    FFCx 0.5 claims a module by creating ``<module>.c`` and marks it built with
    ``<module>.c.cached``; a later process that finds the one without the other waits
    ``timeout`` (10) s for it and then raises ``TimeoutError``. A compilation that raises an
    ``Exception`` renames the ``.c`` to ``.c.failed`` (so the next process compiles
    afresh), but a stop (Ctrl-C, SIGTERM: a ``BaseException``) leaves it: every later run
    would then wait and fail. This does that renaming for the ``.c`` files without their
    ``.c.cached`` written since ``since``: call it when a run was stopped.

    Args:
        since: a time (``time.time()``) before the process's first compilation.
        cache_dir: the JIT cache (default :func:`jit_cache_dir`).

    Returns:
        The ``.c`` files renamed.
    """
    # a stop can land before the compilation's own ``finally`` lets go of its claim: this
    # process's locks would read as a live compiler's and keep the claim (the next run waits)
    for name in list(_JIT_CLAIMS):
        os.close(_JIT_CLAIMS.pop(name))
    return _mark_failed(cache_dir, lambda mtime: mtime >= since - 1.0)


def release_stale_jit(older_than: float = STALE_JIT_S, cache_dir: Path | None = None) -> list[Path]:
    """Mark as failed the JIT modules claimed over ``older_than`` s ago, never built, and
    claimed without the owner's lock of this package (:data:`JIT_OWNER`).

    They were left by another program stopped inside FFCx's compilation (this package's own
    claims are released by their owner's death, :func:`_claiming`); without this, every run
    that needs one waits 10 s and fails with ``TimeoutError``.

    Args:
        older_than: the age in seconds of a claim taken for an orphan.
        cache_dir: the JIT cache (default :func:`jit_cache_dir`).

    Returns:
        The ``.c`` files renamed.
    """
    import time
    now = time.time()
    folder = Path(cache_dir) if cache_dir is not None else jit_cache_dir()
    return _mark_failed(folder, lambda mtime: now - mtime > older_than,
                        skip=lambda c: c.with_name(c.name[:-2] + JIT_OWNER).exists())


def _mark_failed(cache_dir: Path | None, claimed, skip=lambda c: False) -> list[Path]:
    """Rename to ``.c.failed`` each ``.c`` without ``.c.cached`` whose mtime ``claimed``
    selects (and that ``skip`` does not), unless a live process compiles it (its owner's lock
    held: renamed under it, its ``.c.cached`` would then stand without a claim)."""
    folder = Path(cache_dir) if cache_dir is not None else jit_cache_dir()
    done = []
    for c in sorted(folder.glob("*.c")):
        try:
            if (c.with_suffix(".c.cached").exists() or skip(c) or not claimed(c.stat().st_mtime)
                    or _compiling(c)):
                continue
            os.replace(c, c.with_suffix(".c.failed"))
        except OSError:  # gone meanwhile (another process's own cleanup)
            continue
        done.append(c)
    return done


def _compiling(c: Path) -> bool:
    """Whether a live process holds the owner's lock of the claim ``c`` (it is compiling)."""
    try:
        fd = os.open(c.with_name(c.name[:-2] + JIT_OWNER), os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def silence_hdf5() -> bool:
    """Switch off HDF5's automatic printing of its error stack (dozens of ``HDF5-DIAG``
    lines on stderr for one failed write, e.g. on a full disk); DOLFINx still raises.

    Looks up the HDF5 library that DOLFINx loaded (libhdf5*.so in this process's maps) and
    calls ``H5Eset_auto2(H5E_DEFAULT, NULL, NULL)`` there. Returns whether it did.
    """
    import ctypes
    try:
        with open("/proc/self/maps") as f:
            libs = sorted({line.split()[-1] for line in f if "libhdf5" in line and ".so" in line
                           and "_hl" not in line and "_cpp" not in line})
    except OSError:
        return False
    done = False
    for lib in libs:
        try:
            h5 = ctypes.CDLL(lib)
            h5.H5Eset_auto2.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p]
            done = h5.H5Eset_auto2(0, None, None) >= 0 or done  # H5E_DEFAULT is 0
        except (OSError, AttributeError):
            continue
    return done


def vector_space(msh, degree: int = 1):
    """Vector Lagrange space of the mesh's geometric dimension."""
    return fem.VectorFunctionSpace(msh, ("Lagrange", degree))


def model_to_mesh(model, comm, rank: int = 0, gdim: int = 2):
    """gmsh model -> (mesh, cell_tags, facet_tags)."""
    msh, ct, ft = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return msh, ct, ft


def bb_tree(msh, dim: int, entities=None):
    """Bounding-box tree of entities (all local entities, ghosts included, by default)."""
    if entities is None:
        return geometry.BoundingBoxTree(msh, dim)
    return geometry.BoundingBoxTree(msh, dim, entities)


def colliding_cells(msh, tree, points: np.ndarray):
    """AdjacencyList of the cells that contain each point (N, 3)."""
    cand = geometry.compute_collisions(tree, points)
    return geometry.compute_colliding_cells(msh, cand, points)


def petsc_vec(u: fem.Function) -> PETSc.Vec:
    """The PETSc vector that shares memory with ``u.x.array``."""
    return u.vector


def geometry_dofmap(msh) -> np.ndarray:
    """Geometry node ids per cell as a 2D array (ncells_local, nodes_per_cell)."""
    dm = msh.geometry.dofmap
    return dm.array.reshape(-1, dm.links(0).size)


def dofmap_array(V) -> np.ndarray:
    """Dof blocks per cell as a 2D array (ncells_local, dofs_per_cell)."""
    lst = V.dofmap.list
    return lst.array.reshape(-1, lst.links(0).size)


def assemble_matrix(form, bcs=(), diagonal: float = 1.0) -> PETSc.Mat:
    """Assemble and finalize a bilinear form."""
    A = fem.petsc.assemble_matrix(form, bcs=list(bcs), diagonal=diagonal)
    A.assemble()
    return A


def create_vector(form) -> PETSc.Vec:
    """A PETSc vector laid out like the linear form's test space."""
    return fem.petsc.create_vector(form)


@functools.lru_cache(maxsize=1)
def _cpu_key() -> str:
    """A short hash of this CPU's model and instruction-set flags ("" where unknown)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return ""
    info = [ln for ln in lines if ln.startswith(("model name", "flags"))][:2]
    return hashlib.sha1("\n".join(info).encode()).hexdigest()[:12]


def _native_flags() -> list[str]:
    """gcc's flags for this CPU: ``-O3 -march=native`` (vectorized) and ``-fno-math-errno``
    (libm calls that set no errno are pure: gcc computes a repeated exp, log or pow of the
    same value once; no value changes but by the order of FMA contractions)."""
    return ["-O3", "-march=native", "-fno-math-errno", f"-DNEEDLE_CPU_{_cpu_key() or 'unknown'}"]


def native_form(form: ufl.Form) -> fem.FormMetaClass:
    """The compiled form with :func:`_native_flags` (vectorized for this CPU).

    The JIT cache is keyed by the options, not the CPU: a define naming the CPU keeps a
    cache shared by different machines (a cluster's home) from loading another's code.
    """
    return fem.form(form, jit_params={"cffi_extra_compile_args": _native_flags()})


def native_expression(expr, points: np.ndarray) -> fem.Expression:
    """The compiled Expression at reference ``points`` with :func:`_native_flags`."""
    return fem.Expression(expr, points, jit_params={"cffi_extra_compile_args": _native_flags()})


def assemble_vector(form) -> PETSc.Vec:
    """Assemble a linear form, ghost contributions sent to their owners."""
    b = fem.petsc.assemble_vector(form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return b


def vtk_mesh(V):
    """(topology, cell_types, x) of a function space for VTK-style plotting."""
    return plot.create_vtk_mesh(V)


def squared_distance(msh, dim: int, entities: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Squared distance (GJK) from each point (N, 3) to the matching entity (N,) of dimension dim."""
    return geometry.squared_distance(msh, dim, np.asarray(entities, dtype=np.int32), points)  # type: ignore[arg-type]


def entity_coordinates(msh, dim: int, entities: np.ndarray) -> np.ndarray:
    """Vertex coordinates of local entities of dimension dim, (N, dim + 1, 3), as the mesh
    holds them (P1 geometry)."""
    msh.topology.create_connectivity(dim, 0)
    geo = dolfinx.cpp.mesh.entities_to_geometry(getattr(msh, "_mesh", msh), dim,
                                                np.asarray(entities, dtype=np.int32), False)
    return msh.geometry.x[np.asarray(geo).reshape(len(entities), -1)]


def assemble_matrix_into(A: PETSc.Mat, form, bcs=(), diagonal: float = 1.0) -> PETSc.Mat:
    """Re-assemble a bilinear form into an existing matrix (same sparsity), finalized.

    The next KSP solve with A refactorizes it (a new numeric factorization).
    """
    A.zeroEntries()
    fem.petsc.assemble_matrix(A, form, bcs=list(bcs), diagonal=diagonal)  # type: ignore[misc]
    A.assemble()
    return A


def assemble_vector_into(b: PETSc.Vec, form) -> PETSc.Vec:
    """Assemble a linear form into an existing vector: zeroed, ghosts sent to the owners."""
    with b.localForm() as bl:
        bl.set(0.0)
    fem.petsc.assemble_vector(b, form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return b


def quadrature_space(msh, shape: tuple, degree: int):
    """A space of tensors of ``shape`` at the points of the default quadrature rule of
    ``degree`` (a form that reads it must integrate with that degree)."""
    el = ufl.TensorElement("Quadrature", msh.ufl_cell(), degree, shape=shape, quad_scheme="default")
    return fem.FunctionSpace(msh, el)


def quadrature_points(msh, degree: int) -> np.ndarray:
    """Reference points of the default quadrature rule of ``degree`` on the mesh's cell
    (FFCx's, so that an Expression there fills a :func:`quadrature_space`)."""
    import basix
    cell = basix.cell.string_to_type(msh.topology.cell_name())
    return basix.make_quadrature(cell, degree)[0]


class PointwiseFill:
    """One Expression of the concatenated components of ``fns`` (point-wise spaces on the
    same points: DG0 at its midpoint, or one quadrature space), evaluated on every local
    cell, ghosts included, and split into them; the cells, the values' buffer and each
    function's dof positions are set up once.

    Args:
        fns: the Functions, in the order of the expression's components.
        expr: the compiled Expression.
    """

    def __init__(self, fns, expr: fem.Expression) -> None:
        V = fns[0].function_space
        imap = V.mesh.topology.index_map(V.mesh.topology.dim)
        self.expr = expr
        self.cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        self.values = np.zeros((self.cells.size, expr.X().shape[0] * expr.value_size), dtype=expr.dtype)
        npts = dofmap_array(V).shape[1]
        self._shape = (self.cells.size, npts, -1)
        self._split = []
        at = 0
        for fn in fns:
            bs = fn.function_space.dofmap.index_map_bs
            dofs = dofmap_array(fn.function_space).ravel().copy()
            ordered = np.array_equal(dofs, np.arange(dofs.size)) and fn.x.array.size == dofs.size * bs
            # the points in the cells' order (DG0): a strided copy in place of a scatter
            self._split.append((fn.x.array.reshape(-1, bs), slice(None) if ordered else dofs,
                                slice(at, at + bs), bs))
            at += bs

    def __call__(self) -> None:
        """Evaluate and write every function (each value computed before any is written)."""
        self.expr.eval(self.cells, self.values)
        values = self.values.reshape(self._shape)
        for target, dofs, cols, bs in self._split:
            target[dofs] = values[:, :, cols].reshape(-1, bs)


def interpolate_expression(fn: fem.Function, expr: fem.Expression) -> None:
    """fn ← expr at fn's points: its interpolation points, or the quadrature points of a
    :func:`quadrature_space` (which 0.5.2's ``interpolate`` does not take); ghosts included."""
    if fn.function_space.ufl_element().family() != "Quadrature":
        fn.interpolate(expr)
        return
    V = fn.function_space
    imap = V.mesh.topology.index_map(V.mesh.topology.dim)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    bs = V.dofmap.index_map_bs
    values = expr.eval(cells)
    fn.x.array.reshape(-1, bs)[dofmap_array(V).ravel()] = values.reshape(-1, bs)


class PackedForm:
    """A linear form's packed coefficients and constants, kept between assemblies.

    dolfinx packs every coefficient of a form into a per-cell array at each assembly; in a
    Newton iteration only the unknown changes. :meth:`refresh` packs everything (once a
    step), :meth:`update` rewrites the columns of ``changing`` alone (P1/P2 Lagrange:
    no dof transformations), :meth:`assemble_into` assembles with them.

    Args:
        form: a compiled linear form over cells (no facet integrals).
        changing: the Function whose values change between assemblies.
    """

    def __init__(self, form, changing: fem.Function) -> None:
        self.form = form
        self._fn = changing
        coefficients = list(form.coefficients)
        ids = [c is changing._cpp_object for c in coefficients]
        offsets = np.cumsum([0] + [c.function_space.element.space_dimension for c in coefficients])
        self._cols = None
        if any(ids):
            k = ids.index(True)
            self._cols = slice(int(offsets[k]), int(offsets[k + 1]))
        V = changing.function_space
        self._bs = V.dofmap.index_map_bs
        self._dofs = dofmap_array(V)
        self.refresh()

    def refresh(self) -> None:
        """Pack every coefficient and constant (after the state or the parameters changed)."""
        self.coeffs = fem.assemble.pack_coefficients(self.form)
        self.consts = fem.assemble.pack_constants(self.form)
        if not hasattr(self, "_index"):  # the cells' unrolled dofs and a buffer, once
            bs, dofs = self._bs, self._dofs
            self._index = {key: (dofs[:arr.shape[0], :, None] * bs + np.arange(bs)).reshape(arr.shape[0], -1)
                           for key, arr in self.coeffs.items()}
            self._buf = {key: np.empty(idx.shape) for key, idx in self._index.items()}

    def update(self) -> None:
        """Repack the values of ``changing`` only."""
        if self._cols is None:
            return
        flat = self._fn.x.array
        for key, arr in self.coeffs.items():
            buf = self._buf[key]
            np.take(flat, self._index[key], out=buf)
            arr[:, self._cols] = buf

    def assemble_into(self, b: PETSc.Vec) -> PETSc.Vec:
        """Assemble into b (zeroed first, ghosts sent to the owners) with the packed values."""
        with b.localForm() as bl:
            bl.set(0.0)
        fem.petsc.assemble_vector(b, self.form, constants=self.consts, coeffs=self.coeffs)  # type: ignore[misc]
        if b.comm.size > 1:  # one process: no ghosts to send
            b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return b
