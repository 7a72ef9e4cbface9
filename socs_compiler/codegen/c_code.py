"""The C target: the bodies of NAME.c's functions, its cell loops, block solve steps and tables.

:func:`c_context` prints every function's :class:`~.expression_ir.Block` with
the C formatter (runs of repeated cells as loops, long bodies in static
helpers of at most ``chunk_statements`` statements) and returns the template
variables of ``model.h.j2`` and ``model.c.j2`` that are C's alone.
"""

from __future__ import annotations

import itertools
import re

import sympy as sp

from ..analysis.block_solve import BlockSolve
from ..diagnostics import working_on
from ..symbolic.cell_shapes import parse_element
from .c_formatter import CFormatter
from .cell_loops import (
    cell_checks,
    check_runs,
    find_runs,
    find_sequence_runs,
    fuse_runs,
    split_sums,
)
from .dae_form import build_dae_form, dae_c_context
from .escape import c_comment, c_string
from .expression_ir import Accessors, Assignment, Block, Check, build_block
from .functions import Functions, Layout, numeric_blocks, phase_accessors
from .normal_equations import NormalEquations
from .value_jacobian import ValueJacobian, csc_pattern

# NAME_init keeps its work arrays on the stack up to this many doubles (256 KiB);
# larger models need NAME_init_work with caller-provided arrays
INIT_STACK_DOUBLES = 32768


def init_work_size(ny: int, normal: NormalEquations, nd: int, jac_nnz: int) -> int:
    """Doubles of NAME_init_work's work array (its layout is in the template)."""
    return (max(jac_nnz, 1) + max(nd, 1) + 2 * normal.neq + 2 * max(normal.ng, 1)
            + max(normal.ne, 1) + 2 * ny)


def project_work_size(ny: int, ninv: int) -> int:
    """Doubles of NAME_project_work's work array: dr/dy (NINV x NY), the Cholesky factor
    of its Gram matrix (NINV x NINV), the residuals and the multipliers (NINV each)."""
    return max(ninv * ny + ninv * ninv + 2 * ninv, 1)


def c_cell_loops(block: Block, target, fmt: CFormatter, status_prefix: str, serial):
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
    outputs, sums = split_sums(outputs, rest, fmt)
    cell_check_runs = check_runs(checks, fmt)
    if not fused and not cell_check_runs and not sums:
        return None
    in_runs = {r.start + i for r in cell_check_runs for i in range(r.count * r.period)}
    kept_checks = [c for i, c in enumerate(checks) if i not in in_runs]
    rest_block = build_block([outputs[k] for k in rest], kept_checks)
    lines = []
    invariant = _invariant_symbols(fmt)
    for r in cell_check_runs:                   # in order: a unit of r.period checks per cell
        lines += _loop_lines(fmt, [], cell_checks(r, checks), r.slots, r.count, [],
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




def solve_steps(plan: BlockSolve, closed=frozenset()) -> list[dict]:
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

    return _block_steps(numeric_blocks(plan, closed), one, texts,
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
                          "unit": [texts(t, lambda x, where=where: where[x])
                                   for t in r.templates]})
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


