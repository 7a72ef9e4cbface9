"""The multibody mechanisms of specs/multibody/ against what a user would otherwise write (issue 16).

    PYTHONPATH=. python benchmarks/mechanisms_peers.py [NAME ...] [--limit 300] [--calls 10000]

For each spec, each tool in a fresh process (``--worker TOOL NAME``, killed with its
children after ``--limit`` seconds, reported as "> LIMIT s"; the limit counts the whole
worker, its untimed parse and, for ours, the second load included):

* **ours**: the wall time of ``socs compile --no-cache -q SPEC -o TMPDIR`` in a fresh
  process (as benchmarks/mechanisms.py), then, after the spec is loaded again
  (``socs_compiler.load(path, cache=False)``, not timed), the build of the C backend into an
  empty cache folder (``Spec.compile("c", cache_dir=...)``: gcc on NAME.c and the CPython
  extension) and the cost of one call of the generated ``rhs(t, y)`` from Python.
* **sympy**: ``sympy.physics.mechanics``: ``LagrangesMethod(L, qs, hol_coneqs=C_K)``,
  ``form_lagranges_equations()``, ``mass_matrix_full`` and ``forcing_full`` (timed together
  as "derive"), then both lambdified for numpy (the substitution of the dynamicsymbols by
  plain symbols included: "lambdify"); one rhs is the two lambdified functions and
  ``numpy.linalg.solve(M_full, F_full)``.
* **casadi**: the index-1 multiplier form written by hand in SX: M = hessian of L in q',
  f = dL/dq - (d^2L/dq'dq) q' - d^2L/dq'dt, G = dC_K/dq, b = (d(G q' + dC_K/dt)/dq) q'
  + d(G q' + dC_K/dt)/dt, and [[M, G^T], [G, 0]] [q''; lam] = [f; -b] solved with
  ``casadi.solve`` inside one SX Function ("build": from the sympy expressions to the
  Function); then the same Function through ``CodeGenerator``, gcc -O2 and
  ``casadi.external`` ("C gen+gcc"), and the cost of one call of each from Python (with
  ``casadi.DM`` arguments built once: numpy arrays would add their conversion); "map"
  is the SX Function evaluated on 1000 states in one call of ``F.map(1000)``, per state
  (casadi's own evaluation, without its Python call overhead).

To avoid writing each mechanism three times by hand, the peers take L and C_K from our
parsed model (``socs_compiler.driver.run(path, until="model")``: sympy expressions on the
jet symbols q, q', t, with the spec's definitions substituted): the sympy peer maps the
jet's q, q' to ``dynamicsymbols`` and q'(t), the casadi peer converts the expressions to SX
with a small recursive converter (Add, Mul, Pow, sin, cos, sqrt, ..., symbols and numbers;
no strings are evaluated).  This parse, and that mapping, are *not* in the peers' timings
(they stand for the user's typing).  The parameters stay symbolic in all three (inputs of
the functions, the spec's defaults given at the call); the time t is an input of all three
(car_axis has sin(w t) in its constraints).

Check: at the spec's initial values (``initial:``, missing ones 0) and the default
parameters, q'' of the three must agree; the table's last column is the largest
difference between any two, relative to max |q''|.  A disagreement is printed, not hidden.

One rhs call: ``--calls`` calls (or fewer, when they take more than 2 s) on the same
state; the figure is the mean in microseconds.  Each tool's timings are one run: on a
shared machine compare ratios, not the seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SPECS = ("double_pendulum", "four_bar", "slider_crank", "car_axis", "andrews_squeezer")
TOOLS = ("ours", "sympy", "casadi")
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


# ---------------------------------------------------------------------------
# the parsed spec (not timed: it stands for the user's typing)
# ---------------------------------------------------------------------------
class Parsed:
    def __init__(self, name: str):
        import sympy as sp

        from socs_compiler.driver import run
        self.name = name
        self.path = ROOT / "specs" / "multibody" / f"{name}.socs"
        comp = run(str(self.path), until="model")
        if comp.model is None or any(d.severity == "error" for d in comp.diagnostics):
            raise SystemExit(f"{self.path}: does not parse")
        m = comp.model
        self.names = tuple(m.jet.names)
        self.q = list(m.jet.coordinates(0))
        self.qd = list(m.jet.coordinates(1))
        self.t = next((s for s in m.lagrangian.free_symbols
                       | set().union(*(e.residual.free_symbols for e in m.kinematic))
                       if s.name == "t"), sp.Symbol("t", real=True))
        self.params = [p.symbol for p in m.parameters]
        self.p0 = [float(p.default) for p in m.parameters]
        init = {(v.name, v.order): float(v.value) for v in m.initial}
        self.q0 = [init.get((n, 0), 0.0) for n in self.names]
        self.qd0 = [init.get((n, 1), 0.0) for n in self.names]
        self.L = m.lagrangian
        self.ck = [e.residual for e in m.kinematic]


def per_call(fn, calls: int, budget: float = 2.0) -> float:
    """Mean seconds of fn() over `calls` calls, or over fewer if they take more than `budget` s."""
    fn()
    n, start = 0, time.perf_counter()
    while n < calls:
        for _ in range(min(100, calls - n)):
            fn()
        n += min(100, calls - n)
        if time.perf_counter() - start > budget:
            break
    return (time.perf_counter() - start) / n


# ---------------------------------------------------------------------------
# ours
# ---------------------------------------------------------------------------
def worker_ours(spec: Parsed, calls: int) -> dict:
    import numpy as np

    from socs_compiler.runtime.api import load
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "socs_compiler.cli", "compile", "--no-cache", "-q",
                        str(spec.path), "-o", out], check=True, cwd=ROOT)
        compile_s = time.perf_counter() - start
    loaded = load(spec.path, cache=False)          # not timed: the same compilation again
    with tempfile.TemporaryDirectory() as cache:
        start = time.perf_counter()
        model = loaded.compile("c", cache_dir=cache)
        gcc_s = time.perf_counter() - start
        via = "extension" if model.extension is not None else "ctypes"
        index = {n: i for i, n in enumerate(model.state_names)}
        y = np.zeros(model.ny)
        for n, a, b in zip(spec.names, spec.q0, spec.qd0):
            if n in index:
                y[index[n]], y[index[n + "'"]] = a, b
        dy = model.rhs(0.0, y)
        # a coordinate the compiler eliminated (slider_crank's x3 = L1 cos(phi1) + L2 cos(phi2))
        # is no state: its q'' is not compared
        qdd = [float(dy[index[n + "'"]]) if n in index else None for n in spec.names]
        eliminated = [n for n in spec.names if n not in index]
        rhs_s = per_call(lambda: model.rhs(0.0, y), calls)
    return {"compile": compile_s, "gcc": gcc_s, "rhs": rhs_s, "qdd": qdd, "via": via,
            "eliminated": eliminated}


# ---------------------------------------------------------------------------
# sympy.physics.mechanics + lambdify
# ---------------------------------------------------------------------------
def worker_sympy(spec: Parsed, calls: int) -> dict:
    import numpy as np
    import sympy as sp
    from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols
    # the user's typing: L and C_K on dynamicsymbols (not timed)
    t = dynamicsymbols._t
    qs = [dynamicsymbols(n) for n in spec.names]
    to_dyn = {spec.t: t}
    to_dyn.update(zip(spec.q, qs))
    to_dyn.update(zip(spec.qd, [x.diff(t) for x in qs]))
    L = spec.L.xreplace(to_dyn)
    ck = [c.xreplace(to_dyn) for c in spec.ck]

    start = time.perf_counter()
    lm = LagrangesMethod(L, qs, hol_coneqs=ck)
    lm.form_lagranges_equations()
    MM, FF = lm.mass_matrix_full, lm.forcing_full
    derive_s = time.perf_counter() - start

    start = time.perf_counter()
    tt = sp.Symbol("tt")
    qv = sp.symbols(f"q0:{len(qs)}")
    uv = sp.symbols(f"u0:{len(qs)}")
    back = {x.diff(t): u for x, u in zip(qs, uv)}           # derivatives first
    plain = {x: s for x, s in zip(qs, qv)}

    def flat(e):
        return e.xreplace(back).xreplace(plain).xreplace({t: tt})

    args = [tt, *qv, *uv, *spec.params]
    fM = sp.lambdify(args, flat(MM), "numpy")
    fF = sp.lambdify(args, flat(FF), "numpy")
    lambdify_s = time.perf_counter() - start

    n = len(qs)
    vals = [0.0, *spec.q0, *spec.qd0, *spec.p0]

    def rhs():
        x = np.linalg.solve(np.asarray(fM(*vals), float), np.asarray(fF(*vals), float).ravel())
        return x[n:2 * n]

    qdd = [float(v) for v in rhs()]
    return {"derive": derive_s, "lambdify": lambdify_s, "rhs": per_call(rhs, calls), "qdd": qdd}


# ---------------------------------------------------------------------------
# CasADi, the index-1 multiplier form by hand
# ---------------------------------------------------------------------------
def to_casadi(expr, env: dict, memo: dict | None = None):
    """A sympy expression as casadi SX: symbols from `env`, numbers as floats."""
    import casadi as ca
    import sympy as sp
    memo = {} if memo is None else memo
    if expr in memo:
        return memo[expr]
    if expr.is_Symbol:
        out = env[expr]
    elif expr.is_Number or expr.is_NumberSymbol:
        out = float(expr)
    elif expr.is_Add:
        out = 0
        for a in expr.args:
            out = out + to_casadi(a, env, memo)
    elif expr.is_Mul:
        out = 1
        for a in expr.args:
            out = out * to_casadi(a, env, memo)
    elif expr.is_Pow:
        base, ex = expr.args
        b = to_casadi(base, env, memo)
        if ex == sp.S.Half:
            out = ca.sqrt(b)
        elif ex == -sp.S.Half:
            out = 1 / ca.sqrt(b)
        elif ex.is_Integer:
            out = b ** int(ex)
        else:
            out = b ** to_casadi(ex, env, memo)
    else:
        unary = {sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
                 sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan, sp.sinh: ca.sinh,
                 sp.cosh: ca.cosh, sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign}
        if expr.func in unary:
            out = unary[expr.func](to_casadi(expr.args[0], env, memo))
        elif expr.func == sp.atan2:
            out = ca.atan2(to_casadi(expr.args[0], env, memo), to_casadi(expr.args[1], env, memo))
        else:
            raise NotImplementedError(f"no casadi form for {expr.func}")
    memo[expr] = out
    return out


def worker_casadi(spec: Parsed, calls: int) -> dict:
    import casadi as ca
    import numpy as np
    n, m = len(spec.q), len(spec.ck)
    start = time.perf_counter()
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    t, p = ca.SX.sym("t"), ca.SX.sym("p", len(spec.params))
    env = {spec.t: t}
    env.update({s: q[i] for i, s in enumerate(spec.q)})
    env.update({s: qd[i] for i, s in enumerate(spec.qd)})
    env.update({s: p[i] for i, s in enumerate(spec.params)})
    memo: dict = {}
    L = to_casadi(spec.L, env, memo)
    c = ca.vertcat(*[to_casadi(e, env, memo) for e in spec.ck])
    M, dL_dqd = ca.hessian(L, qd)
    f = ca.gradient(L, q) - ca.mtimes(ca.jacobian(dL_dqd, q), qd) - ca.jacobian(dL_dqd, t)
    G = ca.jacobian(c, q)
    cdot = ca.mtimes(G, qd) + ca.jacobian(c, t)
    b = ca.mtimes(ca.jacobian(cdot, q), qd) + ca.jacobian(cdot, t)
    K = ca.vertcat(ca.horzcat(M, G.T), ca.horzcat(G, ca.SX(m, m)))
    sol = ca.solve(K, ca.vertcat(f, -b))
    F = ca.Function("accel", [t, q, qd, p], [sol[:n]])
    build_s = time.perf_counter() - start

    # DM arguments built once: numpy arrays would add their conversion (about 40 µs a call here)
    args = (ca.DM(0.0), ca.DM(spec.q0), ca.DM(spec.qd0), ca.DM(spec.p0))
    qdd = [float(v) for v in np.array(F(*args)).ravel()]
    rhs_s = per_call(lambda: F(*args), calls)
    # the evaluation without Python's call overhead: 1000 states in one call of F.map
    batch = 1000
    Fm = F.map(batch)
    bargs = tuple(ca.repmat(a, 1, batch) for a in args)
    map_s = per_call(lambda: Fm(*bargs), max(1, calls // batch)) / batch

    out = {"build": build_s, "rhs": rhs_s, "rhs_map": map_s, "qdd": qdd, "ops": F.n_instructions()}
    cc = shutil.which(os.environ.get("CC") or "gcc") or shutil.which("cc")
    if cc:
        with tempfile.TemporaryDirectory() as d:
            start = time.perf_counter()
            gen = ca.CodeGenerator(f"{spec.name}_accel.c")
            gen.add(F)
            gen.generate(d + os.sep)
            so = os.path.join(d, f"{spec.name}_accel.so")
            subprocess.run([cc, "-O2", "-fPIC", "-shared", os.path.join(d, f"{spec.name}_accel.c"),
                            "-o", so, "-lm"], check=True)
            Fc = ca.external("accel", so)
            out["codegen"] = time.perf_counter() - start
            qdd_c = np.array(Fc(*args)).ravel()
            out["qdd_c_diff"] = float(np.max(np.abs(qdd_c - np.array(qdd))))
            out["rhs_c"] = per_call(lambda: Fc(*args), calls)
    return out


WORKERS = {"ours": worker_ours, "sympy": worker_sympy, "casadi": worker_casadi}


# ---------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------
def measure(tool: str, name: str, limit: float, calls: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, __file__, "--worker", tool, name, "--calls", str(calls)]
    # its own process group, so that a timeout also ends the worker's `socs compile`
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=limit)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"timeout": limit}
    for line in reversed(stdout.splitlines()):
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    return {"error": (stderr.strip().splitlines() or ["no output"])[-1]}


def fmt_s(r: dict, key: str, limit: float) -> str:
    if "timeout" in r:
        return f"> {limit:g} s"
    if "error" in r:
        return "error"
    return f"{r[key]:.3f}" if r.get(key) is not None else "-"


def fmt_us(r: dict, key: str) -> str:
    if key not in r:
        return "-"
    return f"{r[key] * 1e6:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=list(SPECS))
    ap.add_argument("--limit", type=float, default=300.0, help="seconds per tool and spec")
    ap.add_argument("--calls", type=int, default=10000, help="rhs calls timed")
    ap.add_argument("--worker", choices=TOOLS, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        result = WORKERS[args.worker](Parsed(args.names[0]), args.calls)
        print("RESULT " + json.dumps(result))
        return

    import casadi
    import numpy
    import sympy

    from socs_compiler import __version__
    print(f"socs-compiler {__version__}, sympy {sympy.__version__}, casadi {casadi.__version__}, "
          f"numpy {numpy.__version__}, Python {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} cores; seconds, µs per rhs call; limit {args.limit:g} s per tool")
    print()
    print("| spec | ours compile | ours gcc | ours rhs µs | sympy derive | sympy lambdify "
          "| sympy rhs µs | casadi build | casadi C gen+gcc | casadi rhs µs (SX / C / map) "
          "| max \\|Δq''\\| rel |")
    print("|---|" + "---:|" * 10)
    notes = []
    for name in args.names:
        res = {tool: measure(tool, name, args.limit, args.calls) for tool in TOOLS}
        for tool, r in res.items():
            if "error" in r:
                notes.append(f"{name}, {tool}: {r['error']}")
        got = {tool: r["qdd"] for tool, r in res.items() if "qdd" in r}
        diff = "-"
        if len(got) > 1:
            import numpy as np
            keep = [k for k in range(len(next(iter(got.values()))))
                    if all(v[k] is not None for v in got.values())]
            vals = [np.array([v[k] for k in keep], float) for v in got.values()]
            scale = max(float(np.max(np.abs(v))) for v in vals) or 1.0
            worst, pair = 0.0, None
            for i in range(len(vals)):
                for j in range(i + 1, len(vals)):
                    d = float(np.max(np.abs(vals[i] - vals[j]))) / scale
                    if d >= worst:
                        worst, pair = d, (list(got)[i], list(got)[j])
            diff = f"{worst:.1e}" + (f" ({len(got)} tools)" if len(got) < 3 else "")
            if worst > 1e-8:
                notes.append(f"{name}: q'' disagree ({pair[0]} vs {pair[1]}, {worst:.1e}): "
                             + "; ".join(f"{k} {v}" for k, v in got.items()))
        o, s, c = res["ours"], res["sympy"], res["casadi"]
        cas_rhs = ("-" if "rhs" not in c else
                   f"{c['rhs'] * 1e6:.1f} / {fmt_us(c, 'rhs_c')} / {fmt_us(c, 'rhs_map')}")
        print(f"| {name} | {fmt_s(o, 'compile', args.limit)} | {fmt_s(o, 'gcc', args.limit)} "
              f"| {fmt_us(o, 'rhs')} | {fmt_s(s, 'derive', args.limit)} "
              f"| {fmt_s(s, 'lambdify', args.limit)} | {fmt_us(s, 'rhs')} "
              f"| {fmt_s(c, 'build', args.limit)} | {fmt_s(c, 'codegen', args.limit)} "
              f"| {cas_rhs} | {diff} |", flush=True)
        if "qdd_c_diff" in c and c["qdd_c_diff"] > 1e-10 * max(1.0, max(map(abs, c["qdd"]))):
            notes.append(f"{name}: casadi's generated C differs from its SX Function by "
                         f"{c['qdd_c_diff']:.1e}")
        if o.get("eliminated"):
            notes.append(f"{name}: {', '.join(o['eliminated'])} eliminated by the compiler (no "
                         "state of ours): q'' compared on the other coordinates")
        if o.get("via") == "ctypes":
            notes.append(f"{name}: ours called through ctypes (the extension did not build)")
    for line in notes:
        print(f"\n- {line}")


if __name__ == "__main__":
    main()
