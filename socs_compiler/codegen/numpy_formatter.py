"""The numpy formatter of the expression IR: a Block as vectorised numpy statements.

Every value is an array over a batch of states (the last axis); a guard
marks the columns where it fails with its status instead of branching.
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from .escape import check_constants, double_literal, not_a_double
from .expression_ir import Accessors, Assignment, Block, Guard, status_name
from .generated import EmitError


class NumpyFormatter(NumPyPrinter):
    """numpy: every operation elementwise, so inputs may be batches of shape (N,)."""

    def __init__(self, accessors: Accessors):
        super().__init__({"fully_qualified_modules": True, "standard": "python3"})
        self.accessors = accessors

    def _print_Symbol(self, expr):
        return self.accessors(expr)

    _print_Dummy = _print_Symbol          # the slots of runs over cells (cell_loops)

    def _print_NumberSymbol(self, expr):
        return double_literal(expr)

    _print_Pi = _print_Exp1 = _print_EulerGamma = _print_Catalan = _print_GoldenRatio = \
        _print_NumberSymbol

    def _print_Rational(self, expr):
        return f"({self._print_Integer(sp.Integer(expr.p))}/{self._print_Integer(sp.Integer(expr.q))})"

    def _print_Integer(self, expr):
        if abs(int(expr)) < 2 ** 53:
            return str(int(expr))
        return double_literal(expr)          # a Python int beyond int64 makes object arrays

    def _print_DiracDelta(self, expr):
        return "0.0"              # derivative of sign(): zero almost everywhere

    def doprint(self, expr, assign_to=None):
        check_constants(expr)                 # no inf, nan or complex constant reaches the code
        return super().doprint(expr, assign_to)

    def _print_not_a_double(self, expr):
        raise EmitError(not_a_double(expr))   # 1j, numpy.inf, numpy.nan: never in a model

    _print_ImaginaryUnit = _print_Infinity = _print_NegativeInfinity = _print_ComplexInfinity = \
        _print_NaN = _print_not_a_double

    def _print_Float(self, expr):
        return double_literal(expr)

    def statement_lines(self, block: Block, out_target, indent: str = "    ") -> list[str]:
        """Lines of Python; ``out_target(k)`` is the text assigned for output k."""
        lines = []
        for s in block.assignments:
            if isinstance(s, Guard):
                lines.append(f"{indent}_flag(status, {self.doprint(s.condition)}, "
                             f"{status_name(s.status)})  # {s.message}")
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
                                 f".all(axis=0), {status_name(s.status)})  # {s.message}")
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
