"""The plan of the block-triangular solve of A(t, y) z = b(t, y) and of dz/dy.

Used by the emit stage.  The highest derivatives z solve A z = b (eq. (glde)
projected on the null space of C_V, with C_K differentiated to its highest
order).  A is sparse: for a chain of N cells it is block diagonal up to a
permutation, with blocks of one or two unknowns.  A dense LU of the NZ x NZ
matrix costs O(NZ^3) per call and O(NZ^2) stack; instead the compiler reads
off the block-triangular form of A's *structural* pattern (a perfect matching,
then Tarjan's strongly connected components:
:func:`~socs_compiler.signature_matrix.block_triangular`) and the generated
code solves the diagonal blocks one after the other, each after the earlier
blocks it depends on (a dense LU with partial pivoting inside a block of more
than one unknown).

The Jacobian dz/dy = A^{-1} R with R = db/dy - (dA/dy) z is computed block
row by block row in the same order: rows of block B are
A_BB^{-1} (R_B - sum_{K < B} A_BK dz_K/dy), and all rows of a block share one
column pattern, the union of their structural nonzeros.  The values of every
block are stored densely (m_B rows of w_B columns), so the work and the
storage are O(sum m_B w_B), the structural nonzeros of dz/dy, and never
NZ x NY.

Everything here is data (indices); the templates lay the code out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import scipy.sparse

from .signature_matrix import block_triangular, dulmage_mendelsohn


@dataclass(frozen=True)
class SolveBlock:
    """One diagonal block A_BB of the block-triangular form (m = len(rows) unknowns).

    ``rows[k]`` are equations (rows of A), ``cols[k]`` the unknowns z_j, in the
    order of the block's dense m x m storage (row-major).  ``diagonal`` lists
    (index of the entry in the nonzeros of A, local row, local column) of the
    entries inside the block; ``off[k]`` the entries of row ``rows[k]`` in
    columns of earlier blocks, as (index of the entry, unknown j).  ``lu`` and
    ``piv`` are the offsets of the block's factors and pivots (blocks of more
    than one unknown only; a 1 x 1 block is its entry of A); ``dz`` the offset
    of its rows of dz/dy, ``columns`` their common pattern (states, ascending),
    ``couplings`` the products to subtract before the solve: (index of A's
    entry, local row of this block, earlier block, local row of that block).
    """

    rows: tuple[int, ...]
    cols: tuple[int, ...]
    diagonal: tuple[tuple[int, int, int], ...]
    off: tuple[tuple[tuple[int, int], ...], ...]
    lu: int
    piv: int
    dz: int
    columns: tuple[int, ...]
    couplings: tuple[tuple[int, int, int, int], ...]

    @property
    def size(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.columns)


@dataclass(frozen=True)
class BlockSolve:
    """The blocks in solve order, and where each value of dz/dy is stored."""

    nz: int
    ny: int
    a_entries: tuple[tuple[int, int], ...]      # (row, column) of A's nonzeros, row-major
    blocks: tuple[SolveBlock, ...]
    nlu: int                                    # sum of m^2 over blocks of m > 1: factors
    ndz: int                                    # sum of m w: the values of dz/dy
    max_size: int                               # the largest block (local work arrays)

    def block_of_unknown(self) -> dict[int, tuple[int, int]]:
        """unknown j -> (block, local row of dz_j/dy in it)."""
        return {j: (b, k) for b, blk in enumerate(self.blocks) for k, j in enumerate(blk.cols)}

    def block_of_equation(self) -> dict[int, tuple[int, int]]:
        """equation i -> (block, local row of R_i in it, before the solve)."""
        return {i: (b, k) for b, blk in enumerate(self.blocks) for k, i in enumerate(blk.rows)}

    def r_position(self, row: int, column: int) -> int:
        """Where the entry R[row, column] goes in dz (before the block solve)."""
        b, k = self._equations[row]
        blk = self.blocks[b]
        return blk.dz + k * blk.width + self._column_index[b][column]

    def dz_position(self, unknown: int, column: int) -> int | None:
        """Where d z_unknown / d y_column is stored after the solve (None: structurally 0)."""
        b, k = self._unknowns[unknown]
        blk = self.blocks[b]
        c = self._column_index[b].get(column)
        return None if c is None else blk.dz + k * blk.width + c

    def pattern(self) -> dict[int, tuple[int, ...]]:
        """unknown j -> the states y_i with d z_j / d y_i structurally nonzero."""
        return {j: blk.columns for blk in self.blocks for j in blk.cols if blk.columns}

    def __post_init__(self):
        object.__setattr__(self, "_unknowns", self.block_of_unknown())
        object.__setattr__(self, "_equations", self.block_of_equation())
        object.__setattr__(self, "_column_index",
                           [{c: k for k, c in enumerate(blk.columns)} for blk in self.blocks])


class StructurallySingular(ValueError):
    """A has no perfect matching: no choice of its nonzero values makes it invertible."""


def plan_block_solve(nz: int, ny: int, a_entries: Sequence[tuple[int, int]],
                     r_pattern: Sequence[Sequence[int]]) -> BlockSolve:
    """The block-triangular solve of the NZ x NZ pattern ``a_entries`` (row-major).

    ``r_pattern[i]`` are the states y_c with R[i, c] structurally nonzero.
    Raises :class:`StructurallySingular` if the pattern has no perfect matching.
    """
    a_entries = tuple(a_entries)
    index = {e: k for k, e in enumerate(a_entries)}
    rows_of = [[] for _ in range(nz)]
    for i, j in a_entries:
        rows_of[i].append(j)
    pattern = scipy.sparse.csr_array(
        ([1] * len(a_entries), ([i for i, _ in a_entries], [j for _, j in a_entries])),
        shape=(nz, nz)) if a_entries else scipy.sparse.csr_array((nz, nz))
    dm = dulmage_mendelsohn(pattern)
    if not dm.is_well_determined:
        raise StructurallySingular(
            f"A is structurally singular: equations {list(dm.over_rows)} over-determine, "
            f"unknowns {list(dm.under_cols)} are not fixed")
    btf = block_triangular(pattern, dm.matching) if nz else ()
    block_of_col: dict[int, tuple[int, int]] = {}
    blocks: list[SolveBlock] = []
    lu = piv = dz = 0
    for b, (brows, bcols) in enumerate(btf):
        # canonical order inside the block: unknowns ascending (rows follow the matching)
        order = sorted(range(len(bcols)), key=lambda k: bcols[k])
        rows = tuple(brows[k] for k in order)
        cols = tuple(bcols[k] for k in order)
        local_col = {j: k for k, j in enumerate(cols)}
        diagonal, off = [], []
        couplings = []
        columns: set[int] = set()
        for k, i in enumerate(rows):
            row_off = []
            for j in rows_of[i]:
                if j in local_col:
                    diagonal.append((index[(i, j)], k, local_col[j]))
                else:
                    row_off.append((index[(i, j)], j))
                    kb, kk = block_of_col[j]
                    couplings.append((index[(i, j)], k, kb, kk))
                    columns.update(blocks[kb].columns)
            off.append(tuple(row_off))
            columns.update(r_pattern[i])
        blk = SolveBlock(rows, cols, tuple(diagonal), tuple(off), lu, piv, dz,
                         tuple(sorted(columns)), tuple(couplings))
        for k, j in enumerate(cols):
            block_of_col[j] = (b, k)
        blocks.append(blk)
        if blk.size > 1:        # a block of one unknown is its entry of A: no factors
            lu += blk.size ** 2
        piv += blk.size         # also the position of the block's unknowns in block order
        dz += blk.size * blk.width
    return BlockSolve(nz, ny, a_entries, tuple(blocks), lu, dz,
                      max((blk.size for blk in blocks), default=0))


def _symbolic_plan(A) -> BlockSolve:
    nz = A.shape[0]
    entries = sorted((i, j) for (i, j), v in A.todok().items() if v != 0)
    return plan_block_solve(nz, 0, entries, [[] for _ in range(nz)])


def solve_by_blocks(A, b) -> list:
    """z with A z = b, symbolically, block by block in the order of the block-triangular
    form of A's pattern (a dense symbolic LU of a large sparse A is O(n^3) and its
    entries swell); sympy's LU inside blocks of more than one unknown."""
    import sympy as sp
    plan = _symbolic_plan(A)
    z: list = [None] * A.shape[0]
    for blk in plan.blocks:
        rhs = [b[i] - sp.Add(*[A[i, j] * z[j] for _, j in blk.off[k]])
               for k, i in enumerate(blk.rows)]
        if blk.size == 1:
            z[blk.cols[0]] = rhs[0] / A[blk.rows[0], blk.cols[0]]
            continue
        M = sp.Matrix(blk.size, blk.size, lambda r, c: A[blk.rows[r], blk.cols[c]])
        for j, v in zip(blk.cols, M.LUsolve(sp.Matrix(rhs))):
            z[j] = v
    return z


