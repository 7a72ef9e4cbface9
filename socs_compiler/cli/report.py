"""Readable text (and LaTeX) of the IRs, as printed by ``socs check``."""

from __future__ import annotations

import sympy as sp

from ..analysis.reduction import report_lines as reduction_lines
from ..analysis.structure import report_lines as structure_lines
from ..analysis.thermodynamics import report_lines as thermodynamics_lines
from ..driver import Compilation
from ..runtime.elision import listed


def _s(expr) -> str:
    return sp.sstr(expr, order="none")


def _latex(expr) -> str:
    return sp.latex(expr)


# a report of a long chain lists the first and last of its items (--full: every one)
MATRIX_MAX = 40                 # unknowns of a signature matrix printed in full
SECTION_MAX = 60                # lines (with their sub-lines) of one section printed in full
LINE_MAX = 2000                 # characters of one line printed in full


def _shortened_line(line: str) -> str:
    """A long comma-separated list cut as ``elision.listed`` cuts it; then a line of more
    than LINE_MAX characters (a sum of thousands of terms): its start and its end."""
    head, sep, body = line.partition(": ")
    if not sep:
        head, body = "", line
    line = head + sep + listed(body.split(", "))
    if len(line) > LINE_MAX:
        cut, tail = line.rfind(" ", 0, 1200), line.find(" ", len(line) - 300)
        cut = cut if cut > 0 else 1200
        tail = tail if tail > 0 else len(line) - 300
        line = f"{line[:cut]} ... ({tail - cut} characters more) ...{line[tail:]}"
    return line


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def _shortened(lines: list[str], first: int = 0, end: int | None = None) -> list[str]:
    """lines[first:end] with every section of more than SECTION_MAX items (a line with
    the deeper-indented lines under it) cut to its first 30 and last 10 items."""
    end = len(lines) if end is None else end
    out: list[str] = []
    k = first
    while k < end:
        level = _indent(lines[k])
        items = []                                  # [start, stop) of each item at this level
        while k < end and _indent(lines[k]) == level:
            j = k + 1
            while j < end and _indent(lines[j]) > level:
                j += 1
            items.append((k, j))
            k = j
        shown = items if len(items) <= SECTION_MAX else items[:30] + [None] + items[-10:]
        for item in shown:
            if item is None:
                out.append(" " * level + f"... ({len(items) - 40} more; socs check --full "
                           "prints every one)")
                continue
            a, b = item
            out.append(_shortened_line(lines[a]))
            out.extend(_shortened(lines, a + 1, b))
        if k < end and _indent(lines[k]) < level:
            out.extend(_shortened(lines, k, end))
            break
    return out


def check_report(comp: Compilation, latex: bool = False, full: bool = False) -> str:
    """What ``socs check`` prints.  A large model's long lists and sections show their
    first and last items, and its signature matrix its size only, unless ``full``."""
    lines = _report(comp, latex, full)
    return "\n".join(lines if full else _shortened(lines))


def _report(comp: Compilation, latex: bool, full: bool) -> list[str]:
    m = comp.model
    jet = m.jet
    out = [f"{m.name}: {m.description or ''}".rstrip(": ")]
    for group, title in (("M", "mechanical"), ("T", "thermodynamic")):
        coords = m.group(group)
        if coords:
            shown = ", ".join((c.domain.text(c.name) if c.domain else c.name)
                              + (f" [{c.unit}]" if c.unit else "") for c in coords)
            out.append(f"  coordinates {group} ({title}): {shown}")
    if m.parameters:
        out.append("  parameters: " + ", ".join(
            f"{p.name} = {_s(p.default)}" + (f" [{p.unit}]" if p.unit else "")
            for p in m.parameters))
    if m.time_unit is not None:
        out.append(f"  time [{m.time_unit}]")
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
        if v.multipliers:
            out.append(f"    in multiplier form ({len(v.multipliers)} row"
                       f"{'s' * (len(v.multipliers) != 1)} over coupled mechanical coordinates): "
                       "EL + sum of λ_k times row k = 0, the multipliers "
                       + ", ".join(mu.name for mu in v.multipliers) + " unknowns")
        if v.projected and v.multipliers:
            out.append("  Lagrange-d'Alembert equations, projected N^T EL = 0 or with "
                       "multipliers (eq. glde):")
        elif v.projected:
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
        out.extend(structure_lines(comp.structure, None if full else MATRIX_MAX))
    if comp.reduction is not None:
        out.extend(reduction_lines(comp.reduction, latex=latex))
    if comp.thermodynamics is not None:
        out.extend(thermodynamics_lines(comp.thermodynamics))
    return out
