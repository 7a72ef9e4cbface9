"""The consistency lint of C_V against the state equations of C_K.

Paper Sec. 3.4.4: "each state equation gives rise, by derivation, to a
variational constraint".  A variational constraint over exactly the
variations of some state equations (kinematic constraints of order 0) must be
in the span of their linearisations: one state equation, a multiple of its
linearisation; several over the same coordinates (a particle on a great
circle: x^2 + y^2 + z^2 = 1 and x + y + z = 0; the two components of one loop
of a linkage), a combination of theirs.  A sign slip is an error naming the
lines.

The single-row test is exact (symbolic); the span of several rows is decided
by ranks at random points of the jet with 30-digit arithmetic: a row in the
span always passes, and a row outside it passes only if every point lies on
the (measure-zero) set where it happens to fall in the span.
"""

from __future__ import annotations

import functools
import random

import sympy as sp

from ..diagnostics import Diagnostics
from ..frontend.socs import SOCS, variation_coefficients
from ..symbolic.algebra import is_identically_zero, tidy
from ..symbolic.cell_shapes import ShapeMemo, jet_elements
from ..symbolic.jet import JetSpace

SPAN_POINTS = 3          # random points of the span test
SPAN_DIGITS = 30
SPAN_TOLERANCE = 1e-18   # relative size of a pivot taken as zero at 30 digits


def _row(residual: sp.Expr, jet: JetSpace, deltas: dict):
    """The C_V row of a residual as (δq, coefficient) pairs, None if it is not linear."""
    coeffs, problem = variation_coefficients(residual, jet, deltas)
    if problem:
        return None
    by_name = {n: d for d, n in deltas.items()}
    return tuple((by_name[n], c) for n, c in coeffs.items())


def _linearisation(ke: sp.Expr, jet: JetSpace) -> tuple:
    """(coordinate, d ke / d coordinate) of an algebraic state equation, nonzero ones."""
    orders = jet.orders(ke)
    lin = ((jet.symbol(n), sp.diff(ke, jet.symbol(n))) for n in orders)
    return tuple((q, c) for q, c in lin if c != 0)


def _is_linearisation_of(pair: sp.Tuple, jet: JetSpace, deltas: dict) -> bool:
    """Whether the C_V row pair[1] is a multiple of the linearisation of pair[0]."""
    ke, ve = pair.args
    lin = {jet.split(q)[0]: c for q, c in _linearisation(ke, jet)}
    by_name = {deltas[d]: c for d, c in _row(ve, jet, deltas)}
    support = sorted(lin)
    ratio = tidy(by_name[support[0]] / lin[support[0]])
    return all(is_identically_zero(by_name[n] - ratio * lin[n]) for n in support)


def _numeric_rank(rows: list[list[sp.Expr]]) -> int | None:
    """The rank of a matrix of numbers (Gaussian elimination, relative tolerance);
    None if an entry is not a finite real number."""
    m = []
    for row in rows:
        out = []
        for e in row:
            if not (e.is_real and e.is_finite):
                return None
            out.append(sp.Float(e, SPAN_DIGITS))
        m.append(out)
    scale = max((abs(e) for row in m for e in row), default=0)
    if scale == 0:
        return 0
    rank, cols = 0, len(m[0]) if m else 0
    for c in range(cols):
        pivot = max(range(rank, len(m)), key=lambda r: abs(m[r][c]), default=None)
        if pivot is None or abs(m[pivot][c]) <= SPAN_TOLERANCE * scale:
            continue
        m[rank], m[pivot] = m[pivot], m[rank]
        for r in range(len(m)):
            if r != rank and m[r][c] != 0:
                f = m[r][c] / m[rank][c]
                m[r] = [a - f * b for a, b in zip(m[r], m[rank])]
        rank += 1
    return rank


def random_point(symbols, rng: random.Random) -> dict:
    """Random values, positive for the symbols declared positive."""
    values = {}
    for s in sorted(symbols, key=sp.default_sort_key):
        v = sp.Rational(rng.randint(5, 25), 10)
        values[s] = v if s.is_positive or s.is_nonnegative or rng.random() < 0.5 else -v
    return values


def generic_rank_and_points(matrix: list[list[sp.Expr]], points: int = SPAN_POINTS
                            ) -> tuple[int, int]:
    """(the largest rank of a symbolic matrix at random points, points evaluated): its
    generic rank, unless every point lies on a set of measure zero.  Stops at the first
    point of full rank."""
    rows = len(matrix)
    cols = len(matrix[0]) if rows else 0
    symbols = set().union(*(e.free_symbols for row in matrix for e in row))
    rng = random.Random(rows * 1000 + cols)
    best, tried = 0, 0
    for _ in range(3 * points):
        at = random_point(symbols, rng)
        rank = _numeric_rank([[sp.N(e.xreplace(at), SPAN_DIGITS) for e in row] for row in matrix])
        if rank is None:
            continue                                  # outside the domain of an entry
        tried += 1
        best = max(best, rank)
        if best == min(rows, cols) or tried == points:
            break
    return best, tried


