"""Elimination of the variations: projection of Lagrange-d'Alembert onto ker V.

Stage ``variational``: SOCS -> :class:`VariationalElimination`.

The generalized Lagrange-d'Alembert equation (paper eq. glde) says
EL(q, q', q'') . δq = 0 for every δq with V(q, q') δq = 0, where
EL_i = d/dt dL/dq'^i - dL/dq^i and the rows of V are the variational
constraints C_V.  With N a basis of ker V this is N^T EL = 0.

The basis is built by fraction-free Gauss-Jordan elimination whose pivots are
chosen to be nonzero on the declared domain whenever possible (a constant
first, then an entry the domain assumptions prove nonzero), and each basis
vector has its denominators cleared and its content removed.  So the projected
equations hold wherever V keeps its rank: for the isolated wagon the result is
m x'' + mu x' = 0, valid at x' = 0 too, never an equation with 1/(mu x').
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce
from itertools import combinations

import sympy as sp

from .diagnostics import Diagnostics, Location
from .jet import JetSpace, expand_terms
from .algebra import can_vanish, cancel_nonvanishing, factors
from .model import SOCS, Equation, variation_coefficients

MAX_MINORS = 64          # beyond this the rank-drop locus is reported from the pivots only


@dataclass(frozen=True)
class ProjectedEquation:
    """One component of N^T EL = 0, with the factors that were cancelled."""

    label: str
    residual: sp.Expr
    free_variation: str              # the coordinate whose variation is free in this basis vector
    cancelled_factors: tuple[sp.Expr, ...]
    sources: tuple[str, ...]          # labels of the C_V rows and 'L' it comes from
    location: Location | None = None


@dataclass(frozen=True)
class VariationalElimination:
    socs: SOCS
    euler_lagrange: tuple[sp.Expr, ...]      # EL_i, one per coordinate, in q, q', q''
    V: sp.ImmutableMatrix                     # rows: C_V equations, columns: δq_j
    rank: int
    null_space: sp.ImmutableMatrix            # n x (n - rank), fraction-free columns
    projected: tuple[ProjectedEquation, ...]
    rank_drop: tuple[sp.Expr, ...]            # factors whose zeros on the domain drop rank V
    dependent_rows: tuple[str, ...]           # labels of C_V rows implied by the others


def euler_lagrange(L: sp.Expr, jet: JetSpace) -> tuple[sp.Expr, ...]:
    """EL_i = D(dL/dq'^i) - dL/dq^i along a trajectory (eq. glde)."""
    out = []
    for name in jet.names:
        q, v = jet.symbol(name, 0), jet.symbol(name, 1)
        out.append(expand_terms(jet.total_derivative(sp.diff(L, v)) - sp.diff(L, q)))
    return tuple(out)


def variational_matrix(equations: tuple[Equation, ...], jet: JetSpace) -> sp.ImmutableMatrix:
    rows = []
    for eq in equations:
        coeffs, problem = variation_coefficients(eq.residual, jet)
        if problem:                      # the model stage has already rejected these
            raise ValueError(f"{eq.label}: {problem}")
        rows.append([sp.cancel(coeffs.get(n, sp.S.Zero)) for n in jet.names])
    return sp.ImmutableMatrix(len(rows), len(jet.names), [e for r in rows for e in r])






def _pivot_score(entry: sp.Expr) -> tuple:
    # constants first, then entries nonzero on the domain, then the simplest
    if entry.is_number:
        return (0, 0)
    return (1 if entry.is_nonzero else 2, sp.count_ops(entry))


def _clear_and_normalise(vec: list[sp.Expr]) -> tuple[list[sp.Expr], list[sp.Expr]]:
    """Multiply by the lcm of denominators and divide by the content: a primitive vector."""
    parts = [sp.fraction(sp.cancel(sp.together(e))) for e in vec]
    denominators = [d for _, d in parts]
    lcm = reduce(sp.lcm, denominators, sp.S.One)
    vec = [sp.cancel(n * lcm / d) for n, d in parts]
    nonzero = [e for e in vec if e != 0]
    content = reduce(sp.gcd, nonzero) if nonzero else sp.S.One
    removed = []
    if content != 1 and content != 0:
        vec = [sp.cancel(e / content) for e in vec]
        removed.append(content)
    return vec, removed


def null_space(V: sp.Matrix, prefer_free: tuple[bool, ...] | None = None) -> tuple[list[list[sp.Expr]], int, list[int], list[int], list[sp.Expr]]:
    """Fraction-free basis of ker V.

    Returns (basis vectors, rank, pivot columns, rows found dependent, pivots).
    ``prefer_free[j]`` marks columns better left free (the mechanical
    variations, so that the projected equations read as Newton's laws).
    """
    r, n = V.shape
    M = [[sp.cancel(V[i, j]) for j in range(n)] for i in range(r)]
    row_ids = list(range(r))
    pivcols: list[int] = []
    pivots: list[sp.Expr] = []
    top = 0
    while top < r:
        best = None
        for i in range(top, r):
            for j in range(n):
                if j in pivcols or M[i][j] == 0:
                    continue
                free_bias = 1 if prefer_free is not None and prefer_free[j] else 0
                key = (_pivot_score(M[i][j])[0], free_bias, _pivot_score(M[i][j])[1:], i, j)
                if best is None or key < best[0]:
                    best = (key, i, j)
        if best is None:
            break
        _, i, j = best
        M[top], M[i] = M[i], M[top]
        row_ids[top], row_ids[i] = row_ids[i], row_ids[top]
        p = M[top][j]
        M[top] = [sp.cancel(e / p) for e in M[top]]
        for k in range(r):
            if k != top and M[k][j] != 0:
                f = M[k][j]
                M[k] = [sp.cancel(a - f * b) for a, b in zip(M[k], M[top])]
        pivcols.append(j)
        pivots.append(p)
        top += 1
    rank = top
    dependent = sorted(row_ids[rank:])
    free = [j for j in range(n) if j not in pivcols]
    basis = []
    for f in free:
        vec = [sp.S.Zero] * n
        vec[f] = sp.S.One
        for row, pc in enumerate(pivcols):
            vec[pc] = -M[row][f]
        vec, _ = _clear_and_normalise(vec)
        basis.append(vec)
    return basis, rank, pivcols, dependent, pivots


def rank_drop_locus(V: sp.Matrix, rank: int, pivots: list[sp.Expr]) -> tuple[sp.Expr, ...]:
    """Factors that can vanish on the domain and whose zeros make rank V drop."""
    if rank == 0:
        return ()
    if not any(can_vanish(f) for p in pivots for f, _ in factors(sp.fraction(sp.together(p))[0])):
        # the product of the pivots is, up to sign, a maximal minor of V that
        # cannot vanish on the domain: the rank never drops (no minors needed)
        return ()
    r, n = V.shape
    if math.comb(r, rank) * math.comb(n, rank) <= MAX_MINORS:
        minors = []
        for rows in combinations(range(r), rank):
            for cols in combinations(range(n), rank):
                d = sp.cancel(V.extract(list(rows), list(cols)).det(method="berkowitz"))
                if d != 0:
                    minors.append(sp.fraction(sp.together(d))[0])
        g = reduce(sp.gcd, minors) if minors else sp.S.One
        candidates = [f for f, _ in factors(g)]
    else:
        # sufficient, not necessary: the rank can only drop where a pivot vanishes
        candidates = []
        for p in pivots:
            num = sp.fraction(sp.together(p))[0]
            candidates.extend(f for f, _ in factors(num))
    out = []
    for f in candidates:
        if can_vanish(f) and f not in out:
            out.append(f)
    return tuple(sorted(out, key=sp.default_sort_key))




def eliminate_variations(socs: SOCS, diags: Diagnostics) -> VariationalElimination:
    """Stage ``variational``: project EL onto the null space of V (eq. glde)."""
    jet = socs.jet
    n = len(jet.names)
    EL = euler_lagrange(socs.lagrangian, jet)
    if socs.variational:
        V = variational_matrix(socs.variational, jet)
        mechanical = tuple(c.group == "M" for c in socs.coordinates)
        basis, rank, pivcols, dependent, pivots = null_space(sp.Matrix(V), mechanical)
    else:
        V = sp.ImmutableMatrix(0, n, [])
        basis = [[sp.S.One if i == j else sp.S.Zero for i in range(n)] for j in range(n)]
        rank, dependent, pivots = 0, [], []
    drop = rank_drop_locus(sp.Matrix(V), rank, pivots) if socs.variational else ()
    labels = [e.label for e in socs.variational]
    dep_labels = tuple(labels[i] for i in dependent)
    for i in dependent:
        eq = socs.variational[i]
        diags.warning(f"variational constraint {eq.label} is implied by the others "
                      f"(rank of C_V is {rank} for {len(labels)} equations)", eq.location)
    projected = []
    free_cols = [j for j in range(n) if socs.variational == () or j not in pivcols]
    for vec, f in zip(basis, free_cols):
        total = sum((c * e for c, e in zip(vec, EL)), sp.S.Zero)
        body, removed = cancel_nonvanishing(total)
        name = jet.names[f]
        projected.append(ProjectedEquation(
            f"glde[δ{name}]", body, name, removed, tuple(labels) + ("L",),
            socs.lagrangian_location))
        if body == 0:
            diags.warning(f"the Lagrange-d'Alembert equation along δ{name} vanishes identically",
                          socs.lagrangian_location)
    N = sp.ImmutableMatrix(n, len(basis), [basis[k][i] for i in range(n) for k in range(len(basis))]) \
        if basis else sp.ImmutableMatrix(n, 0, [])
    return VariationalElimination(socs, EL, V, rank, N, tuple(projected), drop, dep_labels)
