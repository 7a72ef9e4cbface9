"""The `socs` command line, run as a user runs it: in a subprocess (``socs``).

The tests of what a command prints call ``cli.main`` in this process instead (``here``):
the same code once the interpreter has started, without the 2-3 s of importing sympy and
the compiler in a new one (issue 22); exit statuses, usage errors, unreadable files and
closed pipes go through a real interpreter."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from conftest import BASE_SPEC, REPO, edit
from socs_compiler import cli
from socs_compiler.cli import compile as cli_compile
from socs_compiler.cli.progress import CompileProgress


def socs(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    return subprocess.run([sys.executable, "-m", "socs_compiler.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def here(capsys, monkeypatch):
    """``here(*args)``: ``socs ARGS`` through cli.main in this process, from the
    repository's folder (as ``socs``), with what it printed."""
    monkeypatch.chdir(REPO)

    def run(*args: str) -> subprocess.CompletedProcess:      # what ``socs`` returns
        capsys.readouterr()
        status = cli.main(list(args))
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(["socs", *args], status, out, err)
    return run


def test_check_a_shipped_spec():
    r = socs("check", "specs/wagon_isolated.socs")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "wagon_isolated" in out
    assert "coordinates M (mechanical): x" in out
    assert "coordinates T (thermodynamic): T > 0, S, U" in out
    assert "parameters: m = 1, mu = 1/2, nu = 2, T0 = 1, S0 = 0" in out
    assert "generic rank 3" in out
    # C_K grouped by differential order
    assert out.index("order 0:") < out.index("internal_energy:") < out.index("order 2:") \
        < out.index("\n      energy: ")
    assert "error" not in r.stderr
    assert "Traceback" not in r.stdout + r.stderr


def test_check_several_specs_in_one_run(here):
    r = here("check", "-q", "specs/wagon_isolated.socs", "specs/piston_dissipative.socs")
    assert r.returncode == 0, r.stderr


def test_bad_spec_exits_1_with_the_diagnostic_on_stderr(tmp_path, here):
    path = tmp_path / "bad.socs"
    path.write_text(edit(BASE_SPEC, ck_state="    state: U = nuu*T"), encoding="utf-8")
    r = here("check", str(path))
    assert r.returncode == 1
    assert f"{path}:14:16: error: unknown name 'nuu'; did you mean 'nu'?" in r.stderr
    assert "        state: U = nuu*T\n                   ^~~\n" in r.stderr
    assert f"{path}: 1 error, 0 warnings" in r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    assert "error" not in r.stdout


def test_one_bad_spec_among_good_ones_exits_1(tmp_path, here):
    path = tmp_path / "bad.socs"
    path.write_text("system bad\n", encoding="utf-8")
    r = here("check", "-q", "specs/wagon_isolated.socs", str(path))
    assert r.returncode == 1
    assert "no Lagrangian" in r.stderr and "no coordinates" in r.stderr
    assert f"{path}: 2 errors, 0 warnings" in r.stderr


@pytest.mark.parametrize("content", [b"", b"\xff\xfe\x00garbage", b"system x\n((((((((\n"])
def test_hopeless_files_exit_1_without_a_traceback(tmp_path, content):
    path = tmp_path / "hopeless.socs"
    path.write_bytes(content)
    r = socs("check", str(path))
    assert r.returncode == 1
    assert "error:" in r.stderr
    assert "Traceback" not in r.stdout + r.stderr


def test_missing_file_exits_1(tmp_path):
    r = socs("check", str(tmp_path / "nope.socs"))
    assert r.returncode == 1
    assert "no such file" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args", [(), ("--frobnicate",), ("check",), ("check", "--frobnicate",
                                                                        "specs/wagon_isolated.socs"),
                                  ("compile-everything",)])
def test_usage_errors_exit_2(args):
    r = socs(*args)
    assert r.returncode == 2
    assert "usage:" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args", [("--help",), ("-h",), ("check", "--help")])
def test_help_exits_0_and_explains_usage(args):
    r = socs(*args)
    assert r.returncode == 0
    assert "usage: socs" in r.stdout
    if "check" in args:
        assert "SPEC" in r.stdout and "generic rank" in r.stdout
    else:
        assert "check" in r.stdout


