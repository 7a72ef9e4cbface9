"""The ``socs`` command line.

Exit status: 0 success (warnings allowed), 1 errors in a spec, 2 usage errors.
No input produces a Python traceback: an unexpected exception is reported as
an internal error with exit status 3 (and is a bug to report).
"""

from __future__ import annotations

import argparse
import sys
import traceback

from . import __version__
from .diagnostics import sort_key
from .driver import run
from .report import check_report

EXIT_OK, EXIT_ERRORS, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="socs",
        description="Compile second order constrained systems (L, C_K, C_V), thermo-mechanical "
                    "systems included, into equations of motion and code.",
        epilog="Run 'socs COMMAND --help' for the options of a command.")
    ap.add_argument("--version", action="version", version=f"socs-compiler {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    chk = sub.add_parser(
        "check", help="load and analyse specs, print the model and every diagnostic",
        description="Load each SPEC, report every mistake with its location, and print the "
                    "coordinates (M/T), parameters, kinematic constraints by differential order, "
                    "the variational constraints and their generic rank, and the derived "
                    "equations of motion with the structural verdict.")
    chk.add_argument("specs", nargs="+", metavar="SPEC", help="a .socs file")
    chk.add_argument("--latex", action="store_true", help="also print the equations in LaTeX")
    chk.add_argument("--quiet", "-q", action="store_true", help="print diagnostics only")
    return ap


def _print_diagnostics(items, stream) -> None:
    for d in sorted(items, key=sort_key):
        print(d.render(), file=stream)


def cmd_check(args) -> int:
    status = EXIT_OK
    for path in args.specs:
        comp = run(path)
        if not args.quiet and comp.model is not None:
            print(check_report(comp, latex=args.latex))
        _print_diagnostics(comp.diagnostics, sys.stderr)
        errors = sum(d.severity == "error" for d in comp.diagnostics)
        warnings = sum(d.severity == "warning" for d in comp.diagnostics)
        if errors:
            status = EXIT_ERRORS
            print(f"{path}: {errors} error{'s' * (errors != 1)}, "
                  f"{warnings} warning{'s' * (warnings != 1)}", file=sys.stderr)
    return status


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:          # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return {"check": cmd_check}[args.command](args)
    except KeyboardInterrupt:
        print("socs: interrupted", file=sys.stderr)
        return 130
    except Exception:                   # pragma: no cover - a bug, reported without a traceback
        tb = traceback.extract_tb(sys.exc_info()[2])[-1]
        print(f"socs: internal error: {sys.exc_info()[1]!r} at {tb.filename}:{tb.lineno}; "
              "this is a bug in socs-compiler, please report it with the spec", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
