"""Diagnostics like a compiler's: one test per mistake, asserting its message and line:col.

Each test starts from the warning-free BASE_SPEC of conftest.py and changes one line
(or removes something), so that the only diagnostic expected is the one under test.
"""

from __future__ import annotations

import re

import pytest

from conftest import BASE_SPEC, LINE, edit
from socs_compiler import cli
from socs_compiler.diagnostics import Diagnostic, Diagnostics, Location, Source, did_you_mean


def errors(comp) -> list[Diagnostic]:
    return [d for d in comp.diagnostics if d.severity == "error"]


def the_error(comp) -> Diagnostic:
    errs = errors(comp)
    assert len(errs) == 1, "\n".join(d.render() for d in comp.diagnostics)
    return errs[0]


def at(d: Diagnostic) -> tuple[int, int]:
    assert d.location is not None
    return d.location.line, d.location.col


def test_base_spec_is_clean(compile_text):
    comp = compile_text(BASE_SPEC)
    assert comp.diagnostics == ()
    assert comp.model is not None


# ---------------------------------------------------------------------------
# syntax
# ---------------------------------------------------------------------------
def test_syntax_error(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - * U")))
    assert "expected an expression, found '*'" in d.message
    assert at(d) == (12, 20)


def test_syntax_error_in_a_statement_does_not_make_its_section_empty(compile_text):
    comp = compile_text(edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 -"))
    assert not any("empty section" in d.message for d in comp.diagnostics)
    assert "expected an expression, found end of line" in the_error(comp).message


def test_unclosed_parenthesis(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = (m*x'^2/2 - U")))
    assert d.message == "unclosed '('"
    assert at(d) == (12, 9)                       # under the '(' that is never closed


def test_unclosed_parenthesis_of_a_call(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - log(U")))
    assert d.message == "unclosed '('"
    assert at(d) == (12, 23)


def test_unclosed_parenthesis_before_a_section_header(compile_text):
    # newlines inside ( ) are ignored, but the next section header shows that
    # the '(' was never closed: one error, at the '('
    text = edit(BASE_SPEC, ck_energy="    energy: m*x''*(x' + U' = 0")
    d = the_error(compile_text(text))
    assert d.message == "unclosed '('"
    assert at(d) == (15, 19)


def test_unclosed_parenthesis_does_not_swallow_the_next_statements(compile_text):
    # the '(' is closed at the end of its line: the statements after it are
    # read as they are, and their own mistakes are still reported
    text = edit(BASE_SPEC, param_m="    m > 0 = (1", lagrangian="    L = m*x'^2/2 - UU")
    errs = errors(compile_text(text))
    assert [(d.message, at(d)) for d in errs] == [
        ("unclosed '('", (8, 13)), ("unknown name 'UU'; did you mean 'U'?", (12, 20))]


def test_multiline_expression_inside_parentheses(compile_text):
    text = edit(BASE_SPEC, lagrangian="    L = (m*x'^2/2\n         - U)   # wrapped")
    comp = compile_text(text)
    assert comp.ok and comp.diagnostics == ()


def test_unmatched_closing_parenthesis(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = m*x'^2/2) - U")))
    assert d.message == "unmatched ')'"
    assert at(d) == (12, 17)


def test_mismatched_brackets(compile_text):
    comp = compile_text(edit(BASE_SPEC, lagrangian="    L = m*(x'^2/2] - U"))
    d = errors(comp)[0]
    assert d.message == "']' does not match '('"
    assert at(d) == (12, 18)
    assert d.notes[0][0] == "opened here" and d.notes[0][1].col == 11


def test_double_equals(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U == nu*T")))
    assert "'==' is not an operator of the language" in d.message
    assert at(d) == (14, 14)


def test_missing_operator_has_a_note(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = 2T")))
    assert d.message == "missing operator between '2' and 'T'"
    assert at(d) == (14, 17)
    assert d.notes == (("write '2*T' for a product", None),)


def test_two_equals_signs(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu*T = 3")))
    assert d.message == "an equation has a single '='"
    assert at(d) == (14, 21)


def test_unexpected_character(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu*T $")))
    assert d.message == "unexpected character '$'"
    assert at(d) == (14, 21)


def test_unterminated_string(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, coord_x='    x   "position')))
    assert d.message == "unterminated string"
    assert at(d) == (3, 9)


def test_index_on_a_name_that_is_no_family(compile_text):
    # x[i] was reserved syntax; families are tested in test_families.py
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U[1] = nu*T")))
    assert d.message == "'U' is not an indexed family: write U without an index"
    assert at(d) == (14, 12)


def test_bad_header(compile_text):
    text = "sistem demo\n" + BASE_SPEC.split("\n", 1)[1]
    d = the_error(compile_text(text))
    assert "a spec starts with 'system NAME \"description\"', found 'sistem'" in d.message
    assert at(d) == (1, 1)


# ---------------------------------------------------------------------------
# names
# ---------------------------------------------------------------------------
def test_unknown_symbol_with_did_you_mean(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nuu*T")))
    assert d.message == "unknown name 'nuu'; did you mean 'nu'?"
    assert at(d) == (14, 16)


def test_unknown_symbol_without_a_close_name(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu*zzzzq")))
    assert d.message == "unknown name 'zzzzq'"
    assert at(d) == (14, 19)


def test_unknown_function_with_did_you_mean(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu*lgo(T)")))
    assert d.message == "unknown function 'lgo'; did you mean 'log'?"
    assert at(d) == (14, 19)


def test_did_you_mean_prefers_same_first_letter():
    assert did_you_mean("Tc", ["T_c", "t", "x"]) == "; did you mean 'T_c'?"
    assert did_you_mean("qqqq", ["T_c", "x"]) == ""


def test_name_declared_twice_with_a_note_at_the_first(compile_text):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    m = 3")
    d = the_error(compile_text(text))
    assert d.message == "'m' is declared twice"
    assert at(d) == (10, 5)
    (note, where), = d.notes
    assert note == "previously declared here"
    assert (where.line, where.col) == (LINE["param_m"], 5)
    rendered = d.render()
    assert "demo.socs:8:5: note: previously declared here" in rendered


def test_coordinate_and_parameter_with_the_same_name(compile_text):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    x = 3")
    d = the_error(compile_text(text))
    assert d.message == "'x' is declared twice"
    assert at(d) == (10, 5)
    assert (d.notes[0][1].line, d.notes[0][1].col) == (3, 5)


def test_name_shadowing_a_function(compile_text):
    text = edit(BASE_SPEC, coord_x='    x                   "position"\n    log')
    d = the_error(compile_text(text))
    assert d.message == "coordinate 'log' shadows the built-in function 'log'"
    assert at(d) == (4, 5)


def test_name_shadowing_a_constant(compile_text):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    pi = 3")
    d = the_error(compile_text(text))
    assert d.message == "parameter 'pi' shadows the built-in constant 'pi'"
    assert at(d) == (10, 5)


def test_reserved_word_as_a_name(compile_text):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    t = 3")
    d = the_error(compile_text(text))
    assert d.message == "'t' is a reserved word and cannot name a parameter"
    assert at(d) == (10, 5)


def test_a_failed_declaration_does_not_cascade(compile_text):
    # mu's default is bad: one error there, none at the two uses of mu
    d = the_error(compile_text(edit(BASE_SPEC, param_mu="    mu > 0 = 1/0")))
    assert d.message == "division by zero"
    assert at(d) == (9, 15)
    d = the_error(compile_text(edit(BASE_SPEC, param_mu="    mu > 0 = (1")))
    assert d.message == "unclosed '('"


# ---------------------------------------------------------------------------
# derivatives and variations
# ---------------------------------------------------------------------------
def test_derivative_of_a_parameter(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu'*T")))
    assert "derivative of parameter 'nu': parameters are constant" in d.message
    assert at(d) == (14, 16)


def test_variation_inside_the_lagrangian(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - U*δT")))
    assert d.message.startswith("variation in the Lagrangian")
    assert at(d) == (12, 22)


def test_variation_inside_a_kinematic_constraint(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nu*delta(T)")))
    assert d.message.startswith("variation in a kinematic constraint")
    assert at(d) == (14, 19)


def test_variational_constraint_not_linear_in_the_variations(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, cv_work="    work: mu*x'*δx*δx = δU")))
    assert d.message == "variational constraint is not linear in the variations (in δx)"
    assert at(d) == (18, 11)                      # the equation, after its label


def test_variational_constraint_not_homogeneous(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, cv_work="    work: mu*x'*δx = δU + 1")))
    assert "not homogeneous in the variations" in d.message
    assert at(d) == (18, 11)


def test_variational_constraint_with_an_acceleration(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, cv_work="    work: mu*x''*δx = δU")))
    assert d.message.startswith("acceleration x'' in a variational constraint")
    assert at(d) == (18, 14)


def test_variational_constraint_with_no_variation(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, cv_work="    work: mu*x' = U")))
    assert d.message.startswith("variational constraint has no variation in it")
    assert at(d) == (18, 11)


@pytest.mark.parametrize("spelling, col", [("x'''", 15), ("(x'')'", 16), ("der(x', 2)", 19),
                                           ("der(x, 3)", 15)])
def test_third_derivative(compile_text, spelling, col):
    text = edit(BASE_SPEC, ck_energy=f"    energy: m*{spelling}*x' + U' = 0")
    d = the_error(compile_text(text))
    assert "derivative of order 3" in d.message
    assert "at most second derivatives" in d.message
    assert at(d) == (15, col)


def test_acceleration_in_the_lagrangian(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian="    L = m*x''^2/2 - U")))
    assert "the Lagrangian depends on x''" in d.message
    assert at(d) == (12, 11)


# ---------------------------------------------------------------------------
# statements and sections
# ---------------------------------------------------------------------------
def test_expression_where_an_equation_is_required(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_energy="    energy: m*x''*x' + U'")))
    assert "expected an equation 'lhs = rhs', found an expression" in d.message
    assert at(d) == (15, 13)


def test_constraint_with_no_coordinate_in_it(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: nu = 2")))
    assert d.message == "constraint with no coordinate in it"
    assert at(d) == (14, 12)


def test_coordinate_used_nowhere_is_a_warning(compile_text):
    text = edit(BASE_SPEC, coord_T='    T > 0               "temperature"\n    V > 0')
    comp = compile_text(text)
    assert errors(comp) == []
    (w,) = comp.diagnostics
    assert w.severity == "warning"
    assert w.message == "coordinate 'V' is used nowhere"
    assert at(w) == (6, 5)
    assert comp.model is not None                 # a warning does not stop the compilation
    assert re.match(r".*demo\.socs:6:5: warning: coordinate 'V' is used nowhere$",
                    w.render().splitlines()[0])


def test_parameter_used_nowhere_is_a_warning(compile_text):
    comp = compile_text(edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    k = 3"))
    (w,) = comp.diagnostics
    assert (w.severity, w.message, at(w)) == ("warning", "parameter 'k' is used nowhere", (10, 5))


def test_warnings_do_not_make_the_exit_status_1(write_spec, capsys):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    k = 3")
    path = write_spec(text)
    assert cli.main(["check", str(path)]) == 0
    err = capsys.readouterr().err
    assert "warning: parameter 'k' is used nowhere" in err
    assert "error" not in err


@pytest.mark.parametrize("header, line", [("kinematic", 13), ("variational", 16),
                                          ("lagrangian", 11), ("parameters", 7)])
def test_empty_section(compile_text, header, line):
    lines = BASE_SPEC.split("\n")
    start = line - 1
    end = start + 1
    while end < len(lines) and lines[end].startswith("    "):
        end += 1
    text = "\n".join(lines[:start + 1] + lines[end:])
    comp = compile_text(text)
    d = next(d for d in errors(comp) if "empty section" in d.message)
    assert d.message == f"empty section '{header}'"
    assert at(d) == (line, 1)


def test_empty_coordinates_section(compile_text):
    text = BASE_SPEC.replace('coordinates T:\n    T > 0               "temperature"\n'
                             '    U                   "internal energy"\n',
                             'coordinates T:\n')
    comp = compile_text(text)
    d = errors(comp)[0]
    assert d.message == "empty section 'coordinates T'"
    assert at(d) == (4, 1)


def test_missing_lagrangian(compile_text):
    text = BASE_SPEC.replace("lagrangian:\n    L = m*x'^2/2 - U\n", "")
    d = the_error(compile_text(text))
    assert d.message.startswith("no Lagrangian")
    assert at(d) == (1, 1)


def test_missing_coordinates(compile_text):
    text = "system demo\nlagrangian:\n    L = 1\n"
    d = errors(compile_text(text))[0]
    assert d.message.startswith("no coordinates")
    assert at(d) == (1, 1)


def test_section_twice(compile_text):
    d = the_error(compile_text(BASE_SPEC + "lagrangian:\n    L = 0\n"))
    assert d.message == "section 'lagrangian' appears twice"
    assert at(d) == (19, 1)
    assert d.notes[0][0] == "first here" and d.notes[0][1].line == 11


# ---------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n   \n"])
def test_empty_file(compile_text, text):
    d = the_error(compile_text(text))
    assert d.message.startswith("empty file")
    assert at(d) == (1, 1)


def test_file_that_is_not_valid_utf8(compile_text):
    data = BASE_SPEC.encode("utf-8").replace(b"position", b"posi\xfftion")
    d = the_error(compile_text(data))
    assert d.message == "file is not valid UTF-8 (byte 0xff)"
    assert at(d) == (3, 30)
    assert d.render().splitlines()[0].endswith("demo.socs:3:30: error: file is not valid UTF-8 "
                                               "(byte 0xff)")


def test_binary_file(compile_text):
    d = the_error(compile_text(b"system demo\n\x00\x01\x02"))
    assert "NUL byte" in d.message
    assert at(d) == (2, 1)


def test_path_that_does_not_exist(tmp_path):
    from socs_compiler.driver import run
    missing = tmp_path / "nope.socs"
    comp = run(str(missing), until="model")
    d = the_error(comp)
    assert d.message == f"{missing}: no such file"
    assert d.location is None
    assert d.render() == f"error: {missing}: no such file"
    assert comp.model is None


def test_directory_instead_of_a_file(tmp_path):
    from socs_compiler.driver import run
    d = the_error(run(str(tmp_path), until="model"))
    assert "is a directory" in d.message


def test_all_errors_of_a_file_in_one_run(compile_text):
    text = edit(BASE_SPEC,
                lagrangian="    L = m*x'^2/2 - UU",               # unknown name
                ck_state="    state: U = nu*δT",                 # variation in C_K
                cv_work="    work: mu*x''*δx = δU")              # acceleration in C_V
    errs = errors(compile_text(text))
    assert [at(d) for d in errs] == [(12, 20), (14, 19), (18, 14)]
    assert [d.message.split(" ")[0] for d in errs] == ["unknown", "variation", "acceleration"]


def test_all_errors_of_one_expression(compile_text):
    errs = errors(compile_text(edit(BASE_SPEC, lagrangian="    L = m*xx'^2/2 - UU")))
    assert [(d.message.split(";")[0], at(d)) for d in errs] == [
        ("unknown name 'xx'", (12, 11)), ("unknown name 'UU'", (12, 21))]


def test_syntax_and_semantic_errors_in_one_run(compile_text):
    text = edit(BASE_SPEC,
                lagrangian="    L = m*x'^2/2 - * U",              # syntax
                ck_state="    state: U = nu*TT",                 # unknown name
                cv_work="    work: mu*x'*δx*δx = δU")            # not linear
    errs = sorted(errors(compile_text(text)), key=at)
    assert [at(d) for d in errs] == [(12, 20), (14, 19), (18, 11)]


def test_cli_reports_the_count_and_exit_status_1(write_spec, capsys):
    text = edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - UU", ck_state="    state: U = nu*δT",
                cv_work="    work: mu*x''*δx = δU")
    path = write_spec(text)
    assert cli.main(["check", str(path)]) == 1
    err = capsys.readouterr().err
    assert f"{path}: 3 errors, 0 warnings" in err
    assert "Traceback" not in err


# ---------------------------------------------------------------------------
# the rendered form
# ---------------------------------------------------------------------------
def test_rendered_form_path_line_col_source_and_caret(compile_text, tmp_path):
    d = the_error(compile_text(edit(BASE_SPEC, ck_state="    state: U = nuu*T")))
    lines = d.render().split("\n")
    assert lines[0] == f"{tmp_path / 'demo.socs'}:14:16: error: unknown name 'nuu'; did you mean 'nu'?"
    assert lines[1] == "        state: U = nuu*T"             # four spaces + the source line
    caret = lines[2]
    assert set(caret.strip()) <= {"^", "~"}
    # the caret is under the offending token: same column in the shown source line
    assert caret.index("^") == lines[1].index("nuu")
    assert caret.index("^") - 4 + 1 == 16
    assert caret.strip() == "^~~"                           # '~' under the rest of the token
    assert len(lines) == 3


def test_rendered_form_with_tabs_keeps_the_caret_under_the_token(compile_text):
    text = edit(BASE_SPEC, ck_state="\tstate:\tU = nu*Tx")
    d = the_error(compile_text(text))
    assert at(d) == (14, 16)
    _, src, caret = d.render().split("\n")
    assert src[caret.index("^"):].startswith("Tx")


def test_rendered_note_has_its_own_location_and_caret(compile_text):
    text = edit(BASE_SPEC, param_mu="    mu > 0 = 1/2\n    m = 3")
    lines = the_error(compile_text(text)).render().split("\n")
    assert lines[0].endswith(":10:5: error: 'm' is declared twice")
    assert lines[3].endswith(":8:5: note: previously declared here")
    assert lines[4] == "        m > 0 = 1           \"mass\""
    assert lines[5] == "        ^"


def test_render_of_a_diagnostic_by_hand():
    src = Source("f.socs", "abc\n  x = 2y\n")
    diags = Diagnostics()
    diags.error("missing operator", Location(src, 2, 8, 1))
    diags.error("repeated at the same place", Location(src, 2, 8, 1))   # deduplicated
    diags.warning("a warning", Location(src, 1, 2, 2))
    assert [d.message for d in diags.items] == ["missing operator", "a warning"]
    assert diags.items[0].render() == "f.socs:2:8: error: missing operator\n      x = 2y\n           ^"
    assert diags.items[1].render() == "f.socs:1:2: warning: a warning\n    abc\n     ^~"
    assert diags.has_errors
