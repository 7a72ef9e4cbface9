"""Code generation: EquationsOfMotion -> standalone C99 and numpy.

Stage ``emit``: :class:`~socs_compiler.reduction.EquationsOfMotion` ->
:class:`GeneratedModel`, the text of ``NAME.h``, ``NAME.c``, ``NAME.py`` and
``NAME.json``.  Python builds the expressions (one
:class:`~socs_compiler.expression_ir.Block` per function, printed by the C and
the numpy formatter of :mod:`socs_compiler.expression_ir`); the Jinja2
templates in ``templates/`` lay the files out.  :func:`write_model` writes
``DIR/NAME/`` atomically.

Storage (the ABI, also documented in the generated header):

* ``y[NY]``  the state of the first-order ODE y' = f(t, y), ``eom.states``;
* ``p[NP]``  the parameters, in the order of the spec;
* ``z[NZ]``  the highest derivatives, solving A(t, y) z = b(t, y) (internal);
* ``q[NQ]``, ``qd[NQ]`` every coordinate and its velocity, in the spec's order.

The rhs Jacobian is J = ∂f/∂y.  Chain rows u^(k)' = u^(k+1) have one unit
entry; the rows of the highest derivatives are A^{-1}(∂b/∂y - (∂A/∂y) z), with
the LU factors of A (a symbolic inverse is never differentiated).  A and b
are used even when A is triangular: the reduction's explicit A^{-1} b is
cancel()ed, which can make it far larger than A and b.
"""

from __future__ import annotations

import hashlib
import itertools
import importlib.resources
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import sympy as sp

from .. import __version__
from .expression_ir import (STATUS_NAMES, STATUS_NONFINITE, STATUS_PARAMETER_DOMAIN,
                            STATUS_STATE_DOMAIN, Accessors, Assignment, Block, CFormatter, Check,
                            NumpyFormatter, build_block)
from ..analysis.block_solve import BlockSolve, StructurallySingular, closed_forms, plan_block_solve
from .cell_loops import (fuse_runs, MIN_RUN, Run, Slot, elements_for, find_runs,
                         find_sequence_runs)
from ..symbolic.cell_shapes import CellPartials, ShapeMemo, parse_element
from ..symbolic.jet import TIME, JetSpace
from .normal_equations import NormalEquations, normal_equations
from ..analysis.reduction import EquationsOfMotion

LAGRANGIAN_ENERGY = "lagrangian_energy"
# C function bodies of more statements are split into static helpers of at most
# this many (huge straight-line functions make C compilers slow or exhaust memory)
CHUNK_STATEMENTS = 200
# NAME_init keeps its work arrays on the stack up to this many doubles (256 KiB);
# larger models need NAME_init_work with caller-provided arrays
INIT_STACK_DOUBLES = 32768


@dataclass(frozen=True)
class GeneratedModel:
    """The generated files of one system: ``files`` is (file name, text), sorted by name."""

    name: str
    files: tuple[tuple[str, str], ...]

    def text(self, filename: str) -> str:
        return dict(self.files)[filename]

    @property
    def filenames(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.files)


class EmitError(Exception):
    pass


# --------------------------------------------------------------------------
# Templates
# --------------------------------------------------------------------------
def template_dir() -> Path:
    """templates/ of the installed package, or of the source tree (editable installs)."""
    try:
        res = importlib.resources.files("socs_compiler") / "templates"
        if res.is_dir():
            return Path(str(res))
    except (ModuleNotFoundError, TypeError):       # pragma: no cover
        pass
    return Path(__file__).resolve().parents[2] / "templates"


def _environment():
    import jinja2
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_dir())),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              trim_blocks=True, lstrip_blocks=True, autoescape=False)


# --------------------------------------------------------------------------
# Names
# --------------------------------------------------------------------------
def c_identifier(jet_name: str) -> str:
    """x -> x, x' -> x_dot, x'' -> x_ddot, x^(4) -> x_d4."""
    m = re.fullmatch(r"(.*?)('+)", jet_name)
    if m:
        k = len(m.group(2))
        return m.group(1) + "_" + ("d" * k + "ot" if k <= 3 else f"d{k}")
    m = re.fullmatch(r"(.*)\^\((\d+)\)", jet_name)
    if m:
        return f"{m.group(1)}_d{m.group(2)}"
    out = re.sub(r"[^A-Za-z0-9_]", "_", jet_name)
    return out if re.match(r"[A-Za-z_]", out) else "_" + out


def _index_macros(prefix: str, kind: str, names: Sequence[str]) -> list[tuple[str, int]]:
    idents = [f"{prefix}_{kind}_{c_identifier(n)}" for n in names]
    if len(set(idents)) != len(idents):
        raise EmitError(f"names {', '.join(names)} collide as C identifiers")
    return list(zip(idents, range(len(names))))


def _c_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '\\"':
            out.append("\\" + ch)
        elif 32 <= ord(ch) < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def _comment(s: str) -> str:
    """Text safe inside a C block comment, ASCII only."""
    s = s.replace("*/", "* /")
    return s.encode("ascii", "backslashreplace").decode("ascii")


def _double(value) -> str:
    f = float(sp.N(value, 30))
    return repr(f)


# --------------------------------------------------------------------------
# Symbolic pieces
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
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


def _phase_accessors(layout: _Layout) -> Accessors:
    """q[i], qd[i], qdd[i] for the coordinates and their derivatives, p[k], t
    (one object per layout, as layout.accessors())."""
    if "phase" not in layout._made:
        layout._made["phase"] = _new_phase_accessors(layout)
    return layout._made["phase"]


def _new_phase_accessors(layout: _Layout) -> Accessors:
    table = {}
    for i, n in enumerate(layout.jet.names):
        for k, arr in enumerate(("q", "qd", "qdd")):
            table[layout.jet.symbol(n, k)] = f"{arr}[{i}]"
    table.update({s: f"p[{k}]" for k, s in enumerate(layout.params)})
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
    name = LAGRANGIAN_ENERGY
    while name in descr:
        name += "_"
    out = [(name, "energy of the Lagrangian, E = <FL(v), v> - L", eom.energy)]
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
class _Functions:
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


