"""Targeted symbolic algebra shared by the stages (no blanket simplify()).

Everything here works under the sympy assumptions that the declared domains
put on the symbols (T > 0 makes T positive), which is how "nonzero on the
domain" is decided.
"""

from __future__ import annotations

import random

import sympy as sp

from .jet import expand_terms

MAX_FACTOR_OPS = 400     # factor() only below this size; factor_terms() above
MAX_SOLVE_OPS = 2000
CLEAR_GROWTH = 4         # cancel_nonvanishing keeps the denominators past this growth


# --------------------------------------------------------------------------
# factor_list: sympy's, with a cheap irreducibility test first
# --------------------------------------------------------------------------
# sympy's multivariate factorisation (content, square-free part, Wang's
# algorithm) costs 10-100 ms on the equations of a single cell, and most of
# those polynomials are irreducible for a simple reason: after the monomial and
# the integer content are removed, some variable occurs to the first power only
# and with a single term as its coefficient.  Such a polynomial a*v + b cannot
# factor (a factor free of v would divide the monomial a, hence every term).
# For those we build the answer sp.factor_list would give (content, monomial
# factors, the primitive part with a positive leading coefficient, in its
# order of factors); everything else goes to sp.factor_list itself
# (tests/test_chain.py compares the two).
def _has_linear_variable(terms: dict[tuple[int, ...], object], nvars: int) -> bool:
    """Some variable has degree 1 and occurs in exactly one term."""
    for i in range(nvars):
        exponents = [m[i] for m in terms]
        if max(exponents) == 1 and exponents.count(1) == 1:
            return True
    return False


def _factor_order(item) -> tuple:
    """The order sp.factor_list gives its factors: size of the dense representation,
    number of generators, multiplicity, then the representation itself (each
    factor a polynomial in its own generators)."""
    poly, mult = item
    rep = poly.rep.to_list()
    return (len(rep), len(poly.gens), mult, str(poly.domain), rep)


def _evidently_irreducible(expr: sp.Expr):
    """sp.factor_list(expr) when expr = c * monomial * q with q evidently irreducible."""
    if not expr.is_Add:
        return None
    try:
        poly = sp.Poly(expr)
    except sp.PolynomialError:
        return None
    gens = poly.gens
    if len(gens) < 2 or not (poly.domain.is_ZZ or poly.domain.is_QQ):
        return None
    monomial, rest = poly.terms_gcd()
    coeff = sp.S.One
    if rest.domain.is_QQ:
        den, rest = rest.clear_denoms(convert=True)
        coeff = coeff / den
    content, rest = rest.primitive()
    coeff = coeff * content
    if rest.LC() < 0:
        rest, coeff = -rest, -coeff
    terms = rest.as_dict()
    if len(terms) < 2 or not _has_linear_variable(terms, len(gens)):
        return None
    # each factor is ordered as a polynomial in its own generators, as sympy does;
    # sympy's sort is stable and its input follows the arguments of the product
    # (e.g. nu before exp(S_c/nu)), so ties keep that order
    found = [(sp.Poly(g), j) for g, j in zip(gens, monomial) if j]
    found.append((sp.Poly(rest.as_expr()), 1))
    position = {a: i for i, a in enumerate(sp.Mul(*[f.as_expr() ** k for f, k in found]).args)}
    found.sort(key=lambda item: (_factor_order(item), position.get(item[0].as_expr() ** item[1], -1)))
    return coeff, [(f.as_expr(), k) for f, k in found]


def factor_list(expr: sp.Expr) -> tuple[sp.Expr, list[tuple[sp.Expr, int]]]:
    """``sp.factor_list(expr)``, the same result, faster on the usual irreducible polynomials."""
    if not isinstance(expr, sp.Basic):          # sympy input only: never text (no sympify)
        raise TypeError(f"factor_list expects a sympy expression, not {type(expr).__name__}")
    try:
        got = _evidently_irreducible(expr)
    except sp.PolynomialError:                  # e.g. a generator 1/d: not a polynomial
        got = None
    if got is not None:
        return got
    try:
        return sp.factor_list(expr)
    except TypeError:
        # sympy sorts the factors by their exponents and cannot order symbolic ones
        # (V**(1/alpha): "cannot determine truth value of Relational: 1/alpha < 1");
        # the factors of factor_terms are a coarser factorisation, still exact
        coeff, rest = sp.factor_terms(expr).as_coeff_Mul()
        out = []
        for f in sp.Mul.make_args(rest):
            base, exp = f.as_base_exp()
            out.append((base, int(exp)) if exp.is_Integer and exp > 0 else (f, 1))
        return coeff, out


