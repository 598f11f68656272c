"""The ``needle-dolfinx`` command (also ``python -m needle_dolfinx.cli``).

    needle-dolfinx run [SCENE.toml] [--out DIR] [--set section.key=value ...] [--quiet]
    needle-dolfinx plot DIR
    needle-dolfinx bench [--quick] [--only PARTS] [--out DIR]
    needle-dolfinx fit MEASURED.csv --columns SPEC --params KEYS [--scene SCENE.toml] [--set ...]
                       [--out DIR] [--overwrite] [--quick] [--jobs N]
    needle-dolfinx compare SCENE.toml MEASURED.csv --columns SPEC [--out DIR]

``run`` without a scene runs the paper's §V.A case (``scenes/paper.toml``). Bad input (a
scene or an override that does not validate, a missing file, an unusable --out) stops
before anything is created, with one line ``needle-dolfinx: error: ...`` on stderr and
exit code 2. Exit codes: 0 done, 1 diverged or failed, 2 bad input, 130 interrupted.

A subcommand is one function ``_add_<name>(subparsers)`` that adds its parser and sets
``func``; list it in :data:`SUBCOMMANDS`.
"""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

PROG = "needle-dolfinx"

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block), as for every other bad input."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise UsageError(f"{message} (see {self.prog} --help)")


def _fail(message: str, code: int = EXIT_USAGE) -> int:
    sys.stderr.write(f"{PROG}: error: {message}\n")
    sys.stderr.flush()
    return code


# -- run ----------------------------------------------------------------------------------
def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run a scene into a results folder",
                       description="Run a scene (default: the paper's §V.A case) into a results folder: "
                                   "timeseries.csv, scene.toml, fields.xdmf, run.json, fig9_snapshots.png, "
                                   "fig10.png.")
    p.add_argument("scene", nargs="?", metavar="SCENE.toml",
                   help="scene file, or the name of a shipped scene (paper.toml, oblique.toml, fast.toml); "
                        "default: paper.toml")
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/<scene name>/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="section.key=value",
                   help="override a scene value (TOML syntax: --set tissue.E=3e4 --set friction.law=tanh); "
                        "repeatable")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, warnings and errors only")
    p.add_argument("--verbose", "-v", action="store_true", help="debug messages")
    p.set_defaults(func=cmd_run)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_run(args) -> int:
    from needle_dolfinx import output, scene as sc
    # 1. Validate everything before anything is created.
    source = args.scene if args.scene is not None else "paper.toml"
    try:
        scene = sc.load(source, args.overrides)
    except sc.SceneError as e:
        return _fail(str(e))
    out = Path(args.out) if args.out else Path("results") / scene["scene"]["name"]
    try:
        output.check_out_dir(out)
    except output.OutputError as e:
        return _fail(str(e))

    # 2. Run.
    from mpi4py import MPI
    from needle_dolfinx import logs
    comm = MPI.COMM_WORLD
    logs.setup(quiet=args.quiet, verbose=args.verbose, rank=comm.rank)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    progress = not args.quiet and sys.stderr.isatty()
    scene_file = str(sc.resolve_path(source).resolve())
    info = output.run(scene, out, comm=comm, progress=progress, scene_file=scene_file,
                      command=[PROG] + sys.argv[1:])
    if info.status == "completed":
        return EXIT_OK
    if info.status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_FAILED


# -- plot ---------------------------------------------------------------------------------
def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="redraw the figures of a results folder",
                       description="Redraw fig9_snapshots.png and fig10.png from a results folder alone.")
    p.add_argument("folder", metavar="DIR", help="results folder")
    p.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    from needle_dolfinx import logs, plotting
    log = logs.setup(quiet=args.quiet, jit=False)  # no DOLFINx needed to plot
    try:
        made = plotting.plot_folder(args.folder)
    except plotting.PlotError as e:
        return _fail(str(e))
    for p in made:
        log.info(f"wrote {p}")
    return EXIT_OK


