"""Stage ``parse``: spec text -> :class:`SpecAST` (lexer + Pratt parser)."""

from __future__ import annotations

import os

from ...diagnostics import CompileError, Diagnostic, ERROR, Location, Source
from .ast import SpecAST
from .lexer import MAX_FILE_BYTES
from .parser import parse

__all__ = ["SpecAST", "parse", "read_source"]


def read_source(path: str) -> Source:
    """Read a spec file as UTF-8; a missing, undecodable or too large file is a CompileError.

    At most MAX_FILE_BYTES + 1 bytes are read, so that /dev/zero or a pipe that
    never ends is refused at once.  CRLF and CR line ends and a leading BOM are
    normalized by :class:`Source`."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise CompileError([Diagnostic(ERROR, f"{path}: no such file")]) from None
    except IsADirectoryError:
        raise CompileError([Diagnostic(ERROR, f"{path}: is a directory, not a spec file")]) from None
    except OSError as exc:
        raise CompileError([Diagnostic(ERROR, f"{path}: cannot read: {exc.strerror}")]) from None
    if len(data) > MAX_FILE_BYTES:
        raise CompileError([Diagnostic(
            ERROR, f"file too large (more than {MAX_FILE_BYTES} bytes, the limit of a spec); "
                   "is it a spec file?", Location(Source(os.fspath(path), ""), 1, 1))]) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        # located in characters of the decoded text before the bad byte
        shown = Source(os.fspath(path), data.decode("utf-8", errors="replace"))
        before = Source("", data[:exc.start].decode("utf-8")).text
        line = before.count("\n") + 1
        col = len(before) - (before.rfind("\n") + 1) + 1
        raise CompileError([Diagnostic(
            ERROR, f"file is not valid UTF-8 (byte 0x{data[exc.start]:02x})",
            Location(shown, line, col))]) from None
    source = Source(os.fspath(path), text)
    text = source.text
    if "\x00" in text:
        at = text.index("\x00")
        line = text.count("\n", 0, at) + 1
        col = at - (text.rfind("\n", 0, at) + 1) + 1
        where = Source(os.fspath(path), "")          # a location without a printable line
        raise CompileError([Diagnostic(ERROR, "file contains a NUL byte; is it a binary file?",
                                       Location(where, line, col))]) from None
    return source
