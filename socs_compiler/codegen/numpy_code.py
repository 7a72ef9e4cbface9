"""The numpy target: the bodies of NAME.py's functions, runs of cells on array slices.

:func:`numpy_context` prints every function's :class:`~.expression_ir.Block`
with the numpy formatter (the runs of repeated cells of a chain computed for
every cell at once on strided slices) and returns the template variables of
``model.py.j2`` that are numpy's alone.
"""

from __future__ import annotations

import itertools
import json

import sympy as sp

from ..diagnostics import working_on
from .cell_loops import Run, Slot, cell_checks, check_runs, find_runs, split_sums
from .dae_form import build_dae_form, dae_numpy_context
from .expression_ir import Accessors, Block, build_block
from .functions import Functions, Layout, phase_accessors
from .numpy_formatter import NumpyFormatter
from .value_jacobian import ValueJacobian


def numpy_cell_runs(block: Block, target, flat, fmt: NumpyFormatter, serial):
    """(the block of the outputs left as they are, their targets, the lines of the runs)
    for the numpy module, None without runs.  A run of repeated outputs (the cells
    of a chain, found as for the C loops) is one vectorised statement group: every
    element a slot reads is a strided slice of its array, shape (count, N), and
    the results go to a strided slice of ``view``, the output array flattened to
    (size, N) (``flat`` = (array, k -> flat index of output k in it))."""
    outputs, checks = block.source
    array, index = flat
    view = f"{array}_flat"
    items = [(view, index(k), e) for k, (_, e) in enumerate(outputs)]
    runs, rest = find_runs(items, fmt.accessors) if items else ([], [])
    tfun = (lambda k: f"{target}[{k}]") if isinstance(target, str) else target
    # sums over the cells (a total energy, a total entropy): their repeated terms are
    # summed over slices after the rest of the sum is assigned, as the C loops do
    outputs, sums = split_sums(outputs, rest, fmt)
    # only runs whose checks share one status: a state that fails several of them gets
    # that status whichever fails first, so numpy may test them in any order (as the C)
    cell_check_runs = [r for r in check_runs(checks, fmt)
                  if len({checks[r.start + k].status for k in range(r.period)}) == 1]
    if not runs and not sums and not cell_check_runs:
        return None
    lines = []
    if runs:
        lines.append(f"    {view} = {array}.reshape(-1, {array}.shape[-1])   # a view: runs of cells")
    def run_lines(r: Run, label: str, out: str, accumulate: bool = False) -> list[str]:
        slots = {sl.symbol: _numpy_slice(sl, r.count) for sl in r.slots}
        cell_fmt = NumpyFormatter(Accessors({**fmt.accessors.table, **slots}))
        return cell_fmt.cell_lines(build_block([(label, r.template)]), out, r.count,
                                   f"v{next(serial)}_", accumulate=accumulate)

    # the checks of repeated cells (a domain x_i > 0 for every cell): one test on slices,
    # after the other checks, as the C loops come after the unrolled checks
    for r in cell_check_runs:
        slots = {sl.symbol: _numpy_slice(sl, r.count) for sl in r.slots}
        cell_fmt = NumpyFormatter(Accessors({**fmt.accessors.table, **slots}))
        lines += cell_fmt.cell_lines(build_block([], cell_checks(r, checks)), "", r.count,
                                     f"v{next(serial)}_")
    in_runs = {r.start + i for r in cell_check_runs for i in range(r.count * r.period)}
    checks = [c for i, c in enumerate(checks) if i not in in_runs]

    for r in runs:
        lines += run_lines(r, outputs[r.members[0]][0] + f", for c_ = 0..{r.count - 1}",
                           _numpy_slice(Slot(sp.Dummy(), view, r.base, r.stride), r.count))
    for k, term_runs in sums:
        for r in term_runs:
            lines += run_lines(r, outputs[k][0] + f", its terms for c_ = 0..{r.count - 1}",
                               tfun(k), accumulate=True)
    rest_block = build_block([outputs[k] for k in rest], checks)
    return rest_block, (lambda k: tfun(rest[k])), lines


