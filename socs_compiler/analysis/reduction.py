"""Index reduction and elimination: the equations of motion.

Stage ``reduction``: StructuralAnalysis -> :class:`EquationsOfMotion`.

1. Algebraic elimination.  A purely algebraic equation (a state equation,
   A x = V, T = T0) that is linear in one of its unknowns with a coefficient
   nonzero on the domain is solved for it, and the solution (with its time
   derivatives) is substituted everywhere.  Unknowns of the lowest differential
   order go first, so what is differentiated in the spec (U in an energy
   balance) stays a state and what only appears underived (T) becomes an
   explicit formula (T = U/nu).
2. Removable factors.  An equation that then factors as phi * rest, with phi
   able to vanish on the domain and free of the highest derivatives (x' in the
   isothermal piston's energy balance), is replaced by rest = 0: on every
   trajectory where phi is not identically zero rest vanishes on a dense set,
   hence everywhere by continuity (../shared/notes/structural-analysis.md).
3. Pryce's Σ-method on what remains; each equation is differentiated c_i times
   (total time derivative), the original constraints are kept as invariants,
   and the highest derivatives z solve A(y) z = b(y).
"""

from __future__ import annotations

import functools
import heapq
from dataclasses import dataclass

import sympy as sp

from ..symbolic.cell_shapes import CellPartials, ShapeMemo, jet_elements
from ..diagnostics import Diagnostics, Location, working_on
from ..symbolic.jet import JetSpace, expand_terms
from ..frontend.socs import SOCS
from .signature_matrix import PryceResult, pryce
from .variational import Multiplier
from .dead_points import DeadPoints, dead_points
from .structure import (StructuralAnalysis, SystemEquation, impossible_on, jacobian_singularity,
                        readable_factor,
                        signature_matrix, system_jacobian)
from ..symbolic.algebra import (can_vanish, cancel_nonvanishing, diff_terms, factor_list, factors,
                      solve_linear, tidy)



REMOVABLE_MAX_OPS = 200      # equations searched for removable factors: at most this size


@dataclass(frozen=True)
class AlgebraicSolution:
    """An eliminated coordinate: name = expr(t, remaining coordinates)."""

    name: str
    expr: sp.Expr
    equation: str
    location: Location | None = None


@dataclass(frozen=True)
class RemovedFactor:
    equation: str
    factor: sp.Expr
    before: sp.Expr
    after: sp.Expr


@dataclass(frozen=True)
class ReducedEquation:
    label: str
    residual: sp.Expr                 # in t and the remaining coordinates' derivatives
    differentiations: int             # c_i
    sources: tuple[str, ...]
    location: Location | None = None


@dataclass(frozen=True)
class Invariant:
    """A constraint the reduced ODE preserves but does not enforce: f_i^(k), k < c_i."""

    label: str
    expr: sp.Expr


