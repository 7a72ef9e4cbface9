"""Structural analysis of the full system: projected equations + C_K.

Stage ``structure``: VariationalElimination -> :class:`StructuralAnalysis`.

The n unknown functions q_j(t) must satisfy N^T EL = 0 and C_K: equations
of mixed differential order.  Pryce's Σ-method (signature matrix, highest
value transversal, offsets c_i, d_j; see ../shared/notes/structural-analysis.md)
tells how often each equation must be differentiated, the order of each
coordinate and the number of degrees of freedom; the Dulmage-Mendelsohn
decomposition names the quantities left free (under-determined) or the
redundant equations (over-determined).  The system Jacobian is factored to
report where it is singular on the declared domain.
"""

from __future__ import annotations

from dataclasses import dataclass

from functools import partial
from itertools import compress
from operator import is_not

import numpy as np
import scipy.sparse
import sympy as sp

from ..symbolic.cell_shapes import CellPartials, ShapeMemo, jet_elements
from ..diagnostics import Diagnostics, Location, working_on
from ..symbolic.jet import JetSpace, derivative_name, expand_terms
from ..frontend.socs import SOCS
from .signature_matrix import (PryceResult, SignatureRow, block_triangular, dulmage_mendelsohn,
                               pryce)
from ..symbolic.algebra import can_vanish, factors
from .consistency import generic_rank_and_points
from .variational import VariationalElimination

# a block of the system Jacobian whose determinant is expanded and factored: at most
# this many unknowns and this many operations in its entries (else: a numeric rank test)
SYMBOLIC_MAX_BLOCK = 4
SYMBOLIC_MAX_OPS = 400
# a singular factor printed longer than this is named, not printed
READABLE_FACTOR = 160
# a factor of a singular locus is tested against the constraints (a Groebner basis) when
# it and they are polynomials of at most this degree, at most this many of them
MANIFOLD_MAX_DEGREE = 4
MANIFOLD_MAX_POLYNOMIALS = 8

DETERMINED = "determined"
UNDER = "under-determined"
OVER = "over-determined"
SINGULAR = "structurally singular"
# The structure has a transversal but det J = 0 everywhere: one verdict for the
# error and the report, so that stdout and stderr never disagree (issue 17, class 5).
JACOBIAN_SINGULAR = "singular (identically singular system Jacobian)"


@dataclass(frozen=True)
class SystemEquation:
    """One equation f(t, q, q', q'') = 0 of the full system, with provenance."""

    label: str
    residual: sp.Expr
    kind: str                        # 'glde' (projected) or 'kinematic'
    location: Location | None = None
    sources: tuple[str, ...] = ()


@dataclass(frozen=True)
class StructuralAnalysis:
    socs: SOCS
    variational: VariationalElimination
    equations: tuple[SystemEquation, ...]
    unknowns: tuple[str, ...]
    sigma: tuple[SignatureRow, ...]           # rows read as tuples of int | None
    verdict: str
    pryce: PryceResult | None
    free_unknowns: tuple[str, ...] = ()
    redundant_equations: tuple[str, ...] = ()
    jacobian: sp.ImmutableSparseMatrix | None = None
    jacobian_det_factors: tuple[sp.Expr, ...] = ()
    singular_locus: tuple[sp.Expr, ...] = ()       # factors of det J that can vanish on the domain
    numeric_blocks: int = 0                         # blocks of J found regular numerically

    @property
    def dof(self) -> int | None:
        return self.pryce.dof if self.pryce else None

    @property
    def jet(self) -> JetSpace:
        """The jet of the unknowns: the coordinates, then the multipliers."""
        return self.variational.jet

    @property
    def determined(self) -> bool:
        return self.verdict == DETERMINED


