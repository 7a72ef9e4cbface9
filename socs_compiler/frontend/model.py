"""The SOCS model (paper Definition "dsocs"): the output IR of the model stage.

Stage ``model``: SpecAST -> SOCS.  Names get their meaning, expressions
become sympy objects built node by node from the syntax tree (never through
sympify), and every semantic rule of docs/spec-language.md is checked with a
located diagnostic.  :class:`SOCSBuilder` builds the same model from sympy
expressions for users who prefer code to text files; both routes go through
the same checks and give equal models.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Iterable

import sympy as sp

from ..symbolic.cell_shapes import ShapeMemo, jet_elements
from ..diagnostics import Diagnostics, Location, did_you_mean
from ..symbolic.jet import TIME, JetSpace, derivative_name
from .syntax import ast
from . import thermodynamic_form as tf
from .syntax.lexer import MAX_LITERAL_DIGITS, MAX_LITERAL_EXPONENT, SECTION_WORDS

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
RESERVED = {"t", "der", "delta", "L", "for", "in", "system"} | set(SECTION_WORDS)
GROUPS = ("M", "T")

MAX_DERIVATIVE_ORDER = 2          # SOCS: constraints in q, q', q''
MAX_NUMBER_DIGITS = 10000         # bound on any exact number built from literals
MAX_SYMBOLIC_EXPONENT = 1000      # x^n with larger integer n would make expand() hang

_C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# --------------------------------------------------------------------------
# The IR
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Domain:
    """``name relation bound``, e.g. T > 0: sympy assumptions and run-time checks."""

    relation: str                     # > >= < <=
    bound: sp.Expr                    # constant: numbers and parameters

    def assumptions(self) -> tuple[tuple[str, bool], ...]:
        if self.bound == 0:
            key = {">": "positive", ">=": "nonnegative", "<": "negative", "<=": "nonpositive"}
            return ((key[self.relation], True), ("real", True))
        return (("real", True),)

    def contains(self, value: float, bound_value: float | None = None) -> bool:
        b = float(self.bound) if bound_value is None else bound_value
        return {">": value > b, ">=": value >= b, "<": value < b, "<=": value <= b}[self.relation]

    def text(self, name: str) -> str:
        return f"{name} {self.relation} {sp.sstr(self.bound)}"


@dataclass(frozen=True)
class Coordinate:
    name: str
    group: str                        # 'M' mechanical, 'T' thermodynamic
    domain: Domain | None = None
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Parameter:
    name: str
    default: sp.Expr                  # an exact constant
    domain: Domain | None = None
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def symbol(self) -> sp.Symbol:
        return parameter_symbol(self.name, self.domain)


@dataclass(frozen=True)
class Definition:
    name: str
    expr: sp.Expr
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Equation:
    """One constraint ``lhs = rhs``; kind is 'kinematic' (C_K) or 'variational' (C_V)."""

    label: str
    lhs: sp.Expr
    rhs: sp.Expr
    kind: str
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def residual(self) -> sp.Expr:
        return self.lhs - self.rhs

    def text(self) -> str:
        return f"{sp.sstr(self.lhs)} = {sp.sstr(self.rhs)}"


@dataclass(frozen=True)
class InitialValue:
    name: str                         # coordinate
    order: int                        # 0: q(0), 1: q'(0)
    value: sp.Expr
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def key(self) -> str:
        return derivative_name(self.name, self.order)


@dataclass(frozen=True)
class Output:
    name: str
    expr: sp.Expr
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class SOCS:
    """A second order constrained system (L, C_K, C_V) on Q = M x T."""

    name: str
    description: str | None
    coordinates: tuple[Coordinate, ...]
    parameters: tuple[Parameter, ...]
    definitions: tuple[Definition, ...]
    lagrangian: sp.Expr
    kinematic: tuple[Equation, ...]
    variational: tuple[Equation, ...]
    initial: tuple[InitialValue, ...] = ()
    outputs: tuple[Output, ...] = ()
    lagrangian_location: Location | None = field(default=None, compare=False, repr=False)
    path: str | None = field(default=None, compare=False)
    # thermodynamic structure (subsystems, đQ, forces), when the spec gives it
    thermo: tf.Thermodynamics | None = None

    @functools.cached_property
    def jet(self) -> JetSpace:
        # built once per model: its symbol tables are memoised, and a fresh
        # JetSpace per access made repeated lookups quadratic on long chains
        return jet_space(self.coordinates)

    def coordinate(self, name: str) -> Coordinate:
        return self.coordinates[self.jet.index(name)]       # jet order = coordinates order

    def group(self, group: str) -> tuple[Coordinate, ...]:
        return tuple(c for c in self.coordinates if c.group == group)

    @property
    def parameter_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(p.symbol for p in self.parameters)

    def parameter_defaults(self) -> dict[sp.Symbol, sp.Expr]:
        return {p.symbol: p.default for p in self.parameters}


def jet_space(coordinates: Iterable[Coordinate]) -> JetSpace:
    coords = tuple(coordinates)
    return JetSpace(tuple(c.name for c in coords),
                    tuple(c.domain.assumptions() if c.domain else (("real", True),)
                          for c in coords))


def parameter_symbol(name: str, domain: Domain | None) -> sp.Symbol:
    return sp.Symbol(name, **dict(domain.assumptions() if domain else (("real", True),)))


# --------------------------------------------------------------------------
# Checks shared by the text route and the Python API
# --------------------------------------------------------------------------
class _Abort(Exception):
    pass


def check_name(name: str, what: str, loc: Location | None, diags: Diagnostics) -> bool:
    if not _C_IDENT.match(name):
        diags.error(f"{what} name '{name}' must be an ASCII identifier "
                    "(letters, digits, underscore; it names C variables)", loc)
        return False
    if name in FUNCTIONS or name in CONSTANTS:
        kind = "function" if name in FUNCTIONS else "constant"
        diags.error(f"{what} '{name}' shadows the built-in {kind} '{name}'", loc)
        return False
    if name in RESERVED:
        diags.error(f"'{name}' is a reserved word and cannot name a {what}", loc)
        return False
    return True


def variation_coefficients(expr: sp.Expr, jet: JetSpace,
                           deltas: dict | None = None) -> tuple[dict[str, sp.Expr], str | None]:
    """Coefficients of δq_j in a C_V residual, or an explanation of why it is not linear.

    ``deltas`` (δq symbol -> name) may be passed by callers that loop over many rows.
    """
    if deltas is None:
        deltas = {jet.variation(n): n for n in jet.names}
    present = expr.free_symbols & deltas.keys()
    if not present:
        return {}, "has no variation in it (a variational constraint is linear in the δq)"
    coeffs: dict[str, sp.Expr] = {}
    for d in sorted(present, key=sp.default_sort_key):
        c = sp.diff(expr, d)
        if c.free_symbols & deltas.keys():
            return {}, f"is not linear in the variations (in {d})"
        coeffs[deltas[d]] = c
    rest = expr.xreplace({d: sp.S.Zero for d in present})
    if not vanishes_identically(rest):
        return {}, "is not homogeneous in the variations (it has a term without any δq)"
    return coeffs, None


def vanishes_identically(expr: sp.Expr) -> bool:
    """Whether expr is identically zero, without expanding hostile input.

    ``sp.expand`` of ``(x + T + U)^1000`` does not finish: numeric probes at a
    few points first show (cheaply) that almost every expression is not
    zero; only expressions that vanish at every probe, or that no probe could
    evaluate, are expanded, and only when expanding them is cheap.
    """
    expr = sp.S.Zero + expr
    if expr == 0:
        return True
    symbols = sorted(expr.free_symbols, key=sp.default_sort_key)
    terms = sp.Add.make_args(expr)
    for k in range(3):
        # positive, incommensurate values: inside every domain 'x > 0' and
        # away from the zeros of the usual functions
        point = {s: sp.Float(1 + 0.37 * (i + 1) / (k + 2) + 0.011 * k, 30)
                 for i, s in enumerate(symbols)}
        try:
            values = [term.evalf(30, subs=point) for term in terms]
            if not all(v.is_number and v.is_finite for v in values):
                continue                      # undefined at this point: no verdict
            total = abs(sp.Add(*values).evalf(30))
            scale = sum((abs(v) for v in values), sp.S.Zero).evalf(30)
            if not (total.is_Number and scale.is_Number):
                continue
            if total > 1e-12 * scale:
                return False
        except (TypeError, ValueError, ArithmeticError, RecursionError):
            continue
    return _cheap_to_expand(expr) and sp.expand(expr) == 0


def _cheap_to_expand(expr: sp.Expr) -> bool:
    """No power of a sum with a large exponent, and not too many operations."""
    for p in expr.atoms(sp.Pow):
        if p.base.is_Add and p.exp.is_Integer and abs(p.exp) > 12:
            return False
    return sp.count_ops(expr) < 2000


# --------------------------------------------------------------------------
# From syntax to model
# --------------------------------------------------------------------------
_ORDER_OF_SECTIONS = ("coordinates", "parameters", "definitions", "lagrangian",
                      "kinematic", "variational", "initial", "outputs")
_CONTEXT_LIMIT = {"lagrangian": 1, "kinematic": 2, "variational": 1, "definition": 2,
                  "output": 1, "delta": 0, "state": 0, "heat": 1, "force": 1}
_CONTEXT_WHAT = {"lagrangian": "the Lagrangian", "kinematic": "a kinematic constraint",
                 "state": "a state equation (it relates coordinates, not rates)",
                 "heat": "a heat flow (a 1-form: q and q' only)",
                 "force": "a force (q and q' only)",
                 "variational": "a variational constraint", "definition": "a definition",
                 "output": "an output", "constant": "a constant expression",
                 "delta": "delta(...)"}


class _Builder:
    def __init__(self, spec: ast.SpecAST, diags: Diagnostics):
        self.spec = spec
        self.diags = diags
        self.coordinates: list[Coordinate] = []
        self.parameters: list[Parameter] = []
        self.definitions: dict[str, Definition] = {}
        self.declared: dict[str, Location | None] = {}
        self.labels: dict[str, Location | None] = {}
        self.used: set[str] = set()
        self.jet: JetSpace | None = None
        self._deltas: dict | None = None          # δq symbol -> name, built once
        # names whose declaration had an error (already reported): their uses
        # are not reported again as unknown
        self.failed: set[str] = set()

    # ---- expressions ----------------------------------------------------
    def expr(self, node: ast.Expr, context: str) -> sp.Expr:
        out = self._expr(node, context)
        if out.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            self.diags.error("expression is undefined (division by zero or log of zero?)",
                             node.location)
            raise _Abort()
        return out

    def _expr(self, node: ast.Expr, ctx: str) -> sp.Expr:
        if isinstance(node, ast.Number):
            value = _literal_value(node.text)
            if value is None:          # the lexer has reported it; this repeats it if not
                self.diags.error(f"numeric literal out of range (at most {MAX_LITERAL_DIGITS} "
                                 f"digits and exponent e{MAX_LITERAL_EXPONENT})", node.location)
                raise _Abort()
            return value
        if isinstance(node, ast.Name):
            return self._name(node, ctx)
        if isinstance(node, ast.Neg):
            return -self._expr(node.operand, ctx)
        if isinstance(node, ast.BinOp):
            if node.op in ("+", "-"):
                return self._sum(node, ctx)
            left, right = self._each((node.left, node.right), ctx)
            return self._binop(node, left, right)
        if isinstance(node, ast.Call):
            return self._call(node, ctx)
        if isinstance(node, ast.Derivative):
            return self._derivative(node, ctx)
        if isinstance(node, ast.Variation):
            return self._variation(node, ctx)
        self.diags.error("unsupported expression", node.location)
        raise _Abort()

    def _each(self, nodes, ctx: str) -> list[sp.Expr]:
        """The values of several operands; all are checked even if one has an error,
        so that every mistake of an expression is reported in one run."""
        out, failed = [], False
        for n in nodes:
            try:
                out.append(self._expr(n, ctx))
            except _Abort:
                failed = True
        if failed:
            raise _Abort()
        return out

    def _name(self, node: ast.Name, ctx: str) -> sp.Expr:
        n = node.id
        if n in CONSTANTS:
            return CONSTANTS[n]
        if n in FUNCTIONS:
            self.diags.error(f"'{n}' is a function; call it as {n}(...)", node.location)
            raise _Abort()
        if n == "t":
            if ctx == "constant":
                self.diags.error("time t cannot appear in a constant expression", node.location)
                raise _Abort()
            return TIME
        if self.jet is not None and n in self.jet:
            if ctx == "constant":
                self.diags.error(f"coordinate '{n}' cannot appear in a constant expression "
                                 "(defaults and domain bounds are numbers and parameters)",
                                 node.location)
                raise _Abort()
            self.used.add(n)
            return self.jet.symbol(n)
        for p in self.parameters:
            if p.name == n:
                self.used.add(n)
                return p.symbol
        if n in self.definitions:
            if ctx == "constant":
                self.diags.error(f"definition '{n}' cannot appear in a constant expression",
                                 node.location)
                raise _Abort()
            d = self.definitions[n]
            self.used.add(n)
            self._check_order(d.expr, ctx, node.location, via=n)
            return d.expr
        known = [c.name for c in self.coordinates] + [p.name for p in self.parameters] + \
            list(self.definitions) + ["t", "pi"]
        if n in self.spec.broken_names or n in self.failed:
            raise _Abort()                # its declaration already has an error
        if n == "L":
            self.diags.error("'L' names the Lagrangian and cannot be used in expressions",
                             node.location)
        elif n in self.declared:
            self.diags.error(f"'{n}' is not available here (it is declared later or in another "
                             "section)", node.location, notes=[("declared here", self.declared[n])])
        else:
            self.diags.error(f"unknown name '{n}'{did_you_mean(n, known)}", node.location)
        raise _Abort()

    def _sum(self, node: ast.BinOp, ctx: str) -> sp.Expr:
        """a + b - c + ...: one sp.Add of all terms (a chain of binary additions
        would flatten the partial sum again at every step, quadratic in its
        length: the Lagrangian of a chain of N cells has O(N) terms)."""
        terms: list[tuple[int, ast.Expr]] = []
        cur: ast.Expr = node
        while isinstance(cur, ast.BinOp) and cur.op in ("+", "-"):      # the left spine
            terms.append((1 if cur.op == "+" else -1, cur.right))
            cur = cur.left
        terms.append((1, cur))
        terms.reverse()
        values = self._each([t for _, t in terms], ctx)
        out = sp.Add(*[v if k > 0 else -v for (k, _), v in zip(terms, values)])
        if out.is_Rational and _digits(out) > MAX_NUMBER_DIGITS:
            self.diags.error(f"number too large (more than {MAX_NUMBER_DIGITS} digits)",
                             node.location)
            raise _Abort()
        return out

    def _binop(self, node: ast.BinOp, left: sp.Expr, right: sp.Expr) -> sp.Expr:
        op = node.op
        if op == "+":
            out = left + right
        elif op == "-":
            out = left - right
        elif op == "*":
            out = left * right
        elif op == "/":
            if right == 0:
                self.diags.error("division by zero", node.location)
                raise _Abort()
            out = left / right
        else:
            out = self._power(node, left, right)
        if out.is_Rational and _digits(out) > MAX_NUMBER_DIGITS:
            self.diags.error(f"number too large (more than {MAX_NUMBER_DIGITS} digits)",
                             node.location)
            raise _Abort()
        return out

    def _power(self, node: ast.BinOp, base: sp.Expr, exp: sp.Expr) -> sp.Expr:
        if exp.is_Rational and not exp.is_Integer and exp.p == 0:
            return sp.S.One
        if base.is_Number and exp.is_Number:
            if exp.is_Rational and base.is_Rational and abs(base) not in (0, 1):
                # digits of base^exp ~ |exp| * log10|base|: refuse before computing it
                est = abs(float(exp)) * max(_digits(base), 1)
                if est > MAX_NUMBER_DIGITS:
                    self.diags.error(f"number too large: {sp.sstr(base)}^{_short(exp)} has about "
                                     f"{est:.3g} digits", node.location)
                    raise _Abort()
            if base == 0 and exp.is_negative:
                self.diags.error("division by zero (0 to a negative power)", node.location)
                raise _Abort()
            return sp.Pow(base, exp)
        if exp.is_Rational and (abs(exp.p) > MAX_SYMBOLIC_EXPONENT or exp.q > MAX_SYMBOLIC_EXPONENT):
            self.diags.error(f"exponent too large ({_short(exp)}; at most {MAX_SYMBOLIC_EXPONENT})",
                             node.location)
            raise _Abort()
        return sp.Pow(base, exp)

    def _call(self, node: ast.Call, ctx: str) -> sp.Expr:
        if node.func not in FUNCTIONS:
            for_names = [c.name for c in self.coordinates] + [p.name for p in self.parameters]
            if node.func in for_names or node.func in self.definitions:
                self.diags.error(f"'{node.func}' is not a function; write '{node.func}*(...)' "
                                 "for a product", node.location)
            else:
                self.diags.error(f"unknown function '{node.func}'"
                                 f"{did_you_mean(node.func, list(FUNCTIONS) + ['der', 'delta'])}",
                                 node.location)
            raise _Abort()
        fn, arities = FUNCTIONS[node.func]
        if len(node.args) not in arities:
            self.diags.error(f"{node.func}() takes {' or '.join(map(str, arities))} argument"
                             f"{'s' if arities != (1,) else ''}, given {len(node.args)}",
                             node.location)
            raise _Abort()
        args = self._each(node.args, ctx)
        try:
            out = fn(*args)
        except Exception as exc:          # sympy fails on some hostile constant arguments
            self.diags.error(f"cannot evaluate {node.func}() at this argument ({_brief(exc)})",
                             node.location)
            raise _Abort() from None
        if out.has(sp.zoo, sp.nan, sp.I) and not any(a.has(sp.I) for a in args):
            self.diags.error(f"{node.func}() is undefined or complex at this argument",
                             node.location)
            raise _Abort()
        return out

    def _derivative(self, node: ast.Derivative, ctx: str) -> sp.Expr:
        if ctx == "constant":
            self.diags.error("a derivative cannot appear in a constant expression", node.location)
            raise _Abort()
        operand = node.operand
        if isinstance(operand, ast.Name):
            n = operand.id
            if any(p.name == n for p in self.parameters):
                self.diags.error(f"derivative of parameter '{n}': parameters are constant "
                                 "(declare it as a coordinate if it varies)", node.location)
                raise _Abort()
            if self.jet is not None and n in self.jet:
                self._check_derivative_order(node.order, ctx, node.location, n)
                self.used.add(n)
                return self.jet.symbol(n, node.order)
        inner = self._expr(operand, ctx)
        if _has_variation(inner, self.jet):
            self.diags.error("a variation cannot be differentiated", node.location)
            raise _Abort()
        if not inner.free_symbols & (set(self.jet_symbols()) | {TIME}):
            self.diags.error("derivative of a constant expression (it is zero)", node.location)
            raise _Abort()
        out = self.jet.total_derivative(inner, node.order)
        self._check_order(out, ctx, node.location)
        return out

    def jet_symbols(self):
        if self.jet is None:
            return []
        return [self.jet.symbol(n, k) for n in self.jet.names for k in range(5)]

    def _check_derivative_order(self, order: int, ctx: str, loc: Location, name: str) -> None:
        if order > MAX_DERIVATIVE_ORDER:
            self.diags.error(f"derivative of order {order} ({derivative_name(name, order)}): "
                             "a SOCS involves at most second derivatives", loc)
            raise _Abort()
        limit = _CONTEXT_LIMIT.get(ctx, 2)
        if order > limit:
            self._order_error(ctx, derivative_name(name, order), loc)

    def _check_order(self, expr: sp.Expr, ctx: str, loc: Location, via: str | None = None) -> None:
        orders = self.jet.orders(expr) if self.jet else {}
        if not orders:
            return
        name, order = max(orders.items(), key=lambda kv: (kv[1], kv[0]))
        if order > MAX_DERIVATIVE_ORDER:
            self.diags.error(f"this derivative contains {derivative_name(name, order)}, a derivative "
                             f"of order {order}: a SOCS involves at most second derivatives", loc)
            raise _Abort()
        if order > _CONTEXT_LIMIT.get(ctx, 2):
            self._order_error(ctx, derivative_name(name, order), loc, via)

    def _order_error(self, ctx: str, shown: str, loc: Location, via: str | None = None) -> None:
        through = f" (through definition '{via}')" if via else ""
        if ctx == "lagrangian":
            msg = f"the Lagrangian depends on {shown}{through}; L may depend on q and q' only"
        elif ctx == "variational":
            msg = (f"acceleration {shown} in a variational constraint{through}; "
                   "its coefficients depend on q and q' only")
        elif ctx == "delta":
            msg = f"delta() of an expression with the velocity {shown}{through}; it must depend on q only"
        else:
            msg = f"{shown} is not allowed in {_CONTEXT_WHAT.get(ctx, ctx)}{through}"
        self.diags.error(msg, loc)
        raise _Abort()

    def _variation(self, node: ast.Variation, ctx: str) -> sp.Expr:
        if ctx != "variational":
            where = _CONTEXT_WHAT.get(ctx, ctx)
            extra = " (variations belong to the variational constraints C_V)"
            if ctx == "delta":
                self.diags.error("nested variation", node.location)
            else:
                self.diags.error(f"variation in {where}{extra}", node.location)
            raise _Abort()
        operand = node.operand
        if isinstance(operand, ast.Name):
            n = operand.id
            if self.jet is not None and n in self.jet:
                self.used.add(n)
                return self.jet.variation(n)
            if any(p.name == n for p in self.parameters):
                self.diags.error(f"variation of parameter '{n}': parameters are not varied",
                                 node.location)
                raise _Abort()
        inner = self._expr(operand, "delta")
        q = self.jet.coordinates() if self.jet else ()
        if not inner.free_symbols & set(q):
            self.diags.error("variation of an expression without coordinates (it is zero)",
                             node.location)
            raise _Abort()
        # delta(f(q)) is the linearisation sum_j df/dq_j dq_j (paper Sec. 3.4.4)
        return sum((sp.diff(inner, self.jet.symbol(n)) * self.jet.variation(n)
                    for n in self.jet.names), sp.S.Zero)

    # ---- sections ------------------------------------------------------------
    def build(self) -> SOCS | None:
        spec = self.spec
        name = spec.name
        if name is None and not spec.sections:
            return None      # an empty file, or only a broken header: the parser said so
        if name is not None and not _C_IDENT.match(name):
            self.diags.error(f"system name '{name}' must be an ASCII identifier (it prefixes "
                             "every generated C symbol)", spec.name_location)
        sections: dict[str, list[ast.Section]] = {}
        for sec in spec.sections:
            key = sec.kind if sec.kind not in ("coordinates", "subsystem") \
                else f"{sec.kind} {sec.group}"
            if key in sections:
                self.diags.error(f"section '{key}' appears twice", sec.location,
                                 notes=[("first here", sections[key][0].location)])
            sections.setdefault(key, []).append(sec)
            if not sec.statements and not sec.broken:
                self.diags.error(f"empty section '{key}'", sec.location)

        first_line = Location(spec.source, 1, 1)
        self._check_arrows(spec)
        if not any(k.startswith(("coordinates", "subsystem")) for k in sections):
            self.diags.error("no coordinates: add a 'coordinates M:' or 'coordinates T:' section",
                             first_line, same_place_ok=True)
        if "lagrangian" not in sections:
            self.diags.error("no Lagrangian: add a 'lagrangian:' section with 'L = ...'", first_line,
                             same_place_ok=True)

        def each(kind: str):
            keys = [kind] if kind != "coordinates" else ["coordinates M", "coordinates T"]
            for k in keys:
                for sec in sections.get(k, []):
                    for st in sec.statements:
                        yield sec, st

        for sec, st in each("coordinates"):
            self._guard(self._coordinate, sec, st)
        subsystem_sections = [sec for sec in spec.sections if sec.kind == "subsystem"
                              and sec.group is not None]
        roles = [self._subsystem_roles(sec) for sec in subsystem_sections]
        self.jet = jet_space(self.coordinates)
        self._shapes = ShapeMemo(jet_elements(self.jet))
        for sec, st in each("parameters"):
            self._guard(self._parameter, st)
        for sec, st in each("definitions"):
            self._guard(self._definition, st)
        subsystems, state_eqs = self._subsystems(subsystem_sections, roles)
        lagrangian = None
        lag_loc = None
        for sec, st in each("lagrangian"):
            if lagrangian is not None or lag_loc is not None:
                if sec is sections["lagrangian"][0]:      # else: 'appears twice' said it
                    self.diags.error("the Lagrangian is given twice", st.location,
                                     notes=[("first here", lag_loc)])
                continue
            lag_loc = st.location
            lagrangian = self._guard(self._lagrangian, st, bool(subsystem_sections))
        heat = [h for sec, st in each("heat")
                if (h := self._guard(self._heat_flow, st, subsystems)) is not None]
        forces = [f for sec, st in each("forces")
                  if (f := self._guard(self._force, st, subsystems)) is not None]
        if (heat or forces) and not subsystem_sections:
            self.diags.error("heat flows and forces connect subsystems: declare them in "
                             "'subsystem NAME:' sections", (heat or forces)[0].location)
        kinematic = [e for sec, st in each("kinematic")
                     if (e := self._guard(self._equation, st, "kinematic")) is not None]
        variational = [e for sec, st in each("variational")
                       if (e := self._guard(self._equation, st, "variational")) is not None]
        self._default_labels(kinematic, variational)
        initial = [v for sec, st in each("initial") if (v := self._guard(self._initial, st)) is not None]
        outputs = [o for sec, st in each("outputs") if (o := self._guard(self._output, st)) is not None]
        self._check_duplicate_initial(initial)
        self._warn_unused()
        if self.diags.has_errors or lagrangian is None or name is None:
            return None
        thermo = None
        if subsystem_sections:
            mech = lagrangian[1] if lagrangian[0] == "L_mec" else None
            thermo = tf.Thermodynamics(tuple(subsystems), tuple(heat), tuple(forces), mech)
        lagrangian = lagrangian[1]
        if thermo is not None:
            lagrangian, kinematic, variational, outputs = self._thermodynamic_triple(
                thermo, lagrangian, state_eqs, kinematic, variational, outputs,
                lag_loc, subsystem_sections)
            if self.diags.has_errors:
                return None
        return SOCS(name, spec.description, tuple(self.coordinates), tuple(self.parameters),
                    tuple(self.definitions.values()), lagrangian, tuple(kinematic),
                    tuple(variational), tuple(initial), tuple(outputs), lag_loc, spec.source.path,
                    thermo)

    # ---- thermodynamic form (docs/thermodynamic-form.md, paper Sec. 3.4) --
    def _check_arrows(self, spec: ast.SpecAST) -> None:
        for sec in spec.sections:
            for st in sec.statements:
                if st.target is not None and sec.kind not in ("heat", "forces"):
                    self.diags.error("'->' belongs to the heat and forces sections",
                                     st.arrow_location)

    def _subsystem_roles(self, sec: ast.Section) -> dict:
        """The coordinates a subsystem declares: temperature, entropy, energy, pairs."""
        got: dict = {"intensive": [], "extensive": [], "equations": [], "fundamental": None}
        first: dict[str, ast.Statement] = {}
        for st in sec.statements:
            role = st.label
            if role == "fundamental":
                got["fundamental"] = st
                continue
            if role not in tf.ROLES:
                got["equations"].append(st)
                continue
            if st.value is not None:
                self.diags.error(f"'{role}:' declares the subsystem's {role} coordinate, as in "
                                 f"'{role}: NAME'; a state equation takes another label",
                                 st.equals_location)
                continue
            if role in ("temperature", "entropy", "energy") and role in first:
                self.diags.error(f"subsystem {sec.group} has two {role} coordinates",
                                 st.location, notes=[("first here", first[role].location)])
                continue
            first.setdefault(role, st)
            tmp = ast.Statement(None, None, st.expr, st.relation, st.bound, st.relation_location,
                                None, None, st.description, st.expr.location, st.expr_span,
                                st.bound_span)
            fake = ast.Section("coordinates", "T", (), sec.location)
            before = len(self.coordinates)
            self._guard(self._coordinate, fake, tmp)
            if len(self.coordinates) == before:
                continue
            name = self.coordinates[-1].name
            if role in ("intensive", "extensive"):
                got[role].append(name)
            else:
                got[role] = name
        return got

    def _subsystems(self, sections, roles):
        subsystems: list[tf.Subsystem] = []
        state_eqs: list[Equation] = []
        names: dict[str, Location] = {}
        for sec, got in zip(sections, roles):
            missing = [r for r in ("temperature", "entropy", "energy") if r not in got]
            if missing:
                self.diags.error(f"subsystem {sec.group} needs its {', '.join(missing)} "
                                 f"coordinate{'s' * (len(missing) > 1)} ('{missing[0]}: NAME')",
                                 sec.location)
                continue
            if len(got["intensive"]) != len(got["extensive"]):
                self.diags.error(f"subsystem {sec.group} has {len(got['intensive'])} intensive and "
                                 f"{len(got['extensive'])} extensive coordinates: they come in "
                                 "pairs (x_i, y_i) of theta = dU - T dS + sum x_i dy_i",
                                 sec.location)
                continue
            if sec.group in names or sec.group == tf.BATH:
                self.diags.error(f"subsystem name '{sec.group}' is "
                                 + ("reserved for the heat bath" if sec.group == tf.BATH
                                    else "used twice"), sec.location)
                continue
            names[sec.group] = sec.location
            sub = tf.Subsystem(sec.group, got["temperature"], got["entropy"], got["energy"],
                               tuple(zip(got["intensive"], got["extensive"])), (), None,
                               sec.location)
            eqs: list[Equation] = []
            for i, st in enumerate(got["equations"]):
                e = self._guard(self._equation, st, "kinematic", "state")
                if e is not None:
                    if not e.label:
                        e = Equation(f"{sub.name}_state_{i + 1}", e.lhs, e.rhs, e.kind, e.location)
                    eqs.append(e)
            phi = None
            fst = got["fundamental"]
            if fst is not None:
                phi = self._guard(self._fundamental, fst, sub)
                if phi is not None:
                    for label, lhs, rhs in tf.fundamental_state_equations(sub, phi, self.jet):
                        if self._generated_label(label, fst.location):
                            eqs.append(Equation(label, lhs, rhs, "kinematic", fst.location))
            sub = tf.Subsystem(sub.name, sub.temperature, sub.entropy, sub.energy, sub.pairs,
                               tuple(e.label for e in eqs), phi, sec.location)
            subsystems.append(sub)
            state_eqs += eqs
        return subsystems, state_eqs

    def _fundamental(self, st: ast.Statement, sub: tf.Subsystem) -> sp.Expr:
        if not (isinstance(st.expr, ast.Name) and st.expr.id == sub.energy) or st.value is None:
            self.diags.error(f"expected 'fundamental: {sub.energy} = Phi(...)' with the "
                             f"subsystem's energy {sub.energy} on the left", st.span("body"))
            raise _Abort()
        phi = self.expr(st.value, "state")
        allowed = {self.jet.symbol(sub.entropy)} | {self.jet.symbol(y) for _, y in sub.pairs}
        stray = sorted(str(s) for s in phi.free_symbols & set(self.jet.coordinates()) - allowed)
        if stray:
            self.diags.error(f"a fundamental equation U = Phi(y, S) depends on the entropy and "
                             f"extensive coordinates only, not on {', '.join(stray)}",
                             st.span("value"))
            raise _Abort()
        self.used.add(sub.energy)
        return phi

    def _generated_label(self, label: str, loc: Location | None) -> bool:
        if label in self.labels:
            self.diags.error(f"label '{label}' is also the name of an equation the thermodynamic "
                             "form generates; choose another", self.labels[label],
                             notes=[("generated from here", loc)])
            return False
        self.labels[label] = loc
        return True

    def _endpoints(self, st: ast.Statement, what: str):
        if st.target is None or st.value is None:
            shape = ("'[label:] SOURCE -> TARGET = rate'" if what == "heat flow"
                     else "'[label:] SUBSYSTEM -> COORDINATE = force'")
            self.diags.error(f"expected a {what} {shape}", st.span("body"))
            raise _Abort()
        out = []
        for node in (st.expr, st.target):
            if not isinstance(node, ast.Name):
                self.diags.error(f"expected a name in a {what}", node.location)
                raise _Abort()
            out.append(node)
        return out

    def _heat_flow(self, st: ast.Statement, subsystems) -> tf.HeatFlow:
        src, dst = self._endpoints(st, "heat flow")
        known = [s.name for s in subsystems] + [tf.BATH]
        for node in (src, dst):
            if node.id not in known:
                self.diags.error(f"unknown subsystem '{node.id}' in a heat flow"
                                 f"{did_you_mean(node.id, known)}", node.location)
                raise _Abort()
        if src.id == dst.id:
            self.diags.error("a heat flow joins two different subsystems", dst.location)
            raise _Abort()
        rate = self.expr(st.value, "heat")
        label = st.label or f"heat_{src.id}_{dst.id}"
        return tf.HeatFlow(label, src.id, dst.id, rate, st.location)

    def _force(self, st: ast.Statement, subsystems) -> tf.Force:
        src, dst = self._endpoints(st, "force")
        known = [s.name for s in subsystems]
        if src.id not in known:
            self.diags.error(f"unknown subsystem '{src.id}': a force is paid by a subsystem's "
                             f"energy{did_you_mean(src.id, known)}", src.location)
            raise _Abort()
        mech = [c.name for c in self.coordinates if c.group == "M"]
        if dst.id not in mech:
            self.diags.error(f"'{dst.id}' is not a mechanical coordinate; forces act on "
                             f"coordinates M{did_you_mean(dst.id, mech)}", dst.location)
            raise _Abort()
        self.used.add(dst.id)
        force = self.expr(st.value, "force")
        label = st.label or f"force_{src.id}_{dst.id}"
        return tf.Force(label, src.id, dst.id, force, st.location)

    def _thermodynamic_triple(self, thermo, lagrangian, state_eqs, kinematic, variational,
                              outputs, lag_loc, sections):
        """(L, C_K, C_V) and outputs of a spec with subsystems (docs/thermodynamic-form.md)."""
        jet = self.jet
        where = {s.name: s.location for s in thermo.subsystems}
        ck = list(state_eqs)
        cv: list[Equation] = []
        if thermo.generating:
            lagrangian = tf.lagrangian(thermo, jet)
            for e in state_eqs:
                lhs, rhs = tf.linearisation(e.lhs, e.rhs, jet)
                if self._generated_label(f"{e.label}_var", e.location):
                    cv.append(Equation(f"{e.label}_var", lhs, rhs, "variational", e.location))
            for sub in thermo.subsystems:
                label, lhs, rhs = tf.work_constraint(thermo, sub, jet)
                if self._generated_label(label, sub.location):
                    cv.append(Equation(label, lhs, rhs, "variational", sub.location))
            generated = []
            for label, lhs, rhs, sub in tf.kinematic_equations(thermo, lagrangian, jet):
                loc = lag_loc if sub is None else where[sub]
                if self._generated_label(label, loc):
                    generated.append(Equation(label, lhs, rhs, "kinematic", loc))
            ck += list(kinematic) + generated
        else:
            ck += list(kinematic)
        cv += list(variational)
        if not any(o.name == "entropy_production" for o in outputs):
            outputs = list(outputs) + [Output(
                "entropy_production", tf.entropy_production(thermo, jet),
                "sigma = sum S_k' - sum (heat from the bath)/T_k (eq. cond): must stay >= 0",
                sections[0].location)]
        return lagrangian, ck, cv, outputs

    def _guard(self, fn, *args):
        # names are only ever added to declared (in order): those of this statement are
        # the ones after the mark (a copy of the set per statement was O(N^2) on a chain)
        mark = len(self.declared)
        try:
            return fn(*args)
        except _Abort:
            self.failed |= set(list(self.declared)[mark:])
            return None
        except (ArithmeticError, TypeError, ValueError, AttributeError, RecursionError,
                MemoryError) as exc:
            # sympy gave up on an expression (a hostile number, a deep nesting):
            # a located error on the statement, never a traceback
            st = next((a for a in args if isinstance(a, ast.Statement)), None)
            self.diags.error(f"cannot evaluate this statement ({_brief(exc)})",
                             st.location if st is not None else None)
            self.failed |= set(list(self.declared)[mark:])
            return None

    def _declare(self, name: str, what: str, loc: Location) -> bool:
        if not check_name(name, what, loc, self.diags):
            return False
        if name in self.declared:
            self.diags.error(f"'{name}' is declared twice", loc,
                             notes=[("previously declared here", self.declared[name])])
            return False
        self.declared[name] = loc
        return True

    def _simple_name(self, st: ast.Statement, what: str) -> str:
        if st.label is not None:
            self.diags.error(f"a {what} takes no label", st.label_location)
            raise _Abort()
        if not isinstance(st.expr, ast.Name):
            self.diags.error(f"expected a {what} name", st.span("expr"))
            raise _Abort()
        return st.expr.id

    def _domain(self, st: ast.Statement) -> Domain | None:
        if st.relation is None:
            return None
        bound = self.expr(st.bound, "constant")
        return Domain(st.relation, bound)

    def _coordinate(self, sec: ast.Section, st: ast.Statement) -> None:
        name = self._simple_name(st, "coordinate")
        if st.value is not None:
            self.diags.error("a coordinate takes no value here; initial values go in the "
                             "'initial:' section", st.equals_location)
            raise _Abort()
        if not self._declare(name, "coordinate", st.expr.location):
            raise _Abort()
        domain = self._domain(st)
        if domain is not None and domain.bound.free_symbols:
            self.diags.error("a coordinate's domain bound must be a number", st.span("bound"))
            raise _Abort()
        self.coordinates.append(Coordinate(name, sec.group or "M", domain, st.description,
                                           st.expr.location))

    def _parameter(self, st: ast.Statement) -> None:
        name = self._simple_name(st, "parameter")
        if st.value is None:
            self.diags.error(f"parameter '{name}' needs a default value, as in '{name} = 1'",
                             st.expr.location)
            raise _Abort()
        if not self._declare(name, "parameter", st.expr.location):
            raise _Abort()
        domain = self._domain(st)
        if domain is not None and domain.bound.free_symbols:
            self.diags.error("a parameter's domain bound must be a number", st.span("bound"))
            raise _Abort()
        value = self.expr(st.value, "constant")
        # defaults may use earlier parameters: substitute their defaults
        value = value.subs({p.symbol: p.default for p in self.parameters})
        if value.free_symbols or not value.is_real:
            self.diags.error(f"default of '{name}' is not a real number", st.span("value"))
            raise _Abort()
        if domain is not None and not domain.contains(float(value)):
            self.diags.error(f"default {sp.sstr(value)} of '{name}' is outside its domain "
                             f"{domain.text(name)}", st.span("value"))
            raise _Abort()
        self.parameters.append(Parameter(name, value, domain, st.description, st.expr.location))

    def _definition(self, st: ast.Statement) -> None:
        name = self._simple_name(st, "definition")
        if st.value is None:
            self.diags.error(f"expected '{name} = expression'", st.expr.location)
            raise _Abort()
        if st.relation is not None:
            self.diags.error("a definition takes no domain", st.relation_location)
            raise _Abort()
        if not self._declare(name, "definition", st.expr.location):
            raise _Abort()
        value = self.expr(st.value, "definition")
        self.definitions[name] = Definition(name, value, st.description, st.expr.location)

    def _lagrangian(self, st: ast.Statement, thermodynamic: bool = False) -> tuple[str, sp.Expr]:
        """('L', L) or, with subsystems, ('L_mec', L_mec): L = L_mec - sum U_k is built."""
        which = st.expr.id if isinstance(st.expr, ast.Name) else None
        if which not in ("L", "L_mec") or st.value is None:
            self.diags.error("expected 'L = expression' in the lagrangian section"
                             + (" (or 'L_mec = expression' to build L = L_mec - sum of the "
                                "subsystems' energies)" if thermodynamic else ""), st.location)
            raise _Abort()
        if which == "L_mec" and not thermodynamic:
            self.diags.error("'L_mec' builds L = L_mec - sum U_k from 'subsystem NAME:' sections; "
                             "without subsystems write 'L = ...'", st.expr.location)
            raise _Abort()
        if st.relation is not None:
            self.diags.error("the Lagrangian takes no domain", st.relation_location)
            raise _Abort()
        return which, self.expr(st.value, "lagrangian")

    def _equation(self, st: ast.Statement, kind: str, context: str | None = None) -> Equation:
        what = {"kinematic": "kinematic constraint", "variational": "variational constraint",
                "state": "state equation"}[context or kind]
        if st.relation is not None:
            self.diags.error(f"a {what} is an equation; '{st.relation}' is only for domains",
                             st.relation_location)
            raise _Abort()
        if st.value is None:
            self.diags.error(f"expected an equation 'lhs = rhs', found an expression "
                             f"(a {what} must be an equation)", st.span("body"))
            raise _Abort()
        if st.label is not None:
            if not _C_IDENT.match(st.label):
                self.diags.error(f"label '{st.label}' must be an ASCII identifier",
                                 st.label_location)
                raise _Abort()
            if st.label in self.labels:
                self.diags.error(f"label '{st.label}' is used twice", st.label_location,
                                 notes=[("first here", self.labels[st.label])])
                raise _Abort()
            self.labels[st.label] = st.label_location
        lhs = self.expr(st.expr, context or kind)
        rhs = self.expr(st.value, context or kind)
        eq = Equation(st.label or "", lhs, rhs, kind, st.location)
        residual = eq.residual
        if kind == "kinematic":
            if not self.jet.orders(residual):
                self.diags.error("constraint with no coordinate in it", st.span("body"))
                raise _Abort()
        else:
            if self._deltas is None:
                self._deltas = {self.jet.variation(n): n for n in self.jet.names}
            # the verdict once per shape (the cells of a chain); the message, naming
            # the offending variation, is made for the equation itself
            if not self._shapes.apply("linear in the variations", self._linear, residual):
                _, problem = variation_coefficients(residual, self.jet, self._deltas)
                self.diags.error(f"variational constraint {problem}", st.span("body"))
                raise _Abort()
        if self._shapes.apply("vanishes identically", vanishes_identically, residual):
            self.diags.warning("this equation holds identically (both sides are equal)",
                               st.span("body"))
        return eq

    def _linear(self, residual: sp.Expr) -> bool:
        return variation_coefficients(residual, self.jet, self._deltas)[1] is None

    def _default_labels(self, kinematic: list[Equation], variational: list[Equation]) -> None:
        for eqs, prefix in ((kinematic, "C_K"), (variational, "C_V")):
            for i, e in enumerate(eqs):
                if not e.label:
                    eqs[i] = Equation(f"{prefix}[{i + 1}]", e.lhs, e.rhs, e.kind, e.location)

    def _initial(self, st: ast.Statement) -> InitialValue:
        target = st.expr
        order = 0
        if isinstance(target, ast.Derivative):
            order, target = target.order, target.operand
        if not isinstance(target, ast.Name) or st.value is None or st.label is not None:
            self.diags.error("expected 'x = value' or \"x' = value\" in the initial section",
                             st.location)
            raise _Abort()
        if target.id not in self.jet:
            known = list(self.jet.names)
            self.diags.error(f"initial value of '{target.id}', which is not a coordinate"
                             f"{did_you_mean(target.id, known)}", target.location)
            raise _Abort()
        if order > 1:
            self.diags.error("initial values are given for coordinates and velocities only",
                             st.expr.location)
            raise _Abort()
        value = self.expr(st.value, "constant")
        value = value.subs({p.symbol: p.default for p in self.parameters})
        if value.free_symbols or not value.is_real:
            self.diags.error("initial value is not a real number", st.span("value"))
            raise _Abort()
        coord = self.coordinates[self.jet.index(target.id)]
        if order == 0 and coord.domain is not None and not coord.domain.contains(float(value)):
            self.diags.error(f"initial value {sp.sstr(value)} is outside the domain "
                             f"{coord.domain.text(coord.name)}", st.span("value"))
            raise _Abort()
        return InitialValue(target.id, order, value, st.location)

    def _check_duplicate_initial(self, initial: list[InitialValue]) -> None:
        seen: dict[str, InitialValue] = {}
        for v in initial:
            if v.key in seen:
                self.diags.error(f"initial value of {v.key} is given twice", v.location,
                                 notes=[("first here", seen[v.key].location)])
            seen[v.key] = v

    def _output(self, st: ast.Statement) -> Output:
        name = self._simple_name(st, "output")
        if st.value is None:
            self.diags.error(f"expected '{name} = expression'", st.expr.location)
            raise _Abort()
        if not self._declare(name, "output", st.expr.location):
            raise _Abort()
        return Output(name, self.expr(st.value, "output"), st.description, st.expr.location)

    def _warn_unused(self) -> None:
        # used in equations/L/outputs: collected by _name; initial values alone don't count
        for c in self.coordinates:
            if c.name not in self.used:
                self.diags.warning(f"coordinate '{c.name}' is used nowhere", c.location)
        for p in self.parameters:
            if p.name not in self.used:
                self.diags.warning(f"parameter '{p.name}' is used nowhere", p.location)


def _has_variation(expr: sp.Expr, jet: JetSpace | None) -> bool:
    if jet is None:
        return False
    return bool(expr.free_symbols & set(jet.variations()))


_LITERAL = re.compile(r"([0-9]*)(?:\.([0-9]*))?(?:[eE]([+-]?[0-9]+))?")


def _literal_value(text: str) -> sp.Rational | None:
    """The exact value of a numeric literal ('0.2' is 1/5), None if malformed or too large."""
    m = _LITERAL.fullmatch(text)
    if m is None or not (m.group(1) or m.group(2)):
        return None
    whole, frac, exp = m.group(1), m.group(2) or "", m.group(3)
    if len(whole) + len(frac) > MAX_LITERAL_DIGITS:
        return None
    e = 0
    if exp is not None:
        if len(exp.lstrip("+-")) > 4 or abs(int(exp)) > MAX_LITERAL_EXPONENT:
            return None
        e = int(exp)
    e -= len(frac)
    n = int(whole + frac)
    return sp.Integer(n * 10 ** e) if e >= 0 else sp.Rational(n, 10 ** -e)


def _digits(x: sp.Rational) -> int:
    return int(max(abs(int(x.p)).bit_length(), int(x.q).bit_length()) * math.log10(2)) + 1


def _brief(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _short(x: sp.Expr) -> str:
    s = sp.sstr(x)
    return s if len(s) < 30 else s[:12] + "..." + s[-6:]


def _as_number(value) -> sp.Expr:
    """A Python number as the exact sympy number the text route would make of its literal."""
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, bool):
        raise TypeError("a number is expected")
    if isinstance(value, int):
        return sp.Integer(value)
    if isinstance(value, float):
        return sp.Rational(repr(value))     # 0.8 -> 4/5, as the literal 0.8 in a spec
    raise TypeError(f"a number is expected, not {type(value).__name__}")


def _as_expr(value) -> sp.Expr:
    """A sympy expression or a Python number; strings are refused, never sympified.

    (sympify of a string uses eval: the API must not turn text into code.)
    """
    if isinstance(value, sp.Basic):
        if not isinstance(value, sp.Expr):
            raise TypeError(f"a sympy expression is expected, not {type(value).__name__}")
        return value
    return _as_number(value)


def build_model(spec: ast.SpecAST, diags: Diagnostics) -> SOCS | None:
    """Stage ``model``: the SOCS of a syntax tree, or None after reporting errors."""
    return _Builder(spec, diags).build()


# --------------------------------------------------------------------------
# The Python API route
# --------------------------------------------------------------------------
class SOCSBuilder:
    """Build a :class:`SOCS` from sympy expressions, with the checks of the text route.

    >>> b = SOCSBuilder("wagon_isolated", "wagon with internal friction")
    >>> x = b.coordinate("x", "M"); T = b.coordinate("T", "T", domain=(">", 0))
    >>> m = b.parameter("m", 1, domain=(">", 0))
    >>> b.lagrangian(m * b.der(x) ** 2 / 2)            # doctest: +SKIP

    ``der(q, k)`` and ``delta(q)`` give the jet and variation symbols that the
    text route uses, so both routes give equal models.
    """

    def __init__(self, name: str, description: str | None = None):
        self.name = name
        self.description = description
        self._coordinates: list[Coordinate] = []
        self._parameters: list[Parameter] = []
        self._definitions: list[Definition] = []
        self._lagrangian: sp.Expr | None = None
        self._kinematic: list[Equation] = []
        self._variational: list[Equation] = []
        self._initial: list[InitialValue] = []
        self._outputs: list[Output] = []
        self._diags = Diagnostics()
        if not _C_IDENT.match(name):
            self._diags.error(f"system name '{name}' must be an ASCII identifier")

    def _jet(self) -> JetSpace:
        return jet_space(self._coordinates)

    def _names(self) -> set[str]:
        return {c.name for c in self._coordinates} | {p.name for p in self._parameters} | \
            {d.name for d in self._definitions} | {o.name for o in self._outputs}

    def _declare(self, name: str, what: str) -> None:
        if check_name(name, what, None, self._diags) and name in self._names():
            self._diags.error(f"'{name}' is declared twice")

    def coordinate(self, name: str, group: str = "M", domain: tuple[str, object] | None = None,
                   description: str | None = None) -> sp.Symbol:
        if group not in GROUPS:
            self._diags.error(f"coordinate group must be M or T, not {group!r}")
        self._declare(name, "coordinate")
        dom = Domain(domain[0], _as_number(domain[1])) if domain else None
        self._coordinates.append(Coordinate(name, group, dom, description))
        return self._jet().symbol(name)

    def parameter(self, name: str, default, domain: tuple[str, object] | None = None,
                  description: str | None = None) -> sp.Symbol:
        self._declare(name, "parameter")
        dom = Domain(domain[0], _as_number(domain[1])) if domain else None
        value = _as_number(default)
        if dom is not None and not dom.contains(float(value)):
            self._diags.error(f"default {value} of '{name}' is outside its domain {dom.text(name)}")
        self._parameters.append(Parameter(name, value, dom, description))
        return parameter_symbol(name, dom)

    def der(self, q: sp.Symbol, order: int = 1) -> sp.Symbol:
        name, k = self._jet().split(q) or (None, None)
        if name is None:
            raise ValueError(f"{q} is not a coordinate")
        return self._jet().symbol(name, k + order)

    def delta(self, q: sp.Symbol) -> sp.Symbol:
        name, k = self._jet().split(q) or (None, None)
        if name is None or k != 0:
            raise ValueError(f"{q} is not a coordinate")
        return self._jet().variation(name)

    def definition(self, name: str, expr: sp.Expr, description: str | None = None) -> sp.Expr:
        self._declare(name, "definition")
        expr = _as_expr(expr)
        self._definitions.append(Definition(name, expr, description))
        return expr

    def lagrangian(self, expr: sp.Expr) -> None:
        expr = _as_expr(expr)
        if self._jet().max_order(expr) > 1:
            self._diags.error("the Lagrangian depends on an acceleration; L may depend on q and q' only")
        if _has_variation(expr, self._jet()):
            self._diags.error("variation in the Lagrangian")
        self._lagrangian = expr

    def _equation(self, kind: str, lhs, rhs, label: str | None) -> Equation:
        if isinstance(lhs, sp.Equality):
            lhs, rhs = lhs.lhs, lhs.rhs
        lhs, rhs = _as_expr(lhs), _as_expr(0 if rhs is None else rhs)
        bucket = self._kinematic if kind == "kinematic" else self._variational
        prefix = "C_K" if kind == "kinematic" else "C_V"
        eq = Equation(label or f"{prefix}[{len(bucket) + 1}]", lhs, rhs, kind)
        jet = self._jet()
        if kind == "kinematic":
            if _has_variation(eq.residual, jet):
                self._diags.error(f"variation in kinematic constraint {eq.label}")
            if jet.max_order(eq.residual) > MAX_DERIVATIVE_ORDER:
                self._diags.error(f"kinematic constraint {eq.label}: a SOCS involves at most "
                                  "second derivatives")
            if not jet.orders(eq.residual):
                self._diags.error(f"kinematic constraint {eq.label}: constraint with no coordinate in it")
        else:
            if jet.max_order(eq.residual) > 1:
                self._diags.error(f"acceleration in variational constraint {eq.label}")
            _, problem = variation_coefficients(eq.residual, jet)
            if problem:
                self._diags.error(f"variational constraint {eq.label} {problem}")
        bucket.append(eq)
        return eq

    def kinematic(self, lhs, rhs=None, label: str | None = None) -> Equation:
        return self._equation("kinematic", lhs, rhs, label)

    def variational(self, lhs, rhs=None, label: str | None = None) -> Equation:
        return self._equation("variational", lhs, rhs, label)

    def initial(self, key: str, value) -> None:
        name = key.rstrip("'")
        order = len(key) - len(name)
        if name not in self._jet().names or order > 1:
            self._diags.error(f"initial value of '{key}', which is not a coordinate or velocity")
        self._initial.append(InitialValue(name, order, _as_number(value)))

    def output(self, name: str, expr: sp.Expr, description: str | None = None) -> None:
        self._declare(name, "output")
        self._outputs.append(Output(name, _as_expr(expr), description))

    def build(self) -> SOCS:
        if self._lagrangian is None:
            self._diags.error("no Lagrangian: call lagrangian(...)")
        if not self._coordinates:
            self._diags.error("no coordinates")
        self._diags.raise_if_errors()
        return SOCS(self.name, self.description, tuple(self._coordinates), tuple(self._parameters),
                    tuple(self._definitions), self._lagrangian, tuple(self._kinematic),
                    tuple(self._variational), tuple(self._initial), tuple(self._outputs))
