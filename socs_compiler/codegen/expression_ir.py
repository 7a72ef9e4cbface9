"""One low-level expression IR for every backend, with a C99 and a numpy formatter.

A :class:`Block` is straight-line code: temporaries from ``sympy.cse``
(``tmp0, tmp1, ...``), guards that check the argument of every partial
function (log, sqrt, fractional powers, asin, ...) *before* it is used, and
the named outputs.  Both backends print the same Block, so C and numpy cannot
drift apart: they differ only in how a statement is spelled.

Symbols are mapped to storage by an :class:`Accessors` table that the caller
builds (states ``y[i]``, parameters ``p[k]``, highest derivatives ``z[j]``,
time ``t``); the layout itself is documented in the templates.

Everything is deterministic: cse runs with ``order='canonical'`` on the
outputs in the order given, temporaries are numbered in order of appearance,
and no set or dict iteration order reaches the output.
"""

from __future__ import annotations

import heapq
import re
from dataclasses import dataclass
from functools import cached_property
from typing import Iterable, Sequence

import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.numpy import NumPyPrinter

# status codes shared by the backends (the C header and NAME.py spell them out)
STATUS_OK = 0
STATUS_STATE_DOMAIN = 1        # a coordinate computed from the state is outside its domain
STATUS_PARAMETER_DOMAIN = 2    # a parameter is outside its domain
STATUS_ARGUMENT = 3            # log/sqrt/pow/asin/... of an argument outside its domain
STATUS_SINGULAR = 4            # A of A z = b is singular
STATUS_NONFINITE = 5           # a result is inf or NaN
STATUS_INIT = 6                # init: no consistent state found (Newton did not converge)
STATUS_WORKSPACE = 7           # init: the work arrays would not fit on the stack (use init_work)
STATUS_NAMES = (("OK", STATUS_OK), ("ERR_STATE_DOMAIN", STATUS_STATE_DOMAIN),
                ("ERR_PARAMETER_DOMAIN", STATUS_PARAMETER_DOMAIN),
                ("ERR_ARGUMENT", STATUS_ARGUMENT), ("ERR_SINGULAR", STATUS_SINGULAR),
                ("ERR_NONFINITE", STATUS_NONFINITE), ("ERR_INIT", STATUS_INIT),
                ("ERR_WORKSPACE", STATUS_WORKSPACE))

MAX_MUL_POWER = 6              # x**n, |n| <= this, is printed as repeated multiplication


@dataclass(frozen=True)
class Assignment:
    """``target = expr``; target is a temporary name (tmpN) or an output label."""

    target: str
    expr: sp.Expr


@dataclass(frozen=True)
class Guard:
    """Stop with ``status`` unless ``condition`` holds (NaN fails every guard)."""

    condition: sp.Basic
    status: int
    message: str


@dataclass(frozen=True)
class Block:
    """Straight-line code: ``assignments`` (temporaries and guards) then ``outputs``.

    Built from ``source``, ((label, expr) outputs, checks), on first use: printers
    that lay the same expressions out differently (the loops over cells of the C
    backend) read ``source`` and never pay for the cse of the whole block.
    """

    source: tuple

    @cached_property
    def _code(self) -> tuple[tuple[Assignment | Guard, ...], tuple[Assignment, ...]]:
        return _cse_block(*self.source)

    @property
    def assignments(self) -> tuple[Assignment | Guard, ...]:
        return self._code[0]

    @property
    def outputs(self) -> tuple[Assignment, ...]:
        return self._code[1]

    def free_symbols(self) -> set[sp.Symbol]:
        """The inputs the block reads (from its source: no cse needed)."""
        outputs, checks = self.source
        out: set[sp.Symbol] = set()
        for _, expr in outputs:
            out |= expr.free_symbols
        for c in checks:
            out |= c.expr.free_symbols | c.bound.free_symbols
        return out

    def uses(self, symbols: Iterable[sp.Symbol]) -> bool:
        free = self.free_symbols()
        return any(s in free for s in symbols)


@dataclass(frozen=True)
class Check:
    """A condition requested by the caller: ``expr relation bound`` or fail with status."""

    expr: sp.Expr
    relation: str
    bound: sp.Expr
    status: int
    message: str


