"""The hand-written C of the chain benchmark (benchmarks/handwritten/chain.c) is the same ODE
as the generated chain_N code, so that benchmarks/runtime.py compares like with like.

For N = 1, 2, 5 both are compiled with gcc and called through ctypes at random
states in the domain and random parameter vectors: the right-hand sides, the
dense Jacobians and the sparse (CSC) Jacobians agree to about 1e-12 relative,
and the hand-written CSC pattern is the generated one (same order), so that
values[k] of both are the same entry.
"""

from __future__ import annotations

import ctypes
import importlib.util
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import socs_compiler
from socs_compiler.diagnostics import Source

REPO = Path(__file__).resolve().parent.parent
HANDWRITTEN = REPO / "benchmarks" / "handwritten"
SIZES = (1, 2, 5)
RTOL = 1e-12

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc"),
              pytest.mark.xdist_group("benchmark_handwritten")]     # one build of the chains

_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def _chain_module():
    spec = importlib.util.spec_from_file_location("chain", REPO / "benchmarks" / "chain.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _gcc_shared(sources, out: Path, include: Path) -> subprocess.Popen:
    """Start gcc on ``sources`` into the shared library ``out`` (wait with :func:`_open`):
    at -O0, since only the numbers are compared (IEEE arithmetic, no -ffast-math: the
    same bits at every -O), and -O2 took three times as long on the chains."""
    cmd = ["gcc", "-std=c99", "-O0", "-fPIC", "-shared", "-I", str(include), "-o", str(out),
           *map(str, sources), "-lm"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _open(build: subprocess.Popen, out: Path) -> ctypes.CDLL:
    _, err = build.communicate()
    assert build.returncode == 0, err
    return ctypes.CDLL(str(out))


@pytest.fixture(scope="module")
def handwritten(tmp_path_factory):
    out = tmp_path_factory.mktemp("hw") / "libchain.so"
    lib = _open(_gcc_shared([HANDWRITTEN / "chain.c"], out, HANDWRITTEN), out)
    for fn in ("chain_rhs", "chain_jac_sparse", "chain_jac"):
        f = getattr(lib, fn)
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.c_int, ctypes.c_double, _DP, _DP, _DP]
    for fn in ("chain_ny", "chain_np", "chain_jac_nnz"):
        getattr(lib, fn).argtypes = [ctypes.c_int]
    lib.chain_jac_pattern.argtypes = [ctypes.c_int, _IP, _IP]
    return lib


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """N -> (ctypes library, metadata) of the generated chain_N code."""
    chain = _chain_module()
    builds = {}
    for n in SIZES:                         # gcc on one size runs while the next is compiled
        spec = socs_compiler.load(Source(f"chain_{n}.socs", chain.chain_spec(n)))
        folder = tmp_path_factory.mktemp(f"chain_{n}")
        for ext in ("c", "h"):
            (folder / f"chain_{n}.{ext}").write_text(spec.generated.text(f"chain_{n}.{ext}"))
        so = folder / f"libchain_{n}.so"
        builds[n] = (_gcc_shared([folder / f"chain_{n}.c"], so, folder), so, spec.meta)
    out = {}
    for n, (build, so, meta) in builds.items():
        lib = _open(build, so)
        for fn in ("rhs", "jac", "jac_sparse"):
            f = getattr(lib, f"chain_{n}_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_double, _DP, _DP, _DP]
        out[n] = (lib, meta)
    return out


def _ptr(a):
    return a.ctypes.data_as(_DP)


def _random_points(n: int, meta: dict, count: int = 6):
    """(y, p) pairs: the defaults at the initial state, then random states and parameters."""
    rng = np.random.default_rng(1000 + n)
    defaults = np.array([p["default"] for p in meta["parameters"]], dtype=float)
    yield np.array(meta["initial_state"], dtype=float), defaults
    for _ in range(count):
        y = np.empty(4 * n)
        y[0:2 * n:2] = rng.uniform(0.5, 20.0, n)          # x_i > 0
        y[1:2 * n:2] = rng.uniform(-3.0, 3.0, n)          # x_i'
        y[2 * n::2] = rng.uniform(2.0, 60.0, n)           # U_i > 0 (T_i > 0)
        y[2 * n + 1::2] = rng.uniform(1.0, 30.0, n)       # U_c_i > 0 (T_c_i > 0)
        p = defaults.copy()
        names = [q["name"] for q in meta["parameters"]]
        for k, name in enumerate(names):
            p[k] = rng.uniform(-1.0, 1.0) if name in ("S0", "S_c0") else rng.uniform(0.3, 3.0)
        yield y, p


def _assert_close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.maximum(np.abs(b), 1e-3 * np.max(np.abs(b)))
    err = np.max(np.abs(a - b) / scale)
    assert err <= RTOL, f"{what}: max relative difference {err:.3g}"


def _handwritten_pattern(lib, n):
    colptr = np.zeros(4 * n + 1, dtype=np.intc)
    rowind = np.zeros(lib.chain_jac_nnz(n), dtype=np.intc)
    lib.chain_jac_pattern(n, colptr.ctypes.data_as(_IP), rowind.ctypes.data_as(_IP))
    return colptr, rowind


def _dense(colptr, rowind, values, ny):
    J = np.zeros((ny, ny))
    for c in range(ny):
        for k in range(colptr[c], colptr[c + 1]):
            J[rowind[k], c] = values[k]
    return J


@pytest.mark.parametrize("n", SIZES)
def test_layout_and_pattern(n, generated, handwritten):
    _, meta = generated[n]
    cells = range(1, n + 1)
    states = [s for i in cells for s in (f"x_{i}", f"x_{i}'")] + \
             [s for i in cells for s in (f"U_{i}", f"U_c_{i}")]
    assert meta["names"]["states"] == states
    params = ["g", "m", "kappa", "mu", "nu", "N0", "R", "alpha", "A", "a_h", "T0", "V0", "S0",
              "T_c0", "S_c0"] + (["kappa_n"] if n > 1 else [])
    assert meta["names"]["parameters"] == params
    assert handwritten.chain_ny(n) == meta["sizes"]["ny"] == 4 * n
    assert handwritten.chain_np(n) == meta["sizes"]["np"]
    colptr, rowind = _handwritten_pattern(handwritten, n)
    sparsity = meta["jacobian_sparsity"]
    assert sparsity["jac_sparse_order"] == "csc"
    assert colptr.tolist() == sparsity["csc_indptr"], "the generated CSC pattern changed"
    assert rowind.tolist() == sparsity["csc_indices"], "the generated CSC pattern changed"


@pytest.mark.parametrize("n", SIZES)
def test_rhs_and_jacobians_agree(n, generated, handwritten):
    lib, meta = generated[n]
    ny, nnz = 4 * n, meta["jacobian_sparsity"]["nnz"]
    gen_rhs, gen_jac, gen_sparse = (getattr(lib, f"chain_{n}_{f}") for f in ("rhs", "jac",
                                                                           "jac_sparse"))
    g_csc = (np.array(meta["jacobian_sparsity"]["csc_indptr"]),
             np.array(meta["jacobian_sparsity"]["csc_indices"]))
    h_csc = _handwritten_pattern(handwritten, n)
    h_nnz = handwritten.chain_jac_nnz(n)
    points = 0
    for y, p in _random_points(n, meta):
        f_gen, f_hw = np.full(ny, np.nan), np.full(ny, np.nan)
        assert gen_rhs(0.0, _ptr(y), _ptr(p), _ptr(f_gen)) == 0
        assert handwritten.chain_rhs(n, 0.0, _ptr(y), _ptr(p), _ptr(f_hw)) == 0
        _assert_close(f_hw, f_gen, f"rhs, N = {n}")
        assert abs(np.sum(f_hw[2 * n:]) + np.sum(f_hw[1:2 * n:2] * y[1:2 * n:2] * p[1])
                   + p[0] * p[1] * np.sum(y[1:2 * n:2])) <= 1e-9 * np.sum(np.abs(f_hw)), \
            "the total energy is not conserved"
        J_gen, J_hw = np.full(ny * ny, np.nan), np.full(ny * ny, np.nan)
        assert gen_jac(0.0, _ptr(y), _ptr(p), _ptr(J_gen)) == 0
        assert handwritten.chain_jac(n, 0.0, _ptr(y), _ptr(p), _ptr(J_hw)) == 0
        J_gen, J_hw = J_gen.reshape(ny, ny), J_hw.reshape(ny, ny)
        _assert_close(J_hw, J_gen, f"dense Jacobian, N = {n}")
        v_gen, v_hw = np.full(nnz, np.nan), np.full(h_nnz, np.nan)
        assert gen_sparse(0.0, _ptr(y), _ptr(p), _ptr(v_gen)) == 0
        assert handwritten.chain_jac_sparse(n, 0.0, _ptr(y), _ptr(p), _ptr(v_hw)) == 0
        _assert_close(_dense(*h_csc, v_hw, ny), J_gen, f"sparse Jacobian, N = {n}")
        _assert_close(_dense(*g_csc, v_gen, ny), J_gen, f"generated sparse vs dense, N = {n}")
        # the Jacobian is the derivative of the rhs (central differences)
        h = 1e-6
        for c in range(ny):
            yp, ym = y.copy(), y.copy()
            yp[c] += h * max(1.0, abs(y[c]))
            ym[c] -= h * max(1.0, abs(y[c]))
            fp, fm = np.empty(ny), np.empty(ny)
            handwritten.chain_rhs(n, 0.0, _ptr(yp), _ptr(p), _ptr(fp))
            handwritten.chain_rhs(n, 0.0, _ptr(ym), _ptr(p), _ptr(fm))
            fd = (fp - fm) / (yp[c] - ym[c])
            assert np.allclose(fd, J_hw[:, c], rtol=1e-5, atol=1e-6 * np.max(np.abs(J_hw)))
        points += 1
    assert points == 7