# -- bench --------------------------------------------------------------------------------
def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="measure speed and accuracy into bench.json and plots",
                       description="Per-step cost against the bare solve, the paper scene's rate, the solver "
                                   "table, work-precision and the stability sweep (benchmarks/ of a source "
                                   "checkout). --quick runs a reduced grid in a few minutes.")
    p.add_argument("--quick", action="store_true", help="reduced grid (a few minutes)")
    p.add_argument("--out", metavar="DIR", default="bench", help="output folder (default: bench/)")
    p.add_argument("--only", metavar="PARTS", default=None,
                   help="comma-separated parts to (re)run into an existing bench.json: per_step, "
                        "paper_scene, solvers, work_precision, stability, scaling, parity")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    try:
        from benchmarks import run as bench_run  # installed with the source checkout
    except ImportError:
        return _fail("bench needs a source checkout (the benchmarks package is not installed)")
    from needle_dolfinx import logs
    log = logs.setup(quiet=args.quiet)
    from tqdm import tqdm
    only = [p.strip() for p in args.only.split(",") if p.strip()] if args.only else None
    unknown = sorted(set(only or ()) - set(bench_run.SECTIONS))
    if unknown:
        return _fail(f"bench --only: unknown part {unknown[0]!r}; choose from {', '.join(bench_run.SECTIONS)}")
    total = len(only or bench_run.SECTIONS)
    bar = None if args.quiet or not sys.stderr.isatty() else tqdm(total=total, desc="bench", unit="part")

    def tick(what: str) -> None:
        log.info("bench: %s", what)
        if bar is not None:
            bar.set_postfix_str(what)
            bar.update(1)

    res = bench_run.run(Path(args.out), quick=args.quick, progress=tick, only=only)
    if bar is not None:
        bar.close()
    if "per_step" in res and "paper_scene" in res:
        ps, pp = res["per_step"], res["paper_scene"]
        log.info("bench: step/bare solve at h = 1 mm: %.2f; paper scene %.0f steps/s (%.1f s)",
                 ps["ratio_step_to_bare_solve"], pp["steps_per_second"], pp["wall_s"])
    log.info("bench: wrote %s", Path(args.out) / "bench.json")
    return EXIT_OK


# -- fit, compare ----------------------------------------------------------------------------
def _recording_args(p) -> None:
    p.add_argument("--columns", required=True, metavar="SPEC",
                   help="which columns hold time, the needle's displacement (increasing when inserting) "
                        "and the axial force (positive resisting insertion), with scales to SI: "
                        "t=COL*SCALE,depth=COL*SCALE,force=COL*SCALE ('-COL' flips a sign)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="section.key=value",
                   help="override a scene value (repeatable)")
    p.add_argument("--simulated-force", dest="force_column", default=None, metavar="NAME",
                   help="the simulated force compared: needle_force, friction_total or bottom_force "
                        "(the bottom reaction along the axis); default: needle_dolfinx.fitting.DEFAULT_FORCE")
    p.add_argument("--tare", choices=("force", "depth", "none"), default="force",
                   help="the force offset: the mean before contact (force, default), the samples with the "
                        "tip above the surface by needle.depth0 (depth), or none")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty results folder")


def _add_fit(sub) -> None:
    p = sub.add_parser("fit", help="fit scene parameters to a measured force recording",
                       description="Bounded least squares of the simulated needle force, driven by the "
                                   "recording's displacement, on the measured force: fit.json (values, "
                                   "standard errors, correlations, AIC/BIC), fitted.toml, fit.png, "
                                   "fit_timeseries.csv.")
    p.add_argument("recording", metavar="MEASURED.csv", help="the recording (CSV with a header)")
    _recording_args(p)
    p.add_argument("--scene", default="puncture.toml", metavar="SCENE.toml",
                   help="the scene whose values are the starts (default: puncture.toml, a blunt needle "
                        "with puncture, cutting and friction)")
    p.add_argument("--params", required=True, metavar="KEY[=LO:HI],...",
                   help="numeric scene keys to fit, with optional bounds (e.g. tissue.E=1e3:1e6,friction.K)")
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/fit-<recording name>/)")
    p.add_argument("--quick", action="store_true",
                   help="search on a mesh and time step twice as coarse, finish with one run at the scene's")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="processes for the forward runs (default: the core count)")
    p.set_defaults(func=cmd_fit)


