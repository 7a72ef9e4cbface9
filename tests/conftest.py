"""Shared helpers of the test suite: the repository layout and small spec builders."""

from __future__ import annotations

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


@pytest.fixture(scope="session", autouse=True)
def _cache_root(tmp_path_factory):
    """Shared libraries are built under pytest's tmp paths, never in the user's
    ~/.cache/socs-compiler (one folder per xdist worker; subprocesses inherit it)."""
    old = os.environ.get("SOCS_CACHE_DIR")
    os.environ["SOCS_CACHE_DIR"] = str(tmp_path_factory.mktemp("socs-cache"))
    yield
    if old is None:
        os.environ.pop("SOCS_CACHE_DIR", None)
    else:
        os.environ["SOCS_CACHE_DIR"] = old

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
