"""The parameter Jacobian df/dp of the rhs (NAME_jac_p), for every target.

The chain rows u^(k)' = u^(k+1) do not depend on p.  The rows of the highest
derivatives are dz/dp = A^{-1} R_p with R_p = db/dp - (dA/dp) z, solved with
the same block-triangular plan (and the same LU factors) as dz/dy: the blocks
of A's pattern do not depend on the columns, only the column patterns do, so
the plan of dz/dp is :func:`~socs_compiler.analysis.block_solve.plan_block_solve`
on the parameters' pattern of R_p.  An unknown in closed form is differentiated
at compile time, as for dz/dy; A is never inverted symbolically.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ..analysis.block_solve import BlockSolve, plan_block_solve
from ..symbolic.cell_shapes import CellPartials
from .expression_ir import Block, build_block


@dataclass(frozen=True)
class ParamJacobian:
    rp: Block                     # numpy: the structural nonzeros of R_p (all rows of A)
    rp_index: tuple[tuple[int, int], ...]   # (row j of A, parameter k) of each
    plan: BlockSolve              # the block solve of dz/dp (same blocks as dz/dy)
    c_dzp: Block                  # C: dz_j/dp of the closed z_j, then R_p of the other rows
    c_dzp_targets: tuple[str, ...]
    scatter: tuple[tuple[int, int], ...]    # (r * NP + k in dfdp, position in dzp)
    closed_values: Block | None   # every z_j closed: the nonzeros of df/dp directly
    closed_index: tuple[int, ...]           # r * NP + k of each


def build_param_jacobian(A, b, a_rows, a_nz, highest, params, closed, numeric_rows,
                         zrow, partials: CellPartials) -> ParamJacobian:
    """The blocks of NAME_jac_p; derivatives only where a parameter occurs."""
    nz, npar = len(highest), len(params)
    index = {s: k for k, s in enumerate(params)}
    entries: dict[tuple[int, int], sp.Expr] = {}        # (row j, parameter k) -> R_p entry
    all_closed = len(closed) == nz
    if all_closed:          # no R_p: every target differentiates the closed forms
        return _all_closed(highest, params, closed, zrow, partials, a_nz)
    for j in range(nz):
        syms = {s for s in b[j].free_symbols if s in index}
        for l in a_rows[j]:
            syms |= {s for s in A[j, l].free_symbols if s in index}
        syms = sorted(syms, key=index.__getitem__)
        db = partials.partials(b[j], syms)
        dA = {l: partials.partials(A[j, l], syms) for l in a_rows[j]}
        for k, s in enumerate(syms):
            d = db[k]
            for l in a_rows[j]:
                if dA[l][k] != 0:
                    d -= dA[l][k] * highest[l]
            if d != 0:
                entries[(j, index[s])] = d
    keys = sorted(entries)
    rp = build_block([(f"Rp[{j},{params[k]}]", entries[(j, k)]) for j, k in keys])
    m_rows: list[list[int]] = [[] for _ in range(nz)]
    for j, k in keys:
        m_rows[j].append(k)
    plan = plan_block_solve(nz, npar, a_nz, m_rows)
    cdz, cdz_targets = [], []
    closed_dz: dict[tuple[int, int], sp.Expr] = {}
    for blk in plan.blocks:
        if blk.size == 1 and blk.cols[0] in closed:
            j = blk.cols[0]
            form = closed[j]
            dform = partials.partials(form, [params[k] for k in blk.columns])
            for c, k in enumerate(blk.columns):
                if params[k] in form.free_symbols and dform[c] != 0:
                    closed_dz[(j, k)] = dform[c]
                    cdz.append((f"d{highest[j]}/d{params[k]}", dform[c]))
                    cdz_targets.append(f"dz[{blk.dz + c}]")
    for j, k in keys:
        if j in numeric_rows:
            cdz.append((f"Rp[{j},{params[k]}]", entries[(j, k)]))
            cdz_targets.append(f"dz[{plan.r_position(j, k)}]")
    scatter = []
    for r, j in sorted(zrow):
        for k in plan.pattern().get(j, ()):
            scatter.append((r * npar + k, plan.dz_position(j, k)))
    return ParamJacobian(rp, tuple(keys), plan, build_block(cdz), tuple(cdz_targets),
                         tuple(scatter), None, ())


def _all_closed(highest, params, closed, zrow, partials: CellPartials, a_nz) -> ParamJacobian:
    """Every z_j in closed form (a function of t, y, p): df/dp is their derivatives,
    taken in the parameters that occur in each."""
    nz, npar = len(highest), len(params)
    index = {s: k for k, s in enumerate(params)}
    vals, where = [], []
    for r, j in sorted(zrow):
        form = closed[j]
        ks = sorted(index[s] for s in form.free_symbols if s in index)
        for k, d in zip(ks, partials.partials(form, [params[k] for k in ks])):
            if d != 0:
                vals.append((f"df[{r}]/d{params[k]}", d))
                where.append(r * npar + k)
    plan = plan_block_solve(nz, npar, a_nz, [[] for _ in range(nz)])
    return ParamJacobian(build_block([]), (), plan, build_block([]), (), (), build_block(vals),
                         tuple(where))