def _build_functions(eom: EquationsOfMotion, layout: _Layout) -> _Functions:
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
    numeric_rows = {i for blk in _numeric_blocks(plan, closed) for i in blk.rows}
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
    outputs = build_block([(n, e.xreplace(subs)) for n, _, e in output_list(eom)])
    # implicit form: chain rows yd_r - y_c, then the rows of A yd - b
    yd = _yd_symbols(ny)
    zcol = {j: r for r, j in zrow}
    G = [sp.S.Zero] * ny
    for r, c in chain:
        G[r] = yd[r] - states[c]
    for i, (r, _) in enumerate(sorted(zrow)):
        G[r] = sp.Add(*[eom.A[i, l] * yd[zcol[l]] for l in a_rows[i]]) - eom.b[i]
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
    phase_partials = CellPartials(elements_for(_phase_accessors(layout)))
    socs_residual = build_block([(e.label, e.residual) for e in eom.socs_residual])
    sj, sj_index = [], []
    for k, what in ((0, ""), (1, "'"), (2, "''")):
        for r, i, d in _sparse_derivatives(socs_res, [jet.symbol(n, k) for n in names],
                                           phase_partials):
            sj.append((f"d{eom.socs_residual[r].label}/d{names[i]}{what}", d))
            sj_index.append((k, r, i))
    socs_jac = build_block(sj)
    nq, ninv = len(names), len(eom.invariants)
    ij, ij_index = [], []
    offset = 0
    inv_exprs = [iv.expr for iv in eom.invariants]
    inv_labels = [iv.label for iv in eom.invariants]
    for exprs, labels, syms, width in (
            ([table[n][0] for n in names], list(names), states, ny),
            ([table[n][1] for n in names], [f"{n}'" for n in names], states, ny),
            ([table[n][1] for n in names], [f"{n}'" for n in names], z, nz),
            (inv_exprs, inv_labels, states, ny),
            (inv_exprs, inv_labels, z, nz)):
        for r, i, d in _sparse_derivatives(exprs, syms, partials):
            ij.append((f"d{labels[r]}/d{syms[i]}", d))
            ij_index.append(offset + r * width + i)
        offset += len(exprs) * width
    init_jac = build_block(ij)
    assert offset == nq * (2 * ny + nz) + ninv * (ny + nz)
    return _Functions(domain, domain_q, residual, residual_jac, tuple(rj_index),
                      socs_residual, socs_jac, tuple(sj_index), init_jac, tuple(ij_index),
                      offset, zsolve, tuple(i * nz + j for i, j in a_nz), plan,
                      dict(closed), build_block(cz), tuple(cz_targets),
                      build_block(cdz), tuple(cdz_targets), c_jac_values, rhs, jac,
                      (tuple(r_colptr), tuple(r_rows)),
                      coords, invariants, outputs, explicit, tuple(chain), tuple(zrow),
                      tuple(sparsity))


def _check_symbols(fns: _Functions, layout: _Layout) -> None:
    allowed = set(layout.states) | set(layout.highest) | set(layout.params) | {TIME}
    phase = set(_phase_accessors(layout).table)
    yd = set(_yd_symbols(len(layout.states)))
    for name in ("domain", "zsolve", "c_zsolve", "rhs", "jac", "c_dz", "c_jac_values",
                 "coordinates", "invariants",
                 "outputs",
                 "residual", "residual_jac", "domain_q", "socs_residual", "socs_jac",
                 "init_jac"):
        block: Block = getattr(fns, name)
        if block is None:
            continue
        ok = phase if name in ("domain_q", "socs_residual", "socs_jac") else allowed
        if name.startswith("residual"):
            ok = (allowed - set(layout.highest)) | yd
        extra = block.free_symbols() - ok
        if extra:
            raise EmitError(f"{name}: symbols {', '.join(sorted(map(str, extra)))} have no "
                            "storage in the generated code")


# --------------------------------------------------------------------------
# Initial state
# --------------------------------------------------------------------------
def _connected_groups(eqs: list[sp.Expr], unknowns: list[sp.Symbol]):
    """The equations in groups connected through shared unknowns, each with its unknowns
    (in the order of ``unknowns``)."""
    parent = {u: u for u in unknowns}

    def root(u):
        while parent[u] is not u:
            parent[u] = parent[parent[u]]
            u = parent[u]
        return u

    order = {u: k for k, u in enumerate(unknowns)}
    used = [sorted((s for s in e.free_symbols if s in order), key=order.__getitem__) for e in eqs]
    for us in used:
        for u in us[1:]:
            parent[root(u)] = root(us[0])
    groups: dict[sp.Symbol, tuple[list, list]] = {}
    for e, us in zip(eqs, used):
        groups.setdefault(root(us[0]), ([], []))[0].append(e)
    for u in unknowns:
        if root(u) in groups:
            groups[root(u)][1].append(u)
    return list(groups.values())


def _solve_initial(eqs: list[sp.Expr], unknowns: list[sp.Symbol]) -> dict | None:
    """The unique real solution of a small group, or None."""
    if len(eqs) == 1 and len(unknowns) == 1:
        (e,), (u,) = eqs, unknowns
        a = e.diff(u)
        if u not in a.free_symbols and a != 0:          # linear: u = -e(u=0)/a
            v = -e.xreplace({u: sp.S.Zero}) / a
            return {u: v} if v.is_real else None
    plain = {s: sp.Symbol(f"_u{i}") for i, s in enumerate(unknowns)}
    try:
        sols = sp.solve([e.xreplace(plain) for e in eqs], list(plain.values()), dict=True)
    except (NotImplementedError, ValueError):   # pragma: no cover
        return None
    good = [sol for sol in sols
            if len(sol) == len(unknowns) and all(v.is_real for v in sol.values())]
    if len(good) != 1:
        return None
    return {s: good[0][plain[s]] for s in unknowns}


def default_initial_state(eom: EquationsOfMotion) -> tuple[float, ...] | None:
    """A state from the spec's initial values (exact solve of the coordinate formulas)."""
    jet = eom.jet
    defaults = eom.socs.parameter_defaults()
    given = {iv.key: iv.value for iv in eom.socs.initial}
    values: dict[sp.Symbol, sp.Expr] = {}
    for s in eom.states:
        if str(s) in given:
            values[s] = sp.S(given[str(s)])
    missing = [s for s in eom.states if s not in values]
    if missing:
        formulas = eom.coordinate_formulas()
        states, unknown = set(eom.states), set(missing)
        eqs = []
        for iv in eom.socs.initial:
            if iv.order != 0 or jet.symbol(iv.name) in states:
                continue
            eq = (formulas[iv.name] - iv.value).xreplace(defaults).xreplace(values)
            if not eq.free_symbols.isdisjoint(unknown):
                eqs.append(eq)
        if not eqs:
            return None
        # one solve per group of equations sharing unknowns (the cells of a chain
        # are independent): sp.solve on all of them at once grows faster than linearly
        for group_eqs, group in _connected_groups(eqs, missing):
            solved = _solve_initial(group_eqs, group)
            if solved is None:
                return None
            values.update(solved)
        if any(s not in values for s in missing):
            return None
    out = []
    for s in eom.states:
        v = sp.S(values[s]).xreplace(defaults)
        if not v.is_number:
            return None
        out.append(float(sp.N(v, 30)))
    return tuple(out)