# the closed form of an unknown may be this many times the size of its equation
# (b_i and the entries of A in row i), plus a constant, before the numeric solve is kept
CLOSED_GROWTH = 2
CLOSED_SLACK = 16


def closed_forms(plan: BlockSolve, A, b, unknowns: Sequence, memo=None) -> dict[int, object]:
    """unknown j -> its closed form z_j(t, y), for the blocks of one unknown that
    need no numeric solve; the others are solved numerically.

    A block of one unknown j (row i) has the closed form
    z_j = (b_i - sum_l A_il z_l) / A_ij when its pivot A_ij is nonzero on the
    declared domains (the symbols' assumptions: positive parameters and
    coordinates, nonzero numbers) and every earlier unknown z_l it couples to has
    a closed form itself.  The earlier closed forms are substituted and every term
    is divided by the pivot separately, so that terms cancel as they do in a
    derivation by hand (for the piston, U' = -(m x'' + m g) x' - U_c' loses the
    work terms of x'' and U_c').  The pivot is then never tested at run time: it
    cannot vanish inside the domain, which the generated code checks first (or
    the caller promises, in an unchecked build).  A form that grows beyond
    CLOSED_GROWTH times its equation plus CLOSED_SLACK operations is not taken, so
    that closed forms never swell along a chain of dependencies.  ``memo`` (a
    cell_shapes.ShapeMemo) finds the form once per shape of (pivot, b_i, the
    couplings and the earlier forms): the cells of a chain share it.
    """
    import sympy as sp

    closed: dict[int, object] = {}
    for blk in plan.blocks:
        if blk.size != 1:
            continue
        i, j = blk.rows[0], blk.cols[0]
        pivot = A[i, j]
        if pivot.is_nonzero is not True:
            continue
        if any(l not in closed for _, l in blk.off[0]):
            continue
        row = sp.Tuple(pivot, b[i], *[x for _, l in blk.off[0] for x in (A[i, l], closed[l])])
        form = memo.apply("closed form", _closed_form, row) if memo is not None \
            else _closed_form(row)
        if form is not None:
            closed[j] = form
    return closed


