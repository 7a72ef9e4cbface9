"""The generated functions as Python calls them: names, input arrays, result shapes (NAME.h)."""

from __future__ import annotations

FUNCTIONS = ("rhs", "jac", "jac_sparse", "jac_p", "coordinates", "invariants", "invariants_jac",
             "outputs", "residual", "residual_jac", "socs_residual", "socs_residual_jac",
             "dae_residual", "dae_residual_jac", "dae_init", "init",
             "project")
# the generated functions but init: their input arrays (label, size) between t and p, and the
# shapes of their results, sizes named as in NAME.json's "sizes" (and "nnz", the Jacobian's
# structural nonzeros)
SIGNATURES = {
    "rhs": ((("y", "ny"),), (("ny",),)),
    "jac": ((("y", "ny"),), (("ny", "ny"),)),
    "jac_sparse": ((("y", "ny"),), (("nnz",),)),
    "jac_p": ((("y", "ny"),), (("ny", "np"),)),
    "coordinates": ((("y", "ny"),), (("nq",), ("nq",))),
    "invariants": ((("y", "ny"),), (("ninv",),)),
    "invariants_jac": ((("y", "ny"),), (("ninv", "ny"),)),
    "outputs": ((("y", "ny"),), (("nout",),)),
    "residual": ((("y", "ny"), ("yd", "ny")), (("ny",),)),
    "residual_jac": ((("y", "ny"), ("yd", "ny")), (("ny", "ny"), ("ny", "ny"))),
    "socs_residual": ((("q", "nq"), ("qd", "nq"), ("qdd", "nq")), (("nsocs",),)),
    "socs_residual_jac": ((("q", "nq"), ("qd", "nq"), ("qdd", "nq")),
                          (("nsocs", "nq"), ("nsocs", "nq"), ("nsocs", "nq"))),
    "dae_residual": ((("Y", "ndae"), ("Yd", "ndae")), (("ndae",),)),
    "dae_residual_jac": ((("Y", "ndae"), ("Yd", "ndae")), (("ndae", "ndae"), ("ndae", "ndae"))),
    "dae_init": ((("y", "ny"),), (("ndae",), ("ndae",))),
    "project": ((("y", "ny"),), (("ny",),)),
}


def array_sizes(meta: dict) -> dict[str, int]:
    sizes = dict(meta["sizes"])
    sizes["nnz"] = int((meta.get("jacobian_sparsity") or {}).get("nnz", 0))
    return sizes


def wrapped_functions(meta: dict) -> tuple[str, ...]:
    """The generated functions of SIGNATURES that this model has (all but init)."""
    have = meta.get("functions")
    return tuple(fn for fn in SIGNATURES if have is None or fn in have)


def init_work_sizes(meta: dict) -> dict | None:
    """{"nwork", "niwork"} when the model has NAME_init_work (init's work arrays from the
    caller; NAME_init keeps them on the stack only when they are small), else None."""
    if "init_work" not in (meta.get("functions") or ()):
        return None
    s = meta["sizes"]
    return {"nwork": int(s["init_nwork"]), "niwork": int(s["init_niwork"])}


DOCS = {
    "rhs": "f(t, y): dy/dt.",
    "jac": "df/dy, J[i, j] = df_i/dy_j.",
    "jac_sparse": "df/dy at its structural nonzeros, in compressed sparse column order.",
    "jac_p": "df/dp, dfdp[i, k] = df_i/dp_k.",
    "coordinates": "(q, qd): every coordinate and its velocity.",
    "invariants": "Residuals of the constraints kept as invariants.",
    "invariants_jac": "dr/dy of the invariants, dr[k, i] = dr_k/dy_i.",
    "outputs": "The Lagrangian's energy, then the spec's outputs.",
    "residual": "G(t, y, y') of the implicit form.",
    "residual_jac": "(dG/dy, dG/dy').",
    "socs_residual": "The original SOCS equations at a point of the second-order jet.",
    "socs_residual_jac": "(d/dq, d/dq', d/dq'') of socs_residual.",
    "dae_residual": "F(t, Y, Y') of the DAE form, Y = (y, w).",
    "dae_residual_jac": "(dF/dY, dF/dY') of the DAE form.",
    "dae_init": "(Y, Y'): the consistent DAE variables of a state y.",
    "project": "The state nearest to y on the invariants' manifold (r = 0).",
}
