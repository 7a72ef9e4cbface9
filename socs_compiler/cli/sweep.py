"""``socs sweep``: many simulations of one spec over a grid or samples of parameters, on Dask.

Every mistake in the options is one ``socs: error: ...`` line and exit status 1, found
before anything is computed or written; see docs/sweep.md.
"""

from __future__ import annotations

import os
import sys

from ..runtime.simulate import DEFAULT_ATOL, DEFAULT_POINTS, DEFAULT_RTOL, METHODS
from .messages import EXIT_OK
from .options import assignments, error_printer, size_overrides


def add_arguments(ap) -> None:
    """The options of ``socs sweep`` (on an argparse parser)."""
    ap.add_argument("spec", metavar="SPEC", help="a .socs file")
    ap.add_argument("--t-end", required=True, type=float, metavar="T", help="end time")
    ap.add_argument("--t-start", type=float, default=0.0, metavar="T0",
                    help="start time (default 0)")
    ap.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES",
                    help="a swept parameter (repeatable; several form their product): "
                         "NAME=START:STOP:COUNT (numpy.linspace, both ends included) or "
                         "NAME=A,B,C")
    ap.add_argument("--sample", type=int, metavar="N",
                    help="draw N points from the distributions of --dist")
    ap.add_argument("--dist", action="append", default=[], metavar="NAME=DIST",
                    help="a sampled parameter (repeatable): NAME=uniform(a,b), "
                         "NAME=normal(mu,sigma) or NAME=loguniform(a,b)")
    ap.add_argument("--seed", type=int, default=0, metavar="S",
                    help="seed of the samples (numpy.random.default_rng; default 0: a rerun "
                         "draws the same runs, and resumes)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter for every run (repeatable)")
    ap.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                    help="initial value of a coordinate or velocity for every run (repeatable)")
    ap.add_argument("--size", action="append", default=[], metavar="NAME=N",
                    help="set a size of the spec's 'sizes' section (repeatable)")
    ap.add_argument("--outputs", default="", metavar="A,B",
                    help="outputs (or coordinates, velocities) stored at every output point "
                         "(dims run, time); the final "
                         "state, the final outputs and the checks are always stored")
    ap.add_argument("--out", required=True, metavar="STORE.zarr",
                    help="the Zarr store to write (run again to resume an interrupted sweep)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace a store at --out that holds another (or the same) sweep")
    ap.add_argument("--batch", type=int, default=None, metavar="B",
                    help="runs per task and per chunk of the store (default 64)")
    ap.add_argument("--workers", type=int, default=None, metavar="W",
                    help="worker processes of the local cluster (default: the cores)")
    ap.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run on the Dask scheduler at this address (also $SOCS_SCHEDULER) "
                         "instead of a local cluster")
    ap.add_argument("--rtol", type=float, default=DEFAULT_RTOL, metavar="R",
                    help=f"relative tolerance (default {DEFAULT_RTOL:g})")
    ap.add_argument("--atol", type=float, default=DEFAULT_ATOL, metavar="A",
                    help=f"absolute tolerance (default {DEFAULT_ATOL:g})")
    ap.add_argument("--points", type=int, default=DEFAULT_POINTS, metavar="N",
                    help=f"output points (default {DEFAULT_POINTS})")
    ap.add_argument("--method", choices=METHODS, default="Radau",
                    help="stiff integrator (default Radau)")
    ap.add_argument("--backend", choices=("c", "numpy"), default=None,
                    help="generated code to run (default C when a compiler is found)")
    ap.add_argument("--plot", metavar="FIG.png",
                    help="draw --z over --x (lines) or over --x and --y (a heat map)")
    ap.add_argument("--x", metavar="PARAMETER", help="the swept parameter of the plot's x axis")
    ap.add_argument("--y", metavar="PARAMETER", help="the swept parameter of the y axis (heat map)")
    ap.add_argument("--z", metavar="VALUE",
                    help="the value drawn: a final coordinate or velocity, a final output, or "
                         "a check (energy_error, invariant_drift, min_sigma, seconds)")
    ap.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")


