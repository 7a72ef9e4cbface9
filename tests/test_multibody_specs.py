"""Fast checks of the multibody benchmark specs (specs/multibody/, issue 16).

Only the model stage runs (the later stages are slow on these systems, and the
benchmark is about making them fast): every spec parses without errors, its
initial values satisfy C_K and dC_K/dt, and for the three small specs the
Euler-Lagrange expressions of L are the hand-written or published equations at
random points.  The full verification (symbolic EL checks, C_V against C_K,
integration against the published and minimal-coordinate references) is
benchmarks/multibody_reference.py.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from socs_compiler.driver import run

REPO = Path(__file__).resolve().parent.parent
MULTIBODY = REPO / "specs" / "multibody"
NAMES = ("double_pendulum", "four_bar", "slider_crank", "car_axis", "andrews_squeezer")


def _reference_module():
    spec = importlib.util.spec_from_file_location("multibody_reference",
                                                  REPO / "benchmarks" / "multibody_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)       # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def ref():
    return _reference_module()


def test_the_folder_holds_the_five_specs():
    assert sorted(p.stem for p in MULTIBODY.glob("*.socs")) == sorted(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_spec_parses_without_errors(name):
    comp = run(str(MULTIBODY / f"{name}.socs"), until="model")
    assert comp.ok, "\n".join(d.render() for d in comp.diagnostics)
    m = comp.model
    assert len(m.kinematic) == len(m.variational)
    assert {v.name for v in m.initial if v.order == 0} == set(m.jet.names)
    assert {v.name for v in m.initial if v.order == 1} == set(m.jet.names)
    assert "energy" in {o.name for o in m.outputs}


@pytest.mark.parametrize("name", NAMES)
def test_initial_values_are_consistent(ref, name):
    positions, velocities = ref.check_initial(ref.Spec(name))
    assert positions < 1e-9
    assert velocities < 1e-9


@pytest.mark.parametrize("name", ("double_pendulum", "four_bar", "slider_crank"))
def test_euler_lagrange_gives_the_closed_form(ref, name):
    spec = ref.Spec(name)
    got = ref.euler_lagrange(spec)
    expected = ref.CASES[name].expected_el(spec)
    rng = np.random.default_rng(16)
    args = sorted(set().union(*(e.free_symbols for e in got + expected)), key=sp.default_sort_key)
    fg, fe = sp.lambdify(args, got, "numpy"), sp.lambdify(args, expected, "numpy")
    for _ in range(4):
        point = ref.random_point(spec, rng)
        values = [point.get(a, 0.0) for a in args]
        np.testing.assert_allclose(np.array(fg(*values), float), np.array(fe(*values), float),
                                   rtol=1e-12, atol=1e-12)
