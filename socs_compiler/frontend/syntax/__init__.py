"""Stage ``parse``: spec text -> :class:`SpecAST` (lexer + Pratt parser)."""

from __future__ import annotations

import os

from ...diagnostics import CompileError, Diagnostic, ERROR, Location, Source
from .ast import SpecAST
from .parser import parse

__all__ = ["SpecAST", "parse", "read_source"]


def read_source(path: str) -> Source:
    """Read a spec file as UTF-8; a missing or undecodable file is a CompileError."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise CompileError([Diagnostic(ERROR, f"{path}: no such file")]) from None
    except IsADirectoryError:
        raise CompileError([Diagnostic(ERROR, f"{path}: is a directory, not a spec file")]) from None
    except OSError as exc:
        raise CompileError([Diagnostic(ERROR, f"{path}: cannot read: {exc.strerror}")]) from None
    where = Source(os.fspath(path), "")          # a location without a printable line
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise CompileError([Diagnostic(
            ERROR, f"file is not valid UTF-8 (byte 0x{data[exc.start]:02x})",
            Location(where, line, col))]) from None
    if "\x00" in text:
        at = text.index("\x00")
        line = text.count("\n", 0, at) + 1
        col = at - (text.rfind("\n", 0, at) + 1) + 1
        raise CompileError([Diagnostic(ERROR, "file contains a NUL byte; is it a binary file?",
                                       Location(where, line, col))]) from None
    return Source(os.fspath(path), text)
