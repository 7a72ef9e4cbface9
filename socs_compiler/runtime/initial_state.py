"""Consistent initial values: a state from the values given by name and the spec's.

:func:`initial_state` takes the values given by name (coordinates ``x``,
velocities ``x'``), then the spec's ``initial:`` values for what is not given.
A spec value is dropped when it is implied by the given ones and the
invariants (e.g. the spec's ``T = 25`` when ``U`` is given, for ``U = alpha N0
R T``), so that giving a value never makes the set inconsistent by itself.  The
values must fix every dimension of the state (the rank of their derivatives
with respect to the state, with the invariants', is NY), else
:class:`InitError` says which names could be added; the generated
``NAME_init`` then finds the state, and an :class:`InitError` says when none
matches (inconsistent values, or values outside the declared domains).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .elision import listed as _listed
from .errors import InitError


# --------------------------------------------------------------------------
# initial values
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class InitialValues:
    """How the initial state was found."""

    y0: np.ndarray
    given: dict               # name -> value given by the caller
    from_spec: dict           # name -> value taken from the spec's initial: section
    implied: tuple            # spec names dropped because the others imply them


def _fmt(v: float) -> str:
    return f"{v:.10g}"


def _values_text(d: Mapping[str, float], full: bool = True) -> str:
    return _listed([f"{k}={_fmt(v)}" for k, v in d.items()], full)


_FD_CHUNK = 256                 # columns of one batch of finite differences


class _ValueJacobian:
    """d(q, qd, invariants)/dy, its nonzeros only (columns scaled, see below); ``row(i)`` a
    dense row.  A value that does not read y_j gives a difference of exactly zero."""

    def __init__(self, matrix):
        self.matrix = matrix.tocsr()

    def row(self, i) -> np.ndarray:
        m = self.matrix                     # by hand: scipy's getrow costs ~50 us a row
        out = np.zeros(m.shape[1])
        a, b = m.indptr[i], m.indptr[i + 1]
        out[m.indices[a:b]] = m.data[a:b]
        return out

    def rows(self, start) -> list[np.ndarray]:
        return [self.row(i) for i in range(start, self.matrix.shape[0])]


def _column_groups(indptr, indices, shape) -> np.ndarray:
    """A group (colour) per column such that no row has two columns of one group:
    greedy, columns in order, over the pattern's column-intersection graph."""
    from scipy import sparse
    nrows, ncols = shape
    P = sparse.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(nrows, ncols))
    C = (P.T @ P).tocsr()
    group = np.full(ncols, -1)
    for j in range(ncols):
        taken = set(group[C.indices[C.indptr[j]:C.indptr[j + 1]]].tolist())
        g = 0
        while g in taken:
            g += 1
        group[j] = g
    return group


def _value_jacobian(model, t, y, p, *, grouped: bool = True) -> _ValueJacobian | None:
    """d(q, qd, invariants)/dy by central differences (one-sided at a domain edge).

    The shifted states are evaluated as batches (one call per function and chunk
    of columns, looped in C on the C backend).  With the structural pattern of
    these derivatives in the metadata (``value_jacobian_sparsity``), columns that
    share no row are shifted together (Curtis-Powell-Reid): a chain of N cells
    needs a few dozen shifted states instead of 2 NY.  Each chunk keeps its
    nonzeros only (a dense D is 2 NQ x NY: 0.5 GB for a chain of 1000 cells).
    """
    from scipy import sparse

    def values(yy):
        (q, qd), s1 = model.coordinates(t, yy, p, with_status=True)
        if not model.ninv:                  # no invariant: its status is the domain check, as q's
            return np.concatenate([q, qd]), np.asarray(s1) == 0
        r, s2 = model.invariants(t, yy, p, with_status=True)
        return np.concatenate([q, qd, r]), (np.asarray(s1) == 0) & (np.asarray(s2) == 0)

    v0, ok0 = values(y)
    if not ok0:
        return None
    ny = model.ny
    h = 1e-6 * np.maximum(1.0, np.abs(y))
    # columns relative to the size of the state, so that the rank is scale-free
    scale = np.maximum(1.0, np.abs(y))
    pattern = (model.meta.get("value_jacobian_sparsity") or None) if grouped else None
    if pattern is not None and pattern["shape"] != [v0.size, ny]:
        pattern = None
    if pattern is not None:
        indptr = np.asarray(pattern["csr_indptr"])
        indices = np.asarray(pattern["csr_indices"], dtype=int)
        group = _column_groups(indptr, indices, (v0.size, ny))
        ngroups = int(group.max()) + 1 if ny else 0
        entry_rows = np.repeat(np.arange(v0.size), np.diff(indptr))
    else:
        group, ngroups = np.arange(ny), ny
    rows, cols_, vals = [], [], []
    for start in range(0, ngroups, _FD_CHUNK):
        gs = np.arange(start, min(ngroups, start + _FD_CHUNK))
        shift = np.zeros((ny, gs.size))
        members = np.flatnonzero((group >= gs[0]) & (group <= gs[-1]))
        shift[members, group[members] - gs[0]] = h[members]
        vp, okp = values(y[:, None] + shift)
        vm, okm = values(y[:, None] - shift)
        if not np.all(okp | okm):
            return None
        if pattern is not None:            # entry (i, j) of the pattern from column group[j]
            sel = (group[indices] >= gs[0]) & (group[indices] <= gs[-1])
            r, c = entry_rows[sel], indices[sel]
            k = group[c] - gs[0]
        else:
            r, k = np.nonzero(vp != vm)    # a value that does not read y_j: exactly equal
            c = gs[k]
        hc = h[c]
        both, plus = okp[k] & okm[k], okp[k]
        d = np.where(both, (vp[r, k] - vm[r, k]) / (2 * hc),
                     np.where(plus, (vp[r, k] - v0[r]) / hc, (v0[r] - vm[r, k]) / hc))
        rows.append(r)
        cols_.append(c)
        vals.append(d * scale[c])
    if rows:
        rows, cols_, vals = np.concatenate(rows), np.concatenate(cols_), np.concatenate(vals)
    matrix = sparse.coo_matrix((vals, (rows, cols_)), shape=(v0.size, ny))
    return _ValueJacobian(matrix)