@dataclass(frozen=True)
class EquationsOfMotion:
    socs: SOCS
    unknowns: tuple[str, ...]                     # coordinates kept as differential unknowns
    orders: tuple[int, ...]                       # d_j: order of each unknown
    states: tuple[sp.Symbol, ...]                 # y: u_j^(k), k < d_j
    highest: tuple[sp.Symbol, ...]                # z: u_j^(d_j)
    A: sp.ImmutableSparseMatrix                   # A(t, y) z = b(t, y), sparse
    b: sp.ImmutableMatrix
    z_explicit: sp.ImmutableMatrix | None         # A^{-1} b when A is triangular
    algebraic: tuple[AlgebraicSolution, ...]
    equations: tuple[ReducedEquation, ...]
    invariants: tuple[Invariant, ...]
    removed_factors: tuple[RemovedFactor, ...]
    pryce: PryceResult
    singular_locus: tuple[sp.Expr, ...]
    socs_residual: tuple[SystemEquation, ...]     # projected glde + C_K in (q, q', q'')
    energy: sp.Expr                               # E = <FL(v), v> - L
    outputs: tuple[tuple[str, sp.Expr], ...]
    multipliers: tuple[Multiplier, ...] = ()      # the Lagrange multipliers among the unknowns
    unknowns_jet: JetSpace | None = None          # coordinates and multipliers (None: none)

    @property
    def dof(self) -> int:
        return self.pryce.dof

    @property
    def jet(self) -> JetSpace:
        """The coordinates' jet (the multipliers, unknowns of order 0, are not in it)."""
        return self.socs.jet

    @property
    def ujet(self) -> JetSpace:
        """The jet of the unknowns: the coordinates, then the multipliers."""
        return self.unknowns_jet if self.unknowns_jet is not None else self.socs.jet

    def state_derivatives(self) -> tuple[sp.Expr, ...]:
        """y' as expressions in y and z: the chain u^(k)' = u^(k+1)."""
        jet = self.ujet
        out = []
        for u, d in zip(self.unknowns, self.orders):
            for k in range(d):
                out.append(jet.symbol(u, k + 1))
        return tuple(out)

    def coordinate_formulas(self) -> dict[str, sp.Expr]:
        """Every coordinate as an expression in t and the states."""
        jet = self.jet
        table = {u: jet.symbol(u) for u in self.unknowns if u in jet}
        for a in self.algebraic:
            table[a.name] = a.expr
        return {n: table[n] for n in jet.names}


# --------------------------------------------------------------------------
def _substitution(name: str, expr: sp.Expr, jet: JetSpace, max_order: int) -> dict:
    subs = {jet.symbol(name, 0): expr}
    cur = expr
    for k in range(1, max_order + 1):
        cur = jet.total_derivative(cur)
        subs[jet.symbol(name, k)] = cur
    return subs