# --------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------
def _domain_json(domain, params) -> dict | None:
    if domain is None:
        return None
    return {"relation": domain.relation, "bound": sp.sstr(domain.bound),
            "bound_default": float(sp.N(sp.S(domain.bound).xreplace(params), 30))}


def emit(eom: EquationsOfMotion, source_text: str | None = None, *,
         chunk_statements: int | None = CHUNK_STATEMENTS, roll_cells: bool = True
         ) -> GeneratedModel:
    """Stage ``emit``: the C header and source, the numpy module and the metadata.

    ``chunk_statements`` bounds the size of the generated C functions: a body of
    more statements (temporaries, guards, outputs) is split into static helpers
    of at most that many (see :meth:`CFormatter.chunked_lines`); None or 0
    never splits.  ``roll_cells`` prints runs of repeated outputs (the cells of a
    chain) as loops (:mod:`socs_compiler.cell_loops`); the numbers computed do not
    depend on either.
    """
    socs = eom.socs
    name = socs.name
    prefix = name                                     # exported symbols: NAME_...
    jet = eom.jet
    layout = _Layout(eom, jet, tuple(eom.states), tuple(eom.highest), socs.parameter_symbols)
    fns = _build_functions(eom, layout)
    _check_symbols(fns, layout)
    ny, nz, nq, npar = len(layout.states), len(layout.highest), len(jet.names), len(layout.params)
    outputs = output_list(eom)
    nout, ninv = len(outputs), len(eom.invariants)
    init = default_initial_state(eom)
    defaults = socs.parameter_defaults()

    cfmt = CFormatter(layout.accessors())
    pfmt = NumpyFormatter(layout.accessors())
    cfmt_q = CFormatter(_phase_accessors(layout))
    pfmt_q = NumpyFormatter(_phase_accessors(layout))
    nsocs = len(eom.socs_residual)

    c_helpers: list[str] = []                 # static helpers of chunked bodies, in order
    loop_serial = itertools.count()           # names the hoisted values of the cell loops
    run_serial = itertools.count()            # names the temporaries of the numpy cell runs

    def cq_lines(block, target, key):
        return c_lines(block, target, key, cfmt_q)

    def pyq_lines(block, target, flat=None):
        return py_lines(block, target, flat, pfmt_q)
    status_prefix = f"{prefix}_"

    def c_lines(block, array, key, fmt=None):
        fmt = fmt or cfmt
        rolled = _cell_loops(block, array, fmt, status_prefix, loop_serial) if roll_cells else None
        if rolled is not None:
            block, array, loops = rolled
        helpers, lines = fmt.chunked_lines(block, array, status_prefix,
                                           f"{prefix}_{key}_part", chunk_statements,
                                           attribute=f"{prefix}_NOINLINE_")
        c_helpers.extend(helpers)
        return lines + (loops if rolled is not None else [])

    def py_lines(block, target, flat=None, fmt=None):
        """numpy lines of block; with ``flat`` = (view, k -> flat index) the runs of
        repeated outputs (the cells of a chain) are computed for every cell at once
        through ``view``, a flat view of the output array (see _numpy_cell_runs)."""
        fmt = fmt or pfmt
        rolled = _numpy_cell_runs(block, target, flat, fmt, run_serial) \
            if roll_cells and flat is not None else None
        if rolled is None:
            return fmt.statement_lines(block, target)
        rest_block, rest_target, lines = rolled
        return fmt.statement_lines(rest_block, rest_target) + lines

    def uses_z(*blocks):
        return any(b.uses(layout.highest) for b in blocks)

    funcs = {
        "coordinates": uses_z(fns.coordinates),
        "invariants": uses_z(fns.invariants),
        "outputs": uses_z(fns.outputs),
        "rhs": True, "jac": True,
    }
    a_index = fns.a_index
    A_entries = len(a_index)
    all_closed = fns.c_jac_values is not None        # every z_j has a closed form
    closed_z = {layout.highest[j]: f for j, f in fns.closed.items()}
    c_z = c_lines(fns.c_zsolve, lambda k: fns.c_zsolve_targets[k], "highest")
    if all_closed:
        # every z_j in closed form: the numpy module computes them as NAME.c does, cell
        # runs on slices, with no NZ x NZ solve per state (1 s per rhs at N = 1000)
        assert fns.c_zsolve_targets == tuple(f"z[{j}]" for j in range(nz))
        py_z = py_lines(fns.c_zsolve, lambda k: f"z[{k}]", ("z", int))
    else:
        py_z = py_lines(fns.zsolve, lambda k: (f"A[:, {a_index[k] // nz}, {a_index[k] % nz}]"
                                               if k < A_entries else f"b[{k - A_entries}]"))
    r_rows = fns.r_csc[1]
    plan = fns.plan
    jac_csc = jacobian_csc(ny, fns.sparsity, fns.chain, fns.zrow)
    normal = normal_equations(ny, nq, nz, ninv, fns.init_jac_index, fns.zrow, jac_csc)
    solve_chunks = _solve_chunks(_solve_steps(plan, fns.closed), chunk_statements)
    dz_chunks = _solve_chunks(_dz_steps(plan, fns.closed), chunk_statements, _dz_cost)
    r_cols = [i for i in range(ny) for _ in range(fns.r_csc[0][i], fns.r_csc[0][i + 1])]
    rj_index = fns.residual_jac_index
    sj_index = fns.socs_jac_index
    ij_index = fns.init_jac_index
    vel_names = [f"{n}'" for n in jet.names]
    state_names = [str(s) for s in layout.states]
    z_names = [str(s) for s in layout.highest]
    param_names = [p.name for p in socs.parameters]
    out_names = [o[0] for o in outputs]
    inv_names = [i.label for i in eom.invariants]
    macros = {
        "Y": _index_macros(prefix, "Y", state_names),
        "Z": _index_macros(prefix, "Z", z_names),
        "P": _index_macros(prefix, "P", param_names),
        "Q": _index_macros(prefix, "Q", list(jet.names)),
        "OUT": _index_macros(prefix, "OUT", out_names),
    }
    context = dict(
        name=name, P=prefix, description=_comment(socs.description or ""),
        compiler_version=__version__, sympy_version=sp.__version__,
        spec_file=os.path.basename(socs.path) if socs.path else None,
        spec_sha256=hashlib.sha256(source_text.encode("utf-8")).hexdigest() if source_text else None,
        ny=ny, nz=nz, nq=nq, np=npar, nout=nout, ninv=ninv, dof=eom.dof,
        explicit=fns.explicit, statuses=STATUS_NAMES,
        state_names=state_names, z_names=z_names, coord_names=list(jet.names),
        vel_names=vel_names, param_names=param_names, out_names=out_names,
        inv_names=inv_names,
        c_str=_c_string, comment=_comment,
        state_names_c=[_c_string(s) for s in state_names],
        coord_names_c=[_c_string(s) for s in jet.names],
        vel_names_c=[_c_string(s) for s in vel_names],
        param_names_c=[_c_string(s) for s in param_names],
        out_names_c=[_c_string(s) for s in out_names],
        inv_names_c=[_c_string(s) for s in inv_names],
        param_defaults=[_double(p.default) for p in socs.parameters],
        params=[(p.name, _double(p.default), _comment(p.domain.text(p.name)) if p.domain else "",
                 _comment(p.description or "")) for p in socs.parameters],
        initial_state=[repr(v) for v in init] if init is not None else None,
        macros=macros,
        chain=fns.chain, zrow=fns.zrow, uses_z=funcs,
        c_domain=c_lines(fns.domain, "unused", "domain"),
        c_z=c_z,
        # every z_j in closed form: the rhs is one block in y, with no z array
        all_closed=all_closed, nclosed=len(fns.closed),
        c_rhs=(c_lines(build_block([(label, e.xreplace(closed_z)) for label, e in
                                    fns.rhs.source[0]]), "dydt", "rhs")
               if all_closed else c_lines(fns.rhs, "dydt", "rhs")),
        c_dz=c_lines(fns.c_dz, lambda k: fns.c_dz_targets[k], "dz_dy"),
        c_jac_values=(c_lines(fns.c_jac_values, "values", "jac_sparse")
                      if all_closed else None),
        c_coordinates=c_lines(fns.coordinates, lambda k: f"q[{k}]" if k < nq else f"qd[{k - nq}]",
                              "coordinates"),
        c_invariants=c_lines(fns.invariants, "r", "invariants"),
        c_outputs=c_lines(fns.outputs, "out", "outputs"),
        py_domain=py_lines(fns.domain, None, ("unused", int)),
        py_z=py_z,
        py_rhs=py_lines(fns.rhs, lambda k: f"out[{k}]", ("out", int)),
        py_jac=(None if all_closed else
                py_lines(fns.jac, lambda k: f"R[{r_rows[k]}, {r_cols[k]}]",
                         ("R", lambda k: r_rows[k] * ny + r_cols[k]))),
        py_jac_values=(py_lines(fns.c_jac_values, lambda k: f"values[{k}]", ("values", int))
                       if all_closed else None),
        py_coordinates=py_lines(fns.coordinates, lambda k: f"out[{k}]", ("out", int)),
        py_invariants=py_lines(fns.invariants, lambda k: f"out[{k}]", ("out", int)),
        py_outputs=py_lines(fns.outputs, lambda k: f"out[{k}]", ("out", int)),
        py_names=lambda names: "(" + "".join(json.dumps(n, ensure_ascii=False) + ", "
                                              for n in names) + ")",
        sparsity=fns.sparsity,
        nsocs=nsocs, socs_names=[e.label for e in eom.socs_residual],
        socs_names_c=[_c_string(e.label) for e in eom.socs_residual],
        c_residual=c_lines(fns.residual, "r", "residual"),
        c_residual_jac=c_lines(fns.residual_jac,
                               lambda k: (("dGdy", "dGdyd")[rj_index[k][0]]
                                          + f"[{rj_index[k][1] * ny + rj_index[k][2]}]"),
                               "residual_jac"),
        c_domain_q=cq_lines(fns.domain_q, "unused", "domain_q"),
        c_socs_residual=cq_lines(fns.socs_residual, "r", "socs_residual"),
        c_socs_jac=cq_lines(fns.socs_jac,
                            lambda k: (("dq", "dqd", "dqdd")[sj_index[k][0]]
                                       + f"[{sj_index[k][1] * nq + sj_index[k][2]}]"),
                            "socs_residual_jac"),
        py_residual=py_lines(fns.residual, lambda k: f"out[{k}]", ("out", int)),
        py_residual_jac=py_lines(fns.residual_jac,
                                 lambda k: (f"out[{rj_index[k][0] * ny + rj_index[k][1]}, "
                                            f"{rj_index[k][2]}]"),
                                 ("out", lambda k: (rj_index[k][0] * ny + rj_index[k][1]) * ny
                                  + rj_index[k][2])),
        py_domain_q=pyq_lines(fns.domain_q, None, ("unused", int)),
        c_init_jac=c_lines(fns.init_jac, lambda k: f"D[{k}]", "init_jac"),
        py_init_jac=py_lines(fns.init_jac, lambda k: f"out[{ij_index[k]}]",
                             ("out", lambda k: ij_index[k])),
        nd=len(ij_index), nd_dense=fns.init_jac_size,
        **normal.context(), value_sparsity=normal.value_sparsity(),
        py_socs_residual=pyq_lines(fns.socs_residual, lambda k: f"out[{k}]", ("out", int)),
        py_socs_jac=pyq_lines(fns.socs_jac,
                              lambda k: (f"out[{sj_index[k][0] * nsocs + sj_index[k][1]}, "
                                         f"{sj_index[k][2]}]"),
                              ("out", lambda k: (sj_index[k][0] * nsocs + sj_index[k][1]) * nq
                               + sj_index[k][2])),
        nonfinite=STATUS_NONFINITE,
        jac_csc=jac_csc,
        jac_nnz=len(fns.sparsity),
        **_block_tables(plan, fns.chain, fns.zrow, jac_csc),
        solve_chunks=solve_chunks, dz_chunks=dz_chunks,
        # the LU helpers only where a block of more than one unknown needs them
        uses_lu=any(step["kind"] == "big" for chunk in solve_chunks + dz_chunks
                    for step in chunk),
        init_nwork=_init_work_size(ny, normal, len(ij_index), len(fns.sparsity)),
        init_stack_limit=INIT_STACK_DOUBLES,
    )
    # NAME_init puts work (doubles) and iwork (ints) on the stack below the limit
    context["init_on_stack"] = (context["init_nwork"] + (context["init_niwork"] + 1) // 2
                                <= INIT_STACK_DOUBLES)
    context["c_helpers"] = c_helpers          # complete only now: every body is printed
    env = _environment()
    h = env.get_template("model.h.j2").render(**context)
    c = env.get_template("model.c.j2").render(**context)
    py = env.get_template("model.py.j2").render(**context)
    meta = _metadata(eom, fns, outputs, init, defaults, context)
    js = json.dumps(meta, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
    files = {f"{name}.h": h, f"{name}.c": c, f"{name}.py": py, f"{name}.json": js}
    return GeneratedModel(name, tuple(sorted(files.items())))


def _numpy_cell_runs(block: Block, target, flat, fmt: NumpyFormatter, serial):
    """(the block of the outputs left as they are, their targets, the lines of the runs)
    for the numpy module, None without runs.  A run of repeated outputs (the cells
    of a chain, found as for the C loops) is one vectorised statement group: every
    element a slot reads is a strided slice of its array, shape (count, N), and
    the results go to a strided slice of ``view``, the output array flattened to
    (size, N) (``flat`` = (array, k -> flat index of output k in it))."""
    outputs, checks = block.source
    array, index = flat
    view = f"{array}_flat"
    items = [(view, index(k), e) for k, (_, e) in enumerate(outputs)]
    runs, rest = find_runs(items, fmt.accessors) if items else ([], [])
    tfun = (lambda k: f"{target}[{k}]") if isinstance(target, str) else target
    # sums over the cells (a total energy, a total entropy): their repeated terms are
    # summed over slices after the rest of the sum is assigned, as the C loops do
    outputs, sums = _split_sums(outputs, rest, fmt)
    # only runs whose checks share one status: a state that fails several of them gets
    # that status whichever fails first, so numpy may test them in any order (as the C)
    check_runs = [r for r in _check_runs(checks, fmt)
                  if len({checks[r.start + k].status for k in range(r.period)}) == 1]
    if not runs and not sums and not check_runs:
        return None
    lines = []
    if runs:
        lines.append(f"    {view} = {array}.reshape(-1, {array}.shape[-1])   # a view: runs of cells")
    def run_lines(r: Run, label: str, out: str, accumulate: bool = False) -> list[str]:
        slots = {sl.symbol: _numpy_slice(sl, r.count) for sl in r.slots}
        cell_fmt = NumpyFormatter(Accessors({**fmt.accessors.table, **slots}))
        return cell_fmt.cell_lines(build_block([(label, r.template)]), out, r.count,
                                   f"v{next(serial)}_", accumulate=accumulate)

    # the checks of repeated cells (a domain x_i > 0 for every cell): one test on slices,
    # after the other checks, as the C loops come after the unrolled checks
    for r in check_runs:
        slots = {sl.symbol: _numpy_slice(sl, r.count) for sl in r.slots}
        cell_fmt = NumpyFormatter(Accessors({**fmt.accessors.table, **slots}))
        lines += cell_fmt.cell_lines(build_block([], _cell_checks(r, checks)), "", r.count,
                                     f"v{next(serial)}_")
    in_runs = {r.start + i for r in check_runs for i in range(r.count * r.period)}
    checks = [c for i, c in enumerate(checks) if i not in in_runs]

    for r in runs:
        lines += run_lines(r, outputs[r.members[0]][0] + f", for c_ = 0..{r.count - 1}",
                           _numpy_slice(Slot(sp.Dummy(), view, r.base, r.stride), r.count))
    for k, term_runs in sums:
        for r in term_runs:
            lines += run_lines(r, outputs[k][0] + f", its terms for c_ = 0..{r.count - 1}",
                               tfun(k), accumulate=True)
    rest_block = build_block([outputs[k] for k in rest], checks)
    return rest_block, (lambda k: tfun(rest[k])), lines


def _check_runs(checks, fmt) -> list:
    """The runs of repeated checks of a block (the domains of the cells of a chain): a
    unit of ``period`` checks per cell, the C loops' and the numpy slices'."""
    if not checks:
        return []
    relation = {c.relation: sp.Symbol(c.relation) for c in checks}
    return find_sequence_runs(
        [sp.Tuple(c.expr, c.bound, relation[c.relation], sp.Integer(c.status)) for c in checks],
        fmt.accessors, max_period=8)


def _cell_checks(r, checks) -> list[Check]:
    """The checks of one cell of the check run ``r``, their messages naming the cells."""
    unit = []
    for k, t in enumerate(r.templates):
        (expr, bound, _, _), first = t.args, checks[r.start + k]
        unit.append(Check(expr, first.relation, bound, first.status,
                          f"{first.message}, for c_ = 0..{r.count - 1}"))
    return unit


def _numpy_slice(slot: Slot, count: int) -> str:
    """array[base + stride*c] for c = 0..count-1 as numpy indexing (a view when the
    stride is positive)."""
    if slot.stride == 0:
        return f"{slot.array}[{slot.base}]"
    if slot.stride > 0:
        stop = slot.base + slot.stride * (count - 1) + 1
        step = "" if slot.stride == 1 else f":{slot.stride}"
        return f"{slot.array}[{slot.base}:{stop}{step}]"
    return f"{slot.array}[{slot.base} + ({slot.stride}) * numpy.arange({count})]"


def _init_work_size(ny: int, normal: NormalEquations, nd: int, jac_nnz: int) -> int:
    """Doubles of NAME_init_work's work array (its layout is in the template)."""
    return (max(jac_nnz, 1) + max(nd, 1) + 2 * normal.neq + 2 * max(normal.ng, 1)
            + max(normal.ne, 1) + 2 * ny)


def _cell_loops(block: Block, target, fmt: CFormatter, status_prefix: str, serial):
    """(the block of the outputs left unrolled, their targets, the C lines of the loops)
    for the runs of repeated outputs and checks of ``block``; None without runs."""
    outputs, checks = block.source
    if not outputs and not checks:
        return None
    tfun = (lambda k: f"{target}[{k}]") if isinstance(target, str) else target
    items = []
    for k, (_, e) in enumerate(outputs):
        element = parse_element(tfun(k))
        if element is None:
            return None
        items.append((*element, e))
    runs, rest = find_runs(items, fmt.accessors) if items else ([], [])
    # the runs over the same cells share a loop; its end cells are printed unrolled
    fused, peeled = fuse_runs(runs)
    rest = sorted(rest + peeled)
    # sums over the cells (a total energy, a total entropy): their repeated terms
    # are accumulated in loops after the rest of the sum is assigned
    outputs, sums = _split_sums(outputs, rest, fmt)
    check_runs = _check_runs(checks, fmt)
    if not fused and not check_runs and not sums:
        return None
    in_runs = {r.start + i for r in check_runs for i in range(r.count * r.period)}
    kept_checks = [c for i, c in enumerate(checks) if i not in in_runs]
    rest_block = build_block([outputs[k] for k in rest], kept_checks)
    lines = []
    invariant = _invariant_symbols(fmt)
    for r in check_runs:                   # in order: a unit of r.period checks per cell
        lines += _loop_lines(fmt, [], _cell_checks(r, checks), r.slots, r.count, [],
                             status_prefix, invariant, next(serial))
    # outputs are independent of each other: the runs over the same cells share one
    # loop (and its common subexpressions)
    for loop in fused:
        count = loop.count
        outs = [(outputs[r.members[0]][0] + f", for c_ = 0..{count - 1}", r.template)
                for r in loop.runs]
        lines += _loop_lines(fmt, outs, [], loop.slots, count,
                             [r.target_text("c_") for r in loop.runs], status_prefix, invariant,
                             next(serial))
    for k, term_runs in sums:
        for r in term_runs:
            lines += _loop_lines(fmt, [(outputs[k][0] + f", its terms for c_ = 0..{r.count - 1}",
                                        r.template)], [], r.slots, r.count, [tfun(k)],
                                 status_prefix, invariant, next(serial), accumulate=True)
    return rest_block, (lambda j: tfun(rest[j])), lines


def _split_sums(outputs, rest, fmt):
    """(the outputs with the repeated terms of their sums left out, [(output k, runs of
    those terms)]) for the outputs at positions ``rest``: the loops (C) or slices
    (numpy) add the runs' terms after the rest of each sum is assigned."""
    outputs = list(outputs)
    sums = []
    for k in rest:
        e = outputs[k][1]
        if isinstance(e, sp.Add) and len(e.args) >= 2 * MIN_RUN:
            term_runs, kept = _sum_runs(e, fmt)
            if term_runs:
                outputs[k] = (outputs[k][0], sp.Add(*[e.args[i] for i in kept]))
                sums.append((k, term_runs))
    return outputs, sums


def _sum_runs(e: sp.Add, fmt):
    """(runs among the terms of the sum e, positions of the terms left out of them):
    the terms in order of their shape and first array element, so that the terms of
    one kind from consecutive cells are consecutive."""
    args = e.args

    def key(a):
        idx = [parse_element(fmt.accessors(s)) for s in a.free_symbols
               if not str(s).startswith("tmp")]
        idx = sorted((x[0], x[1]) for x in idx if x is not None and x[0] != "p")
        return (sp.srepr(a.xreplace({s: sp.Symbol("_") for s in a.free_symbols})), idx)

    order = sorted(range(len(args)), key=lambda i: key(args[i]))
    items = [("sum", pos, args[i]) for pos, i in enumerate(order)]
    runs, rest = find_runs(items, fmt.accessors)
    mapped = [Run(tuple(order[m] for m in r.members), r.target, r.base, r.stride, r.template,
                  r.slots) for r in runs]
    return mapped, sorted(order[m] for m in rest)


def _invariant_symbols(fmt: CFormatter) -> set:
    """The symbols that are the same in every cell: parameters and time."""
    return {s for s, text in fmt.accessors.table.items() if text == "t" or text.startswith("p[")}


def _hoist(expr: sp.Expr, invariant: set, hoisted: dict) -> sp.Expr:
    """expr with its largest cell-independent parts (products and sums of parameters,
    functions of them) replaced by symbols computed once before the loop: gcc cannot
    move them out itself, as the outputs written in the loop might alias p."""
    if expr.is_Atom:
        return expr
    free = expr.free_symbols
    if free and free <= invariant:
        if expr not in hoisted:
            hoisted[expr] = sp.Dummy(f"h{len(hoisted)}")
        return hoisted[expr]
    if isinstance(expr, (sp.Add, sp.Mul)):
        inv = [a for a in expr.args if a.free_symbols <= invariant]     # numbers too
        if len(inv) >= 2 and any(a.free_symbols for a in inv):
            rest = [a for a in expr.args if a not in inv]
            part = _hoist(expr.func(*inv), invariant, hoisted)
            return expr.func(part, *[_hoist(a, invariant, hoisted) for a in rest])
    return expr.func(*[_hoist(a, invariant, hoisted) for a in expr.args])


def _loop_lines(fmt: CFormatter, outputs, checks, slots, count: int, targets, status_prefix,
                invariant, serial: int, accumulate: bool = False):
    """``for (int c_ = 0; c_ < count; ++c_) { body }`` with the slots indexed by c_, after
    the cell-independent parts of the body, computed once."""
    hoisted: dict = {}
    outputs = [(label, _hoist(e, invariant, hoisted)) for label, e in outputs]
    checks = [Check(_hoist(c.expr, invariant, hoisted), c.relation, c.bound, c.status, c.message)
              for c in checks]
    names = {h: f"h{serial}_{k}" for k, h in enumerate(hoisted.values())}
    lines = []
    if hoisted:
        pre = build_block([(names[h], e) for e, h in hoisted.items()])
        pre_fmt = CFormatter(fmt.accessors)
        pre_fmt.temp_storage = {sp.Symbol(a.target): f"h{serial}{a.target}"
                                for a in pre.assignments if isinstance(a, Assignment)}
        outs = [o.target for o in pre.outputs]
        body = pre_fmt.statement_lines(pre, lambda k: outs[k], status_prefix)
        body = [re.sub(r"^(\s*const double )(tmp\d+)", rf"\1h{serial}\2", line) for line in body]
        lines += [f"    double {', '.join(outs)};"] + body
    inner = CFormatter(Accessors({**fmt.accessors.table, **names,
                                  **{sl.symbol: sl.text("c_") for sl in slots}}))
    body_block = build_block(outputs, checks)
    inner.temp_storage = {sp.Symbol(a.target): f"c{a.target}" for a in body_block.assignments
                          if isinstance(a, Assignment)}
    inner_lines = inner.statement_lines(body_block, lambda k: targets[k], status_prefix,
                                        indent="        ")
    inner_lines = [re.sub(r"^(\s*const double )(tmp\d+)", r"\1c\2", line)
                   for line in inner_lines]
    if accumulate:                          # target += term (the sum's other terms first)
        inner_lines = [line.replace(f"{t} = ", f"{t} += ", 1) if line.lstrip().startswith(t + " = ")
                       else line for line in inner_lines for t in targets[:1]]
    return lines + [f"    for (int c_ = 0; c_ < {count}; ++c_) {{"] + inner_lines + ["    }"]


def _numeric_blocks(plan: BlockSolve, closed) -> list:
    """The blocks solved at run time: all but those of one closed-form unknown."""
    return [blk for blk in plan.blocks if not (blk.size == 1 and blk.cols[0] in closed)]


def _solve_steps(plan: BlockSolve, closed=frozenset()) -> list[dict]:
    """The straight-line solve of A z = b as steps for the template: a block of one
    unknown ("one": the texts of z, its diagonal entry, b and the products with
    earlier unknowns), a larger block ("big": the SolveBlock), or a loop over a run
    of repeated blocks of one unknown ("loop": count and the unit's "one" texts,
    indexed by the counter c_; see cell_loops.find_sequence_runs)."""
    def sym(array, i):
        return sp.Symbol(f"{array}[{i}]")

    def one(blk):
        return sp.Tuple(sym("z", blk.cols[0]), sym("a", blk.diagonal[0][0]), sym("b", blk.rows[0]),
                        *[sym("a", e) * sym("z", j) for e, j in blk.off[0]])

    def texts(t, text):
        zt, at, bt, *terms = t.args
        pairs = []
        for term in terms:
            a_part = [f for f in term.args if text(f).startswith("a[")]
            z_part = [f for f in term.args if text(f).startswith("z[")]
            pairs.append((text(a_part[0]), text(z_part[0])))
        return {"z": text(zt), "a": text(at), "b": text(bt), "terms": pairs}

    return _block_steps(_numeric_blocks(plan, closed), one, texts,
                        lambda blk: {"name": blk.cols[0], "row": blk.rows[0]}, lambda blk: {})


def _block_steps(blocks, one, texts, one_extra, big_extra) -> list[dict]:
    """The steps of a solve over ``blocks`` in their order: "loop" for a run of repeated
    blocks of one unknown (cell_loops.find_sequence_runs on their ``one`` tuples), "one"
    for any other block of one unknown, "big" for larger blocks; ``texts`` turns a tuple
    into the template's texts, ``*_extra`` add fields to a step."""
    exprs = [one(b) if b.size == 1 else sp.Tuple(sp.Symbol(f"big[{k}]"))
             for k, b in enumerate(blocks)]
    runs = {r.start: r for r in find_sequence_runs(exprs, lambda x: x.name, fixed=("big",))}
    steps, k = [], 0
    while k < len(blocks):
        if k in runs:
            r = runs[k]
            where = {sl.symbol: sl.text("c_") for sl in r.slots}
            steps.append({"kind": "loop", "count": r.count, "first": k,
                          "unit": [texts(t, lambda x: where[x]) for t in r.templates]})
            k += r.count * r.period
            continue
        blk = blocks[k]
        if blk.size == 1:
            steps.append({"kind": "one", "first": k, "one": texts(one(blk), lambda x: x.name),
                          **one_extra(blk)})
        else:
            steps.append({"kind": "big", "first": k, "blk": blk, **big_extra(blk)})
        k += 1
    return steps


def _dz_steps(plan: BlockSolve, closed=frozenset()) -> list[dict]:
    """The block solve of dz/dy (rows of block B: A_BB^{-1} (R_B - sum A_BK dz_K)) as
    steps for the template, like :func:`_solve_steps`: a block of one unknown is
    straight-line code ("one": its diagonal entry and, per value, the products to
    subtract), repeated runs of them loops ("loop"), larger blocks "big" (their
    couplings as products, then a dense solve per column)."""
    def sym(array, i):
        return sp.Symbol(f"{array}[{i}]")

    blocks = plan.blocks

    def products(blk):
        """dz position in blk -> [(entry of a, dz position of the source)]."""
        pos = {c: i for i, c in enumerate(blk.columns)}
        out: dict[int, list] = {}
        for e, k, kb, kk in blk.couplings:
            src = blocks[kb]
            for i, c in enumerate(src.columns):
                dst = blk.dz + k * blk.width + pos[c]
                out.setdefault(dst, []).append((e, src.dz + kk * src.width + i))
        return out

    def one(blk):
        prods = products(blk)
        entries = [sp.Tuple(sym("dz", q), *[sym("a", e) * sym("dz", r) for e, r in prods.get(q, ())])
                   for q in range(blk.dz, blk.dz + blk.width)]
        return sp.Tuple(sym("a", blk.diagonal[0][0]), *entries)

    def texts(t, text):
        ad, *entries = t.args
        out = []
        for entry in entries:
            target, *terms = entry.args
            pairs = []
            for term in terms:
                a_part = [f for f in term.args if text(f).startswith("a[")]
                d_part = [f for f in term.args if text(f).startswith("dz[")]
                pairs.append((text(a_part[0]), text(d_part[0])))
            out.append((text(target), pairs))
        return {"a": text(ad), "entries": out}

    return _block_steps(_numeric_blocks(plan, closed), one, texts, lambda blk: {},
                        lambda blk: {"products": sorted(products(blk).items())})


def _dz_cost(step: dict) -> int:
    if step["kind"] == "one":
        return 1 + len(step["one"]["entries"])
    if step["kind"] == "loop":
        return 2 + sum(1 + len(u["entries"]) for u in step["unit"])
    return len(step["products"]) + 6


def _solve_cost(step: dict) -> int:
    if step["kind"] == "one":
        return 2
    if step["kind"] == "loop":
        return 2 * len(step["unit"]) + 2
    blk = step["blk"]
    return len(blk.diagonal) + 2 * blk.size + 4


def _solve_chunks(steps: list[dict], chunk_statements: int | None, cost=_solve_cost
                  ) -> list[list]:
    """The solve steps in runs of at most about ``chunk_statements`` statements (one
    static helper each; a single run is printed inline)."""
    chunks: list[list] = [[]]
    count = 0
    for step in steps:
        cost_ = cost(step)
        if chunk_statements and chunks[-1] and count + cost_ > chunk_statements:
            chunks.append([])
            count = 0
        chunks[-1].append(step)
        count += cost_
    return chunks


def _block_tables(plan: BlockSolve, chain, zrow, jac_csc) -> dict:
    """The template's view of the block solve: the sizes, and the index tables that
    scatter the block rows of dz/dy into J and jac_sparse (see block_solve)."""
    blocks = plan.blocks
    jrow_of_z = {j: r for r, j in zrow}
    cols, cols_ptr, jrow = [], [0], []
    for blk in blocks:
        cols.extend(blk.columns)
        cols_ptr.append(len(cols))
        jrow.extend(jrow_of_z[j] for j in blk.cols)
    source = []
    indptr, indices, src = jac_csc
    for c in range(len(indptr) - 1):
        for k in range(indptr[c], indptr[c + 1]):
            source.append(-1 if src[k] < 0 else plan.dz_position(src[k], c))
    assert all(v is not None for v in source)
    return dict(
        nb=len(blocks), na=len(plan.a_entries), nlu=plan.nlu, ndz=plan.ndz,
        max_block=plan.max_size,
        blk_size=[b.size for b in blocks], blk_piv=[b.piv for b in blocks],
        blk_dz=[b.dz for b in blocks], blk_cols=cols_ptr, dz_cols=cols, jrow=jrow,
        jac_source=source)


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


def _metadata(eom, fns, outputs, init, defaults, ctx) -> dict:
    socs = eom.socs
    formulas = eom.coordinate_formulas()
    jet = eom.jet           # once: eom.jet builds a new JetSpace (with empty memos) per access
    ny = ctx["ny"]
    rows = [[] for _ in range(ny)]
    for r, c in fns.sparsity:
        rows[r].append(c)
    indptr = [0]
    indices = []
    for r in rows:
        indices.extend(r)
        indptr.append(len(indices))
    chain_rows = {row for row, _ in fns.chain}
    return {
        "name": socs.name,
        "description": socs.description,
        "compiler": {"name": "socs-compiler", "version": __version__,
                     "sympy_version": sp.__version__},
        "provenance": {"spec_file": ctx["spec_file"], "spec_sha256": ctx["spec_sha256"]},
        "dof": eom.dof,
        "sizes": {"ny": ny, "nz": ctx["nz"], "nq": ctx["nq"], "np": ctx["np"],
                  "nout": ctx["nout"], "ninv": ctx["ninv"], "nsocs": ctx["nsocs"],
                  "init_nwork": ctx["init_nwork"], "init_niwork": ctx["init_niwork"]},
        "states": [{"name": str(s), "coordinate": n, "order": k}
                   for s, (n, k) in zip(eom.states, map(jet.split, eom.states))],
        "highest_derivatives": [str(s) for s in eom.highest],
        "coordinates": [{"name": c.name, "group": c.group,
                         "domain": _domain_json(c.domain, defaults),
                         "algebraic": c.name not in eom.unknowns,
                         "formula": sp.sstr(formulas[c.name]),
                         "description": c.description} for c in socs.coordinates],
        "velocities": ctx["vel_names"],
        "algebraic": [{"name": a.name, "formula": sp.sstr(a.expr), "equation": a.equation}
                      for a in eom.algebraic],
        "parameters": [{"name": p.name, "default": float(sp.N(p.default, 30)),
                        "default_exact": sp.sstr(p.default),
                        "domain": _domain_json(p.domain, defaults),
                        "description": p.description} for p in socs.parameters],
        "initial_values": {iv.key: float(sp.N(iv.value, 30)) for iv in socs.initial},
        "initial_state": list(init) if init is not None else None,
        "outputs": [{"name": n, "description": d, "expr": sp.sstr(e)} for n, d, e in outputs],
        "invariants": [{"label": i.label, "expr": sp.sstr(i.expr)} for i in eom.invariants],
        "jacobian_sparsity": {"shape": [ny, ny], "nonzeros": [list(x) for x in fns.sparsity],
                              "nnz": len(fns.sparsity),
                              "csr_indptr": indptr, "csr_indices": indices,
                              "csc_indptr": ctx["jac_csc"][0], "csc_indices": ctx["jac_csc"][1],
                              "jac_sparse_order": "csc"},
        # the structural pattern of the derivatives of q, q' and the invariants with respect
        # to y (NAME_init's dF/dy), for finite differences of grouped columns (simulate)
        "value_jacobian_sparsity": ctx["value_sparsity"],
        "explicit_highest_derivatives": fns.explicit,
        "status_codes": {n: c for n, c in STATUS_NAMES},
        "socs_residual": [{"label": e.label, "kind": e.kind, "expr": sp.sstr(e.residual)}
                          for e in eom.socs_residual],
        "implicit_residual": {
            "rows": ["chain" if r in chain_rows else "A yd - b" for r in range(ny)],
            "algebraic": [False] * ny,
            "index": 0 if ny else None},
        "names": {"states": [str(s) for s in eom.states], "coordinates": list(eom.jet.names),
                  "velocities": ctx["vel_names"], "parameters": [p.name for p in socs.parameters],
                  "outputs": [n for n, _, _ in outputs],
                  "highest_derivatives": [str(s) for s in eom.highest],
                  "invariants": [i.label for i in eom.invariants],
                  "socs_residual": [e.label for e in eom.socs_residual]},
        "functions": ["rhs", "jac", "jac_sparse", "coordinates", "invariants", "outputs", "residual",
                      "residual_jac", "socs_residual", "socs_residual_jac", "init", "init_work"],
    }


# --------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------
def write_model(generated: GeneratedModel | Sequence[GeneratedModel], outdir: str | Path) -> list[Path]:
    """Write DIR/NAME/ for each model, atomically: all folders or none change.

    Each folder is written to a temporary directory inside DIR and renamed over
    DIR/NAME; on any error the temporaries are removed and DIR is left as it was
    (folders already replaced in this call are restored from their backups).
    """
    models = [generated] if isinstance(generated, GeneratedModel) else list(generated)
    outdir = Path(outdir)
    created_outdir = not outdir.exists()
    outdir.mkdir(parents=True, exist_ok=True)
    staged: list[tuple[Path, Path]] = []
    done: list[tuple[Path, Path | None]] = []
    try:
        for m in models:
            tmp = Path(tempfile.mkdtemp(prefix=f".{m.name}.tmp", dir=outdir))
            staged.append((tmp, outdir / m.name))
            for fname, text in m.files:
                with open(tmp / fname, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(text)
        for tmp, final in staged:
            backup = None
            if final.exists():
                backup = Path(tempfile.mkdtemp(prefix=f".{final.name}.old", dir=outdir))
                backup.rmdir()
                os.replace(final, backup)
            try:
                os.replace(tmp, final)
            except BaseException:
                if backup is not None:
                    os.replace(backup, final)
                raise
            done.append((final, backup))
    except BaseException:
        for final, backup in reversed(done):
            shutil.rmtree(final, ignore_errors=True)
            if backup is not None:
                os.replace(backup, final)
        for tmp, _ in staged:
            shutil.rmtree(tmp, ignore_errors=True)
        if created_outdir:
            shutil.rmtree(outdir, ignore_errors=True)
        raise
    for _, backup in done:
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
    return [final for _, final in staged]


def compile_specs(paths: Sequence[str], outdir: str | Path):
    """``socs compile SPEC... -o DIR``: run the pipeline on each spec, emit, write.

    Returns (written folders, compilations).  Nothing is written unless every
    spec compiles (a spec with errors, or not determined, writes nothing).
    """
    from ..driver import run
    comps = [run(p) for p in paths]
    bad = [c for c in comps if not c.ok or c.reduction is None]
    if bad:
        return [], comps
    models = [emit(c.reduction, c.source.text if c.source is not None else None) for c in comps]
    return write_model(models, outdir), comps
