"""Loops over cells: runs of outputs that are one expression with shifted indices.

Used by the emit stage for the C backend.  A chain of N identical cells gives
N copies of every equation, each reading the same expression at other indices
of y, z, ... : ``dydt[2c+1] = z[c]``, ``a[3c+4] = p[1]*y[2c]`` ...  Printed
unrolled, the C grows linearly in N and gcc's time with it (79 s at N = 1000);
printed as one loop per such run it stays the size of one cell.

A *run* is a sequence of outputs ``target[t0 + c*dt] = E(c)``, c = 0 .. n-1,
such that E(c + 1) is E(c) with each array element it reads moved to the
element the same number of places further, per slot: the k-th smallest index
of each array in E(c) maps to the k-th smallest in E(c + 1), the mapping is
checked by substitution (exact structural equality), and every slot's index
is affine in c.  Parameters and time are never remapped.  Nothing is assumed
about names or about where the cells are: the runs are found in the
expressions, and a run of fewer than :data:`MIN_RUN` outputs stays unrolled.
The numbers are those of the unrolled code (the same expressions); only the
order in which independent outputs are evaluated changes.
"""

from __future__ import annotations

import weakref
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import sympy as sp

from ..symbolic.cell_shapes import Elements, parse_element
from .expression_ir import Check

MIN_RUN = 4                      # shorter runs are printed unrolled
# one Elements (and its memo of reads and shapes) per storage and fixed arrays: the
# emit stage looks for runs in the same expressions for C and numpy, and differentiates them
_ELEMENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def elements_for(storage: Callable[[sp.Symbol], str], fixed: Sequence[str] = ("p",)) -> Elements:
    """The shared :class:`Elements` of a storage (an Accessors object: weakly held)."""
    try:
        by_fixed = _ELEMENTS.setdefault(storage, {})
    except TypeError:                    # not weakly referenceable: a memo of its own
        return Elements(storage, fixed)
    key = tuple(fixed)
    if key not in by_fixed:
        by_fixed[key] = Elements(storage, fixed)
    return by_fixed[key]
_WINDOW = 6                      # successors tried per output when a run starts


@dataclass(frozen=True)
class Slot:
    """An array element read by a loop body: ``array[base + stride*c]``."""

    symbol: sp.Symbol            # the template's placeholder
    array: str
    base: int
    stride: int

    def text(self, counter: str) -> str:
        if self.stride == 0:
            return f"{self.array}[{self.base}]"
        step = counter if self.stride == 1 else f"{self.stride} * {counter}"
        return f"{self.array}[{step}]" if self.base == 0 else f"{self.array}[{self.base} + {step}]"


@dataclass(frozen=True)
class Run:
    """``target[base + stride*c] = template`` for c = 0 .. count-1."""

    members: tuple[int, ...]     # positions of the outputs in the caller's list
    target: str
    base: int
    stride: int
    template: sp.Expr
    slots: tuple[Slot, ...]

    @property
    def count(self) -> int:
        return len(self.members)

    def target_text(self, counter: str) -> str:
        return Slot(sp.Dummy(), self.target, self.base, self.stride).text(counter)


def _shift(a: sp.Expr, b: sp.Expr, indexed: Elements):
    """The slot map taking a to b (k-th element of each array to k-th), or None."""
    ra, rb = indexed.reads(a), indexed.reads(b)
    if ra.keys() != rb.keys():
        return None
    mapping, deltas = {}, []
    for arr in sorted(ra):
        xa, xb = ra[arr], rb[arr]
        if len(xa) != len(xb):
            return None
        for (ia, sa), (ib, sb) in zip(xa, xb):
            mapping[sa] = sb
            deltas.append((arr, ia, ib - ia))
    if a.xreplace(mapping) != b:
        return None
    return tuple(deltas)


def _deltas(ra: dict, rb: dict) -> tuple[tuple[str, int, int], ...]:
    """(array, index in a, shift) of each slot, for the reads of two equal shapes."""
    return tuple((arr, ia, ib - ia) for arr in sorted(ra)
                 for (ia, _), (ib, _) in zip(ra[arr], rb[arr]))


_INTERNED = object()         # the key of the table of structures in _anonymous's memo


def _anonymous(expr: sp.Basic, memo: dict) -> object:
    """The structure of expr with every symbol one placeholder, sums and products as
    multisets: equal for two expressions of one shape (shape() renames symbols one to
    one), so a shape shared by min_run outputs needs a key shared by as many; cheap
    (memoised on subexpressions), it spares the shapes of outputs that cannot form a
    run (a linkage's hundred-term equations)."""
    got = memo.get(expr)
    if got is None:
        if expr.is_Symbol:
            key = "_"
        elif not expr.args:
            key = expr
        else:
            keys = [_anonymous(a, memo) for a in expr.args]
            if expr.is_Add or expr.is_Mul:
                keys.sort()
            key = (type(expr).__name__, tuple(keys))
        # each structure interned as a small int (memo[key]): equal structures get equal
        # ints, so sorting and comparing the keys above is integer work, not repr()
        interned = memo.setdefault(_INTERNED, {})
        got = interned.setdefault(key, len(interned))
        memo[expr] = got
    return got


