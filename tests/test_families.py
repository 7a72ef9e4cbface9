"""Indexed families (docs/spec-language.md, sec. 9).

The families stage unrolls 'for i in a..b:' blocks, x[i] and sum(... for i in a..b)
into the flat spec a user would write by hand: per-stage tests on small specs, the
rolled chain of benchmarks/chain.py against its unrolled form (the same C, byte for
byte), the shipped specs/piston_chain.socs against the single piston and the
closed-form balances, and the errors, each with its location.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, SPECS_DIR
from socs_compiler import cli
from socs_compiler import load
from socs_compiler.diagnostics import Diagnostics, Source
from socs_compiler.driver import run
from socs_compiler.frontend.spec_text import spec_text
from socs_compiler.frontend.syntax import ast, parse
from socs_compiler.frontend.families import MAX_ELEMENTS, element_name, expand_families

_spec = importlib.util.spec_from_file_location("chain", REPO / "benchmarks" / "chain.py")
chain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(chain)

BEADS = """\
system beads "beads on springs"
sizes:
    N = 3               "number of beads"
coordinates M:
    for i in 1..N:
        x[i]            "position of bead {i}"
parameters:
    m > 0 = 1           "mass"
    k > 0 = 2           "spring constant"
definitions:
    for i in 1..N - 1:
        s[i] = x[i + 1] - x[i]     "stretch of spring {i}"
