"""The plain-C embedding example examples/c/ (issue 4): rk4.c built with the
system compiler against committed models of generated/ prints the same RK4
trajectory as the generated numpy module, and reports model errors by status.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "c"
GENERATED = ROOT / "generated"
CC = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc") or shutil.which("clang")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
MODELS = ["piston_dissipative", "wagon_isolated", "pendulum_cartesian"]

pytestmark = [pytest.mark.skipif(CC is None, reason="no C compiler"),
              pytest.mark.usefixtures("shared_compile_cache"),
              pytest.mark.xdist_group("example_c")]        # the module fixtures set up once


def _numpy_model(name: str):
    path = GENERATED / name / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def build(name: str, outdir: Path) -> Path:
    exe = outdir / f"rk4_{name}"
    folder = GENERATED / name
    cmd = [CC, *CFLAGS, f"-DMODEL={name}", "-I", str(folder), "-o", str(exe),
           str(EXAMPLE / "rk4.c"), str(folder / f"{name}.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    assert proc.stderr.strip() == "", proc.stderr
    return exe


def run_example(exe: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60)


def parse(stdout: str):
    lines = stdout.splitlines()
    assert lines[0].startswith("# ")
    assert lines[1].startswith("# t ")
    names = lines[1].split()[2:]
    data = np.array([[float(v) for v in line.split(" ")] for line in lines[2:]])
    return names, data


def numpy_rk4(mod, y0, p, h: float, nsteps: int, every: int):
    """The example's RK4 with the numpy module: rows (t, y) as the example prints them."""
    y = np.array(y0, dtype=float)
    rows = [np.concatenate([[0.0], y])]
    for n in range(nsteps):
        t = n * h
        k1 = mod.rhs(t, y, p)
        k2 = mod.rhs(t + 0.5 * h, y + 0.5 * h * k1, p)
        k3 = mod.rhs(t + 0.5 * h, y + 0.5 * h * k2, p)
        k4 = mod.rhs(t + h, y + h * k3, p)
        y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if (n + 1) % every == 0 or n + 1 == nsteps:
            rows.append(np.concatenate([[(n + 1) * h], y]))
    return np.array(rows)


def assert_rel(got, want, rtol, what):
    scale = np.maximum(np.abs(want), 1e-3 * max(1.0, float(np.max(np.abs(want)))))
    err = np.abs(got - want) / scale
    assert err.max() <= rtol, f"{what}: max relative error {err.max():.3e}"


@pytest.fixture(scope="module")
def exes(tmp_path_factory):
    out = tmp_path_factory.mktemp("example_c")
    return {name: build(name, out) for name in MODELS}


@pytest.mark.parametrize("name", MODELS)
def test_example_matches_numpy_rk4(name, exes):
    mod = _numpy_model(name)
    h, nsteps, every = 0.01, 300, 7
    proc = run_example(exes[name], str(h), str(nsteps), str(every))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    names, got = parse(proc.stdout)
    assert names == list(mod.STATE_NAMES)
    want = numpy_rk4(mod, mod.INITIAL_STATE, mod.PARAMETER_DEFAULTS, h, nsteps, every)
    assert got.shape == want.shape == (1 + nsteps // every + 1, 1 + mod.NY)
    np.testing.assert_array_equal(got[:, 0], want[:, 0])
    assert_rel(got[:, 1:], want[:, 1:], 1e-10, f"{name}: C example vs numpy")
    # the motion is not trivial
    assert np.ptp(got[:, 1]) > 1e-2


def test_example_sets_parameters_and_states_by_name(exes):
    name = "wagon_isolated"
    mod = _numpy_model(name)
    p = np.array(mod.PARAMETER_DEFAULTS)
    p[mod.PARAMETER_NAMES.index("m")] = 2.0
    y0 = np.array(mod.INITIAL_STATE)
    y0[mod.STATE_NAMES.index("x'")] = 0.5
    proc = run_example(exes[name], "0.02", "50", "10", "m=2", "x'=0.5")
    assert proc.returncode == 0, proc.stderr
    _, got = parse(proc.stdout)
    assert_rel(got[:, 1:], numpy_rk4(mod, y0, p, 0.02, 50, 10)[:, 1:], 1e-10,
               "with m=2, x'=0.5")


def test_example_reports_model_errors_by_status(exes):
    name = "piston_dissipative"
    mod = _numpy_model(name)
    # a parameter outside its domain m > 0
    proc = run_example(exes[name], "0.01", "10", "m=-1")
    assert proc.returncode == 2
    assert f"returned {mod.ERR_PARAMETER_DOMAIN} " in proc.stderr and "t = 0" in proc.stderr
    # a state outside the domain x > 0
    proc = run_example(exes[name], "x=-1")
    assert proc.returncode == 2
    assert f"returned {mod.ERR_STATE_DOMAIN} " in proc.stderr
    # the singular pendulum (bob at the pivot): A = 0
    proc = run_example(exes["pendulum_cartesian"], "x=0", "y=0")
    assert proc.returncode == 2, proc.stdout
    assert f"returned {mod.ERR_SINGULAR} " in proc.stderr
    # usage errors
    assert run_example(exes[name], "nosuchname=1").returncode == 1
    assert run_example(exes[name], "-0.1").returncode == 1


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_makefile_builds_the_selected_model(tmp_path):
    build_dir = tmp_path / "build"
    proc = subprocess.run(["make", "-s", "-C", str(EXAMPLE), "MODEL=wagon_isolated",
                           f"BUILD={build_dir}", f"CC={CC}", "run", "ARGS=0.1 3 1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names, got = parse(proc.stdout)
    assert names == ["x", "x'", "U"]
    assert got.shape == (4, 4)
    assert (build_dir / "rk4_wagon_isolated").is_file()
    assert not (EXAMPLE / "build").exists()


@pytest.mark.parametrize("name", MODELS)
def test_example_under_sanitizers(name, tmp_path):
    """The example, driving committed models, runs clean under ASan and UBSan (every
    function of a model of each kind runs under them in test_codegen's C driver)."""
    folder = GENERATED / name
    exe = tmp_path / "rk4"
    # -O0: ASan and UBSan check as much as at -O1, and gcc builds piston_chain's
    # instrumented C in 4 s instead of 18 (the -O2 builds check the warnings)
    cmd = [CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-g", "-O0",
           "-fsanitize=address,undefined", "-fno-sanitize-recover=all", f"-DMODEL={name}",
           "-I", str(folder), "-o", str(exe), str(EXAMPLE / "rk4.c"), str(folder / f"{name}.c"),
           "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 and "sanitize" in proc.stderr:
        pytest.skip("the compiler has no sanitizer runtime")
    assert proc.returncode == 0, proc.stderr
    proc = run_example(exe, "0.01", "100", "20")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr == ""
    mod = _numpy_model(name)
    _, got = parse(proc.stdout)
    want = numpy_rk4(mod, mod.INITIAL_STATE, mod.PARAMETER_DEFAULTS, 0.01, 100, 20)
    assert_rel(got[:, 1:], want[:, 1:], 1e-10, f"{name} under sanitizers")
