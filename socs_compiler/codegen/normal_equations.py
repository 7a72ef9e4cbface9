"""The sparse Gauss-Newton tables of ``NAME_init`` (used by the emit stage).

``NAME_init`` finds a state y whose coordinates and velocities take given
values and which satisfies the invariants: F(y) = 0 for the rows of

    F = (q(y) - q*, q'(y, z(y)) - q'*, r(y, z(y)))        (the given rows only)

in the least-squares sense, by Levenberg-Marquardt steps
(G^T G + mu diag) d = -G^T F with G = dF/dy.  The rows through q' and r depend
on y also through the highest derivatives z, whose rows of dz/dy are rows of
the rhs Jacobian (``NAME_jac_sparse``), so

    G[k, i] = dF_k/dy_i + sum_j dF_k/dz_j * J[row of z_j, i].

Everything sparse is known at compile time, so the generated code carries it
as tables and needs no malloc:

* ``g_ptr``/``g_col``: the pattern of each candidate row k of G (rows of q,
  then of q', then the invariants, as in ``given`` and ``mask``), by column;
* ``t_ptr``/``t_d``/``t_j``: entry e of G is the sum over its terms t of
  ``D[t_d[t]] * (t_j[t] < 0 ? 1 : Jv[t_j[t]])``, D the nonzeros of
  dq/dy, dq'/dy, dq'/dz, dr/dy, dr/dz and Jv those of ``NAME_jac_sparse``;
* ``n_pos``/``n_first``/``n_ptr``: the normal matrix in *envelope* storage
  after a reverse Cuthill-McKee ordering of its pattern (the union over the
  candidate rows of their column pairs): column i of G is row ``n_pos[i]``,
  and row a of the lower triangle keeps columns ``n_first[a]`` .. a at
  ``n_ptr[a]`` onwards.  A Cholesky factor has no fill outside the envelope,
  so the factorisation runs in place; for a chain of N cells the envelope
  is a band of a few cells and a step costs O(N) instead of O(N^3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sparse
from scipy.sparse.csgraph import reverse_cuthill_mckee


@dataclass(frozen=True)
class NormalEquations:
    """The tables of NAME_init's sparse normal equations (see the module docstring)."""
    ny: int
    neq: int
    g_ptr: tuple[int, ...]
    g_col: tuple[int, ...]
    t_ptr: tuple[int, ...]
    t_d: tuple[int, ...]
    t_j: tuple[int, ...]
    n_pos: tuple[int, ...]
    n_first: tuple[int, ...]
    n_ptr: tuple[int, ...]
    complete: bool = True       # every dF/dz_j term reached y (z_j has a row of J)

    @property
    def ng(self) -> int:
        """Stored entries of G."""
        return len(self.g_col)

    @property
    def ne(self) -> int:
        """Length of the envelope of the normal matrix."""
        return self.n_ptr[-1]

    def value_sparsity(self) -> dict | None:
        """The pattern of d(q, q', invariants)/dy (CSR, rows as F's candidate rows) for the
        metadata, None if some dF/dz_j could not be followed to y."""
        if not self.complete:
            return None
        return {"shape": [self.neq, self.ny], "csr_indptr": list(self.g_ptr),
                "csr_indices": list(self.g_col), "rows": "coordinates, velocities, invariants"}

    def tables(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """(name, values) of each table, in their order in NAME_init_work's iwork."""
        return (("G_PTR", self.g_ptr), ("G_COL", self.g_col), ("T_PTR", self.t_ptr),
                ("T_D", self.t_d), ("T_J", self.t_j), ("N_POS", self.n_pos),
                ("N_FIRST", self.n_first), ("N_PTR", self.n_ptr))

    def context(self) -> dict:
        """The template's names: the offsets of the tables in iwork, their length, and
        their run-length code."""
        offsets, start, values = [], 0, []
        for name, table in self.tables():
            offsets.append((name, start))
            start += len(table)
            values.extend(table)
        return dict(init_tables=offsets, init_niwork=max(start, 1),
                    init_code=run_length_code(values), init_ng=self.ng, init_ne=self.ne)


def normal_equations(ny: int, nq: int, nz: int, ninv: int, d_index: Sequence[int],
                     zrow: Sequence[tuple[int, int]], jac_csc) -> NormalEquations:
    """The tables for F's candidate rows (q, q', invariants) of a model.

    ``d_index[s]`` is the flat index of D slot s in the dense layout
    dq/dy [NQ*NY], dq'/dy [NQ*NY], dq'/dz [NQ*NZ], dr/dy [NINV*NY], dr/dz [NINV*NZ];
    ``zrow`` pairs (row r of J, j) for the highest derivatives z_j = f_r;
    ``jac_csc`` is (indptr, indices, ...) of ``NAME_jac_sparse``."""
    indptr, indices = jac_csc[0], jac_csc[1]
    jac_row: dict[int, list[tuple[int, int]]] = {}       # row of J -> [(column, value index)]
    for c in range(ny):
        for e in range(indptr[c], indptr[c + 1]):
            jac_row.setdefault(indices[e], []).append((c, e))
    row_of_z = {j: r for r, j in zrow}
    neq = 2 * nq + ninv
    terms: list[dict[int, list[tuple[int, int]]]] = [{} for _ in range(neq)]
    parts = ((nq, ny, 0, False), (nq, ny, nq, False), (nq, nz, nq, True),
             (ninv, ny, 2 * nq, False), (ninv, nz, 2 * nq, True))
    complete = True
    bounds, start = [], 0
    for rows, width, first_row, through_z in parts:
        bounds.append((start, start + rows * width, width, first_row, through_z))
        start += rows * width
    for slot, flat in enumerate(d_index):
        for lo, hi, width, first_row, through_z in bounds:
            if lo <= flat < hi:
                k, col = first_row + (flat - lo) // width, (flat - lo) % width
                break
        else:
            raise ValueError(f"D index {flat} outside the layout")
        if not through_z:
            terms[k].setdefault(col, []).append((slot, -1))
        elif col in row_of_z:          # dF_k/dz_j times the row of dz_j/dy
            for c, e in jac_row.get(row_of_z[col], ()):
                terms[k].setdefault(c, []).append((slot, e))
        else:
            complete = False
    g_ptr, g_col, t_ptr, t_d, t_j = [0], [], [0], [], []
    for row in terms:
        for col in sorted(row):
            g_col.append(col)
            for s, e in row[col]:
                t_d.append(s)
                t_j.append(e)
            t_ptr.append(len(t_d))
        g_ptr.append(len(g_col))
    n_pos, n_first, n_ptr = _envelope(ny, g_ptr, g_col)
    return NormalEquations(ny, neq, tuple(g_ptr), tuple(g_col), tuple(t_ptr), tuple(t_d),
                           tuple(t_j), n_pos, n_first, n_ptr, complete)


def _envelope(ny: int, g_ptr, g_col):
    """(position of each column, first column of each row, row offsets) of the envelope of
    the pattern of G^T G + diag after a reverse Cuthill-McKee ordering."""
    rows, cols = list(range(ny)), list(range(ny))          # the diagonal (mu) always
    for k in range(len(g_ptr) - 1):
        cs = g_col[g_ptr[k]:g_ptr[k + 1]]
        for a in cs:
            rows.extend(a for _ in cs)
            cols.extend(cs)
    pattern = sparse.coo_matrix((np.ones(len(rows), dtype=np.int32), (rows, cols)),
                                shape=(ny, ny)).tocsr()
    order = reverse_cuthill_mckee(pattern, symmetric_mode=True) if ny else np.zeros(0, int)
    pos = [0] * ny
    for a, i in enumerate(order):
        pos[int(i)] = a
    first = list(range(ny))
    coo = pattern.tocoo()
    for i, j in zip(coo.row.tolist(), coo.col.tolist()):
        a, b = pos[i], pos[j]
        if b < first[a]:
            first[a] = b
    ptr = [0]
    for a in range(ny):
        ptr.append(ptr[-1] + a - first[a] + 1)
    return tuple(pos), tuple(first), tuple(ptr)


# The tables in the C are run-length coded: a chain repeats its cells, so each table is
# mostly blocks that repeat with constant steps (row k + 1 of a cell is row k shifted by
# the cell's width).  A segment is (w, c, base[w], then step[w] if c > 1): c blocks of
# w values, value j of block i being base[j] + i * step[j]; NAME_init_work expands them
# into iwork.  For a chain of N cells the code is a few hundred ints whatever N.
RUN_WIDTHS = 64          # the widest block looked for
_MIN_BLOCKS = 3          # a run has at least this many blocks


def run_length_code(values: Sequence[int]) -> list[int]:
    """The segments of ``values`` (see above); :func:`run_length_decode` inverts it."""
    a = np.asarray(values, dtype=np.int64)
    n = a.size
    # runs[w][k]: how many consecutive k' >= k have a[k'+2w] - a[k'+w] == a[k'+w] - a[k'],
    # so that blocks of width w from k repeat with a constant step for 2 + runs // w blocks
    runs = {}
    for w in range(1, min(RUN_WIDTHS, n // _MIN_BLOCKS) + 1):
        d = a[w:] - a[:-w]
        same = d[w:] == d[:-w]                      # length n - 2w
        m = same.size
        nxt = np.where(same, m, np.arange(m))       # index of the next False at or after k
        nxt = np.minimum.accumulate(nxt[::-1])[::-1]
        runs[w] = nxt - np.arange(m)
    code: list[int] = []
    literal: list[int] = []

    def flush():
        if literal:
            code.extend([len(literal), 1, *literal])
            literal.clear()
    pos = 0
    while pos < n:
        best_w, best_c = 0, 0
        for w, r in runs.items():
            if pos + _MIN_BLOCKS * w > n:
                break
            c = 2 + int(r[pos]) // w
            if c >= _MIN_BLOCKS and c * w > best_c * best_w:
                best_w, best_c = w, c
        if best_w:
            flush()
            w, c = best_w, best_c
            base = a[pos:pos + w]
            code.extend([w, c, *base.tolist(), *(a[pos + w:pos + 2 * w] - base).tolist()])
            pos += w * c
        else:
            literal.append(int(a[pos]))
            pos += 1
    flush()
    return code


def run_length_decode(code: Sequence[int]) -> list[int]:
    """The values of a run-length code (what the C does)."""
    out: list[int] = []
    s = 0
    while s < len(code):
        w, c = code[s], code[s + 1]
        base = code[s + 2:s + 2 + w]
        step = code[s + 2 + w:s + 2 + 2 * w] if c > 1 else [0] * w
        for i in range(c):
            out.extend(b + i * d for b, d in zip(base, step))
        s += 2 + (2 * w if c > 1 else w)
    return out