def dz_steps(plan: BlockSolve, closed=frozenset()) -> list[dict]:
    """The block solve of dz/dy (rows of block B: A_BB^{-1} (R_B - sum A_BK dz_K)) as
    steps for the template, like :func:`solve_steps`: a block of one unknown is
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

    return _block_steps(numeric_blocks(plan, closed), one, texts, lambda blk: {},
                        lambda blk: {"products": sorted(products(blk).items())})


def dz_cost(step: dict) -> int:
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


def solve_chunks(steps: list[dict], chunk_statements: int | None, cost=_solve_cost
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


def block_tables(plan: BlockSolve, chain, zrow, jac_csc) -> dict:
    """The template's view of the block solve: the sizes, and the index tables that
    scatter the block rows of dz/dy into J and jac_sparse (see block_solve)."""
    blocks = plan.blocks
    jrow_of_z = {j: r for r, j in zrow}
    cols, cols_ptr, jrow = [], [0], []
    for blk in blocks:
        cols.extend(blk.columns)
        cols_ptr.append(len(cols))
        # -1: a Lagrange multiplier, a z_j that is not the derivative of a state
        jrow.extend(jrow_of_z.get(j, -1) for j in blk.cols)
    source = []
    indptr, _indices, src = jac_csc
    for c in range(len(indptr) - 1):
        for k in range(indptr[c], indptr[c + 1]):
            source.append(-1 if src[k] < 0 else plan.dz_position(src[k], c))
    assert all(v is not None for v in source)
    return {"nb": len(blocks), "na": len(plan.a_entries), "nlu": plan.nlu, "ndz": plan.ndz,
            "max_block": plan.max_size,
            "blk_size": [b.size for b in blocks], "blk_piv": [b.piv for b in blocks],
            "blk_dz": [b.dz for b in blocks], "blk_cols": cols_ptr, "dz_cols": cols,
            "jrow": jrow, "jac_source": source}


# --------------------------------------------------------------------------
# the bodies of NAME.c
# --------------------------------------------------------------------------
class CBodies:
    """Prints blocks as C lines; the static helpers of chunked bodies are kept in the
    order the bodies are printed (``helpers``), and the hoisted values of the cell
    loops are numbered in that order too: print in NAME.c's order."""

    def __init__(self, layout: Layout, prefix: str, chunk_statements: int | None,
                 roll_cells: bool):
        self.fmt = CFormatter(layout.accessors())
        self.fmt_q = CFormatter(phase_accessors(layout))     # functions of (q, q', q'')
        self.prefix, self.chunk_statements, self.roll_cells = prefix, chunk_statements, roll_cells
        self.status_prefix = f"{prefix}_"
        self.helpers: list[str] = []
        self.loop_serial = itertools.count()

    def lines(self, block: Block, array, key: str, phase: bool = False) -> list[str]:
        working_on(f"the C code of {self.prefix}_{key}")
        fmt = self.fmt_q if phase else self.fmt
        rolled = (c_cell_loops(block, array, fmt, self.status_prefix, self.loop_serial)
                  if self.roll_cells else None)
        if rolled is not None:
            block, array, loops = rolled
        helpers, lines = fmt.chunked_lines(block, array, self.status_prefix,
                                           f"{self.prefix}_{key}_part", self.chunk_statements,
                                           attribute=f"{self.prefix}_NOINLINE_")
        self.helpers.extend(helpers)
        return lines + (loops if rolled is not None else [])


def _value_jacobian(body: CBodies, vj: ValueJacobian, key: str, arrays) -> dict:
    """The body and tables of one NAME_*_jac (see value_jacobian and model.c.j2)."""
    ay, ap = arrays
    return {"values": body.lines(vj.values, lambda k: vj.target(k, ay, ap, "oz"), key),
            "noz": len(vj.dz_index),
            "dy_terms": [v for term in vj.dy_terms for v in term],
            "dp_terms": [v for term in vj.dp_terms for v in term],
            "needs_z": vj.needs_z, "ay": ay, "ap": ap}