def diff_terms(expr: sp.Expr, sym: sp.Symbol) -> sp.Expr:
    """sp.diff(expr, sym), differentiating only the terms of a sum that contain sym.

    The derivative of a sum is the sum of the derivatives of its terms (that is
    how sympy differentiates an Add), so the result is the same expression; the
    terms free of sym cost nothing here.
    """
    if not expr.is_Add:
        return sp.diff(expr, sym)
    return sp.Add(*[t.diff(sym) for t in expr.args if sym in t.free_symbols])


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
    """Numerator of expr with the factors that are nonzero on the domain removed.

    Where clearing the denominators multiplies the terms out of all proportion (each
    term times every other denominator: asin, acosh, 1/(1 + x^2)... in one row grew
    25-fold and made code generation cost a minute), expr's own terms are kept
    instead: its denominators are nonzero wherever it is defined, which is why the
    numerator may stand for it, so either form is the same equation."""
    num, _den = sp.fraction(sp.together(expr))   # the denominator is nonzero where expr is defined
    num = expand_terms(num)
    if num == 0:
        return num, ()
    if _den != 1 and len(sp.Add.make_args(num)) > CLEAR_GROWTH * len(sp.Add.make_args(expr)) + 8:
        body = expand_terms(expr)
        return (expand_terms(-body) if body.could_extract_minus_sign() else body), ()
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
    a = diff_terms(residual, sym)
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


def is_identically_zero(expr: sp.Expr) -> bool:
    """expr = 0 identically (its numerator expands to zero, logs expanded); no False positive."""
    e = tidy(expr)
    if e == 0:
        return True
    e = sp.expand_log(sp.together(e), force=True)
    num = sp.fraction(sp.together(e))[0]
    return expand_terms(num) == 0 or sp.simplify(num) == 0


# --------------------------------------------------------------------------
# a numeric sign test: where it finds expr < 0, no proof of expr >= 0 exists
# --------------------------------------------------------------------------
SIGN_SAMPLES = 8
MAX_SAMPLED_POWER = 64     # larger exponents: no exact evaluation, the test says nothing


def _sample_value(s: sp.Symbol, rng: random.Random) -> sp.Rational | None:
    """A rational value that every assumption of s allows (None: none found)."""
    facts = s.assumptions0
    magnitude = sp.Rational(rng.randint(1, 99), rng.choice((1, 3, 10, 100)))    # 0.01 to 99
    sign = -1 if facts.get("negative") or facts.get("nonpositive") else \
        1 if facts.get("positive") or facts.get("nonnegative") else rng.choice((-1, 1))
    for v in (sign * magnitude, sp.Integer(sign * rng.randint(1, 9))):
        if all(getattr(v, "is_" + key, None) == value for key, value in facts.items()
               if key != "commutative"):
            return v
    return None


def negative_at_a_sample(expr: sp.Expr, samples: int = SIGN_SAMPLES, seed: int = 0) -> bool:
    """expr < 0 at one of a few seeded points that the symbols' assumptions allow.

    True means no proof of expr >= 0 from those assumptions exists, so the
    Second-Law prover skips its factorisations (eq. cond: on the three-piston
    chain every rewrite it tries fails, and factoring each costs seconds).  A
    rational expr is evaluated exactly; any other to 30 digits, and only a value
    well below its rounding error counts.  False proves nothing.
    """
    if any(p.exp.is_Number and abs(p.exp) > MAX_SAMPLED_POWER for p in expr.atoms(sp.Pow)):
        return False                        # x^1000000 at a rational x: a million digits
    symbols = sorted(expr.free_symbols, key=sp.default_sort_key)
    rng = random.Random(seed)
    for _ in range(samples):
        point = {}
        for s in symbols:
            v = _sample_value(s, rng)
            if v is None:
                return False
            point[s] = v
        try:
            value = expr.xreplace(point)
            if value.is_Rational:
                if value < 0:
                    return True
                continue
            if not value.is_number:
                continue
            scale = sum(abs(sp.N(t.xreplace(point), 30)) for t in sp.Add.make_args(expr))
            number = sp.N(value, 30)
            if number.is_real and number.is_comparable and number < -sp.Float("1e-15") * (1 + scale):
                return True
        except (ArithmeticError, TypeError, ValueError):
            continue
    return False
