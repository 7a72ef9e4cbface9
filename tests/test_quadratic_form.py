"""quadratic_form(M, [v1, ..., vn]) (docs/spec-language.md, sec. 9).

The families stage writes the call out as sum_i M[i,i] v_i^2 + 2 sum_{i>j} M[i,j]
v_i v_j, M being a two-index definition family declared by its lower triangle:
the same model-stage Lagrangian as the sum written by hand (a small spec, a
family declared in loops, and specs/multibody/andrews_squeezer.socs against its
term-by-term version of commit fdfbc59), and the errors, located, with exit
status 1 from the command line.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import sympy as sp

from conftest import REPO
from socs_compiler import cli
from socs_compiler.diagnostics import Source
from socs_compiler.driver import run

TWO = """\
system two "two coupled masses"
coordinates M:
    x
    y
parameters:
    m1 > 0 = 1
    m2 > 0 = 2
    c = 0.5
definitions:
    M[1, 1] = m1 + m2
    M[2, 1] = c*cos(x - y)
    M[2, 2] = m2
    T_kin = quadratic_form(M, [x', y'])/2     "kinetic energy"
lagrangian:
    L = T_kin - x^2/2 - y^2/2
initial:
    x = 0.1
    y = 0
    x' = 0
    y' = 0
"""

TWO_BY_HAND = TWO.replace("""\
    M[1, 1] = m1 + m2
    M[2, 1] = c*cos(x - y)
    M[2, 2] = m2
    T_kin = quadratic_form(M, [x', y'])/2 """, """\
    M11 = m1 + m2
    M21 = c*cos(x - y)
    M22 = m2
    T_kin = M11*x'^2/2 + M21*x'*y' + M22*y'^2/2 """)

# the old T_kin of specs/multibody/andrews_squeezer.socs, as written in fdfbc59
ANDREWS_BY_HAND = """\
    M11 = m1*ra^2 + m2*(rr^2 - 2*da*rr*cos(Theta) + da^2) + i1 + i2
    M21 = m2*(da^2 - da*rr*cos(Theta)) + i2
    M22 = m2*da^2 + i2
    M33 = m3*(sa^2 + sb^2) + i3
    M44 = m4*(e - ea)^2 + i4
    M54 = m4*((e - ea)^2 + zt*(e - ea)*sin(Phi)) + i4
    M55 = (m4*(zt^2 + 2*zt*(e - ea)*sin(Phi) + (e - ea)^2) + m5*(ta^2 + tb^2)
           + i4 + i5)
    M66 = m6*(zf - fa)^2 + i6
    M76 = m6*((zf - fa)^2 - u*(zf - fa)*sin(Omega)) + i6
    M77 = (m6*((zf - fa)^2 - 2*u*(zf - fa)*sin(Omega) + u^2) + m7*(ua^2 + ub^2)
           + i6 + i7)
    T_kin = (M11*beta'^2/2 + M21*beta'*Theta' + M22*Theta'^2/2
             + M33*gamma'^2/2
             + M44*Phi'^2/2 + M54*Phi'*delta_' + M55*delta_'^2/2
             + M66*Omega'^2/2 + M76*Omega'*epsilon' + M77*epsilon'^2/2)   "kinetic energy p'^T M(p) p'/2"
"""


def _model(text, name="demo.socs"):
    comp = run(Source(name, text), until="model")
    assert comp.ok, "\n".join(d.render() for d in comp.diagnostics)
    return comp.model


def _same(a, b):
    return sp.expand(a - b) == 0


def test_two_by_two_is_the_sum_written_by_hand():
    a, b = _model(TWO), _model(TWO_BY_HAND)
    assert _same(a.lagrangian, b.lagrangian)
    # later stages see plain expressions: the elements are ordinary definitions
    assert [d.name for d in a.definitions] == ["M_1_1", "M_2_1", "M_2_2", "T_kin"]


def test_elements_declared_in_loops_and_indexed_velocities():
    text = """\
system chain "masses coupled by a tridiagonal mass matrix"
sizes:
    N = 4
coordinates M:
    for i in 1..N:
        x[i]
parameters:
    m > 0 = 1
    k > 0 = 3
