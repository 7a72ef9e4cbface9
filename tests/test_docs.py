"""The documentation is true: docs/paper-reproduction.md is up to date, and every shell
command of the README runs.

- ``docs/paper-reproduction.md`` is what ``python tools/paper_reproduction.py``
  writes, and each transcription of the paper gives the result recorded with it: both
  in a fresh interpreter with another hash seed (tests/test_hash_seed.py, with the
  goldens); the page's structure is checked here.
- Every command of the README's ```sh blocks, except the quick-start block (CI runs it),
  runs in a copy of ``specs/`` and ``examples/`` in a temporary folder, with ``socs`` and
  ``python`` the interpreter running the tests, and exits 0, or N when its line ends with
  the comment ``# exit status N``.  A ```text block right after a ```sh block is an
  excerpt of the output of the last command of that block (the command right above
  it): each of its lines (but ``...``) must occur in it.
- With ``$SOCS_QUICKSTART_VENV`` (set by .ci/run to a venv made by the README's first
  quick-start command, as written), the walkthrough runs with that venv's ``socs`` and
  ``python`` and no command may be skipped: the first command installs all it needs.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import paper_reproduction as pr  # noqa: E402  (tools/, not part of the package)

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
DOC = REPO / "docs" / "paper-reproduction.md"
REFRESH = "python tools/paper_reproduction.py"
QUICK_START = [
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[plot,fmu]' && .venv/bin/socs check specs/piston_dissipative.socs",
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q",
]


# ---------------------------------------------------------------------------
# docs/paper-reproduction.md
# ---------------------------------------------------------------------------
def test_check_flag_exit_status(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pr, "build", lambda: pr.Reproduction("# page\n", []))
    out = tmp_path / "page.md"
    assert pr.main(["--check", "--output", str(out)]) == 1          # missing
    assert f"run `{REFRESH}`" in capsys.readouterr().err
    assert pr.main(["--output", str(out)]) == 0
    assert out.read_text() == "# page\n"
    assert pr.main(["--check", "--output", str(out)]) == 0
    out.write_text("# edited by hand\n")
    assert pr.main(["--check", "--output", str(out)]) == 1
    assert out.read_text() == "# edited by hand\n"                  # --check writes nothing


def test_every_spec_has_an_entry():
    specs = sorted(p.relative_to(REPO / "specs").with_suffix("").as_posix()
                   for p in (REPO / "specs").rglob("*.socs"))
    specs = [s for s in specs if not s.startswith(pr.NOT_ON_THE_PAGE)]   # the multibody benchmarks
    assert sorted(s.spec for s in pr.SYSTEMS) == specs


def test_the_page_has_what_a_reader_of_the_paper_looks_for():
    text = DOC.read_text(encoding="utf-8")
    for spec in (s.spec for s in pr.SYSTEMS):
        assert f'<a id="{spec.replace("/", "-")}"></a>' in text, spec
    for d in pr.DISCREPANCIES + pr.REMARKS:
        assert f'<a id="{d.id}"></a>' in text
    assert "## Discrepancies found in the paper" in text
    assert "(piston_dissipative_temperatures.png)" in text
    assert "(piston_dissipative_entropies.png)" in text
    for png in ("piston_dissipative_temperatures.png", "piston_dissipative_entropies.png"):
        assert (REPO / "docs" / png).is_file()
    # every link to a section of the page has its anchor
    anchors = set(re.findall(r'<a id="([^"]+)"></a>', text))
    assert set(re.findall(r"\]\(#([^)]+)\)", text)) <= anchors
    # the three discrepancies the specs record, and the labels they cite
    assert "δS = N0 R (δV/V − α δT/T)" in text and "eq. (cv)" in text
    assert "Ė_mec + U̇_c = −κ𝒜(T − T_c)" in text and "eq. (Fl)" in text
    assert "piston_dissipative_paper.socs" in text and "P A ẋ" in text


# ---------------------------------------------------------------------------
# README
# ---------------------------------------------------------------------------
def _blocks(text: str) -> list[tuple[str, str, str, int, int]]:
    """(language, body, heading, first line, last line) of every fenced block, in order
    (0-based indices of the fences)."""
    out = []
    heading = ""
    lines = text.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
        m = re.match(r"^```(\w*)\s*$", line)
        if m:
            j = i + 1
            while not lines[j].startswith("```"):
                j += 1
            out.append((m.group(1), "\n".join(lines[i + 1:j]), heading, i, j))
            i = j
        i += 1
    return out


def _commands(body: str) -> list[tuple[str, int, int]]:
    """Shell commands of a block (continuations and here-documents kept whole), with their
    expected exit status and their line in the block (0-based)."""
    commands = []
    lines = body.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        i += 1
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        first = i - 1
        command = line
        while command.endswith("\\") and i < len(lines):
            command += "\n" + lines[i]
            i += 1
        here = re.search(r"<<\s*'?(\w+)'?", command)
        if here:
            while i < len(lines):
                command += "\n" + lines[i]
                i += 1
                if lines[i - 1] == here.group(1):
                    break
        status = re.search(r"#\s*exit status (\d+)\b", command.split("\n")[0])
        commands.append((command, int(status.group(1)) if status else 0, first))
    return commands


def _readme_blocks():
    blocks = _blocks(README.read_text(encoding="utf-8"))
    sh = [(k, b) for k, b in enumerate(blocks) if b[0] == "sh"]
    return blocks, sh


def test_quick_start_is_the_two_ci_commands():
    blocks, sh = _readme_blocks()
    quick = [b for _, b in sh if b[2] == "Quick start"]
    assert len(quick) == 1 and quick[0][1].split("\n") == QUICK_START
    # CI runs both: the first in a venv of its own, which the walkthrough test then uses
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8").split("\n")
    assert QUICK_START[1] in ci
    assert QUICK_START[0].replace(".venv", ".venv-quickstart") + " > /dev/null" in ci


def test_readme_links_the_paper_reproduction():
    text = README.read_text(encoding="utf-8")
    assert "(docs/paper-reproduction.md)" in text
    for link in re.findall(r"\]\(((?:docs|examples|specs)/[^)#]+)\)", text):
        assert (REPO / link).exists(), link


def _has_module(python: str, module: str) -> bool:
    if python == sys.executable:
        return importlib.util.find_spec(module) is not None
    return subprocess.run([python, "-c", f"import {module}"], capture_output=True).returncode == 0


def _tool_missing(command: str, python: str = sys.executable) -> str | None:
    if ("make " in command or "cc " in command) and (shutil.which("make") is None
                                                     or shutil.which("cc") is None):
        return "make and cc"
    if ("fmu" in command or "fmpy" in command) and (not _has_module(python, "fmpy")
                                                    or shutil.which("cc") is None):
        return "FMPy and cc"
    if "--plot" in command and not _has_module(python, "matplotlib"):
        return "matplotlib"
    return None


@pytest.mark.slow(seconds=60)
def test_every_readme_command_runs(tmp_path):
    blocks, sh = _readme_blocks()
    lines = README.read_text(encoding="utf-8").split("\n")
    work = tmp_path / "work"
    work.mkdir()
    shutil.copytree(REPO / "specs", work / "specs")
    shutil.copytree(REPO / "examples", work / "examples",
                    ignore=shutil.ignore_patterns("build", "*.o", "__pycache__"))
    shims = tmp_path / "bin"
    shims.mkdir()
    venv = os.environ.get("SOCS_QUICKSTART_VENV")
    python = str(Path(venv) / "bin" / "python") if venv else sys.executable
    for name, target in (("socs", f'"{python}" -m socs_compiler.cli'),
                         ("python", f'"{python}"')):
        shim = shims / name
        shim.write_text(f'#!/bin/sh\nexec {target} "$@"\n')
        shim.chmod(0o755)
    # the compile cache as a new user has it: on, and empty at the first command
    env = dict(os.environ, PATH=f"{shims}{os.pathsep}{os.environ.get('PATH', '')}",
               MPLBACKEND="Agg", SOCS_COMPILE_CACHE="1", SOCS_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("SOCS_CFLAGS", None)      # the default flags, not the suite's -O0 (conftest)
    if not venv:
        env["PYTHONPATH"] = str(REPO)
    ran = skipped = 0
    for k, (lang, body, heading, start, end) in sh:
        if heading == "Quick start":
            continue
        output = []
        for command, status, at in _commands(body):
            missing = _tool_missing(command, python)
            if missing:
                assert not venv, (f"README line {start + at + 2}: `{command}` needs {missing}, "
                                  "which the first quick-start command does not install")
                skipped += 1
                continue
            proc = subprocess.run(["bash", "-c", command], cwd=work, env=env, capture_output=True,
                                  text=True, timeout=600)
            assert proc.returncode == status, (
                f"README line {start + at + 2}: `{command}` exited {proc.returncode}, expected {status}\n"
                f"{proc.stdout}\n{proc.stderr}")
            output.append(proc.stdout)
            ran += 1
        excerpt = blocks[k + 1] if k + 1 < len(blocks) else None
        if excerpt is not None and excerpt[0] == "text" and output and \
                not any(line.strip() for line in lines[end + 1:excerpt[3]]):
            seen = output[-1]          # the excerpt shows what the command right above prints
            for line in excerpt[1].split("\n"):
                if line.strip() and line.strip() != "...":
                    assert line.strip() in seen, \
                        f"README line {excerpt[3] + 1}: `{line.strip()}` is not in the output of the command above"
    assert ran >= 10, f"only {ran} README commands ran ({skipped} skipped)"