def _add_compare(sub) -> None:
    p = sub.add_parser("compare", help="run a scene on a recording's motion and compare the force",
                       description="Run a scene driven by the recording's displacement (its own motion "
                                   "replaced): compare.json (rmse_N, nrmse, r2, peak-force and "
                                   "puncture-time errors) and compare.png.")
    p.add_argument("scene", metavar="SCENE.toml", help="the scene (e.g. a fit's fitted.toml)")
    p.add_argument("recording", metavar="MEASURED.csv", help="the recording (CSV with a header)")
    _recording_args(p)
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/compare-<recording name>/)")
    p.set_defaults(func=cmd_compare)


def _calibration(args, scene_file: str):
    """The scene and the simulator's model factory of fit/compare; raises on bad input."""
    from needle_dolfinx import fitting, scene as sc
    force = args.force_column or fitting.DEFAULT_FORCE
    if force not in fitting.FORCES:
        raise sc.SceneError(f"--simulated-force {force!r}: must be one of {', '.join(fitting.FORCES)}")
    return sc.load(scene_file, args.overrides), fitting.scene_factory(force)


def _input_errors():
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import ParamsError, ResultsError
    from needle_dolfinx.recording import RecordingError, SpecError
    return (sc.SceneError, ParamsError, ResultsError, RecordingError, SpecError)


def cmd_fit(args) -> int:
    from needle_dolfinx.calibration import fit_recording
    if args.jobs is not None and args.jobs < 1:
        return _fail(f"--jobs {args.jobs}: must be >= 1")
    try:
        scene, factory = _calibration(args, args.scene)
        res, folder = fit_recording(args.recording, args.columns, scene, args.params, factory,
                                    out=args.out, quick=args.quick, jobs=args.jobs,
                                    overwrite=args.overwrite, tare_mode=args.tare)
    except _input_errors() as e:
        return _fail(str(e))
    for k, v in res.params.items():
        print(f"{k} = {v:.6g} ± {res.std_errors[k]:.3g}")
    print(f"{res.status}: rmse {res.rmse_N:.4g} N (nrmse {res.nrmse:.3g}), {res.n_simulations} simulations "
          f"({res.n_failed} failed), {res.wall_s:.1f} s -> {folder}")
    return EXIT_OK if res.status != "failed" else EXIT_FAILED


def cmd_compare(args) -> int:
    from needle_dolfinx.calibration import compare_recording
    try:
        scene, factory = _calibration(args, args.scene)
        m, folder = compare_recording(scene, args.recording, args.columns, factory, out=args.out,
                                      overwrite=args.overwrite, tare_mode=args.tare)
    except _input_errors() as e:
        return _fail(str(e))
    except RuntimeError as e:  # the simulation failed (diverged)
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__, EXIT_FAILED)
    print(f"rmse {m['rmse_N']:.4g} N (nrmse {m['nrmse']:.3g}, r2 {m['r2']:.4f}) -> {folder}")
    return EXIT_OK


#: The subcommands, each one function adding its parser.
SUBCOMMANDS = [_add_run, _add_plot, _add_bench, _add_fit, _add_compare]


def build_parser() -> argparse.ArgumentParser:
    from needle_dolfinx import __version__
    parser = _Parser(prog=PROG, description="Rigid needle insertion into Kelvin-Voigt tissue with friction "
                                            "by the Local Constraint Method (DOLFINx).")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as e:
        return _fail(str(e))
    try:
        return args.func(args)
    except KeyboardInterrupt:  # outside a run (set-up, plotting): no traceback
        sys.stderr.write(f"{PROG}: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
