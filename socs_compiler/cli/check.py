"""``socs check``: the model, the equations of motion and every verdict of each spec."""

from __future__ import annotations

import sys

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
        if args.expand and comp.model is not None:
            print(spec_text(comp.model))
        elif not args.quiet and comp.model is not None:
            print(check_report(comp, latex=args.latex, full=args.full))
        print_diagnostics(comp.diagnostics, sys.stderr)
        if report_counts(path, comp.diagnostics):
            status = EXIT_ERRORS
    return status
