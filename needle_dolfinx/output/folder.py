"""The results folder of a run, written as the run goes (:class:`ResultsFolder`).

What it holds, and when each file is written, is listed in the README ("Outputs"). Rank 0
writes every file except the XDMF pair; the field file is closed after every output
time, so ``fields.h5`` is readable up to the last output written before any stop.
"""
from __future__ import annotations

import json
import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from needle_dolfinx import __version__
from needle_dolfinx.output.guard import (FIELDS_WORK, FILES, FolderClaim, OutputError, agreed, claim,
                                         create_stream, fmt, fresh, os_error, replacing, write_file)
from needle_dolfinx.signals import critical

__all__ = ["INFO_INTERVAL", "SEPARATION", "RunInfo", "ResultsFolder", "needle_xdmf"]

#: Seconds between two rewrites of run.json during a run.
INFO_INTERVAL = 2.0


@dataclass
class RunInfo:
    """What run.json records."""

    status: str = "running"
    scene: str = ""
    scene_file: str | None = None
    command: list = field(default_factory=list)
    started: str = ""
    finished: str | None = None
    wall_time: float = 0.0
    setup_time: float = 0.0
    t_reached: float = 0.0
    t_end: float = 0.0
    steps: int = 0
    solved_steps: int = 0
    skipped_steps: int = 0
    dofs: int = 0
    factorizations: int = 0
    greens_solves: int = 0
    #: t of the steps that stalled with the sign law and were solved with the tanh law, s
    smoothed_steps: list = field(default_factory=list)
    mpi_size: int = 1
    timings: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None
    #: a flexible needle's coupled Newton: its iterations (total, largest a step, mean); None:
    #: a rigid needle (the key is then left out)
    coupling: dict | None = None


#: The label of the snapshot taken once the needle has left the tissue.
SEPARATION = "after separation"


