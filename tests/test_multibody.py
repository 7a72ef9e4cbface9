"""The multibody benchmarks of specs/multibody/ (issue 16) compiled and simulated.

Each spec is compiled by the whole pipeline (the C_V rows of its loops in
multiplier form), simulated with LSODA at rtol = atol = 1e-12 from its initial values
(Radau at 1e-10 gave the same positions to 1e-8 in 50 times the time),
and its positions compared at t_end with the published reference (Bari test
set: car axis, Andrews' squeezer) or with the minimal-coordinate solution of
benchmarks/multibody_reference.py (double pendulum, four-bar, slider crank):
max relative error <= 1e-7.  The multipliers are outputs; the car axis's are
checked against Bari's (with the opposite sign convention, see the spec).
"""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

import socs_compiler

# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = pytest.mark.usefixtures("shared_compile_cache")

REPO = Path(__file__).resolve().parent.parent
MULTIBODY = REPO / "specs" / "multibody"


def _reference():
    spec = importlib.util.spec_from_file_location("multibody_reference",
                                                  REPO / "benchmarks" / "multibody_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)
    spec.loader.exec_module(module)
    return module


REF = _reference()


@functools.lru_cache(maxsize=None)          # a compilation per spec and test session
def _simulate(name: str):
    case = REF.CASES[name]
    model = socs_compiler.load(MULTIBODY / f"{name}.socs").compile()
    result = model.simulate(t_end=case.t_end, rtol=1e-12, atol=1e-12, points=3, method="LSODA")
    return case, model, result


def _position_error(case, model, result) -> float:
    reference = case.published if case.published is not None else case.stated
    worst = 0.0
    for n in model.coordinate_names:
        if n in reference:
            worst = max(worst, abs(result[n][-1] - reference[n]) / abs(reference[n]))
    return worst


@pytest.mark.parametrize("name", ["double_pendulum", "four_bar", "slider_crank", "car_axis"])
def test_simulation_matches_the_reference(name):
    case, model, result = _simulate(name)
    assert _position_error(case, model, result) <= 1e-7
    assert max(abs(v) for v in result.summary().invariant_drift.values()) < 1e-6


def test_car_axis_multipliers_are_baris():
    case, model, result = _simulate("car_axis")
    names = [n for n in model.output_names if n.startswith("lambda")]
    ours = np.array([result[n][-1] for n in names])
    assert ours.shape == (2,)
    assert np.max(np.abs(-ours - np.array(REF.CAR_LAMBDA)) / np.abs(REF.CAR_LAMBDA)) < 1e-5


@pytest.mark.slow               # its compile: 10 s
def test_andrews_squeezer_matches_andsoln():
    case, model, result = _simulate("andrews_squeezer")
    assert _position_error(case, model, result) <= 1e-7