def c_context(fns: Functions, layout: Layout, prefix: str, names: dict, normal: NormalEquations,
              normal_tables: dict, jac_csc, *, chunk_statements: int | None, roll_cells: bool) -> dict:
    """The template variables of the C files: function bodies, solve steps, tables,
    string literals of the names and the sizes of NAME_init's work arrays."""
    ny, nq = len(layout.states), len(layout.eom.jet.names)
    body = CBodies(layout, prefix, chunk_statements, roll_cells)
    all_closed = fns.c_jac_values is not None        # every z_j has a closed form
    closed_z = {layout.highest[j]: f for j, f in fns.closed.items()}
    rj_index, sj_index = fns.residual_jac_index, fns.socs_jac_index
    ctx = {}
    ctx["c_z"] = body.lines(fns.c_zsolve, lambda k: fns.c_zsolve_targets[k], "highest")
    ctx["c_domain"] = body.lines(fns.domain, "unused", "domain")
    # every z_j in closed form: the rhs is one block in y, with no z array
    ctx["c_rhs"] = (body.lines(build_block([(label, e.xreplace(closed_z)) for label, e in
                                            fns.rhs.source[0]]), "dydt", "rhs")
                    if all_closed else body.lines(fns.rhs, "dydt", "rhs"))
    ctx["c_dz"] = body.lines(fns.c_dz, lambda k: fns.c_dz_targets[k], "dz_dy")
    ctx["c_jac_values"] = (body.lines(fns.c_jac_values, "values", "jac_sparse")
                           if all_closed else None)
    ctx["c_coordinates"] = body.lines(fns.coordinates,
                                      lambda k: f"q[{k}]" if k < nq else f"qd[{k - nq}]",
                                      "coordinates")
    ctx["c_invariants"] = body.lines(fns.invariants, "r", "invariants")
    ctx["c_outputs"] = body.lines(fns.outputs, "out", "outputs")
    ctx["c_residual"] = body.lines(fns.residual, "r", "residual")
    ctx["c_residual_jac"] = body.lines(
        fns.residual_jac,
        lambda k: ("dGdy", "dGdyd")[rj_index[k][0]] + f"[{rj_index[k][1] * ny + rj_index[k][2]}]",
        "residual_jac")
    ctx["c_domain_q"] = body.lines(fns.domain_q, "unused", "domain_q", phase=True)
    ctx["c_socs_residual"] = body.lines(fns.socs_residual, "r", "socs_residual", phase=True)
    ctx["c_socs_jac"] = body.lines(
        fns.socs_jac,
        lambda k: (("dq", "dqd", "dqdd")[sj_index[k][0]]
                   + f"[{sj_index[k][1] * nq + sj_index[k][2]}]"),
        "socs_residual_jac", phase=True)
    ctx["c_init_jac"] = body.lines(fns.init_jac, lambda k: f"D[{k}]", "init_jac")
    mrows = fns.multiplier_rows
    if mrows is not None:
        ctx["c_socs_V"] = body.lines(mrows.V, lambda k: f"V[{mrows.V_index[k]}]", "socs_V",
                                     phase=True)
        ctx["c_socs_dV"] = body.lines(mrows.dV, "dv", "socs_dV", phase=True)
        ctx["ndv"] = len(mrows.dV_index)
        ctx["dv_index"] = [v for entry in mrows.dV_index for v in entry]
    plan = fns.plan
    solve = solve_chunks(solve_steps(plan, fns.closed), chunk_statements)
    dz = solve_chunks(dz_steps(plan, fns.closed), chunk_statements, dz_cost)
    ctx.update(
        c_str=c_string, comment=c_comment,
        **{f"{kind}_names_c": [c_string(s) for s in names[kind]]
           for kind in ("state", "coord", "vel", "param", "out", "inv", "socs")},
        **block_tables(plan, fns.chain, fns.zrow, jac_csc),
        solve_chunks=solve, dz_chunks=dz,
        # the LU helpers only where a block of more than one unknown needs them
        uses_lu=any(step["kind"] == "big" for chunk in solve + dz for step in chunk)
        or mrows is not None,
        init_nwork=init_work_size(ny, normal, len(fns.init_jac_index), len(fns.sparsity)),
        init_stack_limit=INIT_STACK_DOUBLES,
    )
    # NAME_jac_p: df/dp, printed last (the helpers and loop numbers of the other bodies
    # stay as they were)
    jp = fns.jac_p
    npar = len(layout.params)
    ctx["c_dzp"] = body.lines(jp.c_dzp, lambda k: jp.c_dzp_targets[k], "dz_dp")
    ctx["dzp_chunks"] = solve_chunks(dz_steps(jp.plan, fns.closed), chunk_statements, dz_cost)
    ctx["ndzp"] = jp.plan.ndz
    ctx["jacp_dest"] = [d for d, _ in jp.scatter]
    ctx["jacp_src"] = [s for _, s in jp.scatter]
    ctx["jac_p_nnz"] = len(jp.closed_index) if all_closed else len(jp.scatter)
    # NAME_invariants_jac: init_jac's dr/dy entries, dense row-major; printed after jac_p
    # for the same reason
    inv_index = fns.invariants_jac_index
    ctx["c_invariants_jac"] = body.lines(fns.invariants_jac, lambda k: f"dr[{inv_index[k]}]",
                                         "invariants_jac")
    ctx["project_nwork"] = project_work_size(ny, len(layout.eom.invariants))
    ctx["project_on_stack"] = ctx["project_nwork"] <= INIT_STACK_DOUBLES
    # NAME_jac_p_sparse: the same nonzeros in compressed sparse column order
    dest = jp.closed_index if all_closed else [d for d, _ in jp.scatter]
    colptr, rowind, entries = csc_pattern(npar, {(d // npar, d % npar) for d in dest})
    csc_pos = {r * npar + k: i for i, (r, k) in enumerate(entries)}
    ctx["jac_p_csc"] = (colptr, rowind)
    ctx["c_jac_p_sparse_values"] = (body.lines(jp.closed_values,
                                               lambda k: f"values[{csc_pos[jp.closed_index[k]]}]",
                                               "jac_p_sparse") if all_closed else None)
    src = dict(jp.scatter)
    ctx["jacp_csc_source"] = [] if all_closed else [src[r * npar + k] for r, k in entries]
    # NAME_outputs_jac, NAME_coordinates_jac
    for key, vj, arrays in (("outputs_jac", fns.outputs_jac, ("dody", "dodp")),
                            ("coordinates_jac", fns.coordinates_jac, ("dcdy", "dcdp"))):
        ctx[f"c_{key}"] = _value_jacobian(body, vj, key, arrays)
    # NAME_init puts work (doubles) and iwork (ints) on the stack below the limit
    ctx["init_on_stack"] = (ctx["init_nwork"] + (normal_tables["init_niwork"] + 1) // 2
                            <= INIT_STACK_DOUBLES)
    # the DAE form's bodies (none where NW = 0), printed after the others for the same reason
    dae = build_dae_form(fns, layout)
    ctx.update(dae_c_context(dae, fns, body))
    ctx["dae_names_c"] = [c_string(s) for s in dae.names]
    ctx["c_helpers"] = body.helpers           # complete only now: every body is printed
    return ctx
