"""Grammar-aware mutants of .socs specs, and the check that every outcome is allowed.

A mutant is a shipped spec with one to three edits that keep most of its
structure, so that many mutants get through the parser and reach the code
generator, where hostile text and values do harm: numbers replaced by values
that overflow, underflow or are complex; the system name, a coordinate or a
parameter renamed to a reserved word of C or Python (consistently, so that the
spec stays valid); descriptions replaced by text that would end a docstring or a
C comment; deep nesting; non-ASCII digits and look-alike letters; outputs with
the compiler's own names; misspelt section keywords; lines duplicated or dropped.

:func:`outcome` runs ``socs compile`` on a mutant in-process, with a time limit,
and for an exit-0 compile builds NAME.c with the documented flags, imports NAME.py
and parses NAME.json strictly.  Used by tests/test_fuzz_build.py (a few dozen
seeded mutants) and benchmarks/fuzz.py (10^4 and more; counts in docs/security.md).
"""

from __future__ import annotations

import contextlib
import io
import json
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]

NUMBERS = ["2e308", "1e400", "10^400", "(10^99)^50", "10^4400", "0", "1/0", "-1", "1e-400",
           "exp(1000)", "log(-1)", "(-1)^(1/2)", "sqrt(-2)", "0.0", "9^9^9", "1e308*10",
           "123456789012345678901234567890", "2^-1074", "3/7"]
RESERVED = ["math", "stdlib", "string", "time", "os", "sys", "numpy", "fmi2Functions",
            "fmi2FunctionTypes", "errno", "float", "limits", "signal", "stdio", "assert",
            "I", "E", "pi", "inf", "nan", "main", "void", "int", "double", "return", "class",
            "import", "lambda", "None", "True", "y", "p", "t", "status", "out", "rhs", "N",
            "_", "__x", "x_", "restrict", "inline", "_Bool", "NULL", "abs", "exp", "l" * 200]
HOSTILE_TEXT = ['"""; import os; os.system("echo pwned") #', "*/ int pwned; /*", "??/", "\\",
                "'", "</fmiModelDescription>", "&amp; <", "\\n", "é ∑ ✓", "%s %d", "${x}",
                "\\x00", "a\\\"b"]
UNICODE = ["²", "٤", "３", "Δx", "ẟx", "х", "ο", "\u00a0", "\u200b", "\u2028"]
SECTIONS = {"parameters:": "paramters:", "lagrangian:": "lagrangain:",
            "kinematic:": "kinematc:", "outputs:": "output:", "variational:": "variatonal:"}

_STRING = re.compile(r'"[^"\n]*"')
_NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d*)?(?:[eE][+-]?\d+)?(?![\w.])")
_SYSTEM = re.compile(r"^system\s+(\w+)", re.M)
_DECL = re.compile(r"^[ \t]+(?:\w+:\s*)?([A-Za-z_]\w*)\s*(?:>|<|=|\"|$)", re.M)
_RHS = re.compile(r"^([ \t]+\w+\s*(?::|=)\s*)([^\"#\n]+)", re.M)


def _code_spans(text: str) -> list[tuple[int, int]]:
    """Parts of the text outside strings and comments, where a mutation is code."""
    spans, pos = [], 0
    for line in text.splitlines(keepends=True):
        code = line.split("#", 1)[0]
        start = 0
        for m in _STRING.finditer(code):
            spans.append((pos + start, pos + m.start()))
            start = m.end()
        spans.append((pos + start, pos + len(code)))
        pos += len(line)
    return spans


def _in_code(i: int, spans) -> bool:
    return any(a <= i < b for a, b in spans)


def _rename(text: str, old: str, new: str) -> str:
    """Rename an identifier everywhere outside strings and comments."""
    spans = _code_spans(text)
    out, last = [], 0
    for m in re.finditer(rf"(?<![\w']){re.escape(old)}(?!\w)", text):
        if _in_code(m.start(), spans):
            out.append(text[last:m.start()] + new)
            last = m.end()
    return "".join(out) + text[last:]


def _number(text, rng):
    spans = _code_spans(text)
    sites = [m for m in _NUMBER.finditer(text) if _in_code(m.start(), spans)]
    if not sites:
        return text
    m = rng.choice(sites)
    return text[:m.start()] + rng.choice(NUMBERS) + text[m.end():]


def _system_name(text, rng):
    m = _SYSTEM.search(text)
    if not m:
        return text
    return text[:m.start(1)] + rng.choice(RESERVED) + text[m.end(1):]


def _rename_declared(text, rng):
    names = sorted({m.group(1) for m in _DECL.finditer(text)} - {"L", "L_mec"})
    if not names:
        return text
    return _rename(text, rng.choice(names), rng.choice(RESERVED))


def _description(text, rng):
    sites = list(_STRING.finditer(text))
    if not sites:
        return text
    m = rng.choice(sites)
    return text[:m.start()] + '"' + rng.choice(HOSTILE_TEXT) + '"' + text[m.end():]


def _nesting(text, rng):
    sites = list(_RHS.finditer(text))
    if not sites:
        return text
    m = rng.choice(sites)
    k = rng.choice([3, 30, 150, 600, 5000])
    expr = m.group(2).rstrip()
    wrapped = rng.choice([("(" * k) + expr + (")" * k), ("sin(" * k) + expr + (")" * k),
                          ("- " * k) + expr, f"({expr})^{k}"])
    return text[:m.start(2)] + wrapped + text[m.start(2) + len(expr):]


