"""Readable text (and LaTeX) of the IRs, as printed by ``socs check``."""

from __future__ import annotations

import sympy as sp

from .driver import Compilation
from .reduction import report_lines as reduction_lines
from .structure import report_lines as structure_lines
from .thermodynamics import report_lines as thermodynamics_lines


def _s(expr) -> str:
    return sp.sstr(expr, order="none")


def _latex(expr) -> str:
    return sp.latex(expr)


def check_report(comp: Compilation, latex: bool = False) -> str:
    m = comp.model
    jet = m.jet
    out = [f"{m.name}: {m.description or ''}".rstrip(": ")]
    for group, title in (("M", "mechanical"), ("T", "thermodynamic")):
        coords = m.group(group)
        if coords:
            shown = ", ".join(c.domain.text(c.name) if c.domain else c.name for c in coords)
            out.append(f"  coordinates {group} ({title}): {shown}")
    if m.parameters:
        out.append("  parameters: " + ", ".join(
            f"{p.name} = {_s(p.default)}" for p in m.parameters))
    out.append(f"  Lagrangian: L = {_s(m.lagrangian)}")
    if m.kinematic:
        out.append(f"  kinematic constraints C_K ({len(m.kinematic)}):")
        by_order: dict[int, list] = {}
        for e in m.kinematic:
            by_order.setdefault(jet.max_order(e.residual), []).append(e)
        for order in sorted(by_order):
            out.append(f"    order {order}:")
            for e in by_order[order]:
                out.append(f"      {e.label}: {e.text()}")
    else:
        out.append("  kinematic constraints C_K: none")
    v = comp.variational
    if v is not None:
        n = len(jet.names)
        out.append(f"  variational constraints C_V: {len(m.variational)} equation"
                   f"{'s' * (len(m.variational) != 1)}, generic rank {v.rank}; "
                   f"null space of dimension {n - v.rank}")
        if v.rank_drop:
            out.append("    rank drops where " + " or ".join(f"{_s(f)} = 0" for f in v.rank_drop))
        if v.projected:
            out.append("  projected Lagrange-d'Alembert equations N^T EL = 0 (eq. glde):")
            for p in v.projected:
                note = ""
                if p.cancelled_factors:
                    note = "   [cancelled nonzero factor " + _s(sp.Mul(*p.cancelled_factors)) + "]"
                out.append(f"    {p.label}: {_s(p.residual)} = 0{note}")
                if latex:
                    out.append(f"      LaTeX: {_latex(p.residual)} = 0")
        else:
            out.append("  projected Lagrange-d'Alembert equations: none (every variation vanishes; "
                       "the motion comes from C_K alone)")
    if comp.structure is not None:
        out.extend(structure_lines(comp.structure))
    if comp.reduction is not None:
        out.extend(reduction_lines(comp.reduction, latex=latex))
    if comp.thermodynamics is not None:
        out.extend(thermodynamics_lines(comp.thermodynamics))
    return "\n".join(out)
