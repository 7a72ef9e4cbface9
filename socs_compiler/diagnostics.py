"""Located diagnostics, carried from the parser to the last stage.

Every message a user sees has the form ``path:line:col: severity: message``,
followed by the offending source line and a caret under the token, as a C
compiler prints it.  Stages never raise bare exceptions for bad input: they
append :class:`Diagnostic` objects to a :class:`Diagnostics` sink and, when
they cannot go on, raise :class:`CompileError` carrying every diagnostic
collected so far.
"""

from __future__ import annotations

import difflib
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Iterable, Iterator

ERROR = "error"
WARNING = "warning"
NOTE = "note"


# At most this many errors are kept for one compilation; the rest are counted
# out (a file of 4 MB of stray characters must not print 4 million errors).
MAX_ERRORS = 100
# A source line longer than this is shown as a window around the caret.
SHOWN_LINE_WIDTH = 160


def normalize_newlines(text: str) -> str:
    """CRLF (Windows) and lone CR (old Mac OS) line ends as LF; a leading UTF-8 BOM
    dropped, so that it does not shift the columns of line 1."""
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


@dataclass(frozen=True)
class Source:
    """The text of one spec file, kept to print source lines under messages.

    The text is kept with its line ends normalized (:func:`normalize_newlines`):
    every stage, and the line numbers of the messages, see LF-terminated lines."""

    path: str
    text: str

    def __post_init__(self) -> None:
        normal = normalize_newlines(self.text)
        if normal is not self.text:
            object.__setattr__(self, "text", normal)

    @cached_property
    def _lines(self) -> list[str]:
        # split on '\n' only, as the lexer counts lines (str.splitlines would
        # also split on '\f', '\x1c', '\u2028', ... and shift the lines)
        return self.text.split("\n")

    def line(self, lineno: int) -> str:
        lines = self._lines
        if 1 <= lineno <= len(lines):
            return lines[lineno - 1]
        return ""


@dataclass(frozen=True)
class Location:
    """A span on one line of a source: 1-based line and column, length >= 1."""

    source: Source | None = field(compare=False, repr=False)
    line: int
    col: int
    length: int = 1

    @property
    def path(self) -> str:
        return self.source.path if self.source is not None else "<api>"

    def __str__(self) -> str:
        return f"{self.path}:{self.line}:{self.col}"

    def to(self, other: "Location") -> "Location":
        """The span from the start of self to the end of other (same line only)."""
        if other.line != self.line:
            return self
        end = max(self.col + self.length, other.col + other.length)
        return Location(self.source, self.line, self.col, end - self.col)


@dataclass(frozen=True)
class Diagnostic:
    severity: str
    message: str
    location: Location | None = None
    notes: tuple[tuple[str, Location | None], ...] = ()

    def render(self) -> str:
        out = []
        out.extend(_render_one(self.severity, self.message, self.location))
        for text, loc in self.notes:
            out.extend(_render_one(NOTE, text, loc))
        return "\n".join(out)


