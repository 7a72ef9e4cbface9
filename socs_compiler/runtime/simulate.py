"""Simulation of a compiled model: consistent initial values, a stiff integrator, a summary.

:func:`simulate` (also ``CompiledModel.simulate`` and ``socs simulate``):

1. **parameters**: the spec's defaults, with ``params`` (name -> value) set;
2. **initial values** (:func:`initial_state`): the values given by name
   (coordinates ``x``, velocities ``x'``), then the spec's ``initial:`` values
   for what is not given.  A spec value is dropped when it is implied by the
   given ones and the invariants (e.g. the spec's ``T = 25`` when ``U`` is
   given, for ``U = alpha N0 R T``), so that giving a value never makes the set
   inconsistent by itself.  The values must fix every dimension of the state
   (the rank of their derivatives with respect to the state, with the
   invariants', is NY), else :class:`InitError` says which names could be
   added; the generated ``NAME_init`` then finds the state, and an
   :class:`InitError` says when none matches (inconsistent values, or values
   outside the declared domains);
3. **integration**: ``scipy.integrate.solve_ivp`` with Radau or BDF, or
   ODEPACK's LSODA through ``scipy.integrate.odeint`` (LSODA interpolates the
   output points itself: no Python work per step), with the generated Jacobian
   (:func:`jacobian_layout`: dense, sparse, or banded for LSODA); the callbacks
   call the C extension directly on the C backend.  A state outside the
   model's domain makes the trial step fail (NaN derivatives) so that Radau's
   and BDF's step is retried smaller (LSODA does not reject NaN: its result
   ends before the first NaN point), and an integration that cannot go on
   raises :class:`SimulationError` naming the time and the generated status;
4. **result** (:class:`SimulationResult`): named arrays at ``points`` equally
   spaced times: ``t``, every coordinate, every velocity (``x'``), every
   output, and the invariants' residuals; :meth:`SimulationResult.summary`.

Summary conventions (also in docs/simulate.md):

* energy: the output ``energy`` if the spec has one, else the Lagrangian's
  energy ``lagrangian_energy``; the energy supplied from outside per unit
  time is the output named one of :data:`SUPPLY_OUTPUTS` if there is one, and
  is integrated along with the state (a quadrature), so that the
  energy-balance error is max |E(t) - E(t0) - int_t0^t supply|;
* Second Law: the output named one of :data:`ENTROPY_PRODUCTION_OUTPUTS`, if
  any: its minimum and the time intervals where it is negative beyond the
  integration tolerance.
"""

from __future__ import annotations

import csv
import io
import math
import re
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from .elision import LIST_HEAD, LIST_MAX, LIST_TAIL, listed as _listed

METHODS = ("Radau", "BDF", "LSODA")
SUPPLY_OUTPUTS = ("power_in", "energy_supply", "heat_rate", "heat_in", "heat_from_bath")
ENTROPY_PRODUCTION_OUTPUTS = ("sigma", "entropy_production", "second_law_margin")
DEFAULT_RTOL = 1e-8
DEFAULT_ATOL = 1e-10
DEFAULT_POINTS = 501


class SimulationError(Exception):
    """A simulation that cannot be run or finished; the message says why."""

    def __init__(self, message: str, result: "SimulationResult | None" = None):
        super().__init__(message)
        self.result = result


class InitError(SimulationError):
    """Initial values that do not determine a state, or that no state matches."""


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


# a summary of a long chain lists its first and last cells only (--csv has every value)
SUMMARY_ROWS = 40               # rows of the final-state table listed in full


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
    from .api import UnknownNameError, unknown_name_message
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


# --------------------------------------------------------------------------
# result and summary
# --------------------------------------------------------------------------
@dataclass
class Summary:
    t_final: float
    final: dict                       # coordinate and velocity name -> value at t_final
    final_outputs: dict
    invariant_drift: dict             # invariant label -> max |residual|
    energy_output: str | None
    supply_output: str | None
    energy_error: float | None        # max |E - E0 - int supply|
    energy_scale: float | None        # max |E|
    second_law: dict | None           # output, min, t_min, tol, intervals

    @property
    def max_invariant_drift(self) -> tuple[str, float] | None:
        if not self.invariant_drift:
            return None
        k = max(self.invariant_drift, key=self.invariant_drift.get)
        return k, self.invariant_drift[k]