def could_run(exprs, min_run: int = MIN_RUN, groups=None) -> bool:
    """Whether min_run of ``exprs`` (with the same group, if ``groups`` is given) have one
    anonymous structure: a necessary condition for a run of them."""
    memo: dict = {}
    counts: dict = defaultdict(int)
    for k, e in enumerate(exprs):
        key = (groups[k] if groups is not None else None, _anonymous(e, memo))
        counts[key] += 1
        if counts[key] >= min_run:
            return True
    return False


def find_runs(items: Sequence[tuple[str, int, sp.Expr]],
              storage: Callable[[sp.Symbol], str],
              fixed: Sequence[str] = ("p",), min_run: int = MIN_RUN
              ) -> tuple[list[Run], list[int]]:
    """(runs, positions of the outputs left unrolled) of ``items``.

    ``items[k]`` is (target array, target index, expression) of output k;
    ``storage(symbol)`` its text in the generated code (``'y[3]'``, ``'t'``);
    arrays in ``fixed`` are the same in every cell.  Every output is in exactly
    one run or in the rest; runs are returned in the order of their first member.
    """
    if not could_run([e for _, _, e in items], min_run, [arr for arr, _, _ in items]):
        return [], list(range(len(items)))
    indexed = elements_for(storage, fixed)
    # outputs of one shape are shifted copies of each other: a run is found in a bucket
    # by the shifts of the elements they read, with no expression compared
    buckets: dict[tuple, dict[int, int]] = defaultdict(dict)     # key -> target index -> k
    reads = []
    for k, (arr, idx, expr) in enumerate(items):
        reads.append(indexed.reads(expr))
        buckets[(arr, indexed.shape(expr, reads[k])[0])][idx] = k
    taken = [False] * len(items)
    runs: list[Run] = []
    for (arr, _), by_index in buckets.items():
        if len(by_index) < min_run:
            continue
        order = sorted(by_index)
        for pos, i0 in enumerate(order):
            k0 = by_index[i0]
            if taken[k0]:
                continue
            best: list[int] = []
            for i1 in order[pos + 1:pos + 1 + _WINDOW]:
                k1 = by_index[i1]
                if taken[k1]:
                    continue
                deltas = [x[2] for x in _deltas(reads[k0], reads[k1])]
                stride, members, prev = i1 - i0, [k0, k1], k1
                nxt = i1 + stride
                while nxt in by_index and not taken[by_index[nxt]]:
                    kn = by_index[nxt]
                    # every slot moves by the same amount each time: affine in c
                    if [x[2] for x in _deltas(reads[prev], reads[kn])] != deltas:
                        break
                    members.append(kn)
                    prev, nxt = kn, nxt + stride
                if len(members) > len(best):
                    best = members
                if len(best) >= min_run:
                    break                  # the nearest successor that makes a run decides
            run = _template(items, best, indexed, arr, i0, reads) if len(best) >= min_run \
                else None
            if run is not None:
                for k in best:
                    taken[k] = True
                runs.append(run)
    runs.sort(key=lambda r: r.members[0])
    rest = [k for k in range(len(items)) if not taken[k]]
    return runs, rest


def _template(items, members, indexed: Elements, arr: str, i0: int, reads=None) -> Run | None:
    """The run's loop body (None unless every slot is affine in c).

    The members are shifted copies of each other (one shape, or checked pair by
    pair by :func:`_shift`), so the template at c is member c once each slot
    reads element base + stride*c of its array there; that is checked on the
    indices, with no substitution.  ``reads[k]``: indexed.reads of item k, if known.
    """
    def reads_of(k):
        return reads[k] if reads is not None else indexed.reads(items[k][2])

    first = items[members[0]][2]
    ra, rb = reads_of(members[0]), reads_of(members[1])
    slots, sub = [], {}
    for name in sorted(ra):
        for (ia, sa), (ib, _) in zip(ra[name], rb[name]):
            ph = sp.Dummy(f"s{len(slots)}")
            slots.append(Slot(ph, name, ia, ib - ia))
            sub[sa] = ph
    stride = items[members[1]][1] - items[members[0]][1]
    for c, k in enumerate(members):
        at = [i for name in sorted(ra) for i, _ in reads_of(k)[name]]
        if at != [sl.base + sl.stride * c for sl in slots]:
            return None
    return Run(tuple(members), arr, i0, stride, first.xreplace(sub), tuple(slots))


