"""The SOCS IR printed back as a hand-written .socs spec (``socs check --expand``).

A spec in thermodynamic form (subsystems, forces, heat) becomes the triple
(L, C_K, C_V) it stands for, written in the plain language of
docs/spec-language.md; that text parses into the same triple, so a user can
read, keep or edit what the compiler built.
"""

from __future__ import annotations

import re

import sympy as sp
from sympy.printing.str import StrPrinter

from .socs import SOCS

_LABEL = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class _SpecPrinter(StrPrinter):
    """sympy's str printer with the spelling of the spec language's function names."""

    def _print_Abs(self, expr):
        return f"abs({self._print(expr.args[0])})"

    def _print_Exp1(self, expr):
        return "exp(1)"


def expression_text(expr: sp.Expr) -> str:
    return _SpecPrinter({"order": "none"}).doprint(expr)


def _desc(text: str | None) -> str:
    return f'  "{text}"' if text else ""


def _unit(x) -> str:
    return f" [{x.unit}]" if getattr(x, "unit", None) else ""


def _domain(c) -> str:
    return f" {c.domain.relation} {expression_text(c.domain.bound)}" if c.domain else ""


def spec_text(socs: SOCS) -> str:
    """A spec whose model is ``socs`` (definitions inlined, subsystems expanded)."""
    out = [f'system {socs.name}' + (f' "{socs.description}"' if socs.description else ""), ""]
    if socs.time_unit is not None:
        out += [f"time [{socs.time_unit}]", ""]
    for group in ("M", "T"):
        coords = socs.group(group)
        if coords:
            out.append(f"coordinates {group}:")
            out += [f"    {c.name}{_domain(c)}{_unit(c)}{_desc(c.description)}" for c in coords]
            out.append("")
    if socs.parameters:
        out.append("parameters:")
        out += [f"    {p.name}{_domain(p)} = {expression_text(p.default)}{_unit(p)}{_desc(p.description)}"
                for p in socs.parameters]
        out.append("")
    out += ["lagrangian:", f"    L = {expression_text(socs.lagrangian)}", ""]
    for title, eqs in (("kinematic", socs.kinematic), ("variational", socs.variational)):
        if eqs:
            out.append(f"{title}:")
            for e in eqs:
                label = f"{e.label}: " if _LABEL.match(e.label) else ""
                out.append(f"    {label}{expression_text(e.lhs)} = {expression_text(e.rhs)}")
            out.append("")
    if socs.initial:
        out.append("initial:")
        out += [f"    {v.key} = {expression_text(v.value)}" for v in socs.initial]
        out.append("")
    if socs.outputs:
        out.append("outputs:")
        out += [f"    {o.name} = {expression_text(o.expr)}{_unit(o)}{_desc(o.description)}"
                for o in socs.outputs]
        out.append("")
    return "\n".join(out)


__all__ = ["expression_text", "spec_text"]