def _rank(rows: Sequence[np.ndarray]) -> int:
    rows = [r / n for r in rows if (n := np.linalg.norm(r)) > 1e-300]
    if not rows:
        return 0
    s = np.linalg.svd(np.array(rows), compute_uv=False)
    return int(np.sum(s > 1e-7 * max(1.0, s[0])))


class _RowSpace:
    """The rows taken so far and their rank (:func:`_rank`), grown one row at a time.

    ``adds(row)`` says whether a row raises the rank.  An orthonormal basis of
    the span answers in O(NY * rank): a normalised row whose remainder off the
    span is clearly large (> 1e-4 sqrt(rows), far above _rank's threshold
    1e-7 * max(1, s_max) <= 1e-7 sqrt(rows)) or clearly zero (< 1e-10) is decided
    so; only a remainder in between falls back to _rank's SVD of every row.
    Without this, the rank test of each spec value was an SVD of all the rows
    (about NY SVDs of NY x NY matrices at NY = 400: seconds).  The decisions are
    that test's, but after a borderline row has been taken: the SVD's threshold,
    relative to the largest singular value, could later drop that row's singular
    value, and then turn down an independent row; the basis keeps it.
    """

    def __init__(self, rows: Sequence[np.ndarray], width: int):
        self.rows = list(rows)
        self.rank = _rank(self.rows)
        self._basis = np.zeros((width, width))
        if self.rows and self.rank:
            unit = [r / n for r in self.rows if (n := np.linalg.norm(r)) > 1e-300]
            self._basis[:self.rank] = np.linalg.svd(np.array(unit),
                                                    full_matrices=False)[2][:self.rank]

    def _test(self, row):
        """(raises the rank, the normalised remainder off the span, its norm)."""
        n = np.linalg.norm(row)
        if n <= 1e-300 or self.rank >= self._basis.shape[0]:
            return False, None, 0.0
        basis = self._basis[:self.rank]
        u = row / n
        u = u - basis.T @ (basis @ u)
        rho = float(np.linalg.norm(u))
        if rho < 0.5:                       # cancellation: orthogonalise again ("twice is
            u = u - basis.T @ (basis @ u)   # enough", Kahan-Parlett)
            rho = float(np.linalg.norm(u))
        if rho < 1e-10:
            return False, u, rho
        if rho > 1e-4 * math.sqrt(len(self.rows) + 1):
            return True, u, rho
        return _rank(self.rows + [row]) > self.rank, u, rho

    def adds(self, row) -> bool:
        return self._test(row)[0]

    def add(self, row) -> bool:
        """Take the row if it raises the rank; whether it did."""
        raises, u, rho = self._test(row)
        if raises:
            self.rows.append(row)
            self._basis[self.rank] = u / rho
            self.rank += 1
        return raises


