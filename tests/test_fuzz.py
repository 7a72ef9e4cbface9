"""Fuzz: no input produces a traceback.

Real specs from specs/ are mutated (characters deleted, inserted or replaced from
an alphabet of the language's own characters, lines duplicated, dropped or
swapped, the file truncated) and fed to ``socs check``, which must answer with
exit status 0 or 1, never 3 (internal error) and never raise; and to the
driver, which must never raise.  ``derandomize=True`` makes the examples the
same on every run, so CI is deterministic.
"""

from __future__ import annotations

import contextlib
import io
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import BASE_SPEC, SPEC_PATHS
from socs_compiler import cli
from socs_compiler.driver import run

SPEC_TEXTS = [p.read_text(encoding="utf-8") for p in SPEC_PATHS] + [BASE_SPEC]

# characters and fragments of the language, and some that are not in it
ALPHABET = list("()'δ^*=:\"#\n0123456789xTUSPVmgLtabc +-/.,[]<>_eE\t\\") + ["\u00a0", "\u2028",
                                                                          "\x00", "é"]
FRAGMENTS = ["δ", "delta(", "der(", "x''", "'''", "==", "9^9^9", ")", "(", "log(", ", 2)",
             "coordinates M:", "coordinates T:", "kinematic:", "variational:", "lagrangian:",
             "parameters:", "initial:", "outputs:", "definitions:", "system s \"d\"",
             "for i in 1..N:", "[1]", "L = ", " > 0", " = 1/0", "1e400", "0.", "x^1000",
             "pi", "t", "**", "^-", "\"", "__import__('os')", "atan2(x)", "sqrt(-1)"]

_settings = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def mutants(draw) -> str:
    text = draw(st.sampled_from(SPEC_TEXTS))
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["delete", "insert", "insert", "replace", "fragment",
                                   "fragment", "dup_line", "drop_line", "swap_lines",
                                   "truncate"]))
        n = len(text)
        if op in ("delete", "insert", "replace", "fragment", "truncate"):
            i = draw(st.integers(0, n))
        if op == "delete" and n:
            j = min(n, i + draw(st.integers(1, 8)))
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + draw(st.text(st.sampled_from(ALPHABET), min_size=1, max_size=4)) \
                + text[i:]
        elif op == "replace" and n:
            text = text[:i] + draw(st.sampled_from(ALPHABET)) + text[i + 1:]
        elif op == "fragment":
            text = text[:i] + draw(st.sampled_from(FRAGMENTS)) + text[i:]
        elif op == "truncate":
            text = text[:i]
        else:
            lines = text.split("\n")
            a = draw(st.integers(0, max(0, len(lines) - 1)))
            if op == "dup_line":
                lines.insert(a, lines[a])
            elif op == "drop_line":
                del lines[a]
            else:
                b = draw(st.integers(0, max(0, len(lines) - 1)))
                lines[a], lines[b] = lines[b], lines[a]
            text = "\n".join(lines)
    return text


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("fuzz"))


def _write(workdir: str, text: str) -> str:
    path = os.path.join(workdir, "mutant.socs")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


@pytest.mark.slow
@_settings
@given(text=mutants())
def test_socs_check_never_fails_internally(workdir, text):
    path = _write(workdir, text)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(["check", path])
    assert status in (0, 1), err.getvalue()
    assert "internal error" not in err.getvalue()
    assert "Traceback" not in out.getvalue() + err.getvalue()
    if status == 1:
        assert "error" in err.getvalue()


@pytest.mark.slow
@_settings
@given(text=mutants())
def test_the_driver_never_raises(workdir, text):
    path = _write(workdir, text)
    comp = run(path)                          # every stage; must not raise
    for d in comp.diagnostics:
        d.render()                             # every diagnostic can be printed
        if d.location is not None:
            assert d.location.line >= 1 and d.location.col >= 1


@_settings
@given(data=st.binary(max_size=200))
def test_arbitrary_bytes_never_raise(workdir, data):
    path = os.path.join(workdir, "bytes.socs")
    with open(path, "wb") as fh:
        fh.write(data)
    comp = run(path, until="model")
    assert comp.model is None or comp.ok