def _numpy_slice(slot: Slot, count: int) -> str:
    """array[base + stride*c] for c = 0..count-1 as numpy indexing (a view when the
    stride is positive)."""
    if slot.stride == 0:
        return f"{slot.array}[{slot.base}]"
    if slot.stride > 0:
        stop = slot.base + slot.stride * (count - 1) + 1
        step = "" if slot.stride == 1 else f":{slot.stride}"
        return f"{slot.array}[{slot.base}:{stop}{step}]"
    return f"{slot.array}[{slot.base} + ({slot.stride}) * numpy.arange({count})]"


# --------------------------------------------------------------------------
# the bodies of NAME.py
# --------------------------------------------------------------------------
class NumpyBodies:
    """Prints blocks as numpy lines; the temporaries of the cell runs are numbered in
    the order the bodies are printed: print in NAME.py's order."""

    def __init__(self, layout: Layout, roll_cells: bool):
        self.fmt = NumpyFormatter(layout.accessors())
        self.fmt_q = NumpyFormatter(phase_accessors(layout))   # functions of (q, q', q'')
        self.roll_cells = roll_cells
        self.run_serial = itertools.count()

    def lines(self, block: Block, target, flat=None, phase: bool = False) -> list[str]:
        """numpy lines of block; with ``flat`` = (view, k -> flat index) the runs of
        repeated outputs (the cells of a chain) are computed for every cell at once
        through ``view``, a flat view of the output array (see numpy_cell_runs)."""
        fmt = self.fmt_q if phase else self.fmt
        rolled = (numpy_cell_runs(block, target, flat, fmt, self.run_serial)
                  if self.roll_cells and flat is not None else None)
        if rolled is None:
            return fmt.statement_lines(block, target)
        rest_block, rest_target, lines = rolled
        return fmt.statement_lines(rest_block, rest_target) + lines