class _SparseRowSpace:
    """:class:`_RowSpace` split by the columns the rows touch: rows with disjoint
    supports are independent of each other, so the rank is the sum of the ranks of
    the groups of rows connected through shared columns, and a row raises it iff it
    raises the rank of its group.  Each group keeps a :class:`_RowSpace` over its own
    columns only: a chain of N cells whose given values each read one cell costs O(N)
    instead of the dense basis's O(NY^3) time and O(NY^2) memory.

    ``candidates``: rows that may be added later; their columns join the groups up front,
    so that adding them never merges groups (a row joining groups rebuilds one space
    from the groups' rows).
    """

    def __init__(self, rows: Sequence[np.ndarray], width: int,
                 candidates: Sequence[np.ndarray] = ()):
        self.width = width
        parent = list(range(width))

        def find(c):
            while parent[c] != c:
                parent[c] = parent[parent[c]]
                c = parent[c]
            return c
        for r in list(rows) + list(candidates):
            cols = np.flatnonzero(r)
            for c in cols[1:]:
                a, b = find(int(cols[0])), find(int(c))
                if a != b:
                    parent[max(a, b)] = min(a, b)
        groups: dict[int, list[int]] = {}
        for c in range(width):
            groups.setdefault(find(c), []).append(c)
        self._group_of = [0] * width          # column -> key of its group
        self._cols: dict[int, np.ndarray] = {}
        self._rows: dict[int, list[np.ndarray]] = {}
        for key, cols in groups.items():
            for c in cols:
                self._group_of[c] = key
            self._cols[key] = np.array(cols)
            self._rows[key] = []
        for r in rows:
            cols = np.flatnonzero(r)
            if cols.size:
                self._rows[self._merged(cols)].append(r)
        self._spaces = {key: _RowSpace([r[self._cols[key]] for r in rs], len(self._cols[key]))
                        for key, rs in self._rows.items() if rs}

    @property
    def rank(self) -> int:
        return sum(s.rank for s in self._spaces.values())

    def _merged(self, cols) -> int:
        """The key of the one group holding ``cols``, merging groups if they span several."""
        keys = sorted({self._group_of[int(c)] for c in cols})
        key = keys[0]
        if len(keys) > 1:
            allc = np.concatenate([self._cols[k] for k in keys])
            allc.sort()
            rows = []
            for k in keys:
                rows += self._rows.pop(k)
                self._spaces.pop(k, None)
                if k != key:
                    del self._cols[k]
            for c in allc:
                self._group_of[int(c)] = key
            self._cols[key] = allc
            self._rows[key] = rows
            if rows:
                self._spaces[key] = _RowSpace([r[allc] for r in rows], allc.size)
        return key

    def _space(self, key) -> _RowSpace:
        if key not in self._spaces:
            self._spaces[key] = _RowSpace([], len(self._cols[key]))
        return self._spaces[key]

    def adds(self, row) -> bool:
        cols = np.flatnonzero(row)
        if not cols.size:
            return False
        keys = {self._group_of[int(c)] for c in cols}
        if len(keys) > 1:                   # test on the union, without merging the groups
            allc = np.sort(np.concatenate([self._cols[k] for k in keys]))
            rows = [r for k in keys for r in self._rows[k]]
            return _RowSpace([r[allc] for r in rows], allc.size).adds(row[allc])
        key = keys.pop()
        return self._space(key).adds(row[self._cols[key]])

    def add(self, row) -> bool:
        """Take the row if it raises the rank; whether it did."""
        cols = np.flatnonzero(row)
        if not cols.size:
            return False
        key = self._merged(cols)
        if self._space(key).add(row[self._cols[key]]):
            self._rows[key].append(row)
            return True
        return False


def _domain_violations(model, p, values: Mapping[str, float]) -> list[str]:
    """Given coordinate values outside their declared domain (bounds that are numbers or
    parameters only)."""
    out = []
    ops = {">": np.greater, ">=": np.greater_equal, "<": np.less, "<=": np.less_equal}
    for c in model.meta["coordinates"]:
        dom, name = c.get("domain"), c["name"]
        if not dom or name not in values or dom["relation"] not in ops:
            continue
        bound = dom["bound"]
        if bound in model.parameter_names:
            b = p[model.parameter_names.index(bound)]
        else:
            try:
                b = float(bound)
            except ValueError:
                b = dom["bound_default"]
        if not ops[dom["relation"]](values[name], b):
            out.append(f"{name} = {_fmt(values[name])} is outside its domain "
                       f"{name} {dom['relation']} {bound}")
    return out


