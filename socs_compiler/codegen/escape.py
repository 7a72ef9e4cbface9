"""Spec text and values as they may appear in generated files: identifiers, strings, comments."""

from __future__ import annotations

import re
from typing import Sequence

import sympy as sp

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
    out = []
    for ch in s:
        if ch in '\\"':
            out.append("\\" + ch)
        elif 32 <= ord(ch) < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def c_comment(s: str) -> str:
    """Text safe inside a C block comment, ASCII only."""
    s = s.replace("*/", "* /")
    return s.encode("ascii", "backslashreplace").decode("ascii")


def double_literal(value: sp.Expr) -> str:
    """A correctly rounded double literal of an exact constant, valid in C and Python."""
    f = float(sp.N(value, 30))
    text = repr(f)
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text
