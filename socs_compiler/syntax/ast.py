"""Syntax tree of a .socs file: the output IR of the parse stage.

Pure data: frozen dataclasses with source locations, no sympy.  The model
stage (socs_compiler.model) gives the names their meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..diagnostics import Location, Source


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
    """x[i]: reserved for indexed families (docs/spec-language.md)."""
    base: str
    index: Expr
    location: Location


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


@dataclass(frozen=True)
class Section:
    kind: str                   # coordinates parameters definitions lagrangian kinematic ...
    group: str | None           # 'M' or 'T' for coordinates
    statements: tuple[Statement, ...]
    location: Location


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