class ResultsFolder:
    """Writes one run's results folder.

    Args:
        path: the folder; claimed by rank 0 (:func:`claim`: created, locked for the life
            of this object, checked again under the lock, the earlier run's files removed).
        scene: the validated scene.
        comm: the simulation's communicator.
        overwrite: replace the files of an earlier run (the command line's --overwrite;
            the Python API's default, since its callers name their folders in code).
        strict: see :func:`check_out_dir` (the command line's rule; the API's default
            only refuses a foreign folder that holds a file of :data:`FILES`).

    Raises:
        OutputError: on every rank, if the folder is refused, locked by another run, or
            cannot be created.
    """

    def __init__(self, path: str | Path, scene, comm, overwrite: bool = True, strict: bool = False) -> None:
        self.path, self.scene, self.comm = Path(path), scene, comm
        self.rank0 = comm.rank == 0
        self.info: RunInfo | None = None
        self._csv: TextIO | None = None
        #: rank 0's snapshot data (mesh, then one entry a snapshot), from open_snapshots
        self._snap: dict[str, Any] | None = None
        self._claim: FolderClaim | None = None
        self._fields_open = False
        self._pending: list[tuple[str, int]] = []
        self._every, self._k, self._written = 0, 0, 0.0
        try:
            with agreed(comm):
                if self.rank0:
                    self._claim = claim(self.path, files=FILES, overwrite=overwrite, strict=strict)
        except OutputError:
            self.release()
            raise

    @property
    def steps(self) -> int:
        """The steps recorded (:meth:`record`)."""
        return self._k

    def release(self) -> None:
        """Let go of the folder's lock."""
        if self._claim is not None:
            self._claim.release()
            self._claim = None

    # -- files ------------------------------------------------------------------------
    def write_scene(self, source: str | None = None) -> None:
        from needle_dolfinx import scene as sc
        if self.rank0:
            header = (f"Scene as run by needle-dolfinx {__version__}, every default resolved"
                      + (f"\nfrom: {source}" if source else "") + "\nUnits: SI (m, s, kg, N, Pa).")
            try:
                write_file(self.path / "scene.toml", sc.dumps(self.scene, comments=True, header=header))
            except OSError as e:
                raise OutputError(os_error(self.path, e)) from None

    def write_info(self, info: RunInfo, any_rank: bool = False) -> None:
        """Write run.json whole (:func:`replacing`).

        Args:
            info: what to write.
            any_rank: write from this rank even if it is not rank 0 (a rank that stopped
                alone, see :func:`~needle_dolfinx.simulation.runner.run`).

        Raises:
            OutputError: the file cannot be written (a full disk...); no temporary is left.
        """
        if not (self.rank0 or any_rank):
            return
        record = {k: v for k, v in info.__dict__.items() if not (k == "coupling" and v is None)}
        text = json.dumps(record, indent=2) + "\n"
        try:
            write_file(self.path / "run.json", text)  # never a half-written run.json
        except OSError as e:
            if not self._rewrite_in_place(info, text):
                raise OutputError(os_error(self.path, e)) from None

    def _rewrite_in_place(self, info: RunInfo, text: str) -> bool:
        """On a full disk: overwrite run.json in the blocks it already has (no new space
        needed), without the traceback if that is what does not fit. Returns success."""
        path = self.path / "run.json"
        try:
            st = os.lstat(path)
            if not stat.S_ISREG(st.st_mode):
                return False
            room = st.st_blocks * 512
            if len(text.encode()) > room and info.traceback:
                text = json.dumps({**info.__dict__, "traceback": None}, indent=2) + "\n"
            if len(text.encode()) > room:
                return False
            fd = os.open(path, os.O_WRONLY | os.O_NOFOLLOW)
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.truncate()
            return True
        except OSError:
            return False

    def open_timeseries(self, columns) -> None:
        self.columns = list(columns)
        if self.rank0:
            try:
                self._csv = create_stream(self.path / "timeseries.csv")
                self._csv.write(",".join(self.columns) + "\n")
                self._csv.flush()
            except OSError as e:
                raise OutputError(os_error(self.path, e)) from None

    def write_row(self, row: dict) -> None:
        """Append one row (rank 0), flushed.

        Raises:
            OutputError: the row cannot be written (on rank 0 only: see :func:`agreed`).
        """
        if self._csv is not None:
            try:
                # One write call per row: an interrupt lands between rows, never inside one.
                self._csv.write(",".join(fmt(row[c]) for c in self.columns) + "\n")
                self._csv.flush()
            except OSError as e:
                raise OutputError(os_error(self.path, e)) from None

    # -- what is due at a step -----------------------------------------------------------
    def start(self, sim, info: RunInfo, snapshots: list[tuple[str, int]], every: int) -> None:
        """Open the time series, the field file and the snapshot data, and write t = 0.

        Args:
            sim: the simulation (collective from here on).
            info: the run's record, rewritten by :meth:`record` every :data:`INFO_INTERVAL` s.
            snapshots: (label, step) of the snapshots to take (step 0: now).
            every: write the fields every this many steps (0: never).
        """
        self.info, self._every, self._k = info, every, 0
        with agreed(self.comm):
            self.open_timeseries(sim.columns)
            self.write_row(sim.observables(False))
        if every:
            self.open_fields(sim)
            self.write_fields(sim)
        self.open_snapshots(sim)
        self._pending = sorted(snapshots, key=lambda lt: lt[1])
        with agreed(self.comm):
            while self._pending and self._pending[0][1] <= 0:
                self.write_snapshot(sim, self._pending.pop(0)[0], 0.0)
        self._written = time.monotonic()

    def record(self, sim, row: dict) -> None:
        """Everything due after a step: the row, the fields at ``output.interval``, the
        snapshots reached, run.json every :data:`INFO_INTERVAL` s (collective; a failure
        of rank 0's files raised on every rank before the next step's collective calls)."""
        self._k += 1
        k, info = self._k, self.info
        assert info is not None  # start() came first
        info.t_reached, info.steps = float(row["t"]), k
        with agreed(self.comm):
            if self._every and k % self._every == 0:
                self.write_fields(sim)
            self.write_row(row)
            while self._pending and _due(*self._pending[0], k, row, self.comm):
                self.write_snapshot(sim, self._pending.pop(0)[0], row["contact_length"])
            if k == 1 or time.monotonic() - self._written >= INFO_INTERVAL:
                info.solved_steps, info.skipped_steps = int(sim.dyn.steps), int(sim.skipped)
                self.write_info(info)
                self._written = time.monotonic()

    def finish(self, sim) -> None:
        """The snapshots never reached (the tissue never let go of the needle): the end."""
        with agreed(self.comm):
            l_c = sim.observables(False)["contact_length"] if self._pending else 0.0
            for label, _ in self._pending:
                self.write_snapshot(sim, "end, not separated" if label == SEPARATION else label, l_c)
            self._pending = []

    # -- fields for ParaView --------------------------------------------------------------
    def open_fields(self, sim) -> None:
        """XDMF time series of u and v (collective): the mesh now, closed after each write.

        DOLFINx writes its pair under the hidden names ``.fields.xdmf`` / ``.fields.h5``
        (removed when the folder was claimed), and rewrites its XML in place before the
        data is closed; ``fields.h5`` is a second name (hard link) of the same file, and
        ``fields.xdmf`` is replaced by rename with DOLFINx's XML only once the data it
        names is closed. The hidden names go at :meth:`close`.
        """
        from dolfinx import io
        with critical(), io.XDMFFile(self.comm, str(self.path / FIELDS_WORK[0]), "w") as f:
            f.write_mesh(sim.V.mesh)
        self._fields_open = True
        self._linked = False
        if self.rank0:
            try:
                fd, tmp = fresh(self.path / "fields.h5")
                os.close(fd)
                os.unlink(tmp)  # the fresh name, for the link (link never follows its target)
                os.link(self.path / FIELDS_WORK[1], tmp)
                os.replace(tmp, self.path / "fields.h5")
                self._linked = True
            except OSError:  # no hard links here: fields.xdmf then names .fields.h5
                pass
        self._publish_fields()

    def _publish_fields(self) -> None:
        """Replace fields.xdmf by DOLFINx's XML (rank 0; after a collective close)."""
        if not self.rank0:
            return
        try:
            text = (self.path / FIELDS_WORK[0]).read_text()
            if self._linked:
                text = text.replace(f"{FIELDS_WORK[1]}:", "fields.h5:")
            write_file(self.path / "fields.xdmf", text)
        except OSError as e:
            raise OutputError(os_error(self.path, e)) from None

    def write_fields(self, sim) -> None:
        """Append u and v at the current time (collective; see :meth:`open_fields`).

        Raises:
            OutputError: on rank 0, if fields.xdmf cannot be replaced (see :func:`agreed`).
        """
        if self._fields_open:
            from dolfinx import io
            with critical(), io.XDMFFile(self.comm, str(self.path / FIELDS_WORK[0]), "a") as f:
                f.write_function(sim.dyn.u, sim.dyn.t)
                f.write_function(sim.dyn.v, sim.dyn.t)
            self._publish_fields()

    # -- snapshots for Fig. 9 ------------------------------------------------------------
    def open_snapshots(self, sim) -> None:
        """Gather the reference mesh on rank 0 (global numbering of the P1 blocks)."""
        V = sim.V
        imap = V.dofmap.index_map
        n_own = imap.size_local
        from needle_dolfinx import compat
        n_cells = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
        dim = self._dim = V.mesh.topology.dim
        cells = compat.dofmap_array(V)[:n_cells, :dim + 1]  # the vertices (P1, P2)
        tri = imap.local_to_global(cells.ravel().astype(np.int32)).reshape(-1, dim + 1)
        gid = np.arange(*imap.local_range)
        X_own = V.tabulate_dof_coordinates()[:n_own, :dim].copy()  # sim.X is the needle band's
        parts = self.comm.gather((gid, X_own, tri), root=0)
        self._own = n_own
        if self.rank0:
            N = imap.size_global
            X = np.zeros((N, dim))
            for g, x, _ in parts:
                X[g] = x
            # 2D: the triangles; 3D: the tetrahedra, sliced through the axis plane by the plot
            self._snap = {"X": X, "cells": np.concatenate([p[2] for p in parts]),
                          "U": [], "times": [], "labels": [], "tips": [], "lc": [], "needle": []}
        self._snap_gid = gid

    def write_snapshot(self, sim, label: str, l_c: float) -> None:
        u = sim.dyn.u.x.array.reshape(-1, self._dim)[:self._own].copy()
        parts = self.comm.gather((self._snap_gid, u), root=0)
        if not self.rank0:
            return
        s = self._snap
        assert s is not None  # open_snapshots made it on rank 0
        U = np.zeros_like(s["X"])
        for g, ug in parts:
            U[g] = ug
        s["U"].append(U)
        s["times"].append(sim.dyn.t)
        s["labels"].append(label)
        s["tips"].append(sim.needle.tip(sim.dyn.t))
        s["lc"].append(l_c)
        needle, ms = sim.needle, self.scene["mesh"]
        extra = {}
        if sim.lcm.flexible:  # the beam's nodes in space: the centerline at the snapshots
            s["needle"].append(needle.centerline(per_element=1))
            extra["needle"] = np.array(s["needle"])
        mesh_cells = {"triangles" if self._dim == 2 else "tetrahedra": s["cells"]}
        block = ([ms["width"], ms["height"]] if self._dim == 2
                 else [ms["width"], ms["depth"], ms["height"]])
        try:
            with replacing(self.path / "snapshots.npz") as tmp:
                np.savez_compressed(tmp, X=s["X"], U=np.array(s["U"]),
                                    times=np.array(s["times"]), labels=np.array(s["labels"]),
                                    tips=np.array(s["tips"]), contact_length=np.array(s["lc"]),
                                    origin=needle.origin, n=needle.n, radius=needle.radius,
                                    block=np.array(block), **mesh_cells, **extra)
            if extra:
                write_file(self.path / "needle.xdmf", needle_xdmf(s["times"], s["needle"]))
        except OSError as e:
            raise OutputError(os_error(self.path, e)) from None

    def close(self) -> None:
        """Close the CSV (errors ignored: the run's status records the first one) and
        drop the field files' hidden names (fields.h5 is the same file)."""
        if self._csv is not None:
            try:
                self._csv.close()
            except OSError:
                pass
            self._csv = None
        if self._fields_open and self.rank0 and self._linked:
            for name in FIELDS_WORK:
                try:
                    (self.path / name).unlink(missing_ok=True)
                except OSError:
                    pass
        self._fields_open = False