def _render_one(severity: str, message: str, loc: Location | None) -> list[str]:
    if loc is None:
        return [f"{severity}: {message}"]
    lines = [f"{loc}: {severity}: {message}"]
    if loc.source is not None:
        src = loc.source.line(loc.line)
        if src:
            # Tabs become spaces so the caret lines up under the token.
            shown = src.expandtabs(1)
            col = loc.col
            if len(shown) > SHOWN_LINE_WIDTH:
                # a window of the line around the caret, marked with '...'
                start = max(0, min(col - 1 - SHOWN_LINE_WIDTH // 2, len(shown) - SHOWN_LINE_WIDTH))
                window = shown[start:start + SHOWN_LINE_WIDTH]
                head = "..." if start > 0 else ""
                tail = "..." if start + SHOWN_LINE_WIDTH < len(shown) else ""
                shown = head + window + tail
                col = col - start + len(head)
                limit = len(head) + len(window)
            else:
                limit = len(shown)
            lines.append("    " + shown)
            width = max(1, min(loc.length, max(1, limit - col + 1)))
            lines.append("    " + " " * (col - 1) + "^" + "~" * (width - 1))
    return lines


class Diagnostics:
    """An ordered sink of diagnostics for one compilation."""

    def __init__(self) -> None:
        self._items: list[Diagnostic] = []
        self._error_at: set[tuple[str, int, int]] = set()
        self._errors = 0

    @property
    def saturated(self) -> bool:
        """Whether MAX_ERRORS errors are kept: later ones are dropped (a stage may stop)."""
        return self._errors >= MAX_ERRORS

    def error(self, message: str, location: Location | None = None,
              notes: Iterable[tuple[str, Location | None]] = (), *,
              same_place_ok: bool = False) -> None:
        # One error per position: a later stage re-finding the same mistake
        # (the lexer and the parser both see '2x') would only add noise.
        # same_place_ok: a distinct mistake that is located at a conventional
        # place (a missing section at 1:1), not a repeat.
        if location is not None and not same_place_ok and self.has_error_at(location):
            return
        if self._errors >= MAX_ERRORS:
            return
        self._errors += 1
        if self._errors == MAX_ERRORS:
            notes = tuple(notes) + ((f"too many errors ({MAX_ERRORS}); the rest are not shown",
                                     None),)
        self._items.append(Diagnostic(ERROR, message, location, tuple(notes)))
        if location is not None:
            self._error_at.add((location.path, location.line, location.col))

    def has_error_at(self, location: Location) -> bool:
        """Whether an error was already reported at the start of location."""
        return (location.path, location.line, location.col) in self._error_at

    def warning(self, message: str, location: Location | None = None,
                notes: Iterable[tuple[str, Location | None]] = ()) -> None:
        self._items.append(Diagnostic(WARNING, message, location, tuple(notes)))

    def note(self, message: str, location: Location | None = None) -> None:
        self._items.append(Diagnostic(NOTE, message, location))

    def extend(self, items: Iterable[Diagnostic]) -> None:
        for d in items:
            self._items.append(d)
            if d.severity == ERROR:
                self._errors += 1
                if d.location is not None:
                    loc = d.location
                    self._error_at.add((loc.path, loc.line, loc.col))

    @property
    def items(self) -> tuple[Diagnostic, ...]:
        return tuple(self._items)

    @property
    def has_errors(self) -> bool:
        return any(d.severity == ERROR for d in self._items)

    def errors(self) -> tuple[Diagnostic, ...]:
        return tuple(d for d in self._items if d.severity == ERROR)

    def raise_if_errors(self) -> None:
        if self.has_errors:
            raise CompileError(self.items)


class CompileError(Exception):
    """Raised by a stage that cannot go on; carries every diagnostic so far."""

    def __init__(self, diagnostics: Iterable[Diagnostic]):
        self.diagnostics = tuple(diagnostics)
        first = next((d for d in self.diagnostics if d.severity == ERROR), None)
        super().__init__(first.render() if first else "compilation failed")

    def render(self) -> str:
        return "\n".join(d.render() for d in self.diagnostics)


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """A "; did you mean 'x'?" suffix when a close candidate exists."""
    best, best_score = None, 0.0
    for cand in sorted(set(candidates)):
        if cand == name:
            continue
        score = difflib.SequenceMatcher(None, name.lower(), cand.lower()).ratio()
        if cand.lower() == name.lower():
            score = 1.0
        if cand[:1] == name[:1]:
            score += 0.05          # same first letter, same case: T_c for Tc, not t
        if score > best_score:
            best, best_score = cand, score
    return f"; did you mean '{best}'?" if best is not None and best_score >= 0.6 else ""


def sort_key(d: Diagnostic) -> tuple:
    """Order of printing: by file and position, unlocated ones last."""
    if d.location is None:
        return (1, "", 0, 0)
    return (0, d.location.path, d.location.line, d.location.col)


# --------------------------------------------------------------------------
# Activity: what a long stage is working on, for whoever watches the compilation
# --------------------------------------------------------------------------
# A stage that can take seconds on a real system (a linkage's reduction, the
# Jacobians of emit) says which equation or function it is on; the CLI shows it
# beside the stage on a terminal (issue 16).  Nobody watching: one lookup, no cost.
_WATCHER: ContextVar[Callable[[str], None] | None] = ContextVar("socs_activity", default=None)


def working_on(what: str, location: Location | None = None) -> None:
    """Say that the current stage is now on ``what`` (``equation g2``; with
    ``location``, its line is added: ``equation g2 (line 14)``)."""
    watcher = _WATCHER.get()
    if watcher is not None:
        watcher(what if location is None else f"{what} (line {location.line})")


@contextmanager
def watched(watcher: Callable[[str], None] | None) -> Iterator[None]:
    """``working_on`` calls inside the block go to ``watcher`` (None: nowhere)."""
    token = _WATCHER.set(watcher)
    try:
        yield
    finally:
        _WATCHER.reset(token)
