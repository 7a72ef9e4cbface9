"""The Jacobians of values computed from the state (NAME_outputs_jac, NAME_coordinates_jac).

A value e(t, y, z, p) (an output, a coordinate or a velocity) may read the
highest derivatives z, which solve A z = b: then de/dy = de/dy|_z + (de/dz) dz/dy
and de/dp = de/dp|_z + (de/dz) dz/dp.  dz/dy and dz/dp are the block solves of
NAME_jac and NAME_jac_p (same plans, same LU factors), so only the partials at
fixed z are differentiated here, and the products with dz are a table of
(destination, de/dz entry, dz position) triples.  With every z_j in closed form
there is no dz array: the closed forms are substituted and differentiated.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..analysis.block_solve import BlockSolve
from ..symbolic.cell_shapes import CellPartials
from .expression_ir import Block, build_block


@dataclass(frozen=True)
class ValueJacobian:
    # one block (shared subexpressions, one C body to chunk): the nonzeros of de/dy at
    # fixed z, then of de/dp at fixed z, then of de/dz (every z closed: the totals, no de/dz)
    values: Block
    dy_index: tuple[int, ...]     # r * NY + c of each de/dy
    dp_index: tuple[int, ...]     # r * NP + k of each de/dp
    dz_index: tuple[tuple[int, int], ...]    # (r, j) of each de/dz
    dy_terms: tuple[tuple[int, int, int], ...]   # (r * NY + c, entry of de/dz, position in dz/dy)
    dp_terms: tuple[tuple[int, int, int], ...]   # (r * NP + k, entry of de/dz, position in dz/dp)
    pattern_y: tuple[tuple[int, int], ...]       # structural nonzeros (r, c) of de/dy
    pattern_p: tuple[tuple[int, int], ...]       # structural nonzeros (r, k) of de/dp
    needs_z: bool                 # the function solves A z = b (else the domain checks suffice)

    def target(self, k: int, ay: str, ap: str, az: str) -> str:
        """The C or numpy element output k of ``values`` goes to."""
        ny, npr = len(self.dy_index), len(self.dp_index)
        if k < ny:
            return ay(self.dy_index[k]) if callable(ay) else f"{ay}[{self.dy_index[k]}]"
        if k < ny + npr:
            return ap(self.dp_index[k - ny]) if callable(ap) else f"{ap}[{self.dp_index[k - ny]}]"
        return az(self.dz_index[k - ny - npr]) if callable(az) else f"{az}[{k - ny - npr}]"

    def blocks(self) -> tuple[Block, ...]:
        return (self.values,)


def _partials(exprs, symbols, partials: CellPartials):
    """[(row, column, derivative)] of the structural nonzeros, row by row."""
    col = {s: i for i, s in enumerate(symbols)}
    out = []
    for r, e in enumerate(exprs):
        cols = sorted(col[s] for s in e.free_symbols if s in col)
        for i, d in zip(cols, partials.partials(e, [symbols[i] for i in cols])):
            if d != 0:
                out.append((r, i, d))
    return out


def build_value_jacobian(labels, exprs, states, highest, params, closed: dict, plan: BlockSolve,
                         pplan: BlockSolve | None, partials: CellPartials) -> ValueJacobian:
    """de/dy and de/dp of ``exprs`` (functions of t, y, z, p); ``pplan`` is the plan of
    dz/dp (None when every z_j is closed, as then ``closed`` holds them all)."""
    ny, npar = len(states), len(params)
    all_closed = len(closed) == len(highest)
    if all_closed:
        sub = {highest[j]: f for j, f in closed.items()}
        exprs = [e.xreplace(sub) for e in exprs]
    dy = _partials(exprs, states, partials)
    dp = _partials(exprs, params, partials)
    dz = [] if all_closed else _partials(exprs, highest, partials)
    pat_y = {(r, c) for r, c, _ in dy}
    pat_p = {(r, k) for r, k, _ in dp}
    dy_terms, dp_terms = [], []
    if dz:
        ypat, ppat = plan.pattern(), pplan.pattern()
        for e, (r, j, _) in enumerate(dz):
            for c in sorted(ypat.get(j, ())):
                dy_terms.append((r * ny + c, e, plan.dz_position(j, c)))
                pat_y.add((r, c))
            for k in sorted(ppat.get(j, ())):
                dp_terms.append((r * npar + k, e, pplan.dz_position(j, k)))
                pat_p.add((r, k))
    assert all(t[2] is not None for t in dy_terms + dp_terms)
    return ValueJacobian(
        build_block([(f"d{labels[r]}/d{states[c]}", d) for r, c, d in dy]
                    + [(f"d{labels[r]}/d{params[k]}", d) for r, k, d in dp]
                    + [(f"d{labels[r]}/d{highest[j]}", d) for r, j, d in dz]),
        tuple(r * ny + c for r, c, _ in dy), tuple(r * npar + k for r, k, _ in dp),
        tuple((r, j) for r, j, _ in dz), tuple(dy_terms), tuple(dp_terms),
        tuple(sorted(pat_y)), tuple(sorted(pat_p)),
        bool(dz) or any(d.free_symbols & set(highest) for _, _, d in dy + dp))


def csc_pattern(ncols: int, pattern) -> tuple[list[int], list[int], list[tuple[int, int]]]:
    """(column pointers, row indices, (row, column) in CSC order) of a set of (row, col)."""
    entries = sorted(pattern, key=lambda rc: (rc[1], rc[0]))
    colptr = [0] * (ncols + 1)
    for _, c in entries:
        colptr[c + 1] += 1
    for c in range(ncols):
        colptr[c + 1] += colptr[c]
    return colptr, [r for r, _ in entries], entries
