"""Pure combinatorial part of Pryce's structural analysis (the Σ-method).

References
----------
* J. D. Pryce, "A simple structural analysis method for DAEs",
  BIT Numerical Mathematics 41(2), 2001, 364-394: signature matrix, highest-value
  transversal (HVT), smallest offsets by fixed-point iteration, system Jacobian, index.
* /work/shared/notes/structural-analysis.md: project notes with the worked examples
  (pendulum with and without multiplier, isolated wagon) that the tests reproduce.
* A. L. Dulmage, N. S. Mendelsohn, "Coverings of bipartite graphs",
  Canad. J. Math. 10, 1958 (coarse decomposition); J. E. Hopcroft, R. M. Karp,
  SIAM J. Comput. 2(4), 1973 (maximum matching); R. E. Tarjan, SIAM J. Comput. 1(2),
  1972 (strongly connected components), used as in the block triangular form of
  Duff and Reid.

Conventions
-----------
A *signature matrix* is a tuple of tuples of ``int | None``: rows are equations,
columns are unknowns, ``sigma[i][j]`` is the highest derivative order of unknown ``j``
in equation ``i`` and ``NO_ENTRY`` (``None``) stands for −∞ (unknown absent).

An *occurrence pattern* (rows = equations, columns = unknowns) may be given as a
sequence of sequences of bools, a 2-D numpy array, or a ``scipy.sparse`` matrix/array
(stored nonzeros are the occurrences).  Large problems should use ``scipy.sparse``:
everything after the conversion to row adjacency lists is O(nnz) (Hopcroft–Karp is
O(nnz·sqrt(n))), and nothing recurses, so 10^4 unknowns and more are fine.

Everything here is deterministic: rows, columns and adjacency lists are always
visited in increasing index order.  No symbolic algebra happens in this module;
whether the system Jacobian is actually nonsingular is decided elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from itertools import compress
from numbers import Integral
from operator import is_not
from typing import Any, TypeAlias

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

__all__ = [
    "NO_ENTRY",
    "Sigma",
    "SignatureRow",
    "PryceResult",
    "DulmageMendelsohn",
    "highest_value_transversal",
    "offsets",
    "pryce",
    "system_jacobian_pattern",
    "dulmage_mendelsohn",
    "block_triangular",
]

NO_ENTRY = None
"""Marker for σ_ij = −∞ (unknown j does not occur in equation i)."""

_is_entry = partial(is_not, NO_ENTRY)       # _is_entry(v): v is not None

Sigma: TypeAlias = tuple[Sequence[int | None], ...]     # rows: tuples or SignatureRow
BoolPattern: TypeAlias = tuple[tuple[bool, ...], ...]
Block: TypeAlias = tuple[tuple[int, ...], tuple[int, ...]]


# ----------------------------------------------------------------------------------
# Signature matrices
# ----------------------------------------------------------------------------------


class SignatureRow(Sequence):
    """A row of a signature matrix stored sparsely, {column: order}, read as the tuple
    of ``int | None`` it stands for (and equal to it).  A chain of N cells has rows of
    9N entries with a handful of orders each: dense rows would be O(N^2) memory."""

    __slots__ = ("_n", "_entries")

    def __init__(self, n: int, entries: dict[int, int]):
        for j, v in entries.items():
            if not (0 <= j < n):
                raise ValueError(f"column {j} is outside a row of {n} unknowns")
            if type(v) is not int or v < 0:
                raise TypeError(f"sigma entry {v!r}: expected a nonnegative int")
        self._n = n
        self._entries = dict(sorted(entries.items()))

    @property
    def entries(self) -> dict[int, int]:
        """{column: order} of the finite entries, columns increasing."""
        return dict(self._entries)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, j):
        if isinstance(j, slice):
            return tuple(self)[j]
        if j < 0:
            j += self._n
        if not 0 <= j < self._n:
            raise IndexError("signature row index out of range")
        return self._entries.get(j)

    def __iter__(self):
        get = self._entries.get
        return (get(j) for j in range(self._n))

    def __eq__(self, other):
        if isinstance(other, SignatureRow):
            return self._n == other._n and self._entries == other._entries
        if isinstance(other, tuple):
            return tuple(self) == other
        return NotImplemented

    def __hash__(self):
        return hash(tuple(self))             # equal rows and tuples hash alike

    def __repr__(self):
        return f"SignatureRow({self._n}, {self._entries!r})"


def _finite_columns(row: Sequence[Any]) -> list[int]:
    """Indices j with row[j] not None (C-speed loops: rows of large systems are long)."""
    if isinstance(row, SignatureRow):
        return list(row._entries)
    return list(compress(range(len(row)), map(_is_entry, row)))


def _normalize_sigma(sigma: Sequence[Sequence[int | None]], *, square: bool = True) -> Sigma:
    """Validate ``sigma`` and return it as a tuple of tuples of ``int | None``."""
    rows = tuple(row if isinstance(row, SignatureRow) else tuple(row) for row in sigma)
    n_cols = len(rows[0]) if rows else 0
    out: list[Sequence[int | None]] = []
    for i, row in enumerate(rows):
        if len(row) != n_cols:
            raise ValueError(f"signature matrix is ragged: row {i} has {len(row)} entries, row 0 has {n_cols}")
        if isinstance(row, SignatureRow):       # validated when it was made
            out.append(row)
            continue
        # the usual case, checked on the finite entries only: plain nonnegative ints
        if all(type(v) is int and v >= 0 for v in row if v is not None):
            out.append(row)
            continue
        norm_row: list[int | None] = []
        for j, v in enumerate(row):
            if v is NO_ENTRY:
                norm_row.append(None)
                continue
            # bool is an Integral but True/False as a derivative order is almost surely a bug.
            if isinstance(v, bool) or not isinstance(v, Integral):
                raise TypeError(f"sigma[{i}][{j}] = {v!r}: expected a nonnegative int or None (= -inf)")
            if v < 0:
                raise ValueError(f"sigma[{i}][{j}] = {v}: derivative orders are nonnegative")
            norm_row.append(int(v))
        out.append(tuple(norm_row))
    if square and len(out) != n_cols:
        raise ValueError(f"signature matrix must be square, got {len(out)} equations x {n_cols} unknowns")
    return tuple(out)


def highest_value_transversal(sigma: Sequence[Sequence[int | None]]) -> tuple[int, ...] | None:
    """Column assigned to each row in a highest-value transversal of a square ``sigma``.

    Returns ``None`` when every transversal contains a −∞ entry, i.e. the system is
    structurally singular.  Sparse: scipy's maximum-weight perfect bipartite matching
    (LAPJVsp, deterministic) on the finite entries only, O(nnz) memory, so systems
    of 10^4 unknowns and more are fine.  Which HVT is returned among ties does not
    matter for the offsets: the smallest offsets are the same for every HVT (Pryce 2001).
    """
    s = _normalize_sigma(sigma)
    n = len(s)
    if n == 0:
        return ()
    cols_of = [_finite_columns(row) for row in s]
    if not any(cols_of):
        return None
    # a maximum-weight perfect matching of the bipartite graph of the finite entries,
    # with weights sigma + 1 (a sparse matrix cannot hold an edge of weight 0): every
    # perfect matching has n edges, so the heaviest one is a highest-value transversal
    indptr = np.cumsum([0] + [len(c) for c in cols_of])
    indices = np.fromiter((j for c in cols_of for j in c), dtype=np.int64, count=int(indptr[-1]))
    weights = np.fromiter((s[i][j] + 1 for i, c in enumerate(cols_of) for j in c),
                          dtype=np.float64, count=int(indptr[-1]))
    graph = sp.csr_array((weights, indices, indptr), shape=(n, n))
    try:
        rows, cols = min_weight_full_bipartite_matching(graph, maximize=True)
    except ValueError:                       # no perfect matching: structurally singular
        return None
    transversal = [0] * n
    for i, j in zip(rows.tolist(), cols.tolist()):
        transversal[i] = j
    return tuple(transversal)


def _check_transversal(s: Sigma, transversal: Sequence[int]) -> tuple[int, ...]:
    n = len(s)
    t = tuple(int(j) for j in transversal)
    if len(t) != n or sorted(t) != list(range(n)):
        raise ValueError(f"transversal {t!r} is not a permutation of range({n})")
    for i, j in enumerate(t):
        if s[i][j] is None:
            raise ValueError(f"transversal uses the absent entry sigma[{i}][{j}] = -inf")
    return t


def offsets(
    sigma: Sequence[Sequence[int | None]], transversal: Sequence[int]
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Smallest nonnegative offsets ``(c, d)`` for a highest-value ``transversal``.

    Pryce's fixed-point iteration: start with c = 0 and repeat
    ``d_j = max_i (σ_ij + c_i)``, ``c_i = d_{T(i)} − σ_{i,T(i)}`` until c is stable.
    Raises ``ValueError`` if ``transversal`` is not an HVT (then c grows forever).
    """
    s = _normalize_sigma(sigma)
    t = _check_transversal(s, transversal)
    n = len(s)
    if n == 0:
        return (), ()
    # Column-wise list of finite entries, so one sweep is O(nnz) instead of O(n^2).
    col_entries: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    for i, row in enumerate(s):
        for j in _finite_columns(row):
            col_entries[j].append((i, row[j]))
    sigma_t = [s[i][t[i]] for i in range(n)]
    c = [0] * n
    # Eliminating d, the update is c_k <- max_i (c_i + σ_{i,T(k)} − σ_{k,T(k)}), a
    # Jacobi/Bellman-Ford longest-path sweep (the i = k term keeps c monotone).  T is an
    # HVT iff there is no positive cycle; then longest paths have <= n-1 edges, so c is
    # final after n-1 sweeps and sweep n sees no change.  One spare sweep for safety.
    max_sweeps = n + 1
    for _ in range(max_sweeps):
        d = [max(v + c[i] for i, v in col_entries[j]) for j in range(n)]
        new_c = [d[t[i]] - sigma_t[i] for i in range(n)]
        if new_c == c:
            return tuple(c), tuple(d)
        c = new_c
    raise ValueError(
        f"offset iteration did not converge within {max_sweeps} sweeps: "
        f"the transversal {t!r} is not a highest-value transversal of sigma"
    )


