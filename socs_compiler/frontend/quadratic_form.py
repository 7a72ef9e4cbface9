"""quadratic_form(M, [v1, ..., vn]), expanded by the families stage.

A kinetic energy p'^T M(p) p'/2 is written with the matrix as a two-index
definition family, declared by its lower triangle (docs/spec-language.md,
sec. 9):

    definitions:
        M[1, 1] = m1 + m2
        M[2, 1] = m2*l1*l2*cos(phi1 - phi2)
        M[2, 2] = m2
        T_kin = quadratic_form(M, [phi1', phi2'])/2

The value is sum_i M[i,i] v_i^2 + 2 sum_{i>j} M[i,j] v_i v_j, the entries not
declared being zero.  The families stage writes it out as that sum of plain
terms (the names M_i_j of the elements), so the later stages never see the
call.  Since the elements of M may be declared anywhere in the spec (in a
later statement or section, in families), the stage first leaves a
:class:`Pending` node where the call was and expands it once every
declaration is known (:func:`expand`, :func:`resolve`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

from ..diagnostics import Diagnostics, Location
from .syntax import ast
from .syntax.parser import QUADRATIC_FORM

USAGE = f"{QUADRATIC_FORM}(M, [v1, ..., vn])"


@dataclass(frozen=True)
class Pending(ast.Expr):
    """A call quadratic_form(M, [...]) whose list is unrolled, waiting for M's elements."""
    matrix: str
    matrix_location: Location
    vector: tuple[ast.Expr, ...]
    location: Location          # of the function name


def check_call(node: ast.Call, diags: Diagnostics) -> bool:
    """The shape of the call: two arguments, a name and a list; False if not (reported)."""
    if len(node.args) != 2:
        diags.error(f"{QUADRATIC_FORM}() takes two arguments, {USAGE}, given {len(node.args)}",
                    node.location)
        return False
    matrix, vector = node.args
    if not isinstance(matrix, ast.Name):
        diags.error(f"the first argument of {USAGE} is the name M of a two-index definition "
                    "family (its elements declared as M[i, j] = ... in 'definitions:')",
                    matrix.location)
        return False
    if not isinstance(vector, ast.ListExpr):
        # the parser lets only a list stand there, or an expression that is not one
        diags.error(f"the second argument of {USAGE} is a list [v1, ..., vn] of expressions",
                    vector.location)
        return False
    return True


def expand(q: Pending, declared: dict[tuple[int, ...], Location] | None, kinds: set[str],
           flat: Location | None, diags: Diagnostics, reported: set) -> ast.Expr | None:
    """The sum of terms of one call, or None (reported).

    declared: the elements of the family q.matrix (index values -> location of the
    declaration), None if it has none; kinds: the sections that declare them; flat:
    the declaration of a flat name q.matrix; reported: (matrix, values) already
    reported, so that a matrix used twice gives its errors once.
    """
    name, n, loc = q.matrix, len(q.vector), q.location
    call_note = [(f"in this {QUADRATIC_FORM}(), with {n} entr{'y' if n == 1 else 'ies'} in "
                  "its list", loc)]
    if declared is None or {len(v) for v in declared} != {2} or kinds != {"definitions"}:
        if declared is None and flat is None:
            why = "no element of it is declared"
        elif declared is None:
            why = f"'{name}' is a plain name, not an indexed family"
        elif {len(v) for v in declared} != {2}:
            why = f"its elements have {min(len(v) for v in declared)} index, not two"
        else:
            why = f"its elements are declared in '{sorted(kinds - {'definitions'})[0]}'"
        at = flat if declared is None else next(iter(declared.values()))
        diags.error(f"the first argument of {QUADRATIC_FORM}(): '{name}' is not a two-index "
                    f"definition family ({why}); declare "
                    f"the lower triangle of the matrix in 'definitions:', {name}[i, j] = ... "
                    "for i >= j", q.matrix_location,
                    notes=[("declared here", at)] if at is not None else [])
        return None
    ok = True
    for values, at in declared.items():
        i, j = values
        if (name, values) in reported:
            ok = False
            continue
        shown = f"{name}[{i}, {j}]"
        if i < j:
            reported.add((name, values))
            diags.error(f"{shown} is above the diagonal: {QUADRATIC_FORM}() reads a symmetric "
                        f"matrix from its lower triangle; declare {name}[{j}, {i}] (i >= j) "
                        "instead", at, notes=call_note)
            ok = False
        elif not (1 <= j and i <= n):
            reported.add((name, values))
            diags.error(f"{shown} is out of range: the list of {QUADRATIC_FORM}() has {n} "
                        f"entr{'y' if n == 1 else 'ies'}, so the indices of {name} are in "
                        f"1..{n}", at, notes=call_note)
            ok = False
    if not ok:
        return None
    terms: list[ast.Expr] = []
    for i, j in sorted(declared):                       # an undeclared entry is zero
        vi = q.vector[i - 1]
        entry = ast.Name(f"{name}_{i}_{j}", loc)
        if i == j:
            terms.append(ast.BinOp("*", entry, ast.BinOp("^", vi, ast.Number("2", loc), loc),
                                   loc))
        else:
            # 2*v_i*v_j*M[i,j]: the 2 not next to the entry alone, which sympy would
            # distribute over the entry's terms (2*(a + b) = 2*a + 2*b)
            twice = ast.BinOp("*", ast.BinOp("*", ast.Number("2", loc), vi, loc),
                              q.vector[j - 1], loc)
            terms.append(ast.BinOp("*", twice, entry, loc))
    out = terms[0]
    for term in terms[1:]:
        out = ast.BinOp("+", out, term, loc)
    return out


def resolve(node: ast.Expr | None, fn: Callable[[Pending], ast.Expr | None]) -> ast.Expr | None:
    """node with every Pending replaced by fn(pending); None if fn gave None for one."""
    if node is None:
        return None
    r = lambda sub: resolve(sub, fn)  # noqa: E731
    if isinstance(node, Pending):
        vector = [r(v) for v in node.vector]            # a call inside the list
        if any(v is None for v in vector):
            return None
        return fn(dataclasses.replace(node, vector=tuple(vector)))
    if isinstance(node, ast.BinOp):
        # the left spine in a loop: an unrolled sum is a chain as long as its family
        spine = []
        while isinstance(node, ast.BinOp):
            spine.append(node)
            node = node.left
        out = r(node)
        for op_node in reversed(spine):
            right = r(op_node.right)
            if out is None or right is None:
                return None
            out = ast.BinOp(op_node.op, out, right, op_node.location)
        return out
    if isinstance(node, ast.Neg):
        inner = r(node.operand)
        return None if inner is None else ast.Neg(inner, node.location)
    if isinstance(node, ast.Derivative):
        inner = r(node.operand)
        return None if inner is None else ast.Derivative(inner, node.order, node.location)
    if isinstance(node, ast.Variation):
        inner = r(node.operand)
        return None if inner is None else ast.Variation(inner, node.location)
    if isinstance(node, ast.Call):
        args = [r(a) for a in node.args]
        return None if any(a is None for a in args) else ast.Call(node.func, tuple(args),
                                                                  node.location)
    return node                                         # Number, Name


__all__ = ["Pending", "USAGE", "check_call", "expand", "resolve"]
