"""The ``needle-dolfinx`` command (also ``python -m needle_dolfinx.cli``).

More in docs/design.md, "Module notes", `needle_dolfinx.cli`.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path

PROG = "needle-dolfinx"

def leave_signals_to_us() -> None:
    """Keep PETSc from installing its signal handler (it turns SIGHUP and SIGPIPE into an
    MPI_Abort, exit 59): PETSc reads ``PETSC_OPTIONS`` when petsc4py first initializes it,
    so this must run before anything imports petsc4py. Open MPI's handler of SIGABRT is left
    out too (``OMPI_MCA_opal_signal``, read at MPI's initialization; the user's value kept):
    it prints a backtrace with calls that are not async-signal-safe, and an abort landing
    inside malloc can hang the process there instead of ending it, so the watchdog never
    sees the end. SIGBUS, SIGFPE and SIGSEGV keep its backtrace."""
    opts = os.environ.get("PETSC_OPTIONS", "")
    if "-no_signal_handler" not in opts.split():
        os.environ["PETSC_OPTIONS"] = (opts + " -no_signal_handler").strip()
    os.environ.setdefault("OMPI_MCA_opal_signal", "7,8,11")

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block), as for every other bad input."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise UsageError(f"{message} (see {self.prog} --help)")


def _say(line: str) -> None:
    """One line on stderr (rank 0 only); a closed stderr is not an error."""
    from needle_dolfinx.signals import say
    say(line)


#: The longest error line, characters: a value echoed from a user's input (a 2 MB scene
#: name) is cut in the middle.
MAX_LINE = 400


def _fail(message: str, code: int = EXIT_USAGE) -> int:
    line = " ".join(str(message).split())  # one line, whatever the message holds
    if len(line) > MAX_LINE:
        line = f"{line[:MAX_LINE // 2]} ...<{len(line) - MAX_LINE} characters>... {line[-MAX_LINE // 2:]}"
    _say(f"{PROG}: error: {line}")
    return code


def _environment() -> str | None:
    """Why DOLFINx and MPI cannot start here (an unwritable JIT cache or TMPDIR), or None."""
    from needle_dolfinx.resources import environment_errors
    errors = environment_errors()
    return errors[0] if errors else None


def _add_allow_code(p) -> None:
    p.add_argument("--allow-code", action="store_true",
                   help="let the scene name Python code (tissue.model = 'file.py:Class' or 'module:Class'), "
                        "which is imported and run: only for a scene you trust")


# -- run ----------------------------------------------------------------------------------
def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run a scene into a results folder",
                       description="Run a scene (default: the paper's §V.A case) into a results folder: "
                                   "timeseries.csv, scene.toml, fields.xdmf, run.json, fig9_snapshots.png, "
                                   "fig10.png.")
    p.add_argument("scene", nargs="?", metavar="SCENE.toml",
                   help="scene file, or the name of a shipped scene (paper.toml, oblique.toml, fast.toml); "
                        "default: paper.toml")
    p.add_argument("--out", metavar="DIR",
                   help="results folder (default: results/<scene name>/); refused if it exists and is not "
                        "empty, unless it holds an earlier run's results and --overwrite is given; a folder "
                        "that is not a results folder is never written into; one run at a time (run.lock)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (only the files a run writes)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="section.key=value",
                   help="override a scene value (TOML syntax: --set tissue.E=3e4 --set friction.law=tanh); "
                        "repeatable")
    _add_allow_code(p)
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, warnings and errors only")
    p.add_argument("--verbose", "-v", action="store_true", help="debug messages")
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from needle_dolfinx import output, scene as sc
    # 1. Validate everything before anything is created.
    source = args.scene if args.scene is not None else "paper.toml"
    try:
        scene = sc.load(source, args.overrides, allow_code=args.allow_code, defer_code=True)
    except sc.SceneError as e:
        return _fail(str(e))
    try:
        out = output.check_out_dir(args.out if args.out is not None else Path("results") / scene.scene.name,
                                   overwrite=args.overwrite)
    except output.OutputError as e:
        return _fail(str(e))
    try:  # the scene's code (with --allow-code) only after the cheap checks
        sc.check_code(scene)
        sc.check_resources(scene)
    except sc.SceneError as e:
        return _fail(str(e))
    if (bad := _environment()) is not None:
        return _fail(bad)

    # 2. Run.
    from mpi4py import MPI
    from needle_dolfinx import logs
    from needle_dolfinx.simulation import runner
    comm = MPI.COMM_WORLD
    log = logs.setup(quiet=args.quiet, verbose=args.verbose, rank=comm.rank)
    for note in scene.notes:  # decided by the validation, before the logger is set up
        log.info(note)
    progress = not args.quiet and sys.stderr.isatty()
    scene_file = str(sc.resolve_path(source).resolve())
    try:
        info = runner.run(scene, out, comm=comm, progress=progress, scene_file=scene_file,
                          command=[PROG] + sys.argv[1:], overwrite=args.overwrite, strict=True)
    except output.OutputError as e:  # refused or unwritable before the run: on every rank
        return _fail(str(e))
    except Exception:  # recorded as failed in run.json (its traceback too) and logged
        return EXIT_FAILED
    if info.status == "completed":
        return EXIT_OK
    if info.status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_FAILED


# -- plot ---------------------------------------------------------------------------------
def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="redraw the figures of a results folder",
                       description="Redraw fig9_snapshots.png and fig10.png from a results folder alone "
                                   "(a truncated last row of timeseries.csv is skipped with a warning).")
    p.add_argument("folder", metavar="DIR", help="results folder")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where to write the figures (default: the results folder itself); a folder that "
                        "is not a results folder is never written into")
    p.add_argument("--overwrite", action="store_true", help="replace the figures of an earlier plot --out")
    p.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    from needle_dolfinx import logs, plotting
    import warnings
    log = logs.setup(quiet=args.quiet, jit=False)  # no DOLFINx needed to plot
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            made = plotting.plot_folder(args.folder, out=args.out, overwrite=args.overwrite)
    except plotting.PlotError as e:
        return _fail(str(e))
    for w in caught:
        if issubclass(w.category, UserWarning):
            log.warning(str(w.message))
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
                        "paper_scene, solvers, work_precision, stability, scaling, parity, 3d, work_precision_3d, "
                        "needle_force")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier bench in --out (only the files bench writes)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    if (bad := _environment()) is not None:  # the benchmarks start MPI when imported
        return _fail(bad)
    try:
        from benchmarks import run as bench_run  # installed with the source checkout
    except ImportError:
        return _fail("bench needs a source checkout (the benchmarks package is not installed)")
    from needle_dolfinx import logs, output, signals
    log = logs.setup(quiet=args.quiet)
    from tqdm import tqdm
    try:
        only = bench_run.parse_only(args.only)
    except ValueError as e:
        return _fail(f"bench {e}")
    try:
        bench_run.check_out(Path(args.out), args.overwrite, bool(only))
    except output.OutputError as e:
        return _fail(str(e))
    signals.hold_compilations()
    total = len(only or bench_run.SECTIONS)
    bar = None if args.quiet or not sys.stderr.isatty() else tqdm(total=total, desc="bench", unit="part")

    def tick(what: str) -> None:
        log.info("bench: %s", what)
        if bar is not None:
            bar.set_postfix_str(what)
            bar.update(1)

    try:
        res = bench_run.run(Path(args.out), quick=args.quick, progress=tick, only=only, overwrite=args.overwrite)
    except output.OutputError as e:
        return _fail(str(e))
    finally:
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
                        "(the bottom reaction along the axis); default: needle_force")
    p.add_argument("--tare", choices=("force", "depth", "none"), default="force",
                   help="the force offset: the mean before contact (force, default), the samples with the "
                        "tip above the surface by needle.depth0 (depth), or none")
    p.add_argument("--motion-tolerance", type=float, default=None, metavar="M",
                   help="drive the simulation by the piecewise-linear path within M metres of every measured "
                        "displacement (the stage's position noise would otherwise be needle-velocity noise); "
                        "default: 5 times the displacement's noise level; 0: the rows as measured")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty results folder")
    _add_allow_code(p)


def _add_fit(sub) -> None:
    p = sub.add_parser("fit", help="fit scene parameters to a measured force recording",
                       description="Bounded least squares of the simulated needle force, driven by the "
                                   "recording's displacement, on the measured force: fit.json (values, "
                                   "standard errors, correlations, AIC/BIC), fitted.toml, fit.png, "
                                   "fit_timeseries.csv.")
    p.add_argument("recording", metavar="MEASURED.csv", nargs="+",
                   help="the recording (CSV with a header); several: fitted at once with shared parameters "
                        "(fit.json gives each trial's RMSE)")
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
    p.add_argument("--models", metavar="NAME,...",
                   help="fit each tissue form (kv, zener, neo-hookean, ogden, veronda-westmann; NAME-prony: "
                        "with one Prony term), each adding its own keys to --params; models.json: AIC, BIC, "
                        "NRMSE before the puncture, in the hold and the retraction; models.png")
    p.add_argument("--diff-step", type=float, default=1e-3, metavar="H",
                   help="the Jacobian's difference step in the scaled parameters (a relative change for "
                        "moduli and forces; default 1e-3); larger where fit.json's jacobian_check says the "
                        "simulated force is rough")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress line (on a terminal it shows the stage, the runs and the best RMSE)")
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


def _calibration(args, scene_file: str, comm=None):
    """The scene and the simulator's model factory of fit/compare (its runs over ``comm``,
    None: one process each); raises on bad input."""
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import simulator
    force = args.force_column or simulator.DEFAULT_FORCE
    if force not in simulator.FORCES:
        raise sc.SceneError(f"--simulated-force {force!r}: must be one of {', '.join(simulator.FORCES)}")
    # the scene's code (with --allow-code) is imported by the forward model, after the
    # recording and the folder are checked
    return (sc.load(scene_file, args.overrides, allow_code=args.allow_code, defer_code=True),
            simulator.scene_factory(force, comm=comm))


def _input_errors():
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import ParamsError, ResultsError
    from needle_dolfinx.inputs.recording import RecordingError, SpecError
    return (sc.SceneError, ParamsError, ResultsError, RecordingError, SpecError)


def _serial_only(command: str) -> str | None:
    """fit runs in one process (its forward runs in ``--jobs`` processes of their own, or
    the workers of an mpi4py.futures pool): under a launcher of several ranks without that
    pool every rank refuses alike (exit 2). (compare's one simulation runs on every rank of
    the launcher: :func:`cmd_compare`.)"""
    if command == "fit":
        from needle_dolfinx.calibration.pools import mpi_pool_workers
        if mpi_pool_workers() > 0:  # rank 0 of `python -m mpi4py.futures`: the others are its workers
            from needle_dolfinx.calibration.pools import petsc_on_self
            petsc_on_self()
            return None
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE"):
        n = os.environ.get(var, "")
        if n.isdigit() and int(n) > 1:
            return (f"{command} runs in one process (its forward runs use --jobs processes); run it "
                    f"without mpirun ({var}={n})" + (", or as `mpirun -n N python -m mpi4py.futures -m "
                                                     "needle_dolfinx fit ...`" if command == "fit" else ""))
    return None


def cmd_fit(args) -> int:
    from needle_dolfinx import signals
    from needle_dolfinx.calibration import fit_recording
    if (bad := _serial_only("fit")) is not None:
        return _fail(bad)
    if args.jobs is not None and args.jobs < 1:
        return _fail(f"--jobs {args.jobs}: must be >= 1")
    if not 0 < args.diff_step < 1:  # also NaN
        return _fail(f"--diff-step {args.diff_step!r}: must be in (0, 1)")
    if (bad := _motion_tolerance_error(args) or _environment()) is not None:
        return _fail(bad)
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(desc="fit", unit="run", dynamic_ncols=True)

    def show(info: dict) -> None:
        if bar is not None:
            best = info["best_rmse_N"]
            bar.set_postfix_str(info["stage"] + ("" if best is None else f", best RMSE {best:.4g} N"), refresh=False)
            bar.update(info["n_simulations"] - bar.n)
    signals.hold_compilations()
    try:
        scene, factory = _calibration(args, args.scene)

        def fit_one(paths, columns, s, spec, out):
            return fit_recording(paths, columns, s, spec, factory, out=out, quick=args.quick, jobs=args.jobs,
                                 warn=lambda line: _say(f"{PROG}: warning: {line}"),
                                 overwrite=args.overwrite, tare_mode=args.tare, diff_step=args.diff_step,
                                 progress=show, motion_tolerance=args.motion_tolerance)
        if args.models:
            return _fit_models(args, scene, fit_one)
        res, folder = fit_one(args.recording, args.columns, scene, args.params, args.out)
    except _input_errors() as e:
        return _fail(str(e))
    finally:
        if bar is not None:
            bar.close()
    if res.status == "interrupted":
        _say(f"{PROG}: warning: fit {res.message}: in {folder} (fit.json, fitted.toml)")
        return EXIT_INTERRUPTED
    for k, v in res.params.items():
        print(f"{k} = {v:.6g} ± {res.std_errors[k]:.3g}")
    print(f"{res.status}: rmse {res.rmse_N:.4g} N (nrmse {res.nrmse:.3g}), {res.n_simulations} simulations "
          f"({res.n_failed} failed), {res.wall_s:.1f} s -> {folder}")
    for w in res.warnings:
        _say(f"{PROG}: warning: {w}")
    return EXIT_OK if res.status != "failed" else EXIT_FAILED


def _fit_models(args, scene, fit_one) -> int:
    """``fit --models``: each model's fit, then the table (best AIC first) on stdout."""
    from needle_dolfinx.calibration import default_out
    from needle_dolfinx.calibration.models import fit_models
    out = args.out or default_out("models", args.recording[0], len(args.recording))
    rows, folder = fit_models(args.recording, args.columns, scene, args.params, args.models, fit_one, out=out,
                              overwrite=args.overwrite)

    def g(x):
        return "-" if x is None or not math.isfinite(x) else f"{x:.4g}"
    print(f"{'model':<24} {'k':>2} {'RMSE N':>9} {'NRMSE':>7} {'AIC':>10} {'dAIC':>8} {'BIC':>10} "
          f"{'before':>7} {'hold':>7} {'retract':>7}")
    for r in rows:
        ph = r["nrmse_phase"]
        print(f"{r['model']:<24} {r['k']:>2} {g(r['rmse_N']):>9} {g(r['nrmse']):>7} {g(r['aic']):>10} "
              f"{g(r['delta_aic']):>8} {g(r['bic']):>10} {g(ph['before_puncture']):>7} {g(ph['hold']):>7} "
              f"{g(ph['retraction']):>7}")
    print(f"-> {folder} (models.json, models.png; each model's fit in its folder)")
    return EXIT_OK if all(r["status"] != "failed" for r in rows) else EXIT_FAILED


