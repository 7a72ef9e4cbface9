"""The expressions of every generated function, for every target: one Block each.

From the equations of motion: the state layout (:class:`Layout`), the domain
checks, the highest derivatives (closed forms or the blocks of A z = b), the
rhs and its Jacobian's pattern, the implicit and SOCS residuals and their
Jacobians, coordinates, invariants, outputs and the derivatives NAME_init
needs.  The C and numpy emitters print the same blocks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import sympy as sp

from ..analysis.block_solve import (
    BlockSolve,
    StructurallySingular,
    closed_forms,
    plan_block_solve,
)
from ..analysis.reduction import EquationsOfMotion, second_derivative
from ..diagnostics import working_on
from ..frontend.socs import LAGRANGIAN_ENERGY
from ..symbolic.cell_shapes import CellPartials, ShapeMemo
from ..symbolic.jet import TIME, JetSpace
from .cell_loops import elements_for
from .expression_ir import (
    STATUS_PARAMETER_DOMAIN,
    STATUS_STATE_DOMAIN,
    Accessors,
    Block,
    Check,
    build_block,
)
from .generated import EmitError
from .param_jacobian import ParamJacobian, build_param_jacobian
from .value_jacobian import ClosedDz, ValueJacobian, build_value_jacobian


# --------------------------------------------------------------------------
# Symbolic pieces
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Layout:
    eom: EquationsOfMotion
    jet: JetSpace
    states: tuple[sp.Symbol, ...]
    highest: tuple[sp.Symbol, ...]
    params: tuple[sp.Symbol, ...]
    # one Accessors object per argument set: the memos of cell_loops.elements_for are
    # kept per object, so the C and numpy formatters share theirs
    _made: dict = field(default_factory=dict, compare=False, repr=False)

    def accessors(self, y="y", p="p", z="z", t="t") -> Accessors:
        key = (y, p, z, t)
        if key not in self._made:
            self._made[key] = self._new_accessors(y, p, z, t)
        return self._made[key]

    def _new_accessors(self, y, p, z, t) -> Accessors:
        table = {s: f"{y}[{i}]" for i, s in enumerate(self.states)}
        table.update({s: f"{z}[{j}]" for j, s in enumerate(self.highest)})
        table.update({s: f"{p}[{k}]" for k, s in enumerate(self.params)})
        table.update({s: f"yd[{i}]" for i, s in enumerate(_yd_symbols(len(self.states)))})
        table[TIME] = t
        return Accessors(table)


def _yd_symbols(n: int) -> tuple[sp.Symbol, ...]:
    """Symbols of y' in the implicit residual ('[' never occurs in a jet name)."""
    return tuple(sp.Symbol(f"yd[{i}]", real=True) for i in range(n))


def phase_accessors(layout: Layout) -> Accessors:
    """q[i], qd[i], qdd[i] for the coordinates and their derivatives, p[k], t
    (one object per layout, as layout.accessors())."""
    if "phase" not in layout._made:
        layout._made["phase"] = _new_phase_accessors(layout)
    return layout._made["phase"]


def _new_phase_accessors(layout: Layout) -> Accessors:
    table = {}
    for i, n in enumerate(layout.jet.names):
        for k, arr in enumerate(("q", "qd", "qdd")):
            table[layout.jet.symbol(n, k)] = f"{arr}[{i}]"
    table.update({s: f"p[{k}]" for k, s in enumerate(layout.params)})
    for k, m in enumerate(layout.eom.multipliers):      # socs_residual's multipliers
        table[layout.eom.ujet.symbol(m.name)] = f"lam[{k}]"
    table[TIME] = "t"
    return Accessors(table)


def _velocity_table(eom: EquationsOfMotion, partials: CellPartials
                    ) -> dict[str, tuple[sp.Expr, sp.Expr]]:
    """name -> (q, q') as expressions in t, y and z: q' is the total derivative of
    q's formula (d/dt + the sum of q^(k+1) d/dq^(k)), its partials shared by cells."""
    jet = eom.jet
    formulas = eom.coordinate_formulas()
    out = {}
    for n in jet.names:
        f = formulas[n]
        if n in eom.unknowns:
            out[n] = (f, jet.symbol(n, 1))
            continue
        out[n] = (f, jet.total_derivative(f, partials=partials.partials))
    return out


def _phase_substitution(eom: EquationsOfMotion, table: dict[str, tuple[sp.Expr, sp.Expr]]
                        ) -> dict[sp.Symbol, sp.Expr]:
    """q -> its formula in y and z, q' -> the total derivative of that (``table``)."""
    jet = eom.jet
    subs = {}
    for n, (q, qd) in table.items():
        subs[jet.symbol(n, 0)] = q
        subs[jet.symbol(n, 1)] = qd
    return subs


def output_list(eom: EquationsOfMotion) -> list[tuple[str, str, sp.Expr]]:
    """(name, description, expr in q, q'): the Lagrangian's energy first, then the spec's."""
    descr = {o.name: o.description for o in eom.socs.outputs}
    out = [(LAGRANGIAN_ENERGY, "energy of the Lagrangian, E = <FL(v), v> - L", eom.energy)]
    for n, e in eom.outputs:
        out.append((n, descr.get(n) or "", e))
    return out


_FLIPPED = {">": "<", "<": ">", ">=": "<=", "<=": ">="}


def _positive_by(relation: str, bound: sp.Expr) -> bool:
    """Whether ``s relation bound`` makes s positive."""
    return (relation == ">" and bound >= 0) or (relation == ">=" and bound > 0)


def _sign_reduced(expr: sp.Expr, relation: str, positive: set) -> tuple[sp.Expr, str]:
    """``expr relation 0`` with the factors of expr known to be positive left out (and
    a negative number factor turned into a flipped relation): the same condition
    once those factors are checked, without their divisions and products."""
    kept = []
    for f in sp.Mul.make_args(expr):
        base = f.base if isinstance(f, sp.Pow) and f.exp.is_real else f
        if base in positive or (f.is_number and f.is_positive):
            continue
        if f.is_number and f.is_negative:
            relation = _FLIPPED[relation]
            continue
        kept.append(f)
    return sp.Mul(*kept), relation


def _domain_checks(eom: EquationsOfMotion, formulas: dict | None = None) -> list[Check]:
    """The checks of the declared domains: the parameters', then the coordinates' in
    the order of the spec.  On the states y (``formulas`` None), a coordinate's
    condition against 0 drops the factors of its formula that earlier checks
    already made positive: P = U/(alpha A x) > 0 is checked as U > 0 once alpha,
    A and x are, and T = U/(alpha N0 R) > 0 is then already checked."""
    checks = []
    positive: set = set()
    for prm in eom.socs.parameters:
        if prm.domain is not None:
            checks.append(Check(prm.symbol, prm.domain.relation, prm.domain.bound,
                                STATUS_PARAMETER_DOMAIN,
                                f"parameter domain {prm.domain.text(prm.name)}"))
            if _positive_by(prm.domain.relation, prm.domain.bound):
                positive.add(prm.symbol)
    reduce = formulas is None
    formulas = eom.coordinate_formulas() if formulas is None else formulas
    done = set()
    for c in eom.socs.coordinates:
        if c.domain is None:
            continue
        expr, relation, bound = formulas[c.name], c.domain.relation, c.domain.bound
        if reduce and bound == 0 and relation in _FLIPPED:
            expr, relation = _sign_reduced(expr, relation, positive)
            if expr == 1:
                continue                # every factor is already positive: 1 > 0
        if (expr, relation, bound) in done:
            continue
        done.add((expr, relation, bound))
        checks.append(Check(expr, relation, bound, STATUS_STATE_DOMAIN,
                            f"coordinate domain {c.domain.text(c.name)}"))
        if isinstance(expr, sp.Symbol) and _positive_by(relation, bound):
            positive.add(expr)
    return checks


def _sparse_derivatives(exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol],
                        partials: CellPartials) -> list[tuple[int, int, sp.Expr]]:
    """(row, column, d exprs[row] / d symbols[column]) for the structural nonzeros only.

    Only the symbols that occur in an expression are differentiated (the pattern
    is read off the free symbols), row by row, columns ascending: never the
    dense len(exprs) x len(symbols) matrix.  The cells of a chain share their
    derivatives through ``partials``.
    """
    col = {s: i for i, s in enumerate(symbols)}
    out = []
    for r, e in enumerate(exprs):
        cols = sorted(col[s] for s in e.free_symbols if s in col)
        for i, d in zip(cols, partials.partials(e, [symbols[i] for i in cols])):
            if d != 0:
                out.append((r, i, d))
    return out


