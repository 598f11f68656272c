"""The paper's Figs. 9 and 10, drawn from a results folder alone.

More in docs/design.md, "Module notes", `needle_dolfinx.plotting`.
"""
from __future__ import annotations

import io
import tomllib
from pathlib import Path

import numpy as np

from needle_dolfinx.inputs.files import MAX_SCENE_BYTES, FileError, read_bytes, read_text, shown

#: Fig. 9's moments, in order.
SNAPSHOT_LABELS = ("before contact", "at contact", "insertion", "hold", "retraction", "after separation")


class PlotError(ValueError):
    """A results folder that cannot be plotted; one line."""


def phase_times(motion: dict, depth0: float = 0.0) -> dict:
    """Times of the motion: contact, end of insertion, hold, retraction, rest, and the
    time the tip is back at the (reference) surface."""
    v = motion["speed"]
    t_in = motion["t_insert"]
    t_hold = t_in + motion["t_hold"]
    t_ret = t_hold + motion["t_retract"]
    t_rest = t_ret + motion["t_rest"]
    t_contact = min(max(0.0, -depth0 / v), t_in)
    depth_max = depth0 + v * t_in
    t_out = min(t_hold + depth_max / v, t_ret)
    return {"contact": t_contact, "insert": t_in, "hold": t_hold, "retract": t_ret, "rest": t_rest,
            "out": t_out}


def motion_phase_times(scene) -> dict:
    """:func:`phase_times` of a scene: from its motion table's corners when it has one
    (:func:`needle_dolfinx.scene.motion_table.path_phase_times`), else from its phase keys."""
    if scene["motion"].get("table"):
        from needle_dolfinx.scene.motion_table import path_phase_times, scene_table_motion
        m = scene_table_motion(scene)
        return path_phase_times(m.times, m.depths)
    return phase_times(scene["motion"], scene["needle"]["depth0"])


def snapshot_times(scene) -> list[tuple[str, float]]:
    """The six moments of Fig. 9, from the scene's motion.

    (a) t = 0, the initial state; (b) the tip reaching the surface (5 % into the insertion
    when the tip starts on it, so that (a) and (b) differ); (c) 90 % through the insertion,
    where friction has dragged the tissue down most; (d) 75 % through the hold, the tissue
    partly recovered; (e) half-way through the retraction, the tissue dragged up; (f) half-way
    between the tip's return to the surface and the end of the run, the tissue released.
    Times are clipped to [0, t_end]. With a motion table the phases are the table's
    (:func:`motion_phase_times`) and (b) is 5 % into the insertion from its start.
    """
    p = motion_phase_times(scene)
    t_end = scene["time"]["t_end"]
    t0, tc, ti = p.get("start", 0.0), p["contact"], p["insert"]
    times = [0.0,
             tc if tc > t0 else t0 + 0.05 * (ti - t0),
             tc + 0.9 * (ti - tc),
             ti + 0.75 * (p["hold"] - ti),
             p["hold"] + 0.5 * (p["out"] - p["hold"]),
             p["out"] + 0.5 * max(0.0, t_end - p["out"])]
    return [(lab, float(min(max(t, 0.0), t_end))) for lab, t in zip(SNAPSHOT_LABELS, times)]


# -- reading a folder ---------------------------------------------------------------------
#: The columns that fig10.png draws.
FIG10_COLUMNS = ("t", "tip_depth", "contact_length", "rel_velocity_probe", "bottom_force_x",
                 "bottom_force_y", "friction_nc")


