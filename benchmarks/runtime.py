"""Runtime of the generated code of the chain (benchmarks/chain.py) against what users would use
instead: hand-written C, CasADi (generated C and its SX virtual machine), sympy lambdify, JiTCODE.

    .venv/bin/python benchmarks/runtime.py [--sizes 1 100 1000] [--e2e-sizes 1 100] [--readme]
                                           [--at-commit REV] [--limit S] [--from-json] [--json FILE]

For each chain size N (state size 4N):

a. **C loop**: ns per call of the rhs and of the Jacobian, in a small C driver
   (gcc -O2) that calls the function K times on 16 varying states (cycled) and
   adds one output to a checksum that it prints; the function lives in another
   object file (no LTO), so gcc cannot hoist or elide the call.  K is
   calibrated so that one repeat takes >= 50 ms; the figure is the median over
   repeats, and every kernel of every implementation runs once in each of
   --rounds interleaved rounds (the figure: the median of the rounds), so that
   a change of the machine's load affects them alike.  Implementations: the generated socs C (NAME_rhs, NAME_jac_sparse,
   the dense NAME_jac), the hand-written C of benchmarks/handwritten/chain.c,
   CasADi's generated C (Function.generate of f and of its sparse jacobian,
   nonzeros only, gcc -O2 -std=c99), and the same CasADi SX Functions
   evaluated by CasADi's VM: Function.map(K) (serial, p not mapped) called once
   on K states given as a DM, time / K (the Python call overhead, ~10 us,
   amortised over K >= 64, each call >= 50 ms unless memory caps K).
   A driver that crashes with the default 8 MB stack is rerun with the stack
   limit raised (and both facts are reported).
b. **Python call**: us per call of rhs(t, y, p) through the public API
   (socs_compiler.load(...).compile().rhs), raw ctypes on the generated library
   (argtypes set, pointers prepared), the hand-written C through ctypes,
   sympy lambdify (numpy) of the same ODE, JiTCODE's compiled f, a CasADi
   Function call (numpy in, DM out); timeit, median of 7 repeats.
c. **End to end** (--e2e-sizes): the same integration, scipy solve_ivp LSODA over
   t in [0, 50], rtol 1e-6, atol socs simulate's default, from the chain's
   initial state, with the analytic Jacobian, driven by m.simulate(50,
   method="LSODA", rtol=1e-6) (which also finds the initial state and
   evaluates the outputs at 501 points), by solve_ivp on m.rhs/m.jac, by
   lambdify (rhs and sympy's dense jacobian), by JiTCODE's own LSODA (its
   solve_ivp wrapper) and by the hand-written C through ctypes; the final
   states are compared.  The Python items run with OPENBLAS_NUM_THREADS=1
   (--blas-threads): LSODA's dense LU goes through BLAS level-1 calls, and
   with OpenBLAS's default threads on this 2-core machine one integration at
   N = 100 took 11-12 s of CPU instead of 0.2 s, varying 10x with the load.

Every comparison is a ratio of figures measured in the same run.  Every item runs
in a subprocess with a time limit (a crash or a timeout is reported, not fatal),
and prints a progress line to stderr.  Compiled artifacts are cached under
benchmarks/.build/, keyed by a hash of what they are made from (the spec text
and the socs_compiler source tree for the generated code; the builder code and
the library versions for CasADi and JiTCODE), so a later run at another commit
rebuilds exactly what changed; build times are those of the run that built
the artifact.  Results go to benchmarks/results_runtime.json (merged by N);
--readme rewrites the section between the runtime.py markers of
benchmarks/README.md.  --at-commit REV measures the socs_compiler of commit REV
(git archive into benchmarks/.build/src/) instead of the working tree.

CasADi and JiTCODE are optional (pip install -e '.[bench]'): without one, its
columns are skipped with a one-line message.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import importlib
import inspect
import json
import shutil
import os
import pickle
import platform
import resource
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BUILD = HERE / ".build"
README = HERE / "README.md"
RESULTS = HERE / "results_runtime.json"
BEGIN, END = "<!-- runtime.py: begin -->", "<!-- runtime.py: end -->"
SECTION = "## Runtime against hand-written C, CasADi, lambdify and JiTCODE (issue 7)"
CFLAGS = ["-std=c99", "-O2", "-fPIC"]
NSTATES = 16                        # states cycled through by the timing loops (a power of 2)
T_END, RTOL = 50.0, 1e-6
OPTIONAL = {"casadi": "casadi", "jitcode": "jitcode", "symengine": "symengine"}

sys.path.insert(0, str(HERE))
from chain import chain_spec  # noqa: E402


def say(msg: str) -> None:
    print(f"runtime.py: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------
# the chain's ODE, for the symbolic tools (sympy, symengine, CasADi SX)
# --------------------------------------------------------------------------
def chain_ode(n: int, y, p) -> list:
    """f(y) of the chain of n pistons as expressions in y[0..4n) and p (the generated layout,
    benchmarks/handwritten/chain.h); only + - * /, so that the same code builds sympy,
    symengine and CasADi SX expressions.  Parameter combinations are formed once."""
    g, m, kappa, mu, nu, N0, R, alpha, a_h = (p[k] for k in (0, 1, 2, 3, 4, 5, 6, 7, 9))
    kn = p[15] if n > 1 else None
    inv_m, inv_alpha, c_t, c_tc = 1 / m, 1 / alpha, 1 / (alpha * N0 * R), 1 / nu
    c = kappa * a_h
    tc = [y[2 * n + 2 * i + 1] * c_tc for i in range(n)]
    f = [None] * (4 * n)
    for i in range(n):
        x, v, u = y[2 * i], y[2 * i + 1], y[2 * n + 2 * i]
        pa = u * inv_alpha / x                      # P A
        force = pa - mu * v                         # m x'' + m g
        heat = c * x * (u * c_t - tc[i])            # kappa A_h (T - T_c)
        f[2 * i] = v
        f[2 * i + 1] = force * inv_m - g
        f[2 * n + 2 * i] = -heat
        uc = heat - force * v
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                uc = uc + kn * (tc[j] - tc[i])
        f[2 * n + 2 * i + 1] = uc
    return f


def n_params(n: int) -> int:
    return 16 if n > 1 else 15


def default_parameters(n: int) -> list[float]:
    return [9.0, 1.0, 0.2, 0.8, 0.5, 1.0, 1.0, 1.5, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.1][:n_params(n)]


def timing_states(n: int):
    """NSTATES states in the domain (the same for every implementation); the first is the
    chain's initial state."""
    import numpy as np
    rng = np.random.default_rng(7 + n)
    y = np.empty((NSTATES, 4 * n))
    y[:, 0:2 * n:2] = rng.uniform(5.0, 20.0, (NSTATES, n))
    y[:, 1:2 * n:2] = rng.uniform(-2.0, 2.0, (NSTATES, n))
    y[:, 2 * n::2] = rng.uniform(10.0, 60.0, (NSTATES, n))
    y[:, 2 * n + 1::2] = rng.uniform(5.0, 20.0, (NSTATES, n))
    y[0] = initial_state(n)
    return y


def initial_state(n: int):
    """The spec's initial state (benchmarks/chain.py: x_i, T_i, T_c_i), in the generated layout."""
    import numpy as np
    y = np.zeros(4 * n)
    for i in range(n):
        y[2 * i] = 15 - i % 5
        y[2 * n + 2 * i] = 1.5 * (25 + i % 7)       # U = alpha N0 R T
        y[2 * n + 2 * i + 1] = 0.5 * 20             # U_c = nu T_c
    return y