def readable_factor(f: sp.Expr) -> str:
    """A factor of a singular locus as printed: itself, or (if longer than
    :data:`READABLE_FACTOR` characters) what it is a polynomial in."""
    text = sp.sstr(f)
    if len(text) <= READABLE_FACTOR:
        return text
    names = ", ".join(sorted(map(str, f.free_symbols)))
    return f"<an expression of {len(text)} characters in {names}>"


def impossible_on(f: sp.Expr, constraints) -> bool:
    """True when f = 0 has no solution on the constraints = 0 (their Groebner basis with f
    is [1]: no complex, hence no real, solution); False when it may have one or the test
    does not apply (not polynomials, or too large: see MANIFOLD_MAX_*).  A singular
    locus must be about the trajectories, not about points no trajectory reaches
    (y^2 + y z + z^2 = 0 on a great circle of the unit sphere)."""
    symbols = set(f.free_symbols)
    chosen: list[sp.Expr] = []
    pending = [c for c in constraints if c != 0]
    grew = True
    while grew:                           # the constraints connected to f through symbols
        grew = False
        for c in list(pending):
            if c.free_symbols & symbols:
                chosen.append(c)
                symbols |= c.free_symbols
                pending.remove(c)
                grew = True
    if not chosen or len(chosen) + 1 > MANIFOLD_MAX_POLYNOMIALS:
        return False
    gens = sorted(symbols, key=sp.default_sort_key)
    polys = []
    for e in [f, *chosen]:
        num = sp.fraction(sp.together(e))[0]
        if not num.is_polynomial(*gens):
            return False
        poly = sp.Poly(num, *gens)
        if poly.total_degree() > MANIFOLD_MAX_DEGREE or not poly.domain.is_Exact:
            return False
        polys.append(poly.as_expr())
    try:
        basis = sp.groebner(polys, *gens, order="grevlex")
    except (sp.PolynomialError, NotImplementedError):          # pragma: no cover
        return False
    return list(basis.exprs) == [1]


def signature_matrix(residuals, unknowns: tuple[str, ...], jet: JetSpace):
    """σ_ij: highest order of q_j in f_i, None (−∞) where q_j does not occur."""
    column = {u: j for j, u in enumerate(unknowns)}
    rows = []
    for r in residuals:
        entries = {column[u]: k for u, k in jet.orders(r).items() if u in column}
        rows.append(SignatureRow(len(unknowns), entries))   # sparse: O(N) for N cells
    return tuple(rows)


def _sparse_pattern(sigma) -> scipy.sparse.csr_array:
    """The occurrence pattern of a signature matrix, as scipy.sparse (O(nnz) afterwards)."""
    m = len(sigma)
    n = len(sigma[0]) if m else 0
    rows, cols = [], []
    for i, row in enumerate(sigma):
        js = list(row.entries) if isinstance(row, SignatureRow) else \
            list(compress(range(n), map(partial(is_not, None), row)))
        rows += [i] * len(js)
        cols += js
    return scipy.sparse.csr_array((np.ones(len(rows), dtype=bool), (rows, cols)), shape=(m, n))


def system_jacobian(residuals, unknowns, jet: JetSpace, sigma, c, d) -> sp.ImmutableSparseMatrix:
    """J_ij = ∂f_i/∂q_j^(σ_ij) where d_j − c_i = σ_ij (the undifferentiated f_i; notes).

    Sparse: only the entries of the pattern are differentiated.
    """
    n = len(unknowns)
    column = {u: j for j, u in enumerate(unknowns)}
    entries = {}
    partials = CellPartials(jet_elements(jet))      # the cells of a chain share them
    working_on("the system Jacobian")
    for i, r in enumerate(residuals):
        at = [(u, s, column[u]) for u, s in sorted(jet.orders(r).items())
              if u in column and d[column[u]] - c[i] == s]
        for (u, s, j), e in zip(at, partials.partials(r, [jet.symbol(u, s) for u, s, _ in at])):
            if e != 0:
                entries[(i, j)] = e
    return sp.ImmutableSparseMatrix(len(residuals), n, entries)