@dataclass(frozen=True)
class Functions:
    domain: Block
    domain_q: Block               # the same checks on q (for socs_residual)
    residual: Block               # G(t, y, y') = 0
    residual_jac: Block           # structural nonzeros of dG/dy then of dG/dy'
    residual_jac_index: tuple[tuple[int, int, int], ...]   # (0 dG/dy | 1 dG/dy', row, col)
    socs_residual: Block          # projected glde + C_K in (q, q', q'')
    socs_jac: Block               # nonzeros of d/dq, d/dq', d/dq'' (each NSOCS x NQ)
    socs_jac_index: tuple[tuple[int, int, int], ...]       # (0 q | 1 q' | 2 q'', row, col)
    init_jac: Block               # nonzeros of dq/dy, dqd/dy, dqd/dz, dr/dy, dr/dz
    init_jac_index: tuple[int, ...]                        # flat index in D of each output
    init_jac_size: int            # length of D (NQ*(2 NY + NZ) + NINV*(NY + NZ))
    zsolve: Block                 # structural nonzeros of A (row-major), then b
    a_index: tuple[int, ...]      # flat row-major index i*NZ + j of each A output
    plan: BlockSolve              # the block-triangular solve of A z = b and of dz/dy
    closed: dict                  # unknown j -> its closed form (block_solve.closed_forms)
    c_zsolve: Block               # C: closed z_j, then A's entries and b of the other rows
    c_zsolve_targets: tuple[str, ...]
    c_dz: Block                   # C: d z_j/dy of the closed z_j, then R of the other rows
    c_dz_targets: tuple[str, ...]
    c_jac_values: Block | None    # C: the nonzeros of df/dy when every z_j is closed
    rhs: Block
    jac: Block                    # structural nonzeros of R = ∂b/∂y - (∂A/∂y) z in CSC order
    r_csc: tuple[tuple[int, ...], tuple[int, ...]]     # column pointers, row indices of R
    coordinates: Block            # q then qd
    invariants: Block
    outputs: Block
    explicit: bool                # A is triangular (informational: the LU is used anyway)
    chain: tuple[tuple[int, int], ...]      # (row, column) unit entries of J
    zrow: tuple[tuple[int, int], ...]       # (row of J, index j of z)
    sparsity: tuple[tuple[int, int], ...]
    # Lagrange multipliers (C_V rows in multiplier form): z holds them beside the
    # accelerations, so G(t, y, y') is y' - f(t, y), and socs_residual projects the
    # rows of eq. glde on ker V at run time (see MultiplierRows)
    multiplier_rows: MultiplierRows | None = None
    jac_p: ParamJacobian | None = None      # df/dp (NAME_jac_p)
    # z holds an unknown that is no state's derivative (an algebraic coordinate solved
    # with the accelerations): the implicit form is G = y' - f(t, y) as well
    z_beyond_states: bool = False
    # dr/dy of the invariants (NAME_invariants_jac): init_jac's own dr/dy entries, each at
    # its flat row-major index r * NY + i (the invariants never read z: see build_functions)
    invariants_jac: Block = field(default_factory=lambda: build_block([]))
    invariants_jac_index: tuple[int, ...] = ()
    outputs_jac: ValueJacobian | None = None        # d out/dy, d out/dp (NAME_outputs_jac)
    coordinates_jac: ValueJacobian | None = None    # d(q, qd)/dy, d(q, qd)/dp

    @property
    def ode_residual(self) -> bool:
        return self.multiplier_rows is not None or self.z_beyond_states