def needle_xdmf(times, lines) -> str:
    """An XDMF temporal collection of polylines (ParaView's Xdmf3 reader), the data inline.

    Args:
        times: the snapshots' times, s.
        lines: the centerline's points at each, (n_points, dim) each, m (2D padded with z = 0).
    """
    grids = []
    kept = [k for k in range(len(times)) if k + 1 == len(times) or times[k + 1] != times[k]]
    for t, x in ((times[k], lines[k]) for k in kept):  # one grid a time: the last one taken
        x = np.asarray(x, dtype=float)
        n = len(x)
        xyz = np.zeros((n, 3))
        xyz[:, :x.shape[1]] = x
        seg = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
        pts = " ".join(repr(float(v)) for v in xyz.ravel())
        grids.append(
            f'<Grid Name="needle" GridType="Uniform"><Time Value="{float(t)!r}"/>'
            f'<Topology TopologyType="Polyline" NodesPerElement="2" NumberOfElements="{n - 1}">'
            f'<DataItem Dimensions="{n - 1} 2" NumberType="Int" Format="XML">'
            f'{" ".join(str(int(i)) for i in seg.ravel())}</DataItem></Topology>'
            f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" NumberType="Float" '
            f'Precision="8" Format="XML">{pts}</DataItem></Geometry></Grid>')
    return ('<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>'
            '<Grid Name="needle" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")


def _due(label: str, k_target: int, k: int, row: dict, comm) -> bool:
    """Whether the snapshot ``label`` is due at step k: its step is reached and, for the
    one after separation, the needle has left the tissue (a dragged-up tissue can hold
    on to the needle after its tip is back at the reference surface). The same answer
    on every rank (the snapshot is gathered)."""
    if k < k_target:
        return False
    if label != SEPARATION:
        return True
    from mpi4py import MPI
    n = row["n_regions"]
    return (comm.allreduce(n, op=MPI.MAX) if comm.size > 1 else n) == 0
