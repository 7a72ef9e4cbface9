"""``socs simulate``: options, progress bar, summary, CSV and plots of one simulation."""

from __future__ import annotations

import time

from ..runtime.elision import LIST_HEAD, LIST_MAX, LIST_TAIL
from ..runtime.errors import SimulationError
from ..runtime.plot import plot
from ..runtime.result import SUMMARY_ROWS
from ..runtime.simulate import DEFAULT_ATOL, DEFAULT_POINTS, DEFAULT_RTOL, METHODS
from .options import assignments, error_printer, size_overrides


# --------------------------------------------------------------------------
# the command line: socs simulate
# --------------------------------------------------------------------------
def add_arguments(ap) -> None:
    """The options of ``socs simulate`` (on an argparse parser)."""
    ap.add_argument("spec", metavar="SPEC", help="a .socs file")
    ap.add_argument("--t-end", required=True, type=float, metavar="T", help="end time")
    ap.add_argument("--t-start", type=float, default=0.0, metavar="T0",
                    help="start time (default 0)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter (repeatable); the others keep the spec's defaults; "
                         "in a spec with units a value may carry one, kappa=0.3[W/(m^2*K)], "
                         "converted to the spec's unit")
    ap.add_argument("--size", action="append", default=[], metavar="NAME=N",
                    help="set a size of the spec's 'sizes' section (repeatable), e.g. --size N=100")
    ap.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                    help="initial value of a coordinate (x=15, T=25) or velocity (\"x'=0\") "
                         "(repeatable); the spec's initial values fill the rest, and the state "
                         "is found by consistent initialisation")
    ap.add_argument("--rtol", type=float, default=DEFAULT_RTOL, metavar="R",
                    help=f"relative tolerance (default {DEFAULT_RTOL:g})")
    ap.add_argument("--atol", type=float, default=DEFAULT_ATOL, metavar="A",
                    help=f"absolute tolerance (default {DEFAULT_ATOL:g})")
    ap.add_argument("--points", type=int, default=DEFAULT_POINTS, metavar="N",
                    help=f"output points, equally spaced, both ends included "
                         f"(default {DEFAULT_POINTS})")
    ap.add_argument("--method", choices=METHODS, default="Radau",
                    help="stiff integrator of scipy, with the generated Jacobian (default Radau)")
    ap.add_argument("--backend", choices=("c", "numpy"), default=None,
                    help="generated code to run: C (the default when a C compiler is found; "
                         "the library is cached by a hash of the code) or numpy")
    ap.add_argument("--full-summary", action="store_true",
                    help=f"list every coordinate and value in the summary (by default a model "
                         f"with more than {SUMMARY_ROWS} coordinates shows its first 20 and "
                         f"last 10, and lists of more than {LIST_MAX} values their first "
                         f"{LIST_HEAD} and last {LIST_TAIL})")
    ap.add_argument("--no-cache", action="store_true",
                    help="compile the spec even if an identical compilation is in the cache "
                         "(see $SOCS_COMPILE_CACHE in docs/simulate.md)")
    ap.add_argument("--csv", metavar="FILE",
                    help="write t, every coordinate, every velocity (x'), every output, one row "
                         "per output point ('-': standard output, the summary then goes to "
                         "standard error)")
    ap.add_argument("--plot", metavar="FILE",
                    help="draw the coordinates and temperatures, and the entropies (needs "
                         "matplotlib); a FILE containing {panel} gets one file per panel, "
                         "{panel} replaced by temperatures (or coordinates) and entropies")
    ap.add_argument("--sensitivities", metavar="P1,P2,...",
                    help="also integrate the forward sensitivities dy/dp of these parameters "
                         "(S' = J_y S + J_p, see docs/simulate.md): the summary lists them at "
                         "the end time, and --csv gets a column 'd c/d p' for every column c "
                         "and parameter p")
    ap.add_argument("--project", action="store_true",
                    help="keep the state on the constraints kept as invariants: integrate from "
                         "output point to output point and project the state onto r = 0 at "
                         "each (NAME_project) before going on; no effect on a model without "
                         "invariants (a note says so)")
    ap.add_argument("--quiet", "-q", action="store_true", help="print no summary")


class _Progress:
    """A one-line progress bar on a terminal, shown only after the first second."""

    def __init__(self, name, t0, t_end, stream, delay=1.0):
        self.name, self.t0, self.t_end, self.stream, self.delay = name, t0, t_end, stream, delay
        self.start = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def __call__(self, t):
        now = time.perf_counter()
        if now - self.start < self.delay or now - self.last < 0.1:
            return
        self.last = now
        frac = min(1.0, max(0.0, (t - self.t0) / (self.t_end - self.t0)))
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.name}: t = {t:<10.4g} [{bar:<30}] {100 * frac:3.0f}%")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.shown:
            self.stream.write("\r" + " " * (len(self.name) + 60) + "\r")
            self.stream.flush()


