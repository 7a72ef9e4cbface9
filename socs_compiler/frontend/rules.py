"""The rules of the spec language shared by the text route and the Python API.

The built-in functions and constants, the reserved words, the coordinate
groups, the limits on derivatives and on exact numbers, the contexts of an
expression with the highest derivative each allows, and the rule on names
(:func:`check_name`), as docs/spec-language.md states them.
"""

from __future__ import annotations

import keyword
import math
import re
import sys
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
# a function of the families stage, written out before the model stage sees the spec
# (docs/spec-language.md, sec. 9): quadratic_form(M, [v1, ..., vn])
FAMILY_FUNCTIONS = ("quadratic_form",)
RESERVED = {"t", "der", "delta", "L", "for", "in", "system"} | set(SECTION_WORDS)
GROUPS = ("M", "T")

MAX_DERIVATIVE_ORDER = 2          # SOCS: constraints in q, q', q''
# bound on the digits of any exact number built by arithmetic on literals (10^999,
# (10^99)^10): checked before a power is computed, well below the 4300 digits
# past which Python refuses to print an integer
MAX_NUMBER_DIGITS = 1000
MAX_SYMBOLIC_EXPONENT = 1000      # x^n with larger integer n would make expand() hang
MAX_EXPANDED_TERMS = 10_000          # terms of an expanded power of a sum ((a+b+c)^n)
# the later stages differentiate, expand and cancel: a polynomial of degree 90 in the
# velocities ((m*(x'^2 + y'^2)/2 - m*g*y)^30 as L) or sin() nested 30 deep took
# minutes there (issue 17's fuzz); the shipped specs stay below 4 and 3
MAX_EXPANDED_DEGREE = 32          # degree of an expanded integer power of a sum
MAX_FUNCTION_NESTING = 16         # calls nested in one another around a velocity (x')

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
    if name in FUNCTIONS or name in CONSTANTS or name in SPECIAL_FUNCTIONS or name in FAMILY_FUNCTIONS:
        kind = "constant" if name in CONSTANTS else "function"
        diags.error(f"{what} '{name}' shadows the built-in {kind} '{name}'", loc)
        return False
    if name in RESERVED:
        diags.error(f"'{name}' is a reserved word and cannot name a {what}", loc)
        return False
    return True


# --------------------------------------------------------------------------
# Constants in generated code: finite real doubles only
# --------------------------------------------------------------------------
def short_value(value: sp.Expr) -> str:
    """A constant in a few characters: 10^400 as 1.0e+400, not as its 401 digits."""
    try:
        text = sp.sstr(value) if not (value.is_Rational and _big(value)) else ""
    except ValueError:           # an integer past Python's 4300-digit str limit
        text = ""
    if text and len(text) <= 24:
        return text
    try:
        return sp.sstr(sp.N(value, 2)).replace("*I", "i")
    except Exception:            # noqa: BLE001 - sympy on a hostile constant
        return text[:12] + "..." + text[-6:] if text else "a huge constant"


def _big(x: sp.Rational) -> bool:
    return max(abs(int(x.p)).bit_length(), int(x.q).bit_length()) > 80


def double_problem(value: sp.Expr) -> str | None:
    """Why a constant (no free symbols) is not a finite real double, in words
    ('overflows a double', 'is complex', 'is undefined'), or None when it is one or
    cannot be told (an expression sympy does not evaluate)."""
    if value in (sp.oo, -sp.oo, sp.zoo):
        return "is infinite"
    if value is sp.nan:
        return "is undefined"
    if value.is_Rational:
        try:
            return None if math.isfinite(float(value)) else "overflows a double"
        except OverflowError:
            return "overflows a double"
    if not value.is_Atom and any(double_problem(a) is not None
                                 for a in value.atoms(sp.Rational, sp.Float)):
        return "holds a number that overflows a double"      # and sp.N might not return
    try:
        v = sp.N(value, 20)
    except Exception:            # noqa: BLE001 - sympy on a hostile constant (KeyError seen)
        return "cannot be evaluated"
    if v.has(sp.nan, sp.zoo):
        return "is undefined"
    if v.has(sp.I) or v.is_real is False:
        return "is complex"
    if not v.is_Number:
        return None
    try:
        f = float(v)
    except (OverflowError, TypeError):
        return "overflows a double"
    if math.isnan(f):
        return "is undefined"
    return None if math.isfinite(f) else "overflows a double"