def _eliminate_algebraic(eqs: list[SystemEquation], unknowns: list[str], jet: JetSpace):
    """Repeatedly solve a purely algebraic equation for an unknown of lowest order.

    Each round takes, over every equation of order 0 and every unknown it is
    linear in (with a coefficient nonzero on the domain), the smallest key
    (order of the unknown in the whole system, not bare, size of the
    solution, equation, unknown).  The candidates live in a heap with lazy
    deletion: an entry is stale once its equation changed or the order of its
    unknown in the system changed (then it is pushed again).  A candidate's
    solution is only computed when its entry, keyed with size -1, reaches the
    top of the heap, so unknowns that are never the best choice (of higher
    order, or not bare) are never solved for.  A round touches only the
    equations and solutions that contain the eliminated unknown: on a sparse
    system the stage is about linear in its size.
    """
    solutions: list[AlgebraicSolution] = []
    alive = dict(enumerate(eqs))                 # equation id -> equation, in order
    version = dict.fromkeys(alive, 0)
    column = {u: k for k, u in enumerate(unknowns)}
    orders_of: dict[sp.Expr, dict[str, int]] = {}
    bare_of: dict[tuple[sp.Expr, str], int] = {}
    solution_of: dict[tuple[sp.Expr, str], tuple | None] = {}
    occurrences: dict[str, dict[int, int]] = {u: {} for u in unknowns}   # u -> {id: order}
    heap: list[tuple] = []
    # the equations of the cells of a chain have one shape: solved once
    partials, memo = CellPartials(jet_elements(jet)), ShapeMemo(jet_elements(jet))

    def orders(expr):
        o = orders_of.get(expr)
        if o is None:
            o = orders_of[expr] = jet.orders(expr)
        return o

    def system_order(u):
        return max(occurrences[u].values())

    def push(k, only=None):
        expr = alive[k].residual
        o = orders(expr)
        if not o or max(o.values()) > 0:        # only equations of order 0 in every unknown
            return
        for u in o:
            if u not in occurrences or (only is not None and u != only):
                continue
            bare = bare_of.get((expr, u))
            if bare is None:
                slope = partials.partials(expr, [jet.symbol(u)])[0]
                bare = bare_of[(expr, u)] = 0 if slope in (1, -1) else 1
            known = solution_of.get((expr, u), False)
            if known is None:
                continue                        # not solvable for u
            ops = -1 if known is False else known[1]
            heapq.heappush(heap, (system_order(u), bare, ops, k, column[u], version[k], u))

    in_solutions: dict[str, set[int]] = {}       # u -> solutions whose formula contains u
    coordinate_of = {jet.symbol(u): u for u in unknowns}

    def index_solution(k, expr):
        for sym in expr.free_symbols:
            w = coordinate_of.get(sym)
            if w is not None:
                in_solutions.setdefault(w, set()).add(k)

    def index(k, e):
        for u, order in orders(e.residual).items():
            if u in occurrences:
                occurrences[u][k] = order

    def unindex(k, e):
        for w in orders(e.residual):
            if w in occurrences:
                occurrences[w].pop(k, None)

    for k, e in alive.items():
        index(k, e)
    for k in alive:
        push(k)
    while True:
        best = None
        while heap:
            order, bare, ops, k, j, ver, u = heapq.heappop(heap)
            if k not in alive or version[k] != ver or u not in occurrences \
                    or system_order(u) != order:
                continue                        # stale
            expr = alive[k].residual
            if ops == -1:                       # solve now; back with its real size
                sol = memo.apply("solve_linear", solve_linear, expr, jet.symbol(u))
                solution_of[(expr, u)] = None if sol is None else (sol, sp.count_ops(sol))
                if sol is not None:
                    heapq.heappush(heap, (order, bare, solution_of[(expr, u)][1], k, j, ver, u))
                continue
            best = (k, u, solution_of[(expr, u)][0])
            break
        if best is None:
            return list(alive.values()), unknowns, solutions
        k, u, sol = best
        eq = alive.pop(k)
        working_on(f"eliminating {u} by equation {eq.label}", eq.location)
        users = sorted(i for i in occurrences[u] if i != k)
        affected = set(orders(eq.residual))
        for i in users:
            affected.update(orders(alive[i].residual))
        affected.update(w for w in map(coordinate_of.get, sol.free_symbols) if w is not None)
        affected = {w for w in affected if w in occurrences and w != u}
        before = {w: system_order(w) for w in affected if occurrences[w]}
        unindex(k, eq)
        unknowns.remove(u)
        top = max((occurrences[u][i] for i in users), default=0)   # highest derivative of u left
        del occurrences[u]
        subs = _substitution(u, sol, jet, top)
        for i in users:
            old = alive[i]
            unindex(i, old)
            new = SystemEquation(old.label, memo.apply("expand", expand_terms,
                                                       old.residual.xreplace(subs)), old.kind,
                                 old.location, old.sources)
            alive[i] = new
            version[i] += 1
            index(i, new)
        for i in users:
            push(i)
        for w in sorted(affected, key=column.__getitem__):
            if occurrences[w] and before.get(w) != system_order(w):
                for i in sorted(occurrences[w]):
                    if i not in users:
                        push(i, only=w)
        for k2 in sorted(in_solutions.pop(u, ())):
            a = solutions[k2]
            new_expr = memo.apply("tidy", tidy, a.expr.xreplace(subs))
            solutions[k2] = AlgebraicSolution(a.name, new_expr, a.equation, a.location)
            index_solution(k2, new_expr)
        solutions.append(AlgebraicSolution(u, sol, eq.label, eq.location))
        index_solution(len(solutions) - 1, sol)