@dataclass(frozen=True)
class MultiplierRows:
    """What NAME_socs_residual needs where C_V rows are in multiplier form.

    The rows of eq. glde of those coordinates are EL_i + sum_k lam_k V_ki with the
    multipliers as inputs (``lam[k]``).  At a point of the jet the residual takes the
    lam that minimise it: (V V^T) lam = -V EL, so that it is the component of EL
    outside the row space of V (zero iff N^T EL = 0 for a basis N of ker V,
    eq. glde).  Its derivative along a direction s of (q, q', q'') is
    w + V^T dlam with w the derivative at fixed lam and
    (V V^T) dlam = -(dV/ds) r - V w (V does not depend on q'')."""

    count: int                                  # NMULT
    glde_row: tuple[int, ...]                   # per coordinate: its row in socs_residual, or -1
    V: Block                                    # the entries of V (row k, coordinate i)
    V_index: tuple[int, ...]                    # k * NQ + i of each
    dV: Block                                   # d V_ki / d q_j, then d V_ki / d q'_j
    dV_index: tuple[tuple[int, int, int, int], ...]   # (0 q | 1 q', k, i, j) of each


def build_functions(eom: EquationsOfMotion, layout: Layout) -> Functions:
    """The blocks of every generated function.

    Dense outputs (A, R, dG/dy, dG/dy', the socs Jacobians, D) carry only their
    structural nonzeros, with their positions; the templates clear the arrays
    first.  Derivatives are taken only where the free symbols allow a nonzero.
    """
    states, z = layout.states, layout.highest
    ny, nz = len(states), len(z)
    explicit = eom.z_explicit is not None
    domain = build_block([], _domain_checks(eom))
    # A and b are used even when A is triangular: the explicit A^{-1} b of the
    # reduction is cancel()ed and can be much larger than A and b themselves
    a_rows: list[list[int]] = [[] for _ in range(nz)]
    for (i, j) in sorted(eom.A.todok()):
        if eom.A[i, j] != 0:
            a_rows[i].append(j)
    a_nz = [(i, j) for i in range(nz) for j in a_rows[i]]
    outs = [(f"A[{i},{j}]", eom.A[i, j]) for i, j in a_nz]
    outs += [(f"b[{i}]", eom.b[i]) for i in range(nz)]
    zsolve = build_block(outs)
    f = eom.state_derivatives()
    rhs = build_block([(f"{s}'", e) for s, e in zip(states, f)])
    chain, zrow = [], []
    state_index = {s: i for i, s in enumerate(states)}
    z_index = {s: j for j, s in enumerate(z)}
    for r, e in enumerate(f):
        if e in z_index:
            zrow.append((r, z_index[e]))
        elif e in state_index:
            chain.append((r, state_index[e]))
        else:                                           # pragma: no cover
            raise EmitError(f"state derivative {e} is neither a state nor a highest derivative")
    # R = db/dy - (dA/dy) z, differentiated only where a state occurs
    r_entries: dict[tuple[int, int], sp.Expr] = {}      # (column i, row j) -> entry
    elements = elements_for(layout.accessors())     # shared by the memos of this stage
    partials = CellPartials(elements)
    working_on("the Jacobian df/dy")
    for j in range(nz):
        syms = {s for s in eom.b[j].free_symbols if s in state_index}
        for l in a_rows[j]:
            syms |= {s for s in eom.A[j, l].free_symbols if s in state_index}
        syms = sorted(syms, key=state_index.__getitem__)
        db = partials.partials(eom.b[j], syms)
        dA = {l: partials.partials(eom.A[j, l], syms) for l in a_rows[j]}
        for k, s in enumerate(syms):
            d = db[k]
            for l in a_rows[j]:
                if dA[l][k] != 0:
                    d -= dA[l][k] * z[l]
            if d != 0:
                r_entries[(state_index[s], j)] = d
    # the structural nonzeros of R column by column (CSC), for both Jacobians
    r_colptr, r_rows, r_list = [0], [], []
    m_rows: list[list[int]] = [[] for _ in range(nz)]   # row j of R -> its columns
    keys = sorted(r_entries)
    k = 0
    for i in range(ny):
        while k < len(keys) and keys[k][0] == i:
            j = keys[k][1]
            r_rows.append(j)
            r_list.append((f"R[{j},{i}]", r_entries[keys[k]]))
            m_rows[j].append(i)
            k += 1
        r_colptr.append(len(r_rows))
    jac = build_block(r_list)
    try:
        plan = plan_block_solve(nz, ny, a_nz, m_rows)
    except StructurallySingular as exc:   # the reduction only hands over a regular A
        raise EmitError(str(exc)) from None
    # blocks of one unknown are solved in closed form where that stays small; when every
    # unknown is, both backends use the closed forms, else the numpy module solves
    # A z = b densely (the C by blocks)
    closed = closed_forms(plan, eom.A, eom.b, z, ShapeMemo(elements))
    numeric_rows = {i for blk in numeric_blocks(plan, closed) for i in blk.rows}
    all_closed = len(closed) == nz
    cz = [(str(z[j]), closed[j]) for j in sorted(closed)]
    cz_targets = [f"z[{j}]" for j in sorted(closed)]
    for k, (i, j) in enumerate(a_nz):
        if i in numeric_rows:
            cz.append((f"A[{i},{j}]", eom.A[i, j]))
            cz_targets.append(f"a[{k}]")
    for i in sorted(numeric_rows):
        cz.append((f"b[{i}]", eom.b[i]))
        cz_targets.append(f"b[{i}]")
    cdz, cdz_targets = [], []
    closed_dz: dict[tuple[int, int], sp.Expr] = {}      # (j, state) -> d z_j / d y
    for blk in plan.blocks:
        if blk.size == 1 and blk.cols[0] in closed:
            j = blk.cols[0]
            form = closed[j]
            dform = partials.partials(form, [states[col] for col in blk.columns])
            for c, col in enumerate(blk.columns):
                if states[col] in form.free_symbols:
                    d = dform[c]
                    if d != 0:
                        closed_dz[(j, col)] = d
                        cdz.append((f"d{z[j]}/d{states[col]}", d))
                        cdz_targets.append(f"dz[{blk.dz + c}]")
    for (c, i), e in sorted(r_entries.items()):           # the order of r_list
        if i in numeric_rows:
            cdz.append((f"R[{i},{c}]", e))
            cdz_targets.append(f"dz[{plan.r_position(i, c)}]")
    if all_closed:                  # jac_sparse below needs neither dz nor its layout
        cdz, cdz_targets = [], []
    # dz/dy: the rows of a block share the union of their patterns
    pattern_rows = {l: set(cols) for l, cols in plan.pattern().items()}
    sparsity = sorted(set(chain) | {(r, i) for r, j in zrow for i in pattern_rows.get(j, ())})
    # every unknown in closed form: jac_sparse writes its nonzeros directly (CSC order)
    c_jac_values = None
    if all_closed:
        # the pattern of the closed forms themselves: entries that cancel are left out
        row_of = {j: r for r, j in zrow}
        sparsity = sorted(set(chain) | {(row_of[j], col) for j, col in closed_dz})
        indptr, indices, source = jacobian_csc(ny, sparsity, chain, zrow)
        vals = []
        for col in range(ny):
            for k in range(indptr[col], indptr[col + 1]):
                j = source[k]
                vals.append((f"df[{indices[k]}]/d{states[col]}",
                             sp.S.One if j < 0 else closed_dz.get((j, col), sp.S.Zero)))
        c_jac_values = build_block(vals)
    table = _velocity_table(eom, partials)
    names = eom.jet.names
    coords = build_block([(n, table[n][0]) for n in names] +
                         [(f"{n}'", table[n][1]) for n in names])
    invariants = build_block([(iv.label, iv.expr) for iv in eom.invariants])
    subs = _phase_substitution(eom, table)
    outputs_list = output_list(eom)
    jet = eom.jet
    for n in sorted({n for _, _, e in outputs_list for n, k in jet.orders(e).items() if k == 2}):
        # x'' of an output: z itself for an unknown of second order, else the second
        # derivative of x's formula (the reduction checked that the equations give it)
        subs[jet.symbol(n, 2)] = second_derivative(n, eom.unknowns, eom.orders, eom.algebraic,
                                                   eom.ujet)
    outputs = build_block([(n, e.xreplace(subs)) for n, _, e in outputs_list])
    # implicit form: chain rows yd_r - y_c, then the rows of A yd - b
    yd = _yd_symbols(ny)
    zcol = {j: r for r, j in zrow}
    G = [sp.S.Zero] * ny
    for r, c in chain:
        G[r] = yd[r] - states[c]
    # A z = b gives G row by row only when every z is the derivative of a state
    z_beyond_states = any(j not in zcol for j in range(nz))
    ode_form = bool(eom.multipliers) or z_beyond_states
    for i, (r, _) in enumerate(sorted(zrow) if not ode_form else ()):
        G[r] = sp.Add(*[eom.A[i, l] * yd[zcol[l]] for l in a_rows[i]]) - eom.b[i]
    if ode_form:
        # the multipliers are in z but not derivatives of states: G = y' - f(t, y), which
        # the templates compute from NAME_rhs and NAME_jac
        residual, residual_jac, rj_index = build_block([]), build_block([]), []
    else:
        residual = build_block([(f"G[{r}]", g) for r, g in enumerate(G)])
        rj, rj_index = [], []
        for which, syms, mark in ((0, states, ""), (1, yd, "'")):
            for r, i, d in _sparse_derivatives(G, syms, partials):
                rj.append((f"dG[{r}]/d{states[i]}{mark}", d))
                rj_index.append((which, r, i))
        residual_jac = build_block(rj)
    jet = eom.jet
    q_formulas = {n: jet.symbol(n) for n in names}
    domain_q = build_block([], _domain_checks(eom, q_formulas))
    socs_res = [e.residual for e in eom.socs_residual]
    phase_partials = CellPartials(elements_for(phase_accessors(layout)))
    multiplier_rows = _multiplier_rows(eom, names, phase_partials) if eom.multipliers else None
    socs_residual = build_block([(e.label, e.residual) for e in eom.socs_residual])
    working_on("the Jacobians of the SOCS residual")
    sj, sj_index = [], []
    for k, what in ((0, ""), (1, "'"), (2, "''")):
        for r, i, d in _sparse_derivatives(socs_res, [jet.symbol(n, k) for n in names],
                                           phase_partials):
            sj.append((f"d{eom.socs_residual[r].label}/d{names[i]}{what}", d))
            sj_index.append((k, r, i))
    socs_jac = build_block(sj)
    nq, ninv = len(names), len(eom.invariants)
    ij, ij_index = [], []
    inv_jac, inv_jac_index = [], []
    offset = 0
    inv_exprs = [iv.expr for iv in eom.invariants]
    inv_labels = [iv.label for iv in eom.invariants]
    for part, (exprs, labels, syms, width) in enumerate((
            ([table[n][0] for n in names], list(names), states, ny),
            ([table[n][1] for n in names], [f"{n}'" for n in names], states, ny),
            ([table[n][1] for n in names], [f"{n}'" for n in names], z, nz),
            (inv_exprs, inv_labels, states, ny),
            (inv_exprs, inv_labels, z, nz))):
        for r, i, d in _sparse_derivatives(exprs, syms, partials):
            ij.append((f"d{labels[r]}/d{syms[i]}", d))
            ij_index.append(offset + r * width + i)
            if part == 3:
                inv_jac.append(ij[-1])
                inv_jac_index.append(r * width + i)
            elif part == 4:
                # Pryce: an invariant is a derivative of order k < c_i of an equation, so it
                # reads every unknown below its highest derivative; dr/dz is always empty
                raise EmitError(f"invariant {labels[r]} depends on the highest derivative "
                                f"{syms[i]}")
        offset += len(exprs) * width
    init_jac = build_block(ij)
    working_on("the Jacobian df/dp")
    jac_p = build_param_jacobian(eom.A, eom.b, a_rows, a_nz, z, layout.params, closed,
                                 numeric_rows, zrow, partials)
    assert offset == nq * (2 * ny + nz) + ninv * (ny + nz)
    working_on("the Jacobians of the outputs and coordinates")
    sources = (plan, jac_p.plan)
    if all_closed:      # dz/dy, dz/dp: the z_j rows of NAME_jac_sparse, NAME_jac_p_sparse
        row_of, npar = {j: r for r, j in zrow}, len(layout.params)
        sources = (ClosedDz(sparsity, row_of, ny),
                   ClosedDz({(d // npar, d % npar) for d in jac_p.closed_index}, row_of, npar))
    value_jacs = [build_value_jacobian([lab for lab, _ in b.source[0]], [e for _, e in b.source[0]],
                                       states, z, layout.params, *sources, partials)
                  for b in (outputs, coords)]
    return Functions(domain, domain_q, residual, residual_jac, tuple(rj_index),
                      socs_residual, socs_jac, tuple(sj_index), init_jac, tuple(ij_index),
                      offset, zsolve, tuple(i * nz + j for i, j in a_nz), plan,
                      dict(closed), build_block(cz), tuple(cz_targets),
                      build_block(cdz), tuple(cdz_targets), c_jac_values, rhs, jac,
                      (tuple(r_colptr), tuple(r_rows)),
                      coords, invariants, outputs, explicit, tuple(chain), tuple(zrow),
                      tuple(sparsity), multiplier_rows, jac_p, z_beyond_states,
                      build_block(inv_jac), tuple(inv_jac_index), *value_jacs)


def _multiplier_rows(eom: EquationsOfMotion, names, partials: CellPartials) -> MultiplierRows:
    jet = eom.jet
    column = {n: i for i, n in enumerate(names)}
    glde = [-1] * len(names)
    mult_columns = {n for m in eom.multipliers for n, _ in m.coefficients}
    label_of = {f"glde[δ{n}]": n for n in mult_columns}     # the labels of variational.py
    for r, e in enumerate(eom.socs_residual):
        if e.kind == "glde" and e.label in label_of:
            glde[column[label_of[e.label]]] = r
    v, v_index, dv, dv_index = [], [], [], []
    for k, m in enumerate(eom.multipliers):
        for n, e in m.coefficients:
            v.append((f"V[{m.row}, {n}]", e))
            v_index.append(k * len(names) + column[n])
    for which in (0, 1):
        syms = [jet.symbol(n, which) for n in names]
        for k, m in enumerate(eom.multipliers):
            exprs = [e for _, e in m.coefficients]
            for r, j, d in _sparse_derivatives(exprs, syms, partials):
                n = m.coefficients[r][0]
                dv.append((f"dV[{m.row}, {n}]/d{names[j]}{chr(39) * which}", d))
                dv_index.append((which, k, column[n], j))
    return MultiplierRows(len(eom.multipliers), tuple(glde), build_block(v), tuple(v_index),
                          build_block(dv), tuple(dv_index))


def check_symbols(fns: Functions, layout: Layout) -> None:
    allowed = set(layout.states) | set(layout.highest) | set(layout.params) | {TIME}
    phase = set(phase_accessors(layout).table)
    yd = set(_yd_symbols(len(layout.states)))
    mrows = fns.multiplier_rows
    for name in ("domain", "zsolve", "c_zsolve", "rhs", "jac", "c_dz", "c_jac_values",
                 "coordinates", "invariants", "invariants_jac",
                 "outputs",
                 "residual", "residual_jac", "domain_q", "socs_residual", "socs_jac",
                 "init_jac", "socs_V", "socs_dV", "jac_p_rp", "jac_p_dz", "jac_p_closed",
                 "outputs_jac", "coordinates_jac"):
        if name in ("outputs_jac", "coordinates_jac"):      # a ValueJacobian's blocks
            vj = getattr(fns, name)
            block = None if vj is None else _Union(vj.blocks())
        elif name.startswith("jac_p_"):
            jp = fns.jac_p
            block = None if jp is None else {"jac_p_rp": jp.rp, "jac_p_dz": jp.c_dzp,
                                             "jac_p_closed": jp.closed_values}[name]
        elif name in ("socs_V", "socs_dV"):
            block = None if mrows is None else (mrows.V if name == "socs_V" else mrows.dV)
            name = "socs_jac"                        # functions of (q, q') only
        else:
            block = getattr(fns, name)
        if block is None:
            continue
        ok = phase if name in ("domain_q", "socs_residual", "socs_jac") else allowed
        if name.startswith("residual"):
            ok = (allowed - set(layout.highest)) | yd
        extra = block.free_symbols() - ok
        if extra:
            raise EmitError(f"{name}: symbols {', '.join(sorted(map(str, extra)))} have no "
                            "storage in the generated code")


class _Union:
    """The free symbols of several blocks (for check_symbols)."""

    def __init__(self, blocks):
        self.blocks = blocks

    def free_symbols(self) -> set:
        return set().union(*(b.free_symbols() for b in self.blocks))


def jacobian_csc(ny: int, sparsity, chain, zrow):
    """(indptr, indices, source) of the rhs Jacobian in compressed sparse column order.

    Column c holds values[indptr[c]:indptr[c+1]] in rows indices[...] (ascending);
    source[k] is -1 for a unit entry of a chain row, else the index j of the
    highest derivative z_j whose row of dz/dy the entry comes from.
    """
    zsrc = dict(zrow)
    chained = {r for r, _ in chain}
    entries = sorted(sparsity, key=lambda rc: (rc[1], rc[0]))
    indptr = [0] * (ny + 1)
    for _, c in entries:
        indptr[c + 1] += 1
    for c in range(ny):
        indptr[c + 1] += indptr[c]
    indices = [r for r, _ in entries]
    source = [-1 if r in chained else zsrc[r] for r, _ in entries]
    return indptr, indices, source


def numeric_blocks(plan: BlockSolve, closed) -> list:
    """The blocks solved at run time: all but those of one closed-form unknown."""
    return [blk for blk in plan.blocks if not (blk.size == 1 and blk.cols[0] in closed)]
