"""Compile time per stage of the N-piston chain (benchmarks/chain.py), N = 1, 2, 5, ...

    python benchmarks/run.py [N ...] [--repeat 3] [--cheap 20] [--timeout 600]
                             [--no-emit] [--no-gcc] [--rolled] [--readme] [--json FILE]

For each N the chain's spec (with --rolled its form with indexed families,
which unrolls to the same equations and C) goes through the driver up to the
reduction (read, parse, model, legendre, variational, structure, reduction:
the driver's own timings; "parse" includes the families stage, which unrolls
the rolled form and does nothing on the unrolled one), then socs_compiler.codegen.emit.emit, then gcc on the generated C with
the flags of the C backend (socs_compiler.runtime.build.CFLAGS: -std=c99 -O2 -fPIC
-shared).  Every run is a fresh subprocess (cold sympy caches, comparable
runs) killed after --timeout seconds; the stages it did not finish are shown
as "> timeout".  A size is measured with --repeat runs when one run takes less
than --cheap seconds, else once; the figures are medians.  --readme writes the
tables between the markers of the "Chain" section of benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = Path(__file__).resolve().parent / "README.md"
BEGIN, END = "<!-- run.py: begin -->", "<!-- run.py: end -->"
DEFAULT_N = (1, 2, 5, 10, 20, 50, 100)
FRONT = ("parse", "model", "legendre", "variational", "structure", "reduction", "thermodynamics")
ALL = FRONT + ("emit", "gcc")


# --------------------------------------------------------------------------
# worker: one N, one run, one JSON object per line on stdout as stages finish
# --------------------------------------------------------------------------
def worker(n: int, do_emit: bool, do_gcc: bool, rolled: bool = False) -> int:
    sys.path.insert(0, str(ROOT))
    from socs_compiler.driver import rare_collections
    # emit is called on its own below (its time reported before gcc runs): under the
    # driver's garbage-collector settings, as in a compilation through run()
    with rare_collections():
        return _worker(n, do_emit, do_gcc, rolled)


def _worker(n: int, do_emit: bool, do_gcc: bool, rolled: bool) -> int:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from chain import chain_spec, rolled_chain_spec
    from socs_compiler.diagnostics import Source
    from socs_compiler.driver import run

    def say(**kw):
        print(json.dumps(kw), flush=True)

    text = rolled_chain_spec(n) if rolled else chain_spec(n)
    comp = run(Source(f"chain_{n}.socs", text), until="thermodynamics")
    if comp.reduction is None:
        say(error="; ".join(d.message for d in comp.diagnostics if d.severity == "error"))
        return 1
    timings = dict(comp.timings)
    timings["parse"] = timings.get("parse", 0.0) + timings.pop("families", 0.0)
    for name, seconds in timings.items():
        say(stage=name, seconds=seconds)
    say(dof=comp.reduction.dof, states=len(comp.reduction.states),
        coordinates=len(comp.model.coordinates), spec_bytes=len(text.encode()))
    if not do_emit:
        return 0
    from socs_compiler.codegen.emit import emit
    t0 = time.perf_counter()
    generated = emit(comp.reduction, text)
    say(stage="emit", seconds=time.perf_counter() - t0)
    c_name = f"{generated.name}.c"
    c_text = generated.text(c_name)
    say(c_bytes=len(c_text.encode()), c_lines=c_text.count("\n"),
        py_bytes=len(generated.text(f"{generated.name}.py").encode()))
    if not do_gcc:
        return 0
    from socs_compiler.runtime.build import CFLAGS, c_compiler
    cc = c_compiler()
    if cc is None:
        say(gcc_error="no C compiler")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        for fname, body in generated.files:
            Path(tmp, fname).write_text(body)
        cmd = [cc, *CFLAGS, "-o", str(Path(tmp, f"lib{generated.name}.so")), str(Path(tmp, c_name)),
               "-lm"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        seconds = time.perf_counter() - t0
        if proc.returncode != 0:
            say(gcc_error=proc.stderr[-2000:])
        else:
            say(stage="gcc", seconds=seconds)
    return 0


def one_run(n: int, args) -> dict:
    """Run the worker for N once; stages not reached within the timeout are absent."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(n)]
    if args.no_emit:
        cmd.append("--no-emit")
    if args.no_gcc:
        cmd.append("--no-gcc")
    if args.rolled:
        cmd.append("--rolled")
    out: dict = {"stages": {}, "timed_out": False}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(ROOT))
    try:
        stdout, stderr = proc.communicate(timeout=args.timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
        out["timed_out"] = True
    for line in stdout.splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "stage" in item:
            out["stages"][item["stage"]] = item["seconds"]
        else:
            out.update(item)
    if proc.returncode not in (0, None) and not out["timed_out"] and "error" not in out:
        out["error"] = stderr.strip().splitlines()[-1] if stderr.strip() else f"exit {proc.returncode}"
    return out


def measure(n: int, args) -> dict:
    runs = [one_run(n, args)]
    first = runs[0]
    total = sum(first["stages"].values())
    if args.repeat > 1 and not first["timed_out"] and "error" not in first and total < args.cheap:
        runs += [one_run(n, args) for _ in range(args.repeat - 1)]
    result = {k: v for k, v in first.items() if k != "stages"}
    result["repeats"] = len(runs)
    result["stages"] = {}
    for stage in ALL + ("read",):
        values = [r["stages"][stage] for r in runs if stage in r["stages"]]
        if values:
            result["stages"][stage] = statistics.median(values)
    return result


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------
def _versions() -> str:
    import sympy
    sys.path.insert(0, str(ROOT))
    from socs_compiler import __version__
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    except (OSError, IndexError):
        gcc = "gcc not found"
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=str(ROOT)).stdout.strip() or "unknown"
    except OSError:
        commit = "unknown"
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}; "
            f"Python {platform.python_version()}, sympy {sympy.__version__}, {gcc}; "
            f"socs-compiler {__version__} (commit {commit})")