def initial_state(model, init: Mapping[str, float] | None = None, p=None, t0: float = 0.0
                  ) -> InitialValues:
    """A consistent initial state from values given by name and the spec's initial values."""
    from .errors import UnknownNameError, unknown_name_message
    p = model.parameter_defaults if p is None else np.asarray(p, dtype=float)
    names = model.coordinate_names + model.velocity_names
    given: dict[str, float] = {}
    for key, value in (init or {}).items():
        if key not in names:
            raise UnknownNameError(unknown_name_message(key, "coordinate or velocity", model))
        try:
            given[key] = float(value)
        except (TypeError, ValueError):
            raise InitError(f"initial value of {key} is not a number: {value!r}") from None
        if not math.isfinite(given[key]):
            raise InitError(f"initial value of {key} is not finite: {value!r}")
    # the spec's values in the order of the coordinates, then the velocities: when a given
    # value makes some of them redundant, the later ones are dropped
    spec_values = {k: float(model.initial_values[k]) for k in names
                   if k in model.initial_values and k not in given}

    guesses = [model.initial_state.copy()] if model.initial_state is not None else []
    guesses += [np.ones(model.ny), np.zeros(model.ny)]
    for k, v in given.items():                     # states given directly: start there
        if k in model.state_names:
            for g in guesses:
                g[model.state_names.index(k)] = v
    D = None
    for guess in guesses:                          # the first inside the domain
        D = _value_jacobian(model, t0, guess, p)
        if D is not None:
            break
    else:
        guess = guesses[0]
    ninv_rows = [] if D is None else D.rows(2 * model.nq)

    index = {k: i for i, k in enumerate(names)}

    def row(name):
        return D.row(index[name])

    implied: list[str] = []
    if D is not None:
        space = _SparseRowSpace(ninv_rows + [row(k) for k in given], model.ny,
                                [row(k) for k in spec_values])
        kept = {}
        for k, v in spec_values.items():
            if space.add(row(k)):
                kept[k] = v
            else:
                implied.append(k)
        spec_values = kept
        if space.rank < model.ny:
            _not_determined(model, given, spec_values, space, row, names)

    used = {**given, **spec_values}
    if not used and model.ninv == 0:
        _not_determined(model, given, spec_values, None, None, names)
    y, status = model.init(used, t0, p, guess, with_status=True)
    if status:
        problems = _domain_violations(model, p, used)
        what = _describe(given, spec_values)
        invs = (f" and the invariants ({', '.join(model.invariant_names)})"
                if model.ninv else "")
        if problems:
            raise InitError(f"{model.name}: no initial state: " + "; ".join(problems)
                            + f" (initial values {what})")
        raise InitError(f"{model.name}: no state matches the initial values {what}{invs}: "
                        "they are inconsistent with each other or with the constraints, or "
                        "outside the model's domain (status "
                        f"{model.status_names.get(status, status)})")
    if D is None:                                   # no rank test at the guess: do it here
        D = _value_jacobian(model, t0, y, p)
        if D is not None:
            space = _SparseRowSpace(D.rows(2 * model.nq) + [D.row(names.index(k)) for k in used],
                                    model.ny)
            if space.rank < model.ny:
                _not_determined(model, given, spec_values, space,
                                lambda k: D.row(names.index(k)), names)
    return InitialValues(y, given, spec_values, tuple(implied))


def _describe(given, spec_values, full: bool = True) -> str:
    parts = []
    if given:
        parts.append(f"{_values_text(given, full)} (given)")
    if spec_values:
        parts.append(f"{_values_text(spec_values, full)} (from the spec)")
    return " and ".join(parts) if parts else "(none)"


def _not_determined(model, given, spec_values, space, row, names):
    hints = []
    rank = space.rank if space is not None else 0
    if row is not None:
        for k in names:
            if k in given or k in spec_values:
                continue
            if space.adds(row(k)):
                hints.append(k)
    msg = (f"{model.name}: the initial values {_describe(given, spec_values)} do not determine "
           f"a state: they fix {rank} of the {model.ny} dimensions of the state "
           f"({', '.join(model.state_names)})")
    if model.ninv:
        msg += f" with the invariants ({', '.join(model.invariant_names)})"
    if hints:
        more = f", ... ({len(hints)} in all)" if len(hints) > 10 else ""
        msg += f"; give also {model.ny - rank} of: {', '.join(hints[:10])}{more}"
    raise InitError(msg)