def _determinant_factors(det: sp.Expr) -> tuple[sp.Expr, ...] | None:
    """The irreducible factors of a block's determinant; None if it vanishes."""
    det = sp.cancel(det)
    if det == 0:
        return None
    num = sp.fraction(sp.together(det))[0]
    if num.has(sp.sin, sp.cos, sp.tan, sp.sinh, sp.cosh) and sp.count_ops(num) < 200:
        num = sp.trigsimp(num)              # sin^2 + cos^2 is not a singular locus
    return tuple(f for f, _ in factors(num))


def _btf_blocks(J: sp.MatrixBase):
    """(nonzero entries, diagonal blocks of the block-triangular form) of J; None when J
    has no perfect matching (structurally singular)."""
    n = J.shape[0]
    nonzero = {k: e for k, e in J.todok().items() if e != 0}
    keys = sorted(nonzero)
    pattern = scipy.sparse.csr_array(
        (np.ones(len(keys), dtype=bool), ([i for i, _ in keys], [j for _, j in keys])),
        shape=(n, n)) if keys else scipy.sparse.csr_array((n, n), dtype=bool)
    dm = dulmage_mendelsohn(pattern)
    if len(dm.matching) < n:
        return nonzero, None
    return nonzero, block_triangular(pattern, dm.matching)


def jacobian_determinant_factors(J: sp.MatrixBase, memo: ShapeMemo | None = None
                                 ) -> tuple[list[sp.Expr], bool]:
    """Irreducible factors of det J via its block-triangular form; (factors, identically_zero).

    Only the nonzero entries are visited (J may be sparse), and a determinant is
    formed per diagonal block of the block-triangular form, never of J itself;
    ``memo`` factors the blocks of one entry once per shape (the cells of a chain).
    """
    found = jacobian_singularity(J, memo, numeric=False)
    return list(found.factors), found.identically_singular


@dataclass(frozen=True)
class Singularity:
    """What is known of det J = 0 on the domain.

    ``factors``: the irreducible factors of the determinants of the blocks decided
    symbolically; ``numeric_blocks``: the blocks too large for that (more than
    :data:`SYMBOLIC_MAX_BLOCK` unknowns, or entries with more than
    :data:`SYMBOLIC_MAX_OPS` operations), found of full rank at a random point of
    the domain (their singular locus, if any, is not computed)."""

    factors: tuple[sp.Expr, ...] = ()
    identically_singular: bool = False
    numeric_blocks: int = 0
    points: int = 0


def _symbolic_block(block: sp.MatrixBase) -> bool:
    """Whether a determinant of this block is cheap enough to expand and factor."""
    if block.shape[0] > SYMBOLIC_MAX_BLOCK:
        return False
    return sum(sp.count_ops(e) for e in block if e != 0) <= SYMBOLIC_MAX_OPS


def jacobian_singularity(J: sp.MatrixBase, memo: ShapeMemo | None = None, *,
                         numeric: bool = True) -> Singularity:
    """det J on the domain, block by block of the block-triangular form of J.

    A small block's determinant is expanded and factored (the factors that can
    vanish are a singular locus to report).  A larger block (a linkage's
    [M V^T; G 0], 13 x 13 for Andrews' mechanism) is decided by its rank at random
    points of the domain (:func:`~socs_compiler.analysis.consistency.generic_rank`):
    full rank at one point proves det J is not identically zero; a block found
    singular at every point is reported identically singular, wrongly only if each
    random point lies on the zero set of a nonzero analytic det (probability zero,
    up to the 30-digit rounding of the test).  ``numeric=False`` forces the symbolic
    way for every block.
    """
    nonzero, blocks = _btf_blocks(J)
    if blocks is None:
        return Singularity((), True)
    out: list[sp.Expr] = []
    seen: set[sp.Expr] = set()
    numeric_blocks, points = 0, 0
    for rows, cols in blocks:
        if len(rows) > 1:
            block = sp.Matrix(len(rows), len(cols),
                              lambda a, b: nonzero.get((rows[a], cols[b]), sp.S.Zero))
            if numeric and not _symbolic_block(block):
                rank, tried = generic_rank_and_points(block.tolist())
                numeric_blocks += 1
                points = max(points, tried)
                if rank < len(rows):
                    return Singularity(tuple(out), True, numeric_blocks, points)
                continue
            fs = _determinant_factors(block.det(method="berkowitz"))
        else:
            entry = nonzero.get((rows[0], cols[0]), sp.S.Zero)
            fs = memo.apply("det factors", _determinant_factors, entry) if memo is not None \
                else _determinant_factors(entry)
        if fs is None:
            return Singularity(tuple(out), True, numeric_blocks, points)
        for f in fs:
            if f not in seen:
                seen.add(f)
                out.append(f)
    return Singularity(tuple(out), False, numeric_blocks, points)


