"""NAME.json: sizes, names, domains, sparsity, formulas and provenance of a generated model."""

from __future__ import annotations

import sympy as sp

from .. import __version__
from ..frontend.socs import LAGRANGIAN_ENERGY
from ..frontend.units import unit_table
from .expression_ir import STATUS_KINDS, STATUS_NAMES


# --------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------
def _domain_json(domain, params) -> dict | None:
    if domain is None:
        return None
    return {"relation": domain.relation, "bound": sp.sstr(domain.bound),
            "bound_default": float(sp.N(sp.S(domain.bound).xreplace(params), 30))}


def _csr_pair(nrows: int, vj) -> dict:
    """{"dy": ..., "dp": ...}, each {"csr_indptr", "csr_indices"} of a pattern of (row, col)."""
    out = {}
    for key, pattern in (("dy", vj.pattern_y), ("dp", vj.pattern_p)):
        indptr = [0] * (nrows + 1)
        for r, _ in pattern:
            indptr[r + 1] += 1
        for r in range(nrows):
            indptr[r + 1] += indptr[r]
        out[key] = {"csr_indptr": indptr, "csr_indices": [c for _, c in sorted(pattern)]}
    return out


def model_metadata(eom, fns, outputs, init, defaults, ctx) -> dict:
    socs = eom.socs
    formulas = eom.coordinate_formulas()
    jet = eom.jet           # once: eom.jet builds a new JetSpace (with empty memos) per access
    ny = ctx["ny"]
    rows = [[] for _ in range(ny)]
    for r, c in fns.sparsity:
        rows[r].append(c)
    indptr = [0]
    indices = []
    for r in rows:
        indices.extend(r)
        indptr.append(len(indices))
    chain_rows = {row for row, _ in fns.chain}
    derived = {LAGRANGIAN_ENERGY} | {o.name for o in socs.outputs if o.derived}
    meta = {
        "name": socs.name,
        "description": socs.description,
        "compiler": {"name": "socs-compiler", "version": __version__,
                     "sympy_version": sp.__version__},
        "provenance": {"spec_file": ctx["spec_file"], "spec_sha256": ctx["spec_sha256"]},
        "dof": eom.dof,
        "sizes": {"ny": ny, "nz": ctx["nz"], "nq": ctx["nq"], "np": ctx["np"],
                  "nout": ctx["nout"], "ninv": ctx["ninv"], "nsocs": ctx["nsocs"],
                  "init_nwork": ctx["init_nwork"], "init_niwork": ctx["init_niwork"],
                  "project_nwork": ctx["project_nwork"], "ndae": ctx["ndae"]},
        "states": [{"name": str(s), "coordinate": n, "order": k}
                   for s, (n, k) in zip(eom.states, map(jet.split, eom.states))],
        "highest_derivatives": [str(s) for s in eom.highest],
        "coordinates": [{"name": c.name, "group": c.group,
                         "domain": _domain_json(c.domain, defaults),
                         "algebraic": c.name not in eom.unknowns,
                         "formula": sp.sstr(formulas[c.name]),
                         "description": c.description} for c in socs.coordinates],
        "velocities": ctx["vel_names"],
        "algebraic": [{"name": a.name, "formula": sp.sstr(a.expr), "equation": a.equation}
                      for a in eom.algebraic],
        "parameters": [{"name": p.name, "default": float(sp.N(p.default, 30)),
                        "default_exact": sp.sstr(p.default),
                        "domain": _domain_json(p.domain, defaults),
                        "description": p.description} for p in socs.parameters],
        "initial_values": {iv.key: float(sp.N(iv.value, 30)) for iv in socs.initial},
        "initial_state": list(init) if init is not None else None,
        # derived: the compiler's own quantity (E of L, the entropy production of the
        # thermodynamic form), which checks may trust; else the spec's formula
        "outputs": [{"name": n, "description": d, "expr": sp.sstr(e), "derived": n in derived}
                    for n, d, e in outputs],
        "invariants": [{"label": i.label, "expr": sp.sstr(i.expr)} for i in eom.invariants],
        "jacobian_sparsity": {"shape": [ny, ny], "nonzeros": [list(x) for x in fns.sparsity],
                              "nnz": len(fns.sparsity),
                              "csr_indptr": indptr, "csr_indices": indices,
                              "csc_indptr": ctx["jac_csc"][0], "csc_indices": ctx["jac_csc"][1],
                              "jac_sparse_order": "csc"},
        "jac_p_sparsity": {"shape": [ny, ctx["np"]], "nnz": ctx["jac_p_nnz"],
                           "csc_indptr": ctx["jac_p_csc"][0], "csc_indices": ctx["jac_p_csc"][1]},
        # the structural nonzeros of NAME_outputs_jac's and NAME_coordinates_jac's d/dy and
        # d/dp, compressed sparse row (the FMU's ModelStructure)
        "outputs_jacobian_sparsity": _csr_pair(ctx["nout"], fns.outputs_jac),
        "coordinates_jacobian_sparsity": _csr_pair(2 * ctx["nq"], fns.coordinates_jac),
        # the structural pattern of the derivatives of q, q' and the invariants with respect
        # to y (NAME_init's dF/dy), for finite differences of grouped columns (simulate)
        "value_jacobian_sparsity": ctx["value_sparsity"],
        "explicit_highest_derivatives": fns.explicit,
        "status_codes": {n: c for n, c in STATUS_NAMES},
        # recoverable: reject the step and retry a smaller one; fatal: no step size helps
        "status_kinds": {n: STATUS_KINDS[n] for n, _ in STATUS_NAMES},
        "abi_version": ctx["abi_version"],
        "socs_residual": [{"label": e.label, "kind": e.kind, "expr": sp.sstr(e.residual)}
                          for e in eom.socs_residual],
        "implicit_residual": {
            "rows": ["chain" if r in chain_rows else "A yd - b" for r in range(ny)],
            "algebraic": [False] * ny,
            "index": 0 if ny else None},
        # the DAE form (NAME_dae_residual): Y = (y, w), the w algebraic, index 1 where A is
        # nonsingular (as the ODE form needs)
        "dae_residual": {"variables": ctx["dae_names"], "rows": ctx["dae_rows"],
                         "algebraic": [bool(a) for a in ctx["dae_algebraic"]],
                         "index": 1},
        "names": {"states": [str(s) for s in eom.states], "coordinates": list(eom.jet.names),
                  "velocities": ctx["vel_names"], "parameters": [p.name for p in socs.parameters],
                  "outputs": [n for n, _, _ in outputs],
                  "highest_derivatives": [str(s) for s in eom.highest],
                  "invariants": [i.label for i in eom.invariants],
                  "socs_residual": [e.label for e in eom.socs_residual]},
        "functions": ["rhs", "jac", "jac_sparse", "jac_p", "jac_p_sparse", "coordinates",
                      "coordinates_jac", "invariants", "invariants_jac", "outputs", "outputs_jac",
                      "residual", "residual_jac", "socs_residual", "socs_residual_jac",
                      "dae_residual", "dae_residual_jac", "dae_init", "init",
                      "init_work", "project", "project_work"],
    }
    units = unit_table(socs)
    if units is not None:           # a model without units keeps its NAME.json as it was
        _add_units(meta, units)
    return meta


def _add_units(meta: dict, units: dict) -> None:
    """"unit" (text as in the spec, or null) on every state, coordinate, parameter and
    output, "time_unit", and "units": name -> unit of every column (velocities too)."""
    for key in ("states", "coordinates", "parameters", "outputs"):
        for entry in meta[key]:
            entry["unit"] = units.get(entry["name"])
    meta["time_unit"] = units["t"]
    meta["units"] = {n: units.get(n) for n in ["t", *meta["names"]["coordinates"],
                                               *meta["velocities"], *meta["names"]["parameters"],
                                               *meta["names"]["outputs"]]}