def _motion_tolerance_error(args) -> str | None:
    m = args.motion_tolerance
    if m is not None and not (m >= 0 and math.isfinite(m)):  # also NaN
        return f"--motion-tolerance {m!r}: must be a distance in metres >= 0"
    return None


def cmd_compare(args) -> int:
    from needle_dolfinx import signals
    from needle_dolfinx.calibration import compare_recording
    signals.hold_compilations()
    if (bad := _motion_tolerance_error(args) or _environment()) is not None:
        return _fail(bad)
    from mpi4py import MPI
    comm = MPI.COMM_WORLD if MPI.COMM_WORLD.size > 1 else None  # under mpirun: one run over the ranks
    try:
        scene, factory = _calibration(args, args.scene, comm)
        m, folder = compare_recording(scene, args.recording, args.columns, factory, out=args.out,
                                      overwrite=args.overwrite, tare_mode=args.tare,
                                      motion_tolerance=args.motion_tolerance, comm=comm)
    except _input_errors() as e:
        return _fail(str(e))
    except RuntimeError as e:  # the simulation failed (diverged)
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__, EXIT_FAILED)
    if comm is None or comm.rank == 0:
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
    leave_signals_to_us()
    started = time.time()
    # the stop signals first: from here on a stop is one line and exit code 130
    from needle_dolfinx import signals
    signals.streams_to_devnull()
    watch = signals.StopWatch(EXIT_INTERRUPTED, PROG) if threading.current_thread() is threading.main_thread() else None
    rc = EXIT_INTERRUPTED
    try:
        try:
            args = build_parser().parse_args(argv)
        except UsageError as e:
            rc = _fail(str(e))
            return rc
        rc = args.func(args)
        return rc
    except KeyboardInterrupt as e:  # outside a run (set-up, plotting): no traceback
        _say(f"{PROG}: interrupted by {getattr(e, 'signal_name', 'SIGINT')}")
        rc = EXIT_INTERRUPTED
        return rc
    finally:
        if rc == EXIT_INTERRUPTED and "dolfinx" in sys.modules:
            # a stop inside FFCx's compilation leaves its module claimed but never built,
            # and every later run would wait for it and time out
            _release_jit(started)
        if watch is not None:
            watch.close()


def _release_jit(started: float) -> None:
    try:
        from needle_dolfinx.compat import release_unfinished_jit
        for c in release_unfinished_jit(started):
            _say(f"{PROG}: the unfinished JIT module {c.name} marked failed (it compiles afresh next time)")
    except BaseException:  # a second stop, a cache that cannot be read: nothing more to do
        pass


if __name__ == "__main__":
    sys.exit(main())
