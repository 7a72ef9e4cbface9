"""Targeted symbolic algebra shared by the stages (no blanket simplify()).

Everything here works under the sympy assumptions that the declared domains
put on the symbols (T > 0 makes T positive), which is how "nonzero on the
domain" is decided.
"""

from __future__ import annotations

import sympy as sp

from .jet import expand_terms

MAX_FACTOR_OPS = 400     # factor() only below this size; factor_terms() above
MAX_SOLVE_OPS = 2000


def factors(expr: sp.Expr) -> list[tuple[sp.Expr, int]]:
    """Irreducible factors (with multiplicity) of a nonconstant expression; [] for numbers."""
    expr = sp.S(expr)
    if expr.is_number:
        return []
    try:
        return list(sp.factor_list(expr)[1])
    except sp.PolynomialError:
        return [(f, 1) for f in sp.Mul.make_args(sp.factor_terms(expr)) if not f.is_number]


def can_vanish(factor: sp.Expr) -> bool:
    """False when the domain assumptions prove the factor nonzero."""
    if factor.is_number:
        return factor == 0
    return factor.is_nonzero is not True


def cancel_nonvanishing(expr: sp.Expr) -> tuple[sp.Expr, tuple[sp.Expr, ...]]:
    """Numerator of expr with the factors that are nonzero on the domain removed."""
    num, _den = sp.fraction(sp.together(expr))   # the denominator is nonzero where expr is defined
    num = expand_terms(num)
    if num == 0:
        return num, ()
    if sp.count_ops(num) <= MAX_FACTOR_OPS:
        coeff, parts = sp.factor_list(num)
    else:
        c, rest = sp.factor_terms(num).as_coeff_Mul()
        coeff, parts = c, [(f, 1) for f in sp.Mul.make_args(rest)]
    kept, removed = [], []
    for f, mult in parts:
        if can_vanish(f):
            kept.append(f ** mult)
        else:
            removed.append(f ** mult)
    if coeff != 1 and coeff != -1:
        removed.append(abs(coeff))
    body = expand_terms(sp.Mul(*kept))
    if body.could_extract_minus_sign():      # a readable sign, as the paper writes it
        body = expand_terms(-body)
    return body, tuple(removed)


def tidy(expr: sp.Expr) -> sp.Expr:
    """cancel() a rational expression; keep logs as written (cancel would expand them)."""
    if expr.has(sp.log):
        return sp.together(expr)
    return sp.cancel(expr)


def solve_linear(residual: sp.Expr, sym: sp.Symbol) -> sp.Expr | None:
    """sym from a residual linear in sym with a coefficient nonzero on the domain."""
    a = sp.diff(residual, sym)
    if a == 0 or sym in a.free_symbols:
        return None
    a = sp.cancel(a)
    if sym in a.free_symbols:
        return None
    num = sp.fraction(sp.together(a))[0]
    if any(can_vanish(f) for f, _ in factors(num)) or (num.is_number and num == 0):
        return None
    rest = expand_terms(residual.subs(sym, 0))
    sol = tidy(-rest / a)
    if sp.count_ops(sol) > MAX_SOLVE_OPS:
        return None
    return sol