def _cell(result: dict, stage: str, timeout: float) -> str:
    v = result["stages"].get(stage)
    if v is not None:
        return f"{v:.3f}" if v < 10 else f"{v:.1f}"
    if result.get("timed_out"):
        return f"> {timeout:.0f}"
    return "-"


def _through(r: dict) -> float | None:
    """Seconds from the text to the checked equations of motion (every stage before emit)."""
    if "reduction" not in r["stages"]:
        return None
    return sum(v for s, v in r["stages"].items() if s not in ("emit", "gcc"))


def tables(results: dict[int, dict], args) -> str:
    ns = sorted(results)
    lines = ["| N | DOF | " + " | ".join(ALL) + " | before emit | C size (KB) | repeats |",
             "|---:|---:|" + "---:|" * (len(ALL) + 3)]
    for n in ns:
        r = results[n]
        t = _through(r)
        through = f"{t:.2f}" if t is not None else \
            (f"> {args.timeout:.0f}" if r.get("timed_out") else "-")
        size = f"{r['c_bytes'] / 1024:.0f}" if "c_bytes" in r else "-"
        lines.append(f"| {n} | {r.get('dof', '-')} | "
                     + " | ".join(_cell(r, s, args.timeout) for s in ALL)
                     + f" | {through} | {size} | {r['repeats']} |")
    out = "\n".join(lines)
    base = results.get(min(ns))
    if base is not None and min(ns) == 1:
        lines = ["", "", "Ratios to N = 1 (time of N cells / time of one cell; linear growth is N):", "",
                 "| N | " + " | ".join(ALL) + " | before emit | C size |",
                 "|---:|" + "---:|" * (len(ALL) + 2)]

        def ratio(a, b):
            return f"{a / b:.1f}" if a is not None and b else "-"

        for n in ns:
            r = results[n]
            cells = [ratio(r["stages"].get(s), base["stages"].get(s)) for s in ALL]
            lines.append(f"| {n} | " + " | ".join(cells) + f" | {ratio(_through(r), _through(base))} | "
                         + f"{ratio(r.get('c_bytes'), base.get('c_bytes'))} |")
        out += "\n".join(lines)
    pairs = [(a, b) for a, b in zip(ns, ns[1:]) if a >= 10]
    if pairs:
        lines = ["", "", "Growth exponents k of t ~ N^k between consecutive sizes (1 = linear, "
                 "2 = quadratic):", "",
                 "| N | " + " | ".join(ALL) + " | before emit | C size |",
                 "|---:|" + "---:|" * (len(ALL) + 2)]

        def exponent(x, y, a, b):
            return f"{math.log(y / x) / math.log(b / a):.2f}" if x and y else "-"

        for a, b in pairs:
            ra, rb = results[a], results[b]
            cells = [exponent(ra["stages"].get(s), rb["stages"].get(s), a, b) for s in ALL]
            lines.append(f"| {a} → {b} | " + " | ".join(cells)
                         + f" | {exponent(_through(ra), _through(rb), a, b)} | "
                         + f"{exponent(ra.get('c_bytes'), rb.get('c_bytes'), a, b)} |")
        out += "\n".join(lines)
    return out