@dataclass(frozen=True)
class SequenceRun:
    """Elements start .. start + period*count - 1 of a sequence executed in order: count
    repetitions of a unit of ``period`` elements, element k of the unit at repetition c
    being ``templates[k]`` with its slots at c."""

    start: int
    period: int
    count: int
    templates: tuple[sp.Basic, ...]
    slots: tuple[Slot, ...]


def find_sequence_runs(exprs: Sequence[sp.Basic], storage: Callable[[sp.Symbol], str],
                       fixed: Sequence[str] = ("p",), max_period: int = 4,
                       min_run: int = MIN_RUN) -> list[SequenceRun]:
    """Runs of a sequence whose order matters (each element may use earlier ones):
    contiguous repetitions of a unit of up to ``max_period`` elements, shifted
    copies of each other (checked as in :func:`find_runs`); a loop over the
    repetitions executes the elements in their original order."""
    indexed = elements_for(storage, fixed)
    n = len(exprs)
    runs: list[SequenceRun] = []
    i = 0
    while i < n:
        best = None
        for period in range(1, max_period + 1):
            if i + 2 * period > n:
                break
            units = [sp.Tuple(*exprs[i:i + period])]
            deltas = None
            while i + (len(units) + 1) * period <= n:
                k = i + len(units) * period
                nxt = sp.Tuple(*exprs[k:k + period])
                d = _shift(units[-1], nxt, indexed)
                if d is None or (deltas is not None and [x[2] for x in d] != deltas):
                    break
                deltas = [x[2] for x in d]
                units.append(nxt)
            if len(units) >= min_run and (best is None or len(units) * period
                                          > best[0] * best[1]):
                items = [("u", c, u) for c, u in enumerate(units)]
                run = _template(items, list(range(len(units))), indexed, "u", 0)
                if run is not None:
                    best = (len(units), period, run)
        if best is None:
            i += 1
            continue
        count, period, run = best
        runs.append(SequenceRun(i, period, count, tuple(run.template.args), run.slots))
        i += count * period
    return runs


PEEL_MAX = 4                     # iterations a run may lose to join a loop over other cells


def _cell_shift(ref_slots: Sequence[tuple[str, int, int]], count: int, run: Run) -> int | None:
    """d such that iteration c of ``run`` is iteration c + d of a loop of ``count``
    iterations reading ``ref_slots`` (array, base, stride): the shift most of their
    slots agree on (same array, same stride, bases a whole number of strides apart),
    the smallest such shift on a tie; None without one."""
    votes: dict[int, int] = defaultdict(int)
    for array, base, stride in ref_slots:
        for sb in run.slots:
            if array == sb.array and stride == sb.stride != 0 \
                    and (sb.base - base) % stride == 0:
                d = (sb.base - base) // stride
                if -count < d < count:
                    votes[d] += 1
    if not votes:
        return None
    # on a tie (a run reading its neighbours' elements), the shift that centres the
    # shorter run: a chain's interior cells lose one cell at each end
    centre = (count - run.count) / 2
    return max(votes, key=lambda d: (votes[d], -abs(d - centre), -abs(d), -d))


def _target_shift(ref_targets: Sequence[tuple[str, int, int]], count: int, run: Run
                  ) -> int | None:
    """The shift of a run that reads no array element (a constant written in every
    cell): the cell of the loop whose outputs in the same array, with the same stride,
    lie just before it, so that one pass over the output array writes both (a loop
    of its own would be another pass over it); None without such outputs."""
    best = None
    for array, base, stride in ref_targets:
        if array == run.target and stride == run.stride != 0:
            d = (run.base - base) // abs(stride) if stride > 0 else None
            if d is not None and -count < d < count:
                gap = run.base - base - d * stride
                if best is None or gap < best[0]:
                    best = (gap, d)
    return None if best is None else best[1]


def _window(run: Run, start: int, count: int, slot_of) -> Run:
    """Iterations start .. start+count-1 of run as a run of its own (target and slots
    moved by ``start`` strides); ``slot_of(array, base, stride)`` gives the slot to use
    for each, so that runs of one loop share the slots of the same elements."""
    slots = tuple(slot_of(sl.array, sl.base + sl.stride * start, sl.stride, sl.symbol)
                  for sl in run.slots)
    sub = {old.symbol: new.symbol for old, new in zip(run.slots, slots)}
    return Run(run.members[start:start + count], run.target, run.base + run.stride * start,
               run.stride, run.template.xreplace(sub), slots)


@dataclass(frozen=True)
class FusedLoop:
    """Runs over the same cells in one loop of ``count`` iterations: each run rebased to
    the loop's first cell, its slots shared where they are the same element, so that
    one body computes a cell's common subexpressions (1/x, ...) once."""

    runs: tuple[Run, ...]
    count: int
    slots: tuple[Slot, ...]


