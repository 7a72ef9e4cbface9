"""Spec text in generated files goes through one escaping function per target (issue 17).

A description and a file name holding what ends a Python docstring, a C comment or
a C string, a trigraph, backslashes, control characters and non-ASCII text: the
numpy module imports without running any of it, and the C builds with the
documented flags under -Werror.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

import socs_compiler
from socs_compiler.codegen.escape import c_comment, c_string, python_docstring
from socs_compiler.runtime.build import c_compiler

HOSTILE = 'a \\"\\"\\" ; import sys; sys.exit(7) ; \\"\\"\\" */ /* ??/ ??= back\\\\slash é ✓'

SPEC = f'''system hostile "{HOSTILE}"

coordinates M:
    x

parameters:
    k > 0 = 1           "spring {HOSTILE}"

lagrangian:
    L = x'^2/2 - k*x^2/2

initial:
    x = 1
    x' = 0

outputs:
    energy = x'^2/2 + k*x^2/2   "energy {HOSTILE}"
'''

TEXTS = ['"""', "'''", '\\', '*/', '/*', '??/', '??=', 'a\nb', '\x00', '\x7f', 'é ✓', '\ud800',
         '"\\"""\\\\"']


@pytest.mark.parametrize("text", TEXTS)
def test_python_docstring_keeps_the_text_inside(text):
    source = f'"""{python_docstring(text)}"""'
    assert eval(compile(source, "<docstring>", "eval")) == text  # noqa: S307 - our own literal


@pytest.mark.parametrize("text", TEXTS)
def test_c_comment_and_string_cannot_end_early(text):
    comment = c_comment(text)
    assert "*/" not in comment and "/*" not in comment and "??" not in comment
    assert comment.isascii()
    assert all(32 <= ord(ch) < 127 for ch in comment)
    literal = c_string(text)
    assert literal.isascii() and "??" not in literal.replace("\\?", "")


def test_a_hostile_description_runs_no_code_and_builds(tmp_path):
    spec = socs_compiler.load(SPEC)
    folder = tmp_path / "hostile"
    folder.mkdir()
    for name, text in spec.generated.files:
        (folder / name).write_text(text, encoding="utf-8")
    # importing NAME.py runs none of the text (sys.exit(7) would end the interpreter)
    proc = subprocess.run([sys.executable, "-c", "import importlib.util as u; "
                           f"s = u.spec_from_file_location('hostile', {str(folder / 'hostile.py')!r}); "
                           "m = u.module_from_spec(s); s.loader.exec_module(m); print(m.__doc__)"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert HOSTILE.replace('\\"', '"').replace("\\\\", "\\") in proc.stdout
    cc = c_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    proc = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c",
                           str(folder / "hostile.c"), "-o", str(tmp_path / "hostile.o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert spec.compile("numpy").rhs(0.0, [1.0, 0.0]) is not None


@pytest.mark.parametrize("text", TEXTS + ['<&>', "tab\there", "cr\rlf\n"])
def test_xml_attribute_round_trips(text):
    import xml.etree.ElementTree as ET
    from socs_compiler.codegen.escape import xml_attribute
    value = ET.fromstring(f'<a b="{xml_attribute(text)}"/>').get("b")
    kept = "".join(ch if ord(ch) >= 32 or ch in "\t\n\r" else "\ufffd" for ch in text)
    kept = "".join("\ufffd" if 0xD800 <= ord(ch) <= 0xDFFF else ch for ch in kept)
    assert value == kept


def test_the_model_description_of_a_hostile_spec_is_well_formed():
    import json
    import xml.etree.ElementTree as ET
    from socs_compiler.codegen.fmu import model_description
    spec = socs_compiler.load(SPEC)
    meta = json.loads(spec.generated.text("hostile.json"))
    root = ET.fromstring(model_description(spec.generated, meta).encode("utf-8"))
    assert root.get("description") == spec.meta["description"]