# --------------------------------------------------------------------------
# Building a block
# --------------------------------------------------------------------------
_RELATIONS = {">": sp.StrictGreaterThan, ">=": sp.GreaterThan, "<": sp.StrictLessThan,
              "<=": sp.LessThan}


def _argument_conditions(node: sp.Basic) -> list[tuple[sp.Expr, str, sp.Expr]]:
    """(argument, relation, bound) that must hold for node to be defined in the reals."""
    if isinstance(node, sp.log):
        return [(node.args[0], ">", sp.S.Zero)]
    if isinstance(node, sp.Pow):
        base, e = node.args
        if e.is_Integer:
            return []
        # as in sympy, a fractional power of a negative number is not real (not even
        # x**(1/3), which is printed as cbrt(x) but only on x >= 0)
        if e.is_positive:
            return [(base, ">=", sp.S.Zero)]
        return [(base, ">", sp.S.Zero)]
    if isinstance(node, (sp.asin, sp.acos)):
        return [(node.args[0], ">=", sp.S.NegativeOne), (node.args[0], "<=", sp.S.One)]
    if isinstance(node, sp.acosh):
        return [(node.args[0], ">=", sp.S.One)]
    if isinstance(node, sp.atanh):
        return [(node.args[0], ">", sp.S.NegativeOne), (node.args[0], "<", sp.S.One)]
    return []


def _known(cond: sp.Basic) -> bool:
    """True when sympy proves cond from the symbols' assumptions (domains, checked first)."""
    try:
        return cond is sp.true or bool(cond == sp.true)
    except TypeError:
        return False


class _Builder:
    def __init__(self, temps: list[tuple[sp.Symbol, sp.Expr]], first_free: int):
        self.full: dict[sp.Symbol, sp.Expr] = {}          # tmp -> expression in the inputs
        self.statements: list[Assignment | Guard] = []
        self.guarded: set[tuple[sp.Basic, str, sp.Basic]] = set()
        self.counter = first_free
        self.pending = list(temps)                        # cse temporaries not yet emitted
        self.position = {sym: i for i, (sym, _) in enumerate(temps)}

    def emit_temps_for(self, expr: sp.Expr | None) -> None:
        """Emit the pending temporaries expr depends on (all of them for None), in order."""
        if expr is None:
            needed = {sym for sym, _ in self.pending}
        else:
            pending = dict(self.pending)
            needed, stack = set(), [s for s in expr.free_symbols if s in pending]
            while stack:
                sym = stack.pop()
                if sym in needed:
                    continue
                needed.add(sym)
                stack.extend(s for s in pending[sym].free_symbols if s in pending)
        if not needed:
            return
        rest = []
        for sym, value in self.pending:
            if sym in needed:
                value = self.guard_expr(value)
                self.full[sym] = value.xreplace(self.full)
                self.statements.append(Assignment(sym.name, value))
            else:
                rest.append((sym, value))
        self.pending = rest

    def new_temp(self, expr: sp.Expr) -> sp.Symbol:
        sym = sp.Symbol(f"tmp{self.counter}")
        self.counter += 1
        self.full[sym] = expr.xreplace(self.full)
        self.statements.append(Assignment(sym.name, expr))
        return sym

    def require(self, value: sp.Expr, relation: str, bound: sp.Expr, status: int,
                message: str, prove: bool = True) -> None:
        """Emit a guard ``value relation bound`` unless proved or already emitted."""
        if not (value.is_Atom or isinstance(value, sp.Symbol)):
            value = self.new_temp(value)
        key = (value, relation, bound)
        if key in self.guarded:
            return
        if prove and _known(_RELATIONS[relation](value.xreplace(self.full), bound)):
            return
        if value.is_number:
            if _known(_RELATIONS[relation](value, bound)):
                return
        self.guarded.add(key)
        cond = _RELATIONS[relation](value, bound, evaluate=False)
        self.statements.append(Guard(cond, status, message))

    def guard_expr(self, expr: sp.Expr) -> sp.Expr:
        """Guard every partial function in expr, innermost first; return the rewritten expr."""
        if expr.is_Atom:
            return expr
        args = [self.guard_expr(a) for a in expr.args]
        if any(a is not b for a, b in zip(args, expr.args)):
            expr = expr.func(*args, evaluate=False)
        conds = _argument_conditions(expr)
        if not conds:
            return expr
        arg = conds[0][0]
        if not (arg.is_Atom or isinstance(arg, sp.Symbol)):
            sym = self.new_temp(arg)
            expr = expr.xreplace({arg: sym})
            conds = [(sym, r, b) for _, r, b in conds]
        what = type(expr).__name__ if not isinstance(expr, sp.Pow) else "pow"
        for value, relation, bound in conds:
            self.require(value, relation, bound, STATUS_ARGUMENT,
                         f"argument of {what} must be {relation} {bound}")
        return expr