def _header(machine: str, args) -> str:
    return (f"Machine: {machine}.  Seconds per stage, median of up to {args.repeat} runs "
            f"(fresh process each; sizes whose first run exceeds {args.cheap:g} s are run once); "
            f"each run is stopped after {args.timeout:.0f} s.  `gcc` is "
            "`gcc -std=c99 -O2 -fPIC -shared` on the generated NAME.c."
            + ("  The chain's rolled form (`chain.py --rolled N`, indexed families; `parse` "
               "includes their unrolling)." if getattr(args, "rolled", False) else ""))


def write_readme(text: str) -> None:
    readme = README.read_text()
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in readme and END in readme:
        head, rest = readme.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        readme = head + block + tail
    else:
        readme = readme.rstrip("\n") + "\n\n" + block + "\n"
    README.write_text(readme)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="*", type=int, help=f"chain sizes (default {' '.join(map(str, DEFAULT_N))})")
    ap.add_argument("--repeat", type=int, default=3, help="runs per size when cheap (median)")
    ap.add_argument("--cheap", type=float, default=20.0,
                    help="repeat only sizes whose first run takes less than this many seconds")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run (default 600)")
    ap.add_argument("--no-emit", action="store_true", help="stop after the reduction")
    ap.add_argument("--no-gcc", action="store_true", help="do not compile the generated C")
    ap.add_argument("--rolled", action="store_true",
                    help="compile the chain's rolled form (indexed families, chain.py --rolled)")
    ap.add_argument("--readme", action="store_true", help="write the tables into benchmarks/README.md")
    ap.add_argument("--json", help="also write the raw figures to this file")
    ap.add_argument("--from-json", help="render the tables of an earlier --json run instead of measuring")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        return worker(args.worker, not args.no_emit, not args.no_gcc, args.rolled)
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        results = {int(n): r for n, r in saved["results"].items()}
        args.repeat, args.cheap, args.timeout = saved.get("options", (args.repeat, args.cheap,
                                                                      args.timeout))
        text = _header(saved["machine"], args) + "\n\n" + tables(results, args)
        print(text)
        if args.readme:
            write_readme(text)
        return 0
    ns = args.n or list(DEFAULT_N)
    if any(n < 1 for n in ns):
        ap.error("N must be at least 1")
    results = {}
    for n in ns:
        t0 = time.perf_counter()
        results[n] = measure(n, args)
        r = results[n]
        print(f"N={n}: " + ", ".join(f"{s} {v:.3f}" for s, v in r["stages"].items())
              + (" (timed out)" if r.get("timed_out") else "") + (f" error: {r['error']}" if "error" in r else "")
              + f"  [{time.perf_counter() - t0:.0f} s wall]", file=sys.stderr, flush=True)
    machine = _versions()
    text = _header(machine, args) + "\n\n" + tables(results, args)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "results": results,
                                               "options": (args.repeat, args.cheap, args.timeout)},
                                              indent=1))
    if args.readme:
        write_readme(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
