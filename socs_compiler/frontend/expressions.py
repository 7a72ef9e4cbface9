"""Syntax-tree expressions -> sympy, node by node (never through sympify).

Part of the model stage.  :class:`ExpressionBuilder` gives names their meaning
from a :class:`Scope` (the declarations so far), checks the rules of
docs/spec-language.md on the way (derivative orders per context, variations
only in C_V, bounds on exact numbers and exponents) and reports every mistake
with its location; delta(f(q)) is the linearisation of paper Sec. 3.4.4.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import mpmath
import sympy as sp

from ..diagnostics import Diagnostics, Location, did_you_mean
from ..symbolic.jet import TIME, JetSpace, derivative_name
from .rules import (CONSTANTS, CONTEXT_LIMIT, CONTEXT_WHAT, FUNCTIONS, MAX_DERIVATIVE_ORDER,
                    MAX_EXPANDED_DEGREE, MAX_EXPANDED_TERMS, MAX_FUNCTION_NESTING, MAX_NUMBER_DIGITS, MAX_SYMBOLIC_EXPONENT, Abort, brief, SPECIAL_FUNCTIONS,
                    FAMILY_FUNCTIONS)
from .socs import Coordinate, Definition, Parameter, has_variation, multiplier_symbol
from .syntax import ast
from .syntax.confusables import name_hint
from .syntax.lexer import MAX_LITERAL_DIGITS, MAX_LITERAL_EXPONENT


@dataclass
class Scope:
    """The names an expression may use: the declarations so far, in their order.

    The model stage adds to it section by section; the expressions record in
    ``used`` the names they use (for the warnings on unused declarations).
    """

    broken: frozenset[str] = frozenset()   # declarations the parser could not read (reported)
    coordinates: list[Coordinate] = field(default_factory=list)
    parameters: list[Parameter] = field(default_factory=list)
    definitions: dict[str, Definition] = field(default_factory=dict)
    declared: dict[str, Location | None] = field(default_factory=dict)
    used: set[str] = field(default_factory=set)
    # names whose declaration had an error (already reported): their uses
    # are not reported again as unknown
    failed: set[str] = field(default_factory=set)
    jet: JetSpace | None = None            # once the coordinates are declared
    # every name the spec declares (section kind, location): a use before its
    # declaration is "declared later", not "unknown"
    ahead: dict[str, tuple[str, Location]] = field(default_factory=dict)
    variational_labels: tuple[str, ...] = ()   # once the C_V rows are labelled


class ExpressionBuilder:
    """The sympy value of a syntax-tree expression in a context ('lagrangian',
    'kinematic', 'constant', ...: ``CONTEXT_LIMIT``); a located error and
    :class:`Abort` on any mistake."""

    def __init__(self, scope: Scope, diags: Diagnostics):
        self.scope = scope
        self.diags = diags
        self.defaults = False       # parameters stand for their defaults (see value())
        self._depths: dict = {}     # memo of _function_depth over the expressions built

    def value(self, node: ast.Expr) -> sp.Expr:
        """A parameter's default or an initial value: a constant expression in which
        the parameters declared so far stand for their defaults, so that a division
        by zero (1/(m - 1) at m = 1) is found at its '/' and every exact number is
        bounded as it is built (not after a substitution)."""
        self.defaults = True
        try:
            return self.expr(node, "constant")
        finally:
            self.defaults = False

    def expr(self, node: ast.Expr, context: str) -> sp.Expr:
        out = self._expr(node, context)
        if out.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            self.diags.error("expression is undefined (division by zero or log of zero?)",
                             node.location)
            raise Abort()
        return out

    def _expr(self, node: ast.Expr, ctx: str) -> sp.Expr:
        if isinstance(node, ast.Number):
            value = _literal_value(node.text)
            if value is None:          # the lexer has reported it; this repeats it if not
                self.diags.error(f"numeric literal out of range (at most {MAX_LITERAL_DIGITS} "
                                 f"digits and exponent e{MAX_LITERAL_EXPONENT})", node.location)
                raise Abort()
            return value
        if isinstance(node, ast.Name):
            return self._name(node, ctx)
        if isinstance(node, ast.Neg):
            return -self._expr(node.operand, ctx)
        if isinstance(node, ast.BinOp):
            if node.op in ("+", "-"):
                return self._sum(node, ctx)
            if node.op in ("*", "/"):
                return self._product(node, ctx)
            left, right = self._each((node.left, node.right), ctx)
            return self._binop(node, left, right)
        if isinstance(node, ast.Call):
            return self._call(node, ctx)
        if isinstance(node, ast.Derivative):
            return self._derivative(node, ctx)
        if isinstance(node, ast.Variation):
            return self._variation(node, ctx)
        self.diags.error("unsupported expression", node.location)
        raise Abort()

    def _each(self, nodes, ctx: str) -> list[sp.Expr]:
        """The values of several operands; all are checked even if one has an error,
        so that every mistake of an expression is reported in one run."""
        out, failed = [], False
        for n in nodes:
            try:
                out.append(self._expr(n, ctx))
            except Abort:
                failed = True
        if failed:
            raise Abort()
        return out

    def _name(self, node: ast.Name, ctx: str) -> sp.Expr:
        n = node.id
        if n in CONSTANTS:
            return CONSTANTS[n]
        if n in FUNCTIONS:
            self.diags.error(f"'{n}' is a function; call it as {n}(...)", node.location)
            raise Abort()
        if n == "t":
            if ctx == "constant":
                self.diags.error("time t cannot appear in a constant expression", node.location)
                raise Abort()
            return TIME
        if self.scope.jet is not None and n in self.scope.jet:
            if ctx == "constant":
                self.diags.error(f"coordinate '{n}' cannot appear in a constant expression "
                                 "(defaults and domain bounds are numbers and parameters)",
                                 node.location)
                raise Abort()
            self.scope.used.add(n)
            return self.scope.jet.symbol(n)
        for p in self.scope.parameters:
            if p.name == n:
                self.scope.used.add(n)
                return p.default if self.defaults else p.symbol
        if n in self.scope.definitions:
            if ctx == "constant":
                self.diags.error(f"definition '{n}' cannot appear in a constant expression",
                                 node.location)
                raise Abort()
            d = self.scope.definitions[n]
            self.scope.used.add(n)
            self._check_order(d.expr, ctx, node.location, via=n)
            return d.expr
        known = [c.name for c in self.scope.coordinates] + [p.name for p in self.scope.parameters] + \
            list(self.scope.definitions) + ["t", "pi"]
        if n in self.scope.broken or n in self.scope.failed:
            raise Abort()                # its declaration already has an error
        if n == "L":
            self.diags.error("'L' names the Lagrangian and cannot be used in expressions",
                             node.location)
        elif n in self.scope.declared:
            self.diags.error(f"'{n}' is not available here (it is declared later or in another "
                             "section)", node.location, notes=[("declared here", self.scope.declared[n])])
        elif n in self.scope.ahead:
            kind, where = self.scope.ahead[n]
            if ctx == "constant" and kind == "parameters":
                why = "a default may use only the parameters declared before it"
            else:
                why = "a name can be used only after its declaration"
            self.diags.error(f"'{n}' is declared later, at line {where.line}: {why}",
                             node.location, notes=[(f"'{n}' is declared here", where)])
        else:
            hint = name_hint(n, known) or did_you_mean(n, known)
            self.diags.error(f"unknown name '{n}'{hint}", node.location)
        raise Abort()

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
        self._too_big(out, node.location)
        return out

    def _product(self, node: ast.BinOp, ctx: str) -> sp.Expr:
        """a*b/c*...: the left spine of products and quotients walked in a loop, not
        by recursion (a product of a thousand factors is a tree a thousand deep); the
        same operations, in the same order, as the recursion would do."""
        spine: list[ast.BinOp] = []
        cur: ast.Expr = node
        while isinstance(cur, ast.BinOp) and cur.op in ("*", "/"):
            spine.append(cur)
            cur = cur.left
        spine.reverse()
        values = self._each([cur] + [n.right for n in spine], ctx)
        out = values[0]
        for op_node, right in zip(spine, values[1:]):
            out = self._binop(op_node, out, right)
        return out

    def _too_big(self, out: sp.Expr, loc: Location) -> None:
        """A located error if an exact number in out (its value, a coefficient, a
        term's coefficient) has more than MAX_NUMBER_DIGITS digits."""
        if _largest_digits(out) > MAX_NUMBER_DIGITS:
            self.diags.error(f"number too large (more than {MAX_NUMBER_DIGITS} digits, the "
                             "limit of exact numbers)", loc)
            raise Abort()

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
                raise Abort()
            out = left / right
        else:
            out = self._power(node, left, right)
        self._too_big(out, node.location)
        return out

    def _power(self, node: ast.BinOp, base: sp.Expr, exp: sp.Expr) -> sp.Expr:
        if exp.is_Rational and not exp.is_Integer and exp.p == 0:
            return sp.S.One
        if base.is_Number and exp.is_Number:
            if exp.is_Rational and base.is_Rational and abs(base) not in (0, 1):
                # digits of base^exp ~ |exp| * log10|base|: refuse before computing it
                est = _magnitude(exp) * max(math.log10(abs(int(base.p))), math.log10(int(base.q)))
                if est > MAX_NUMBER_DIGITS:
                    self.diags.error(f"number too large: {_short(base)}^{_short(exp)} has "
                                     f"{_about(est)} digits (at most {MAX_NUMBER_DIGITS})",
                                     node.location)
                    raise Abort()
            if base == 0 and exp.is_negative:
                self.diags.error("division by zero (0 to a negative power)", node.location)
                raise Abort()
            return sp.Pow(base, exp)
        if exp.is_Rational and (abs(exp.p) > MAX_SYMBOLIC_EXPONENT or exp.q > MAX_SYMBOLIC_EXPONENT):
            self.diags.error(f"exponent too large ({_short(exp)}; at most {MAX_SYMBOLIC_EXPONENT})",
                             node.location)
            raise Abort()
        if exp.is_Integer and abs(exp) > 1:
            self._check_expansion(node, base, int(abs(exp)))
        if exp.is_Rational and base.is_number:
            # a constant base that is not a plain number (sqrt(10^999)): sympy may
            # compute the power exactly, (sqrt(10^999))^1000 = 10^499500
            est = _magnitude(exp) * _log10_size(base)
            if est > MAX_NUMBER_DIGITS:
                self.diags.error(f"number too large: this power has {_about(est)} digits "
                                 f"(at most {MAX_NUMBER_DIGITS})", node.location)
                raise Abort()
        return sp.Pow(base, exp)

    def _check_expansion(self, node, base: sp.Expr, n: int) -> None:
        """A power of a sum is expanded by later stages (euler_lagrange, expand_terms):
        refuse one whose expansion has too many terms or too large coefficients,
        ((k + 1/3/2e308))^400 would otherwise build 400 coefficients of 10^5 digits."""
        if base.is_Pow and base.exp.is_Integer:
            base, n = base.base, n * int(abs(base.exp))
        if base.is_Mul:                 # ((a + 1)/a)^600 = (a + 1)^600/a^600 when expanded
            for factor in base.args:
                if factor.is_Add or (factor.is_Pow and factor.exp.is_Integer):
                    self._check_expansion(node, factor, n)
            return
        if not base.is_Add or base.is_number:
            return
        degree = n * _degree(base)
        if degree > MAX_EXPANDED_DEGREE:
            self.diags.error(f"power too large: expanding this power of a sum to the {n} gives a "
                             f"polynomial of degree {degree} (at most {MAX_EXPANDED_DEGREE}), "
                             "too large for the derivatives and eliminations of the later "
                             "stages", node.location)
            raise Abort()
        m = len(base.args)
        terms = math.comb(n + m - 1, m - 1)
        coefficients = [t.as_coeff_Mul()[0] for t in base.args]
        digits = n * max(_digits(c) if c.is_Rational else 17 for c in coefficients) \
            + n * math.log10(m)
        if terms > MAX_EXPANDED_TERMS or digits > MAX_NUMBER_DIGITS:
            what = (f"{_about(terms)} terms (at most {MAX_EXPANDED_TERMS})"
                    if terms > MAX_EXPANDED_TERMS else
                    f"coefficients of {_about(digits)} digits (at most {MAX_NUMBER_DIGITS})")
            self.diags.error(f"power too large: expanding this power of a sum of {m} terms "
                             f"to the {n} gives {what}", node.location)
            raise Abort()

    def _multiplier(self, node: ast.Call, ctx: str) -> sp.Expr:
        """multiplier(label): the Lagrange multiplier of the C_V row ``label``."""
        if ctx != "output":
            self.diags.error("multiplier(...) is the Lagrange multiplier of a variational "
                             "constraint: it can only appear in an output", node.location)
            raise Abort()
        labels = self.scope.variational_labels
        if len(node.args) != 1 or not isinstance(node.args[0], ast.Name):
            self.diags.error("multiplier() takes the label of a variational constraint, "
                             "e.g. multiplier(rod_var)", node.location)
            raise Abort()
        label = node.args[0].id
        if label not in labels:
            known = ", ".join(labels) if labels else "none"
            self.diags.error(f"multiplier({label}): '{label}' is not the label of a "
                             f"variational constraint{did_you_mean(label, list(labels))} "
                             f"(labels: {known})", node.args[0].location)
            raise Abort()
        return multiplier_symbol(label)

    def _call(self, node: ast.Call, ctx: str) -> sp.Expr:
        if node.func in SPECIAL_FUNCTIONS:
            return self._multiplier(node, ctx)
        if node.func not in FUNCTIONS:
            for_names = [c.name for c in self.scope.coordinates] + [p.name for p in self.scope.parameters]
            if node.func in for_names or node.func in self.scope.definitions:
                self.diags.error(f"'{node.func}' is not a function; write '{node.func}*(...)' "
                                 "for a product", node.location)
            else:
                known = list(FUNCTIONS) + ["der", "delta", *FAMILY_FUNCTIONS]
                hint = name_hint(node.func, known) or did_you_mean(node.func, known)
                self.diags.error(f"unknown function '{node.func}'{hint}", node.location)
            raise Abort()
        fn, arities = FUNCTIONS[node.func]
        if len(node.args) not in arities:
            self.diags.error(f"{node.func}() takes {' or '.join(map(str, arities))} argument"
                             f"{'s' if arities != (1,) else ''}, given {len(node.args)}",
                             node.location)
            raise Abort()
        args = self._each(node.args, ctx)
        if node.func == "exp" and args[0].is_number:
            # exp(k*log(b)) is b^k, computed exactly: bound it before it is
            est = _log10_size(args[0], exponent=True)
            if est > MAX_NUMBER_DIGITS:
                self.diags.error(f"number too large: exp() of this argument has "
                                 f"{_about(est)} digits (at most {MAX_NUMBER_DIGITS})", node.location)
                raise Abort()
        try:
            out = fn(*args)
        except Exception as exc:          # sympy fails on some hostile constant arguments
            self.diags.error(f"cannot evaluate {node.func}() at this argument ({brief(exc)})",
                             node.location)
            raise Abort() from None
        depth = _function_depth(out, self._depths)
        if depth > MAX_FUNCTION_NESTING and _has_velocity(out):
            self.diags.error(f"functions of velocities nested too deeply: {depth} calls in one "
                             f"another (definitions included; at most {MAX_FUNCTION_NESTING}); "
                             "every level multiplies the size of the Euler-Lagrange "
                             "expressions", node.location)
            raise Abort()
        if out.has(sp.zoo, sp.nan, sp.I) and not any(a.has(sp.I) for a in args):
            self.diags.error(f"{node.func}() is undefined or complex at this argument",
                             node.location)
            raise Abort()
        self._too_big(out, node.location)
        return out

    def _derivative(self, node: ast.Derivative, ctx: str) -> sp.Expr:
        if ctx == "constant":
            self.diags.error("a derivative cannot appear in a constant expression", node.location)
            raise Abort()
        operand = node.operand
        if isinstance(operand, ast.Name):
            n = operand.id
            if any(p.name == n for p in self.scope.parameters):
                self.diags.error(f"derivative of parameter '{n}': parameters are constant "
                                 "(declare it as a coordinate if it varies)", node.location)
                raise Abort()
            if self.scope.jet is not None and n in self.scope.jet:
                self._check_derivative_order(node.order, ctx, node.location, n)
                self.scope.used.add(n)
                return self.scope.jet.symbol(n, node.order)
        inner = self._expr(operand, ctx)
        if has_variation(inner, self.scope.jet):
            self.diags.error("a variation cannot be differentiated", node.location)
            raise Abort()
        if not inner.free_symbols & (set(self.jet_symbols()) | {TIME}):
            self.diags.error("derivative of a constant expression (it is zero)", node.location)
            raise Abort()
        out = self.scope.jet.total_derivative(inner, node.order)
        self._check_order(out, ctx, node.location)
        return out

    def jet_symbols(self):
        if self.scope.jet is None:
            return []
        return [self.scope.jet.symbol(n, k) for n in self.scope.jet.names for k in range(5)]

    def _check_derivative_order(self, order: int, ctx: str, loc: Location, name: str) -> None:
        if order > MAX_DERIVATIVE_ORDER:
            self.diags.error(f"derivative of order {order} ({derivative_name(name, order)}): "
                             "a SOCS involves at most second derivatives", loc)
            raise Abort()
        limit = CONTEXT_LIMIT.get(ctx, 2)
        if order > limit:
            self._order_error(ctx, derivative_name(name, order), loc)

    def _check_order(self, expr: sp.Expr, ctx: str, loc: Location, via: str | None = None) -> None:
        orders = self.scope.jet.orders(expr) if self.scope.jet else {}
        if not orders:
            return
        name, order = max(orders.items(), key=lambda kv: (kv[1], kv[0]))
        if order > MAX_DERIVATIVE_ORDER:
            self.diags.error(f"this derivative contains {derivative_name(name, order)}, a derivative "
                             f"of order {order}: a SOCS involves at most second derivatives", loc)
            raise Abort()
        if order > CONTEXT_LIMIT.get(ctx, 2):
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
            msg = f"{shown} is not allowed in {CONTEXT_WHAT.get(ctx, ctx)}{through}"
        self.diags.error(msg, loc)
        raise Abort()

    def _variation(self, node: ast.Variation, ctx: str) -> sp.Expr:
        if ctx != "variational":
            where = CONTEXT_WHAT.get(ctx, ctx)
            extra = " (variations belong to the variational constraints C_V)"
            if ctx == "delta":
                self.diags.error("nested variation", node.location)
            else:
                self.diags.error(f"variation in {where}{extra}", node.location)
            raise Abort()
        operand = node.operand
        if isinstance(operand, ast.Name):
            n = operand.id
            if self.scope.jet is not None and n in self.scope.jet:
                self.scope.used.add(n)
                return self.scope.jet.variation(n)
            if any(p.name == n for p in self.scope.parameters):
                self.diags.error(f"variation of parameter '{n}': parameters are not varied",
                                 node.location)
                raise Abort()
        inner = self._expr(operand, "delta")
        q = self.scope.jet.coordinates() if self.scope.jet else ()
        if not inner.free_symbols & set(q):
            self.diags.error("variation of an expression without coordinates (it is zero)",
                             node.location)
            raise Abort()
        # delta(f(q)) is the linearisation sum_j df/dq_j dq_j (paper Sec. 3.4.4)
        return sum((sp.diff(inner, self.scope.jet.symbol(n)) * self.scope.jet.variation(n)
                    for n in self.scope.jet.names), sp.S.Zero)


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


def _largest_digits(e: sp.Expr) -> int:
    """The digits of the largest exact number at the top of e: e itself, its
    arguments, their coefficients (a sum's terms).  Deeper numbers were checked
    when the operations below were built."""
    if e.is_Rational:
        return _digits(e)
    best = 0
    for a in e.args:
        if a.is_Mul or a.is_Pow:
            a = a.args[0]
        if a.is_Rational:
            best = max(best, _digits(a))
    return best


def _magnitude(x: sp.Rational) -> float:
    """|x| as a float, inf past the range of a double."""
    try:
        return abs(float(x))
    except OverflowError:
        return math.inf


def _log10_size(x: sp.Expr, exponent: bool = False) -> float:
    """|log10 |x||, or with exponent=True |Re x|/ln 10 (the digits of exp(x)): how
    many digits a power of the constant x may take; 0 if it cannot be told."""
    try:
        v = sp.N(sp.Abs(sp.re(x)) if exponent else sp.Abs(x), 15)
        if not v.is_Float:
            return 0.0
        m = mpmath.mpf(v._mpf_)            # no overflow: mpmath exponents are unbounded
        if exponent:
            return float(m / mpmath.log(10))
        return abs(float(mpmath.log10(m))) if m != 0 else 0.0
    except (TypeError, ValueError, ArithmeticError, RecursionError, AttributeError):
        return 0.0


def _about(est: float) -> str:
    return f"about {est:.3g}" if math.isfinite(est) else "too many"


def _short(x: sp.Expr) -> str:
    s = sp.sstr(x)
    return s if len(s) < 30 else s[:12] + "..." + s[-6:]


def _degree(expr: sp.Expr) -> int:
    """The total degree of expr as a polynomial in its symbols, counting a function or a
    non-integer power as one symbol (a bound on what expand() makes of a power of it)."""
    if expr.is_Symbol:
        return 1
    if expr.is_number:
        return 0
    if expr.is_Add:
        return max(_degree(a) for a in expr.args)
    if expr.is_Mul:
        return sum(_degree(a) for a in expr.args)
    if expr.is_Pow and expr.exp.is_Integer and expr.exp > 0:
        return int(expr.exp) * _degree(expr.base)
    return 1


def _function_depth(expr: sp.Basic, memo: dict) -> int:
    """How many function calls are nested in one another in expr (sin(cos(x)): 2)."""
    got = memo.get(expr)
    if got is None:
        inner = max((_function_depth(a, memo) for a in expr.args), default=0)
        got = inner + 1 if isinstance(expr, sp.Function) else inner
        memo[expr] = got
    return got


def _has_velocity(expr: sp.Expr) -> bool:
    """Whether expr reads a derivative of a coordinate (x', x''): what d/dt of dL/dx'
    differentiates once more, through every level of a composition."""
    return any("'" in s.name or "^(" in s.name for s in expr.free_symbols)