@dataclass
class SimulationResult:
    """Named arrays of one simulation: ``result["x"]``, ``result["x'"]``, ``result["energy"]``."""

    model: object
    t: np.ndarray
    y: np.ndarray                     # (NY, n) states
    q: np.ndarray                     # (NQ, n) coordinates
    qd: np.ndarray                    # (NQ, n) velocities
    out: np.ndarray                   # (NOUT, n) outputs
    inv: np.ndarray                   # (NINV, n) invariant residuals
    supply_integral: np.ndarray | None
    params: dict
    initial: InitialValues
    method: str
    rtol: float
    atol: float
    stats: dict = field(default_factory=dict)

    @property
    def columns(self) -> list[str]:
        """The CSV header: t, coordinates, velocities, outputs."""
        m = self.model
        return ["t", *m.coordinate_names, *m.velocity_names, *m.output_names]

    @property
    def names(self) -> list[str]:
        return self.columns

    def __getitem__(self, name: str) -> np.ndarray:
        m = self.model
        if name == "t":
            return self.t
        for names, arr in ((m.coordinate_names, self.q), (m.velocity_names, self.qd),
                           (m.output_names, self.out)):
            if name in names:
                return arr[names.index(name)]
        from .api import UnknownNameError
        from ..diagnostics import did_you_mean
        raise UnknownNameError(f"no column '{name}' in the result of {m.name}"
                               f"{did_you_mean(name, self.columns)}")

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: self[k] for k in self.columns}

    def invariant(self, label: str) -> np.ndarray:
        return self.inv[self.model.invariant_names.index(label)]

    def state(self, k: int = -1) -> dict[str, float]:
        """Every coordinate and velocity at output point k."""
        m = self.model
        d = {n: float(self.q[i, k]) for i, n in enumerate(m.coordinate_names)}
        d.update({n: float(self.qd[i, k]) for i, n in enumerate(m.velocity_names)})
        return d

    # -- CSV ------------------------------------------------------------
    def to_csv(self, path_or_file=None) -> str | None:
        """Write (or return, without an argument) the CSV: header, one row per output point."""
        cols = self.columns
        data = np.vstack([self.t, self.q, self.qd, self.out]) if self.t.size else \
            np.zeros((len(cols), 0))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        for k in range(data.shape[1]):
            w.writerow([repr(float(v)) for v in data[:, k]])
        text = buf.getvalue()
        if path_or_file is None:
            return text
        if hasattr(path_or_file, "write"):
            path_or_file.write(text)
        else:
            with open(path_or_file, "w", encoding="utf-8", newline="") as fh:
                fh.write(text)
        return None

    # -- summary --------------------------------------------------------
    def summary(self) -> Summary:
        m = self.model
        drift = {lab: float(np.max(np.abs(self.inv[i]))) if self.t.size else 0.0
                 for i, lab in enumerate(m.invariant_names)}
        e_name = "energy" if "energy" in m.output_names else (
            "lagrangian_energy" if "lagrangian_energy" in m.output_names else None)
        supply = _supply_output(m)
        e_err = e_scale = None
        if e_name is not None and self.t.size:
            E = self[e_name]
            W = self.supply_integral if self.supply_integral is not None else 0.0
            e_err = float(np.max(np.abs(E - E[0] - W)))
            e_scale = float(np.max(np.abs(E)))
        second = None
        s_name = next((n for n in ENTROPY_PRODUCTION_OUTPUTS if n in m.output_names), None)
        if s_name is not None and self.t.size:
            sigma = self[s_name]
            tol = self.rtol * float(np.max(np.abs(sigma))) + self.atol
            k = int(np.argmin(sigma))
            second = {"output": s_name, "min": float(sigma[k]), "t_min": float(self.t[k]),
                      "tol": tol, "intervals": _negative_intervals(self.t, sigma, tol)}
        outs = {n: float(self.out[i, -1]) for i, n in enumerate(m.output_names)} \
            if self.t.size else {}
        return Summary(float(self.t[-1]) if self.t.size else float("nan"),
                       self.state() if self.t.size else {}, outs, drift, e_name,
                       supply if e_name else None, e_err, e_scale, second)

    def summary_text(self, full: bool = False) -> str:
        """What ``socs simulate`` prints.  A large model's lists and final-state table
        show its first and last entries only, unless ``full`` (``--full-summary``):
        ``to_csv`` and ``state()`` have every value."""
        m, s = self.model, self.summary()
        st = self.stats
        lines = [f"{m.name}: t = {_fmt(self.t[0])} .. {_fmt(s.t_final)}, {m.backend} backend, "
                 f"{self.method} (rtol {self.rtol:g}, atol {self.atol:g}): "
                 f"{st.get('nfev', 0)} rhs and {st.get('njev', 0)} Jacobian evaluations, "
                 f"{st.get('seconds', 0.0):.3g} s"]
        if self.params:
            lines.append(f"parameters set: {_values_text(self.params, full)}")
        ini = self.initial
        lines.append(f"initial values: {_describe(ini.given, ini.from_spec, full)}"
                     + (f"; implied, not used: {_listed(list(ini.implied), full)}"
                        if ini.implied else ""))
        lines.append("initial state: " + _listed(
            [f"{n} = {_fmt(v)}" for n, v in zip(m.state_names, ini.y0)], full))
        lines.append(f"final state at t = {_fmt(s.t_final)}:")
        names = m.coordinate_names
        rows = range(len(names))
        if not full and len(names) > SUMMARY_ROWS:
            rows = [*range(20), None, *range(len(names) - 10, len(names))]
        width = max(len(names[i]) for i in rows if i is not None)
        for i in rows:
            if i is None:
                lines.append(f"  ... ({len(names) - 30} coordinates more: --csv FILE or "
                             "--full-summary lists every one)")
                continue
            lines.append(f"  {names[i]:<{width}} = {self.q[i, -1]:<+18.10g} "
                         f"{m.velocity_names[i]:<{width + 1}} = {self.qd[i, -1]:+.10g}")
        if s.final_outputs:
            lines.append("outputs at t = " + _fmt(s.t_final) + ": " + _listed(
                [f"{n} = {_fmt(v)}" for n, v in s.final_outputs.items()], full))
        worst = s.max_invariant_drift
        if worst is None:
            lines.append("invariant drift: no invariants")
        else:
            lines.append(f"invariant drift: largest max|{worst[0]}| = {worst[1]:.3e} ("
                         + _listed([f"{k}: {v:.3e}" for k, v in s.invariant_drift.items()], full)
                         + ")")
        if s.energy_output is None:
            lines.append("energy balance: no energy output")
        elif s.supply_output is not None:
            lines.append(f"energy balance: max|E(t) - E(0) - int {s.supply_output} dt| = "
                         f"{s.energy_error:.3e} (E = {s.energy_output}, max|E| = "
                         f"{s.energy_scale:.4g})")
        else:
            lines.append(f"energy balance: max|E(t) - E(0)| = {s.energy_error:.3e} "
                         f"(E = {s.energy_output}, max|E| = {s.energy_scale:.4g}; no supply "
                         f"output ({'/'.join(SUPPLY_OUTPUTS)}): nonzero if energy enters "
                         "or leaves)")
        if s.second_law is None:
            lines.append("second law: no entropy-production output "
                         f"({'/'.join(ENTROPY_PRODUCTION_OUTPUTS)})")
        else:
            sl = s.second_law
            head = (f"second law: min {sl['output']} = {sl['min']:.4g} at t = "
                    f"{_fmt(sl['t_min'])}; ")
            if sl["intervals"]:
                lines.append(head + f"NEGATIVE (< -{sl['tol']:.1e}) on " + _listed(
                    [f"[{_fmt(a)}, {_fmt(b)}]" for a, b in sl["intervals"]], full))
            else:
                lines.append(head + f"never negative (beyond -{sl['tol']:.1e})")
        return "\n".join(lines)


