"""Hostile and odd input, the output side (issue 17, classes 4, 6 and 8).

4. Whatever ``socs compile`` accepts with exit 0 builds with the documented flags
   and imports, and NAME.json is strict JSON: a default, an initial value, a domain
   bound or a constant of an equation that is not a finite real double (1e400,
   exp(1000), I) is a located error in the front end, and the printers refuse such
   constants (EmitError) if one appears later; a system may not be named like a C
   header, a Python module or a keyword (its files would shadow them).
6. ``socs compile -o DIR`` replaces only the files it wrote (DIR/NAME/.socs-manifest)
   and refuses a DIR/NAME/ that is not its own; ``--target fmu`` replaces only NAME.fmu.
8. New folders and files honour the umask, as ``cc -o`` does.
"""

from __future__ import annotations

import json
import keyword
import os
import random
import stat
import subprocess
import sys
import zipfile
from contextlib import contextmanager
from pathlib import Path

import pytest
import sympy as sp

from socs_compiler import cli
from socs_compiler.codegen.c_formatter import CFormatter
from socs_compiler.codegen.escape import double_literal
from socs_compiler.codegen.expression_ir import Accessors
from socs_compiler.codegen.generated import EmitError, GeneratedModel
from socs_compiler.codegen.numpy_formatter import NumpyFormatter
from socs_compiler.driver import run
from socs_compiler.frontend.rules import C_HEADERS, C_KEYWORDS, system_name_problem
from socs_compiler.runtime.build import c_compiler
from socs_compiler.runtime.output import MANIFEST, OutputFolderError, write_model

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def spec(default="1", lagrangian="x'^2/2 - k*x^2/2", initial="1", name="osc", bound=""):
    return f"""system {name} "an oscillator"
coordinates M:
    x
parameters:
    k{bound} = {default}
lagrangian:
    L = {lagrangian}
initial:
    x = {initial}
    x' = 0
"""


def errors(comp):
    return [d for d in comp.diagnostics if d.severity == "error"]


