"""The ``needle-dolfinx`` command (also ``python -m needle_dolfinx.cli``).

    needle-dolfinx run [SCENE.toml] [--out DIR] [--set section.key=value ...] [--quiet]
    needle-dolfinx plot DIR
    needle-dolfinx bench [--quick] [--only PARTS] [--out DIR]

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
                        "paper_scene, solvers, work_precision, stability, scaling, parity, needle_force")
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


#: The subcommands, each one function adding its parser.
SUBCOMMANDS = [_add_run, _add_plot, _add_bench]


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