def system_jacobian_pattern(
    sigma: Sequence[Sequence[int | None]], c: Sequence[int], d: Sequence[int]
) -> BoolPattern:
    """Entries of Pryce's system Jacobian that can be nonzero: ``d_j − c_i == σ_ij``.

    J_ij = ∂f_i/∂(q_j^(σ_ij)) of the *undifferentiated* f_i there, 0 elsewhere (see the
    notes for the common slip).  Rectangular ``sigma`` is accepted.
    """
    s = _normalize_sigma(sigma, square=False)
    m = len(s)
    n = len(s[0]) if s else 0
    if len(c) != m or len(d) != n:
        raise ValueError(f"need len(c) == {m} and len(d) == {n}, got {len(c)} and {len(d)}")
    return tuple(
        tuple(v is not None and d[j] - c[i] == v for j, v in enumerate(row)) for i, row in enumerate(s)
    )


@dataclass(frozen=True)
class PryceResult:
    """Outcome of the Σ-method on a structurally nonsingular square system."""

    sigma: Sigma
    transversal: tuple[int, ...]  # transversal[i] = unknown assigned to equation i
    c: tuple[int, ...]  # differentiate equation i c[i] times
    d: tuple[int, ...]  # unknown j occurs up to order d[j]
    value: int  # sum of sigma over the HVT
    dof: int  # sum(d) - sum(c)
    index: int  # structural index: max c, +1 if some d_j == 0

    @property
    def jacobian_pattern(self) -> BoolPattern:
        return system_jacobian_pattern(self.sigma, self.c, self.d)