# --------------------------------------------------------------------------
# hashing, caching, subprocesses
# --------------------------------------------------------------------------
def sha(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else str(part).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def tree_hash(src: Path) -> str:
    """Hash of the socs_compiler package and templates/ under src (every file, by path)."""
    h = hashlib.sha256()
    for sub in ("socs_compiler", "templates"):
        for f in sorted((src / sub).rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts and f.suffix != ".pyc":
                h.update(str(f.relative_to(src)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def version(package: str) -> str | None:
    from importlib import metadata
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def run_cmd(cmd, timeout: float, cwd=None, big_stack: bool = False, env=None) -> dict:
    """Run cmd; {"rc", "stdout", "stderr", "seconds", "timeout": bool, "signal": name|None}."""
    def raise_stack():
        soft, hard = resource.getrlimit(resource.RLIMIT_STACK)
        resource.setrlimit(resource.RLIMIT_STACK, (hard, hard))
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, preexec_fn=raise_stack if big_stack else None,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        timed_out = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        timed_out = True
    rc = proc.returncode
    sig = signal.Signals(-rc).name if rc is not None and rc < 0 and not timed_out else None
    return {"rc": rc, "stdout": out, "stderr": err, "seconds": time.perf_counter() - t0,
            "timeout": timed_out, "signal": sig}


def failure_text(r: dict, limit: float) -> str:
    if r["timeout"]:
        return f"> {limit:g} s (time limit)"
    if r["signal"]:
        return f"crashed ({r['signal']})"
    lines = [ln for ln in r["stderr"].strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error" in ln.lower()]
    return "failed: " + ((errors or lines)[-1 if not errors else 0][:200] if lines
                         else f"exit status {r['rc']}")


class Context:
    """What the items of one size share: paths, the source tree, the limits."""

    def __init__(self, args, n: int, src: Path):
        self.args, self.n, self.src = args, n, src
        self.ny, self.np = 4 * n, n_params(n)
        self.env = dict(os.environ)
        if src != ROOT:
            self.env["PYTHONPATH"] = str(src) + os.pathsep + self.env.get("PYTHONPATH", "")
        BUILD.mkdir(parents=True, exist_ok=True)
        self.states_file = BUILD / f"states_{n}.bin"
        states = timing_states(n)
        params = default_parameters(n)
        with open(self.states_file, "wb") as fh:
            fh.write(struct.pack("<3i", NSTATES, self.ny, self.np))
            fh.write(states.astype("<f8").tobytes())
            fh.write(struct.pack(f"<{self.np}d", *params))
        self.socs_dir: Path | None = None
        self.hw_dir: Path | None = None
        self.casadi_dir: Path | None = None
        self.jitcode_module: str | None = None

    def item(self, name: str, limit: float, **extra) -> dict:
        """Run the item `name` in a subprocess: its JSON result, or {"error": ...}."""
        ctx = {"n": self.n, "src": str(self.src), "states": str(self.states_file),
               "socs_dir": str(self.socs_dir) if self.socs_dir else None,
               "hw_dir": str(self.hw_dir) if self.hw_dir else None,
               "casadi_dir": str(self.casadi_dir) if self.casadi_dir else None,
               "jitcode_module": self.jitcode_module, "api_cache": str(BUILD / "socs-api"),
               "budget": self.args.budget, "blas_threads": self.args.blas_threads, **extra}
        with tempfile.TemporaryDirectory(dir=BUILD) as tmp:
            cfile, ofile = Path(tmp, "ctx.json"), Path(tmp, "out.json")
            cfile.write_text(json.dumps(ctx))
            r = run_cmd([sys.executable, str(Path(__file__).resolve()), "--item", name,
                         "--context", str(cfile), "--out", str(ofile)], limit, env=self.env,
                        cwd=tmp)
            if r["rc"] == 0 and ofile.is_file():
                return json.loads(ofile.read_text())
            return {"error": failure_text(r, limit)}


# --------------------------------------------------------------------------
# items (each in its own subprocess)
# --------------------------------------------------------------------------
def _load_states(path: str):
    import numpy as np
    with open(path, "rb") as fh:
        ns, ny, np_ = struct.unpack("<3i", fh.read(12))
        states = np.frombuffer(fh.read(8 * ns * ny), dtype="<f8").reshape(ns, ny).copy()
        params = np.frombuffer(fh.read(8 * np_), dtype="<f8").copy()
    return states, params


def _deep(fn, *args):
    """fn(*args) in a thread with a 1 GB stack and a high recursion limit: pickling the deep
    sympy trees of a large model overflows the default limits."""
    import threading
    out = {}

    def run():
        try:
            out["value"] = fn(*args)
        except BaseException as exc:            # noqa: B902 - re-raised below
            out["error"] = exc
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(1_000_000)
    threading.stack_size(1 << 30)
    try:
        thread = threading.Thread(target=run)
        thread.start()
        thread.join()
    finally:
        threading.stack_size(0)
        sys.setrecursionlimit(old)
    if "error" in out:
        raise out["error"]
    return out["value"]


def _socs_model(ctx):
    """The compiled model through the public API (socs_compiler.load(...).compile()): from the
    Spec pickled by the pipeline item if there is one (the pipeline is not rerun), else by
    running socs_compiler.load again; compiled into the benchmark's cache."""
    path = Path(ctx["socs_dir"]) / "spec.pickle"
    if path.is_file():
        def load():
            with open(path, "rb") as fh:
                return pickle.load(fh)
        spec = _deep(load)
    else:
        import socs_compiler
        from socs_compiler.diagnostics import Source
        spec = socs_compiler.load(Source(f"chain_{ctx['n']}.socs", chain_spec(ctx["n"])))
    return spec.compile(cache_dir=ctx["api_cache"])


def item_pipeline(ctx) -> dict:
    """socs_compiler.load on the chain's spec: the generated files and the pickled Spec."""
    import socs_compiler
    from socs_compiler.diagnostics import Source
    n, out = ctx["n"], Path(ctx["target"])
    t0 = time.perf_counter()
    spec = socs_compiler.load(Source(f"chain_{n}.socs", chain_spec(n)))
    seconds = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    for fname, text in spec.generated.files:
        (out / fname).write_text(text, encoding="utf-8")
    t0 = time.perf_counter()

    def dump():
        with open(out / "spec.pickle", "wb") as fh:
            pickle.dump(spec, fh, protocol=pickle.HIGHEST_PROTOCOL)
    try:
        _deep(dump)
        pickled = f"{time.perf_counter() - t0:.1f} s"
    except Exception as exc:    # the items that need the model then run the pipeline again
        (out / "spec.pickle").unlink(missing_ok=True)
        pickled = f"failed: {type(exc).__name__}: {str(exc)[:200]}"
    return {"pipeline_s": seconds, "pickle": pickled, "c_kb": len(spec.generated.text(f"chain_{n}.c").encode()) / 1024,
            "jac_nnz": spec.meta["jacobian_sparsity"]["nnz"], "nz": spec.meta["sizes"]["nz"]}


def casadi_functions(n: int):
    import casadi as ca
    y = ca.SX.sym("y", 4 * n)
    p = ca.SX.sym("p", n_params(n))
    f = ca.vertcat(*chain_ode(n, [y[k] for k in range(4 * n)], [p[k] for k in range(n_params(n))]))
    rhs = ca.Function("ca_rhs", [y, p], [f])
    jac = ca.Function("ca_jac", [y, p], [ca.jacobian(f, y)])
    return rhs, jac


def item_casadi_build(ctx) -> dict:
    """CasADi: SX expressions, the sparse jacobian, C code generation (ca_N.c)."""
    import casadi as ca
    n, out = ctx["n"], Path(ctx["target"])
    t0 = time.perf_counter()
    rhs, jac = casadi_functions(n)
    t1 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator(f"ca_{n}.c")
    gen.add(rhs)
    gen.add(jac)
    gen.generate(str(out) + os.sep)
    t2 = time.perf_counter()
    sp = jac.sparsity_out(0)
    return {"build_s": t1 - t0, "codegen_s": t2 - t1, "jac_nnz": sp.nnz(),
            "colind": list(sp.colind()), "row": list(sp.row()),
            "c_kb": (out / f"ca_{n}.c").stat().st_size / 1024}


def _jitcode_symbols(n: int):
    import symengine
    from jitcode import y as jy
    ys = [jy(k) for k in range(4 * n)]
    ps = [symengine.Symbol(f"p{k}") for k in range(n_params(n))]
    return ys, ps


def item_jitcode_build(ctx) -> dict:
    """JiTCODE: f and its Jacobian compiled (JiTCODE's default flags), saved as a module."""
    from jitcode import jitcode
    n, out = ctx["n"], Path(ctx["target"])
    t0 = time.perf_counter()
    ys, ps = _jitcode_symbols(n)
    ode = jitcode(chain_ode(n, ys, ps), control_pars=ps, wants_jacobian=True, verbose=False)
    ode.compile_C()
    seconds = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    module = ode.save_compiled(str(out) + os.sep, overwrite=True)
    return {"build_s": seconds, "module": str(module)}


def _jitcode_loaded(ctx, params):
    from jitcode import jitcode
    n = ctx["n"]
    _, ps = _jitcode_symbols(n)
    ode = jitcode(n=4 * n, module_location=ctx["jitcode_module"], control_pars=ps, verbose=False)
    ode.set_parameters(*params)
    return ode


def _lambdified(n: int, with_jacobian: bool):
    import sympy as sp
    t = sp.Symbol("t")
    ys = sp.symbols(f"y0:{4 * n}")
    ps = sp.symbols(f"p0:{n_params(n)}")
    t0 = time.perf_counter()
    exprs = chain_ode(n, ys, ps)
    f = sp.lambdify((t, ys, ps), exprs, "numpy")
    t1 = time.perf_counter()
    jac = None
    if with_jacobian:
        jac = sp.lambdify((t, ys, ps), sp.Matrix(exprs).jacobian(ys), "numpy")
    t2 = time.perf_counter()
    return f, jac, {"rhs_s": t1 - t0, "jac_s": (t2 - t1) if with_jacobian else None}


def _timeit(stmt: str, namespace: dict, budget: float) -> dict:
    """us per execution of stmt: number calibrated to >= 20 ms per repeat, median of 7."""
    timer = timeit.Timer(stmt, globals=namespace)
    timer.timeit(1)
    number, t = 1, timer.timeit(1)
    while t < 0.02:
        number = max(2 * number, int(number * 0.025 / max(t, 1e-9)))
        t = timer.timeit(number)
    times, start = [t / number], time.perf_counter()
    while len(times) < 7 and time.perf_counter() - start + t < budget:
        times.append(timer.timeit(number) / number)
    return {"us": 1e6 * statistics.median(times), "us_min": 1e6 * min(times),
            "number": number, "repeats": len(times)}


def item_pycall(ctx) -> dict:
    """us per rhs call from Python, for one path (ctx["path"]); and the value at states[0]."""
    import numpy as np
    n, path = ctx["n"], ctx["path"]
    states, params = _load_states(ctx["states"])
    y, p, t = states[0].copy(), params.copy(), 0.0
    ns = {"t": t, "y": y, "p": p, "np": np}
    build = None
    dp = ctypes.POINTER(ctypes.c_double)
    if path == "socs_api":
        t0 = time.perf_counter()
        m = _socs_model(ctx)
        build = {"load_compile_s": time.perf_counter() - t0}
        ns["m"] = m
        stmt, value = "m.rhs(t, y, p)", lambda: m.rhs(t, y, p)
    elif path in ("socs_ctypes", "handwritten_ctypes"):
        out = np.zeros(4 * n)
        ptrs = {"yp": y.ctypes.data_as(dp), "pp": p.ctypes.data_as(dp), "op": out.ctypes.data_as(dp)}
        if path == "socs_ctypes":
            lib = ctypes.CDLL(str(Path(ctx["socs_dir"]) / f"libchain_{n}.so"))
            f = getattr(lib, f"chain_{n}_rhs")
            f.argtypes = [ctypes.c_double, dp, dp, dp]
            stmt = "f(t, yp, pp, op)"
        else:
            lib = ctypes.CDLL(str(Path(ctx["hw_dir"]) / "libchain.so"))
            f = lib.chain_rhs
            f.argtypes = [ctypes.c_int, ctypes.c_double, dp, dp, dp]
            ns["n"] = n
            stmt = "f(n, t, yp, pp, op)"
        f.restype = ctypes.c_int
        ns.update(ptrs, f=f)

        def value():
            status = eval(stmt, ns)
            if status:
                raise RuntimeError(f"status {status}")
            return out.copy()
    elif path == "lambdify":
        f, _, build = _lambdified(n, False)
        ns["f"] = f
        stmt, value = "f(t, y, p)", lambda: np.array(f(t, y, p), dtype=float)
    elif path == "jitcode":
        ode = _jitcode_loaded(ctx, p)
        ns["f"] = ode.f
        stmt, value = "f(t, y)", lambda: np.asarray(ode.f(t, y))
    elif path == "casadi":
        rhs, _ = casadi_functions(n)
        ns["F"] = rhs
        stmt, value = "F(y, p)", lambda: np.asarray(rhs(y, p)).ravel()
    else:
        raise ValueError(path)
    v = np.asarray(value(), dtype=float).ravel()
    res = _timeit(stmt, ns, ctx["budget"])
    res.update(stmt=stmt, value=v.tolist(), build=build)
    return res


def item_casadi_vm(ctx) -> dict:
    """ns per evaluation by CasADi's SX virtual machine: Function.map(K) on K states (DM)."""
    import casadi as ca
    import numpy as np
    n = ctx["n"]
    states, params = _load_states(ctx["states"])
    rhs, jac = casadi_functions(n)
    res = {}
    for name, fun in (("rhs", rhs), ("jac_sparse", jac)):
        per_eval = None
        k = 64
        while True:
            cols = np.stack([states[i % NSTATES] for i in range(k)], axis=1)
            Y, P = ca.DM(cols), ca.DM(params)
            mapped = fun.map(k, [False, True], [False])     # p: the same for all k
            mapped(Y, P)
            t0 = time.perf_counter()
            mapped(Y, P)
            t = time.perf_counter() - t0
            per_eval = t / k
            too_big = 4 * n * 2 * k > 4e6 or fun.sparsity_out(0).nnz() * 2 * k > 2e7
            if t >= 0.05 or too_big:
                break
            k = min(2 * k if t == 0 else max(2 * k, int(k * 0.06 / t)), 1 << 20)
        times, start = [per_eval], time.perf_counter()
        while len(times) < 7 and time.perf_counter() - start < ctx["budget"]:
            t0 = time.perf_counter()
            mapped(Y, P)
            times.append((time.perf_counter() - t0) / k)
        res[name] = {"ns": 1e9 * statistics.median(times), "ns_min": 1e9 * min(times),
                     "calls": k, "repeats": len(times)}
    res["value"] = np.asarray(rhs(states[0], params)).ravel().tolist()
    return res


def item_e2e(ctx) -> dict:
    """One end-to-end path (ctx["path"]): LSODA over [0, T_END]; wall time, final state."""
    import numpy as np
    from scipy.integrate import solve_ivp
    from socs_compiler.runtime.simulate import DEFAULT_ATOL
    n, path = ctx["n"], ctx["path"]
    _, params = _load_states(ctx["states"])
    p = params.copy()
    y0 = initial_state(n)
    dp = ctypes.POINTER(ctypes.c_double)
    build = None
    opts = {"method": "LSODA", "rtol": RTOL, "atol": DEFAULT_ATOL}

    def ivp(fun, jac):
        def run():
            sol = solve_ivp(fun, (0.0, T_END), y0, jac=jac, **opts)
            if sol.status != 0:
                raise RuntimeError(sol.message)
            return sol.y[:, -1], {"nfev": int(sol.nfev), "njev": int(sol.njev)}
        return run

    if path == "socs_simulate":
        m = _socs_model(ctx)

        def run():
            r = m.simulate(T_END, method="LSODA", rtol=RTOL)
            return r.y[:, -1], {"nfev": r.stats["nfev"], "njev": r.stats["njev"],
                                "integration_s": r.stats["seconds"]}
    elif path == "socs_solve_ivp":
        m = _socs_model(ctx)
        run = ivp(lambda t, y: m.rhs(t, y, p), lambda t, y: m.jac(t, y, p))
    elif path == "handwritten_ctypes":
        lib = ctypes.CDLL(str(Path(ctx["hw_dir"]) / "libchain.so"))
        for fn in (lib.chain_rhs, lib.chain_jac):
            fn.argtypes = [ctypes.c_int, ctypes.c_double, dp, dp, dp]
            fn.restype = ctypes.c_int
        pp, ny = p.ctypes.data_as(dp), 4 * n

        def fun(t, y):
            y = np.ascontiguousarray(y, dtype=float)
            out = np.empty(ny)
            lib.chain_rhs(n, t, y.ctypes.data_as(dp), pp, out.ctypes.data_as(dp))
            return out

        def jac(t, y):
            y = np.ascontiguousarray(y, dtype=float)
            out = np.empty((ny, ny))
            lib.chain_jac(n, t, y.ctypes.data_as(dp), pp, out.ctypes.data_as(dp))
            return out
        run = ivp(fun, jac)
    elif path == "lambdify":
        f, J, build = _lambdified(n, True)
        run = ivp(lambda t, y: np.array(f(t, y, p), dtype=float), lambda t, y: J(t, y, p))
    elif path == "jitcode":
        ode = _jitcode_loaded(ctx, p)

        def run():
            ode.set_integrator("LSODA", rtol=RTOL, atol=DEFAULT_ATOL)
            ode.set_initial_value(y0, 0.0)
            y = ode.integrate(T_END)
            backend = ode.integrator.backend
            return np.array(y), {"nfev": int(backend.nfev), "njev": int(backend.njev)}
    else:
        raise ValueError(path)
    times, inner = [], []
    t0 = time.perf_counter()
    final, stats = run()
    first = time.perf_counter() - t0
    start = time.perf_counter()
    while len(times) < 5 and time.perf_counter() - start + first < ctx["budget"] * 5:
        t0 = time.perf_counter()
        inner.append(run()[1].get("integration_s"))
        times.append(time.perf_counter() - t0)
    if "integration_s" in stats:        # the part of m.simulate spent in solve_ivp, same runs
        stats["integration_s"] = statistics.median(inner if times else [stats["integration_s"]])
    return {"ms": 1e3 * statistics.median(times or [first]), "ms_first": 1e3 * first,
            "repeats": len(times) or 1, "final": np.asarray(final).tolist(), "atol": DEFAULT_ATOL,
            "build": build, **stats}


ITEMS = {"pipeline": item_pipeline, "casadi_build": item_casadi_build,
         "jitcode_build": item_jitcode_build, "pycall": item_pycall, "casadi_vm": item_casadi_vm,
         "e2e": item_e2e}


def item_main(name: str, context: str, out: str) -> int:
    ctx = json.loads(Path(context).read_text())
    threads = ctx.get("blas_threads", 1)
    if threads:                 # before numpy is imported
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = str(threads)
    if ctx["src"] != str(ROOT):
        sys.path.insert(0, ctx["src"])
    try:
        result = ITEMS[name](ctx)
    except Exception as exc:    # reported as the item's result, in one line
        text = " ".join(f"{type(exc).__name__}: {exc}".split())
        result = {"error": "failed: " + (text if len(text) <= 300 else
                                         text[:100] + " ... " + text[-200:])}
    Path(out).write_text(json.dumps(result))
    return 0


# --------------------------------------------------------------------------
# builds (in the main process; each cached)
# --------------------------------------------------------------------------
def cached_item(ctx: Context, kind: str, key: str, item: str, limit: float) -> tuple[Path, dict]:
    """BUILD/kind/key/ made by `item` unless already there; its info (or {"error": ...})."""
    target = BUILD / kind / key
    info_file = target / "info.json"
    if info_file.is_file():
        info = json.loads(info_file.read_text())
        if "error" not in info or info.get("limit", 0) >= limit:
            return target, dict(info, cached=True)
    info = ctx.item(item, limit, target=str(target))
    if "error" not in info or info["error"].endswith("(time limit)"):
        if "error" in info:             # a timeout is not retried with the same or a smaller limit
            info["limit"] = limit
        target.mkdir(parents=True, exist_ok=True)
        info_file.write_text(json.dumps(info))
    return target, dict(info, cached=False)


def gcc_object(source: Path, include: Path, limit: float, extra=()) -> dict:
    """gcc -std=c99 -O2 -fPIC -c source (cached next to it), then a shared library of it."""
    obj = source.with_suffix(".o")
    stamp = source.with_suffix(".gcc.json")
    if obj.is_file() and stamp.is_file():
        return dict(json.loads(stamp.read_text()), cached=True)
    cmd = ["gcc", *CFLAGS, *extra, "-I", str(include), "-c", str(source), "-o", str(obj)]
    r = run_cmd(cmd, limit)
    if r["rc"] != 0:
        return {"error": failure_text(r, limit)}
    info = {"gcc_s": r["seconds"], "command": " ".join(["gcc", *CFLAGS, *extra, "-c"])}
    lib = source.parent / f"lib{source.stem}.so"
    r = run_cmd(["gcc", "-shared", "-o", str(lib), str(obj), "-lm"], limit)
    if r["rc"] != 0:
        return {"error": failure_text(r, limit)}
    stamp.write_text(json.dumps(info))
    return dict(info, cached=False)


DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
static int NS, NY, NP;
static double *states, *P, *out;
%(declarations)s
static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
%(loops)s
static int (*pick(const char *name))(long, double *)
{
%(pick)s
    return 0;
}
static int cmp(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
/* driver KERNEL STATES BUDGET_S [check OUTFILE NOUT] */
int main(int argc, char **argv)
{
    int (*loop)(long, double *);
    FILE *fh;
    double acc = 0.0, t0, t, times[64], budget, start;
    long k = 1;
    int r = 0, bad;
    if (argc < 4 || !(loop = pick(argv[1]))) {
        fprintf(stderr, "usage: driver KERNEL STATES BUDGET [check OUTFILE NOUT]\n");
        return 2;
    }
    fh = fopen(argv[2], "rb");
    if (!fh || fread(&NS, sizeof(int), 1, fh) != 1 || fread(&NY, sizeof(int), 1, fh) != 1
        || fread(&NP, sizeof(int), 1, fh) != 1)
        return 2;
    states = malloc(sizeof(double) * (size_t)NS * NY);
    P = malloc(sizeof(double) * (size_t)NP);
    out = calloc(OUT_SIZE, sizeof(double));
    if (!states || !P || !out || fread(states, sizeof(double), (size_t)NS * NY, fh) != (size_t)NS * NY
        || fread(P, sizeof(double), NP, fh) != (size_t)NP)
        return 2;
    fclose(fh);
    setup();
    budget = atof(argv[3]);
    if (argc >= 7 && strcmp(argv[4], "check") == 0) {
        bad = loop(1, &acc);
        fh = fopen(argv[5], "wb");
        fwrite(out, sizeof(double), (size_t)atol(argv[6]), fh);
        fclose(fh);
        return bad ? 3 : 0;
    }
    start = now();
    for (;;) {                  /* calibrate: one repeat >= 50 ms */
        t0 = now();
        bad = loop(k, &acc);
        t = now() - t0;
        if (bad) {
            fprintf(stderr, "nonzero status\n");
            return 3;
        }
        if (t >= 0.05 || now() - start > budget)
            break;
        k = (t <= 0.0) ? 2 * k : (long)(k * 0.06 / t) + 1;
        if (k < 2) k = 2;
    }
    times[r++] = t / k;
    while (r < 15 && now() - start + t < budget) {
        t0 = now();
        loop(k, &acc);
        times[r++] = (now() - t0) / k;
    }
    qsort(times, r, sizeof(double), cmp);
    printf("%%.6g %%.6g %%d %%ld %%.17g\n", 1e9 * (r %% 2 ? times[r / 2] : 0.5 * (times[r / 2 - 1] + times[r / 2])),
           1e9 * times[0], r, k, acc);
    return 0;
}
"""

LOOP = r"""
static int loop_%(kernel)s(long count, double *acc)
{
    long k;
    int bad = 0;
    for (k = 0; k < count; ++k) {
        const double *y = states + (size_t)(k & (NS - 1)) * NY;
        bad |= %(call)s;
        *acc += out[%(last)s];
    }
    return bad;
}
"""


def build_driver(ctx: Context, impl: str, kernels: dict, declarations: str, setup: str,
                 obj: Path, out_size: str) -> Path | dict:
    """A timing driver linked with obj; kernels: name -> (C call on y, P, out; last index)."""
    loops = "".join(LOOP % {"kernel": k, "call": call, "last": last}
                    for k, (call, last) in kernels.items())
    pick = "".join(f'    if (strcmp(name, "{k}") == 0) return loop_{k};\n' for k in kernels)
    text = DRIVER % {"declarations": declarations + f"\n#define OUT_SIZE ((size_t)({out_size}))\n"
                     + setup, "loops": loops, "pick": pick}
    folder = BUILD / "drivers" / f"{impl}_{ctx.n}-{sha(text, obj.read_bytes())}"
    exe = folder / "driver"
    if not exe.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "driver.c").write_text(text)
        r = run_cmd(["gcc", "-std=c99", "-O2", "-o", str(exe), str(folder / "driver.c"), str(obj),
                     "-lm"], 600)
        if r["rc"] != 0:
            return {"error": failure_text(r, 600)}
    return exe


def run_driver(ctx: Context, exe: Path, kernel: str, limit: float, budget: float) -> dict:
    """ns per call of kernel; rerun with a raised stack limit if it crashes with the default."""
    cmd = [str(exe), kernel, str(ctx.states_file), str(budget)]
    r = run_cmd(cmd, limit)
    note = None
    if r["signal"] == "SIGSEGV":
        note = "crashes (SIGSEGV) with the default 8 MB stack; measured with the stack limit raised"
        r = run_cmd(cmd, limit, big_stack=True)
    if r["rc"] != 0:
        res = {"error": failure_text(r, limit)}
        if note:
            res["error"] = "crashes (SIGSEGV) with the default 8 MB stack; with a raised limit: " \
                + res["error"]
            res["stack_crash"] = True
        return res
    ns, ns_min, reps, calls, _ = r["stdout"].split()
    res = {"ns": float(ns), "ns_min": float(ns_min), "repeats": int(reps), "calls": int(calls)}
    if note:
        res["note"], res["stack_crash"] = note, True
    return res


def driver_output(ctx: Context, exe: Path, kernel: str, nout: int, limit: float):
    """The output of one call of kernel at the first state (for the cross-checks)."""
    import numpy as np
    with tempfile.NamedTemporaryFile(dir=BUILD, suffix=".bin", delete=False) as fh:
        path = fh.name
    try:
        r = run_cmd([str(exe), kernel, str(ctx.states_file), "0", "check", path, str(nout)], limit,
                    big_stack=True)
        if r["rc"] != 0:
            return None
        return np.fromfile(path, dtype=float)
    finally:
        os.unlink(path)


# --------------------------------------------------------------------------
# one size
# --------------------------------------------------------------------------
def measure(args, n: int, src: Path, have: dict) -> dict:
    import numpy as np
    import scipy.sparse as sps
    ctx = Context(args, n, src)
    ny = ctx.ny
    res = {"n": n, "ny": ny, "builds": {}, "c_loop": {}, "python_call": {}, "check": {}}
    builds, cloop = res["builds"], res["c_loop"]

    def progress(what, text):
        say(f"N={n}: {what}: {text}")

    # -- socs: the pipeline (public API), then gcc
    key = sha(chain_spec(n), tree_hash(src), version("sympy"), sys.version_info[:2])
    progress("socs pipeline", "running (cached under .build/socs)" if not (
        BUILD / "socs" / f"chain_{n}-{key}" / "info.json").is_file() else "cached")
    folder, info = cached_item(ctx, "socs", f"chain_{n}-{key}", "pipeline", args.compile_limit)
    builds["socs"] = info
    if "error" not in info:
        gcc = gcc_object(folder / f"chain_{n}.c", folder, args.gcc_limit)
        info.update(gcc)
        if "error" not in gcc:
            ctx.socs_dir = folder
            # the same C built with -Dchain_N_UNCHECKED: no domain checks or finiteness
            # sweeps, as in the hand-written code
            unchecked = folder / "unchecked"
            unchecked.mkdir(exist_ok=True)
            for f in (f"chain_{n}.c", f"chain_{n}.h"):
                if not (unchecked / f).is_file():
                    shutil.copyfile(folder / f, unchecked / f)
            builds["socs_unchecked"] = gcc_object(unchecked / f"chain_{n}.c", unchecked,
                                                  args.gcc_limit, (f"-Dchain_{n}_UNCHECKED",))
    progress("socs build", _fmt_build(builds["socs"], "pipeline_s"))
    # -- hand-written C
    hw_src = {f: (HERE / "handwritten" / f).read_text() for f in ("chain.c", "chain.h")}
    hw_dir = BUILD / "handwritten" / sha(*hw_src.values())
    hw_dir.mkdir(parents=True, exist_ok=True)
    for f, text in hw_src.items():
        if not (hw_dir / f).is_file():
            (hw_dir / f).write_text(text)
    builds["handwritten"] = gcc_object(hw_dir / "chain.c", hw_dir, args.gcc_limit)
    builds["handwritten"]["c_kb"] = len(hw_src["chain.c"].encode()) / 1024
    if "error" not in builds["handwritten"]:
        ctx.hw_dir = hw_dir
    progress("hand-written build", _fmt_build(builds["handwritten"], None))
    # -- CasADi generated C
    if have["casadi"]:
        key = sha(n, version("casadi"), inspect.getsource(chain_ode),
                  inspect.getsource(casadi_functions))
        folder, info = cached_item(ctx, "casadi", f"chain_{n}-{key}", "casadi_build", args.limit)
        builds["casadi"] = info
        if "error" not in info:
            info.update(gcc_object(folder / f"ca_{n}.c", folder, args.gcc_limit))
            if "error" not in info:
                ctx.casadi_dir = folder
        progress("CasADi build", _fmt_build(info, "build_s"))
    # -- JiTCODE
    if have["jitcode"]:
        key = sha(n, version("jitcode"), version("symengine"), version("jitcxde_common"),
                  inspect.getsource(chain_ode), inspect.getsource(item_jitcode_build))
        folder, info = cached_item(ctx, "jitcode", f"chain_{n}-{key}", "jitcode_build",
                                   args.jitcode_limit)
        builds["jitcode"] = info
        if "error" not in info and Path(info["module"]).is_file():
            ctx.jitcode_module = info["module"]
        progress("JiTCODE build (f + Jacobian)", _fmt_build(info, "build_s"))

    # -- a. the C loop
    values = {}
    impls = {}
    if ctx.socs_dir:
        pro = "\n".join(f"int chain_{n}_{k}(double, const double *, const double *, double *);"
                        for k in ("rhs", "jac_sparse", "jac"))
        nnz = builds["socs"]["jac_nnz"]
        impls["socs"] = (pro, "static void setup(void) {}\n", ctx.socs_dir / f"chain_{n}.o",
                         f"{ny} * {ny}", {
                             "rhs": (f"chain_{n}_rhs(0.0, y, P, out)", ny - 1, ny),
                             "jac_sparse": (f"chain_{n}_jac_sparse(0.0, y, P, out)", nnz - 1, nnz),
                             "jac": (f"chain_{n}_jac(0.0, y, P, out)", ny * ny - 1, ny * ny)})
        if "error" not in builds.get("socs_unchecked", {"error": "not built"}):
            impls["socs_unchecked"] = (
                pro, "static void setup(void) {}\n", ctx.socs_dir / "unchecked" / f"chain_{n}.o",
                f"{ny} * {ny}", {
                    "rhs": (f"chain_{n}_rhs(0.0, y, P, out)", ny - 1, ny),
                    "jac_sparse": (f"chain_{n}_jac_sparse(0.0, y, P, out)", nnz - 1, nnz)})
    if ctx.hw_dir:
        nnz = 13 * n - 2 if n > 1 else 11
        impls["handwritten"] = (f'#include "{hw_dir / "chain.h"}"', "static void setup(void) {}\n",
                                hw_dir / "chain.o", f"{ny} * {ny}", {
                                    "rhs": (f"chain_rhs({n}, 0.0, y, P, out)", ny - 1, ny),
                                    "jac_sparse": (f"chain_jac_sparse({n}, 0.0, y, P, out)",
                                                   nnz - 1, nnz),
                                    "jac": (f"chain_jac({n}, 0.0, y, P, out)", ny * ny - 1,
                                            ny * ny)})
    if ctx.casadi_dir:
        nnz = builds["casadi"]["jac_nnz"]
        decl = ("typedef long long int casadi_int;\n" + "".join(
            f"int {f}(const double **arg, double **res, casadi_int *iw, double *w, int mem);\n"
            f"int {f}_work(casadi_int *, casadi_int *, casadi_int *, casadi_int *);\n"
            f"static const double **{f}_arg; static double **{f}_res;\n"
            f"static casadi_int *{f}_iw; static double *{f}_w;\n" for f in ("ca_rhs", "ca_jac")))
        setup = "static void setup(void)\n{\n    casadi_int a, r, i, w;\n" + "".join(
            f"    {f}_work(&a, &r, &i, &w);\n    {f}_iw = malloc(sizeof(casadi_int) * (i + 1));\n"
            f"    {f}_arg = malloc(sizeof(double *) * (a + 2));\n"
            f"    {f}_res = malloc(sizeof(double *) * (r + 1));\n"
            f"    {f}_w = malloc(sizeof(double) * (w + 1));\n    {f}_arg[1] = P;\n"
            f"    {f}_res[0] = out;\n" for f in ("ca_rhs", "ca_jac")) + "}\n"
        impls["casadi_c"] = (decl, setup, ctx.casadi_dir / f"ca_{n}.o", f"{ny} + {nnz}", {
            "rhs": ("(ca_rhs_arg[0] = y, ca_rhs(ca_rhs_arg, ca_rhs_res, ca_rhs_iw, ca_rhs_w, 0))",
                    ny - 1, ny),
            "jac_sparse": ("(ca_jac_arg[0] = y, ca_jac(ca_jac_arg, ca_jac_res, ca_jac_iw, ca_jac_w, 0))",
                           nnz - 1, nnz)})
    exes = {}
    for impl, (decl, setup, obj, out_size, kernels) in impls.items():
        exe = build_driver(ctx, impl, {k: v[:2] for k, v in kernels.items()}, decl, setup, obj,
                           out_size)
        cloop[impl] = {}
        if isinstance(exe, dict):
            cloop[impl] = {k: exe for k in kernels}
            progress(f"C loop {impl}", exe["error"])
        else:
            exes[impl] = exe
    # every kernel of every implementation once per round, so that a change of the machine's
    # load during the run affects them alike; the figure is the median of the rounds' medians
    rounds: dict[tuple[str, str], list[dict]] = {}
    for rnd in range(args.rounds):
        for impl, exe in exes.items():
            for kernel in impls[impl][4]:
                if kernel == "jac" and impl == "socs" and n > args.dense_max:
                    cloop[impl][kernel] = {"error": f"not run above N = {args.dense_max}"}
                    continue
                done = rounds.get((impl, kernel), [])
                if done and ("error" in done[0] or done[0]["ns"] * 1e-9 > args.budget / 2):
                    continue                # failed, or one call is as long as the budget
                r = run_driver(ctx, exe, kernel, args.limit, args.budget / args.rounds)
                rounds.setdefault((impl, kernel), []).append(r)
                if rnd == 0:
                    progress(f"C loop {impl} {kernel} (round 1 of {args.rounds})", _fmt_ns(r))
    for (impl, kernel), rs in rounds.items():
        if "error" in rs[0]:
            cloop[impl][kernel] = rs[0]
            continue
        ok = [r for r in rs if "error" not in r]
        r = dict(ok[0], ns=statistics.median(x["ns"] for x in ok), ns_min=min(x["ns_min"] for x in ok),
                 repeats=sum(x["repeats"] for x in ok), rounds=len(ok),
                 round_ns=[x["ns"] for x in ok])
        cloop[impl][kernel] = r
        progress(f"C loop {impl} {kernel}", _fmt_ns(r))
        nout = impls[impl][4][kernel][2]
        if kernel != "jac" or n <= 100:
            values[impl, kernel] = driver_output(ctx, exes[impl], kernel, nout, args.limit)
    if have["casadi"]:
        r = ctx.item("casadi_vm", args.limit)
        cloop["casadi_vm"] = {k: r.get(k, r) for k in ("rhs", "jac_sparse")}
        if "value" in r:
            values["casadi_vm", "rhs"] = np.array(r["value"])
        progress("CasADi VM (map)", f"rhs {_fmt_ns(cloop['casadi_vm']['rhs'])}, jacobian "
                 f"{_fmt_ns(cloop['casadi_vm']['jac_sparse'])}")

    # -- b. calls from Python
    paths = []
    if ctx.socs_dir:
        paths += ["socs_api", "socs_ctypes"]
    if ctx.hw_dir:
        paths.append("handwritten_ctypes")
    paths.append("lambdify")
    if ctx.jitcode_module:
        paths.append("jitcode")
    if have["casadi"]:
        paths.append("casadi")
    for path in paths:
        r = ctx.item("pycall", args.limit, path=path)
        if "value" in r:
            values[path, "rhs"] = np.array(r.pop("value"))
        res["python_call"][path] = r
        progress(f"Python call {path}", _fmt_us(r))

    # -- cross-checks: every rhs, every Jacobian against the hand-written C
    ref = values.get(("handwritten", "rhs"))
    if ref is not None:
        for (impl, kernel), v in sorted(values.items()):
            if kernel == "rhs" and v is not None and v.shape == ref.shape:
                res["check"][f"{impl} rhs"] = float(np.max(np.abs(v - ref)) / np.max(np.abs(ref)))
        hw = values.get(("handwritten", "jac_sparse"))
        if hw is not None:
            lib = ctypes.CDLL(str(hw_dir / "libchain.so"))
            colptr = np.zeros(ny + 1, dtype=np.intc)
            rowind = np.zeros(len(hw), dtype=np.intc)
            ip = ctypes.POINTER(ctypes.c_int)
            lib.chain_jac_pattern(ctypes.c_int(n), colptr.ctypes.data_as(ip), rowind.ctypes.data_as(ip))
            J_ref = sps.csc_matrix((hw, rowind, colptr), shape=(ny, ny))
            scale = abs(J_ref).max()
            pats = {}
            if ctx.socs_dir:
                meta = json.loads((ctx.socs_dir / f"chain_{n}.json").read_text())["jacobian_sparsity"]
                pats["socs"] = (meta["csc_indices"], meta["csc_indptr"])
                res["check"]["socs pattern = hand-written pattern"] = (
                    meta["csc_indptr"] == colptr.tolist() and meta["csc_indices"] == rowind.tolist())
            if ctx.casadi_dir:
                pats["casadi_c"] = (builds["casadi"]["row"], builds["casadi"]["colind"])
            for impl, (row, col) in pats.items():
                v = values.get((impl, "jac_sparse"))
                if v is not None:
                    J = sps.csc_matrix((v, row, col), shape=(ny, ny))
                    res["check"][f"{impl} jac_sparse"] = float(abs(J - J_ref).max() / scale)
            for impl in ("socs", "handwritten"):
                v = values.get((impl, "jac"))
                if v is not None:
                    res["check"][f"{impl} jac (dense)"] = float(
                        np.max(np.abs(v.reshape(ny, ny) - J_ref.toarray())) / scale)
    progress("cross-checks (max |difference| / max |value| against the hand-written C)",
             ", ".join(f"{k}: {v:.1e}" if isinstance(v, float) else f"{k}: {v}"
                       for k, v in res["check"].items()))

    # -- c. end to end
    if n in args.e2e_sizes:
        e2e = res["end_to_end"] = {}
        e2e_paths = (["socs_simulate", "socs_solve_ivp"] if ctx.socs_dir else []) + \
            (["handwritten_ctypes"] if ctx.hw_dir else []) + ["lambdify"] + \
            (["jitcode"] if ctx.jitcode_module else [])
        for path in e2e_paths:
            r = ctx.item("e2e", args.e2e_limit, path=path)
            e2e[path] = r
            progress(f"end to end {path}", _fmt_ms(r))
        finals = {k: np.array(v["final"]) for k, v in e2e.items() if "final" in v}
        refkey = "socs_simulate" if "socs_simulate" in finals else next(iter(finals), None)
        if refkey:
            r0 = finals[refkey]
            floor = 1e-6 * np.max(np.abs(r0))
            for k, v in finals.items():
                e2e[k]["rel_diff"] = float(np.max(np.abs(v - r0) / np.maximum(np.abs(r0), floor)))
                del e2e[k]["final"]
            e2e["reference"] = refkey
            progress("end to end, final states", ", ".join(
                f"{k}: {e2e[k]['rel_diff']:.1e}" for k in finals))
    return res


def _fmt_build(info, key) -> str:
    if "error" in info:
        return info["error"]
    parts = []
    if key and info.get(key) is not None:
        parts.append(f"{info[key]:.2f} s")
    if info.get("gcc_s") is not None:
        parts.append(f"gcc {info['gcc_s']:.2f} s")
    if info.get("cached"):
        parts.append("cached")
    return ", ".join(parts)


def _fmt_ns(r) -> str:
    if "error" in r:
        return r["error"]
    rounds = f", median of {r['rounds']} rounds" if r.get("rounds", 1) > 1 else ""
    return f"{r['ns']:.4g} ns/call ({r['repeats']} x {r['calls']} calls{rounds})"


def _fmt_us(r) -> str:
    return r["error"] if "error" in r else f"{r['us']:.4g} us/call"


def _fmt_ms(r) -> str:
    return r["error"] if "error" in r else f"{r['ms']:.4g} ms ({r['repeats']} runs)"


# --------------------------------------------------------------------------
# environment, results, README
# --------------------------------------------------------------------------
def environment(src: Path, at_commit: str | None) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return ""
    if at_commit:
        commit, dirty = git("rev-parse", "--short", at_commit) or at_commit, False
    else:
        commit = git("rev-parse", "--short", "HEAD") or "unknown"
        dirty = bool(git("status", "--porcelain", "--", "socs_compiler", "templates"))
    # the last commit that changed the compiler (the same generated code for every later one)
    socs_commit = git("log", "-1", "--format=%h", commit, "--", "socs_compiler", "templates") \
        or commit
    gcc = run_cmd(["gcc", "--version"], 30)["stdout"].splitlines()
    return {"cpu": cpu, "cores": os.cpu_count(), "system": f"{platform.system()} {platform.machine()}",
            "python": platform.python_version(), "gcc": gcc[0] if gcc else "?",
            "versions": {p: version(p) for p in ("socs-compiler", "sympy", "numpy", "scipy",
                                                   "casadi", "jitcode", "symengine")},
            "commit": commit, "socs_commit": socs_commit, "uncommitted_changes": dirty,
            "date": time.strftime("%Y-%m-%d %H:%M", time.localtime())}


def _num(x, digits=3) -> str:
    if x is None:
        return "-"
    if x >= 100:
        return f"{x:,.0f}".replace(",", " ")
    return f"{x:.{digits}g}"


def _short(error: str) -> str:
    """An error message for a table cell: one line, at most about 100 characters."""
    text = " ".join(error.replace("|", "/").split())
    return text if len(text) <= 100 else text[:45] + " ... " + text[-50:]


def _sci(x: float) -> str:
    """1e-06 -> 1e-6 (other values as %g)."""
    mant, exp = f"{x:e}".split("e")
    return f"1e{int(exp)}" if float(mant) == 1.0 else f"{x:g}"


def _ratio(a, b) -> str:
    return "-" if a is None or b is None or b == 0 else (f"{a / b:.2f}" if a / b < 100 else f"{a / b:,.0f}".replace(",", " "))


def _get(d, *keys, field="ns"):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d.get(field) if isinstance(d, dict) else None


def _cell(d, *keys, field="ns", scale=1.0) -> str:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return "-"
        d = d[k]
    if not isinstance(d, dict):
        return "-"
    if "error" in d:
        return _short(d["error"])
    text = _num(d[field] * scale)
    return text + ("*" if d.get("stack_crash") else "")


def render(results: dict) -> str:
    runs = {int(k): v for k, v in results.get("runs", {}).items()}
    if not runs:
        return "(no results)"
    def env_key(r):
        env = r["environment"]
        env = dict(env, commit=env.get("socs_commit", env["commit"]))
        return json.dumps({k: v for k, v in env.items() if k not in ("date", "socs_commit")},
                          sort_keys=True)
    envs = {env_key(r) for r in runs.values()}
    lines = []
    for env_text in sorted(envs):
        env = json.loads(env_text)
        sizes = sorted(n for n, r in runs.items() if env_key(r) == env_text)
        v = env["versions"]
        lines.append(
            f"N = {', '.join(map(str, sizes))}: machine {env['cpu']}, {env['cores']} cores, "
            f"{env['system']}; Python {env['python']}, {env['gcc']}; numpy {v['numpy']}, scipy "
            f"{v['scipy']}, sympy {v['sympy']}, casadi {v['casadi']}, jitcode {v['jitcode']} "
            f"(symengine {v['symengine']}); socs-compiler {v['socs-compiler']}, socs_compiler/ "
            f"and templates/ as of commit {env['commit']} (measured at "
            f"{', '.join(sorted({runs[n]['environment']['commit'] for n in sizes}))}"
            f"{' plus uncommitted changes' if env['uncommitted_changes'] else ''}) "
            f"({', '.join(sorted({runs[n]['environment']['date'] for n in sizes}))}).")
    lines.append("")
    sizes = sorted(runs)
    # builds
    lines += ["Builds (seconds; C size in KB; cached artifacts keep the time of the run that built "
              "them):", "",
              "| N | socs pipeline | socs gcc | socs C | hand-written gcc | CasADi build | CasADi gcc "
              "| CasADi C | JiTCODE f+jac build |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in sizes:
        b = runs[n]["builds"]

        def bc(impl, field):
            """the field, else the error if it is the step that failed, else -"""
            d = b.get(impl)
            if d is None:
                return "-"
            if d.get(field) is not None:
                return _num(d[field])
            first = {"socs": "pipeline_s", "casadi": "build_s", "jitcode": "build_s"}.get(impl)
            failed_here = (field == first) if first and d.get(first) is None else \
                field == "gcc_s"
            return _short(d["error"]) if "error" in d and failed_here else "-"
        cas = b.get("casadi", {})
        cas_build = _num(cas["build_s"] + cas.get("codegen_s", 0)) if "build_s" in cas \
            else bc("casadi", "build_s")
        lines.append(f"| {n} | {bc('socs', 'pipeline_s')} | {bc('socs', 'gcc_s')} | "
                     f"{bc('socs', 'c_kb')} | {bc('handwritten', 'gcc_s')} | {cas_build} | "
                     f"{bc('casadi', 'gcc_s')} | {bc('casadi', 'c_kb')} | {bc('jitcode', 'build_s')} |")
    # C loop
    lines += ["", "C loop, ns per call (median; `*`: crashes with the default 8 MB stack, measured "
              "with the stack limit raised):", "",
              "| N | rhs: socs | hand-written | CasADi C | CasADi VM | socs / hand | CasADi C / hand "
              "| Jacobian: socs sparse | hand-written | CasADi C (nnz) | CasADi VM | socs dense "
              "| socs sparse / CasADi C |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in sizes:
        c = runs[n]["c_loop"]
        lines.append(
            f"| {n} | {_cell(c, 'socs', 'rhs')} | {_cell(c, 'handwritten', 'rhs')} | "
            f"{_cell(c, 'casadi_c', 'rhs')} | {_cell(c, 'casadi_vm', 'rhs')} | "
            f"{_ratio(_get(c, 'socs', 'rhs'), _get(c, 'handwritten', 'rhs'))} | "
            f"{_ratio(_get(c, 'casadi_c', 'rhs'), _get(c, 'handwritten', 'rhs'))} | "
            f"{_cell(c, 'socs', 'jac_sparse')} | {_cell(c, 'handwritten', 'jac_sparse')} | "
            f"{_cell(c, 'casadi_c', 'jac_sparse')} | {_cell(c, 'casadi_vm', 'jac_sparse')} | "
            f"{_cell(c, 'socs', 'jac')} | "
            f"{_ratio(_get(c, 'socs', 'jac_sparse'), _get(c, 'casadi_c', 'jac_sparse'))} |")
    lines += ["", "The same generated C built with `-Dchain_N_UNCHECKED` (no domain checks, no "
              "finiteness sweeps, like the hand-written code), ns per call in the same rounds:", "",
              "| N | rhs: socs unchecked | unchecked / hand | checked / unchecked "
              "| Jacobian: socs unchecked sparse | unchecked / hand | unchecked / CasADi C |",
              "|---:|---:|---:|---:|---:|---:|---:|"]
    for n in sizes:
        c = runs[n]["c_loop"]
        lines.append(
            f"| {n} | {_cell(c, 'socs_unchecked', 'rhs')} | "
            f"{_ratio(_get(c, 'socs_unchecked', 'rhs'), _get(c, 'handwritten', 'rhs'))} | "
            f"{_ratio(_get(c, 'socs', 'rhs'), _get(c, 'socs_unchecked', 'rhs'))} | "
            f"{_cell(c, 'socs_unchecked', 'jac_sparse')} | "
            f"{_ratio(_get(c, 'socs_unchecked', 'jac_sparse'), _get(c, 'handwritten', 'jac_sparse'))} | "
            f"{_ratio(_get(c, 'socs_unchecked', 'jac_sparse'), _get(c, 'casadi_c', 'jac_sparse'))} |")
    # Python calls
    lines += ["", "One rhs call from Python, us (timeit, median of 7):", "",
              "| N | socs API `m.rhs(t, y, p)` | raw ctypes, generated | ctypes, hand-written "
              "| lambdify | JiTCODE `f(t, y)` | CasADi `F(y, p)` | socs API / JiTCODE "
              "| socs API minus the C loop's rhs |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in sizes:
        pc = runs[n]["python_call"]
        api, c_rhs = _get(pc, "socs_api", field="us"), _get(runs[n]["c_loop"], "socs", "rhs")
        over = _num(api - 1e-3 * c_rhs) if api is not None and c_rhs is not None else "-"
        lines.append(
            f"| {n} | {_cell(pc, 'socs_api', field='us')} | {_cell(pc, 'socs_ctypes', field='us')} | "
            f"{_cell(pc, 'handwritten_ctypes', field='us')} | {_cell(pc, 'lambdify', field='us')} | "
            f"{_cell(pc, 'jitcode', field='us')} | {_cell(pc, 'casadi', field='us')} | "
            f"{_ratio(_get(pc, 'socs_api', field='us'), _get(pc, 'jitcode', field='us'))} | {over} |")
    # end to end
    e2e_sizes = [n for n in sizes if "end_to_end" in runs[n]]
    if e2e_sizes:
        atol = next((v.get("atol") for n in e2e_sizes for v in runs[n]["end_to_end"].values()
                     if isinstance(v, dict) and v.get("atol")), None)
        lines += ["", f"End to end, solve_ivp LSODA over [0, {T_END:g}], rtol {_sci(RTOL)}, atol "
                  f"{_sci(atol)}, analytic Jacobian; ms (median of up to 5 runs after a first one), "
                  "rhs/Jacobian evaluations, max relative difference of the final state from "
                  "`m.simulate`'s:", "",
                  "| N | path | ms | nfev | njev | final state rel. diff. | / JiTCODE |",
                  "|---:|---|---:|---:|---:|---:|---:|"]
        names = {"socs_simulate": '`m.simulate(50, method="LSODA", rtol=1e-6)`',
                 "socs_solve_ivp": "solve_ivp on `m.rhs`, `m.jac`",
                 "handwritten_ctypes": "hand-written C via ctypes",
                 "lambdify": "lambdify (rhs, dense sympy jacobian)",
                 "jitcode": "JiTCODE (its LSODA wrapper)"}
        for n in e2e_sizes:
            e = runs[n]["end_to_end"]
            jit = _get(e, "jitcode", field="ms")
            for path, label in names.items():
                if path not in e:
                    continue
                d = e[path]
                if "error" in d:
                    lines.append(f"| {n} | {label} | {_short(d['error'])} | | | | |")
                    continue
                extra = f" ({_num(1e3 * d['integration_s'])} in solve_ivp)" \
                    if d.get("integration_s") else ""
                lines.append(f"| {n} | {label} | {_num(d['ms'])}{extra} | {d.get('nfev', '-')} | "
                             f"{d.get('njev', '-')} | {d.get('rel_diff', 0):.1e} | "
                             f"{_ratio(d['ms'], jit)} |")
    # builds of lambdify
    lam = [(n, runs[n]["end_to_end"]["lambdify"]["build"]) for n in e2e_sizes
           if (runs[n]["end_to_end"].get("lambdify") or {}).get("build")]
    if lam:
        lines += ["", "lambdify build (s): " + "; ".join(
            f"N = {n}: rhs {_num(b['rhs_s'])}, sympy dense jacobian + lambdify {_num(b['jac_s'])}"
            for n, b in lam) + "."]
    # checks
    lines += ["", "Cross-checks at the chain's initial state, max |difference| / max |value| "
              "against the hand-written C: " + "; ".join(
                  f"N = {n}: " + ", ".join(
                      (f"{k} {v:.0e}" if isinstance(v, float) else f"{k}: {'yes' if v else 'no'}")
                      for k, v in runs[n]["check"].items()) for n in sizes) + "."]
    lines += ["", "Targets of issue 7 (measured / target):", "",
              "| target | N | measured | met |", "|---|---:|---:|---|"]
    for row in targets(runs):
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def targets(runs: dict) -> list[list[str]]:
    rows = []

    def add(name, n, value, limit, unit, failed=None):
        if value is None:
            rows.append([name, str(n), _short(failed) if failed else "not measured", "-"])
        else:
            met = value <= limit
            rows.append([name, str(n), f"{value:.3g}{unit}",
                         "yes" if met else f"no ({value / limit:.3g}x the target)"])
    for n in (1, 100, 1000):
        if n in runs:
            c = runs[n]["c_loop"]
            a, b = _get(c, "socs", "rhs"), _get(c, "handwritten", "rhs")
            err = (runs[n]["builds"].get("socs") or {}).get("error")
            add("rhs within 1.1x of hand-written C", n, a / b if a and b else None, 1.1, "x",
                f"socs: {err}" if err else None)
            a = _get(c, "socs_unchecked", "rhs")
            add("rhs within 1.1x of hand-written C, unchecked build", n,
                a / b if a and b else None, 1.1, "x", f"socs: {err}" if err else None)
    for n in sorted(runs):
        c = runs[n]["c_loop"]
        a, b = _get(c, "socs", "jac_sparse"), _get(c, "casadi_c", "jac_sparse")
        why = [f"{k}: {_short(v['error'])}" for k, v in runs[n]["builds"].items()
               if k in ("socs", "casadi") and "error" in v]
        add("sparse Jacobian within 2x of CasADi's nonzeros-only C", n, a / b if a and b else None,
            2.0, "x", "; ".join(why) or None)
        a = _get(c, "socs_unchecked", "jac_sparse")
        add("sparse Jacobian within 2x of CasADi's nonzeros-only C, unchecked build", n,
            a / b if a and b else None, 2.0, "x", "; ".join(why) or None)
    for n in sorted(runs):
        err = (runs[n]["builds"].get("socs") or {}).get("error")
        api = _get(runs[n]["python_call"], "socs_api", field="us")
        add("Python call of the rhs under 0.5 us", n, api, 0.5, " us",
            f"socs: {err}" if err else None)
        # the call's own cost: the call minus the C loop's rhs (another process, so a
        # large rhs leaves noise of either sign)
        c_rhs = _get(runs[n]["c_loop"], "socs", "rhs")
        add("Python call overhead (call minus the C loop's rhs) under 0.5 us", n,
            api - 1e-3 * c_rhs if api is not None and c_rhs is not None else None, 0.5, " us",
            f"socs: {err}" if err else None)
    for n in (1, 100):
        if n in runs and "end_to_end" in runs[n]:
            e = runs[n]["end_to_end"]
            a, b = _get(e, "socs_simulate", field="ms"), _get(e, "jitcode", field="ms")
            add("socs simulate at least as fast as JiTCODE + LSODA", n, a / b if a and b else None,
                1.0, "x", (e.get("socs_simulate") or {}).get("error"))
    return rows


def write_readme(text: str) -> None:
    readme = README.read_text()
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in readme and END in readme:
        head, rest = readme.split(BEGIN, 1)
        readme = head + block + rest.split(END, 1)[1]
    else:
        if SECTION not in readme:
            readme = readme.rstrip("\n") + f"\n\n{SECTION}\n"
        readme = readme.rstrip("\n") + "\n\n" + block + "\n"
    README.write_text(readme)


def export_commit(rev: str) -> Path:
    """socs_compiler/ and templates/ of commit rev, under BUILD/src/<sha>/."""
    full = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()
    dest = BUILD / "src" / full[:12]
    if not (dest / "socs_compiler" / "__init__.py").is_file():
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", full, "socs_compiler", "templates"], cwd=ROOT,
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def optional_packages() -> dict[str, bool]:
    """Which optional tools can be imported; a one-line message for each that cannot."""
    have = {}
    for key, module in OPTIONAL.items():
        try:
            importlib.import_module(module)
            have[key] = True
        except ImportError as exc:
            have[key] = False
            say(f"{module} is not installed or cannot be imported ({exc}); pip install -e "
                f"'.[bench]'; skipping the {key} columns")
    if have["jitcode"] and not have["symengine"]:
        have["jitcode"] = False
        say("jitcode needs symengine: skipping the jitcode columns")
    return have


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 100, 1000])
    ap.add_argument("--e2e-sizes", type=int, nargs="+", default=[1, 100])
    ap.add_argument("--readme", action="store_true", help="rewrite the section of benchmarks/README.md")
    ap.add_argument("--from-json", action="store_true", help="only render the saved results")
    ap.add_argument("--at-commit", metavar="REV", help="measure the socs_compiler of this commit")
    ap.add_argument("--limit", type=float, default=300, help="time limit per item (s)")
    ap.add_argument("--compile-limit", type=float, default=1500,
                    help="time limit of the socs pipeline per size (s)")
    ap.add_argument("--gcc-limit", type=float, default=900, help="time limit of one gcc run (s)")
    ap.add_argument("--jitcode-limit", type=float, default=300,
                    help="time limit of JiTCODE's build per size (s)")
    ap.add_argument("--e2e-limit", type=float, default=900, help="time limit per end-to-end path (s)")
    ap.add_argument("--budget", type=float, default=3.0,
                    help="seconds of repeats per timing (a single slow call may exceed it)")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="OPENBLAS/OMP/MKL_NUM_THREADS of the Python items (0: leave as is)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds of the C loop (every kernel once per round, interleaved)")
    ap.add_argument("--dense-max", type=int, default=1000,
                    help="largest N at which the generated dense Jacobian is timed")
    ap.add_argument("--json", type=Path, default=RESULTS, metavar="FILE",
                    help=f"results file (default {RESULTS.relative_to(ROOT)})")
    ap.add_argument("--item", help=argparse.SUPPRESS)
    ap.add_argument("--context", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.item:
        return item_main(args.item, args.context, args.out)
    results = json.loads(args.json.read_text()) if args.json.is_file() else {"runs": {}}
    if not args.from_json:
        have = optional_packages()
        src = export_commit(args.at_commit) if args.at_commit else ROOT
        env = environment(src, args.at_commit)
        say(f"socs_compiler at commit {env['commit']}"
            f"{' plus uncommitted changes' if env['uncommitted_changes'] else ''} ({src})")
        for n in args.sizes:
            t0 = time.perf_counter()
            res = measure(args, n, src, have)
            res["environment"] = env
            res["seconds"] = time.perf_counter() - t0
            results["runs"][str(n)] = res
            results["runs"] = dict(sorted(results["runs"].items(), key=lambda kv: int(kv[0])))
            args.json.write_text(json.dumps(results, indent=1) + "\n")
            say(f"N={n}: done in {res['seconds']:.0f} s; results in {args.json}")
    for run in results["runs"].values():     # results of runs before socs_commit was recorded
        env = run["environment"]
        if "socs_commit" not in env:
            env["socs_commit"] = subprocess.run(
                ["git", "log", "-1", "--format=%h", env["commit"], "--", "socs_compiler",
                 "templates"], cwd=ROOT, capture_output=True, text=True).stdout.strip() \
                or env["commit"]
    text = render(results)
    if args.readme:
        write_readme(text)
        say(f"wrote {README.relative_to(ROOT)}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
