"""Code generation: EquationsOfMotion -> standalone C99 and numpy.

Stage ``emit``: :class:`~socs_compiler.analysis.reduction.EquationsOfMotion` ->
:class:`~socs_compiler.codegen.generated.GeneratedModel`, the text of
``NAME.h``, ``NAME.c``, ``NAME.py`` and ``NAME.json``.  Python builds the
expressions once (one :class:`~socs_compiler.codegen.expression_ir.Block` per
function, :mod:`~socs_compiler.codegen.functions`); each target prints them
(:mod:`~socs_compiler.codegen.c_code`, :mod:`~socs_compiler.codegen.numpy_code`,
:mod:`~socs_compiler.codegen.metadata`) and the Jinja2 templates in
``templates/`` lay the files out.
:func:`socs_compiler.runtime.output.write_model` writes ``DIR/NAME/``.

Storage (the ABI, also documented in the generated header):

* ``y[NY]``  the state of the first-order ODE y' = f(t, y), ``eom.states``;
* ``p[NP]``  the parameters, in the order of the spec;
* ``z[NZ]``  the highest derivatives, solving A(t, y) z = b(t, y) (internal);
* ``q[NQ]``, ``qd[NQ]`` every coordinate and its velocity, in the spec's order.

The rhs Jacobian is J = ∂f/∂y.  Chain rows u^(k)' = u^(k+1) have one unit
entry; the rows of the highest derivatives are A^{-1}(∂b/∂y - (∂A/∂y) z), with
the LU factors of A (a symbolic inverse is never differentiated).  A and b
are used even when A is triangular: the reduction's explicit A^{-1} b is
cancel()ed, which can make it far larger than A and b.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

import sympy as sp

from .. import __version__
from ..analysis.reduction import EquationsOfMotion
from .abi_doc import ABI_VERSION, function_statuses, status_table
from .c_code import c_context
from .escape import c_comment, double_literal, index_macros, python_docstring
from .expression_ir import STATUS_NAMES, STATUS_NONFINITE
from .functions import Layout, build_functions, check_symbols, jacobian_csc, output_list
from .generated import EmitError, GeneratedModel
from .initial_values import default_initial_state
from .metadata import model_metadata
from ..frontend.units import unit_table
from .normal_equations import normal_equations
from .numpy_code import numpy_context
from .templates import template_dir

# C function bodies of more statements are split into static helpers of at most
# this many (huge straight-line functions make C compilers slow or exhaust memory)
CHUNK_STATEMENTS = 200


# --------------------------------------------------------------------------
# Templates
# --------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _environment():
    """One Jinja2 environment per process: it keeps the compiled templates (compiling
    NAME.c's template took about 0.3 s, once per emit with a new environment)."""
    import jinja2
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_dir())),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              trim_blocks=True, lstrip_blocks=True, autoescape=False)