def pryce(sigma: Sequence[Sequence[int | None]]) -> PryceResult | None:
    """Run the combinatorial Σ-method; ``None`` if the system is structurally singular."""
    s = _normalize_sigma(sigma)
    t = highest_value_transversal(s)
    if t is None:
        return None
    c, d = offsets(s, t)
    value = sum(s[i][j] for i, j in enumerate(t))  # type: ignore[misc]  # finite on an HVT
    dof = sum(d) - sum(c)
    # Pryce 2001: index = max c_i, plus one if some unknown occurs only algebraically in
    # the solution scheme (d_j = 0).
    index = (max(c) if c else 0) + (1 if any(dj == 0 for dj in d) else 0)
    assert dof == value  # Σd − Σc equals the HVT value by construction
    return PryceResult(sigma=s, transversal=t, c=c, d=d, value=value, dof=dof, index=index)


# ----------------------------------------------------------------------------------
# Occurrence patterns: matching, Dulmage–Mendelsohn, block triangular form
# ----------------------------------------------------------------------------------


def _adjacency(pattern: Any) -> tuple[int, int, list[list[int]]]:
    """Return ``(m, n, adj)`` with ``adj[i]`` the sorted columns occurring in row ``i``."""
    if sp.issparse(pattern):
        if pattern.ndim != 2:
            raise ValueError("pattern must be 2-D")
        csr = sp.csr_array(pattern, copy=True)
        csr.sum_duplicates()  # also sorts indices
        csr.eliminate_zeros()
        m, n = csr.shape
        indptr = csr.indptr.tolist()
        indices = csr.indices.tolist()
        return m, n, [indices[indptr[i] : indptr[i + 1]] for i in range(m)]
    if isinstance(pattern, np.ndarray):
        if pattern.ndim != 2:
            raise ValueError(f"pattern must be 2-D, got shape {pattern.shape}")
        return _adjacency(sp.csr_array(pattern.astype(bool)))
    rows = list(pattern)
    m = len(rows)
    n = len(rows[0]) if m else 0
    adj: list[list[int]] = []
    for i, row in enumerate(rows):
        if len(row) != n:
            raise ValueError(f"pattern is ragged: row {i} has {len(row)} entries, row 0 has {n}")
        adj.append(list(compress(range(n), row)))
    return m, n, adj