def _as_expr(value) -> sp.Expr:
    """sympy objects as they are, Python ints as Integers; never text."""
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return sp.Integer(value)
    raise TypeError(f"a sympy expression is expected, not {type(value).__name__}")


def build_block(outputs: Sequence[tuple[str, sp.Expr]], checks: Sequence[Check] = ()) -> Block:
    """cse the outputs (and the checked expressions) into one Block (on first use).

    ``checks`` come first, in order, each right after the temporaries it needs,
    so that (for instance) a domain check on x > 0 runs before any temporary
    that needs it; then the remaining temporaries, then the outputs.
    """
    outputs = tuple((label, _as_expr(e)) for label, e in outputs)
    checks = tuple(Check(_as_expr(c.expr), c.relation, _as_expr(c.bound), c.status, c.message)
                   for c in checks)
    return Block((outputs, checks))


def _cse_block(outputs: tuple[tuple[str, sp.Expr], ...], checks: tuple[Check, ...]):
    exprs = [c.expr for c in checks] + [e for _, e in outputs]
    names = sp.numbered_symbols("tmp")
    temps, reduced = sp.cse(exprs, symbols=names, order="canonical") if exprs else ([], [])
    b = _Builder(list(temps), len(temps))
    for c, value in zip(checks, reduced[:len(checks)]):
        b.emit_temps_for(value)
        value = b.guard_expr(value)
        b.require(value, c.relation, c.bound, c.status, c.message, prove=False)
    b.emit_temps_for(None)
    outs = []
    for (label, _), value in zip(outputs, reduced[len(checks):]):
        outs.append(Assignment(label, b.guard_expr(value)))
    return tuple(b.statements), tuple(outs)


# --------------------------------------------------------------------------
# Formatters
# --------------------------------------------------------------------------
class Accessors:
    """symbol -> storage text, e.g. {x: 'y[0]', m: 'p[0]', x'': 'z[0]', t: 't'}."""

    def __init__(self, table: dict[sp.Symbol, str]):
        self.table = dict(table)

    def __call__(self, sym: sp.Symbol) -> str:
        if sym in self.table:
            return self.table[sym]
        if sym.name.startswith("tmp") and sym.name[3:].isdigit():
            return sym.name
        raise KeyError(f"no storage for symbol {sym} in generated code")


def _number_text(value: sp.Expr) -> str:
    """A correctly rounded double literal of an exact constant."""
    f = float(sp.N(value, 30))
    text = repr(f)
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text