def _value_jacobian(body: NumpyBodies, vj: ValueJacobian, ny: int, nz: int, npar: int) -> dict:
    """The body of one value Jacobian into out (rows, NY + NP + NZ, N): d/dy, d/dp at fixed
    z, then de/dz (one array: one flat view for the runs of cells)."""
    w = ny + npar + nz

    def at(r, c):
        return (f"out[{r}, {c}]", r * w + c)

    def where(k):
        return vj.target(k, lambda i: at(i // ny, i % ny),
                         lambda i: at(i // npar, ny + i % npar),
                         lambda rj: at(rj[0], ny + npar + rj[1]))

    return {"values": body.lines(vj.values, lambda k: where(k)[0], ("out", lambda k: where(k)[1])),
            "dz": bool(vj.dz_index), "needs_z": vj.needs_z}


def numpy_context(fns: Functions, layout: Layout, *, roll_cells: bool) -> dict:
    """The template variables of NAME.py: the bodies of its functions."""
    working_on("the numpy code (NAME.py)")
    ny, nz = len(layout.states), len(layout.highest)
    nsocs, nq = len(layout.eom.socs_residual), len(layout.eom.jet.names)
    body = NumpyBodies(layout, roll_cells)
    out = ("out", int)
    a_index = fns.a_index
    all_closed = fns.c_jac_values is not None        # every z_j has a closed form
    r_rows = fns.r_csc[1]
    r_cols = [i for i in range(ny) for _ in range(fns.r_csc[0][i], fns.r_csc[0][i + 1])]
    rj_index, sj_index, ij_index = fns.residual_jac_index, fns.socs_jac_index, fns.init_jac_index
    ctx = {}
    if all_closed:
        # every z_j in closed form: the numpy module computes them as NAME.c does, cell
        # runs on slices, with no NZ x NZ solve per state (1 s per rhs at N = 1000)
        assert fns.c_zsolve_targets == tuple(f"z[{j}]" for j in range(nz))
        ctx["py_z"] = body.lines(fns.c_zsolve, lambda k: f"z[{k}]", ("z", int))
    else:
        ctx["py_z"] = body.lines(fns.zsolve, lambda k: (
            f"A[:, {a_index[k] // nz}, {a_index[k] % nz}]" if k < len(a_index)
            else f"b[{k - len(a_index)}]"))
    ctx["py_domain"] = body.lines(fns.domain, None, ("unused", int))
    ctx["py_rhs"] = body.lines(fns.rhs, lambda k: f"out[{k}]", out)
    ctx["py_jac"] = (None if all_closed else
                     body.lines(fns.jac, lambda k: f"R[{r_rows[k]}, {r_cols[k]}]",
                                ("R", lambda k: r_rows[k] * ny + r_cols[k])))
    ctx["py_jac_values"] = (body.lines(fns.c_jac_values, lambda k: f"values[{k}]", ("values", int))
                            if all_closed else None)
    ctx["py_coordinates"] = body.lines(fns.coordinates, lambda k: f"out[{k}]", out)
    ctx["py_invariants"] = body.lines(fns.invariants, lambda k: f"out[{k}]", out)
    ctx["py_outputs"] = body.lines(fns.outputs, lambda k: f"out[{k}]", out)
    ctx["py_residual"] = body.lines(fns.residual, lambda k: f"out[{k}]", out)
    ctx["py_residual_jac"] = body.lines(
        fns.residual_jac, lambda k: f"out[{rj_index[k][0] * ny + rj_index[k][1]}, {rj_index[k][2]}]",
        ("out", lambda k: (rj_index[k][0] * ny + rj_index[k][1]) * ny + rj_index[k][2]))
    ctx["py_domain_q"] = body.lines(fns.domain_q, None, ("unused", int), phase=True)
    ctx["py_init_jac"] = body.lines(fns.init_jac, lambda k: f"out[{ij_index[k]}]",
                                    ("out", lambda k: ij_index[k]))
    ctx["py_socs_residual"] = body.lines(fns.socs_residual, lambda k: f"out[{k}]", out, phase=True)
    ctx["py_socs_jac"] = body.lines(
        fns.socs_jac,
        lambda k: f"out[{sj_index[k][0] * nsocs + sj_index[k][1]}, {sj_index[k][2]}]",
        ("out", lambda k: (sj_index[k][0] * nsocs + sj_index[k][1]) * nq + sj_index[k][2]),
        phase=True)
    mrows = fns.multiplier_rows
    if mrows is not None:
        ctx["py_socs_V"] = body.lines(mrows.V, lambda k: f"V[{mrows.V_index[k]}]", phase=True)
        ctx["py_socs_dV"] = body.lines(
            mrows.dV, lambda k: (f"out[{(mrows.dV_index[k][0] * mrows.count + mrows.dV_index[k][1]) * nq + mrows.dV_index[k][2]}, "
                                 f"{mrows.dV_index[k][3]}]"), phase=True)
    # NAME_jac_p, printed last (the numbering of the other bodies' runs stays)
    jp, npar = fns.jac_p, len(layout.params)
    if all_closed:
        ci = jp.closed_index
        ctx["py_jac_p"] = body.lines(jp.closed_values,
                                     lambda k: f"out[{ci[k] // npar}, {ci[k] % npar}]",
                                     ("out", lambda k: ci[k]))
    else:
        ri = jp.rp_index
        ctx["py_jac_p"] = body.lines(jp.rp, lambda k: f"Rp[{ri[k][0]}, {ri[k][1]}]",
                                     ("Rp", lambda k: ri[k][0] * npar + ri[k][1]))
    # NAME_invariants_jac (init_jac's dr/dy entries), printed after jac_p for the same reason
    ii = fns.invariants_jac_index
    ctx["py_invariants_jac"] = body.lines(fns.invariants_jac,
                                          lambda k: f"out[{ii[k] // ny}, {ii[k] % ny}]",
                                          ("out", lambda k: ii[k]))
    # NAME_outputs_jac, NAME_coordinates_jac (in "out" (rows, NY + NP, N): d/dy, then d/dp)
    ctx["py_outputs_jac"] = _value_jacobian(body, fns.outputs_jac, ny, nz, npar)
    ctx["py_coordinates_jac"] = _value_jacobian(body, fns.coordinates_jac, ny, nz, npar)
    ctx["z_rows"] = [r for r, _ in sorted(fns.zrow, key=lambda rj: rj[1])]
    # the DAE form's bodies (none where NW = 0), printed last for the same reason
    dae = build_dae_form(fns, layout)
    ctx.update(dae_numpy_context(dae, fns, body))
    ctx["dae_names"] = list(dae.names)
    ctx["py_names"] = lambda names: "(" + "".join(json.dumps(n, ensure_ascii=False) + ", "
                                                  for n in names) + ")"
    return ctx
