"""Spec text and values as they may appear in generated files: identifiers, strings, comments."""

from __future__ import annotations

import math
import re
from typing import Sequence

import sympy as sp

from ..frontend.rules import bad_constant, short_value
from .generated import EmitError


# --------------------------------------------------------------------------
# Names
# --------------------------------------------------------------------------
def c_identifier(jet_name: str) -> str:
    """x -> x, x' -> x_dot, x'' -> x_ddot, x^(4) -> x_d4."""
    m = re.fullmatch(r"(.*?)('+)", jet_name)
    if m:
        k = len(m.group(2))
        return m.group(1) + "_" + ("d" * k + "ot" if k <= 3 else f"d{k}")
    m = re.fullmatch(r"(.*)\^\((\d+)\)", jet_name)
    if m:
        return f"{m.group(1)}_d{m.group(2)}"
    out = re.sub(r"[^A-Za-z0-9_]", "_", jet_name)
    return out if re.match(r"[A-Za-z_]", out) else "_" + out


def index_macros(prefix: str, kind: str, names: Sequence[str]) -> list[tuple[str, int]]:
    idents = [f"{prefix}_{kind}_{c_identifier(n)}" for n in names]
    if len(set(idents)) != len(idents):
        raise EmitError(f"names {', '.join(names)} collide as C identifiers")
    return list(zip(idents, range(len(names))))


def c_string(s: str) -> str:
    """A C string literal of s: quotes and backslashes escaped, '?' too (no trigraph),
    anything but printable ASCII as octal escapes of its UTF-8 bytes."""
    out = []
    for ch in s:
        if ch in '\\"?':
            out.append("\\" + ch)
        elif 32 <= ord(ch) < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8", "surrogatepass"))
    return '"' + "".join(out) + '"'


def c_comment(s: str) -> str:
    """Text safe inside a C block comment, ASCII only: no end or start of a comment, no trigraph
    (C99 replaces ??/ and the others even in comments, and -Wall -Werror rejects them)."""
    s = s.replace("*/", "* /").replace("/*", "/ *")       # no end, no nested start (-Wcomment)
    while "??" in s:
        s = s.replace("??", "? ?")
    s = "".join(f"\\x{ord(ch):02x}" if ord(ch) < 32 or ord(ch) == 127 else ch for ch in s)
    return s.encode("ascii", "backslashreplace").decode("ascii")


def python_docstring(s: str) -> str:
    """Text safe inside a triple-quoted (not raw) Python docstring, on one line: every
    backslash, double quote and control character escaped, so that no text can end the
    string (a description holding three double quotes would otherwise run code when
    NAME.py is imported)."""
    out = []
    for ch in s:
        code = ord(ch)
        if ch == "\\" or ch == '"':
            out.append("\\" + ch)
        elif code < 32 or code == 127:
            out.append(f"\\x{code:02x}")
        elif 0xD800 <= code <= 0xDFFF:                 # a lone surrogate: not UTF-8
            out.append(f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)


def xml_attribute(s: str) -> str:
    """Text safe inside a double-quoted XML 1.0 attribute: markup characters as entities,
    tabs and line ends as character references (an attribute value normalises them
    away), characters XML 1.0 cannot hold (other controls, lone surrogates, U+FFFE,
    U+FFFF) as U+FFFD."""
    out = []
    for ch in s:
        code = ord(ch)
        if ch in _XML_ENTITIES:
            out.append(_XML_ENTITIES[ch])
        elif ch in "\t\n\r":
            out.append(f"&#{code};")
        elif code < 32 or 0xD800 <= code <= 0xDFFF or code in (0xFFFE, 0xFFFF):
            out.append("\ufffd")
        else:
            out.append(ch)
    return "".join(out)


_XML_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&apos;"}


def double_literal(value: sp.Expr) -> str:
    """A correctly rounded double literal of an exact constant, valid in C and Python.

    A constant that is not a finite real double (1e400, I, oo) raises EmitError: C has no
    literal for it (``inf`` is undeclared, ``I`` needs complex.h) and neither has Python.
    """
    try:
        f = float(sp.N(value, 30))
    except Exception:            # noqa: BLE001 - a huge integer, a complex number, sympy failing
        f = None
    if f is None or not math.isfinite(f):
        raise EmitError(not_a_double(value))
    text = repr(f)
    if "e" not in text and "." not in text:
        text += ".0"
    return text


def check_constants(expr: sp.Basic) -> None:
    """EmitError if a constant subexpression of ``expr`` is not a finite real double
    (the printers call it on every expression: exp(1000) would print as exp(1000))."""
    bad = bad_constant(expr)
    if bad is not None:
        raise EmitError(not_a_double(bad[0]))


def not_a_double(value) -> str:
    """The message of EmitError on a constant that is not a finite real double."""
    text = short_value(value)
    try:
        v = sp.N(value, 15)
        kind = ("is undefined" if v.has(sp.nan) else
                "is complex" if v.has(sp.I, sp.zoo) or v.is_real is False else "overflows a double")
    except Exception:            # noqa: BLE001 - sympy on a hostile constant
        kind = "is not a finite real double"
    return f"the constant {text} {kind}, and the generated code computes in doubles"