def command(args, stdout=None, stderr=None) -> int:
    """``socs simulate``: 0 on success, 1 on errors (spec, names, values, integration),
    2 on malformed options."""
    import sys

    from ..runtime.api import load
    from ..runtime.errors import BuildError, LoadError, UnknownNameError
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr

    error = error_printer(stderr)

    try:
        param_units: dict[str, str] = {}
        init_units: dict[str, str] = {}
        params = assignments(args.set, "--set", param_units)
        init = assignments(args.init, "--init", init_units)
        sizes = size_overrides(args.size)
    except ValueError as exc:
        return error(exc, 2)
    from .progress import CompileProgress
    compiling = CompileProgress(args.spec, stderr)
    try:
        spec = load(args.spec, sizes=sizes, cache=False if args.no_cache else None,
                    progress=compiling)
    except LoadError as exc:
        compiling.close()
        print(str(exc).split("\n", 1)[1] if "\n" in str(exc) else exc, file=stderr)
        n = sum(d.severity == "error" for d in exc.diagnostics)
        return error(f"{args.spec}: cannot simulate ({n} error{'s' * (n != 1)})" if n else
                     f"{args.spec}: cannot simulate")
    compiling.close()
    for d in sorted(spec.diagnostics, key=_sort_key()):
        print(d.render(), file=stderr)
    from ..runtime.units import convert_all
    try:
        convert_all(spec.meta, params, param_units, "--set")
        convert_all(spec.meta, init, init_units, "--init")
    except ValueError as exc:
        return error(exc)
    try:
        model = spec.compile(args.backend)
    except BuildError as exc:
        return error(exc)
    isatty = getattr(stderr, "isatty", lambda: False)()
    progress = _Progress(model.name, args.t_start, args.t_end, stderr) if isatty else None
    sens = [n.strip() for n in (args.sensitivities or "").split(",") if n.strip()]
    if args.sensitivities is not None and not sens:
        return error("--sensitivities: expected parameter names separated by commas", 2)
    if args.project and sens:
        return error("--project cannot be combined with --sensitivities (the sensitivities "
                     "would need the derivative of the projection)", 2)
    if args.project and not model.ninv:
        print(f"socs: note: {model.name} has no invariants (no constraint can drift): "
              "--project changes nothing", file=stderr)
    try:
        result = model.simulate(args.t_end, init=init, params=params, t_start=args.t_start,
                                rtol=args.rtol, atol=args.atol, points=args.points,
                                method=args.method, progress=progress,
                                sensitivities=sens or None, project=args.project)
    except UnknownNameError as exc:
        return error(f"{exc}")
    except SimulationError as exc:
        return error(exc)
    finally:
        if progress is not None:
            progress.close()
    summary_stream = stdout
    try:
        if args.csv == "-":
            result.to_csv(stdout)
            summary_stream = stderr
        elif args.csv:
            result.to_csv(args.csv)
    except OSError as exc:
        return error(f"cannot write {args.csv}: {exc.strerror or exc}")
    written = []
    if args.plot:
        try:
            written = plot(result, args.plot)
        except SimulationError as exc:
            return error(exc)
        except OSError as exc:
            return error(f"cannot write {args.plot}: {exc.strerror or exc}")
    if not args.quiet:
        print(result.summary_text(full=args.full_summary), file=summary_stream)
        if sens:
            print(sensitivity_summary(result), file=summary_stream)
        if args.csv and args.csv != "-":
            print(f"wrote {args.csv} ({result.t.size} rows)", file=summary_stream)
        for f in written:
            print(f"wrote {f}", file=summary_stream)
    return 0


def sensitivity_summary(result) -> str:
    """The sensitivities dy/dp of the state at the end time, one line per parameter."""
    m = result.model
    lines = [f"sensitivities dy/dp at t = {result.t[-1]:.10g} (state {', '.join(m.state_names)}):"]
    for j, pname in enumerate(result.sensitivity_names):
        vals = ", ".join(f"d {n}/d {pname} = {v:+.6g}"
                         for n, v in zip(m.state_names, result.sensitivities[-1, :, j]))
        lines.append(f"  {pname}: {vals}" if m.ny <= 12 else
                     f"  {pname}: max |dy/d {pname}| = "
                     f"{abs(result.sensitivities[-1, :, j]).max():.6g} (--csv has every value)")
    return "\n".join(lines)


def _sort_key():
    from ..diagnostics import sort_key
    return sort_key
