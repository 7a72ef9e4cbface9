"""Syntax tree of a .socs file: the output IR of the parse stage.

Pure data: frozen dataclasses with source locations, no sympy.  The model
stage (socs_compiler.frontend.model) gives the names their meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

from ...diagnostics import Location, Source


class Expr:
    location: Location


@dataclass(frozen=True)
class Number(Expr):
    text: str
    location: Location


@dataclass(frozen=True)
class Name(Expr):
    id: str
    location: Location


@dataclass(frozen=True)
class Call(Expr):
    func: str
    args: tuple[Expr, ...]
    location: Location          # of the function name


@dataclass(frozen=True)
class BinOp(Expr):
    op: str                     # + - * / ^
    left: Expr
    right: Expr
    location: Location          # of the operator


@dataclass(frozen=True)
class Neg(Expr):
    operand: Expr
    location: Location


@dataclass(frozen=True)
class Derivative(Expr):
    """x', x'', der(x), der(x, 2), (expr)': total time derivative."""
    operand: Expr
    order: int
    location: Location


@dataclass(frozen=True)
class Variation(Expr):
    """δx, δ(x), delta(x), delta(expr)."""
    operand: Expr
    location: Location


@dataclass(frozen=True)
class Indexed(Expr):
    """x[i], x[i + 1], x[i, j]: an element of an indexed family (docs/spec-language.md, sec. 9)."""
    base: str
    indices: tuple[Expr, ...]
    location: Location          # from the name to the closing ']'


@dataclass(frozen=True)
class Range:
    """'for i in first..last': the index and its bounds, integer expressions of sizes."""
    index: str
    index_location: Location
    first: Expr
    last: Expr
    location: Location          # of 'for'


@dataclass(frozen=True)
class Sum(Expr):
    """sum(body for i in first..last)."""
    body: Expr
    range: Range
    location: Location          # of 'sum'


@dataclass(frozen=True)
class ListExpr(Expr):
    """[v1, v2, ..., vn] or [body for i in first..last] (one ``ListFor`` item): only as
    the second argument of quadratic_form(M, [...])."""
    items: tuple[Expr, ...]
    location: Location          # from '[' to ']'


@dataclass(frozen=True)
class ListFor(Expr):
    """The entries body(i) for i in first..last of a list [body for i in first..last]."""
    body: Expr
    range: Range
    location: Location          # of the body


@dataclass(frozen=True)
class Unit:
    """'[W/(m^2*K)]' at the end of a declaration, or in 'time [h]': the text between
    the brackets, as written, and the location of its first character (the text
    is parsed by frontend/unit_text.py, never evaluated)."""
    text: str
    location: Location          # of the text inside the brackets (of '[' when empty)


@dataclass(frozen=True)
class Statement:
    """The common shape of every statement; sections check which parts they allow.

    ``[label ':'] expr [relation bound] ['=' value] [description]``
    """
    label: str | None
    label_location: Location | None
    expr: Expr
    relation: str | None
    bound: Expr | None
    relation_location: Location | None
    value: Expr | None
    equals_location: Location | None
    description: str | None
    location: Location          # of the first token
    # spans (first to last token, on the first line) of the parts, for
    # messages about a whole expression; an operator node's own location is
    # the operator's, which is not where a reader looks for "this equation"
    expr_span: Location | None = None
    bound_span: Location | None = None
    value_span: Location | None = None
    body_span: Location | None = None        # after the label, up to the description
    # 'a -> b' (heat and forces sections): b and the location of '->'
    target: Expr | None = None
    arrow_location: Location | None = None
    # '[m]' after the declaration head (and value), before the description
    unit: Unit | None = None

    def span(self, part: str) -> Location:
        """Span of 'expr', 'bound', 'value' or 'body', falling back on a node location."""
        got = getattr(self, f"{part}_span")
        if got is not None:
            return got
        node = {"expr": self.expr, "bound": self.bound, "value": self.value}.get(part)
        return node.location if node is not None else self.location


@dataclass(frozen=True)
class Family:
    """'for i in first..last:' and the statements indented under it (families nest)."""
    range: Range
    statements: tuple["Statement | Family", ...]
    location: Location          # of 'for'
    broken: int = 0             # statements of the body that had a syntax error


@dataclass(frozen=True)
class Section:
    kind: str                   # coordinates parameters definitions lagrangian kinematic ...
    group: str | None           # 'M' or 'T' for coordinates, the name for a subsystem
    statements: tuple[Statement | Family, ...]   # families only before the families stage
    location: Location
    # statements under the header that had a syntax error (already reported):
    # the section is not "empty", its statements are broken
    broken: int = 0


@dataclass(frozen=True)
class SpecAST:
    source: Source
    name: str | None
    name_location: Location | None
    description: str | None
    sections: tuple[Section, ...]
    # names whose declaring statement had a syntax error: later stages do not
    # report them as unknown, which would only repeat the first error
    broken_names: frozenset[str] = frozenset()
    # the spec uses indexed families (a 'sizes' section, 'for', x[i], sum(...) or
    # quadratic_form(...)):
    # the families stage has work to do; without them it passes the tree through
    families: bool = False
    # 'time [h]': the unit of t (seconds when not given)
    time_unit: Unit | None = None