def read_timeseries(path: str | Path, columns=("t",)) -> dict:
    """timeseries.csv as a dict of column -> array.

    A last row cut short (a run stopped while writing it, a disk that filled up) is
    skipped with a warning; any other malformed row is an error.

    Args:
        path: the CSV file.
        columns: the columns that must be there.

    Raises:
        PlotError: the file cannot be read, a column is missing, a row (but the last) is
            malformed, or there is no row.
    """
    import warnings
    path = Path(path)
    try:
        lines = read_text(path, "time series").splitlines()
    except FileError as e:
        raise PlotError(str(e)) from None
    if not lines:
        raise PlotError(f"{path}: empty, not a needle-dolfinx time series")
    header = lines[0].strip().split(",")
    missing = [c for c in columns if c not in header]
    if missing:
        raise PlotError(f"{path}: not a needle-dolfinx time series (missing column"
                        f"{'s' if len(missing) > 1 else ''} {', '.join(missing)})")
    rows = []
    body = [ln for ln in lines[1:] if ln.strip()]
    for k, line in enumerate(body):
        fields = line.split(",")
        try:
            if len(fields) != len(header):
                raise ValueError(f"{len(fields)} fields for {len(header)} columns")
            rows.append([float(x) for x in fields])
        except ValueError as e:
            if k == len(body) - 1:
                warnings.warn(f"{path}: last row skipped, it is incomplete ({e})", stacklevel=2)
                break
            raise PlotError(f"{path}: row {k + 2} is malformed ({e})") from None
    if not rows:
        raise PlotError(f"{path}: no rows yet")
    data = np.array(rows, dtype=float)
    return {name: data[:, k] for k, name in enumerate(header)}


def _read_scene(folder: Path) -> dict | None:
    try:
        return tomllib.loads(read_text(folder / "scene.toml", "scene file", MAX_SCENE_BYTES))
    except (FileError, ValueError, RecursionError):  # ValueError: TOMLDecodeError, an int's digit limit
        return None


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9,
                         "legend.fontsize": 8, "figure.dpi": 100})
    return plt


PHASE_COLORS = {"insertion": "#dbe9f6", "hold": "#f2f2f2", "retraction": "#fbe3d6", "rest": "#ffffff"}


def _shade_phases(ax, phases: dict | None, label: bool = False, t_max: float | None = None) -> None:
    if not phases:
        return
    t_max = phases["rest"] if t_max is None else t_max
    spans = (("insertion", phases.get("start", 0.0), phases["insert"]), ("hold", phases["insert"], phases["hold"]),
             ("retraction", phases["hold"], phases["retract"]), ("rest", phases["retract"], phases["rest"]))
    for name, a, b in spans:
        b = min(b, t_max)
        if b > a:
            ax.axvspan(a, b, color=PHASE_COLORS[name], zorder=0, lw=0)
            if label and b - a > 0.08 * t_max:
                ax.text(0.5 * (a + b), 0.985, name, transform=ax.get_xaxis_transform(), ha="center",
                        va="top", fontsize=7.5, color="0.35", zorder=2)


# -- Fig. 10 -------------------------------------------------------------------------------
def fig10(ts: dict, path: str | Path, phases: dict | None = None, title: str | None = None) -> Path:
    """Fig. 10 a-d from a time series (SI columns; drawn in mm, mm/s, N)."""
    plt = _plt()
    t = ts["t"]
    fig, axs = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True, constrained_layout=True)
    (a, b), (c, d) = axs
    for ax in axs.ravel():
        _shade_phases(ax, phases, label=ax in (a, b), t_max=t[-1])
        ax.axhline(0.0, color="0.6", lw=0.6, zorder=1)
        ax.grid(True, lw=0.3, alpha=0.6)
        ax.set_xlim(t[0], t[-1])

    a.plot(t, 1e3 * ts["contact_length"], color="C0", lw=1.5, label="contact length $l_c$")
    if "tip_depth" in ts:
        a.plot(t, 1e3 * np.maximum(ts["tip_depth"], 0.0), color="0.4", lw=0.9, ls="--",
               label="tip depth (needle travel)")
    top = 1e3 * max(ts["contact_length"].max(), ts.get("tip_depth", ts["contact_length"]).max(), 1e-6)
    a.set_ylim(-0.04 * top, 1.14 * top)  # room for the phase names
    a.set_ylabel("contact length $l_c$ (mm)")
    a.set_title("(a) contact length", loc="left")
    a.legend(loc="upper right", bbox_to_anchor=(1.0, 0.92), frameon=False)

    b.plot(t, 1e3 * ts["rel_velocity_probe"], color="C3", lw=0.7)
    b.set_ylabel("relative velocity $v^*$ (mm/s)")
    b.set_title("(b) relative velocity of the probe node", loc="left")

    if "bottom_force_z" in ts:  # 3D: z is up
        c.plot(t, ts["bottom_force_z"], color="C2", lw=1.2, label="$F_z$")
        c.plot(t, ts["bottom_force_y"], color="C0", lw=1.0, label="$F_y$")
    else:
        c.plot(t, ts["bottom_force_y"], color="C2", lw=1.2, label="$F_y$")
    c.plot(t, ts["bottom_force_x"], color="C1", lw=1.0, label="$F_x$")
    c.set_ylabel("bottom force (N)")
    c.set_title("(c) bottom force", loc="left")
    c.legend(loc="upper right", frameon=False)

    d.plot(t, ts["friction_nc"], color="C4", lw=0.7)
    d.set_ylabel("friction force on $N_C$ (N)")
    d.set_title("(d) friction force on $N_C$", loc="left")
    for ax in (c, d):
        ax.set_xlabel("time $t$ (s)")
    return _save(fig, path, title)


