"""The Jacobians of values computed from the state (NAME_outputs_jac, NAME_coordinates_jac).

A value e(t, y, z, p) (an output, a coordinate or a velocity) may read the
highest derivatives z, which solve A z = b: then de/dy = de/dy|_z + (de/dz) dz/dy
and de/dp = de/dp|_z + (de/dz) dz/dp.  Only the partials at fixed z are
differentiated here; the products with dz are a table of (destination, de/dz
entry, dz position) triples.  dz/dy and dz/dp come from what the model already
computes: the block solves of NAME_jac and NAME_jac_p (same plans, same LU
factors), or, with every z_j in closed form, the nonzeros of NAME_jac_sparse and
NAME_jac_p_sparse (their z_j rows are the closed forms' derivatives).  Substituting
the closed forms into the values instead made expressions, and emit, much larger.
A value that reads no z costs its own partials only.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ..analysis.block_solve import BlockSolve
from ..symbolic.cell_shapes import CellPartials
from .expression_ir import Block, build_block


@dataclass(frozen=True)
class ValueJacobian:
    # one block (shared subexpressions, one C body to chunk): the nonzeros of de/dy at
    # fixed z, then of de/dp at fixed z, then of de/dz
    values: Block
    dy_index: tuple[int, ...]     # r * NY + c of each de/dy
    dp_index: tuple[int, ...]     # r * NP + k of each de/dp
    dz_index: tuple[tuple[int, int], ...]    # (r, j) of each de/dz
    # (r * NY + c, entry of de/dz, position in dz/dy): dz/dy is the block solve's dz, or
    # with every z closed the values of NAME_jac_sparse; the same for dz/dp
    dy_terms: tuple[tuple[int, int, int], ...]
    dp_terms: tuple[tuple[int, int, int], ...]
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
    """[(row, column, derivative)] of the structural nonzeros, row by row.

    A sum is differentiated term by term: an output summed over the cells of a chain
    (a total energy) then has one shape per kind of term, differentiated once through
    ``partials``, instead of one large expression per column."""
    col = {s: i for i, s in enumerate(symbols)}
    out = []
    for r, e in enumerate(exprs):
        by_col: dict[int, list] = {}
        for term in (e.args if isinstance(e, sp.Add) else (e,)):
            cols = sorted(col[s] for s in term.free_symbols if s in col)
            for i, d in zip(cols, partials.partials(term, [symbols[i] for i in cols])):
                if d != 0:
                    by_col.setdefault(i, []).append(d)
        for i in sorted(by_col):
            d = sp.Add(*by_col[i])
            if d != 0:
                out.append((r, i, d))
    return out


class ClosedDz:
    """dz/dy or dz/dp when every z_j is closed, where NAME_jac_sparse (or _jac_p_sparse)
    stores it: ``pattern()`` and ``dz_position(j, c)`` as a BlockSolve has them."""

    def __init__(self, entries, row_of: dict[int, int], ncols: int):
        # entries: the structural nonzeros (row of f, column) of df/dy or df/dp
        _, _, csc = csc_pattern(ncols, entries)
        self._position = {rc: i for i, rc in enumerate(csc)}
        self._row_of = row_of
        by_row: dict[int, list[int]] = {}
        for r, c in sorted(entries):
            by_row.setdefault(r, []).append(c)
        self._pattern = {j: tuple(by_row[r]) for j, r in sorted(row_of.items()) if r in by_row}

    def pattern(self) -> dict[int, tuple[int, ...]]:
        return self._pattern

    def dz_position(self, j: int, c: int) -> int | None:
        return self._position.get((self._row_of[j], c))


def build_value_jacobian(labels, exprs, states, highest, params,
                         ysource: BlockSolve | ClosedDz, psource: BlockSolve | ClosedDz,
                         partials: CellPartials) -> ValueJacobian:
    """de/dy and de/dp of ``exprs`` (functions of t, y, z, p); ``ysource`` and ``psource``
    say where dz/dy and dz/dp are (a BlockSolve or a ClosedDz)."""
    ny, npar = len(states), len(params)
    zset = set(highest)
    dy = _partials(exprs, states, partials)
    dp = _partials(exprs, params, partials)
    # only the values that read z have de/dz and products with dz
    reading = [r for r, e in enumerate(exprs) if e.free_symbols & zset]
    dz = [(reading[i], j, d)
          for i, j, d in _partials([exprs[r] for r in reading], highest, partials)]
    pat_y = {(r, c) for r, c, _ in dy}
    pat_p = {(r, k) for r, k, _ in dp}
    dy_terms, dp_terms = [], []
    if dz:
        ypat, ppat = ysource.pattern(), psource.pattern()
        for e, (r, j, _) in enumerate(dz):
            for c in sorted(ypat.get(j, ())):
                dy_terms.append((r * ny + c, e, ysource.dz_position(j, c)))
                pat_y.add((r, c))
            for k in sorted(ppat.get(j, ())):
                dp_terms.append((r * npar + k, e, psource.dz_position(j, k)))
                pat_p.add((r, k))
    assert all(t[2] is not None for t in dy_terms + dp_terms)
    return ValueJacobian(
        build_block([(f"d{labels[r]}/d{states[c]}", d) for r, c, d in dy]
                    + [(f"d{labels[r]}/d{params[k]}", d) for r, k, d in dp]
                    + [(f"d{labels[r]}/d{highest[j]}", d) for r, j, d in dz]),
        tuple(r * ny + c for r, c, _ in dy), tuple(r * npar + k for r, k, _ in dp),
        tuple((r, j) for r, j, _ in dz), tuple(dy_terms), tuple(dp_terms),
        tuple(sorted(pat_y)), tuple(sorted(pat_p)), bool(reading))


def csc_pattern(ncols: int, pattern) -> tuple[list[int], list[int], list[tuple[int, int]]]:
    """(column pointers, row indices, (row, column) in CSC order) of a set of (row, col)."""
    entries = sorted(pattern, key=lambda rc: (rc[1], rc[0]))
    colptr = [0] * (ncols + 1)
    for _, c in entries:
        colptr[c + 1] += 1
    for c in range(ncols):
        colptr[c + 1] += colptr[c]
    return colptr, [r for r, _ in entries], entries