def emit(eom: EquationsOfMotion, source_text: str | None = None, *,
         chunk_statements: int | None = CHUNK_STATEMENTS, roll_cells: bool = True
         ) -> GeneratedModel:
    """Stage ``emit``: the C header and source, the numpy module and the metadata.

    ``chunk_statements`` bounds the size of the generated C functions: a body of
    more statements (temporaries, guards, outputs) is split into static helpers
    of at most that many (see :meth:`CFormatter.chunked_lines`); None or 0
    never splits.  ``roll_cells`` prints runs of repeated outputs (the cells of a
    chain) as loops (:mod:`socs_compiler.codegen.cell_loops`); the numbers
    computed do not depend on either.
    """
    socs = eom.socs
    name = socs.name
    prefix = name                                     # exported symbols: NAME_...
    jet = eom.jet
    layout = Layout(eom, jet, tuple(eom.states), tuple(eom.highest), socs.parameter_symbols)
    fns = build_functions(eom, layout)
    check_symbols(fns, layout)
    ny, nz, nq, npar = len(layout.states), len(layout.highest), len(jet.names), len(layout.params)
    outputs = output_list(eom)
    nout, ninv = len(outputs), len(eom.invariants)
    init = default_initial_state(eom)
    defaults = socs.parameter_defaults()
    jac_csc = jacobian_csc(ny, fns.sparsity, fns.chain, fns.zrow)
    normal = normal_equations(ny, nq, nz, ninv, fns.init_jac_index, fns.zrow, jac_csc)
    normal_tables = normal.context()
    units = unit_table(socs) or {}
    names = {"state": [str(s) for s in layout.states], "z": [str(s) for s in layout.highest],
             "coord": list(jet.names), "vel": [f"{n}'" for n in jet.names],
             "param": [p.name for p in socs.parameters], "out": [o[0] for o in outputs],
             "inv": [i.label for i in eom.invariants],
             "socs": [e.label for e in eom.socs_residual]}

    def uses_z(*blocks):
        return any(b.uses(layout.highest) for b in blocks)

    context = dict(
        name=name, P=prefix, description=c_comment(socs.description or ""),
        # the same texts in NAME.py's docstring (codegen/escape.py: one escape per target)
        py_description=python_docstring(socs.description or ""),
        py_spec_file=python_docstring(os.path.basename(socs.path)) if socs.path else None,
        compiler_version=__version__, sympy_version=sp.__version__,
        spec_file=os.path.basename(socs.path) if socs.path else None,
        spec_sha256=hashlib.sha256(source_text.encode("utf-8")).hexdigest() if source_text else None,
        ny=ny, nz=nz, nq=nq, np=npar, nout=nout, ninv=ninv, dof=eom.dof,
        explicit=fns.explicit, statuses=STATUS_NAMES,
        state_names=names["state"], z_names=names["z"], coord_names=names["coord"],
        vel_names=names["vel"], param_names=names["param"], out_names=names["out"],
        inv_names=names["inv"],
        param_defaults=[double_literal(p.default) for p in socs.parameters],
        params=[(p.name, double_literal(p.default), c_comment(p.domain.text(p.name)) if p.domain else "",
                 c_comment(p.description or "")) for p in socs.parameters],
        # units (a spec with units): " [m]" after a name in the header's comments, else ""
        state_units=[_unit_comment(units, n) for n in names["state"]],
        param_units=[_unit_comment(units, n) for n in names["param"]],
        initial_state=[repr(v) for v in init] if init is not None else None,
        macros={kind: index_macros(prefix, kind, names[key]) for kind, key in
                (("Y", "state"), ("Z", "z"), ("P", "param"), ("Q", "coord"), ("OUT", "out"))},
        chain=fns.chain, zrow=fns.zrow,
        uses_z={"coordinates": uses_z(fns.coordinates), "invariants": uses_z(fns.invariants),
                "outputs": uses_z(fns.outputs), "rhs": True, "jac": True},
        all_closed=fns.c_jac_values is not None, nclosed=len(fns.closed),
        sparsity=fns.sparsity, nsocs=len(eom.socs_residual), socs_names=names["socs"],
        nd=len(fns.init_jac_index), nd_dense=fns.init_jac_size,
        **normal_tables, value_sparsity=normal.value_sparsity(),
        nonfinite=STATUS_NONFINITE, jac_csc=jac_csc, jac_nnz=len(fns.sparsity),
        # C_V rows in multiplier form: G = y' - f, socs_residual's least-squares multipliers
        ode_residual=fns.ode_residual,
        nmult=fns.multiplier_rows.count if fns.multiplier_rows is not None else 0,
        glde_row=list(fns.multiplier_rows.glde_row) if fns.multiplier_rows is not None else [],
    )
    context.update(c_context(fns, layout, prefix, names, normal, normal_tables, jac_csc,
                             chunk_statements=chunk_statements, roll_cells=roll_cells))
    context.update(numpy_context(fns, layout, roll_cells=roll_cells))
    context.update(abi_version=ABI_VERSION, status_table=status_table(),
                   function_statuses=function_statuses(
                       fns, uses_z=context["uses_z"], ninv=ninv,
                       init_on_stack=context["init_on_stack"],
                       project_on_stack=context["project_on_stack"]))
    env = _environment()
    h = env.get_template("model.h.j2").render(**context)
    c = env.get_template("model.c.j2").render(**context)
    py = env.get_template("model.py.j2").render(**context)
    meta = model_metadata(eom, fns, outputs, init, defaults, context)
    try:        # strict JSON: no Infinity, no NaN (double_literal has refused them already)
        js = json.dumps(meta, indent=2, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n"
    except ValueError as exc:
        raise EmitError(f"NAME.json would not be JSON ({exc})") from None
    files = {f"{name}.h": h, f"{name}.c": c, f"{name}.py": py, f"{name}.json": js}
    return GeneratedModel(name, tuple(sorted(files.items())))


def _unit_comment(units: dict, name: str) -> str:
    unit = units.get(name)
    return f" [{c_comment(unit)}]" if unit else ""
