"""Shared helpers of the test suite: the repository layout and small spec builders."""

from __future__ import annotations

import filecmp
import functools
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SPECS_DIR = REPO / "specs"
SPEC_PATHS = sorted(SPECS_DIR.glob("*.socs"))

# the tests exercise the compiler, not earlier results: the compile cache is off (its own
# tests turn it on, with a folder of their own); subprocesses inherit this
os.environ["SOCS_COMPILE_CACHE"] = "0"
# the runtime's builds (shared libraries, extensions, FMUs) at -O0: gcc takes a third of
# the time of -O2 on generated code, and without -ffast-math the numbers are the same
# bits (test_python_extension.py compares them with a default build); the C that the tests compile
# themselves, for warnings and sanitizers, keeps its own flags
os.environ["SOCS_CFLAGS"] = "-O0"


def _shared_root(tmp_path_factory) -> Path:
    """A folder for the whole session: under xdist every worker has its own basetemp
    (.../popen-gwN) below a common one, which holds this folder."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "socs-cache"
    root.mkdir(exist_ok=True)
    return root


@pytest.fixture(scope="session", autouse=True)
def _cache_root(tmp_path_factory):
    """Shared libraries are built under pytest's tmp paths, never in the user's
    ~/.cache/socs-compiler: one folder for the session, shared by the xdist workers
    (builds and cache entries are written to temporary names and renamed into place,
    so concurrent writers are safe); subprocesses inherit it."""
    old = os.environ.get("SOCS_CACHE_DIR")
    os.environ["SOCS_CACHE_DIR"] = str(_shared_root(tmp_path_factory))
    yield os.environ["SOCS_CACHE_DIR"]
    if old is None:
        os.environ.pop("SOCS_CACHE_DIR", None)
    else:
        os.environ["SOCS_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def cache_dir(_cache_root) -> Path:
    """The session's cache folder (shared libraries, generated modules, compile cache).
    Modules must not point $SOCS_CACHE_DIR elsewhere: a folder of their own hides the
    compilations the other modules and the other xdist worker made (issue 22)."""
    return Path(os.environ["SOCS_CACHE_DIR"])


@pytest.fixture(scope="module")
def shared_compile_cache():
    """The compile cache on, in the session's cache folder: for the modules that test
    what runs on generated code (simulation, IDA, FMUs, extensions) rather than the
    compiler, so that a spec they share is compiled once per session, not once per test.
    The compiler's own tests keep it off (above)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SOCS_COMPILE_CACHE", "1")
        yield


def pytest_collection_modifyitems(config, items):
    """The tests marked slow run first (a stable sort, the same in every xdist worker):
    a long test that starts last keeps one core busy after the other has finished, so
    longest first evens the workers out (issue 22); ``slow(seconds=...)``, a rough
    duration, puts the longest ahead of the others."""
    def order(item):
        slow = item.get_closest_marker("slow")
        return (slow is None, -(slow.kwargs.get("seconds", 0) if slow else 0))
    items.sort(key=order)


# the specs of specs/ whose motion is not determined (test_codegen checks the list)
UNDETERMINED = {"wagon_bath_no_fourier"}
DETERMINED = sorted(p.stem for p in SPEC_PATHS if p.stem not in UNDETERMINED)
# the determined specs that the costliest runtime comparisons (FMPy, IDA, sanitizers) run:
# one or more of each kind of generated code, not every variant of the closed-form piston
# (test_codegen checks that each kind among DETERMINED is here; issue 22)
RUNTIME = ["heat_conduction_two_bodies", "knife_edge", "pendulum_cartesian", "piston_chain",
           "piston_dissipative", "piston_two_gases", "wagon_bath"]


def golden_differences(built: Path) -> list[str]:
    """What differs between the folders NAME/ under ``built`` and the goldens in
    generated/ (folders present on one side only, files that differ or are missing);
    [] when they are the same bytes."""
    golden = REPO / "generated"
    problems = []
    names = sorted(p.name for p in built.iterdir())
    committed = sorted(p.name for p in golden.iterdir() if p.is_dir()) if golden.is_dir() else []
    if names != committed:
        problems.append(f"folders differ: generated {names}, committed {committed}")
    for name in names:
        new, old = built / name, golden / name
        if not old.is_dir():
            continue
        cmp = filecmp.dircmp(new, old)
        for f in sorted(cmp.left_only + cmp.right_only):
            problems.append(f"{name}/{f}")
        for f in sorted(cmp.common_files):          # by content, not by size and date
            if (new / f).read_bytes() != (old / f).read_bytes():
                problems.append(f"{name}/{f}")
    return sorted(set(problems))


@functools.lru_cache(maxsize=None)
def reduced(name: str):
    """driver.run(specs/NAME.socs) up to the reduction, once per process: the Compilation
    is frozen, and the compiler tests of several modules (codegen, equations of motion)
    read the same shipped specs (issue 22)."""
    from socs_compiler.driver import run
    return run(str(SPECS_DIR / f"{name}.socs"))


class LazySpecs(dict):
    """name -> socs_compiler.load(specs/NAME.socs), loaded on first use (not when a
    test module is collected: every xdist worker collects every module)."""

    def __init__(self, names):
        super().__init__()
        self.names = list(names)

    def __missing__(self, name):
        import socs_compiler
        if name not in self.names:
            raise KeyError(name)
        spec = self[name] = socs_compiler.load(SPECS_DIR / f"{name}.socs")
        return spec


# the package is importable from a clean clone even without an install
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

# A small, warning-free spec used as the base of the diagnostic tests.  Line
# numbers matter: the tests below replace whole lines of it.
BASE_SPEC = """\
system demo "a wagon with friction"
coordinates M:
    x                   "position"
coordinates T:
    T > 0               "temperature"
    U                   "internal energy"
parameters:
    m > 0 = 1           "mass"
    mu > 0 = 1/2        "friction"
    nu > 0 = 2          "heat capacity"
lagrangian:
    L = m*x'^2/2 - U
kinematic:
    state: U = nu*T
    energy: m*x''*x' + U' = 0
variational:
    state_var: δU = nu*δT
    work: mu*x'*δx = δU
"""
# 1-based line numbers of BASE_SPEC
LINE = {"coord_x": 3, "coord_T": 5, "param_m": 8, "param_mu": 9, "lagrangian": 12,
        "ck_state": 14, "ck_energy": 15, "cv_state": 17, "cv_work": 18}


def edit(text: str, **lines: str) -> str:
    """BASE-like text with some lines replaced: edit(BASE_SPEC, lagrangian="    L = ...")."""
    out = text.split("\n")
    for key, new in lines.items():
        out[LINE[key] - 1] = new
    return "\n".join(out)


@pytest.fixture
def write_spec(tmp_path):
    """write_spec(text, name='demo.socs') -> path of a spec file in tmp_path."""
    def write(text: str | bytes, name: str = "demo.socs") -> Path:
        path = tmp_path / name
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding="utf-8")
        return path
    return write


@pytest.fixture
def compile_text(write_spec):
    """compile_text(text) -> Compilation of the model stage on that text."""
    from socs_compiler.driver import run

    def go(text: str | bytes, until: str = "model"):
        return run(str(write_spec(text)), until=until)
    return go