def bad_constant(expr: sp.Expr) -> tuple[sp.Expr, str] | None:
    """(the constant, why) for a constant subexpression of ``expr`` that the generated
    code could not hold as a finite real double (1e400, exp(1000), I*pi), or None.

    Every constant subexpression is looked at, the outermost first: a complex one is
    reported whole (log(-k) is log(k) + I*pi: I*pi), an overflowing one at its
    innermost overflowing part (2*exp(1000): exp(1000)).
    """
    seen: set = set()
    constant: dict = {}

    def is_constant(e) -> bool:
        # iteratively, children first (no recursion on deep trees)
        todo = [(e, False)]
        while todo:
            node, ready = todo.pop()
            if node in constant:
                continue
            if node.is_Atom:
                constant[node] = not node.free_symbols
            elif ready:
                constant[node] = all(constant[a] for a in node.args)
            else:
                todo.append((node, True))
                todo.extend((a, False) for a in node.args if a not in constant)
        return constant[e]

    # a number that overflows is reported first, and no constant holding one is evaluated
    # (sp.N(exp(10^9999)) would not return)
    for atom in expr.atoms(sp.Rational, sp.Float):
        if (why := double_problem(atom)) is not None:
            return atom, why

    def search(e) -> tuple[sp.Expr, str] | None:
        todo = [e]
        while todo:
            node = todo.pop()
            if node in seen:
                continue
            seen.add(node)
            if isinstance(node, sp.Expr) and is_constant(node) \
                    and not (node.is_Atom and node.is_NumberSymbol):
                why = double_problem(node)
                if why == "is complex":
                    return node, why
                if why is not None:
                    return next((inner for a in node.args
                                 if (inner := search(a)) is not None), (node, why))
            todo.extend(reversed(node.args))
        return None

    return search(expr)


# --------------------------------------------------------------------------
# The system's name: it names files beside standard headers and modules
# --------------------------------------------------------------------------
C_HEADERS = frozenset(
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal "
    "stdarg stdbool stddef stdint stdio stdlib string tgmath time wchar wctype "     # C99
    "stdalign stdatomic stdnoreturn threads uchar".split())                          # C11
C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary _Alignas _Alignof _Atomic "
    "_Generic _Noreturn _Static_assert _Thread_local".split())
# the other files that generated code includes or imports, and those beside it in an FMU
OTHER_FILES = {"numpy": "the Python module numpy", "scipy": "the Python module scipy",
               "sympy": "the Python module sympy", "Python": "the C header Python.h",
               "fmi2Functions": "the FMI header fmi2Functions.h",
               "fmi2FunctionTypes": "the FMI header fmi2FunctionTypes.h",
               "fmi2TypesPlatform": "the FMI header fmi2TypesPlatform.h",
               "socs_fmi2": "the FMU's source socs_fmi2.c",
               "socs_fmi2_model": "the FMU's header socs_fmi2_model.h"}


def system_name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a system, or None.  NAME.h, NAME.c and NAME.py sit
    beside (and are found before) the standard C headers and Python modules, so a
    system may not be named like one of them (C headers without case: file systems
    that ignore case find Math.h for math.h), nor like a Python or C keyword."""
    if not C_IDENT.match(name):
        return (f"system name '{name}' must be an ASCII identifier (it prefixes every "
                "generated C symbol)")
    clashes = []
    if name.lower() in C_HEADERS:
        clashes.append(f"the C header {name.lower()}.h")
    if name in sys.stdlib_module_names:
        clashes.append(f"the Python module {name}")
    other = {k.lower(): v for k, v in OTHER_FILES.items()}.get(name.lower())
    if other is not None:
        clashes.append(other)
    if clashes:
        return f"system name '{name}' would shadow {' / '.join(clashes)}; choose another"
    if keyword.iskeyword(name) or name in C_KEYWORDS:
        return f"system name '{name}' is a {'Python' if keyword.iskeyword(name) else 'C'} keyword; choose another"
    if name.startswith("__") or re.match(r"_[A-Z]", name):
        return (f"system name '{name}' is reserved in C (a leading '__' or '_' and a capital "
                "letter); choose another")
    return None


def brief(exc: BaseException) -> str:
    """An exception (of sympy, on hostile input) in a few words, for a diagnostic."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
