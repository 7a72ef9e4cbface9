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
from ..diagnostics import Diagnostics, Location
from ..symbolic.jet import JetSpace, derivative_name, expand_terms
from ..frontend.socs import SOCS
from .signature_matrix import (PryceResult, SignatureRow, block_triangular, dulmage_mendelsohn,
                               pryce)
from ..symbolic.algebra import can_vanish, factors
from .variational import VariationalElimination

DETERMINED = "determined"
UNDER = "under-determined"
OVER = "over-determined"
SINGULAR = "structurally singular"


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

    @property
    def dof(self) -> int | None:
        return self.pryce.dof if self.pryce else None

    @property
    def determined(self) -> bool:
        return self.verdict == DETERMINED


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


def jacobian_determinant_factors(J: sp.MatrixBase, memo: ShapeMemo | None = None
                                 ) -> tuple[list[sp.Expr], bool]:
    """Irreducible factors of det J via its block-triangular form; (factors, identically_zero).

    Only the nonzero entries are visited (J may be sparse), and a determinant is
    formed per diagonal block of the block-triangular form, never of J itself;
    ``memo`` factors the blocks of one entry once per shape (the cells of a chain).
    """
    n = J.shape[0]
    nonzero = {k: e for k, e in J.todok().items() if e != 0}
    keys = sorted(nonzero)
    pattern = scipy.sparse.csr_array(
        (np.ones(len(keys), dtype=bool), ([i for i, _ in keys], [j for _, j in keys])),
        shape=(n, n)) if keys else scipy.sparse.csr_array((n, n), dtype=bool)
    dm = dulmage_mendelsohn(pattern)
    if len(dm.matching) < n:
        return [], True
    out: list[sp.Expr] = []
    seen: set[sp.Expr] = set()
    for rows, cols in block_triangular(pattern, dm.matching):
        if len(rows) > 1:
            block = sp.Matrix(len(rows), len(cols),
                              lambda a, b: nonzero.get((rows[a], cols[b]), sp.S.Zero))
            fs = _determinant_factors(block.det(method="berkowitz"))
        else:
            entry = nonzero.get((rows[0], cols[0]), sp.S.Zero)
            fs = memo.apply("det factors", _determinant_factors, entry) if memo is not None \
                else _determinant_factors(entry)
        if fs is None:
            return [], True
        for f in fs:
            if f not in seen:
                seen.add(f)
                out.append(f)
    return out, False


def analyse_structure(var: VariationalElimination, diags: Diagnostics) -> StructuralAnalysis:
    """Stage ``structure``: Pryce's Σ-method on N^T EL = 0 together with C_K."""
    socs = var.socs
    jet = socs.jet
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
    det_factors, zero = jacobian_determinant_factors(J, memo)
    if zero:
        diags.error("the system Jacobian of Pryce's method is identically singular: the "
                    "equations hide a dependency (the structure promises "
                    f"{result.dof} degrees of freedom, but the equations do not determine the "
                    "highest derivatives); reformulate the constraints", where)
        return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, SINGULAR, result,
                                  jacobian=J)
    locus = tuple(f for f in det_factors if can_vanish(f))
    return StructuralAnalysis(socs, var, tuple(eqs), unknowns, sigma, DETERMINED, result,
                              (), (), J, tuple(det_factors), locus)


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
        thermal = [u for u in free if socs.coordinate(u).group == "T"]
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
        if s.singular_locus:
            out.append("    system Jacobian singular where "
                       + " or ".join(f"{sp.sstr(f)} = 0" for f in s.singular_locus))
        else:
            out.append("    system Jacobian nonsingular on the domain")
    return out