definitions:
    for i in 2..N:
        K[i, i - 1] = m*x[i]*x[i - 1]/10
    for i in 1..N:
        K[i, i] = m*(1 + x[i]^2)
    T_kin = quadratic_form(K, [x[1]', x[2]', x[3]', x[4]'])/2
lagrangian:
    L = T_kin - sum(k*x[i]^2/2 for i in 1..N)
initial:
    for i in 1..N:
        x[i] = i/10
        x[i]' = 0
"""
    model = _model(text)
    x = [model.jet.symbol(f"x_{i}") for i in range(1, 5)]
    v = [model.jet.symbol(f"x_{i}", 1) for i in range(1, 5)]
    m, k = sp.Symbol("m"), sp.Symbol("k")
    K = sp.zeros(4, 4)
    for i in range(4):
        K[i, i] = m*(1 + x[i]**2)
        if i:
            K[i, i - 1] = K[i - 1, i] = m*x[i]*x[i - 1]/10
    vec = sp.Matrix(v)
    want = (vec.T*K*vec)[0]/2 - sum(k*xi**2/2 for xi in x)
    got = model.lagrangian.subs({s: sp.Symbol(s.name) for s in model.lagrangian.free_symbols
                                 if s.name in ("m", "k")})
    assert _same(got, want)


def test_a_list_of_a_family_written_as_a_range():
    """[x[i]' for i in 1..N] is [x[1]', ..., x[N]']: an N-body chain at any N."""
    spelled = CHAIN.replace("[x[i]' for i in 1..N]", "[x[1]', x[2]', x[3]']")
    assert spelled != CHAIN
    a, b = _model(CHAIN), _model(spelled)
    assert a.lagrangian == b.lagrangian
    assert {s.name for s in a.lagrangian.free_symbols} >= {"x_3'", "x_1'"}


def test_a_list_over_an_empty_range_is_an_error(capsys, tmp_path):
    path = tmp_path / "empty.socs"
    path.write_text(CHAIN.replace("for i in 1..N]", "for i in 1..0]"), encoding="utf-8")
    assert cli.main(["check", str(path)]) == 1
    err = capsys.readouterr().err
    assert "empty.socs:14:27: error: the list of quadratic_form(M, [v1, ..., vn]) is empty" in err
    assert err.count("error:") == 1, err


CHAIN = """\
system chain3 "three masses, a tridiagonal mass matrix"
sizes:
    N = 3
coordinates M:
    for i in 1..N:
        x[i]
parameters:
    m > 0 = 1
definitions:
    for i in 1..N:
        K[i, i] = m*(1 + i)
    for i in 2..N:
        K[i, i - 1] = m/4
    T = quadratic_form(K, [x[i]' for i in 1..N])/2
lagrangian:
    L = T - sum(x[i]^2/2 for i in 1..N)
"""


def test_andrews_squeezer_keeps_its_lagrangian(tmp_path):
    path = REPO / "specs" / "multibody" / "andrews_squeezer.socs"
    text = path.read_text(encoding="utf-8")
    assert "quadratic_form(M, [beta', Theta', gamma', Phi', delta_', Omega', epsilon'])/2" in text
    start = text.index("    M[1, 1] = ")
    end = text.index("    xd = ")
    old = text[:start] + ANDREWS_BY_HAND + text[end:]
    new_model, old_model = _model(text, str(path)), _model(old, "andrews_by_hand.socs")
    assert _same(new_model.lagrangian, old_model.lagrangian)
    energy = {o.name: o.expr for o in new_model.outputs}["energy"]
    old_energy = {o.name: o.expr for o in old_model.outputs}["energy"]
    assert _same(energy, old_energy)
    # the very same sympy expressions (2*v_i*v_j*M[i,j] keeps sympy from distributing
    # the 2 over M[i,j]'s terms), so the generated code is the same as before
    assert new_model.lagrangian == old_model.lagrangian and energy == old_energy


# ---------------------------------------------------------------------------
# errors: (line to replace, its replacement, part of the message, line:col)
# ---------------------------------------------------------------------------
ERRORS = {
    "above the diagonal": ("    M[2, 1] = c*cos(x - y)", "    M[1, 2] = c*cos(x - y)",
                           "M[1, 2] is above the diagonal", (11, 5)),
    "not a family": ("quadratic_form(M, [x', y'])", "quadratic_form(m1, [x', y'])",
                     "'m1' is not a two-index definition family", (13, 28)),
    "undeclared family": ("quadratic_form(M, [x', y'])", "quadratic_form(K, [x', y'])",
                          "'K' is not a two-index definition family", (13, 28)),
    "one-index family": ("    M[2, 2] = m2", "    M[2, 2] = m2\n    w[1] = x",
                         "'w' is not a two-index definition family", (13, 28)),
    "list elsewhere": ("L = T_kin - x^2/2", "L = T_kin - sin([x, y])",
                       "a list [ ... ] is only allowed as the second argument of quadratic_form",
                       (15, 21)),
    "list in an expression": ("[x', y'])/2", "[x', y']*2)/2",
                              "the list [ ... ] is the whole second argument", (13, 39)),
    "one argument": ("quadratic_form(M, [x', y'])", "quadratic_form(M)",
                     "quadratic_form() takes two arguments", (13, 13)),
    "three arguments": ("quadratic_form(M, [x', y'])", "quadratic_form(M, [x', y'], x)",
                        "quadratic_form() takes two arguments", (13, 13)),
    "index out of range": ("    M[2, 2] = m2", "    M[3, 3] = m2",
                           "M[3, 3] is out of range", (12, 5)),
    "first index zero": ("    M[2, 2] = m2", "    M[2, 2] = m2\n    M[1, 0] = m2",
                         "M[1, 0] is out of range", (13, 5)),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_each_error_is_located(case, tmp_path, capsys):
    old, new, message, (line, col) = ERRORS[case]
    if case == "one-index family":
        text = TWO.replace(old, new).replace("quadratic_form(M,", "quadratic_form(w,")
        line, col = 14, 28
    else:
        assert old in TWO
        text = TWO.replace(old, new)
    path = tmp_path / "bad.socs"
    path.write_text(text, encoding="utf-8")
    assert cli.main(["check", str(path)]) == 1
    err = capsys.readouterr().err
    assert f"bad.socs:{line}:{col}: error: " in err, err
    assert message in err, err
    assert "^" in err                                   # the caret under the place
    assert err.count("error:") == 1, err                # and nothing that only repeats it


def test_the_command_line_exit_status(tmp_path):
    path = tmp_path / "bad.socs"
    path.write_text(TWO.replace("M[2, 1] =", "M[1, 2] ="), encoding="utf-8")
    out = subprocess.run([sys.executable, "-m", "socs_compiler.cli", "check", str(path)],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 1, out.stderr
    assert "bad.socs:11:5: error: M[1, 2] is above the diagonal" in out.stderr
    assert "declare M[2, 1] (i >= j) instead" in out.stderr


def test_a_misspelt_call_and_a_shadowing_name(capsys):
    comp = run(Source("demo.socs", TWO.replace("quadratic_form(M,", "quadratic_from(M,")),
               until="model")
    (err,) = [d for d in comp.diagnostics if d.severity == "error"]
    assert "did you mean 'quadratic_form'?" in err.message
    comp = run(Source("demo.socs", TWO.replace("    c = 0.5", "    c = 0.5\n    quadratic_form = 1")),
               until="model")
    assert any("shadows the built-in function 'quadratic_form'" in d.message
               for d in comp.diagnostics)


def test_a_call_inside_the_list_and_in_the_lagrangian():
    text = TWO.replace("    M[2, 2] = m2\n", "    M[2, 2] = m2\n    W[1, 1] = 3\n").replace(
        "L = T_kin - x^2/2", "L = T_kin + quadratic_form(M, [x, quadratic_form(W, [y])]) - x^2/2")
    model, by_hand = _model(text), _model(TWO_BY_HAND)
    x, y = model.jet.symbol("x"), model.jet.symbol("y")
    m1, m2, c = (sp.Symbol(n) for n in ("m1", "m2", "c"))
    extra = (m1 + m2)*x**2 + 2*c*sp.cos(x - y)*x*(3*y**2) + m2*(3*y**2)**2
    assert _same(model.lagrangian.subs({s: sp.Symbol(s.name) for s in model.lagrangian.free_symbols
                                        if s.name in ("m1", "m2", "c")}),
                 by_hand.lagrangian.subs({s: sp.Symbol(s.name)
                                          for s in by_hand.lagrangian.free_symbols
                                          if s.name in ("m1", "m2", "c")}) + extra)