def analyse_structure(var: VariationalElimination, diags: Diagnostics) -> StructuralAnalysis:
    """Stage ``structure``: Pryce's Σ-method on N^T EL = 0 together with C_K."""
    socs = var.socs
    jet = var.jet                   # the coordinates, and the multipliers of C_V rows if any
    eqs = [SystemEquation(p.label, p.residual, "glde", p.location, p.sources)
           for p in var.projected if p.residual != 0]
    memo = ShapeMemo(jet_elements(jet))            # the cells of a chain: once per shape
    eqs += [SystemEquation(e.label, memo.apply("expand", expand_terms, e.residual), "kinematic",
                           e.location, (e.label,))
            for e in socs.kinematic]
    unknowns = jet.names
    residuals = [e.residual for e in eqs]
    sigma = signature_matrix(residuals, unknowns, jet)
    dm = dulmage_mendelsohn(_sparse_pattern(sigma))
    free = tuple(unknowns[j] for j in dm.under_cols)
    redundant = tuple(eqs[i].label for i in dm.over_rows)
    where = socs.lagrangian_location
    if dm.under_cols or dm.over_rows:
        verdict = UNDER if dm.under_cols and not dm.over_rows else \
            OVER if dm.over_rows and not dm.under_cols else SINGULAR
        _report_not_determined(verdict, eqs, unknowns, dm, socs, diags)
        return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, verdict, None,
                                  free, redundant)
    result = pryce(sigma)
    if result is None:        # cannot happen with a perfect matching, kept as a guard
        diags.error("the system is structurally singular: no transversal of the signature "
                    "matrix", where)
        return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, SINGULAR, None)
    J = system_jacobian(residuals, unknowns, jet, sigma, result.c, result.d)
    found = jacobian_singularity(J, memo)
    det_factors, zero = list(found.factors), found.identically_singular
    if zero:
        diags.error("the system Jacobian of Pryce's method is identically singular: the "
                    "equations hide a dependency (the structure promises "
                    f"{result.dof} degrees of freedom, but the equations do not determine the "
                    "highest derivatives); reformulate the constraints", where)
        return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, JACOBIAN_SINGULAR,
                                  result, jacobian=J)
    constraints = [e.residual for e in eqs if e.kind == "kinematic"]
    locus = tuple(f for f in det_factors if can_vanish(f) and not impossible_on(f, constraints))
    return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, DETERMINED, result,
                              (), (), J, tuple(det_factors), locus, found.numeric_blocks)


