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

Everything is sparse: V is kept as rows {column: entry}, the elimination
updates only the rows with an entry in the pivot column and finds the next
pivot in a heap, and a basis vector holds its nonzero entries only; for a
chain of N cells the stage costs about N times one cell (benchmarks/README.md).
"""

from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass, field
from functools import reduce
from itertools import combinations

import sympy as sp
from sympy.polys.polyerrors import PolificationFailed
from sympy.polys.polytools import parallel_poly_from_expr

from ..symbolic.cell_shapes import ShapeMemo, jet_elements
from ..diagnostics import Diagnostics, Location, working_on
from ..symbolic.jet import JetSpace, expand_terms
from ..symbolic.algebra import can_vanish, cancel_nonvanishing, factors
from ..frontend.socs import SOCS, Equation, multiplier_symbol, variation_coefficients
from .consistency import generic_rank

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
class Multiplier:
    """The Lagrange multiplier of one C_V row kept in multiplier form (see
    :func:`eliminate_variations`): EL + sum_k lambda_k V_k = 0, so the generalised
    constraint force on q_j is -sum_k lambda_k V_kj."""

    name: str                        # λ_<label of the row>
    row: str                         # the label of the C_V row
    coefficients: tuple[tuple[str, sp.Expr], ...] = ()   # (coordinate, V_kj) of the row
    location: Location | None = field(default=None, compare=False)


@dataclass(frozen=True)
class VariationalElimination:
    socs: SOCS
    euler_lagrange: tuple[sp.Expr, ...]      # EL_i, one per coordinate, in q, q', q''
    V: sp.ImmutableSparseMatrix               # rows: C_V equations, columns: δq_j
    rank: int
    null_space: sp.ImmutableSparseMatrix      # n x (n - rank), fraction-free columns
    projected: tuple[ProjectedEquation, ...]
    rank_drop: tuple[sp.Expr, ...]            # factors whose zeros on the domain drop rank V
    dependent_rows: tuple[str, ...]           # labels of C_V rows implied by the others
    multipliers: tuple[Multiplier, ...] = ()  # rows kept in multiplier form
    unknowns_jet: JetSpace | None = None      # coordinates and multipliers (None: no multiplier)

    @property
    def jet(self) -> JetSpace:
        """The jet of the unknowns: the coordinates, then the multipliers."""
        return self.unknowns_jet if self.unknowns_jet is not None else self.socs.jet


def euler_lagrange(L: sp.Expr, jet: JetSpace) -> tuple[sp.Expr, ...]:
    """EL_i = D(dL/dq'^i) - dL/dq^i along a trajectory (eq. glde).

    L is split into its terms once and each derivative only visits the terms
    that contain the symbol (sp.diff of a sum differentiates every term): for a
    chain of cells the cost is linear in the number of cells, not quadratic.
    """
    terms = sp.Add.make_args(L)
    containing: dict[sp.Symbol, list[sp.Expr]] = {}
    for term in terms:
        for s in term.free_symbols:
            containing.setdefault(s, []).append(term)

    def d(sym):
        return sp.Add(*[sp.diff(term, sym) for term in containing.get(sym, ())])

    out = []
    for name in jet.names:
        q, v = jet.symbol(name, 0), jet.symbol(name, 1)
        out.append(expand_terms(jet.total_derivative(d(v)) - d(q)))
    return tuple(out)


def _variation_row(residual: sp.Expr, deltas: dict) -> tuple[tuple, bool]:
    """((δq_j, V_ij) for the nonzero coefficients, doubtful): doubtful when the residual
    is not evidently linear and homogeneous in the variations (the model decides)."""
    present = residual.free_symbols & deltas.keys()
    row = []
    linear = True
    for dsym in sorted(present, key=deltas.__getitem__):
        c = sp.diff(residual, dsym)
        if c.free_symbols & deltas.keys():
            linear = False
            break
        c = sp.cancel(c)
        if c != 0:
            row.append((dsym, c))
    doubtful = not present or not linear or residual.xreplace({d: 0 for d in present}) != 0
    return tuple(row), doubtful


def _variation_rows(equations: tuple[Equation, ...], jet: JetSpace) -> list[dict[int, sp.Expr]]:
    """Nonzero coefficients of the δq_j in each C_V equation: row i is {j: V_ij}
    (once per shape: the cells of a chain have one)."""
    deltas = {jet.variation(n): j for j, n in enumerate(jet.names)}
    memo = ShapeMemo(jet_elements(jet))
    row_of = functools.partial(_variation_row, deltas=deltas)
    rows = []
    for eq in equations:
        row, doubtful = memo.apply("row", row_of, eq.residual)
        if doubtful:
            # the model's own check decides (and explains): no variation at all (the
            # model stage has already rejected these), not linear, or a rest that
            # vanishes only after expansion
            _coeffs, problem = variation_coefficients(eq.residual, jet)
            if problem:
                raise ValueError(f"{eq.label}: {problem}")
        rows.append(dict(sorted((deltas[d], c) for d, c in row)))
    return rows


def _sparse(rows: list[dict[int, sp.Expr]], n: int) -> sp.ImmutableSparseMatrix:
    return sp.ImmutableSparseMatrix(len(rows), n, {(i, j): e for i, row in enumerate(rows)
                                                   for j, e in row.items()})


def variational_matrix(equations: tuple[Equation, ...], jet: JetSpace) -> sp.ImmutableSparseMatrix:
    """V: rows the C_V equations, columns the δq_j (sparse: a row has a few entries)."""
    return _sparse(_variation_rows(equations, jet), len(jet.names))


def _pivot_score(entry: sp.Expr) -> tuple:
    # constants first, then entries nonzero on the domain, then the simplest
    if entry.is_number:
        return (0, 0)
    return (1 if entry.is_nonzero else 2, sp.count_ops(entry))


def _monomial_polys(values: list[sp.Expr]):
    """The values as polynomials over ZZ in common symbol generators, or None."""
    try:
        polys, _opt = parallel_poly_from_expr(values)
    except (PolificationFailed, sp.PolynomialError):
        return None
    if not polys or not polys[0].domain.is_ZZ or not all(g.is_Symbol for g in polys[0].gens):
        return None
    return polys


def _lcm(values: list[sp.Expr]) -> sp.Expr:
    """reduce(sp.lcm, values, 1); directly when every value is a monomial over ZZ with a
    positive coefficient (the usual denominators: products of symbols)."""
    polys = _monomial_polys(values) if len(values) > 1 else None
    if polys is not None and all(len(p.terms()) == 1 for p in polys):
        terms = [p.terms()[0] for p in polys]
        exps = tuple(max(m[i] for m, _ in terms) for i in range(len(polys[0].gens)))
        if all(c > 0 for _, c in terms):   # (sympy's lcm has subtle signs otherwise)
            coeff = reduce(math.lcm, (int(c) for _, c in terms))
            return sp.Poly.from_dict({exps: coeff}, *polys[0].gens, domain="ZZ").as_expr()
    return reduce(sp.lcm, values, sp.S.One)


def _content(values: list[sp.Expr]) -> sp.Expr:
    """reduce(sp.gcd, values); directly when one value is a monomial over ZZ.

    A divisor of a monomial is a monomial, so the gcd is the integer gcd of all
    coefficients times the smallest power of each symbol over all terms.
    """
    polys = _monomial_polys(values) if len(values) > 1 else None
    if polys is not None and any(len(p.terms()) == 1 for p in polys):
        terms = [t for p in polys for t in p.terms()]
        exps = tuple(min(m[i] for m, _ in terms) for i in range(len(polys[0].gens)))
        coeff = reduce(math.gcd, (abs(int(c)) for _, c in terms))
        return sp.Poly.from_dict({exps: coeff}, *polys[0].gens, domain="ZZ").as_expr()
    return reduce(sp.gcd, values)


def _clear_and_normalise(vec: dict[int, sp.Expr]) -> tuple[dict[int, sp.Expr], list[sp.Expr]]:
    """Multiply by the lcm of denominators and divide by the content: a primitive vector.

    ``vec`` holds the nonzero entries {index: value}.
    """
    parts = {j: sp.fraction(sp.cancel(sp.together(vec[j]))) for j in sorted(vec)}   # index order
    lcm = _lcm([d for _, d in parts.values()])
    out = {j: sp.cancel(num * lcm / d) for j, (num, d) in parts.items()}
    out = {j: e for j, e in out.items() if e != 0}
    content = _content(list(out.values())) if out else sp.S.One
    removed = []
    if content != 1 and content != 0:
        out = {j: sp.cancel(e / content) for j, e in out.items()}
        removed.append(content)
    return out, removed


def _normalised_by_shape(vec: dict[int, sp.Expr], memo: ShapeMemo, jet: JetSpace
                         ) -> tuple[dict[int, sp.Expr], list[sp.Expr]]:
    """_clear_and_normalise(vec) through ``memo``: vec is keyed by its linear form
    sum vec[j] δq_j (the entries are free of variations, so the form determines vec)."""
    deltas = jet.variations()
    form = sp.Add(*[e * deltas[j] for j, e in vec.items()])
    # once per jet: built per vector, this table made the null space O(n^2)
    column = jet.derived("variational.variation_column",
                         lambda: {d: j for j, d in enumerate(deltas)})

    def by_variation(_form):
        out, removed = _clear_and_normalise(vec)
        return tuple((deltas[j], e) for j, e in out.items()), tuple(removed)

    pairs, removed = memo.apply("normalise", by_variation, form)
    return dict(sorted((column[d], e) for d, e in pairs)), list(removed)


def _null_space_rows(rows: list[dict[int, sp.Expr]], n: int, prefer_free: tuple[bool, ...] | None,
                     cancel=sp.cancel, normalise=None):
    """Fraction-free Gauss-Jordan on sparse rows; the pivot rule of :func:`null_space`.

    Each step takes the entry with the smallest key (score class, free bias,
    size, row position, column) over the rows not yet used and the columns not
    yet pivots.  The keys live in a heap with lazy deletion (a key is stale once
    its row moved or changed), and only the rows with an entry in the pivot
    column are updated: on a sparse V the cost is about linear in its size.
    Returns (basis as sparse vectors, rank, pivot columns, rows dependent, pivots).
    ``cancel`` and ``normalise`` (default :func:`_clear_and_normalise`) may be
    memoised versions of the same functions (one computation per cell of a chain).
    """
    normalise = normalise or _clear_and_normalise
    r = len(rows)
    M = [dict(row) for row in rows]                 # M[pos]: the row now at position pos
    row_ids = list(range(r))
    version = [0] * r                               # per position, bumped on change or move
    col_rows: dict[int, set[int]] = {}              # column -> positions with an entry
    for pos, row in enumerate(M):
        for j in row:
            col_rows.setdefault(j, set()).add(pos)
    scores: dict[sp.Expr, tuple] = {}
    heap: list[tuple] = []
    pivcols: list[int] = []
    pivoted = set()
    pivots: list[sp.Expr] = []

    def score(e):
        s = scores.get(e)
        if s is None:
            s = scores[e] = _pivot_score(e)
        return s

    def push(pos):
        ver = version[pos]
        for j, e in M[pos].items():
            if j in pivoted:
                continue
            sc = score(e)
            free_bias = 1 if prefer_free is not None and prefer_free[j] else 0
            heapq.heappush(heap, (sc[0], free_bias, sc[1:], pos, j, ver))

    def set_row(pos, new):
        for j in M[pos]:
            if j not in new:
                col_rows[j].discard(pos)
        for j in new:
            col_rows.setdefault(j, set()).add(pos)
        M[pos] = new
        version[pos] += 1

    for pos in range(r):
        push(pos)
    top = 0
    while top < r:
        best = None
        while heap:
            item = heapq.heappop(heap)
            _c, _b, _s, pos, j, ver = item
            if pos >= top and ver == version[pos] and j not in pivoted:
                best = item
                break
        if best is None:
            break
        i, j = best[3], best[4]
        if i != top:                                # swap the rows at positions top and i
            a, b = M[top], M[i]
            set_row(top, {})
            set_row(i, {})
            set_row(top, b)
            set_row(i, a)
            row_ids[top], row_ids[i] = row_ids[i], row_ids[top]
            push(i)
        p = M[top][j]
        set_row(top, {c: cancel(e / p) for c, e in M[top].items()})
        prow = M[top]
        for k in sorted(col_rows.get(j, ())):
            if k == top:
                continue
            f = M[k][j]
            new = {}
            for c in sorted(M[k].keys() | prow.keys()):
                e = cancel(M[k].get(c, sp.S.Zero) - f * prow.get(c, sp.S.Zero))
                if e != 0:
                    new[c] = e
            set_row(k, new)
            if k > top:
                push(k)
        pivcols.append(j)
        pivoted.add(j)
        pivots.append(p)
        top += 1
    rank = top
    dependent = sorted(row_ids[rank:])
    free = [j for j in range(n) if j not in pivoted]
    basis = []
    for f in free:
        vec = {f: sp.S.One}
        for pos in sorted(col_rows.get(f, ())):
            if pos < rank:
                vec[pivcols[pos]] = -M[pos][f]
        vec, _ = normalise(vec)
        basis.append(vec)
    return basis, rank, pivcols, dependent, pivots


def null_space(V: sp.Matrix, prefer_free: tuple[bool, ...] | None = None) -> tuple[list[list[sp.Expr]], int, list[int], list[int], list[sp.Expr]]:
    """Fraction-free basis of ker V.

    Returns (basis vectors, rank, pivot columns, rows found dependent, pivots).
    ``prefer_free[j]`` marks columns better left free (the mechanical
    variations, so that the projected equations read as Newton's laws).
    """
    r, n = V.shape
    rows = [{j: e for j in range(n) if (e := sp.cancel(V[i, j])) != 0} for i in range(r)]
    basis, rank, pivcols, dependent, pivots = _null_space_rows(rows, n, prefer_free)
    dense = [[vec.get(j, sp.S.Zero) for j in range(n)] for vec in basis]
    return dense, rank, pivcols, dependent, pivots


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




def _components(rows: list[dict[int, sp.Expr]]) -> list[list[int]]:
    """The rows of V grouped by shared columns (connected components), in row order."""
    parent = list(range(len(rows)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    first: dict[int, int] = {}                     # column -> first row with an entry
    for i, row in enumerate(rows):
        for j in row:
            if j in first:
                a, b = find(i), find(first[j])
                if a != b:
                    parent[max(a, b)] = min(a, b)
            else:
                first[j] = i
    groups: dict[int, list[int]] = {}
    for i in range(len(rows)):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


def multiplier_rows(socs: SOCS, rows: list[dict[int, sp.Expr]]) -> list[int]:
    """The C_V rows kept in multiplier form: those of a coupled group of two or more
    rows over mechanical coordinates only (the loops of a linkage), and those whose
    multiplier an output asks for.

    Over such a group a fraction-free basis of ker V has entries that are minors of
    V (products of trigonometric expressions for a linkage), and the projected
    equations inherit the pivots of the basis as spurious singular factors; the
    multiplier form EL + V^T lambda = 0 is equivalent (N^T EL = 0 for a basis N of
    ker V iff EL lies in the row space of V) and keeps V as it is.  Single rows and
    rows over thermodynamic coordinates keep the projection, whose symbolic form
    proves things (removable factors, regularity at rest)."""
    asked = set(socs.multiplier_outputs)
    mechanical = [c.group == "M" for c in socs.coordinates]
    out = set()
    for group in _components(rows):
        columns = {j for i in group for j in rows[i]}
        if (len(group) >= 2 and all(mechanical[j] for j in columns)) or \
                any(socs.variational[i].label in asked for i in group):
            out.update(group)
    return sorted(out)


def _numeric_rank(rows: list[dict[int, sp.Expr]], n: int) -> int:
    """The generic rank of some rows of V, at random points (30 digits)."""
    return generic_rank([[row.get(j, sp.S.Zero) for j in range(n)] for row in rows])


def _lint_kinetic_terms(socs: SOCS, diags: Diagnostics) -> None:
    """A mechanical coordinate whose velocity is not in L has an algebraic
    Euler-Lagrange row (d/dt dL/dq' = 0): not an equation of motion, which is
    seldom meant (``L = -k x^2/2`` fixes x = 0).  Said, not refused: a Lagrange
    multiplier written as a coordinate is legitimate."""
    jet = socs.jet
    missing = [c.name for c in socs.group("M")
               if not socs.lagrangian.has(jet.symbol(c.name, 1))]
    if missing:
        which = ", ".join(f"{n}'" for n in missing)
        one = len(missing) == 1
        diags.warning(f"the Lagrangian has no kinetic term in {which}: "
                      + ("its Lagrange-d'Alembert row is an algebraic equation for "
                         if one else "their Lagrange-d'Alembert rows are algebraic equations "
                         "for ") + ", ".join(missing) + ", not an equation of motion",
                      socs.lagrangian_location)


def eliminate_variations(socs: SOCS, diags: Diagnostics) -> VariationalElimination:
    """Stage ``variational``: project EL onto the null space of V (eq. glde).

    Rows of V over coupled mechanical coordinates (:func:`multiplier_rows`) are kept
    in multiplier form instead: their coordinates get EL_j + sum_k lambda_k V_kj = 0,
    the multipliers lambda_k being unknowns of the system (determined with the
    accelerations by the differentiated constraints; the generated code solves for
    them numerically).  Both forms express eq. glde.
    """
    jet = socs.jet
    n = len(jet.names)
    working_on("the Euler-Lagrange expressions of L", socs.lagrangian_location)
    EL = euler_lagrange(socs.lagrangian, jet)
    _lint_kinetic_terms(socs, diags)
    memo = ShapeMemo(jet_elements(jet))          # the cells of a chain: once per shape
    labels = [e.label for e in socs.variational]
    mult: list[int] = []
    if socs.variational:
        rows = _variation_rows(socs.variational, jet)
        V = _sparse(rows, n)
        mult = multiplier_rows(socs, rows)
        kept = [i for i in range(len(rows)) if i not in set(mult)]
        mechanical = tuple(c.group == "M" for c in socs.coordinates)
        basis, rank, pivcols, dependent, pivots = _null_space_rows(
            [rows[i] for i in kept], n, mechanical, lambda e: memo.apply("cancel", sp.cancel, e),
            functools.partial(_normalised_by_shape, memo=memo, jet=jet))
        dependent = [kept[i] for i in dependent]
        if mult:
            mult_rank = _numeric_rank([rows[i] for i in mult], n)
            rank += mult_rank
    else:
        V = sp.ImmutableSparseMatrix(0, n, {})
        rows = []
        basis = [{j: sp.S.One} for j in range(n)]
        rank, dependent, pivots, pivcols, kept = 0, [], [], [], []
    drop = rank_drop_locus(_sparse([rows[i] for i in kept], n), len(pivots), pivots) \
        if kept else ()
    dep_labels = tuple(labels[i] for i in dependent)
    for i in dependent:
        eq = socs.variational[i]
        diags.warning(f"variational constraint {eq.label} is implied by the others "
                      f"(rank of C_V is {rank} for {len(labels)} equations)", eq.location)
    if mult and rank - len(pivots) < len(mult):
        diags.error(f"the variational constraints {', '.join(labels[i] for i in mult)} are "
                    f"dependent (rank {rank - len(pivots)} for {len(mult)} rows, at random "
                    "points): their multipliers would not be determined; drop the implied ones",
                    socs.variational[mult[0]].location)
    multipliers = tuple(Multiplier(multiplier_symbol(labels[i]).name, labels[i],
                                   tuple((jet.names[j], e) for j, e in sorted(rows[i].items())),
                                   socs.variational[i].location) for i in mult)
    unknowns_jet = None
    if multipliers:
        unknowns_jet = JetSpace(jet.names + tuple(m.name for m in multipliers),
                                jet.assumptions + ((("real", True),),) * len(multipliers))
    force: dict[int, list[sp.Expr]] = {}         # column -> sum_k lambda_k V_kj terms
    for m, i in zip(multipliers, mult):
        lam = unknowns_jet.symbol(m.name)
        for j, e in rows[i].items():
            force.setdefault(j, []).append(lam * e)
    projected = []
    pivot_set = set(pivcols)                   # a list made this O(n * rank)
    free_cols = [j for j in range(n) if j not in pivot_set]
    for vec, f in zip(basis, free_cols):
        name = jet.names[f]
        working_on(f"projecting the Lagrange-d'Alembert equation along δ{name}")
        if f in force:
            # a coordinate of a multiplier group: no other row has an entry in its column,
            # so its basis vector is the unit vector (eq. glde with multipliers)
            body = expand_terms(EL[f] + sp.Add(*force[f]))
            removed = ()
            sources = tuple(labels[i] for i in mult if f in rows[i]) + ("L",)
        else:
            total = sp.Add(*[vec[j] * EL[j] for j in sorted(vec)])
            body, removed = memo.apply("cancel_nonvanishing", cancel_nonvanishing, total)
            sources = tuple(labels) + ("L",)
        projected.append(ProjectedEquation(
            f"glde[δ{name}]", body, name, removed, sources, socs.lagrangian_location))
        if body == 0:
            diags.warning(f"the Lagrange-d'Alembert equation along δ{name} vanishes identically",
                          socs.lagrangian_location)
    N = sp.ImmutableSparseMatrix(n, len(basis), {(i, k): e for k, vec in enumerate(basis)
                                                 for i, e in vec.items()})
    return VariationalElimination(socs, EL, V, rank, N, tuple(projected), drop, dep_labels,
                                  multipliers, unknowns_jet)