def _closed_form(row):
    """(b_i - sum_l A_il z_l) / pivot, term by term, for row = (pivot, b_i, A_il, z_l, ...);
    None when it grows beyond the budget of :func:`closed_forms`."""
    import sympy as sp

    def terms(e):
        out = []
        for t in sp.Add.make_args(e):
            out.extend(sp.Add.make_args(sp.expand(t, deep=False, power_exp=False,
                                                  power_base=False, log=False)))
        return out

    pivot, bi, *rest = row.args
    couplings = list(zip(rest[::2], rest[1::2]))
    budget = sp.count_ops(bi) + sum(sp.count_ops(a) + 2 for a, _ in couplings)
    budget = CLOSED_GROWTH * budget + CLOSED_SLACK
    parts = terms(bi)
    for a, z in couplings:
        parts.extend(-t for t in terms(a * z))
    if len(parts) > budget:
        return None
    form = sp.Add(*[t / pivot for t in parts])
    return form if sp.count_ops(form) <= budget else None


def closed_forms_of(A, b, unknowns: Sequence, memo=None) -> dict[int, object]:
    """:func:`closed_forms` of A z = b on the block plan of A's pattern alone."""
    import sympy as sp
    return closed_forms(_symbolic_plan(sp.SparseMatrix(A)), A, b, unknowns, memo)
