"""The DAE form of a model: NAME_dae_residual, NAME_dae_residual_jac, NAME_dae_init.

Variables Y = (y, w): the NY states, then the NW entries of z that are no state's
derivative (Lagrange multipliers, algebraic coordinates solved with the
accelerations), in z's order.  The residual F(t, Y, Y') has the chain rows
y'_r - y_c of the implicit residual and the rows of A(t, y) z - b(t, y) with z
read from Y' (the derivatives of states) and from w: the reduced constraints and
the multipliers appear as they are, not solved.  Where NW = 0 this is the
implicit residual itself, and the templates call it.

Nothing is differentiated here: dF/dY' and dF/dw are entries of A, dF/dy is -R
(R = db/dy - (dA/dy) z, the rhs Jacobian's block), so the blocks are those of
A z = b (``Functions.zsolve``) and of R (``Functions.jac``), printed once more
with the DAE's z, which the generated functions gather from (Y, Y').
"""

from __future__ import annotations

from dataclasses import dataclass

from .functions import Functions, Layout


@dataclass(frozen=True)
class DaeForm:
    ny: int
    nw: int
    w: tuple[int, ...]            # index l in z of each w_k
    zcol: tuple[int, ...]         # per z_l: its column c (< NY: Y'[c], else Y[c])
    arow: tuple[int, ...]         # per row i of A z = b: its row of F
    a_entries: tuple[tuple[int, int], ...]    # (i, l) of A's structural nonzeros (zsolve's order)
    r_entries: tuple[tuple[int, int], ...]    # (row j, state s) of R's nonzeros (jac's order)
    chain: tuple[tuple[int, int], ...]        # (row r, state c): F_r = Y'_r - Y_c
    names: tuple[str, ...]        # of Y
    algebraic: tuple[bool, ...]   # per Y: w' appears nowhere in F
    labels: tuple[str, ...]       # per row i of A z = b: its equation, differentiated c_i times

    @property
    def ndae(self) -> int:
        return self.ny + self.nw


def build_dae_form(fns: Functions, layout: Layout) -> DaeForm:
    ny, nz = len(layout.states), len(layout.highest)
    zcol_of = {j: r for r, j in fns.zrow}
    w = tuple(j for j in range(nz) if j not in zcol_of)
    zcol = tuple(zcol_of[j] if j in zcol_of else ny + w.index(j) for j in range(nz))
    # A row i fills the i-th row of a highest derivative (as the implicit residual
    # does), the rows beyond go to NY, NY + 1, ...
    zrows = [r for r, _ in sorted(fns.zrow)]
    arow = tuple(zrows[i] if i < len(zrows) else ny + i - len(zrows) for i in range(nz))
    a_entries = tuple((k // nz, k % nz) for k in fns.a_index)
    colptr, rows = fns.r_csc
    r_entries = tuple((rows[k], s) for s in range(ny) for k in range(colptr[s], colptr[s + 1]))
    names = tuple(str(s) for s in layout.states) + tuple(str(layout.highest[j]) for j in w)
    eqs = layout.eom.equations              # row i of A z = b is reduced equation i
    labels = tuple(e.label + "'" * e.differentiations for e in eqs) if len(eqs) == nz else \
        tuple(f"row {i}" for i in range(nz))
    return DaeForm(ny, len(w), w, zcol, arow, a_entries, r_entries, tuple(fns.chain), names,
                   (False,) * ny + (True,) * len(w), labels)


def dae_rows(dae: DaeForm) -> list[str]:
    """What each row of F is: "chain" (Y'_r - Y_c) or "A z - b: " and the equation of
    row i of A z = b (its label, a ' per differentiation)."""
    rows = [""] * dae.ndae
    for r, _ in dae.chain:
        rows[r] = "chain"
    for i, r in enumerate(dae.arow):
        rows[r] = f"A z - b: {dae.labels[i]}"
    return rows


def dae_c_context(dae: DaeForm, fns: Functions, body) -> dict:
    """NAME.c's bodies and tables of the DAE form (``body``: c_code.CBodies; nothing
    is printed where NW = 0)."""
    ctx = {"ndae": dae.ndae, "ndae_alg": dae.nw, "dae_algebraic": [int(a) for a in dae.algebraic],
           "dae_rows": dae_rows(dae)}
    if not dae.nw:
        return ctx
    na = len(dae.a_entries)
    ctx["c_dae_ab"] = body.lines(fns.zsolve, lambda k: f"a[{k}]" if k < na else f"b[{k - na}]",
                                 "dae_residual")
    # dF/dY needs A's entries (b is computed beside them, unused: no second CSE of A)
    ctx["c_dae_a"] = body.lines(fns.zsolve, lambda k: f"a[{k}]" if k < na else f"b[{k - na}]",
                                "dae_residual_jac_a")
    ctx["c_dae_r"] = body.lines(fns.jac, "rv", "dae_residual_jac")
    ctx.update(_tables(dae))
    return ctx


def dae_numpy_context(dae: DaeForm, fns: Functions, body) -> dict:
    """NAME.py's bodies and tables of the DAE form (``body``: numpy_code.NumpyBodies)."""
    ctx = {"ndae": dae.ndae, "ndae_alg": dae.nw, "dae_algebraic": [int(a) for a in dae.algebraic]}
    if not dae.nw:
        return ctx
    na, nz = len(dae.a_entries), len(dae.arow)
    ctx["py_dae_ab"] = body.lines(fns.zsolve, lambda k: (
        f"A[:, {dae.a_entries[k][0]}, {dae.a_entries[k][1]}]" if k < na else f"b[{k - na}]"))
    ctx["py_dae_r"] = body.lines(fns.jac, lambda k: f"R[{dae.r_entries[k][0]}, {dae.r_entries[k][1]}]",
                                 ("R", lambda k: dae.r_entries[k][0] * dae.ny + dae.r_entries[k][1]))
    assert nz == len(dae.zcol)
    ctx.update(_tables(dae))
    return ctx


def _tables(dae: DaeForm) -> dict:
    return {
        "dae_w": list(dae.w), "dae_zcol": list(dae.zcol), "dae_arow": list(dae.arow),
        "dae_ai": [i for i, _ in dae.a_entries], "dae_aj": [j for _, j in dae.a_entries],
        "dae_rrow": [j for j, _ in dae.r_entries], "dae_rcol": [s for _, s in dae.r_entries],
        "dae_chain_r": [r for r, _ in dae.chain], "dae_chain_c": [c for _, c in dae.chain],
        "dae_na": len(dae.a_entries), "dae_nr": len(dae.r_entries),
        "dae_nchain": len(dae.chain)}
