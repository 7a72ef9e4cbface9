"""The ``socs`` command line.

Exit status: 0 success (warnings allowed), 1 errors in a spec, 2 usage errors.
No input produces a Python traceback: an unexpected exception is reported as
an internal error with exit status 3 (and is a bug to report).

The top of the program: one module per command (``check``, ``compile``,
``fmu``, ``simulate``, ``sweep``, ``fit``), what they print (``messages``, ``report``) and the
progress line (``progress``, given to the runtime as a callback).  Nothing in
the package imports the CLI.

May import: everything below it (``socs_compiler.runtime``, ``socs_compiler.driver``
and the stages).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from .. import __version__
from .fit import DESCRIPTION as FIT_DESCRIPTION
from .fit import add_arguments as add_fit_arguments
from .messages import EXIT_ERRORS, EXIT_INTERNAL, EXIT_OK, EXIT_USAGE
from .simulate import add_arguments as add_simulate_arguments
from .sweep import add_arguments as add_sweep_arguments

# command -> (module, function), imported when the command runs: the compiler (sympy,
# symengine, the stages) is imported only by the commands that compile, so that a
# simulation whose compilation is in the cache starts without it
COMMANDS = {"check": ("check", "cmd_check"), "compile": ("compile", "cmd_compile"),
            "simulate": ("simulate", "command"), "sweep": ("sweep", "command"),
            "fit": ("fit", "command")}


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
    chk.add_argument("--full", action="store_true",
                     help="print every equation and the signature matrix of a large model "
                          "(by default a section of more than 60 items shows its first 30 "
                          "and last 10, a list of more than 64 its first 24 and last 8, and "
                          "a signature matrix of more than 40 unknowns its size)")
    chk.add_argument("--size", action="append", default=[], metavar="NAME=N",
                     help="set a size of the spec's 'sizes' section (repeatable), e.g. --size N=100")
    chk.add_argument("--expand", action="store_true",
                     help="print the SOCS triple (L, C_K, C_V) as a plain spec: for a spec in "
                          "thermodynamic form, the triple the compiler built from its subsystems, "
                          "forces and heat flows")
    chk.add_argument("--strict", action="store_true",
                     help="exit 1 unless the thermodynamic checks pass (like -Werror): a "
                          "failing energy balance or first law, a Second Law violated or "
                          "not proved, or thermodynamic coordinates in a hand-written triple "
                          "that no check looked at, become errors")
    cmp = sub.add_parser(
        "compile", help="generate C and numpy code for specs",
        description="Compile each SPEC into DIR/NAME/ holding NAME.h, NAME.c (C99), NAME.py "
                    "(numpy) and NAME.json (metadata). Nothing is written unless every spec "
                    "compiles: a spec with errors, or whose motion is not determined "
                    "(under-/over-determined), leaves DIR as it was. DIR/NAME/.socs-manifest "
                    "lists the files the compiler wrote: a later compile replaces only those "
                    "and leaves your other files in DIR/NAME/ alone; a DIR/NAME/ that is not "
                    "empty and has no manifest is refused (exit 1), never deleted. With "
                    "--target fmu or fmu-cs only DIR/NAME.fmu is replaced.")
    cmp.add_argument("specs", nargs="+", metavar="SPEC", help="a .socs file")
    cmp.add_argument("-o", "--output", required=True, metavar="DIR",
                     help="output folder (created if missing): each spec writes DIR/NAME/ (or "
                          "DIR/NAME.fmu), replacing only the files an earlier compile wrote")
    cmp.add_argument("--quiet", "-q", action="store_true",
                     help="print diagnostics only, not the folders written")
    cmp.add_argument("--size", action="append", default=[], metavar="NAME=N",
                     help="set a size of the spec's 'sizes' section (repeatable), e.g. --size N=100")
    cmp.add_argument("--target", choices=("c", "fmu", "fmu-cs"), default="c",
                     help="c (default): DIR/NAME/ with C, numpy and metadata; fmu: DIR/NAME.fmu, "
                          "an FMI 2.0 Model Exchange FMU built with the FMI headers of the "
                          "installed FMPy (pip install 'socs-compiler[fmu]'); fmu-cs: "
                          "DIR/NAME.fmu, an FMI 2.0 Co-Simulation FMU with its own stiff "
                          "solver (RODAS4 with the generated Jacobian; relative tolerance "
                          "from fmi2SetupExperiment, default 1e-8, absolute 1e-2 times it)")
    cmp.add_argument("--no-cache", action="store_true",
                     help="compile even if an identical compilation is in the cache "
                          "(see $SOCS_COMPILE_CACHE in docs/simulate.md)")
    sim = sub.add_parser(
        "simulate", help="integrate a spec from consistent initial values; CSV, plots, summary",
        description="Compile SPEC (C if a compiler is found, else numpy), find a consistent "
                    "initial state from --init values and the spec's initial values, integrate "
                    "with a stiff scipy method and the generated Jacobian, and print a summary: "
                    "final state, invariant drift, energy balance, Second-Law margin. "
                    "See docs/simulate.md.")
    add_simulate_arguments(sim)
    swp = sub.add_parser(
        "sweep", help="simulate a spec over a grid or samples of parameters on Dask, into Zarr",
        description="Compile SPEC once and simulate it for every point of the --grid product "
                    "and of the --sample draws, in batches on a Dask cluster (a local one by "
                    "default, or --scheduler), writing every run's final state, outputs, "
                    "checks and status to a Zarr store; an interrupted sweep resumes when run "
                    "again. Needs pip install 'socs-compiler[sweep]'. See docs/sweep.md.")
    add_sweep_arguments(swp)
    fit = sub.add_parser("fit", help="least-squares fit of parameters to a CSV of measurements",
                         description=FIT_DESCRIPTION)
    add_fit_arguments(fit)
    for command in (chk, cmp, sim, swp, fit):
        command.epilog = EXIT_STATUS_HELP
    ap.epilog += " " + EXIT_STATUS_HELP
    return ap


EXIT_STATUS_HELP = (f"Exit status: {EXIT_OK} success; {EXIT_ERRORS} errors in a spec or its "
                    f"inputs (reported as path:line:col: error: ..., nothing written); "
                    f"{EXIT_USAGE} a usage error of the command line; {EXIT_INTERNAL} an "
                    "internal error of the compiler (a bug: please report it with the spec).")


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:          # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        module, function = COMMANDS[args.command]
        return getattr(importlib.import_module(f".{module}", __name__), function)(args)
    except KeyboardInterrupt:
        print("socs: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # 'socs check ... | head': the reader left; not an error of ours.  Point
        # stdout at devnull so the interpreter's final flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except Exception:  # noqa: BLE001 - pragma: no cover - a bug, reported without a traceback
        tb = traceback.extract_tb(sys.exc_info()[2])[-1]
        print(f"socs: internal error: {sys.exc_info()[1]!r} at {tb.filename}:{tb.lineno}; "
              "this is a bug in socs-compiler, please report it with the spec", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