def strict_json(text: str):
    def refuse(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(text, parse_constant=refuse)


def assert_builds_and_imports(gen: GeneratedModel, folder: Path) -> None:
    """The generated files build under -Werror -pedantic, NAME.py imports, NAME.json is JSON."""
    folder.mkdir(parents=True, exist_ok=True)
    for fname, text in gen.files:
        (folder / fname).write_text(text, encoding="utf-8")
    strict_json(gen.text(f"{gen.name}.json"))
    code = compile(gen.text(f"{gen.name}.py"), f"{gen.name}.py", "exec")
    namespace: dict = {"__name__": f"socs_test_{gen.name}"}
    exec(code, namespace)                       # noqa: S102 - our own generated module
    assert "rhs" in namespace
    cc = c_compiler()
    if cc is not None:
        proc = subprocess.run([cc, *CFLAGS, "-fsyntax-only", str(folder / f"{gen.name}.c")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------
# class 4: values that are not finite real doubles
# --------------------------------------------------------------------------
@pytest.mark.parametrize("default, shown", [("2e308", "2.0e+308"), ("10^400", "1.0e+400"),
                                            ("exp(1000)", "exp(1000)"), ("-exp(800)", "-exp(800)"),
                                            ("10^200*10^200", "1.0e+400")])
def test_a_default_that_overflows_is_a_located_error(compile_text, default, shown):
    comp = compile_text(spec(default=default))
    (err,) = errors(comp)
    assert err.message == f"default of 'k' is not a finite double ({shown} overflows a double)"
    assert (err.location.line, err.location.col) == (5, 9)


@pytest.mark.parametrize("default", ["log(-2)", "(-1)^(1/2)", "asin(2)", "sqrt(-1)"])
def test_a_complex_default_is_a_located_error(compile_text, default):
    (err,) = errors(compile_text(spec(default=default)))
    assert "complex" in err.message or "not a real number" in err.message
    assert err.location.line == 5


def test_an_initial_value_and_a_bound_that_overflow_are_located_errors(compile_text):
    (err,) = errors(compile_text(spec(initial="10^400")))
    assert err.message == "initial value is not a finite double (1.0e+400 overflows a double)"
    assert err.location.line == 9
    (err,) = errors(compile_text(spec(bound=" < 10^400")))
    assert "domain bound is not a finite double" in err.message and err.location.line == 5


def test_large_and_tiny_finite_values_are_accepted(compile_text):
    assert not errors(compile_text(spec(default="1e308")))
    assert not errors(compile_text(spec(default="10^400/10^399")))
    assert not errors(compile_text(spec(default="exp(-1000)")))


@pytest.mark.parametrize("term, shown, why", [
    ("10^400*x", "1.0e+400", "overflows a double"),
    ("2*exp(1000)*x", "exp(1000)", "overflows a double"),
    ("2e308*x'", "2.0e+308", "overflows a double"),
    ("(-1)^(1/2)*x", "I", "is complex"),
    ("asin(2)*x", "asin(2)", "is complex"),
])
def test_a_constant_of_an_equation_that_is_not_a_double_is_a_located_error(compile_text, term,
                                                                           shown, why):
    (err,) = errors(compile_text(spec(lagrangian=f"x'^2/2 - k*x^2/2 + {term}")))
    assert err.message == (f"this expression holds the constant {shown}, which {why} "
                           "(the generated code computes in doubles)")
    assert (err.location.line, err.location.col) == (7, 9)     # the span of the expression


def test_a_complex_term_made_by_the_analysis_is_a_clear_error(write_spec, capsys):
    # log(-k) with k > 0: sympy keeps log(-k) in L, the equations of motion hold I*pi
    path = write_spec(spec(lagrangian="x'^2/2 - k*x^2/2 + log(-k)*x", bound=" > 0"))
    out = path.parent / "out"
    assert cli.main(["compile", str(path), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "error: cannot generate code: the constant I*pi is complex" in err
    assert "Traceback" not in err and not out.exists()


@pytest.mark.parametrize("value", [sp.I, sp.oo, -sp.oo, sp.zoo, sp.nan, sp.I * sp.pi,
                                   sp.Integer(10) ** 400, sp.Float("1e400"), sp.exp(1000) * 1.0])
def test_printers_refuse_what_is_not_a_finite_double(value):
    x = sp.Symbol("x")
    for printer in (CFormatter(Accessors({x: "y[0]"})), NumpyFormatter(Accessors({x: "y[0]"}))):
        with pytest.raises(EmitError, match="the generated code computes in doubles"):
            printer.doprint(value * x + 1)
    if value.is_number:
        with pytest.raises(EmitError):
            double_literal(value)


def test_double_literals_of_finite_values_are_unchanged():
    assert double_literal(sp.Rational(1, 3)) == "0.3333333333333333"
    assert double_literal(sp.Integer(2) ** 40) == "1099511627776.0"
    assert double_literal(sp.Rational(1, 10 ** 400)) == "0.0"
    assert double_literal(sp.pi) == "3.141592653589793"


# a seeded property test: random constants in the defaults, the initial value and the
# Lagrangian; whatever compiles builds, imports and gives strict JSON
_ATOMS = ["1", "2", "3", "1/3", "1/7", "0.5", "0.25", "1e308", "2e308", "1e-300", "10^400", "10^(-400)",
          "pi", "k", "k"]
_FUNCS = ["exp", "log", "sqrt", "sin", "asin", "atanh", "cosh", "abs"]


def _constant(rng: random.Random, depth: int, k_ok: bool) -> str:
    if depth == 0 or rng.random() < 0.3:
        atom = rng.choice(_ATOMS)
        return "2" if atom == "k" and not k_ok else atom
    r = rng.random()
    if r < 0.4:
        return f"{rng.choice(_FUNCS)}({_constant(rng, depth - 1, k_ok)})"
    if r < 0.55:
        return f"-({_constant(rng, depth - 1, k_ok)})"
    op = rng.choice(["+", "-", "*", "/", "^"])
    right = _constant(rng, depth - 1, k_ok) if op != "^" else rng.choice(["2", "1/2", "3", "400"])
    return f"({_constant(rng, depth - 1, k_ok)}){op}({right})"


def test_every_accepted_spec_with_random_constants_builds_and_imports(tmp_path):
    rng = random.Random(17)
    accepted = rejected = 0
    for i in range(24):
        text = spec(default=_constant(rng, 3, False), initial=_constant(rng, 2, False),
                    lagrangian=f"x'^2/2 - k*x^2/2 + ({_constant(rng, 3, True)})*x",
                    name=f"r{i}")
        path = tmp_path / f"r{i}.socs"
        path.write_text(text, encoding="utf-8")
        comp = run(str(path), until="emit")
        if comp.generated is None:
            assert errors(comp), text              # refused: with an error, never silently
            rejected += 1
            continue
        accepted += 1
        assert_builds_and_imports(comp.generated, tmp_path / f"r{i}")
    assert accepted >= 5 and rejected >= 5, (accepted, rejected)


# --------------------------------------------------------------------------
# class 4: reserved system names
# --------------------------------------------------------------------------
RESERVED_SAMPLE = ["math", "stdlib", "string", "time", "os", "sys", "numpy", "fmi2Functions",
                   "fmi2FunctionTypes", "fmi2TypesPlatform", "socs_fmi2", "socs_fmi2_model",
                   "Python", "assert", "wctype", "Math", "STDIO", "json", "wave", "if", "class",
                   "int", "while", "_Bool", "__x", "_Foo"]


@pytest.mark.parametrize("name", RESERVED_SAMPLE)
def test_a_reserved_system_name_is_a_located_error(compile_text, name):
    (err,) = errors(compile_text(spec(name=name)))
    assert err.message.startswith(f"system name '{name}' ")
    assert err.message.endswith("choose another")
    assert (err.location.line, err.location.col) == (1, 8)


def test_the_reserved_names_are_every_header_module_and_keyword():
    for name in C_HEADERS | set(sys.stdlib_module_names) | set(keyword.kwlist) | C_KEYWORDS:
        if name.isidentifier():
            assert system_name_problem(name) is not None, name
    assert "would shadow the C header math.h / the Python module math" in system_name_problem("math")
    for name in ("osc", "wagon_isolated", "pendulum_cartesian", "piston_chain", "demo", "x1"):
        assert system_name_problem(name) is None, name


def test_the_api_refuses_a_reserved_name_and_an_overflowing_default():
    from socs_compiler import SOCSBuilder
    from socs_compiler.diagnostics import CompileError
    b = SOCSBuilder("math")
    x = b.coordinate("x")
    k = b.parameter("k", sp.Integer(10) ** 400)
    b.lagrangian(b.der(x) ** 2 / 2 - k * x ** 2 / 2 + sp.exp(1000) * x)
    with pytest.raises(CompileError) as info:
        b.build()
    text = info.value.render()
    assert "would shadow" in text and "default of 'k' is not a finite double" in text
    assert "the Lagrangian holds the constant exp(1000)" in text
    b = SOCSBuilder("w")
    x = b.coordinate("x", domain=("<", sp.Integer(10) ** 400))
    b.initial("x'", sp.Float("1e400"))
    b.lagrangian(b.der(x) ** 2 / 2)
    with pytest.raises(CompileError) as info:
        b.build()
    text = info.value.render()
    assert "the domain bound of 'x' is not a finite double (1.0e+400 overflows a double)" in text
    assert "initial value of 'x'' is not a finite double" in text


def test_the_file_name_does_not_name_the_system(write_spec, tmp_path, capsys):
    # the name comes from the 'system' line only: a file stem that is no identifier, or
    # is a reserved name, is fine; a spec without a 'system' line is an error
    for stem in ("my spec-1", "1", "math"):
        path = write_spec(spec(), name=f"{stem}.socs")
        assert cli.main(["compile", str(path), "-o", str(tmp_path / "out"), "-q"]) == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["osc"]
    path = write_spec(spec().split("\n", 1)[1], name="nosystem.socs")
    assert cli.main(["check", str(path)]) == 1
    assert "a spec starts with 'system NAME" in capsys.readouterr().err


# --------------------------------------------------------------------------
# class 6: only the compiler's own files are replaced
# --------------------------------------------------------------------------
def test_recompiling_keeps_the_users_files(write_spec, tmp_path, capsys):
    path = write_spec(spec())
    out = tmp_path / "out"
    assert cli.main(["compile", str(path), "-o", str(out), "-q"]) == 0
    folder = out / "osc"
    listed = (folder / MANIFEST).read_text().split("\n")
    assert [n for n in listed if n and not n.startswith("#")] == ["osc.c", "osc.h", "osc.json", "osc.py"]
    (folder / "notes.txt").write_text("mine")
    (folder / "build").mkdir()
    (folder / "build" / "a.o").write_text("object")
    path.write_text(spec(default="3"), encoding="utf-8")
    assert cli.main(["compile", str(path), "-o", str(out), "-q"]) == 0
    assert (folder / "notes.txt").read_text() == "mine"
    assert (folder / "build" / "a.o").read_text() == "object"
    assert strict_json((folder / "osc.json").read_text())["parameters"][0]["default"] == 3.0
    assert sorted(p.name for p in folder.iterdir()) == \
        sorted([MANIFEST, "build", "notes.txt", "osc.c", "osc.h", "osc.json", "osc.py"])


def test_a_folder_that_is_not_ours_is_refused_and_left_alone(write_spec, tmp_path, capsys):
    path = write_spec(spec())
    out = tmp_path / "out"
    (out / "osc").mkdir(parents=True)
    (out / "osc" / "thesis.tex").write_text("years of work")
    (out / "other").mkdir()
    assert cli.main(["compile", str(path), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{out / 'osc'} exists and was not written by socs compile" in err
    assert "remove it, or choose another output folder (-o DIR)" in err
    assert "nothing written" in err
    assert sorted(p.name for p in (out / "osc").iterdir()) == ["thesis.tex"]
    assert (out / "osc" / "thesis.tex").read_text() == "years of work"
    # a file of the model's names that the manifest does not list is refused too
    (out / "osc" / "thesis.tex").unlink()
    assert cli.main(["compile", str(path), "-o", str(out), "-q"]) == 0     # empty: fine
    manifest = out / "osc" / MANIFEST
    manifest.write_text("osc.c\nosc.h\nosc.json\n")
    (out / "osc" / "osc.py").write_text("# my own")
    assert cli.main(["compile", str(path), "-o", str(out)]) == 1
    assert "osc.py was not written by socs compile" in capsys.readouterr().err
    assert (out / "osc" / "osc.py").read_text() == "# my own"
    # DIR/NAME a file: refused
    (tmp_path / "o2").mkdir()
    (tmp_path / "o2" / "osc").write_text("x")
    assert cli.main(["compile", str(path), "-o", str(tmp_path / "o2")]) == 1
    assert "exists and is not a folder" in capsys.readouterr().err


def test_a_file_the_compiler_no_longer_writes_is_removed_and_a_hostile_manifest_is_harmless(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    write_model(GeneratedModel("m", (("m.c", "1"), ("m.old", "2"))), tmp_path / "out")
    folder = tmp_path / "out" / "m"
    with open(folder / MANIFEST, "a") as fh:
        fh.write(f"../../victim.txt\n{victim}\n..\n.\n{MANIFEST}\n")
    write_model(GeneratedModel("m", (("m.c", "3"),)), tmp_path / "out")
    assert sorted(p.name for p in folder.iterdir()) == [MANIFEST, "m.c"]
    assert (folder / "m.c").read_text() == "3" and victim.read_text() == "keep"


def test_a_failed_write_restores_everything(tmp_path):
    out = tmp_path / "out"
    write_model(GeneratedModel("m", (("m.c", "old"), ("m.h", "old"))), out)
    (out / "m" / "mine.txt").write_text("mine")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(OSError):
        write_model([GeneratedModel("m", (("m.c", "new"), ("m.h", "new"))),
                     GeneratedModel("n", (("no/such/dir.c", "x"),))], out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in out.iterdir()) == ["m"]
    # refused before anything is written: the first folder is unchanged too
    (out / "n").mkdir()
    (out / "n" / "x").write_text("x")
    with pytest.raises(OutputFolderError):
        write_model([GeneratedModel("m", (("m.c", "new"),)), GeneratedModel("n", (("n.c", "1"),))], out)
    assert (out / "m" / "m.c").read_text() == "old"


def test_compile_help_says_what_o_does(capsys):
    assert cli.main(["compile", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert ".socs-manifest" in text and "replaces only" in text and "never deleted" in text
    assert "only DIR/NAME.fmu is replaced" in text


# --------------------------------------------------------------------------
# class 8: the umask, as cc -o honours it
# --------------------------------------------------------------------------
@contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_compile_honours_the_umask(write_spec, tmp_path, mask):
    path = write_spec(spec())
    out = tmp_path / "new" / "out"
    with umask(mask):
        assert cli.main(["compile", str(path), "-o", str(out), "-q"]) == 0
        path.write_text(spec(default="2"), encoding="utf-8")      # replacing files, too
        assert cli.main(["compile", str(path), "-o", str(out), "-q"]) == 0
    for folder in (tmp_path / "new", out, out / "osc"):
        assert _mode(folder) == 0o777 & ~mask, folder
    for f in (out / "osc").iterdir():
        assert _mode(f) == 0o666 & ~mask, f


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_the_fmu_honours_the_umask_and_replaces_only_itself(write_spec, tmp_path):
    pytest.importorskip("fmpy", reason="FMPy not installed")
    path = write_spec(spec())
    out = tmp_path / "fmu"
    out.mkdir()
    (out / "osc.txt").write_text("mine")
    (out / "osc").mkdir()
    (out / "osc.fmu").write_text("an old FMU")
    with umask(0o027):
        assert cli.main(["compile", "--target", "fmu", str(path), "-o", str(out), "-q"]) == 0
        assert cli.main(["compile", "--target", "fmu", str(path), "-o", str(tmp_path / "f2"),
                         "-q", "--no-cache"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["osc", "osc.fmu", "osc.txt"]
    assert (out / "osc.txt").read_text() == "mine"
    assert _mode(out / "osc.fmu") == 0o640
    assert _mode(tmp_path / "f2") == 0o750 and _mode(tmp_path / "f2" / "osc.fmu") == 0o640
    with zipfile.ZipFile(out / "osc.fmu") as zf:
        for info in zf.infolist():
            mode = info.external_attr >> 16
            assert stat.S_ISREG(mode), info.filename
            assert stat.S_IMODE(mode) == (0o755 if info.filename.startswith("binaries/") else 0o644), \
                info.filename


def test_the_c_printer_uses_no_math_h_macros():
    # C99CodePrinter prints log(10) as M_LN10, pi/2 as M_PI_2: not in strict C99 (-std=c99)
    x = sp.Symbol("x")
    fmt = CFormatter(Accessors({x: "y[0]"}))
    for e in (sp.log(10) * x, sp.log(2) * x, sp.pi / 2 * x, x / sp.pi, sp.sqrt(2) * x,
              x / sp.sqrt(2), 2 / sp.sqrt(sp.pi) * x, sp.E * x, 1 / sp.log(2) + x):
        assert "M_" not in fmt.doprint(e), e