def _report_not_determined(verdict, eqs, unknowns, dm, socs, diags) -> None:
    n_eq, n_un = len(eqs), len(unknowns)
    where = socs.lagrangian_location
    notes = []
    if dm.under_cols:
        free = [unknowns[j] for j in dm.under_cols]
        rows = [eqs[i].label for i in dm.under_rows]
        k = len(free) - len(rows)
        msg = (f"{verdict}: {n_eq} equation{'s' * (n_eq != 1)} for {n_un} unknowns; "
               f"{', '.join(free)} {'is' if len(free) == 1 else 'are'} not determined "
               f"({k} of them can be prescribed freely"
               + (f"; they enter only {', '.join(rows)}" if rows else "") + ")")
        coordinates = set(socs.jet.names)        # not the multipliers of C_V rows
        thermal = [u for u in free if u in coordinates and socs.coordinate(u).group == "T"]
        if thermal:
            notes.append(("no heat law fixes the thermodynamic quantities "
                          f"{', '.join(thermal)}: add an energy balance with the heat exchanged "
                          "(eq. cke, e.g. Fourier's law); without one, the Second Law condition "
                          "dS >= đQ/T (eq. cond) is all that restricts them", None))
    else:
        msg = ""
    if dm.over_rows:
        red = [eqs[i] for i in dm.over_rows]
        cols = [unknowns[j] for j in dm.over_cols]
        text = (f"{verdict}: {n_eq} equations for {n_un} unknowns; the equations "
                f"{', '.join(e.label for e in red)} over-determine "
                f"{', '.join(cols) if cols else 'no unknown'}: remove the redundant ones or "
                "check them for consistency")
        msg = f"{msg}; {text}" if msg else text
        for e in red:
            notes.append((f"equation {e.label} is part of the over-determined set", e.location))
    diags.error(msg, where, notes)


def report_lines(s: StructuralAnalysis, max_matrix: int | None = None) -> list[str]:
    """The lines of ``socs check``; the signature matrix only up to ``max_matrix``
    unknowns (None: always)."""
    out = [f"  structure: {len(s.equations)} equations in {len(s.unknowns)} unknowns "
           f"({', '.join(s.unknowns)}): {s.verdict}"]
    if s.free_unknowns:
        out.append(f"    left free: {', '.join(s.free_unknowns)}")
    if s.redundant_equations:
        out.append(f"    redundant: {', '.join(s.redundant_equations)}")
    if s.pryce is not None:
        p = s.pryce
        if max_matrix is None or len(s.unknowns) <= max_matrix:
            out.append("    signature matrix (rows: equations, columns: "
                       + ", ".join(s.unknowns) + "):")
            for e, row in zip(s.equations, s.sigma):
                cells = " ".join(f"{'-' if v is None else v:>2}" for v in row)
                out.append(f"      {cells}   {e.label}")
        else:
            entries = sum(len(row.entries) for row in s.sigma)
            out.append(f"    signature matrix: {len(s.equations)} x {len(s.unknowns)}, {entries} "
                       f"finite entries (printed up to {max_matrix} unknowns; "
                       "socs check --full prints it)")
        out.append("    offsets: c = (" + ", ".join(map(str, p.c)) + "), d = ("
                   + ", ".join(map(str, p.d)) + ")")
        diffs = [f"{e.label} x{c}" for e, c in zip(s.equations, p.c) if c]
        out.append("    differentiate: " + (", ".join(diffs) if diffs else "nothing"))
        orders = [derivative_name(u, k) for u, k in zip(s.unknowns, p.d)]
        out.append("    highest derivatives: " + ", ".join(orders))
        out.append(f"    degrees of freedom: {p.dof}; structural index {p.index}")
        if s.verdict == JACOBIAN_SINGULAR:
            out.append("    system Jacobian identically singular: the equations do not "
                       "determine the highest derivatives")
        elif s.singular_locus:
            out.append("    system Jacobian singular where "
                       + " or ".join(f"{readable_factor(f)} = 0" for f in s.singular_locus))
        if s.verdict == JACOBIAN_SINGULAR:
            pass
        elif s.numeric_blocks:
            out.append(f"    system Jacobian: {s.numeric_blocks} block{'s' * (s.numeric_blocks != 1)} "
                       "of full rank at random points of the domain (numeric test; where "
                       "such a block is singular is not computed)")
        elif not s.singular_locus:
            out.append("    system Jacobian nonsingular on the domain")
    return out
