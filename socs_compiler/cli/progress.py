"""Progress of a long compilation on a terminal, given to the runtime as a callback."""

from __future__ import annotations

import sys
import time


class CompileProgress:
    """``socs: compiling PATH: STAGE (12 s)`` on a terminal while a long compilation runs.

    Called by the driver as each stage starts.  Silent when ``stream`` (standard
    error) is not a terminal, and during the first ``delay`` seconds (small specs
    compile in less); ``close`` clears the line before any message is printed."""

    def __init__(self, path, stream=None, delay: float = 1.0):
        self.stream = sys.stderr if stream is None else stream
        self.path, self.delay = path, delay
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.monotonic()
        self.shown = False

    def __call__(self, stage: str) -> None:
        elapsed = time.monotonic() - self.start
        if not self.enabled or elapsed < self.delay:
            return
        self.stream.write(f"\r\033[Ksocs: compiling {self.path}: {stage} ({elapsed:.0f} s)")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self.shown = False
