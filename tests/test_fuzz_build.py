"""Fuzz of the whole compiler (issue 17): grammar-aware mutants of small shipped specs.

Each seeded mutant (tools/spec_mutants.py: hostile numbers, reserved names, hostile
descriptions, deep nesting, non-ASCII digits, outputs with the compiler's names,
misspelt sections, moved lines) goes through ``socs compile``.  Allowed: exit 1
with diagnostics, or exit 0 with files that build with the documented flags
(``-I`` their folder, so a header that shadows a standard one fails), a NAME.json
that strict JSON accepts and a NAME.py that imports in a fresh interpreter.  Never
a traceback, exit 3 or a run past its time limit.  benchmarks/fuzz.py runs 10^4+.
"""

from __future__ import annotations

import shutil

import pytest

from conftest import REPO, SPECS_DIR
from tools.spec_mutants import mutant, outcome

SMALL = [SPECS_DIR / "pendulum_cartesian.socs", SPECS_DIR / "wagon_isolated.socs",
         SPECS_DIR / "piston_adiabatic.socs", SPECS_DIR / "thermodynamic" / "wagon_bath.socs"]
SEEDS = 48


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_every_mutant_is_refused_or_builds_and_imports(tmp_path):
    assert REPO.is_dir()
    bad, exit0 = [], 0
    for seed in range(SEEDS):
        spec = SMALL[seed % len(SMALL)]
        text, ops = mutant(spec.read_text(encoding="utf-8"), seed)
        o = outcome(text, tmp_path, limit=60.0)
        exit0 += o.status == 0
        if not o.allowed:
            bad.append(f"seed {seed} ({spec.name}, {'+'.join(ops)}): exit {o.status}, "
                       f"built {o.built}, imported {o.imported}: {o.detail[-400:]}")
    assert not bad, "\n".join(bad)
    assert exit0 >= SEEDS // 8            # the mutants reach the code generator, too


@pytest.mark.parametrize("seed, spec", [(8643, "piston_adiabatic.socs"),
                                        (6469, "multibody/double_pendulum.socs")])
def test_mutants_the_long_run_found_are_plain_errors(tmp_path, seed, spec):
    """benchmarks/fuzz.py found these exiting 3: a domain 'alpha > 3/7' that leaves T
    in A z = b beside x'' (KeyError in the implicit residual), and a multiplier-form
    spec with a loop constraint dropped (KeyError naming a multiplier)."""
    text, _ = mutant((SPECS_DIR / spec).read_text(encoding="utf-8"), seed)
    o = outcome(text, tmp_path, limit=120.0)
    assert o.allowed and not o.traceback, o.detail
    assert o.status == 1


def test_mutants_are_deterministic():
    text = SMALL[0].read_text(encoding="utf-8")
    assert [mutant(text, s) for s in range(20)] == [mutant(text, s) for s in range(20)]
    assert len({mutant(text, s)[0] for s in range(20)}) > 15
