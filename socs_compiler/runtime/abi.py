"""The generated functions as Python calls them: names, input arrays, result shapes (NAME.h)."""

from __future__ import annotations

FUNCTIONS = ("rhs", "jac", "jac_sparse", "jac_p", "jac_p_sparse", "coordinates", "coordinates_jac",
             "invariants", "invariants_jac", "outputs", "outputs_jac", "residual", "residual_jac",
             "socs_residual", "socs_residual_jac", "dae_residual", "dae_residual_jac", "dae_init",
             "init", "project")
# the generated functions but init: their input arrays (label, size) between t and p, and the
# shapes of their results, sizes named as in NAME.json's "sizes" (and "nnz", the Jacobian's
# structural nonzeros; "nnzp", df/dp's; "nqqd", 2 NQ: the rows of q then qd)
SIGNATURES = {
    "rhs": ((("y", "ny"),), (("ny",),)),
    "jac": ((("y", "ny"),), (("ny", "ny"),)),
    "jac_sparse": ((("y", "ny"),), (("nnz",),)),
    "jac_p": ((("y", "ny"),), (("ny", "np"),)),
    "jac_p_sparse": ((("y", "ny"),), (("nnzp",),)),
    "coordinates": ((("y", "ny"),), (("nq",), ("nq",))),
    "coordinates_jac": ((("y", "ny"),), (("nqqd", "ny"), ("nqqd", "np"))),
    "invariants": ((("y", "ny"),), (("ninv",),)),
    "invariants_jac": ((("y", "ny"),), (("ninv", "ny"),)),
    "outputs": ((("y", "ny"),), (("nout",),)),
    "outputs_jac": ((("y", "ny"),), (("nout", "ny"), ("nout", "np"))),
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
    sizes["nnzp"] = int((meta.get("jac_p_sparsity") or {}).get("nnz", 0))
    sizes["nqqd"] = 2 * int(sizes["nq"])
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
    "jac_p_sparse": "df/dp at its structural nonzeros, in compressed sparse column order.",
    "coordinates_jac": "(d(q, qd)/dy, d(q, qd)/dp), rows q then qd.",
    "outputs_jac": "(d out/dy, d out/dp).",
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