def generic_rank(matrix: list[list[sp.Expr]]) -> int:
    """The generic rank of a symbolic matrix (see :func:`generic_rank_and_points`)."""
    return generic_rank_and_points(matrix)[0]


def in_span(row: dict[str, sp.Expr], span: list[dict[str, sp.Expr]], support: list[str]) -> bool:
    """Whether ``row`` (variation -> coefficient) is a combination of the rows of
    ``span``, decided at random points (see the module docstring); True when no
    point could be evaluated (the lint then stays silent)."""
    symbols = set().union(*(e.free_symbols for r in [row, *span] for e in r.values()))
    rng = random.Random(len(support))
    decided = False
    for _ in range(SPAN_POINTS):
        at = random_point(symbols, rng)
        value = [[sp.N(r.get(n, sp.S.Zero).xreplace(at), SPAN_DIGITS) for n in support]
                 for r in span]
        base = _numeric_rank(value)
        more = _numeric_rank(value + [[sp.N(row.get(n, sp.S.Zero).xreplace(at), SPAN_DIGITS)
                                       for n in support]])
        if base is None or more is None:
            continue
        decided = True
        if more == base:
            return True
    return not decided


def consistency_lint(socs: SOCS, diags: Diagnostics) -> None:
    """Each C_V row over the variations of some state equations must be in the span
    of their linearisations.

    Rows are indexed by their set of variations, so the lint is linear in the
    number of equations (a chain of N cells has O(N) of each); the rows, the
    linearisations and the verdicts are found once per shape (the cells of a
    chain have one).
    """
    jet = socs.jet
    names = jet.names
    deltas = {jet.variation(n): n for n in names}
    memo = ShapeMemo(jet_elements(jet))
    rows: dict[frozenset, list] = {}
    for eq in socs.variational:
        row = memo.apply("row", functools.partial(_row, jet=jet, deltas=deltas), eq.residual)
        if row is not None:
            rows.setdefault(frozenset(deltas[d] for d, _ in row), []).append((eq, row))
    states: dict[frozenset, list] = {}           # support -> [(state equation, linearisation)]
    for ke in socs.kinematic:
        orders = jet.orders(ke.residual)
        if not orders or max(orders.values()) > 0:
            continue
        lin = memo.apply("linearisation", functools.partial(_linearisation, jet=jet),
                         ke.residual)
        support = frozenset(jet.split(q)[0] for q, _ in lin)
        if support in rows:
            states.setdefault(support, []).append((ke, lin))
    for support, kes in states.items():
        if len(kes) == 1:
            _check_one(kes[0], rows[support], jet, deltas, memo, diags)
        else:
            _check_span(kes, rows[support], jet, deltas, diags)


def _check_one(state, variational, jet, deltas, memo, diags) -> None:
    ke, lin = state
    names = jet.names
    support = frozenset(jet.split(q)[0] for q, _ in lin)
    for ve, _row_pairs in variational:
        if memo.apply("is linearisation", functools.partial(
                _is_linearisation_of, jet=jet, deltas=deltas),
                sp.Tuple(ke.residual, ve.residual)):
            continue
        by_name = {jet.split(q)[0]: c for q, c in lin}
        expected = " + ".join(f"({sp.sstr(by_name[n])})*δ{n}"
                              for n in sorted(support, key=names.index))
        diags.error(f"variational constraint {ve.label} is not the linearisation of the state "
                    f"equation {ke.label} (a sign slip?): linearising {ke.text()} gives "
                    f"{expected} = 0", ve.location,
                    notes=[(f"state equation {ke.label} is here", ke.location)])


def _check_span(states, variational, jet, deltas, diags) -> None:
    names = jet.names
    support = sorted({jet.split(q)[0] for _, lin in states for q, _ in lin}, key=names.index)
    span = [{jet.split(q)[0]: c for q, c in lin} for _, lin in states]
    labels = ", ".join(ke.label for ke, _ in states)
    for ve, row_pairs in variational:
        row = {deltas[d]: c for d, c in row_pairs}
        if in_span(row, span, support):
            continue
        diags.error(f"variational constraint {ve.label} is not a combination of the "
                    f"linearisations of the state equations {labels} over the same "
                    f"coordinates (a sign slip?)", ve.location,
                    notes=[(f"state equation {ke.label} linearises to "
                            + " + ".join(f"({sp.sstr(c)})*δ{jet.split(q)[0]}" for q, c in
                                         sorted(lin, key=lambda qc: names.index(jet.split(qc[0])[0])))
                            + " = 0", ke.location) for ke, lin in states])