def fuse_runs(runs: Sequence[Run], min_run: int = MIN_RUN, peel_max: int = PEEL_MAX
              ) -> tuple[list[FusedLoop], list[int]]:
    """(loops, positions of the outputs peeled off them) for ``runs`` of independent
    outputs (from :func:`find_runs`).

    Runs whose reads are aligned by a shift of whole cells share one loop over the
    cells they all cover; a run joins only if neither it nor the loop loses more
    than ``peel_max`` iterations (the end cells of a chain differ from the
    interior ones), and the iterations outside the common cells are returned to
    be printed unrolled.  A run that reads no element (a constant in every cell)
    joins the loop whose outputs in the same array it lies between; a run aligned
    with no other is a loop of its own."""
    loops: list[FusedLoop] = []
    peeled: list[int] = []
    remaining = sorted(runs, key=lambda r: (not r.slots, -r.count, r.members[0]))
    while remaining:
        ref = remaining.pop(0)
        group, lo, hi = [(ref, 0)], 0, ref.count
        # the group's reads in the cells of ref: iteration c of a run of shift d reads
        # base + stride*(c - d)
        known = {(sl.array, sl.base, sl.stride) for sl in ref.slots}
        targets = {(ref.target, ref.base, ref.stride)}      # likewise, the outputs
        grew = bool(ref.slots)
        while grew:                 # again after a run joins: its reads may align others
            grew = False
            for r in list(remaining):
                d = _cell_shift(sorted(known), ref.count, r) if r.slots else \
                    _target_shift(sorted(targets), ref.count, r)
                if d is None:
                    continue
                nlo, nhi = max(lo, d), min(hi, d + r.count)
                if nhi - nlo >= min_run and ref.count - (nhi - nlo) <= peel_max \
                        and r.count - (nhi - nlo) <= peel_max:
                    group.append((r, d))
                    lo, hi = nlo, nhi
                    known |= {(sl.array, sl.base - sl.stride * d, sl.stride) for sl in r.slots}
                    targets.add((r.target, r.base - r.stride * d, r.stride))
                    remaining.remove(r)
                    grew = True
        canonical: dict[tuple[str, int, int], Slot] = {}

        def slot_of(array, base, stride, symbol, canonical=canonical):
            if (array, base, stride) not in canonical:
                canonical[(array, base, stride)] = Slot(symbol, array, base, stride)
            return canonical[(array, base, stride)]
        parts = []
        for r, d in group:
            start = lo - d
            peeled.extend(r.members[:start] + r.members[start + hi - lo:])
            parts.append(_window(r, start, hi - lo, slot_of))
        slots = list(canonical.values())
        loops.append(FusedLoop(tuple(parts), hi - lo, tuple(slots)))
    loops.sort(key=lambda lp: min(r.members[0] for r in lp.runs))
    return loops, sorted(peeled)


# --------------------------------------------------------------------------
# runs of checks and sums over cells, shared by the C loops and the numpy slices
# --------------------------------------------------------------------------
def check_runs(checks, fmt) -> list:
    """The runs of repeated checks of a block (the domains of the cells of a chain): a
    unit of ``period`` checks per cell, the C loops' and the numpy slices'."""
    if not checks:
        return []
    relation = {c.relation: sp.Symbol(c.relation) for c in checks}
    return find_sequence_runs(
        [sp.Tuple(c.expr, c.bound, relation[c.relation], sp.Integer(c.status)) for c in checks],
        fmt.accessors, max_period=8)


def cell_checks(r, checks) -> list[Check]:
    """The checks of one cell of the check run ``r``, their messages naming the cells."""
    unit = []
    for k, t in enumerate(r.templates):
        (expr, bound, _, _), first = t.args, checks[r.start + k]
        unit.append(Check(expr, first.relation, bound, first.status,
                          f"{first.message}, for c_ = 0..{r.count - 1}"))
    return unit


def split_sums(outputs, rest, fmt):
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
    if not could_run(args):
        return [], list(range(len(args)))

    memo: dict = {}

    def key(a):
        idx = [parse_element(fmt.accessors(s)) for s in a.free_symbols
               if not str(s).startswith("tmp")]
        idx = sorted((x[0], x[1]) for x in idx if x is not None and x[0] != "p")
        # the anonymous structure (an int, memoised on subexpressions), not the srepr of
        # a rebuilt copy: the sums of a chain's Jacobians have hundreds of terms
        return (_anonymous(a, memo), idx)

    order = sorted(range(len(args)), key=lambda i: key(args[i]))
    items = [("sum", pos, args[i]) for pos, i in enumerate(order)]
    runs, rest = find_runs(items, fmt.accessors)
    mapped = [Run(tuple(order[m] for m in r.members), r.target, r.base, r.stride, r.template,
                  r.slots) for r in runs]
    return mapped, sorted(order[m] for m in rest)
