"""What every command prints about a spec: its diagnostics, their counts, a bad --size."""

from __future__ import annotations

import sys

from ..diagnostics import sort_key
from .options import size_overrides

# exit statuses of every command (docs: socs --help)
EXIT_OK, EXIT_ERRORS, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


def print_diagnostics(items, stream) -> None:
    for d in sorted(items, key=sort_key):
        print(d.render(), file=stream)


def size_options(args) -> dict[str, int] | None:
    """The --size options; None (after a message) when one is malformed."""
    try:
        return size_overrides(args.size)
    except ValueError as exc:
        print(f"socs: error: {exc}", file=sys.stderr)
        return None


def report_counts(path, diagnostics) -> bool:
    """Print the error/warning count of a spec with errors; True if it has errors."""
    errors = sum(d.severity == "error" for d in diagnostics)
    warnings = sum(d.severity == "warning" for d in diagnostics)
    if errors:
        print(f"{path}: {errors} error{'s' * (errors != 1)}, "
              f"{warnings} warning{'s' * (warnings != 1)}", file=sys.stderr)
    return bool(errors)