lagrangian:
    L = sum(m*x[i]'^2/2 for i in 1..N) - sum(k*s[i]^2/2 for i in 1..N - 1)
initial:
    for i in 1..N:
        x[i] = i*i - mod(i, 2)
        x[i]' = 0
outputs:
    for i in 1..N:
        p[i] = m*x[i]'  "momentum of bead {i}"
"""

BEADS_FLAT = """\
system beads "beads on springs"
coordinates M:
    x_1            "position of bead 1"
    x_2            "position of bead 2"
    x_3            "position of bead 3"
parameters:
    m > 0 = 1           "mass"
    k > 0 = 2           "spring constant"
definitions:
    s_1 = x_2 - x_1     "stretch of spring 1"
    s_2 = x_3 - x_2     "stretch of spring 2"
lagrangian:
    L = m*x_1'^2/2 + m*x_2'^2/2 + m*x_3'^2/2 - (k*s_1^2/2 + k*s_2^2/2)
initial:
    x_1 = 0
    x_1' = 0
    x_2 = 4
    x_2' = 0
    x_3 = 8
    x_3' = 0
outputs:
    p_1 = m*x_1'  "momentum of bead 1"
    p_2 = m*x_2'  "momentum of bead 2"
    p_3 = m*x_3'  "momentum of bead 3"
"""


def _run(text, until="model", sizes=None, name="demo.socs"):
    return run(Source(name, text), until=until, sizes=sizes)


def _errors(comp):
    return [d for d in comp.diagnostics if d.severity == "error"]


def _the_error(comp):
    errs = _errors(comp)
    assert len(errs) == 1, "\n".join(d.render() for d in comp.diagnostics)
    return errs[0]


def _at(d):
    return d.location.line, d.location.col


def _unrolled(text):
    diags = Diagnostics()
    out = expand_families(parse(Source("demo.socs", text), diags), diags)
    assert not diags.has_errors, [d.render() for d in diags.items]
    return out


# ---------------------------------------------------------------------------
# the families stage on small specs
# ---------------------------------------------------------------------------
def test_element_names():
    assert element_name("x", (3,)) == "x_3"
    assert element_name("T_c", (2, 10)) == "T_c_2_10"


def test_parse_keeps_families_and_unrolling_removes_them():
    diags = Diagnostics()
    tree = parse(Source("demo.socs", BEADS), diags)
    assert tree.families and not diags.has_errors
    coords = next(s for s in tree.sections if s.kind == "coordinates")
    (family,) = coords.statements
    assert isinstance(family, ast.Family) and family.range.index == "i"
    flat = expand_families(tree, diags)
    assert not flat.families
    assert [s.kind for s in flat.sections] == ["coordinates", "parameters", "definitions",
                                               "lagrangian", "initial", "outputs"]
    coords = flat.sections[0].statements
    assert [st.expr.id for st in coords] == ["x_1", "x_2", "x_3"]
    assert [st.description for st in coords] == [f"position of bead {i}" for i in (1, 2, 3)]
    outputs = flat.sections[-1].statements
    assert [st.expr.id for st in outputs] == ["p_1", "p_2", "p_3"]


def test_a_spec_without_families_passes_through_unchanged():
    diags = Diagnostics()
    tree = parse(Source("demo.socs", BEADS_FLAT), diags)
    assert not tree.families
    assert expand_families(tree, diags) is tree


def test_families_unroll_to_the_hand_written_model():
    rolled, flat = _run(BEADS), _run(BEADS_FLAT)
    assert rolled.ok and flat.ok, [d.render() for d in rolled.diagnostics + flat.diagnostics]
    assert spec_text(rolled.model) == spec_text(flat.model)
    assert rolled.model.lagrangian == flat.model.lagrangian
    assert ([(iv.name, iv.value) for iv in rolled.model.initial]
            == [(iv.name, iv.value) for iv in flat.model.initial])


def test_sizes_can_be_overridden():
    comp = _run(BEADS, sizes={"N": 5})
    assert comp.ok
    assert [c.name for c in comp.model.coordinates] == [f"x_{i}" for i in range(1, 6)]
    assert "families" in dict(comp.timings)
    assert comp.ast.families and not comp.unrolled.families


@pytest.mark.parametrize("value", [2.5, "3", None, True])
def test_an_api_size_that_is_not_an_integer_is_an_error(value):
    """load(..., sizes=...) takes any object: a float, a string or a bool is refused with
    a message (it raised TypeError inside the stage), a numpy integer is an integer."""
    comp = _run(BEADS, sizes={"N": value})
    assert not comp.ok and comp.model is None
    (d,) = [d for d in comp.diagnostics if d.severity == "error"]
    assert d.message == f"size 'N' set to {value!r}: a size is a non-negative integer"
    assert d.location is not None and d.location.line == 3
    ok = _run(BEADS, sizes={"N": np.int64(4)})
    assert ok.ok and len(ok.model.coordinates) == 4


def test_nested_families_two_indices_and_empty_ranges():
    text = """\
system grid "a 2 x 3 grid of masses"
sizes:
    R = 2
    C = R + 1
coordinates M:
    for i in 1..R:
        for j in 1..C:
            x[i, j]     "mass ({i}, {j})"
parameters:
    m > 0 = 1
lagrangian:
    L = sum(sum(m*x[i, j]'^2/2 for j in 1..C) for i in 1..R) + sum(x[1, j] for j in 1..0)
"""
    comp = _run(text)
    assert comp.ok, [d.render() for d in comp.diagnostics]
    names = [c.name for c in comp.model.coordinates]
    assert names == ["x_1_1", "x_1_2", "x_1_3", "x_2_1", "x_2_2", "x_2_3"]
    assert comp.model.coordinates[5].description == "mass (2, 3)"


def test_indices_and_sizes_are_numbers_in_expressions():
    flat = _unrolled(BEADS.replace("x[i] = i*i - mod(i, 2)", "x[i] = -i + N/2"))
    initial = next(s for s in flat.sections if s.kind == "initial").statements
    first = initial[0].value
    assert isinstance(first, ast.BinOp) and isinstance(first.left, ast.Neg)
    assert first.left.operand.text == "1" and first.right.left.text == "3"


# ---------------------------------------------------------------------------
# the rolled chain of benchmarks/chain.py is the unrolled one
# ---------------------------------------------------------------------------
def _without_source_lines(text):
    return "\n".join(line for line in text.split("\n")
                     if "sha256" not in line and "spec_file" not in line)


@pytest.mark.parametrize("n", [2, 5])
def test_rolled_chain_generates_the_same_code_as_the_unrolled_one(n):
    rolled = _run(chain.rolled_chain_spec(n), until="emit", name="chain.socs")
    unrolled = _run(chain.chain_spec(n), until="emit", name="chain.socs")
    assert rolled.ok and unrolled.ok
    assert rolled.generated.filenames == unrolled.generated.filenames
    for (fname, a), (_, b) in zip(rolled.generated.files, unrolled.generated.files):
        if fname.endswith(".c"):
            assert a == b, fname
        else:                         # the spec's text differs, so its hash does
            assert _without_source_lines(a) == _without_source_lines(b), fname


def test_rolled_chain_is_written_in_a_few_lines_for_any_n():
    small, large = chain.rolled_chain_spec(2), chain.rolled_chain_spec(1000)
    assert len(small.split("\n")) == len(large.split("\n")) < 100
    assert len(chain.chain_spec(1000).split("\n")) > 10_000


def test_chain_script_prints_the_rolled_form():
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "chain.py"), "--rolled", "4"],
                         capture_output=True, text=True, check=True).stdout
    assert out == chain.rolled_chain_spec(4)
    assert "for i in 1..N:" in out and "    N = 4" in out


# ---------------------------------------------------------------------------
# specs/piston_chain.socs
# ---------------------------------------------------------------------------
def test_piston_chain_of_one_is_the_dissipative_piston():
    one = load(SPECS_DIR / "piston_chain.socs", sizes={"N": 1}).compile(backend="numpy")
    piston = load(SPECS_DIR / "piston_dissipative.socs").compile(backend="numpy")
    assert one.state_names == tuple(s.replace("'", "") + "_1" + "'" * s.count("'")
                                    for s in piston.state_names)
    rng = np.random.default_rng(7)
    for _ in range(5):
        y = np.array([10, 0.5, 40, 15]) * (1 + 0.3 * rng.random(4))
        assert np.allclose(one.rhs(0.0, y), piston.rhs(0.0, y), rtol=1e-13, atol=0)


def test_piston_chain_conserves_energy_and_produces_entropy():
    m = load(SPECS_DIR / "piston_chain.socs", sizes={"N": 4}).compile(backend="numpy")
    res = m.simulate(20.0, points=41, method="LSODA")       # Radau's Python steps: 20 s
    energy = res["energy"]
    assert np.max(np.abs(energy - energy[0])) < 1e-6 * abs(energy[0])
    assert np.all(res["entropy_production"] > -1e-8)
    assert np.all(np.diff(res["entropy"]) > -1e-8)
    # heat runs from the hotter container to the colder: the flux has the sign of the gap
    T_c = lambda i: res[f"T_c_{i}"]          # noqa: E731
    flux = res["heat_1_to_2"]
    assert np.allclose(flux, 0.1 * (T_c(1) - T_c(2)), rtol=1e-9, atol=1e-12)


def test_cli_size_option(tmp_path, capsys):
    spec = str(SPECS_DIR / "piston_chain.socs")
    assert cli.main(["check", "-q", "--size", "N=2", spec]) == 0
    assert cli.main(["compile", "-q", "--size", "N=6", "-o", str(tmp_path), spec]) == 0
    meta = (tmp_path / "piston_chain" / "piston_chain.json").read_text()
    assert '"x_6"' in meta and '"x_7"' not in meta
    assert cli.main(["check", "-q", "--size", "N=two", spec]) == 2
    assert "--size N=two: a size is a non-negative integer" in capsys.readouterr().err
    for odd in ("\u0664", "\uff13", "9" * 13):          # Arabic-Indic 4, full-width 3, too long
        assert cli.main(["check", "-q", "--size", f"N={odd}", spec]) == 2
        assert "of ASCII digits (at most 12)" in capsys.readouterr().err
    assert cli.main(["check", "-q", "--size", "M=2", spec]) == 1
    assert "error: no size 'M' in the spec's 'sizes' section (sizes: N)" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# errors: located, one per mistake, never a traceback
# ---------------------------------------------------------------------------
def _edit(old, new, text=BEADS):
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("old, new, message, where", [
    ("s[i] = x[i + 1] - x[i]", "s[i] = x[i + 2] - x[i]",
     "x[4] is not declared: its elements are x[1..3]", (12, 16)),
    ("sum(k*s[i]^2/2 for i in 1..N - 1)", "sum(k*q[i]^2/2 for i in 1..N - 1)",
     "unknown indexed family 'q' in q[1]", (14, 48)),
    ("L = sum(m*x[i]'^2/2", "L = sum(m[i]*x[i]'^2/2", "'m' is not an indexed family: write m without an index", (14, 13)),
    ("s[i] = x[i + 1] - x[i]", "s[i] = x[i + 1] - x[i, 1]",
     "x[1, 1]: the family x takes 1 index", (12, 27)),
    ("s[i] = x[i + 1] - x[i]", "s[i] = x[i + 1] - x[i/2]",
     "an index is an integer expression of family indices and sizes (+, -, *): this is not one",
     (12, 30)),
    ("s[i] = x[i + 1] - x[i]", "s[i] = x[i + 1] - x[t]",
     "an index is an integer expression of family indices and sizes (+, -, *): 't' is neither "
     "an index of an enclosing 'for' nor a size", (12, 29)),
    ("    N = 3 ", "    N = 3/2 ", "a size is an integer expression of family indices and sizes "
     "(+, -, *): this is not one", (3, 10)),
    ("    N = 3 ", "    N = 1 - 3 ", "size 'N' is -2: a size is a non-negative integer", (3, 9)),
    ("    for i in 1..N - 1:", "    for i 1..N - 1:", "expected 'in' after 'for i', as in "
     "'for i in 1..N', found '1'", (11, 11)),
    ("    for i in 1..N - 1:", "    for i in 1, N:", "expected '..' between the first and the "
     "last index, as in 'for i in 1..N', found ','", (11, 15)),
    ("x[i] = i*i - mod(i, 2)", "x[i] = i*i - mod(i, 0)",
     "an argument of mod() is an integer expression of family indices and sizes (+, -, *): "
     "mod(a, b) needs b > 0, here b = 0", (17, 22)),
    ("definitions:\n", "definitions:\n    x_2 = 1\n", "'x_2' is also the name of the element x[2]; "
     "rename one of them", (11, 5)),
    ("    N = 3 ", "    N = 2000000 ", f"the families unroll to more than {MAX_ELEMENTS} "
     "statements and terms; the compiler's limit", (5, 5)),
])
def test_family_errors(old, new, message, where):
    d = _the_error(_run(_edit(old, new)))
    assert d.message == message, d.render()
    assert _at(d) == where, d.render()
    rendered = d.render()
    assert rendered.startswith(f"demo.socs:{where[0]}:{where[1]}: error: ")
    assert "^" in rendered                          # the source line and a caret


def test_an_element_used_outside_its_range_names_the_declaration():
    d = _the_error(_run(_edit("p[i] = m*x[i]'", "p[i] = m*x[i + 1]'")))
    assert d.message == "x[4] is not declared: its elements are x[1..3]"
    assert d.notes[0][0] == "declared here" and d.notes[0][1].line == 6


def test_a_broken_family_header_skips_its_body():
    comp = _run(_edit("    for i in 1..N - 1:", "    for i in 1..N - 1"))
    errs = _errors(comp)
    assert errs[0].message == "expected ':' at the end of 'for ... in first..last', found end of line"
    assert _at(errs[0]) == (11, 22)
    # the body was not read: the uses of what it declares are not reported again
    assert len(errs) == 1


def test_empty_family_and_shadowed_index():
    errs = _errors(_run(_edit("        s[i] = x[i + 1] - x[i]     \"stretch of spring {i}\"\n", "")))
    assert ((errs[0].message, _at(errs[0]))
            == ("empty family: indent its statements under 'for ...:'", (11, 5)))
    assert [d.message for d in errs[1:]] == ["unknown indexed family 's' in s[1]"]  # not "empty section"
    text = _edit("    for i in 1..N:\n        x[i]", "    for i in 1..N:\n        for i in 1..2:\n"
                 "            x[i]")
    errs = _errors(_run(text))
    assert errs[0].message == "index 'i' is already the index of an enclosing 'for'"


def test_sizes_section_errors():
    d = _the_error(_run(_edit("    N = 3               \"number of beads\"",
                              "    N = 3\n    N = 4")))
    assert d.message == "size 'N' declared twice" and _at(d) == (4, 5)
    comp = _run(_edit("    N = 3               \"number of beads\"", "    N = 3\n    N = 4"),
                until="families")
    coords = next(s for s in comp.unrolled.sections if s.kind == "coordinates")
    assert len(coords.statements) == 3                 # the first declaration stands
    comp = _run(BEADS_FLAT, sizes={"N": 2})
    assert _the_error(comp).message == "no size 'N': the spec has no 'sizes' section"


def test_family_errors_reach_the_command_line(tmp_path, capsys):
    path = tmp_path / "demo.socs"
    path.write_text(_edit("s[i] = x[i + 1] - x[i]", "s[i] = x[i + 2] - x[i]"))
    assert cli.main(["compile", "-o", str(tmp_path / "out"), str(path)]) == 1
    err = capsys.readouterr().err
    assert "demo.socs:12:16: error: x[4] is not declared: its elements are x[1..3]" in err
    assert "s[i] = x[i + 2] - x[i]" in err and "^~~~~~~~" in err
    assert not (tmp_path / "out").exists()


def test_an_indexed_label_is_explained():
    text = _edit("outputs:\n    for i in 1..N:\n        p[i] = m*x[i]'",
                 "outputs:\n    for i in 1..N:\n        mom[i]: p[i] = m*x[i]'")
    d = _the_error(_run(text))
    assert d.message == ("a label is a plain name: in a family, 'mom:' labels the statements "
                         "mom_1, mom_2, ... (the index is added)")
    assert _at(d) == (21, 9)


def test_a_family_on_the_header_line_is_one_error():
    # found by tests/test_fuzz.py: the body's x[i] has no enclosing 'for'
    text = _edit("coordinates M:\n    for i in 1..N:", "coordinates M:    for i in 1..N:")
    errs = _errors(_run(text))
    assert [(d.message, _at(d)) for d in errs] == [
        ("unexpected 'for' after section header; statements go on the following lines", (4, 19)),
        ("an index is an integer expression of family indices and sizes (+, -, *): 'i' is "
         "neither an index of an enclosing 'for' nor a size", (5, 11))]
    assert not [d for d in _run(text).diagnostics if "x_" in d.message]   # no placeholder


def test_a_huge_size_is_refused_before_anything_is_unrolled():
    # the ranges are lazy: the limit is checked before a list of 10^30 indices is built
    d = _the_error(_run(BEADS, sizes={"N": 10 ** 30}))
    assert d.message == (f"the families unroll to more than {MAX_ELEMENTS} statements and "
                         "terms; the compiler's limit")
    assert _at(d) == (5, 5)


def test_families_without_elements_leave_a_section_with_no_statement():
    errs = _errors(_run(BEADS, sizes={"N": 0}))
    assert (errs[0].message, _at(errs[0])) == (
        "section 'coordinates M' has no statement once its families are unrolled (N = 0)", (4, 1))
    assert not any("empty section" in d.message for d in errs)
