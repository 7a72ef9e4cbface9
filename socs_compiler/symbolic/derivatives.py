"""Partial derivatives of one sympy expression with respect to several symbols.

Every Jacobian the compiler forms (the system Jacobian of ``structure``, the slopes of
``reduction``, the df/dy, df/dp and residual Jacobians of ``emit``) is a list of
partial derivatives of one expression.  sympy's ``diff`` rebuilds each derivative
term by term through its constructors, and every new product asks the assumptions of
its factors: on a linkage (Andrews' squeezer: a 13x13 A(y) of trig sums, 42
parameters) that was most of the compile (issue 16).

SymEngine (a C++ core, the library sympy itself can use as a backend) differentiates
the same tree about ten times faster.  The derivative is converted back to sympy and
the original symbols (with their assumptions) are put back, so what follows sees
ordinary sympy expressions, equal to sympy's derivative (sympy re-canonicalises on
the way back; the printed form can differ in the grouping of factors, never in the
value).  sympy is kept where SymEngine cannot stand in: an expression it cannot
convert, two symbols with one name (a Dummy beside a Symbol), or a result that is
not a plain expression (an unevaluated Derivative, e.g. of a function it does not
know).
"""

from __future__ import annotations

from typing import Sequence

import sympy as sp

try:    # the converters of sympy objects (never of text: spec text reaches no parser here)
    import symengine as _se
    from symengine.lib.symengine_wrapper import sympy2symengine as _to_symengine
except ImportError:                        # pragma: no cover - a core dependency
    _se = None

# a derivative SymEngine leaves unevaluated (or a function it translated by name)
_NOT_PLAIN = (sp.Derivative, sp.Subs, sp.core.function.AppliedUndef)


def partial_derivatives(expr: sp.Expr, symbols: Sequence[sp.Symbol]) -> list[sp.Expr]:
    """[d expr / d s for s in symbols]; 0 for a symbol that does not occur."""
    free = expr.free_symbols
    wanted = [s for s in symbols if s in free]
    if not wanted:
        return [sp.S.Zero] * len(symbols)
    got = _by_symengine(expr, free, wanted)
    if got is None:
        got = {s: sp.diff(expr, s) for s in wanted}
    return [got.get(s, sp.S.Zero) for s in symbols]


def _by_symengine(expr: sp.Expr, free: set, wanted: list) -> dict | None:
    if _se is None or not isinstance(expr, sp.Basic):      # pragma: no cover
        return None
    by_name = {s.name: s for s in free}
    if len(by_name) != len(free):          # a Dummy and a Symbol of one name
        return None
    if expr.has(*_NOT_PLAIN):
        return None
    try:
        se_expr = _to_symengine(expr)
        back = {sp.Symbol(n): s for n, s in by_name.items()}
        out = {}
        for s in wanted:
            d = _se.diff(se_expr, _se.Symbol(s.name))._sympy_().xreplace(back)
            if d.has(*_NOT_PLAIN) or not d.free_symbols <= free:
                return None
            out[s] = d
        return out
    except Exception:                      # noqa: BLE001 - anything SymEngine refuses: use sympy
        return None