def _factored(residual: sp.Expr, jet: JetSpace):
    """(body, factors dropped, the equation kept) of one residual: its numerator with
    the factors nonzero on the domain removed, then the factors that can vanish and
    are of lower order than the equation dropped (if any other factor is left).

    A residual of more than REMOVABLE_MAX_OPS operations is kept as it is: factoring
    the equations of a linkage (trigonometric polynomials of hundreds of terms) costs
    seconds each and finds nothing; the removable factors of the paper's systems sit
    in equations of a few terms (x' in the isothermal piston's energy balance)."""
    if sp.count_ops(residual) > REMOVABLE_MAX_OPS:
        return residual, (), residual
    body, _nonzero = cancel_nonvanishing(residual)
    top = jet.max_order(body)
    kept = []
    dropped = []
    for f, mult in factors(body):
        if can_vanish(f) and jet.max_order(f) < top:
            dropped.append(f)
        else:
            kept.append(f ** mult)
    if not (dropped and kept):
        return body, (), body
    coeff = factor_list(body)[0] if body.free_symbols else 1
    new = expand_terms(coeff * sp.Mul(*kept))
    if new.could_extract_minus_sign():
        new = expand_terms(-new)
    return body, tuple(dropped), new


def _remove_factors(eqs: list[SystemEquation], jet: JetSpace, diags: Diagnostics):
    removed: list[RemovedFactor] = []
    out = []
    # the cells of a chain are factored once (their equations have one shape)
    memo = ShapeMemo(jet_elements(jet))
    factored = functools.partial(_factored, jet=jet)
    for e in eqs:
        working_on(f"factors of equation {e.label}", e.location)
        body, dropped, new = memo.apply("factored", factored, e.residual)
        for f in dropped:
            removed.append(RemovedFactor(e.label, f, body, new))
            diags.note(f"equation {e.label} factors as ({sp.sstr(f)}) * ({sp.sstr(new)}) "
                       f"after substituting the constraints; the factor {sp.sstr(f)} can "
                       f"vanish, so the equation kept is {sp.sstr(new)} = 0, regular where "
                       f"{sp.sstr(f)} = 0", e.location)
        out.append(SystemEquation(e.label, new, e.kind, e.location, e.sources))
    return out, removed


def _is_triangular(A: sp.MatrixBase) -> bool:
    """Lower triangular: no nonzero entry above the diagonal (only the stored entries
    of a sparse A are visited)."""
    return all(j <= i or e == 0 for (i, j), e in A.todok().items())


def energy_function(L: sp.Expr, jet: JetSpace) -> sp.Expr:
    """E = <FL(v), v> - L (the energy of L, Sec. 3.4.2).

    dL/dv is summed over the terms of L that contain v only (linear in the
    number of cells of a chain, where sp.diff(L, v) for every v is quadratic).
    """
    containing: dict[sp.Symbol, list[sp.Expr]] = {}
    for term in sp.Add.make_args(L):
        for sym in term.free_symbols:
            containing.setdefault(sym, []).append(term)
    terms = []                          # one Add at the end: 'total +=' was quadratic
    for n in jet.names:
        v = jet.symbol(n, 1)
        terms.append(v * sp.Add(*[sp.diff(term, v) for term in containing.get(v, ())]))
    return expand_terms(sp.Add(*terms) - L)


def second_derivative(name: str, unknowns, orders, solutions, jet: JetSpace) -> sp.Expr | None:
    """name'' in t, the states and the highest derivatives z, None when the equations of
    motion do not give it (name, or an unknown its formula reads, is of first order)."""
    order = dict(zip(unknowns, orders))
    if name in order:
        return jet.symbol(name, 2) if order[name] >= 2 else None
    formula = next(a.expr for a in solutions if a.name == name)
    out = jet.total_derivative(formula, 2)
    for u, k in jet.orders(out).items():
        if u in order and k > order[u]:
            return None
    return out


