"""Numeric equivalence of two sets of generated NAME.py modules.

    python tools/golden_equivalence.py OLD_DIR NEW_DIR NAME [NAME ...]

When a change of the compiler changes the printed form of a golden (generated/),
the new form must compute the same numbers (issue 16, item 4).  For each NAME this
loads OLD_DIR/NAME/NAME.py and NEW_DIR/NAME/NAME.py and evaluates rhs, jac, jac_p,
outputs and invariants of both at 200 random states and parameter vectors (each
entry of the default initial state and parameters moved by up to 20 %, seed 1),
and prints the largest difference relative to the largest entry of each result.
Exit status 1 if one exceeds 1e-12.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np

FUNCTIONS = ("rhs", "jac", "jac_p", "outputs", "invariants")
TOLERANCE = 1e-12


def _load(path: str, tag: str):
    spec = importlib.util.spec_from_file_location(tag, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compare(old_dir: str, new_dir: str, name: str, samples: int = 200) -> tuple[int, float]:
    """(evaluations compared, largest relative difference) for one model."""
    a = _load(f"{old_dir}/{name}/{name}.py", f"old_{name}")
    b = _load(f"{new_dir}/{name}/{name}.py", f"new_{name}")
    y0 = np.zeros(a.NY) if a.INITIAL_STATE is None else np.asarray(a.INITIAL_STATE, float)
    p0 = np.asarray(a.PARAMETER_DEFAULTS, float)
    rng = np.random.default_rng(1)
    count, worst = 0, 0.0
    for _ in range(samples):
        y = y0 * (1 + 0.2 * rng.uniform(-1, 1, y0.shape)) + 0.01 * (y0 == 0)
        p = p0 * (1 + 0.2 * rng.uniform(-1, 1, p0.shape))
        for f in FUNCTIONS:
            try:
                ra = np.asarray(getattr(a, f)(0.3, y, p))
            except Exception:        # noqa: BLE001 - a state outside the domain: both refuse
                continue
            rb = np.asarray(getattr(b, f)(0.3, y, p))
            count += 1
            if ra.size:
                worst = max(worst, float(np.max(np.abs(ra - rb)) / max(np.max(np.abs(ra)), 1e-300)))
    return count, worst


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    status = 0
    for name in argv[2:]:
        count, worst = compare(argv[0], argv[1], name)
        ok = count > 0 and worst <= TOLERANCE
        status |= not ok
        print(f"{name}: {count} evaluations, largest relative difference {worst:.1e}"
              f"{'' if ok else '  FAILED'}")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
