"""Where a unit bracket stands in a statement, and reading it (docs/spec-language.md, sec. 4.10).

A unit is the last bracket group of a declaration, before its description:
``x > 0 [m]``, ``kappa > 0 = 0.2 [W/(m^2*K)] "conduction"``, ``x[i] [m]``.  A
bracket glued to a name (``x[i]``, no space between) is an index, as before;
any other bracket group that ends the statement is its unit.  The text
between the brackets is kept as written (a ``Unit``) and parsed later by
frontend/unit_text.py; it is never evaluated.
"""

from __future__ import annotations

from . import ast
from .lexer import Token

# the sections whose statements may carry a unit (a subsystem's role lines too)
UNIT_SECTIONS = ("coordinates", "parameters", "definitions", "outputs", "subsystem")


def glued(prev: Token, tok: Token) -> bool:
    """Whether tok follows prev with no space between, on the same line."""
    p, t = prev.location, tok.location
    return p.line == t.line and p.col + len(prev.text) == t.col


def closing_bracket(tokens: list[Token], pos: int) -> int | None:
    """The index of the ']' matching the '[' at tokens[pos], or None."""
    depth = 0
    for k in range(pos, len(tokens)):
        tok = tokens[k]
        if tok.kind in ("NEWLINE", "EOF"):
            return None
        if tok.is_op("["):
            depth += 1
        elif tok.is_op("]"):
            depth -= 1
            if depth == 0:
                return k
    return None


def ends_statement(tokens: list[Token], pos: int) -> bool:
    """Whether the bracket group opening at tokens[pos] ends the statement: only a
    description (or a misplaced second bracket group, reported later) may follow."""
    close = closing_bracket(tokens, pos)
    if close is None:
        return False
    nxt = tokens[close + 1] if close + 1 < len(tokens) else tokens[-1]
    if nxt.kind == "STRING":
        nxt = tokens[close + 2] if close + 2 < len(tokens) else tokens[-1]
    return nxt.kind in ("NEWLINE", "EOF")


def is_unit_bracket(tokens: list[Token], pos: int) -> bool:
    """At a '[' after a name: a unit (not an index) when it is not glued to the name
    and ends the statement (``a_h*x [m^2]``); ``x[i]`` and ``x [i] + 1`` are indices."""
    return (pos > 0 and not glued(tokens[pos - 1], tokens[pos])
            and ends_statement(tokens, pos))


def read_unit(parser) -> ast.Unit:
    """The unit bracket at parser.tok ('['), consumed; errors through parser.fail."""
    open_tok = parser.advance()
    close = closing_bracket(parser.tokens, parser.pos - 1)
    if close is None:
        parser.fail("unclosed '[' of a unit; a unit is written on one line, as in [m/s^2]",
                    open_tok)
    inner = parser.tokens[parser.pos:close]
    parser.pos = close + 1
    if not inner:
        parser.fail("empty unit '[]': write a unit, as in [m], or leave the brackets out "
                    "(a dimensionless quantity is [1])", open_tok)
    first, last = inner[0].location, inner[-1].location
    if first.line != last.line:
        parser.fail("a unit is written on one line", inner[0])
    line = parser.source.line(first.line)
    text = line[first.col - 1:last.col - 1 + len(inner[-1].text)]
    return ast.Unit(text, first.to(last))


def unit_after_description(parser) -> None:
    """A '[...]' after the description: the error (the unit goes before it)."""
    parser.fail("the unit goes before the description, as in 'x > 0 [m] \"height\"'")


def time_unit_line(parser, abort) -> None:
    """'time [h]': the unit of t, once, on a line of its own (abort: the parser's
    exception that abandons a statement after its error)."""
    time_tok = parser.advance()
    try:
        unit = read_unit(parser)
        if parser.tok.kind not in ("NEWLINE", "EOF"):
            parser.fail(f"unexpected {parser.describe(parser.tok)} after 'time [...]'")
        if parser.time_unit is not None:
            parser.diags.error("the unit of time is given twice", time_tok.location,
                               notes=[("first here", parser.time_unit.location)])
        else:
            parser.time_unit = unit
    except abort:
        pass
    parser.skip_line()
