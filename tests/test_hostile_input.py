"""Hostile and odd input in the front end (issue 17, classes 2, 3 and 7).

Class 2, hangs: non-ASCII digits, a lexer rule that consumes nothing, input
without bounds (file size, line length, tokens).  Class 3, internal errors:
deep nesting (parser depth limit, and legal-depth expressions through the
stages), exact numbers too long to print.  Class 7, diagnostics: misspelt
section headers and subsystem roles, forward references, division by zero in
defaults, look-alike characters, CR and CRLF line ends, a BOM.

Every case is a located error with exit status 1 (never a traceback, never
exit 3), found fast.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import unicodedata

import pytest

from conftest import BASE_SPEC, REPO, edit
from socs_compiler import cli
from socs_compiler.diagnostics import MAX_ERRORS, Diagnostics, Source
from socs_compiler.frontend.rules import MAX_NUMBER_DIGITS
from socs_compiler.frontend.syntax import lexer, parse, read_source
from socs_compiler.frontend.syntax.confusables import looks_like, unconfused
from socs_compiler.frontend.syntax.lexer import (MAX_FILE_BYTES, MAX_LINE_LENGTH, MAX_TOKENS,
                                                 tokenize)
from socs_compiler.frontend.syntax.parser import MAX_NESTING_DEPTH

THERMO_SPEC = (REPO / "specs" / "thermodynamic" / "wagon_isolated.socs").read_text(encoding="utf-8")


# a hang guard, not a performance test: generous, so that a loaded CI machine passes
HANG_SECONDS = 60.0


def errors(comp):
    return [d for d in comp.diagnostics if d.severity == "error"]


def the_error(comp):
    errs = errors(comp)
    assert len(errs) == 1, "\n".join(d.render() for d in comp.diagnostics)
    return errs[0]


def at(d):
    return d.location.line, d.location.col


def check_exit(write_spec, capsys, text, *flags) -> tuple[int, str]:
    """socs check [flags] on text, in process: (exit status, stderr)."""
    path = write_spec(text)
    status = cli.main(["check", *flags, str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    return status, err


# ---------------------------------------------------------------------------
# class 2: non-ASCII digits, progress of the lexer, limits on the input
# ---------------------------------------------------------------------------
NON_ASCII_DIGITS = [
    # (line key, new line, column of the error, words of the message)
    ("lagrangian", "    L = m*x'²/2 - U", 13, "write ^2"),
    ("lagrangian", "    L = m*x'^٢/2 - U", 14, "write 2"),
    ("param_m", "    m > 0 = 1e²", 13, "write 1e2"),
    ("param_m", "    m > 0 = ٤", 13, "write 4"),
    ("param_m", "    m > 0 = ３", 13, "write 3"),
    ("param_m", "    m > 0 = 1 + ²³", 17, "write ^23"),
    ("lagrangian", "    L = m*x'^2/2 - U + 0*x₂", 27, "write _2"),
]


@pytest.mark.parametrize("key, line, col, words", NON_ASCII_DIGITS,
                         ids=[c[1].strip() for c in NON_ASCII_DIGITS])
def test_a_non_ascii_digit_is_one_located_error_fast(compile_text, key, line, col, words):
    t0 = time.perf_counter()
    comp = compile_text(edit(BASE_SPEC, **{key: line}))
    assert time.perf_counter() - t0 < HANG_SECONDS
    d = the_error(comp)
    assert "non-ASCII digit" in d.message and words in d.message, d.message
    assert d.location.col == col, d.render()


def test_every_unicode_digit_is_refused_and_lexing_ends():
    """Every decimal digit of Unicode but 0-9, in a number, after a prime, in an
    exponent and in a name: an error, and the lexer moves on (it once looped)."""
    digits = [chr(c) for c in range(0x80, 0x30000)
              if unicodedata.category(chr(c)) == "Nd"]
    assert len(digits) > 500
    t0 = time.perf_counter()
    for ch in digits:
        for text in (f"k = {ch}", f"y = x'{ch}", f"k = 1e{ch}", f"x{ch} = 1", f"k = 1{ch}2"):
            diags = Diagnostics()
            toks = tokenize(Source("t", text), diags)
            assert diags.has_errors, text
            assert "non-ASCII digit" in diags.errors()[0].message, text
            assert all(t.text.isascii() for t in toks if t.kind == "NUMBER"), text
    assert time.perf_counter() - t0 < HANG_SECONDS


def test_a_lexer_step_without_progress_is_an_error_not_a_hang(monkeypatch):
    """The guard of the lexer's loop: a rule that matches without consuming input
    (here a broken number scanner) becomes a located error, and lexing ends."""
    monkeypatch.setattr(lexer, "_scan_number", lambda line, col: col)
    diags = Diagnostics()
    t0 = time.perf_counter()
    tokenize(Source("t", "k = 12 + x\nq = 3"), diags)
    assert time.perf_counter() - t0 < HANG_SECONDS
    msgs = [(d.message, d.location.line, d.location.col) for d in diags.errors()]
    assert ("cannot read the character '1' (U+0031 DIGIT ONE)", 1, 5) in msgs
    assert any(line == 2 for _, line, _ in msgs)


def test_dev_zero_is_refused_at_once():
    """socs check /dev/zero: at most MAX_FILE_BYTES + 1 bytes are read (it once grew to 14 GB)."""
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "socs_compiler.cli", "check", "/dev/zero"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 1, proc.stderr
    assert f"/dev/zero:1:1: error: file too large (more than {MAX_FILE_BYTES} bytes" in proc.stderr


def test_a_file_past_the_size_limit(tmp_path, write_spec, capsys):
    path = tmp_path / "big.socs"
    with open(path, "wb") as fh:
        fh.write(BASE_SPEC.encode())
        fh.write(b"#" * (MAX_FILE_BYTES + 1 - len(BASE_SPEC)))
    assert cli.main(["check", str(path)]) == 1
    assert "file too large" in capsys.readouterr().err
    # the same text given to the API as a Source
    diags = Diagnostics()
    parse(Source("t", "x" * (MAX_FILE_BYTES + 1)), diags)
    assert [d.message for d in diags.errors()] == [
        f"spec too large ({MAX_FILE_BYTES + 1} characters; at most {MAX_FILE_BYTES})"]


def test_line_length_limit(compile_text):
    ok = compile_text(BASE_SPEC + "# " + "c" * (MAX_LINE_LENGTH - 2) + "\n")
    assert not errors(ok)
    long = "    L = m*x'^2/2 - U" + " + x" * (MAX_LINE_LENGTH // 4)
    d = the_error(compile_text(edit(BASE_SPEC, lagrangian=long)))
    assert d.message == f"line too long ({len(long)} characters; at most {MAX_LINE_LENGTH})"
    assert at(d) == (12, MAX_LINE_LENGTH + 1)
    # the message shows a window of the line, not 10000 characters
    assert max(len(line) for line in d.render().splitlines()) < 300


def test_token_limit(monkeypatch):
    assert MAX_TOKENS == 1_000_000
    monkeypatch.setattr(lexer, "MAX_TOKENS", 40)
    diags = Diagnostics()
    tree = parse(Source("t", BASE_SPEC), diags)
    assert [d.message for d in diags.errors()][:1] == ["spec too large (more than 40 tokens)"]
    assert tree is not None


def test_errors_are_capped(compile_text):
    """A file of stray characters: MAX_ERRORS errors kept, fast (not millions)."""
    t0 = time.perf_counter()
    comp = compile_text(BASE_SPEC + ("$" * 5000 + "\n") * 50)
    assert time.perf_counter() - t0 < HANG_SECONDS
    errs = errors(comp)
    assert len(errs) == MAX_ERRORS
    assert "too many errors" in errs[-1].render()


# ---------------------------------------------------------------------------
# class 3: nesting and exact numbers
# ---------------------------------------------------------------------------
def _lagrangian(extra: str) -> str:
    return edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - U + " + extra)


TOO_DEEP = {
    "500 parentheses": _lagrangian("(" * 500 + "x" + ")" * 500),
    "200 nested sin": _lagrangian("sin(" * 200 + "x" + ")" * 200),
    # newlines inside parentheses are ignored: 10000 signs over 100 lines
    "10000 unary minus": _lagrangian("(" + ("- " * 100 + "\n") * 100 + "x)"),
    "a^a^...^a": _lagrangian("x^" * 500 + "x"),
    "deep default": edit(BASE_SPEC, param_mu="    mu > 0 = " + "(" * 300 + "1" + ")" * 300),
}


@pytest.mark.parametrize("text", TOO_DEEP.values(), ids=TOO_DEEP.keys())
def test_deep_nesting_is_a_located_error(write_spec, capsys, text):
    t0 = time.perf_counter()
    status, err = check_exit(write_spec, capsys, text)
    assert time.perf_counter() - t0 < HANG_SECONDS
    assert status == 1
    assert f"error: expression nested too deeply (more than {MAX_NESTING_DEPTH} levels" in err
    first = err.splitlines()[0]
    assert first.split(":")[1] in ("9", "12")           # located on its line


LEGAL_DEPTH = {
    "parentheses": _lagrangian("(" * (MAX_NESTING_DEPTH - 2) + "x" + ")" * (MAX_NESTING_DEPTH - 2)),
    "unary minus": _lagrangian("(" + "- " * (MAX_NESTING_DEPTH - 3) + "x)"),
    "nested sin in L": _lagrangian("sin(" * 40 + "x" + ")" * 40),
    "nested sin in a default": edit(BASE_SPEC, param_mu="    mu > 0 = 1 + " + "sin(" * (MAX_NESTING_DEPTH - 3)
                                    + "1" + ")" * (MAX_NESTING_DEPTH - 3) + "^2"),
    "a product of 1500 factors": _lagrangian("0*x" + "*x" * 1500),
}


@pytest.mark.parametrize("text", LEGAL_DEPTH.values(), ids=LEGAL_DEPTH.keys())
def test_legal_depth_goes_through_every_check_stage(write_spec, capsys, text):
    """Nesting within the limit: parsed, built in sympy, differentiated, analysed."""
    status, err = check_exit(write_spec, capsys, text, "-q")
    assert status == 0, err


GROWING = {
    # legal, but the later stages differentiate, expand and cancel them: minutes before
    "L to the 30th": (edit(BASE_SPEC, lagrangian="    L = (m*x'^2/2 - U)^30"),
                      "power too large: expanding this power of a sum to the 30 gives a "
                      "polynomial of degree 90 (at most 32)"),
    "a power of a quotient": (_lagrangian("((x + 1)/x)^600"),
                              "expanding this power of a sum to the 600 gives a polynomial of "
                              "degree 600"),
    "sin of x' nested 17 deep": (_lagrangian("sin(" * 17 + "m*x'^2" + ")" * 17),
                                 "functions of velocities nested too deeply: 17 calls"),
    "through a definition": (edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - U + " + "sin(" * 8
                                  + "w" + ")" * 8).replace(
        "lagrangian:", "definitions:\n    w = " + "sin(" * 9 + "x'" + ")" * 9 + "\nlagrangian:"),
                             "functions of velocities nested too deeply: 17 calls"),
}


@pytest.mark.parametrize("key", GROWING)
def test_fast_growing_expressions_are_refused_at_once(write_spec, capsys, key):
    text, message = GROWING[key]
    t0 = time.perf_counter()
    status, err = check_exit(write_spec, capsys, text)
    assert time.perf_counter() - t0 < 10
    assert status == 1 and message in err, err
    assert err.count("error:") == 1, err


def test_growth_up_to_the_limits_is_fine(write_spec, capsys):
    """Degree 32 and 16 levels around a velocity: compiled (no budget on positions)."""
    text = _lagrangian("(x^2 + 1)^16 + " + "sin(" * 16 + "x'" + ")" * 16)
    status, err = check_exit(write_spec, capsys, text, "-q")
    assert status == 0, err


HUGE_NUMBERS = {
    "10^4400": "10^4400",
    "(10^99)^50": "(10^99)^50",
    "2^100000": "2^100000",
    "10^999*10^999": "10^999*10^999",
    "1e308 four times": "1e308*1e308*1e308*1e308",
    "exp(5000*log(10))": "exp(5000*log(10))",
    "exp(10^999*log(10))": "exp(10^999*log(10))",
    "sqrt(10^999)^1000": "sqrt(10^999)^1000",
    "(2/3)^5000": "(2/3)^5000",
}


@pytest.mark.parametrize("expr", HUGE_NUMBERS.values(), ids=HUGE_NUMBERS.keys())
@pytest.mark.parametrize("quiet", [(), ("-q",)], ids=["check", "check -q"])
def test_exact_numbers_past_the_limit_are_errors(write_spec, capsys, expr, quiet):
    """check and check -q agree: exit 1 with a located 'number too large' (they once
    exited 3 and 0, past Python's 4300-digit limit on printing integers)."""
    t0 = time.perf_counter()
    status, err = check_exit(write_spec, capsys, edit(BASE_SPEC, param_m=f"    m > 0 = {expr}"),
                             *quiet)
    assert time.perf_counter() - t0 < HANG_SECONDS
    assert status == 1, err
    assert "demo.socs:8:" in err and "error: number too large" in err, err


def test_coefficients_are_bounded_too(compile_text):
    d = the_error(compile_text(_lagrangian("x*10^999*10^999")))
    assert d.message.startswith("number too large") and d.location.line == 12


def test_numbers_up_to_the_limit_are_fine(write_spec, capsys):
    assert MAX_NUMBER_DIGITS == 1000
    text = edit(BASE_SPEC, param_m=f"    m > 0 = 10^{MAX_NUMBER_DIGITS - 1}/10^{MAX_NUMBER_DIGITS - 1}",
                lagrangian="    L = m*x'^2/2 - U + 0*x*10^999")
    status, err = check_exit(write_spec, capsys, text)
    assert status == 0, err


def test_index_integers_are_bounded(compile_text):
    text = """\
system fam "a family"
sizes:
    N = 1000000000000000000000000000000000000000000000000000000000000*1000000000000000000000000000000000000000000000000000000000000
coordinates M:
    for i in 1..N:
        x[i]
parameters:
    m > 0 = 1
lagrangian:
    L = m*x[1]'^2/2
"""
    comp = compile_text(text)
    assert any("past 1e+100" in d.message and d.location.line == 3 for d in errors(comp)), \
        [d.render() for d in comp.diagnostics]


# ---------------------------------------------------------------------------
# class 7: diagnostics
# ---------------------------------------------------------------------------
MISSPELT_SECTIONS = [
    ("parameters:", "paramters:", "parameters"),
    ("lagrangian:", "lagrangain:", "lagrangian"),
    ("kinematic:", "kinematc:", "kinematic"),
    ("variational:", "variatonal:", "variational"),
    ("coordinates T:", "coordinats T:", "coordinates"),
]


@pytest.mark.parametrize("right, wrong, meant", MISSPELT_SECTIONS, ids=[m[1] for m in MISSPELT_SECTIONS])
def test_a_misspelt_section_header_is_one_error(compile_text, right, wrong, meant):
    text = BASE_SPEC.replace(right, wrong)
    line = text.split("\n").index(wrong) + 1
    d = the_error(compile_text(text))
    assert d.message == f"unknown section '{wrong.split()[0].rstrip(':')}'; did you mean '{meant}'?"
    assert at(d) == (line, 1)


def test_a_misspelt_first_section_and_outputs(compile_text):
    text = BASE_SPEC.replace("coordinates M:", "coordnates M:") + "outptus:\n    E = m*x'^2/2\n"
    comp = compile_text(text)
    assert [d.message for d in errors(comp)] == [
        "unknown section 'coordnates'; did you mean 'coordinates'?",
        "unknown section 'outptus'; did you mean 'outputs'?"]


@pytest.mark.parametrize("right, wrong, meant", [
    ("    entropy: S ", "    entropie: S ", "entropy"),
    ("    temperature: T", "    temperatur: T", "temperature"),
    ("    energy: U ", "    enrgy: U ", "energy"),
])
def test_a_misspelt_subsystem_role_is_one_error(compile_text, right, wrong, meant):
    assert right in THERMO_SPEC
    text = THERMO_SPEC.replace(right, wrong)
    d = the_error(compile_text(text))
    word = wrong.split(":")[0].strip()
    assert d.message == f"unknown role '{word}'; did you mean '{meant}'?"
    assert d.location.col == 5


def test_an_unknown_role_lists_the_roles(compile_text):
    comp = compile_text(THERMO_SPEC.replace("    entropy: S ", "    zzz: S "))
    assert any(d.message.startswith("unknown role 'zzz' (a subsystem line is 'ROLE: NAME'")
               for d in errors(comp))


def test_a_forward_reference_in_a_default_says_declared_later(compile_text):
    d = the_error(compile_text(edit(BASE_SPEC, param_m="    m > 0 = 2*mu")))
    assert d.message == ("'mu' is declared later, at line 9: a default may use only the "
                         "parameters declared before it")
    assert at(d) == (8, 15)
    assert d.notes[0][0] == "'mu' is declared here" and at_note(d) == (9, 5)


def at_note(d):
    loc = d.notes[0][1]
    return loc.line, loc.col


def test_a_later_definition_says_declared_later(compile_text):
    text = BASE_SPEC.replace("lagrangian:", "definitions:\n    a = 2*b\n    b = x\nlagrangian:")
    d = the_error(compile_text(text))
    assert d.message.startswith("'b' is declared later, at line 13")


@pytest.mark.parametrize("key, line, col", [
    ("param_mu", "    mu > 0 = 1/(m-1)", 15),
    ("param_mu", "    mu > 0 = 2 + m/(m - m*1)", 19),
])
def test_division_by_zero_in_a_default(compile_text, key, line, col):
    d = the_error(compile_text(edit(BASE_SPEC, **{key: line})))
    assert d.message == "division by zero"
    assert at(d) == (9, col)


def test_division_by_zero_in_an_initial_value(compile_text):
    d = the_error(compile_text(BASE_SPEC + "initial:\n    x = 1/(m - 1)\n"))
    assert d.message == "division by zero"
    assert at(d) == (20, 10)


CONFUSABLES = [
    # (line key, new line, column, message)
    ("cv_work", "    work: mu*x'*Δx = δU", 17,
     "unknown name 'Δx'; did you mean 'δx', a variation? (U+0394 GREEK CAPITAL LETTER DELTA "
     "looks like the variation sign δ)"),
    ("cv_work", "    work: mu*x'*ẟx = δU", 17,
     "unknown name 'ẟx'; did you mean 'δx', a variation? (U+1E9F LATIN SMALL LETTER DELTA "
     "looks like the variation sign δ)"),
    ("lagrangian", "    L = m*\u0445'^2/2 - U", 11,
     "unknown name 'х'; did you mean 'x'? (U+0445 CYRILLIC SMALL LETTER HA looks like x)"),
    ("ck_state", "    state: U = nu*\u03a4", 19,
     "unknown name 'Τ'; did you mean 'T'? (U+03A4 GREEK CAPITAL LETTER TAU looks like T)"),
    ("ck_state", "    state: U = nu*T + 0*c\u03bfs(x)", 25,
     "unknown function 'cοs'; did you mean 'cos'? (U+03BF GREEK SMALL LETTER OMICRON looks like o)"),
    ("cv_work", "    work: mu*x'*\u2206x = δU", 17,
     "unexpected character '∆' (U+2206 INCREMENT); did you mean 'δ'?"),
    ("coord_x", "    \u0445                   \"position\"", 5, None),
]


@pytest.mark.parametrize("key, line, col, message", CONFUSABLES, ids=[c[1].strip() for c in CONFUSABLES])
def test_look_alike_letters_get_a_hint(compile_text, key, line, col, message):
    comp = compile_text(edit(BASE_SPEC, **{key: line}))
    d = errors(comp)[0]
    assert at(d) == (LINE_OF[key], col), d.render()
    if message is not None:
        assert d.message == message
    else:
        assert "U+" in d.message and "looks like" in d.message, d.message


LINE_OF = {"cv_work": 18, "lagrangian": 12, "ck_state": 14, "coord_x": 3}


def test_confusable_table():
    assert looks_like("х") == "x" and looks_like("ο") == "o" and looks_like("Δ") == "δ"
    assert looks_like("ｘ") == "x" and looks_like("x") is None and looks_like("δ") is None
    assert unconfused("Δх") == ("δx", ["U+0394 GREEK CAPITAL LETTER DELTA looks like the "
                                      "variation sign δ",
                                      "U+0445 CYRILLIC SMALL LETTER HA looks like x"])


@pytest.mark.parametrize("newline", ["\r", "\r\n"], ids=["CR", "CRLF"])
def test_cr_and_crlf_line_ends_give_the_right_lines(compile_text, newline):
    text = edit(BASE_SPEC, lagrangian="    L = m*x'^2/2 - W")
    lf = the_error(compile_text(text))
    d = the_error(compile_text(text.replace("\n", newline).encode()))
    assert at(d) == at(lf) == (12, 20)
    assert d.render().splitlines()[1] == "        L = m*x'^2/2 - W"


def test_a_bom_does_not_shift_the_columns_of_line_1(compile_text):
    text = BASE_SPEC.replace('"a wagon with friction"', '"a wagon" )')
    plain = the_error(compile_text(text))
    bom = the_error(compile_text(b"\xef\xbb\xbf" + text.encode()))
    assert at(bom) == at(plain) == (1, 23)
    assert bom.render() == plain.render()


def test_invalid_utf8_is_located_in_characters(write_spec, capsys):
    data = BASE_SPEC.encode().replace(b'"position"', b'"pos\xc3\xa9\xfftion"')
    status, err = check_exit(write_spec, capsys, data)
    assert status == 1
    assert "demo.socs:3:30: error: file is not valid UTF-8 (byte 0xff)" in err


def test_read_source_normalizes(tmp_path):
    path = tmp_path / "a.socs"
    path.write_bytes(b"\xef\xbb\xbfsystem a\r\nb\rc\n")
    assert read_source(str(path)).text == "system a\nb\nc\n"


def test_a_recursion_error_in_a_stage_is_a_located_error(monkeypatch, write_spec, capsys):
    """The last net under the depth limit: a stage that still runs past Python's
    recursion limit gives a located error and exit 1, not exit 3."""
    import socs_compiler.driver as driver

    def too_deep(*args):
        raise RecursionError("maximum recursion depth exceeded")
    monkeypatch.setattr(driver, "eliminate_variations", too_deep)
    status, err = check_exit(write_spec, capsys, BASE_SPEC)
    assert status == 1
    assert "demo.socs:12:5: error: the model is nested too deeply for the variational stage" in err


def test_stages_run_with_recursion_headroom(monkeypatch):
    import socs_compiler.driver as driver
    seen = []
    monkeypatch.setattr(driver, "parse", lambda *a: seen.append(sys.getrecursionlimit()) or None)
    before = sys.getrecursionlimit()
    driver.run(Source("t.socs", "system a\n"), until="parse")
    assert seen == [max(before, driver.RECURSION_LIMIT)]
    assert sys.getrecursionlimit() == before


def test_a_non_ascii_digit_exits_1(write_spec, capsys):
    status, err = check_exit(write_spec, capsys, edit(BASE_SPEC, lagrangian="    L = m*x'²/2 - U"))
    assert status == 1
    assert "demo.socs:12:13: error: non-ASCII digit '²' (U+00B2 SUPERSCRIPT TWO); write ^2" in err


POWERS_OF_SUMS = {
    "coefficients": "((x + 1/3/2e308))^400",
    "terms": "(x + U + m + mu + nu)^40",
    "a power of a power": "((x + 1/3/2e308)^20)^20",
}


@pytest.mark.parametrize("expr", POWERS_OF_SUMS.values(), ids=POWERS_OF_SUMS.keys())
def test_a_power_of_a_sum_too_large_to_expand(compile_text, expr):
    """Later stages expand powers of sums: refused before, with the size it would have."""
    d = the_error(compile_text(_lagrangian(expr)))
    assert d.message.startswith("power too large: expanding this power of a sum"), d.message
    assert d.location.line == 12