# -- Fig. 9 --------------------------------------------------------------------------------
def fig9(snap: dict, path: str | Path, title: str | None = None) -> Path:
    """Fig. 9: the deformed mesh at the snapshot moments, |u| in colour, the needle drawn."""
    plt = _plt()
    import matplotlib.tri as mtri
    X, tri, U = snap["X"], snap["triangles"], snap["U"]
    times, labels, tips = snap["times"], snap["labels"], snap["tips"]
    n, origin = np.asarray(snap["n"], float), np.asarray(snap["origin"], float)
    W, H = (float(v) for v in snap["block"])
    k = len(times)
    ncol = 3
    nrow = max(1, -(-k // ncol))
    fig, axs = plt.subplots(nrow, ncol, figsize=(10, 3.55 * nrow + 0.3), squeeze=False,
                            constrained_layout=True)
    mags = [1e3 * np.linalg.norm(u, axis=1) for u in U]
    vmax = max([m.max() for m in mags] + [1e-6])
    pcm = None
    pad, above = 0.04 * W, 0.3 * H
    for i, ax in enumerate(axs.ravel()):
        if i >= k:
            ax.axis("off")
            continue
        x = 1e3 * (X + U[i])
        T = mtri.Triangulation(x[:, 0], x[:, 1], tri)
        pcm = ax.tripcolor(T, mags[i], shading="gouraud", cmap="viridis", vmin=0.0, vmax=vmax)
        ax.triplot(T, color="k", lw=0.15, alpha=0.55)
        tip = np.asarray(tips[i], float)
        back = tip - 3.0 * H * n  # the shaft, from beyond the top of the frame to the tip
        ax.plot(1e3 * np.array([back[0], tip[0]]), 1e3 * np.array([back[1], tip[1]]), color="#b22222",
                lw=3.0, solid_capstyle="butt", zorder=5)
        ax.plot(*(1e3 * tip), marker="v" if abs(n[0]) < 0.5 else "o", color="#b22222", ms=4, zorder=6)
        ax.plot(*(1e3 * origin), marker="x", color="w", ms=4, mew=1.0, zorder=6)
        ax.set_xlim(-1e3 * pad, 1e3 * (W + pad))
        ax.set_ylim(-1e3 * pad, 1e3 * (H + above))
        ax.set_aspect("equal")
        ax.set_title(f"({chr(97 + i)}) {labels[i]}, t = {times[i]:.2f} s", loc="left")
        if i % ncol == 0:
            ax.set_ylabel("y (mm)")
        if i >= (nrow - 1) * ncol or i + ncol >= k:
            ax.set_xlabel("x (mm)")
    if pcm is not None:
        fig.colorbar(pcm, ax=axs.ravel().tolist(), shrink=0.8, label="displacement |u| (mm)")
    return _save(fig, path, title)


def axis_plane(origin: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plane through the needle's axis and the vertical: (e_h, e_z, m), e_h the
    horizontal in-plane direction (the axis' horizontal part, +x for a vertical needle),
    e_z = +z, m = e_h x e_z its unit normal."""
    n = np.asarray(n, float)
    e_h = np.array([n[0], n[1], 0.0])
    if np.linalg.norm(e_h) < 1e-12:
        e_h = np.array([1.0, 0.0, 0.0])
    e_h /= np.linalg.norm(e_h)
    e_z = np.array([0.0, 0.0, 1.0])
    return e_h, e_z, np.cross(e_h, e_z)


#: The six edges of a tetrahedron, by local vertex.
TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def axis_slice(X: np.ndarray, tets: np.ndarray, U: np.ndarray, origin: np.ndarray,
               n: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """The tetrahedra cut by the axis plane (:func:`axis_plane`), in the deformed state.

    The cut is made in the reference configuration; each cut point keeps its ratio on its
    edge and follows the edge's deformed ends (so the slice is the material plane).

    Args:
        X: (N, 3) reference coordinates, m.
        tets: (M, 4) vertices of each tetrahedron.
        U: (N, 3) displacements, m.
        origin: a point of the plane (N_C), (3,).
        n: the needle axis, (3,).

    Returns:
        The polygons (k, 2) in in-plane coordinates (e_h, e_z) from ``origin``, m, and
        |u| at each polygon's centre, m.
    """
    e_h, e_z, m = axis_plane(origin, n)
    d = (X - origin) @ m
    dc = d[tets]
    cut = np.flatnonzero((dc.min(axis=1) < 0.0) & (dc.max(axis=1) > 0.0))
    x = X + U
    mag = np.linalg.norm(U, axis=1)
    polys, vals = [], []
    for c in cut:
        v = tets[c]
        pts, us = [], []
        for i, j in TET_EDGES:
            di, dj = d[v[i]], d[v[j]]
            if (di < 0.0) != (dj < 0.0) and di != dj:
                t = di / (di - dj)
                pts.append(x[v[i]] + t * (x[v[j]] - x[v[i]]))
                us.append(mag[v[i]] + t * (mag[v[j]] - mag[v[i]]))
        if len(pts) < 3:
            continue
        q = np.array(pts) - origin
        q2 = np.column_stack([q @ e_h, q @ e_z])
        ctr = q2.mean(axis=0)
        order = np.argsort(np.arctan2(q2[:, 1] - ctr[1], q2[:, 0] - ctr[0]))
        polys.append(q2[order])
        vals.append(float(np.mean(us)))
    return polys, np.array(vals)


def fig9_3d(snap: dict, path: str | Path, title: str | None = None) -> Path:
    """Fig. 9 in 3D: the deformed slice through the needle's axis plane at the snapshot
    moments, |u| in colour, the needle drawn."""
    plt = _plt()
    from matplotlib.collections import PolyCollection
    X, tets, U = snap["X"], snap["tetrahedra"], snap["U"]
    times, labels, tips = snap["times"], snap["labels"], snap["tips"]
    n, origin = np.asarray(snap["n"], float), np.asarray(snap["origin"], float)
    W, D, H = (float(v) for v in snap["block"])
    e_h, e_z, _ = axis_plane(origin, n)
    k = len(times)
    ncol = 3
    nrow = max(1, -(-k // ncol))
    fig, axs = plt.subplots(nrow, ncol, figsize=(10, 3.55 * nrow + 0.3), squeeze=False,
                            constrained_layout=True)
    slices = [axis_slice(X, tets, u, origin, n) for u in U]
    vmax = 1e3 * max([v.max(initial=0.0) for _, v in slices] + [1e-9])
    half = 0.5 * max(W, D) * 1e3
    pc = None
    for i, ax in enumerate(axs.ravel()):
        if i >= k:
            ax.axis("off")
            continue
        polys, vals = slices[i]
        pc = PolyCollection([1e3 * p for p in polys], array=1e3 * vals, cmap="viridis",
                            edgecolors="k", linewidths=0.15)
        pc.set_clim(0.0, vmax)
        ax.add_collection(pc)
        tip = np.asarray(tips[i], float) - origin
        t2 = 1e3 * np.array([tip @ e_h, tip @ e_z])
        a2 = np.array([n @ e_h, n @ e_z])
        back = t2 - 3e3 * H * a2
        ax.plot([back[0], t2[0]], [back[1], t2[1]], color="#b22222", lw=3.0,
                solid_capstyle="butt", zorder=5)
        ax.plot(*t2, marker="v", color="#b22222", ms=4, zorder=6)
        ax.plot(0.0, 0.0, marker="x", color="w", ms=4, mew=1.0, zorder=6)
        ax.set_xlim(-half * 1.08, half * 1.08)
        ax.set_ylim(-1e3 * H * 1.04, 1e3 * 0.3 * H)
        ax.set_aspect("equal")
        ax.set_title(f"({chr(97 + i)}) {labels[i]}, t = {times[i]:.2f} s", loc="left")
        if i % ncol == 0:
            ax.set_ylabel("z - z$_{N_C}$ (mm)")
        if i >= (nrow - 1) * ncol or i + ncol >= k:
            ax.set_xlabel("along the axis plane (mm)")
    if pc is not None:
        fig.colorbar(pc, ax=axs.ravel().tolist(), shrink=0.8, label="displacement |u| (mm)")
    return _save(fig, path, title)


#: The figures a results folder gets (``plot --out`` replaces these, and plot.json, only).
FIGURES = ("fig9_snapshots.png", "fig10.png", "fig11.png", "needle.png")


def check_source(folder: str | Path) -> Path:
    """The results folder to plot, checked (one line, :class:`PlotError`)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PlotError(f"{str(folder)!r}: no such results folder")
    if not (folder / "timeseries.csv").is_file():
        raise PlotError(f"{str(folder)!r}: not a results folder (no timeseries.csv)")
    return folder


def plot_folder(folder: str | Path, out: str | Path | None = None, overwrite: bool = False) -> list[Path]:
    """Draw fig10.png (and fig9_snapshots.png when snapshots.npz is there).

    Args:
        folder: the results folder.
        out: where to write the figures (default: ``folder``, whose figures are replaced);
            claimed as every command's folder (:func:`~needle_dolfinx.output.claim`: a
            folder that is not ours is refused, one of ours needs ``overwrite``), and
            marked ours by a plot.json.
        overwrite: replace the figures of an earlier ``plot --out`` into ``out``.

    Raises:
        PlotError: one line, for a folder that cannot be plotted or an unusable ``out``.
    """
    folder = check_source(folder)
    if out is None:
        return _plot_into(folder, folder)
    import json
    from needle_dolfinx import output
    try:
        with output.claim(out, files=FIGURES + ("plot.json",), overwrite=overwrite) as held:
            output.write_file(held.path / "plot.json", json.dumps(
                {"source": str(folder.absolute()), "versions": output.marker()}, indent=2) + "\n")
            return _plot_into(folder, held.path)
    except output.OutputError as e:
        raise PlotError(str(e)) from None
    except OSError as e:
        raise PlotError(f"--out {str(out)!r}: cannot be written ({e.strerror or e})") from None


def _plot_into(folder: Path, dest: Path) -> list[Path]:
    ts = read_timeseries(folder / "timeseries.csv", FIG10_COLUMNS)
    scene = _read_scene(folder)
    phases, name = None, folder.name
    if scene is not None:
        try:
            if scene["motion"].get("table"):  # the motion as it ran: the time series' tip depth
                from needle_dolfinx.scene.motion_table import path_phase_times
                phases = path_phase_times(ts["t"], ts["tip_depth"])
            else:
                phases = phase_times(scene["motion"], scene.get("needle", {}).get("depth0", 0.0))
            name = scene.get("scene", {}).get("name", name)
        except (KeyError, TypeError, ZeroDivisionError, ValueError):
            phases = None
    made = [fig10(ts, dest / "fig10.png", phases, title=f"needle-dolfinx: {name}, Fig. 10")]
    if "needle_force" in ts:
        made.append(fig11(ts, dest / "fig11.png", title=f"needle-dolfinx: {name}, needle force (Fig. 11b)"))
    snap_path = folder / "snapshots.npz"
    if snap_path.is_file():
        try:
            data = read_bytes(snap_path, "snapshot file")
        except FileError as e:
            raise PlotError(str(e)) from None
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                snap = {k: z[k] for k in z.files}
        except Exception as e:  # a truncated or foreign file: zipfile, pickle or numpy errors
            raise PlotError(f"{snap_path}: cannot be read ({type(e).__name__}: {shown(str(e))[1:-1]})") from None
        need = ("X", "U", "times", "labels", "tips", "origin", "n", "radius", "block")
        if any(k not in snap for k in need) or not ("triangles" in snap or "tetrahedra" in snap):
            raise PlotError(f"{snap_path}: not a needle-dolfinx snapshot file (missing "
                            f"{', '.join(k for k in need if k not in snap)})")
        if len(snap["times"]):
            draw = fig9_3d if "tetrahedra" in snap else fig9
            made.append(draw(snap, dest / "fig9_snapshots.png", title=f"needle-dolfinx: {name}, Fig. 9"))
        if "needle" in snap and len(snap["times"]):  # a beam: its shapes and the tip's path
            tip = read_timeseries(folder / "timeseries.csv", ("tip_depth", "tip_deflection"))
            made.append(needle_shapes(snap["needle"], [f"{lab}, t = {t:.2f} s" for lab, t in
                                                       zip(snap["labels"], snap["times"])],
                                      tip["tip_depth"], tip["tip_deflection"], dest / "needle.png",
                                      snap["origin"], snap["n"], snap["block"],
                                      title=f"needle-dolfinx: {name}, the flexible needle"))
    return made


def needle_shapes(needles, labels, depth, deflection, path: str | Path, origin, n, block,
                  title: str | None = None) -> Path:
    """The flexible needle: (a) its centerline at several moments over the tissue block,
    (b) its offset from the stage's straight line along the normal (n turned by +90°, as
    the tip_deflection column), magnified, against the depth below N_C along n, and (c) the
    tip's deflection against the tip's depth (the plot of the needle-steering papers).

    Args:
        needles: the centerlines, (k, m, 2) m (a 2D beam's nodes, base first).
        labels: a label for each centerline, (k,).
        depth, deflection: the tip_depth and tip_deflection columns, m.
        path: the PNG to write.
        origin, n: N_C and the needle's axis, (2,).
        block: the block's width and height, m.
        title: the figure's title.

    Returns:
        The path written.
    """
    plt = _plt()
    needles = np.asarray(needles, float)
    o, n = np.asarray(origin, float), np.asarray(n, float)
    b = np.array([-n[1], n[0]])
    W, H = (float(v) for v in block)
    fig, (a, c, d) = plt.subplots(1, 3, figsize=(12, 4.6), constrained_layout=True,
                                  gridspec_kw={"width_ratios": [1.0, 1.0, 1.2]})
    a.fill([0, 1e3 * W, 1e3 * W, 0], [0, 0, 1e3 * H, 1e3 * H], color="#f2e3d5", ec="0.5", lw=0.8,
           label="tissue block")
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(needles), 1)))
    for line, lab, col in zip(needles, labels, colours):
        a.plot(1e3 * line[:, 0], 1e3 * line[:, 1], color=col, lw=1.4, label=lab)
        along, off = (line - o) @ n, (line - o) @ b
        c.plot(1e3 * off, 1e3 * along, color=col, lw=1.2)
    a.set_aspect("equal")
    a.set_ylim(-50.0 * H, 1.3e3 * H)  # the block and the needle's stretch above it
    a.set_xlabel("x (mm)")
    a.set_ylabel("y (mm)")
    a.set_title("(a) the needle over the tissue", loc="left")
    a.legend(loc="lower left", fontsize=7, frameon=False)
    c.axvline(0.0, color="0.6", lw=0.6)
    c.axhline(0.0, color="0.6", lw=0.6, ls="--")
    c.invert_yaxis()
    c.set_xlabel("offset from the straight needle (mm)")
    c.set_ylabel("depth below $N_C$ along the axis (mm)")
    c.set_title("(b) its shape, offset magnified", loc="left")
    inside = depth > 0.0
    d.plot(1e3 * depth[inside], 1e3 * deflection[inside], color="C3", lw=1.4)
    d.axhline(0.0, color="0.6", lw=0.6)
    d.set_xlabel("tip depth (mm)")
    d.set_ylabel("tip deflection (mm)")
    d.set_title("(c) tip deflection against depth", loc="left")
    for ax in (a, c, d):
        ax.grid(True, lw=0.3, alpha=0.6)
    return _save(fig, path, title)


#: Fig. 11's shading of the needle's motion: (name, colour).
MOTION_SHADES = {1: ("inserting", "#cde8cd"), 0: ("holding", "#e6e6e6"), -1: ("retracting", "#f3d3d3")}


def motion_segments(t: np.ndarray, depth: np.ndarray) -> list[tuple[int, float, float]]:
    """(sign of the needle's speed, start, end) of the runs of steps that insert (+1), hold
    (0) or retract (-1), from the tip depth of a time series (any motion, a table's too)."""
    if t.size < 2:
        return []
    dd = np.diff(depth)
    tol = 1e-12 * max(np.abs(depth).max(), 1e-3)
    sign = np.where(dd > tol, 1, np.where(dd < -tol, -1, 0))
    out, start = [], 0
    for i in range(1, sign.size + 1):
        if i == sign.size or sign[i] != sign[start]:
            out.append((int(sign[start]), float(t[start]), float(t[i])))
            start = i
    return out


def fig11(ts: dict, path, title: str | None = None) -> Path:
    """The needle force against time and against the needle's displacement (Fig. 11b), the
    motion's phases shaded; its parts (contact, cutting, friction) against time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, d = ts["t"], ts["tip_depth"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    seen = set()
    for sign, t0, t1 in motion_segments(t, d):
        name, colour = MOTION_SHADES[sign]
        a1.axvspan(t0, t1, color=colour, lw=0, label=None if name in seen else name)
        seen.add(name)
    a1.plot(t, ts["needle_force"], "k", lw=1.4, label="needle force")
    for key, style in (("contact_force", "C0--"), ("cutting_force", "C1-."), ("friction_total", "C2:")):
        if key in ts:
            a1.plot(t, ts[key], style, lw=1.0, label=key.replace("_total", "").replace("_", " "))
    a1.set_xlabel("t (s)")
    a1.set_ylabel("axial force on the needle (N)")
    a1.legend(fontsize=7, loc="best")
    disp = (d - d[0]) * 1e3
    for sign, t0, t1 in motion_segments(t, d):
        sel = (t >= t0) & (t <= t1)
        a2.plot(disp[sel], ts["needle_force"][sel], color={1: "C2", 0: "0.4", -1: "C3"}[sign], lw=1.2)
    a2.set_xlabel("needle displacement (mm)")
    a2.set_ylabel("axial force on the needle (N)")
    a2.axhline(0.0, color="0.6", lw=0.6)
    return _save(fig, path, title)


def fit_width(fig, title: str, fontsize: float = 10.0) -> str:
    """``title`` broken at spaces into lines no wider than ``fig`` (a fit's title names every
    key and its value, wider than the figure on one line).

    Args:
        fig: the matplotlib figure the title goes on.
        title: the text.
        fontsize: its size in points.

    Returns:
        The title with newlines; a glyph is taken as 0.6 of the font size wide, above
        DejaVu Sans' mean width, so that a line fits.
    """
    import textwrap
    per_line = max(20, int(fig.get_figwidth() * 72.0 / (0.6 * fontsize)))
    return "\n".join(textwrap.fill(part, per_line) for part in title.split("\n"))


def _save(fig, path, title: str | None) -> Path:
    """Title, write (130 dpi) and close a figure; returns its path."""
    import matplotlib.pyplot as plt
    if title:
        fig.suptitle(fit_width(fig, title), fontsize=10)
    from needle_dolfinx.output import replacing
    path = Path(path)
    try:
        with replacing(path) as tmp:  # whole or not at all; a link there replaced, not followed
            fig.savefig(tmp, dpi=130)
    except OSError as e:
        raise PlotError(f"{path}: cannot be written ({e.strerror or e})") from None
    finally:
        plt.close(fig)
    return path
