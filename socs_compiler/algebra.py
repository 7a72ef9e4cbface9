"""Targeted symbolic algebra shared by the stages (no blanket simplify()).

Everything here works under the sympy assumptions that the declared domains
put on the symbols (T > 0 makes T positive), which is how "nonzero on the
domain" is decided.
"""

from __future__ import annotations

from collections import defaultdict
from functools import reduce
from math import gcd

import sympy as sp
from sympy.polys import polyoptions
from sympy.polys.densebasic import (dmp_convert, dmp_exclude, dmp_from_dict, dmp_include,
                                    dmp_to_dict)
from sympy.polys.densetools import dmp_clear_denoms, dmp_ground_primitive
from sympy.polys.factortools import dmp_zz_factor
from sympy.polys.densebasic import dmp_ground_LC, dmp_terms_gcd
from sympy.polys.densearith import dmp_neg
from sympy.polys.factortools import _sort_factors
from sympy.polys.polyclasses import DMP_Python
from sympy.polys.polyerrors import PolificationFailed
from sympy.polys.polytools import _poly_from_expr, _sorted_factors

from .jet import expand_terms

MAX_FACTOR_OPS = 400     # factor() only below this size; factor_terms() above
MAX_SOLVE_OPS = 2000


# --------------------------------------------------------------------------
# factor_list: sympy's, with a cheap irreducibility test first
# --------------------------------------------------------------------------
# sympy's multivariate factorisation (content, square-free part, Wang's
# algorithm) costs 10-100 ms on the equations of a single cell, and most of
# those polynomials are irreducible for a simple reason: after the monomial and
# the integer content are removed, some variable occurs to the first power only
# and with a single term as its coefficient.  Such a polynomial a*v + b cannot
# factor (a factor free of v would divide the monomial a, hence every term).
# The functions below are sympy 1.14's factor_list pipeline
# (_generic_factor_list, _symbolic_factor_list, Poly.factor_list,
# dmp_factor_list) with only the call of dmp_zz_factor guarded by that test,
# so the result is sympy's, factor for factor (tests/test_chain.py compares them).

def _linear_with_monomial_coefficient(f, u) -> bool:
    """f in Z[X] primitive, without monomial content, with a variable of degree 1
    whose coefficient is a single term: then f is irreducible."""
    terms = dmp_to_dict(f, u)
    if len(terms) < 2:
        return False
    monoms = list(terms)
    if any(min(m[i] for m in monoms) for i in range(u + 1)):
        return False                                 # a monomial content is left
    if reduce(gcd, (int(c) for c in terms.values())) != 1:
        return False
    for i in range(u + 1):
        top = 0
        count = 0
        for m in monoms:
            e = m[i]
            if e > top:
                top = e
                count = 0
                if top > 1:
                    break
            if e == 1:
                count += 1
        if top == 1 and count == 1:
            return True
    return False


def _zz_factor(f, u, K):
    if u and _linear_with_monomial_coefficient(f, u):
        cont, g = dmp_ground_primitive(f, u, K)
        if dmp_ground_LC(g, u, K) < 0:
            cont, g = -cont, dmp_neg(g, u, K)
        return cont, [(g, 1)]
    return dmp_zz_factor(f, u, K)


def _dmp_factor_list(f, u, K0):
    """dmp_factor_list for multivariate polynomials over ZZ or QQ."""
    J, f = dmp_terms_gcd(f, u, K0)
    cont, f = dmp_ground_primitive(f, u, K0)
    if K0.is_Field:
        K = K0.get_ring()
        denom, f = dmp_clear_denoms(f, u, K0, K)
        f = dmp_convert(f, u, K0, K)
    else:
        K = K0
    levels, f, v = dmp_exclude(f, u, K)
    coeff, factors = _zz_factor(f, v, K)
    for i, (g, k) in enumerate(factors):
        factors[i] = (dmp_include(g, levels, v, K), k)
    if K0.is_Field:
        for i, (g, k) in enumerate(factors):
            factors[i] = (dmp_convert(g, u, K, K0), k)
        coeff = K0.convert(coeff, K)
        coeff = K0.quo(coeff, denom)
    for i, j in enumerate(reversed(J)):
        if not j:
            continue
        term = {(0,) * (u - i) + (1,) + (0,) * i: K0.one}
        factors.insert(0, (dmp_from_dict(term, u, K0), j))
    return coeff * cont, _sort_factors(factors)


