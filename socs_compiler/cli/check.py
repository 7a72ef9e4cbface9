"""``socs check``: the model, the equations of motion and every verdict of each spec."""

from __future__ import annotations

import sys

from ..analysis.thermodynamics import strict_violations
from ..diagnostics import Diagnostics
from ..driver import run
from ..frontend.spec_text import spec_text
from .messages import EXIT_ERRORS, EXIT_OK, EXIT_USAGE, print_diagnostics, report_counts, size_options
from .progress import CompileProgress
from .report import check_report


def cmd_check(args) -> int:
    status = EXIT_OK
    sizes = size_options(args)
    if sizes is None:
        return EXIT_USAGE
    for path in args.specs:
        progress = CompileProgress(path)
        comp = run(path, until="thermodynamics", sizes=sizes, progress=progress)
        progress.close()
        diagnostics = comp.diagnostics
        if args.strict and comp.thermodynamics is not None:
            strict = Diagnostics()
            for message, where in strict_violations(comp.thermodynamics):
                strict.error(message, where, same_place_ok=True)
            diagnostics = (*diagnostics, *strict.items)
        if args.expand and comp.model is not None:
            print(spec_text(comp.model))
        elif not args.quiet and comp.model is not None:
            print(check_report(comp, latex=args.latex, full=args.full))
        print_diagnostics(diagnostics, sys.stderr)
        if report_counts(path, diagnostics):
            status = EXIT_ERRORS
    return status
