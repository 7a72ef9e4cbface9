"""Progress of a long compilation on a terminal, given to the runtime as a callback."""

from __future__ import annotations

import sys
import threading
import time


class CompileProgress:
    """``socs: compiling PATH: STAGE: WHAT (12 s)`` on a terminal while a long compilation runs.

    Called by the driver as each stage starts (``__call__``) and, through
    ``detail``, with what the stage is working on (``equation g2 (line 14)``,
    ``function NAME_jac``; diagnostics.working_on).  Silent when ``stream``
    (standard error) is not a terminal, and during the first ``delay`` seconds
    (small specs compile in less).  Once shown, the line is redrawn every
    ``refresh`` seconds by a daemon thread, so that the time keeps counting while
    one equation takes long; ``close`` stops it and clears the line before any
    message is printed."""

    def __init__(self, path, stream=None, delay: float = 1.0, refresh: float = 1.0):
        self.stream = sys.stderr if stream is None else stream
        self.path, self.delay, self.refresh = path, delay, refresh
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.monotonic()
        self.shown = False
        self.stage, self.what = "", ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __call__(self, stage: str) -> None:
        self.stage, self.what = stage, ""
        self._draw()

    def detail(self, what: str) -> None:
        self.what = what
        self._draw()

    def _draw(self) -> None:
        elapsed = time.monotonic() - self.start
        if not self.enabled or elapsed < self.delay or self._stop.is_set():
            return
        where = f"{self.stage}: {self.what}" if self.what else self.stage
        with self._lock:
            self.stream.write(f"\r\033[Ksocs: compiling {self.path}: {where} ({elapsed:.0f} s)")
            self.stream.flush()
            self.shown = True
        if self._thread is None and self.refresh > 0:
            self._thread = threading.Thread(target=self._redraw, daemon=True)
            self._thread.start()

    def _redraw(self) -> None:
        while not self._stop.wait(self.refresh):
            self._draw()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            if self.shown:
                self.stream.write("\r\033[K")
                self.stream.flush()
                self.shown = False