def _supply_output(m) -> str | None:
    return next((n for n in SUPPLY_OUTPUTS if n in m.output_names), None)


def _negative_intervals(t, v, tol) -> list[tuple[float, float]]:
    neg = v < -tol
    out = []
    k = 0
    n = len(t)
    while k < n:
        if not neg[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and neg[j + 1]:
            j += 1

        def cross(a, b):            # where v crosses -tol between points a and b
            va, vb = v[a] + tol, v[b] + tol
            return float(t[a] + (t[b] - t[a]) * va / (va - vb)) if va != vb else float(t[a])
        start = cross(k - 1, k) if k > 0 else float(t[k])
        end = cross(j, j + 1) if j + 1 < n else float(t[j])
        out.append((start, end))
        k = j + 1
    return out


# --------------------------------------------------------------------------
# integration
# --------------------------------------------------------------------------
def simulate(model, t_end: float, *, init: Mapping[str, float] | None = None,
             params: Mapping[str, float] | None = None, t_start: float = 0.0,
             rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
             points: int = DEFAULT_POINTS, method: str = "Radau",
             max_step: float = np.inf,
             progress: Callable[[float], None] | None = None) -> SimulationResult:
    """Integrate ``model`` (a :class:`~socs_compiler.api.CompiledModel`) from ``t_start`` to
    ``t_end``; results at ``points`` equally spaced times (both ends included)."""
    if method not in METHODS:
        raise SimulationError(f"unknown method {method!r}: choose one of {', '.join(METHODS)} "
                              "(stiff methods that use the generated Jacobian)")
    t_start, t_end = float(t_start), float(t_end)
    if not (math.isfinite(t_start) and math.isfinite(t_end)) or t_end <= t_start:
        raise SimulationError(f"the end time must be finite and after the start time "
                              f"{_fmt(t_start)}, not {t_end}")
    if not (rtol > 0 and atol > 0):
        raise SimulationError(f"rtol and atol must be positive, not {rtol}, {atol}")
    points = int(points)
    if points < 2:
        raise SimulationError(f"points must be at least 2, not {points}")
    params = dict(params or {})
    p = model.parameters(params)
    st = model.rhs(t_start, model.initial_state, p, with_status=True)[1] \
        if model.initial_state is not None else 0
    if st == model.meta["status_codes"]["ERR_PARAMETER_DOMAIN"]:
        raise SimulationError(f"{model.name}: a parameter is outside its declared domain "
                              f"({_values_text(params)})")
    ini = initial_state(model, init, p, t_start)
    y0 = ini.y0
    f0, st = model.rhs(t_start, y0, p, with_status=True)
    if st:
        raise InitError(f"{model.name}: the initial state is outside the model's domain "
                        f"({model.status_names.get(st, st)})")
    supply = _supply_output(model)
    k_supply = model.output_names.index(supply) if supply else None
    errors: list = []                       # (t, status) of every evaluation outside the domain
    clock = time.perf_counter()
    layout = jacobian_layout(model, method)
    pos = layout.pos
    fun = _rhs_callback(model, p, k_supply, errors, pos)
    if progress is not None:
        inner = fun

        def fun(t, y):
            progress(t)
            return inner(t, y)
    jac = _jacobian_callback(model, p, k_supply, layout)
    t_eval = np.linspace(t_start, t_end, points)
    za0 = y0.copy() if pos is None else np.empty(model.ny)
    if pos is not None:
        za0[pos] = y0
    if k_supply is not None:
        za0 = np.append(za0, 0.0)
    if method == "LSODA":
        t, za, status, message, stats, last_error = _lsoda(fun, jac, layout, za0, t_eval, rtol,
                                                           atol, max_step, errors)
    else:
        t, za, status, message, stats, last_error = _solve_ivp(model, fun, jac, za0, t_eval,
                                                               method, rtol, atol, max_step,
                                                               errors)
    ya = za if pos is None else np.vstack([za[pos], za[model.ny:]])
    seconds = time.perf_counter() - clock
    result = _result(model, t, ya, p, params, ini, method, rtol, atol, k_supply)
    result.stats = {**stats, "seconds": seconds, "status": status, "message": message,
                    "jacobian": layout.kind + (" (reordered)" if pos is not None else "")}
    if status != 0:
        reached = t[-1] if t.size else t_start
        why = ""
        if last_error:
            why = (f"; the solution left the model's domain near t = {_fmt(last_error[0])} "
                   f"({model.status_names.get(last_error[1], last_error[1])})")
        raise SimulationError(f"{model.name}: the integration stopped before t = {_fmt(t_end)} "
                              f"(last output point t = {_fmt(reached)}): {message}{why}",
                              result)
    return result


# the Jacobian's storage for the integrators: dense NY x NY for small systems; for large ones
# with few nonzeros, compressed sparse column (BDF, Radau: scipy's splu) or banded (LSODA)
SPARSE_JACOBIAN_MIN_NY = 64


@dataclass(frozen=True)
class JacobianLayout:
    """How the integrator gets df/dy: ``kind`` "dense" (NAME_jac), "sparse" (CSC from
    NAME_jac_sparse) or "banded" (LSODA's packed band storage, with ``lower`` and
    ``upper`` diagonals); ``pos`` None, or the state's order for the integrator,
    z[pos[i]] = y[i] (a band-narrowing permutation)."""

    kind: str
    pos: np.ndarray | None = None
    lower: int = 0
    upper: int = 0


def jacobian_layout(model, method: str) -> JacobianLayout:
    """Dense below SPARSE_JACOBIAN_MIN_NY states (or without NAME_jac_sparse); above, for
    LSODA banded when the band (lower + upper + 1 diagonals) is at most a third of NY, in
    the state's order or after a reverse Cuthill-McKee reordering of the state (LSODA's
    error test is a max norm, so the reordering changes nothing but the rounding of its
    linear algebra); for BDF and Radau sparse (scipy's splu orders its own columns) when at
    most an eighth of the entries are structural nonzeros; else dense."""
    ny, nnz = model.ny, model.jac_nnz
    if ny < SPARSE_JACOBIAN_MIN_NY or not nnz or "jac_sparse" not in model.meta.get(
            "functions", ()):
        return JacobianLayout("dense")
    if method != "LSODA":
        return JacobianLayout("sparse" if 8 * nnz <= ny * ny else "dense")
    rows, cols = _pattern(model)
    best = None
    for pos in (None, _rcm_order(model, rows, cols)):
        r, c = (rows, cols) if pos is None else (pos[rows], pos[cols])
        lower, upper = int(np.max(r - c, initial=0)), int(np.max(c - r, initial=0))
        if best is None or lower + upper < best.lower + best.upper:
            best = JacobianLayout("banded", pos, lower, upper)
    if 3 * (best.lower + best.upper + 1) <= ny:
        return best
    return JacobianLayout("dense")


def _pattern(model) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of df/dy's structural nonzeros, in NAME_jac_sparse's order."""
    rows = model.jac_csc_indices.astype(np.intp)
    cols = np.repeat(np.arange(model.ny, dtype=np.intp), np.diff(model.jac_csc_indptr))
    return rows, cols


def _rcm_order(model, rows, cols) -> np.ndarray:
    """pos with z[pos[i]] = y[i]: the reverse Cuthill-McKee order of the symmetrised pattern."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    ny = model.ny
    a = csr_matrix((np.ones(rows.size), (rows, cols)), shape=(ny, ny))
    order = reverse_cuthill_mckee((a + a.T).tocsr(), symmetric_mode=True)   # z = y[order]
    pos = np.empty(ny, dtype=np.intp)
    pos[order] = np.arange(ny, dtype=np.intp)
    return pos


def _rhs_callback(model, p, k_supply, errors, pos=None):
    """fun(t, z) for the integrators: dz/dt of the state in the integrator's order (z[pos[i]] =
    y[i]), NaN (and the status appended to ``errors``) outside the domain.

    With a supply output the state is extended by its integral W (W' = supply), so
    that the energy balance is checked on the integrator's own quadrature.
    """
    ext = model.extension
    ny = model.ny
    if ext is not None and k_supply is None and pos is None:
        rhs = ext.rhs

        def fun(t, y):
            f, s = rhs(t, y, p, with_status=True)
            if s:
                errors.append((t, s))
            return f
        return fun
    if ext is not None:                     # reordered and extended in one C call
        ode_rhs, k = ext.ode_rhs, -1 if k_supply is None else k_supply

        def fun(t, z):
            f, s = ode_rhs(t, z, p, pos, k)
            if s:
                errors.append((t, s))
            return f
        return fun

    def fun(t, z):
        y = z[:ny] if pos is None else z[pos]
        f, s = model.rhs(t, y, p, with_status=True)
        if not s and k_supply is not None:
            o, s = model.outputs(t, y, p, with_status=True)
        if s:
            errors.append((t, s))
            return np.full(z.shape, np.nan)
        dz = np.empty(z.shape)
        if pos is None:
            dz[:ny] = f
        else:
            dz[pos] = f
        if k_supply is not None:
            dz[ny] = o[k_supply]
        return dz
    return fun


def _jacobian_callback(model, p, k_supply, layout: JacobianLayout):
    """jac(t, z) in ``layout`` for the state in the integrator's order (``layout.pos``).

    With a supply integral W the extended Jacobian is [[J, 0], [d supply/dy, 0]].  Its
    last row is left zero: no derivative depends on W (its column is zero), so an
    implicit method's Newton matrix is block triangular and the zero row only makes
    W's Newton update a fixed-point step, W = W_pred + h gamma supply(y_k), exact as
    soon as y has converged: the same discrete solution, without the NY
    finite-difference evaluations of the outputs that the row used to cost.
    """
    ny, ext = model.ny, model.extension
    nya = ny + (k_supply is not None)
    nnz = model.jac_nnz
    kind, pos = layout.kind, layout.pos
    jac_sparse = (ext.jac_sparse if ext is not None else model.jac_sparse) \
        if kind != "dense" else None
    jac_dense = ext.jac if ext is not None else model.jac

    def failed(t, s):
        raise SimulationError(f"{model.name}: the Jacobian is not defined at t = {_fmt(t)} "
                              f"({model.status_names.get(s, s)})")

    if kind == "banded":
        # LSODA's packed band storage: packed[upper + i - j, j] = J[i, j], in z's order
        rows, cols = _pattern(model)
        if pos is not None:
            rows, cols = pos[rows], pos[cols]
        flat = (layout.upper + rows - cols) * nya + cols
        shape = (layout.lower + layout.upper + 1, nya)

        def jac(t, z):
            v, s = jac_sparse(t, z[:ny] if pos is None else z[pos], p, with_status=True)
            if s:
                failed(t, s)
            packed = np.zeros(shape)
            packed.flat[flat] = v
            return packed
        return jac
    if pos is not None:
        raise ValueError(f"a reordered state needs the banded layout, not {kind}")
    if kind == "sparse":
        from scipy.sparse import csc_matrix
        indptr = np.append(model.jac_csc_indptr, [nnz] * (nya - ny)).astype(np.int32)
        indices = model.jac_csc_indices

        def jac(t, y):
            v, s = jac_sparse(t, y[:ny], p, with_status=True)
            if s:
                failed(t, s)
            return csc_matrix((v, indices, indptr), shape=(nya, nya))
        return jac

    def jac(t, y):
        J, s = jac_dense(t, y[:ny], p, with_status=True)
        if s:
            failed(t, s)
        if nya == ny:
            return J
        Ja = np.zeros((nya, nya))
        Ja[:ny, :ny] = J
        return Ja
    return jac


def _solve_ivp(model, fun, jac, ya0, t_eval, method, rtol, atol, max_step, errors):
    """BDF and Radau: scipy's solve_ivp; (t, y, status, message, stats, last error)."""
    from scipy.integrate import solve_ivp
    try:
        sol = solve_ivp(fun, (t_eval[0], t_eval[-1]), ya0, method=method, t_eval=t_eval,
                        jac=jac, rtol=rtol, atol=atol, max_step=max_step)
    except SimulationError:
        raise
    except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
        where = (f" near t = {_fmt(errors[-1][0])} "
                 f"({model.status_names.get(errors[-1][1])})") if errors else ""
        raise SimulationError(f"{model.name}: the integration failed{where}: {exc}") from None
    stats = {"nfev": int(sol.nfev), "njev": int(sol.njev), "nlu": int(sol.nlu)}
    # a rejected trial step outside the domain shrinks the step: the last such evaluation
    # is the closest to where the solution leaves the domain
    return sol.t, sol.y, int(sol.status), sol.message, stats, errors[-1] if errors else None


def _lsoda(fun, jac, layout, ya0, t_eval, rtol, atol, max_step, errors):
    """LSODA (ODEPACK, as solve_ivp's "LSODA"), driven by scipy's odeint: LSODA itself
    interpolates the output points, with no Python work per step; (t, y, status,
    message, stats, first error).

    LSODA does not reject a step whose derivatives are NaN, so the state is NaN
    from the first evaluation outside the domain on: the result stops before the
    first NaN output point.  A failure of LSODA itself (too much work, repeated
    test failures) leaves the later output rows undefined: the integration is then
    run again output point by output point (scipy's ode, the same LSODA steps) to
    find where it stopped.
    """
    import warnings
    from scipy.integrate import ODEintWarning, odeint
    band = {"ml": layout.lower, "mu": layout.upper} if layout.kind == "banded" else {}
    hmax = 0.0 if not math.isfinite(max_step) else float(max_step)
    tcrit = np.array([t_eval[-1]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ODEintWarning)
        ya, info = odeint(fun, ya0, t_eval, Dfun=jac, rtol=rtol, atol=atol, tfirst=True,
                          full_output=True, mxstep=_LSODA_MXSTEP, hmax=hmax, tcrit=tcrit,
                          **band)
    ok = info["message"] == "Integration successful."
    n = t_eval.size
    if ok:
        stats = {"nfev": int(info["nfe"][-1]), "njev": int(info["nje"][-1])}
        status, message = 0, "The solver successfully reached the end of the integration interval."
    else:
        n, stats = _lsoda_stepwise(fun, jac, band, ya0, t_eval, rtol, atol, hmax, tcrit)
        ya = ya[:n]
        status, message = -1, f"LSODA: {info['message']}"
    bad = np.flatnonzero(~np.all(np.isfinite(ya[:n]), axis=1))
    if bad.size:
        n = int(bad[0])
        status = -1
        message = "the state is not finite (NaN derivatives)"
    stats["nlu"] = stats["njev"]            # LSODA factors once per Jacobian
    return t_eval[:n], ya[:n].T.copy(), status, message, stats, errors[0] if errors else None


_LSODA_MXSTEP = 10 ** 9                     # steps per output interval: no limit, as solve_ivp


def _lsoda_stepwise(fun, jac, band, ya0, t_eval, rtol, atol, hmax, tcrit):
    """The output points that LSODA reaches one at a time: (count, stats)."""
    import warnings
    from scipy.integrate import ode
    counts = {"nfev": 0, "njev": 0}

    def f(t, y):
        counts["nfev"] += 1
        return fun(t, y)

    def j(t, y):
        counts["njev"] += 1
        return jac(t, y)
    solver = ode(f, j).set_integrator("lsoda", rtol=rtol, atol=atol, nsteps=_LSODA_MXSTEP,
                                      max_step=hmax, lband=band.get("ml"), uband=band.get("mu"))
    solver.set_initial_value(ya0, t_eval[0])
    n = 1
    with warnings.catch_warnings():         # the failure is reported by the caller
        warnings.simplefilter("ignore", UserWarning)
        for t in t_eval[1:]:
            solver.integrate(t)
            if not solver.successful():
                break
            n += 1
    return n, counts


def _result(model, t, ya, p, params, ini, method, rtol, atol, k_supply) -> SimulationResult:
    ny, n = model.ny, t.size
    y = ya[:ny]
    if n:                                   # one batch call per function (looped in C)
        (q, qd) = model.coordinates(t, y, p)
        out = model.outputs(t, y, p)
        inv = model.invariants(t, y, p) if model.ninv else np.zeros((0, n))
    else:
        q, qd = np.empty((model.nq, 0)), np.empty((model.nq, 0))
        out, inv = np.empty((model.nout, 0)), np.empty((model.ninv, 0))
    q, qd = np.reshape(q, (model.nq, n)), np.reshape(qd, (model.nq, n))
    out, inv = np.reshape(out, (model.nout, n)), np.reshape(inv, (model.ninv, n))
    return SimulationResult(model, t, y, q, qd, out, inv,
                            ya[ny] if k_supply is not None else None, params, ini, method,
                            rtol, atol)


# --------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------
_PANEL = "{panel}"
_BLUES = ("tab:blue", "tab:purple", "tab:cyan", "tab:brown")
_WARM = ("tab:red", "goldenrod", "tab:green", "tab:orange", "tab:pink", "tab:gray")


def _is_temperature(c) -> bool:
    return c["group"] == "T" and (re.fullmatch(r"T(_\w+)?", c["name"]) is not None
                                  or "temperature" in (c.get("description") or "").lower())


def _is_entropy(c) -> bool:
    return c["group"] == "T" and (re.fullmatch(r"S(_\w+)?", c["name"]) is not None
                                  or "entropy" in (c.get("description") or "").lower())


def panels(result: SimulationResult) -> list[tuple[str, str, list[tuple[str, str, np.ndarray, str]]]]:
    """The curves to draw: [(panel key, title, [(name, label, values, colour)])].

    First panel: the mechanical coordinates and the temperatures ("temperatures",
    or "coordinates" if the model has no temperature); second: the entropy
    coordinates and the entropy outputs that are not one of them (the output
    ``entropy``, the total, in red as in the paper's Figure G4).
    """
    m = result.model
    coords = m.meta["coordinates"]
    first = []
    for i, c in enumerate(c for c in coords if c["group"] == "M"):
        first.append((c["name"], _label(c), result[c["name"]], _BLUES[i % len(_BLUES)]))
    temps = [c for c in coords if _is_temperature(c)]
    for i, c in enumerate(temps):
        first.append((c["name"], _label(c), result[c["name"]], _WARM[i % len(_WARM)]))
    out = []
    if first:
        key = "temperatures" if temps else "coordinates"
        title = "position and temperatures" if temps else "coordinates"
        out.append((key, f"{m.name}: {title}", first))
    ent = []
    colours = iter(("tab:blue", "goldenrod", "tab:green", "tab:purple", "tab:cyan", "tab:brown"))
    for c in coords:
        if _is_entropy(c):
            ent.append((c["name"], _label(c), result[c["name"]], next(colours, "black")))
    descr = {o["name"]: o.get("description", "") for o in m.meta["outputs"]}
    for name in m.output_names:
        if "entropy" not in name or name in ENTROPY_PRODUCTION_OUTPUTS or "production" in name:
            continue
        v = result[name]
        if any(np.allclose(v, w, rtol=1e-12, atol=1e-12) for _, _, w, _ in ent):
            continue
        colour = "tab:red" if name == "entropy" else next(colours, "black")
        ent.append((name, f"{name}: {descr.get(name, '')}".rstrip(": "), v, colour))
    if ent:
        out.append(("entropies", f"{m.name}: entropies", ent))
    return out


def _label(c) -> str:
    d = c.get("description")
    return f"{c['name']}: {d}" if d else c["name"]


def plot(result: SimulationResult, path: str) -> list[str]:
    """Draw the panels into ``path`` (stacked), or one file per panel if ``path`` contains
    ``{panel}`` (replaced by "temperatures"/"coordinates" and "entropies").  Returns the files."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise SimulationError("plotting needs matplotlib: pip install 'socs-compiler[plot]' "
                              "(or pip install matplotlib)") from None
    groups = panels(result)
    if not groups:
        raise SimulationError(f"{result.model.name}: nothing to plot")
    written = []

    def draw(ax, title, curves):
        for _, label, v, colour in curves:
            ax.plot(result.t, v, label=label, color=colour, linewidth=1.6)
        ax.set_title(title)
        ax.set_xlabel("t")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")

    if _PANEL in path:
        for key, title, curves in groups:
            fig = Figure(figsize=(7, 4.2), dpi=100, layout="constrained")
            draw(fig.add_subplot(), title, curves)
            fname = path.replace(_PANEL, key)
            fig.savefig(fname)
            written.append(fname)
    else:
        fig = Figure(figsize=(7, 3.6 * len(groups)), dpi=100, layout="constrained")
        axes = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
        for ax, (_, title, curves) in zip(axes, groups):
            draw(ax, title, curves)
        fig.savefig(path)
        written.append(path)
    return written


# --------------------------------------------------------------------------
# the command line: socs simulate
# --------------------------------------------------------------------------
def add_arguments(ap) -> None:
    """The options of ``socs simulate`` (on an argparse parser)."""
    ap.add_argument("spec", metavar="SPEC", help="a .socs file")
    ap.add_argument("--t-end", required=True, type=float, metavar="T", help="end time")
    ap.add_argument("--t-start", type=float, default=0.0, metavar="T0",
                    help="start time (default 0)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter (repeatable); the others keep the spec's defaults")
    ap.add_argument("--size", action="append", default=[], metavar="NAME=N",
                    help="set a size of the spec's 'sizes' section (repeatable), e.g. --size N=100")
    ap.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                    help="initial value of a coordinate (x=15, T=25) or velocity (\"x'=0\") "
                         "(repeatable); the spec's initial values fill the rest, and the state "
                         "is found by consistent initialisation")
    ap.add_argument("--rtol", type=float, default=DEFAULT_RTOL, metavar="R",
                    help=f"relative tolerance (default {DEFAULT_RTOL:g})")
    ap.add_argument("--atol", type=float, default=DEFAULT_ATOL, metavar="A",
                    help=f"absolute tolerance (default {DEFAULT_ATOL:g})")
    ap.add_argument("--points", type=int, default=DEFAULT_POINTS, metavar="N",
                    help=f"output points, equally spaced, both ends included "
                         f"(default {DEFAULT_POINTS})")
    ap.add_argument("--method", choices=METHODS, default="Radau",
                    help="stiff integrator of scipy, with the generated Jacobian (default Radau)")
    ap.add_argument("--backend", choices=("c", "numpy"), default=None,
                    help="generated code to run: C (the default when a C compiler is found; "
                         "the library is cached by a hash of the code) or numpy")
    ap.add_argument("--full-summary", action="store_true",
                    help=f"list every coordinate and value in the summary (by default a model "
                         f"with more than {SUMMARY_ROWS} coordinates shows its first 20 and "
                         f"last 10, and lists of more than {LIST_MAX} values their first "
                         f"{LIST_HEAD} and last {LIST_TAIL})")
    ap.add_argument("--no-cache", action="store_true",
                    help="compile the spec even if an identical compilation is in the cache "
                         "(see $SOCS_COMPILE_CACHE in docs/simulate.md)")
    ap.add_argument("--csv", metavar="FILE",
                    help="write t, every coordinate, every velocity (x'), every output, one row "
                         "per output point ('-': standard output, the summary then goes to "
                         "standard error)")
    ap.add_argument("--plot", metavar="FILE",
                    help="draw the coordinates and temperatures, and the entropies (needs "
                         "matplotlib); a FILE containing {panel} gets one file per panel, "
                         "{panel} replaced by temperatures (or coordinates) and entropies")
    ap.add_argument("--quiet", "-q", action="store_true", help="print no summary")


class _Progress:
    """A one-line progress bar on a terminal, shown only after the first second."""

    def __init__(self, name, t0, t_end, stream, delay=1.0):
        self.name, self.t0, self.t_end, self.stream, self.delay = name, t0, t_end, stream, delay
        self.start = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def __call__(self, t):
        now = time.perf_counter()
        if now - self.start < self.delay or now - self.last < 0.1:
            return
        self.last = now
        frac = min(1.0, max(0.0, (t - self.t0) / (self.t_end - self.t0)))
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.name}: t = {t:<10.4g} [{bar:<30}] {100 * frac:3.0f}%")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.shown:
            self.stream.write("\r" + " " * (len(self.name) + 60) + "\r")
            self.stream.flush()


def _assignments(items, option) -> dict[str, float]:
    from fractions import Fraction
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            raise ValueError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            out[name] = float(value)
        except ValueError:
            try:
                out[name] = float(Fraction(value))
            except (ValueError, ZeroDivisionError):
                raise ValueError(f"{option} {name}={value}: {value!r} is not a number") from None
    return out


def command(args, stdout=None, stderr=None) -> int:
    """``socs simulate``: 0 on success, 1 on errors (spec, names, values, integration),
    2 on malformed options."""
    import sys
    from .api import BuildError, LoadError, UnknownNameError, load
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr

    def error(msg, code=1):
        print(f"socs: error: {msg}", file=stderr)
        return code

    from ..frontend.families import size_overrides
    try:
        params = _assignments(args.set, "--set")
        init = _assignments(args.init, "--init")
        sizes = size_overrides(args.size)
    except ValueError as exc:
        return error(exc, 2)
    from ..cli import CompileProgress
    compiling = CompileProgress(args.spec, stderr)
    try:
        spec = load(args.spec, sizes=sizes, cache=False if args.no_cache else None,
                    progress=compiling)
    except LoadError as exc:
        compiling.close()
        print(str(exc).split("\n", 1)[1] if "\n" in str(exc) else exc, file=stderr)
        n = sum(d.severity == "error" for d in exc.diagnostics)
        return error(f"{args.spec}: cannot simulate ({n} error{'s' * (n != 1)})" if n else
                     f"{args.spec}: cannot simulate")
    compiling.close()
    for d in sorted(spec.diagnostics, key=_sort_key()):
        print(d.render(), file=stderr)
    try:
        model = spec.compile(args.backend)
    except BuildError as exc:
        return error(exc)
    isatty = getattr(stderr, "isatty", lambda: False)()
    progress = _Progress(model.name, args.t_start, args.t_end, stderr) if isatty else None
    try:
        result = model.simulate(args.t_end, init=init, params=params, t_start=args.t_start,
                                rtol=args.rtol, atol=args.atol, points=args.points,
                                method=args.method, progress=progress)
    except UnknownNameError as exc:
        return error(f"{exc}")
    except SimulationError as exc:
        return error(exc)
    finally:
        if progress is not None:
            progress.close()
    summary_stream = stdout
    try:
        if args.csv == "-":
            result.to_csv(stdout)
            summary_stream = stderr
        elif args.csv:
            result.to_csv(args.csv)
    except OSError as exc:
        return error(f"cannot write {args.csv}: {exc.strerror or exc}")
    written = []
    if args.plot:
        try:
            written = plot(result, args.plot)
        except SimulationError as exc:
            return error(exc)
        except OSError as exc:
            return error(f"cannot write {args.plot}: {exc.strerror or exc}")
    if not args.quiet:
        print(result.summary_text(full=args.full_summary), file=summary_stream)
        if args.csv and args.csv != "-":
            print(f"wrote {args.csv} ({result.t.size} rows)", file=summary_stream)
        for f in written:
            print(f"wrote {f}", file=summary_stream)
    return 0


def _sort_key():
    from ..diagnostics import sort_key
    return sort_key