def _transpose(m: int, n: int, adj: list[list[int]]) -> list[list[int]]:
    cols: list[list[int]] = [[] for _ in range(n)]
    for i in range(m):  # increasing i, so each column list comes out sorted
        for j in adj[i]:
            cols[j].append(i)
    return cols


def _maximum_matching(m: int, n: int, adj: list[list[int]]) -> tuple[list[int], list[int]]:
    """Hopcroft–Karp, iterative.  Returns ``(match_row, match_col)``, -1 = unmatched."""
    match_row = [-1] * m
    match_col = [-1] * n
    # Cheap greedy start: usually matches most rows, leaving few phases.
    for i in range(m):
        for j in adj[i]:
            if match_col[j] == -1:
                match_row[i] = j
                match_col[j] = i
                break
    inf = m + 1
    while True:
        # BFS layers from the free rows over alternating paths.
        dist = [inf] * m
        queue = [i for i in range(m) if match_row[i] == -1 and adj[i]]
        for i in queue:
            dist[i] = 0
        found = False
        head = 0
        while head < len(queue):
            i = queue[head]
            head += 1
            for j in adj[i]:
                k = match_col[j]
                if k == -1:
                    found = True
                elif dist[k] == inf:
                    dist[k] = dist[i] + 1
                    queue.append(k)
        if not found:
            return match_row, match_col
        # DFS along the layers (explicit stack: paths can be ~n long).
        ptr = [0] * m
        for root in range(m):
            if match_row[root] != -1 or dist[root] != 0:
                continue
            stack = [root]
            via: list[int] = [-1]  # via[s] = column used to reach stack[s]
            while stack:
                i = stack[-1]
                row_adj = adj[i]
                pushed = False
                while ptr[i] < len(row_adj):
                    j = row_adj[ptr[i]]
                    ptr[i] += 1
                    k = match_col[j]
                    if k == -1:
                        # Augment: flip the path root -> ... -> i -> j.
                        for s in range(len(stack) - 1, -1, -1):
                            r = stack[s]
                            match_row[r] = j
                            match_col[j] = r
                            dist[r] = inf  # rows on an augmented path are done for this phase
                            j = via[s]
                        stack = []
                        pushed = True
                        break
                    if dist[k] == dist[i] + 1:
                        stack.append(k)
                        via.append(j)
                        pushed = True
                        break
                if not pushed:
                    dist[i] = inf  # dead end: never try this row again in this phase
                    stack.pop()
                    via.pop()


