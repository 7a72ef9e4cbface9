"""The long fuzz run of issue 17: N seeded mutants of shipped specs through socs compile.

    python benchmarks/fuzz.py --mutants 10000 --jobs 2 [--specs small|all] [--out FILE]

Each mutant (tools/spec_mutants.py) is compiled in a worker process with a time
limit; an exit-0 compile is built with -std=c99 -Wall -Wextra -Werror -pedantic
(-I its folder), its NAME.json parsed strictly and its NAME.py imported in a fresh
interpreter.  Prints and writes (JSON) the counts: mutants, exit statuses,
tracebacks, timeouts, builds and imports that failed, and every failing seed, so a
failure can be replayed with ``mutant(text, seed)``.  docs/security.md quotes them.
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ["SOCS_COMPILE_CACHE"] = "0"

from tools.spec_mutants import mutant, outcome  # noqa: E402

# specs that compile in about a second: the mutants of the large ones (a chain of
# cells, Andrews' mechanism) cost minutes each and test the same front end
SMALL = ["pendulum_cartesian", "wagon_isolated", "wagon_bath", "piston_adiabatic",
         "piston_isothermal", "knife_edge", "heat_conduction_two_bodies",
         "thermodynamic/wagon_bath", "thermodynamic/piston_adiabatic", "multibody/double_pendulum"]


def _specs(which: str) -> list[Path]:
    if which == "all":
        return sorted((REPO / "specs").glob("**/*.socs"))
    return [REPO / "specs" / f"{n}.socs" for n in SMALL]


_WORKDIR = None


def _init():
    global _WORKDIR
    _WORKDIR = Path(tempfile.mkdtemp(prefix="socs-fuzz-"))


def _one(job):
    seed, path, limit = job
    text, ops = mutant(Path(path).read_text(encoding="utf-8"), seed)
    o = outcome(text, _WORKDIR, limit=limit)
    return seed, Path(path).relative_to(REPO / "specs").as_posix(), ops, o


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mutants", type=int, default=10000)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--specs", choices=("small", "all"), default="small")
    ap.add_argument("--limit", type=float, default=120.0, help="seconds per mutant")
    ap.add_argument("--max-seconds", type=float, default=None,
                    help="stop after this long; the counts say how many mutants ran")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results_fuzz.json"))
    args = ap.parse_args(argv)
    specs = _specs(args.specs)
    jobs = [(s, str(specs[s % len(specs)]), args.limit)
            for s in range(args.first_seed, args.first_seed + args.mutants)]
    counts = collections.Counter()
    failures = []
    clock = time.perf_counter()
    ran = 0
    with multiprocessing.Pool(args.jobs, initializer=_init) as pool:
        for k, (seed, spec, ops, o) in enumerate(pool.imap_unordered(_one, jobs, chunksize=4)):
            counts[f"exit {o.status}"] += 1
            counts["traceback"] += o.traceback
            counts["timeout"] += o.status == "timeout"
            if o.status == 0:
                counts["built"] += bool(o.built)
                counts["imported"] += bool(o.imported)
            if not o.allowed:
                failures.append({"seed": seed, "spec": spec, "edits": list(ops),
                                 "status": o.status, "built": o.built,
                                 "imported": o.imported, "detail": o.detail[-600:]})
            ran = k + 1
            if ran % 500 == 0:
                print(f"{ran} mutants, {time.perf_counter() - clock:.0f} s: {dict(counts)}",
                      flush=True)
            if args.max_seconds is not None and time.perf_counter() - clock > args.max_seconds:
                pool.terminate()
                break
    result = {"mutants": ran, "asked": args.mutants, "first_seed": args.first_seed,
              "specs": args.specs,
              "jobs": args.jobs, "seconds": round(time.perf_counter() - clock, 1),
              "counts": dict(sorted(counts.items())), "failures": failures}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({k: v for k, v in result.items() if k != "failures"}, indent=1))
    print(f"{len(failures)} mutants with an outcome that is not allowed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
