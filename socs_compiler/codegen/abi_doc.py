"""The C ABI's version and the status codes each generated function can return (NAME.h).

``ABI_VERSION`` is bumped on any incompatible change of the generated functions'
signatures, the layout of their arrays or the meaning of the status codes.
"""

from __future__ import annotations

from .expression_ir import (
    STATUS_KINDS,
    STATUS_NAMES,
    STATUS_PARAMETER_DOMAIN,
    STATUS_STATE_DOMAIN,
)

ABI_VERSION = 1

# one line of the header's table per status: what it means and what the caller does
STATUS_MEANING = {
    "OK": "success",
    "ERR_STATE_DOMAIN": "a coordinate computed from y is outside its declared domain",
    "ERR_PARAMETER_DOMAIN": "a parameter is outside its declared domain",
    "ERR_ARGUMENT": "the argument of log/sqrt/pow/asin/... is outside its domain",
    "ERR_SINGULAR": "A of A(t, y) z = b(t, y) (or a pivot) is singular at this state",
    "ERR_NONFINITE": "a result (or an input) is inf or NaN",
    "ERR_INIT": "init: no consistent state found from this guess",
    "ERR_WORKSPACE": "init, project: the work arrays would not fit on the stack (use *_work)",
    "ERR_PROJECT": "project: Gauss-Newton did not reach the invariants' manifold from y",
}


def status_table() -> list[tuple[str, int, str, str]]:
    """(name, code, kind, meaning) of every status."""
    return [(n, c, STATUS_KINDS[n], STATUS_MEANING[n]) for n, c in STATUS_NAMES]


def function_statuses(fns, *, uses_z: dict, ninv: int, init_on_stack: bool,
                      project_on_stack: bool = True) -> list[tuple[str, tuple[str, ...]]]:
    """(function names, the nonzero statuses they can return): at most these (the
    checks of an argument of log/sqrt/pow are listed wherever they might occur)."""
    def domain(block):
        codes = {c.status for c in block.source[1]}
        return ((["ERR_STATE_DOMAIN"] if STATUS_STATE_DOMAIN in codes else [])
                + (["ERR_PARAMETER_DOMAIN"] if STATUS_PARAMETER_DOMAIN in codes else [])
                + ["ERR_ARGUMENT"])

    singular = fns.c_jac_values is None        # a numeric solve of A z = b (else closed forms)
    base = domain(fns.domain)

    def of_y(z: bool, finite: bool = True):
        return tuple(base + (["ERR_SINGULAR"] if z and singular else [])
                     + (["ERR_NONFINITE"] if finite else []))

    # Gauss-Newton on the invariants: a rank loss of dr/dy, no convergence
    project = of_y(uses_z["invariants"], finite=ninv > 0) + (
        ("ERR_SINGULAR", "ERR_PROJECT") if ninv else ())
    project = tuple(dict.fromkeys(project))
    mult = fns.multiplier_rows is not None
    socs = tuple(domain(fns.domain_q) + (["ERR_SINGULAR"] if mult else []) + ["ERR_NONFINITE"])
    rows = [
        (("rhs", "jac", "jac_sparse", "jac_p", "jac_p_sparse"), of_y(True)),
        (("coordinates",), of_y(uses_z["coordinates"])),
        (("invariants", "invariants_jac"), of_y(uses_z["invariants"], finite=ninv > 0)),
        (("outputs",), of_y(uses_z["outputs"])),
        (("outputs_jac",), of_y(fns.outputs_jac.needs_z)),
        (("coordinates_jac",), of_y(fns.coordinates_jac.needs_z)),
        (("residual", "residual_jac"), of_y(fns.ode_residual)),
        (("socs_residual", "socs_residual_jac"), socs),
        # the DAE form reads z from (Y, Y'): no solve of A z = b (NDAE = NY: the residual's)
        (("dae_residual", "dae_residual_jac"), of_y(False)),
        (("dae_init",), of_y(True)),
        (("init",), of_y(True) + ("ERR_INIT",) + (() if init_on_stack else ("ERR_WORKSPACE",))),
        (("init_work",), of_y(True) + ("ERR_INIT",)),
        (("project",), project + (() if project_on_stack else ("ERR_WORKSPACE",))),
        (("project_work",), project),
    ]
    return rows