@dataclass(frozen=True)
class DulmageMendelsohn:
    """Coarse Dulmage–Mendelsohn decomposition of an occurrence pattern.

    * under-determined part: columns reachable by alternating paths from unmatched
      columns, with the rows matched to them (more unknowns than equations there);
    * over-determined part: rows reachable by alternating paths from unmatched rows,
      with the columns matched to them (more equations than unknowns there);
    * the rest is square and perfectly matched (the well-determined part).

    The three parts do not depend on which maximum matching was found.
    """

    matching: tuple[tuple[int, int], ...]  # (row, col) pairs, sorted by row
    under_rows: tuple[int, ...]
    under_cols: tuple[int, ...]
    square_rows: tuple[int, ...]
    square_cols: tuple[int, ...]
    over_rows: tuple[int, ...]
    over_cols: tuple[int, ...]

    @property
    def free_cols(self) -> tuple[int, ...]:
        """Unknowns not fixed by the equations: the under-determined columns."""
        return self.under_cols

    @property
    def redundant_rows(self) -> tuple[int, ...]:
        """Equations that over-determine their unknowns: the over-determined rows."""
        return self.over_rows

    @property
    def is_well_determined(self) -> bool:
        """True iff the pattern is square and structurally nonsingular."""
        return not (self.under_rows or self.under_cols or self.over_rows or self.over_cols)

    @property
    def square_matching(self) -> tuple[tuple[int, int], ...]:
        """The matching restricted to the well-determined part (for ``block_triangular``)."""
        rows = set(self.square_rows)
        return tuple(p for p in self.matching if p[0] in rows)


def dulmage_mendelsohn(pattern: Any) -> DulmageMendelsohn:
    """Maximum matching and coarse DM decomposition of a rectangular occurrence pattern."""
    m, n, adj = _adjacency(pattern)
    match_row, match_col = _maximum_matching(m, n, adj)
    col_adj = _transpose(m, n, adj)

    # Under: from every unmatched column, column -> any row containing it -> the
    # column matched to that row.  Such rows are always matched (else the path would
    # augment the maximum matching).
    under_c = [False] * n
    under_r = [False] * m
    stack = [j for j in range(n) if match_col[j] == -1]
    for j in stack:
        under_c[j] = True
    while stack:
        j = stack.pop()
        for i in col_adj[j]:
            if not under_r[i]:
                under_r[i] = True
                jj = match_row[i]
                if not under_c[jj]:
                    under_c[jj] = True
                    stack.append(jj)

    # Over: the mirror image, from every unmatched row.
    over_r = [False] * m
    over_c = [False] * n
    stack = [i for i in range(m) if match_row[i] == -1]
    for i in stack:
        over_r[i] = True
    while stack:
        i = stack.pop()
        for j in adj[i]:
            if not over_c[j]:
                over_c[j] = True
                ii = match_col[j]
                if not over_r[ii]:
                    over_r[ii] = True
                    stack.append(ii)

    return DulmageMendelsohn(
        matching=tuple((i, match_row[i]) for i in range(m) if match_row[i] != -1),
        under_rows=tuple(i for i in range(m) if under_r[i]),
        under_cols=tuple(j for j in range(n) if under_c[j]),
        square_rows=tuple(i for i in range(m) if not under_r[i] and not over_r[i]),
        square_cols=tuple(j for j in range(n) if not under_c[j] and not over_c[j]),
        over_rows=tuple(i for i in range(m) if over_r[i]),
        over_cols=tuple(j for j in range(n) if over_c[j]),
    )