@pytest.mark.parametrize("command", ["check", "compile", "simulate", None])
def test_help_lists_the_exit_statuses(capsys, command):
    assert cli.main([command, "--help"] if command else ["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert ("Exit status: 0 success; 1 errors in a spec or its inputs (reported as "
            "path:line:col: error: ..., nothing written); 2 a usage error of the command "
            "line; 3 an internal error") in text


def test_version():
    r = socs("--version")
    assert r.returncode == 0
    assert "socs-compiler" in r.stdout


def test_main_returns_the_status_instead_of_exiting(capsys):
    assert cli.main([]) == 2
    assert cli.main(["--help"]) == 0
    assert "usage" in capsys.readouterr().out


def test_compile_writes_the_goldens(tmp_path, here):
    out = tmp_path / "out"
    r = here("compile", "specs/piston_dissipative.socs", "specs/wagon_isolated.socs", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["piston_dissipative", "wagon_isolated"]
    for name in ("piston_dissipative", "wagon_isolated"):
        for ext in ("c", "h", "py", "json"):
            got = (out / name / f"{name}.{ext}").read_bytes()
            assert got == (REPO / "generated" / name / f"{name}.{ext}").read_bytes(), (name, ext)


@pytest.mark.parametrize("spec, word", [("wagon_bath_no_fourier", "under-determined")])
def test_compile_of_an_undetermined_system_fails_and_writes_nothing(tmp_path, here, spec, word):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = here("compile", "specs/wagon_isolated.socs", f"specs/{spec}.socs", "-o", str(out))
    assert r.returncode == 1
    assert f"specs/{spec}.socs:" in r.stderr and f"error: {word}" in r.stderr
    assert "nothing written" in r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_compile_of_an_over_determined_system_fails(tmp_path, here):
    path = tmp_path / "over.socs"
    path.write_text(edit(BASE_SPEC, ck_state="    state: U = nu*T\n    extra: x' = 0"),
                    encoding="utf-8")
    r = here("compile", str(path), "-o", str(tmp_path / "out"))
    assert r.returncode == 1
    assert "over-determined" in r.stderr
    assert not (tmp_path / "out").exists()


def test_compile_needs_an_output_folder():
    r = socs("compile", "specs/wagon_isolated.socs")
    assert r.returncode == 2
    assert "-o" in r.stderr


def test_check_expand_prints_a_spec_that_checks_the_same(tmp_path, here):
    r = here("check", "--expand", "specs/thermodynamic/wagon_bath.socs")
    assert r.returncode == 0, r.stderr
    assert "kinematic:\n" in r.stdout and "energy_balance: " in r.stdout
    assert "work_wagon: δU = " in r.stdout
    path = tmp_path / "expanded.socs"
    path.write_text(r.stdout, encoding="utf-8")
    again = here("check", str(path))
    assert again.returncode == 0, again.stderr
    assert "U' = (T_b*kappa*nu - U*kappa + mu*nu*x'**2)/nu" in again.stdout


def test_check_reports_the_thermodynamic_verdicts(here):
    r = here("check", "specs/piston_dissipative_physical.socs")
    assert r.returncode == 0, r.stderr
    assert "subsystem container: Legendre submanifold yes" in r.stdout
    assert "energy balance holds" in r.stdout
    assert "Second Law sigma >= 0: proved" in r.stdout
    r = here("check", "specs/thermodynamic/piston_dissipative_paper.socs")
    assert r.returncode == 0
    assert "Second Law sigma >= 0: violated" in r.stdout
    assert "warning: the Second Law (eq. cond) is violated" in r.stderr


def test_a_closed_pipe_is_not_an_internal_error():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    proc = subprocess.Popen([sys.executable, "-m", "socs_compiler.cli", "check", "--expand",
                             "specs/piston_two_gases.socs"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.read(10)
    proc.stdout.close()                      # like '| head -c 10'
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0
    assert "internal error" not in err and "Traceback" not in err


class _Terminal:
    """A stand-in for a terminal's standard error: keeps what is written."""

    def __init__(self, tty=True):
        self.text, self.tty = "", tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return self.tty


def test_a_long_compilation_shows_its_stage_on_a_terminal_and_clears_it(tmp_path, monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    path = REPO / "specs" / "wagon_isolated.socs"
    stages = []
    progress = CompileProgress(path, delay=0.0)
    from socs_compiler.driver import run
    comp = run(str(path), until="emit", progress=lambda s: (stages.append(s), progress(s)))
    progress.close()
    assert comp.generated is not None
    assert stages == ["read", "parse", "families", "model", "legendre", "variational",
                      "structure", "reduction", "thermodynamics", "emit"]
    assert f"\rsocs: compiling {path}: emit (" in term.text.replace("\033[K", "")
    assert term.text.endswith("\r\033[K")                       # cleared before any message
    # not a terminal, or a compilation shorter than the delay: nothing is written
    for stream, delay in ((_Terminal(tty=False), 0.0), (_Terminal(), 60.0)):
        quiet = CompileProgress(path, stream, delay=delay)
        run(str(path), until="emit", progress=quiet)
        quiet.close()
        assert stream.text == ""


def test_the_progress_line_says_which_equation_a_stage_is_on(monkeypatch):
    """Issue 16: a long stage names the equation (with its line) or the function it is
    working on, and the line keeps counting while one step takes long."""
    term = _Terminal()
    path = REPO / "specs" / "multibody" / "slider_crank.socs"
    progress = CompileProgress(path, term, delay=0.0, refresh=0.0)
    from socs_compiler.driver import run
    details = []
    progress_detail = progress.detail
    monkeypatch.setattr(progress, "detail", lambda w: (details.append(w), progress_detail(w)))
    assert run(str(path), until="emit", progress=progress).generated is not None
    progress.close()
    shown = term.text.replace("\033[K", "")
    assert any(d.startswith("differentiating equation ") and "(line " in d for d in details)
    assert any(d.startswith("factors of equation ") for d in details)
    assert "the Jacobian df/dp" in details and "the C code of slider_crank_dz_dy" in details, details
    assert f"socs: compiling {path}: reduction: differentiating equation " in shown
    # the redraw thread: the time keeps counting between two calls, and close() stops it
    slow = _Terminal()
    ticking = CompileProgress(path, slow, delay=0.0, refresh=0.02)
    ticking("reduction")
    ticking.detail("equation g2 (line 14)")
    time.sleep(0.2)
    ticking.close()
    assert slow.text.count("reduction: equation g2 (line 14) (") >= 3
    assert slow.text.endswith("\r\033[K") and ticking._thread is None
    after = len(slow.text)
    time.sleep(0.05)
    assert len(slow.text) == after


def test_socs_compile_clears_its_progress_before_the_messages(tmp_path, monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    eager = CompileProgress
    monkeypatch.setattr(cli_compile, "CompileProgress", lambda path, stream=None: eager(path, stream, 0.0))
    assert cli.main(["compile", str(REPO / "specs" / "pendulum_cartesian.socs"),
                     "-o", str(tmp_path / "out"), "-q"]) == 0
    shown, _, rest = term.text.rpartition("\r\033[K")
    assert "socs: compiling" in shown and "warning: the equations of motion are singular" in rest
    assert "socs: compiling" not in rest


def test_check_of_a_long_chain_shows_the_ends_of_its_sections(capsys):
    """piston_chain at N = 20 (180 coordinates, 180 x 180 signature matrix): sections and
    lists cut to their first and last items, the matrix to its size; --full prints all."""
    chain = str(REPO / "specs" / "piston_chain.socs")
    assert cli.main(["check", chain, "--size", "N=20"]) == 0
    short = capsys.readouterr().out.splitlines()
    assert cli.main(["check", chain, "--size", "N=20", "--full"]) == 0
    full = capsys.readouterr().out.splitlines()
    assert len(full) > 500 and len(short) < 300
    assert any("signature matrix: 180 x 180, " in line and "--full prints it" in line
               for line in short)
    assert any(line.startswith("    signature matrix (rows: equations") for line in full)
    cut = [k for k, line in enumerate(short) if "more; socs check --full prints every one" in line]
    assert cut
    k = cut[0]                          # the 30 items before the cut are the full report's
    start = full.index(short[k - 30])
    assert full[start:start + 30] == short[k - 30:k]
    coords = next(line for line in short if line.startswith("  coordinates T"))
    assert "... (128 more) ..." in coords and coords.endswith("U_c_20")   # 160 of them
    # the verdicts are there in both
    for text in (short, full):
        assert "    degrees of freedom: 80" in text
        assert any(line.startswith("  structure: 180 equations in 180 unknowns") and
                   line.endswith(": determined") for line in text)