class CFormatter(C99CodePrinter):
    """C99: doubles, integer powers as products, no M_PI (not in strict C99)."""

    def __init__(self, accessors: Accessors):
        super().__init__()
        self.accessors = accessors
        self.temp_storage: dict[sp.Symbol, str] = {}     # tmpN -> scratch slot (chunks)

    def _print_Symbol(self, expr):
        if expr in self.temp_storage:
            return self.temp_storage[expr]
        return self.accessors(expr)

    _print_Dummy = _print_Symbol          # the slots of loops over cells (cell_loops)

    def _print_NumberSymbol(self, expr):
        return _number_text(expr)

    _print_Pi = _print_Exp1 = _print_EulerGamma = _print_Catalan = _print_GoldenRatio = \
        _print_NumberSymbol

    def _print_Integer(self, expr):
        if abs(int(expr)) < 2 ** 31:
            return str(int(expr))
        return _number_text(expr)

    def _print_Rational(self, expr):
        if abs(expr.p) < 2 ** 31 and expr.q < 2 ** 31:
            return f"{expr.p}.0/{expr.q}.0"
        return _number_text(expr)

    def _print_Float(self, expr):
        return _number_text(expr)

    def _print_DiracDelta(self, expr):
        return "0.0"              # derivative of sign(): zero almost everywhere

    def _print_Pow(self, expr):
        base, e = expr.args
        if e.is_Integer and 1 <= abs(int(e)) <= MAX_MUL_POWER:
            b = self._print(base)
            if not (isinstance(base, sp.Symbol) or (base.is_Number and base >= 0)):
                b = f"({b})"
            prod = "*".join([b] * abs(int(e)))
            # always parenthesised: the printer of Mul puts a Pow after '/' unparenthesised
            return f"({prod})" if e > 0 else f"(1.0/({prod}))"
        if e == sp.S.Half:
            return f"sqrt({self._print(base)})"
        if e == -sp.S.Half:
            return f"(1.0/sqrt({self._print(base)}))"
        if e == sp.Rational(1, 3):
            return f"cbrt({self._print(base)})"
        if e.is_Number:
            return f"pow({self._print(base)}, {_number_text(e)})"
        return f"pow({self._print(base)}, {self._print(e)})"

    def statement_lines(self, block: Block, out_target, status_prefix: str,
                        indent: str = "    ") -> list[str]:
        """Lines of C: ``const double tmpN = ...;``, guards, ``out[k] = ...;``.

        ``out_target`` is an array name or a function of k giving the l-value.
        """
        if isinstance(out_target, str):
            array = out_target
            out_target = lambda k: f"{array}[{k}]"        # noqa: E731
        lines = []
        for s in block.assignments:
            if isinstance(s, Guard):
                lines.append(f"{indent}if (!({self.doprint(s.condition)})) "
                             f"return {status_prefix}{_status_name(s.status)};  /* {_c_comment(s.message)} */")
            else:
                lines.append(f"{indent}const double {s.target} = {self.doprint(s.expr)};")
        for k, o in enumerate(block.outputs):
            lines.append(f"{indent}{out_target(k)} = {self.doprint(o.expr)};  /* {_c_comment(o.target)} */")
        return lines

    def chunked_lines(self, block: Block, out_target, status_prefix: str, helper: str,
                      max_statements: int | None, indent: str = "    ", attribute: str = ""
                      ) -> tuple[list[str], list[str]]:
        """(definitions of static helpers, body lines): ``block`` split into chunks.

        A block of at most ``max_statements`` statements (temporaries, guards and
        outputs), or any block when it is None or 0, is returned as
        ``([], statement_lines(...))``.  Otherwise the statements are split, in
        order, into the fewest chunks of at most ``max_statements`` (of equal
        size up to one), and chunk c becomes ``static int helper{c}(...)`` (or
        ``static void`` without guards) whose parameters are the storage it reads
        (``double t``, ``const double *y``, ...), the arrays it writes
        (``double *dydt``, ...) and, when temporaries cross chunks, the scratch
        array ``w_`` that the body declares on the caller's stack.  Temporaries
        used only in their own chunk stay ``const double tmpN``; those used later
        get a slot of ``w_``, reused once its last user is past.  The body calls
        the helpers in order and returns the first nonzero status: the
        semantics, the order of evaluation and the guards are those of the
        unchunked lines, and the code stays reentrant (no globals).  ``attribute``
        (e.g. a macro expanding to ``__attribute__((noinline))``: an inliner that
        merges the chunks back into one function undoes the split) is put on a
        line of its own before each helper.
        """
        if isinstance(out_target, str):
            array = out_target
            out_target = lambda k: f"{array}[{k}]"        # noqa: E731
        stmts: list[Assignment | Guard] = list(block.assignments) + list(block.outputs)
        n = len(stmts)
        if not max_statements or n <= max_statements:
            return [], self.statement_lines(block, out_target, status_prefix, indent)
        nchunks = -(-n // max_statements)
        size = -(-n // nchunks)
        nassign = len(block.assignments)
        chunk = [i // size for i in range(n)]
        temps = {sp.Symbol(s.target): i for i, s in enumerate(block.assignments)
                 if isinstance(s, Assignment)}
        uses = [(s.expr if isinstance(s, Assignment) else s.condition).free_symbols
                for s in stmts]
        last_use = {sym: chunk[i] for sym, i in temps.items()}
        for i, used in enumerate(uses):
            for sym in used:
                if sym in temps:
                    last_use[sym] = max(last_use[sym], chunk[i])
        # scratch slots for the temporaries that cross chunks, reused when dead
        cross = {sym for sym, i in temps.items() if last_use[sym] > chunk[i]}
        slot: dict[sp.Symbol, int] = {}
        free: list[int] = []                      # a heap: the lowest free slot first
        dying: dict[int, list[int]] = {}          # chunk -> slots whose last user it is
        nslots, current = 0, -1
        for i, s in enumerate(block.assignments):
            sym = sp.Symbol(s.target) if isinstance(s, Assignment) else None
            if sym not in cross:
                continue
            while current < chunk[i]:             # entering chunk current + 1
                for k in dying.pop(current, ()):
                    heapq.heappush(free, k)
                current += 1
            if free:
                slot[sym] = heapq.heappop(free)
            else:
                slot[sym] = nslots
                nslots += 1
            dying.setdefault(last_use[sym], []).append(slot[sym])
        helpers: list[str] = []
        body: list[str] = []
        if nslots:
            body.append(f"{indent}double {SCRATCH}[{nslots}];  /* temporaries shared by the chunks */")
        saved = self.temp_storage
        self.temp_storage = {sym: f"{SCRATCH}[{k}]" for sym, k in slot.items()}
        try:
            for c in range(nchunks):
                idx = range(c * size, min(n, (c + 1) * size))   # chunk[i] == c
                scalars, reads, writes = set(), set(), set()
                lines, guards, scratch = [], False, False
                for i in idx:
                    s = stmts[i]
                    for sym in uses[i]:
                        if sym in temps:
                            scratch = scratch or sym in slot
                            continue
                        text = self.accessors(sym)
                        base = re.match(r"[A-Za-z_]\w*", text).group(0)
                        (reads if text[len(base):].lstrip().startswith("[") else scalars).add(base)
                    if isinstance(s, Guard):
                        guards = True
                        lines.append(f"{indent}if (!({self.doprint(s.condition)})) "
                                     f"return {status_prefix}{_status_name(s.status)};  "
                                     f"/* {_c_comment(s.message)} */")
                    elif i < nassign:
                        sym = sp.Symbol(s.target)
                        if sym in slot:
                            scratch = True
                            lines.append(f"{indent}{SCRATCH}[{slot[sym]}] = {self.doprint(s.expr)};"
                                         f"  /* {s.target} */")
                        else:
                            lines.append(f"{indent}const double {s.target} = {self.doprint(s.expr)};")
                    else:
                        target = out_target(i - nassign)
                        writes.add(re.match(r"[A-Za-z_]\w*", target).group(0))
                        lines.append(f"{indent}{target} = {self.doprint(s.expr)};  "
                                     f"/* {_c_comment(s.target)} */")
                params = [f"double {b}" for b in sorted(scalars)]
                params += [f"const double *{b}" for b in sorted(reads - writes)]
                params += [f"double *{b}" for b in sorted(writes)]
                args = sorted(scalars) + sorted(reads - writes) + sorted(writes)
                if scratch:
                    params.append(f"double *{SCRATCH}")
                    args.append(SCRATCH)
                kind = "int" if guards else "void"
                fname = f"{helper}{c}"
                helpers.append("\n".join(
                    [f"/* statements {idx[0] + 1}-{idx[-1] + 1} of {n} */",
                     *([attribute] if attribute else []),
                     f"static {kind} {fname}({', '.join(params) or 'void'})", "{",
                     *lines, *([f"{indent}return {status_prefix}OK;"] if guards else []),
                     "}"]) + "\n")
                call = f"{fname}({', '.join(args)})"
                if guards:
                    body.append(f"{indent}{{ const int s_ = {call}; "
                                f"if (s_ != {status_prefix}OK) return s_; }}")
                else:
                    body.append(f"{indent}{call};")
        finally:
            self.temp_storage = saved
        return helpers, body


SCRATCH = "w_"       # the scratch array of chunked bodies (see CFormatter.chunked_lines)


class NumpyFormatter(NumPyPrinter):
    """numpy: every operation elementwise, so inputs may be batches of shape (N,)."""

    def __init__(self, accessors: Accessors):
        super().__init__({"fully_qualified_modules": True, "standard": "python3"})
        self.accessors = accessors

    def _print_Symbol(self, expr):
        return self.accessors(expr)

    _print_Dummy = _print_Symbol          # the slots of runs over cells (cell_loops)

    def _print_NumberSymbol(self, expr):
        return _number_text(expr)

    _print_Pi = _print_Exp1 = _print_EulerGamma = _print_Catalan = _print_GoldenRatio = \
        _print_NumberSymbol

    def _print_Rational(self, expr):
        return f"({self._print_Integer(sp.Integer(expr.p))}/{self._print_Integer(sp.Integer(expr.q))})"

    def _print_Integer(self, expr):
        if abs(int(expr)) < 2 ** 53:
            return str(int(expr))
        return _number_text(expr)          # a Python int beyond int64 makes object arrays

    def _print_DiracDelta(self, expr):
        return "0.0"              # derivative of sign(): zero almost everywhere

    def _print_Float(self, expr):
        return _number_text(expr)

    def statement_lines(self, block: Block, out_target, indent: str = "    ") -> list[str]:
        """Lines of Python; ``out_target(k)`` is the text assigned for output k."""
        lines = []
        for s in block.assignments:
            if isinstance(s, Guard):
                lines.append(f"{indent}_flag(status, {self.doprint(s.condition)}, "
                             f"{_status_name(s.status)})  # {s.message}")
            else:
                lines.append(f"{indent}{s.target} = {self.doprint(s.expr)}")
        for k, o in enumerate(block.outputs):
            lines.append(f"{indent}{out_target(k)} = {self.doprint(o.expr)}  # {o.target}")
        return lines


    def cell_lines(self, block: Block, out_text: str, count: int, prefix: str,
                   indent: str = "    ", accumulate: bool = False) -> list[str]:
        """Lines of Python computing every cell of a run at once: the block's slots
        are read as arrays of shape (count, N) (``self.accessors`` holds their
        slices), its temporaries are named ``prefix + tmpK``, its one output is
        assigned to the slice ``out_text`` (with ``accumulate``: its sum over the
        cells is added to ``out_text``; a block of checks only has no output), and a
        guard holds when it holds in every cell (a condition free of the slots
        broadcasts)."""
        saved = self.accessors
        names = {sp.Symbol(a.target): prefix + a.target for a in block.assignments
                 if isinstance(a, Assignment)}
        self.accessors = Accessors({**saved.table, **names})
        try:
            lines = []
            for s in block.assignments:
                if isinstance(s, Guard):
                    lines.append(f"{indent}_flag(status, numpy.broadcast_to("
                                 f"{self.doprint(s.condition)}, ({count},) + status.shape)"
                                 f".all(axis=0), {_status_name(s.status)})  # {s.message}")
                else:
                    lines.append(f"{indent}{prefix}{s.target} = {self.doprint(s.expr)}")
            if not block.outputs:                 # checks only (a domain)
                return lines
            (o,) = block.outputs
            if accumulate:
                lines.append(f"{indent}{out_text} += numpy.broadcast_to({self.doprint(o.expr)}, "
                             f"({count},) + status.shape).sum(axis=0)  # {o.target}")
            else:
                lines.append(f"{indent}{out_text} = {self.doprint(o.expr)}  # {o.target}")
            return lines
        finally:
            self.accessors = saved


def _c_comment(s: str) -> str:
    return s.replace("*/", "* /").encode("ascii", "backslashreplace").decode("ascii")


def _status_name(code: int) -> str:
    return next(n for n, c in STATUS_NAMES if c == code)