def block_triangular(pattern: Any, matching: Sequence[tuple[int, int]]) -> tuple[Block, ...]:
    """Blocks ``(rows, cols)`` of the matched part, each depending only on earlier blocks.

    Only the rows and columns appearing in ``matching`` are considered (entries outside
    that induced sub-pattern are ignored): pass a perfect matching of a square pattern,
    or ``dulmage_mendelsohn(pattern).square_matching``.  Equation ``r`` depends on
    the equation matched to each column occurring in row ``r``; the blocks are the
    strongly connected components of that graph (Tarjan, iterative), emitted so that
    every column occurring in a block's rows belongs to that block or an earlier one.
    Within a block, ``cols[k]`` is the column matched to ``rows[k]`` and rows are
    increasing.  O(nnz) after conversion of the pattern.
    """
    m, n, adj = _adjacency(pattern)
    node_of_col = [-1] * n
    rows_of_node: list[int] = []
    cols_of_node: list[int] = []
    seen_rows: set[int] = set()
    for r, c in sorted((int(r), int(c)) for r, c in matching):
        if not (0 <= r < m and 0 <= c < n):
            raise ValueError(f"matching pair ({r}, {c}) is outside the {m}x{n} pattern")
        if r in seen_rows or node_of_col[c] != -1:
            raise ValueError(f"matching pair ({r}, {c}) reuses a row or a column")
        seen_rows.add(r)
        node_of_col[c] = len(rows_of_node)
        rows_of_node.append(r)
        cols_of_node.append(c)
    for r, c in zip(rows_of_node, cols_of_node):
        # Membership test by bisection would also do; rows are short, so a scan is fine.
        if c not in adj[r]:
            raise ValueError(f"matching pair ({r}, {c}) is not an entry of the pattern")

    size = len(rows_of_node)
    succ = [
        [w for w in (node_of_col[c] for c in adj[rows_of_node[v]]) if w != -1 and w != v] for v in range(size)
    ]

    # Iterative Tarjan.  A component is emitted only after every component reachable
    # from it, and "reachable" = "depended on", so the emission order is the dependency
    # order we want.
    index = [-1] * size
    low = [0] * size
    ptr = [0] * size
    on_stack = [False] * size
    comp_stack: list[int] = []
    blocks: list[Block] = []
    counter = 0
    for start in range(size):
        if index[start] != -1:
            continue
        index[start] = low[start] = counter
        counter += 1
        comp_stack.append(start)
        on_stack[start] = True
        call = [start]
        while call:
            v = call[-1]
            nbrs = succ[v]
            if ptr[v] < len(nbrs):
                w = nbrs[ptr[v]]
                ptr[v] += 1
                if index[w] == -1:
                    index[w] = low[w] = counter
                    counter += 1
                    comp_stack.append(w)
                    on_stack[w] = True
                    call.append(w)
                elif on_stack[w] and index[w] < low[v]:
                    low[v] = index[w]
                continue
            call.pop()
            if call and low[v] < low[call[-1]]:
                low[call[-1]] = low[v]
            if low[v] == index[v]:
                members: list[int] = []
                while True:
                    w = comp_stack.pop()
                    on_stack[w] = False
                    members.append(w)
                    if w == v:
                        break
                members.sort()  # nodes are numbered by increasing row
                blocks.append(
                    (tuple(rows_of_node[w] for w in members), tuple(cols_of_node[w] for w in members))
                )
    return tuple(blocks)