def _accelerations_available(socs: SOCS, unknowns, orders, solutions, diags) -> bool:
    """Outputs may read accelerations x'' (and multipliers): an error for each x'' that the
    equations of motion do not give."""
    jet = socs.jet
    ok = True
    for o in socs.outputs:
        for n, k in jet.orders(o.expr).items():
            if k == 2 and second_derivative(n, unknowns, orders, solutions, jet) is None:
                diags.error(f"output {o.name} reads {n}'', which the equations of motion do "
                            f"not give ({n} or a coordinate its formula reads is of first order "
                            "in them); outputs may read the accelerations of coordinates of "
                            "second order only", o.location)
                ok = False
    return ok


def reduce_equations(s: StructuralAnalysis, diags: Diagnostics) -> EquationsOfMotion | None:
    """Stage ``reduction``: eliminate, cancel removable factors, reduce the index."""
    socs = s.socs
    jet = s.jet                     # the coordinates, and the multipliers of C_V rows if any
    if not s.determined:
        return None
    eqs, unknowns, solutions = _eliminate_algebraic(list(s.equations), list(s.unknowns), jet)
    eqs, removed = _remove_factors(eqs, jet, diags)
    residuals = [e.residual for e in eqs]
    where = socs.lagrangian_location
    if len(eqs) != len(unknowns):
        diags.error(f"after eliminating {', '.join(a.name for a in solutions)}, {len(eqs)} "
                    f"equations remain for {len(unknowns)} unknowns", where)
        return None
    sigma = signature_matrix(residuals, tuple(unknowns), jet)
    result = pryce(sigma)
    if result is None:
        diags.error("the reduced system is structurally singular", where)
        return None
    # Pryce: differentiate f_i c_i times; the lower derivatives stay as invariants.
    invariants: list[Invariant] = []
    top: list[sp.Expr] = []
    reduced: list[ReducedEquation] = []
    for e, c in zip(eqs, result.c):
        cur = e.residual
        if c:
            working_on(f"differentiating equation {e.label}", e.location)
        for k in range(c):
            invariants.append(Invariant(e.label if k == 0 else f"{e.label}{chr(39) * k}", cur))
            cur = expand_terms(jet.total_derivative(cur))
        top.append(cur)
        reduced.append(ReducedEquation(e.label, e.residual, c, e.sources, e.location))
    z = [jet.symbol(u, d) for u, d in zip(unknowns, result.d)]
    states = [jet.symbol(u, k) for u, d in zip(unknowns, result.d) for k in range(d)]
    # A_ij = dg_i/dz_j, differentiated only where z_j occurs in g_i (A is sparse)
    zset = set(z)
    zcol = {zj: j for j, zj in enumerate(z)}
    entries = {}
    for i, g in enumerate(top):
        for zj in sorted(g.free_symbols & zset, key=zcol.__getitem__):
            e = diff_terms(g, zj)
            if e != 0:
                entries[(i, zcol[zj])] = e
    A = sp.ImmutableSparseMatrix(len(top), len(z), entries)     # O(nnz), not n^2
    if any(e.free_symbols & zset for e in entries.values()):
        diags.error("the equations are not linear in the highest derivatives "
                    f"{', '.join(map(str, z))}; they cannot be brought to the form A z = b", where)
        return None
    zero_z = {zj: 0 for zj in z}
    b = sp.Matrix([-expand_terms(g.xreplace(zero_z)) for g in top])
    J = system_jacobian(residuals, tuple(unknowns), jet, sigma, result.c, result.d)
    found = jacobian_singularity(J, ShapeMemo(jet_elements(jet)))
    det_factors, zero = found.factors, found.identically_singular
    if zero:
        diags.error("the reduced system's Jacobian is identically singular: the highest "
                    f"derivatives {', '.join(map(str, z))} are not determined", where)
        return None
    constraints = [inv.expr for inv in invariants]
    locus = tuple(f for f in det_factors if can_vanish(f) and not impossible_on(f, constraints))
    dead = dead_points(s.variational) if locus and s.variational.multipliers else None
    if dead is not None:
        # a linkage: det A vanishes exactly where its constraint rows become dependent
        _warn_dead_points(dead, where, diags)
    else:
        for f in locus:
            diags.warning(f"the equations of motion are singular where {readable_factor(f)} = 0 "
                          "(the matrix A of A z = b is singular there)", where)
    z_explicit = None
    if _is_triangular(A):
        below: dict[int, list[int]] = {}
        for (i, j) in sorted(entries):
            if j < i:
                below.setdefault(i, []).append(j)
        sol = []
        for i in range(A.shape[0]):
            acc = b[i] - sum((A[i, j] * sol[j] for j in below.get(i, ())), sp.S.Zero)
            sol.append(sp.cancel(acc / A[i, i]))
        z_explicit = sp.ImmutableMatrix(sol)
    outputs = tuple((o.name, o.expr) for o in socs.outputs)
    if not _accelerations_available(socs, unknowns, result.d, solutions, diags):
        return None
    if not states:
        # nothing moves: every unknown is fixed by algebraic equations (e.g. L without a
        # kinetic term); compiled, but there is no state to integrate
        diags.warning("the system has no degrees of freedom: the equations fix every "
                      "coordinate at every time, so there is no state to integrate", where)
    return EquationsOfMotion(
        socs, tuple(unknowns), tuple(result.d), tuple(states), tuple(z),
        A, sp.ImmutableMatrix(b), z_explicit, tuple(solutions),
        tuple(reduced), tuple(invariants), tuple(removed), result, locus, s.equations,
        energy_function(socs.lagrangian, socs.jet), outputs,
        s.variational.multipliers, s.variational.unknowns_jet)