def _poly_factor_list(poly):
    rep = poly.rep
    if isinstance(rep, DMP_Python) and rep.lev > 0 and (rep.dom.is_ZZ or rep.dom.is_QQ):
        coeff, facs = _dmp_factor_list(rep._rep, rep.lev, rep.dom)
        return rep.dom.to_sympy(coeff), [(poly.per(rep.per(g)), k) for g, k in facs]
    return poly.factor_list()


def _symbolic_factor_list(expr, opt):
    coeff, factors = sp.S.One, []
    args = [i._eval_factor() if hasattr(i, '_eval_factor') else i for i in sp.Mul.make_args(expr)]
    for arg in args:
        if arg.is_Number or (isinstance(arg, sp.Expr) and sp.core.evalf.pure_complex(arg)):
            coeff *= arg
            continue
        elif arg.is_Pow and arg.base != sp.S.Exp1:
            base, exp = arg.args
            if base.is_Number and exp.is_Number:
                coeff *= arg
                continue
            if base.is_Number:
                factors.append((base, exp))
                continue
        else:
            base, exp = arg, sp.S.One
        try:
            poly, _ = _poly_from_expr(base, opt)
        except PolificationFailed as exc:
            factors.append((exc.expr, exp))
        else:
            _coeff, _factors = _poly_factor_list(poly)
            if _coeff is not sp.S.One:
                if exp.is_Integer:
                    coeff *= _coeff ** exp
                elif _coeff.is_positive:
                    factors.append((_coeff, exp))
                else:
                    _factors.append((_coeff, sp.S.One))
            if exp is sp.S.One:
                factors.extend(_factors)
            elif exp.is_integer:
                factors.extend([(f, k * exp) for f, k in _factors])
            else:
                other = []
                for f, k in _factors:
                    if f.as_expr().is_positive:
                        factors.append((f, k * exp))
                    else:
                        other.append((f, k))
                factors.append((sp.polys.polytools._factors_product(other), exp))
    rv: dict = defaultdict(int)
    for k, v in factors:
        rv[k] += v
    return coeff, list(rv.items())


def factor_list(expr: sp.Expr) -> tuple[sp.Expr, list[tuple[sp.Expr, int]]]:
    """``sp.factor_list(expr)``, the same result, faster on the usual irreducible polynomials."""
    opt = polyoptions.build_options((), {})
    if not isinstance(expr, sp.Basic):          # sympy input only: never text (no sympify)
        raise TypeError(f"factor_list expects a sympy expression, not {type(expr).__name__}")
    numer, denom = sp.together(expr).as_numer_denom()
    cp, fp = _symbolic_factor_list(numer, opt)
    cq, fq = _symbolic_factor_list(denom, opt)
    if fq:
        raise sp.PolynomialError("a polynomial expected, got %s" % expr)
    _opt = opt.clone({"expand": True})
    for i, (f, k) in enumerate(fp):
        if not f.is_Poly:
            f, _ = _poly_from_expr(f, _opt)
            fp[i] = (f, k)
    fp = _sorted_factors(fp, "factor")
    return cp / cq, [(f.as_expr(), k) for f, k in fp]


def factors(expr: sp.Expr) -> list[tuple[sp.Expr, int]]:
    """Irreducible factors (with multiplicity) of a nonconstant expression; [] for numbers."""
    expr = sp.S(expr)
    if expr.is_number:
        return []
    try:
        return list(factor_list(expr)[1])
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
        coeff, parts = factor_list(num)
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