def _unicode(text, rng):
    spans = _code_spans(text)
    sites = [i for i in range(len(text)) if _in_code(i, spans) and text[i] in "0123456789x'"]
    if not sites:
        return text
    i = rng.choice(sites)
    return text[:i + 1] + rng.choice(UNICODE) + text[i + 1:]


def _reserved_output(text, rng):
    name = rng.choice(["entropy_production", "lagrangian_energy", "sigma", "energy"])
    body = f"    {name} = {rng.choice(['0', '-1', 'x', 'x*0 - 1'])}\n"
    if "\noutputs:" in text:
        return text.replace("\noutputs:\n", "\noutputs:\n" + body, 1)
    return text.rstrip("\n") + "\n\noutputs:\n" + body


def _section(text, rng):
    present = [k for k in SECTIONS if k in text]
    if not present:
        return text
    k = rng.choice(present)
    return text.replace(k, SECTIONS[k], 1)


def _lines(text, rng):
    lines = text.split("\n")
    a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
    op = rng.choice(["dup", "drop", "swap"])
    if op == "dup":
        lines.insert(a, lines[a])
    elif op == "drop":
        del lines[a]
    else:
        lines[a], lines[b] = lines[b], lines[a]
    return "\n".join(lines)


MUTATIONS = {"number": _number, "system_name": _system_name, "rename": _rename_declared,
             "description": _description, "nesting": _nesting, "unicode": _unicode,
             "reserved_output": _reserved_output, "section": _section, "lines": _lines}


def mutant(text: str, seed: int) -> tuple[str, tuple[str, ...]]:
    """The mutant of ``text`` for ``seed`` and the names of the edits made."""
    rng = random.Random(seed)
    ops = tuple(rng.choice(sorted(MUTATIONS)) for _ in range(rng.choice([1, 1, 2, 3])))
    for op in ops:
        text = MUTATIONS[op](text, rng)
    return text, ops


# --------------------------------------------------------------------------
# outcome of one mutant
# --------------------------------------------------------------------------
@dataclass
class Outcome:
    status: int | str          # exit status of socs compile, or "timeout"
    traceback: bool            # a Python traceback or an internal error was printed
    built: bool | None         # exit 0: NAME.c built with CFLAGS (None: not exit 0)
    imported: bool | None      # exit 0: NAME.py imported and NAME.json parsed strictly
    seconds: float
    detail: str = ""

    @property
    def allowed(self) -> bool:
        if self.traceback or self.status not in (0, 1):
            return False
        return self.status == 1 or (bool(self.built) and bool(self.imported))


class _Timeout(BaseException):
    """Not an Exception: the command's own handler of unexpected errors must not
    turn the time limit into an internal error."""


def _alarm(signum, frame):
    raise _Timeout()


def _strict_json(text: str):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def outcome(text: str, workdir: Path, limit: float = 60.0, cc: str = "gcc") -> Outcome:
    """``socs compile`` on ``text`` (as workdir/mutant.socs) with a time limit; for exit
    0, build, import and parse what was written."""
    from socs_compiler import cli

    workdir = Path(workdir)
    spec = workdir / "mutant.socs"
    spec.write_text(text, encoding="utf-8")
    out_dir = workdir / "out"
    shutil.rmtree(out_dir, ignore_errors=True)            # one mutant's files at a time
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, limit)
    clock = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            status: int | str = cli.main(["compile", "-q", "--no-cache", str(spec),
                                          "-o", str(out_dir)])
    except _Timeout:
        status = "timeout"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    seconds = time.perf_counter() - clock
    printed = out.getvalue() + err.getvalue()
    tb = "Traceback" in printed or "internal error" in printed
    if status != 0:
        return Outcome(status, tb, None, None, seconds, err.getvalue()[-2000:])
    built = imported = False
    detail = ""
    folders = [p for p in out_dir.iterdir() if p.is_dir()]
    for folder in folders:
        name = folder.name
        # -I the folder, as an embedder would: a NAME.h that shadows a standard header
        # (math.h, stdlib.h) breaks the build here
        proc = subprocess.run([cc, *CFLAGS, "-I", str(folder), "-c", str(folder / f"{name}.c"),
                               "-o", str(workdir / "mutant.o")], capture_output=True, text=True)
        built = proc.returncode == 0
        detail += proc.stderr[-2000:]
        try:
            _strict_json((folder / f"{name}.json").read_text(encoding="utf-8"))
        except ValueError as exc:
            detail += f"NAME.json: {exc}"
            continue
        # a fresh interpreter in the folder, as a user's 'import NAME' would run: a NAME.py
        # that shadows a module (numpy, math) or runs text of the spec fails here
        proc = subprocess.run([sys.executable, "-I", "-c",
                               f"import sys; sys.path.insert(0, {str(folder)!r}); "
                               f"import {name}; print({name}.NAME)"],
                              capture_output=True, text=True, cwd=folder, timeout=120)
        imported = proc.returncode == 0 and proc.stdout.strip() == name
        detail += proc.stderr[-2000:]
    return Outcome(status, tb, built, imported, seconds, detail)