def command(args, stdout=None, stderr=None) -> int:
    """``socs sweep``: 0 on success, 1 on any error (no traceback, no store at --out)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr

    error = error_printer(stderr)

    from ..runtime.errors import BuildError, LoadError, SimulationError, UnknownNameError
    from ..runtime.sweep import DEFAULT_BATCH, SweepError, require_dependencies, sweep
    from ..runtime.sweep_plot import check_plot, plot_sweep
    from ..runtime.sweep_points import parse_dist, parse_grid
    try:
        require_dependencies()
    except SweepError as exc:
        return error(exc)
    try:
        grid = dict(_unique([parse_grid(g) for g in args.grid], "--grid"))
        dist = dict(_unique([parse_dist(d) for d in args.dist], "--dist"))
        params = assignments(args.set, "--set")
        init = assignments(args.init, "--init")
        sizes = size_overrides(args.size)
        outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
        batch = DEFAULT_BATCH if args.batch is None else args.batch
        if batch < 1:
            raise SweepError(f"--batch must be at least 1, not {batch}")
        if args.workers is not None and args.workers < 1:
            raise SweepError(f"--workers must be at least 1, not {args.workers}")
        if args.plot is None and (args.x or args.y or args.z):
            raise SweepError("--x, --y and --z go with --plot FIG.png")
        if args.plot and not os.path.isdir(os.path.dirname(os.path.abspath(args.plot))):
            raise SweepError(f"--plot {args.plot}: its folder does not exist")
    except ValueError as exc:               # SweepError too
        return error(exc)
    out = os.path.abspath(args.out)
    from ..runtime.api import load
    try:
        spec = load(args.spec, sizes=sizes)
    except LoadError as exc:
        print(str(exc).split("\n", 1)[1] if "\n" in str(exc) else exc, file=stderr)
        return error(f"{args.spec}: cannot sweep")
    try:
        model = spec.compile(args.backend)
    except BuildError as exc:
        return error(exc)
    if args.plot:
        try:
            check_plot(args.x, args.y, args.z, [*grid, *dist],
                       model.coordinate_names + model.velocity_names, model.output_names)
        except SweepError as exc:
            return error(exc)
    computed = []
    # Dask's text bar writes to standard output: only on a terminal
    progress = getattr(stdout, "isatty", lambda: False)() and not args.quiet
    try:
        ds = sweep(model, args.t_end, grid=grid, samples=args.sample, dist=dist, seed=args.seed,
                   params=params, init=init, outputs=outputs, out=out, batch=batch,
                   workers=args.workers, scheduler=args.scheduler, overwrite=args.overwrite,
                   progress=progress, t_start=args.t_start, rtol=args.rtol, atol=args.atol,
                   points=args.points, method=args.method,
                   _hooks={"on_batch": computed.append})
    except (SweepError, UnknownNameError, SimulationError) as exc:
        return error(exc)
    except OSError as exc:
        return error(f"cannot write {args.out}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        raise
    except Exception as exc:                # the engine (a lost scheduler...): resumable
        return error(f"the sweep stopped ({type(exc).__name__}: {exc}); the batches written "
                     f"are kept: run the same command again to resume")
    status = ds["status"].values
    ok = int((status == "ok").sum())
    if not args.quiet:
        runs = status.size
        print(f"wrote {args.out}: {runs} runs ({ok} ok, {runs - ok} failed), "
              f"{len(computed)} batches computed now", file=stdout)
    if args.plot:
        try:
            plot_sweep(ds, args.plot, args.x, args.z, args.y, [*grid, *dist])
        except SweepError as exc:
            return error(exc)
        except OSError as exc:
            return error(f"cannot write {args.plot}: {exc.strerror or exc}")
        if not args.quiet:
            print(f"wrote {args.plot}", file=stdout)
    return EXIT_OK


def _unique(pairs, option):
    from ..runtime.sweep_points import SweepError
    seen = set()
    for name, _ in pairs:
        if name in seen:
            raise SweepError(f"{option} {name}: given twice")
        seen.add(name)
    return pairs