def _warn_dead_points(dead: DeadPoints, where: Location | None, diags: Diagnostics) -> None:
    if not dead.minors:          # a maximal minor of V that cannot vanish: never dependent
        return
    rows = ", ".join(dead.rows)
    text = [readable_factor(f) for f in dead.minors]
    vanish = f"{text[0]} = 0" if len(text) == 1 else \
        ", ".join(text[:-1]) + f" and {text[-1]} all vanish"
    diags.warning(f"the equations of motion are singular at the dead points of the mechanism, "
                  f"where the constraint rows {rows} of C_V are linearly dependent: where {vanish} "
                  f"(their maximal minors); the mass matrix is positive definite at {dead.points} "
                  "random configurations (parameters at their values), so A of A z = b is "
                  "singular exactly there", where)


def report_lines(eom: EquationsOfMotion, latex: bool = False) -> list[str]:
    out = ["  equations of motion:"]
    for a in eom.algebraic:
        out.append(f"    {a.name} = {sp.sstr(a.expr)}   (from {a.equation})")
    for r in eom.removed_factors:
        out.append(f"    {r.equation}: removable factor {sp.sstr(r.factor)} cancelled")
    for e in eom.equations:
        d = f"   [differentiated {e.differentiations}x]" if e.differentiations else ""
        out.append(f"    {e.label}: {sp.sstr(e.residual)} = 0{d}")
        if latex:
            out.append(f"      LaTeX: {sp.latex(e.residual)} = 0")
    if eom.z_explicit is not None:
        for zj, v in zip(eom.highest, eom.z_explicit):
            out.append(f"    {zj} = {sp.sstr(v)}")
            if latex:
                out.append(f"      LaTeX: {sp.latex(zj)} = {sp.latex(v)}")
    else:
        out.append(f"    highest derivatives {', '.join(map(str, eom.highest))} from A z = b "
                   f"({eom.A.shape[0]}x{eom.A.shape[0]}, solved numerically)")
    out.append("    state vector y = (" + ", ".join(map(str, eom.states)) + ")")
    out.append(f"    degrees of freedom: {eom.dof}"
               + (f" ({len(eom.states)} states with {len(eom.invariants)} invariants)"
                  if eom.invariants else ""))
    for inv in eom.invariants:
        out.append(f"    invariant {inv.label}: {sp.sstr(inv.expr)} = 0")
    return out
