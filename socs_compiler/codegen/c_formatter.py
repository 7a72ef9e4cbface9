"""The C99 formatter of the expression IR: a Block as C statements.

Doubles throughout, integer powers as products, no ``M_PI`` (not in strict
C99); a guard is an ``if`` that returns its status; long bodies are split
into static helpers (:meth:`CFormatter.chunked_lines`) and repeated cells are
printed as loops (:meth:`CFormatter.cell_lines`).
"""

from __future__ import annotations

import heapq
import re

import sympy as sp
from sympy.printing.c import C99CodePrinter

from .escape import c_comment, check_constants, double_literal, not_a_double
from .expression_ir import SCRATCH, Accessors, Assignment, Block, Guard, status_name
from .generated import EmitError

MAX_MUL_POWER = 6              # x**n, |n| <= this, is printed as repeated multiplication


class CFormatter(C99CodePrinter):
    """C99: doubles, integer powers as products, no M_PI (not in strict C99)."""

    # no math.h macros (M_LN10 for log(10), M_PI_2 for pi/2, M_SQRT2, ...): strict C99 has none
    math_macros: dict = {}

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
        return double_literal(expr)

    _print_Pi = _print_Exp1 = _print_EulerGamma = _print_Catalan = _print_GoldenRatio = \
        _print_NumberSymbol

    def _print_Integer(self, expr):
        if abs(int(expr)) < 2 ** 31:
            return str(int(expr))
        return double_literal(expr)

    def _print_Rational(self, expr):
        if abs(expr.p) < 2 ** 31 and expr.q < 2 ** 31:
            return f"{expr.p}.0/{expr.q}.0"
        return double_literal(expr)

    def _print_Float(self, expr):
        return double_literal(expr)

    def _print_DiracDelta(self, expr):
        return "0.0"              # derivative of sign(): zero almost everywhere

    def doprint(self, expr, assign_to=None):
        check_constants(expr)                 # no inf, nan or complex constant reaches the code
        return super().doprint(expr, assign_to)

    def _print_not_a_double(self, expr):
        raise EmitError(not_a_double(expr))   # C99 would print I, INFINITY or NAN: never

    _print_ImaginaryUnit = _print_Infinity = _print_NegativeInfinity = _print_ComplexInfinity = \
        _print_NaN = _print_not_a_double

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
            return f"pow({self._print(base)}, {double_literal(e)})"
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
                             f"return {status_prefix}{status_name(s.status)};  /* {c_comment(s.message)} */")
            else:
                lines.append(f"{indent}const double {s.target} = {self.doprint(s.expr)};")
        for k, o in enumerate(block.outputs):
            lines.append(f"{indent}{out_target(k)} = {self.doprint(o.expr)};  /* {c_comment(o.target)} */")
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
                                     f"return {status_prefix}{status_name(s.status)};  "
                                     f"/* {c_comment(s.message)} */")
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
                                     f"/* {c_comment(s.target)} */")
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
