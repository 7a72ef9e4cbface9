"""The rules of the spec language shared by the text route and the Python API.

The built-in functions and constants, the reserved words, the coordinate
groups, the limits on derivatives and on exact numbers, the contexts of an
expression with the highest derivative each allows, and the rule on names
(:func:`check_name`), as docs/spec-language.md states them.
"""

from __future__ import annotations

import re
from typing import Callable

import sympy as sp

from ..diagnostics import Diagnostics, Location
from .syntax.confusables import unconfused
from .syntax.lexer import SECTION_WORDS

# name -> (sympy function, allowed numbers of arguments)
FUNCTIONS: dict[str, tuple[Callable, tuple[int, ...]]] = {
    "log": (sp.log, (1,)), "exp": (sp.exp, (1,)), "sqrt": (sp.sqrt, (1,)),
    "sin": (sp.sin, (1,)), "cos": (sp.cos, (1,)), "tan": (sp.tan, (1,)),
    "sinh": (sp.sinh, (1,)), "cosh": (sp.cosh, (1,)), "tanh": (sp.tanh, (1,)),
    "asin": (sp.asin, (1,)), "acos": (sp.acos, (1,)), "atan": (sp.atan, (1,)),
    "asinh": (sp.asinh, (1,)), "acosh": (sp.acosh, (1,)), "atanh": (sp.atanh, (1,)),
    "atan2": (sp.atan2, (2,)), "abs": (sp.Abs, (1,)), "sign": (sp.sign, (1,)),
}
CONSTANTS = {"pi": sp.pi}
# functions with a meaning of their own, not a sympy function: multiplier(label) is the
# Lagrange multiplier of a variational constraint, in outputs (analysis.variational)
SPECIAL_FUNCTIONS = ("multiplier",)
RESERVED = {"t", "der", "delta", "L", "for", "in", "system"} | set(SECTION_WORDS)
GROUPS = ("M", "T")

MAX_DERIVATIVE_ORDER = 2          # SOCS: constraints in q, q', q''
# bound on the digits of any exact number built by arithmetic on literals (10^999,
# (10^99)^10): checked before a power is computed, well below the 4300 digits
# past which Python refuses to print an integer
MAX_NUMBER_DIGITS = 1000
MAX_SYMBOLIC_EXPONENT = 1000      # x^n with larger integer n would make expand() hang

C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

_ORDER_OF_SECTIONS = ("coordinates", "parameters", "definitions", "lagrangian",
                      "kinematic", "variational", "initial", "outputs")
# the highest derivative order an expression may hold in each context
CONTEXT_LIMIT = {"lagrangian": 1, "kinematic": 2, "variational": 1, "definition": 2,
                 "output": 2, "delta": 0, "state": 0, "heat": 1, "force": 1}
# how the messages name each context
CONTEXT_WHAT = {"lagrangian": "the Lagrangian", "kinematic": "a kinematic constraint",
                "state": "a state equation (it relates coordinates, not rates)",
                "heat": "a heat flow (a 1-form: q and q' only)",
                "force": "a force (q and q' only)",
                "variational": "a variational constraint", "definition": "a definition",
                "output": "an output", "constant": "a constant expression",
                "delta": "delta(...)"}


class Abort(Exception):
    """The statement broke a rule and its diagnostic is reported: abandon the statement."""


def check_name(name: str, what: str, loc: Location | None, diags: Diagnostics) -> bool:
    if not C_IDENT.match(name):
        got = unconfused(name)
        hint = f"; did you mean '{got[0]}'? ({'; '.join(got[1])})" if got else ""
        diags.error(f"{what} name '{name}' must be an ASCII identifier "
                    f"(letters, digits, underscore; it names C variables){hint}", loc)
        return False
    if name in FUNCTIONS or name in CONSTANTS or name in SPECIAL_FUNCTIONS:
        kind = "constant" if name in CONSTANTS else "function"
        diags.error(f"{what} '{name}' shadows the built-in {kind} '{name}'", loc)
        return False
    if name in RESERVED:
        diags.error(f"'{name}' is a reserved word and cannot name a {what}", loc)
        return False
    return True


def brief(exc: BaseException) -> str:
    """An exception (of sympy, on hostile input) in a few words, for a diagnostic."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
