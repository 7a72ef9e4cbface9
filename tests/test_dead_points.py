"""The singular locus of a linkage said as the dependence of its constraint rows
(analysis/dead_points.py, issue 16): readable, about the mechanism, and only when
its hypotheses (a positive definite mass matrix, C_V spanning the linearised C_K)
hold."""

from __future__ import annotations

from pathlib import Path

import sympy as sp

from socs_compiler.analysis.dead_points import dead_points
from socs_compiler.driver import run

REPO = Path(__file__).resolve().parent.parent
SLIDER = REPO / "specs" / "multibody" / "slider_crank.socs"


def _warnings(comp) -> list[str]:
    return [d.message for d in comp.diagnostics if d.severity == "warning"]


def test_the_slider_crank_is_singular_at_its_dead_points():
    comp = run(str(SLIDER), until="reduction")
    dead = dead_points(comp.variational)
    phi1, phi2 = (comp.model.jet.symbol(n) for n in ("phi1", "phi2"))
    assert dead is not None and dead.rows == ("slider_y_var", "slider_x_var")
    # the maximal minors of [[L1 cos phi1, L2 cos phi2, 0], [L1 sin phi1, L2 sin phi2, 1]]
    # without the factors L1, L2 > 0
    assert set(dead.minors) == {sp.cos(phi1), sp.cos(phi2), sp.sin(phi1 - phi2)}
    (warning,) = [w for w in _warnings(comp) if "singular" in w]
    assert "dead points of the mechanism" in warning
    assert "slider_y_var, slider_x_var" in warning
    assert "sin(phi1 - phi2), cos(phi1) and cos(phi2) all vanish" in warning
    assert "characters" not in warning and len(warning) < 400


def test_an_indefinite_mass_matrix_keeps_the_determinant(tmp_path):
    """With inertias no body has ((J1 + M2 L1^2) J2 < (L1 L2 M2 / 2)^2), A can be
    singular away from the dead points: the warning stays the determinant's."""
    text = SLIDER.read_text(encoding="utf-8").replace(
        "J2 > 0 = 0.0045339259", "J2 > 0 = 0.000001")
    spec = tmp_path / "slider_crank.socs"
    spec.write_text(text, encoding="utf-8")
    comp = run(str(spec), until="reduction")
    assert dead_points(comp.variational) is None
    (warning,) = [w for w in _warnings(comp) if "singular" in w]
    assert "dead points" not in warning and "an expression of" in warning


def test_a_minor_that_cannot_vanish_means_no_dead_point(tmp_path):
    """A particle in the plane held at a point by two constraints whose one minor is
    the constant -3: the rows never become dependent, so there is nothing to say."""
    spec = tmp_path / "bead.socs"
    spec.write_text('''system bead "a bead held at a point by two rows"
coordinates M:
    x
    y
parameters:
    m > 0 = 1
lagrangian:
    L = m*(x'^2 + y'^2)/2
kinematic:
    gx: x + y = 0
    gy: x - 2*y = 0
variational:
    vx: δx + δy = 0
    vy: δx - 2*δy = 0
''', encoding="utf-8")
    comp = run(str(spec), until="variational")
    assert len(comp.variational.multipliers) == 2        # a coupled group: multiplier form
    dead = dead_points(comp.variational)
    assert dead is not None and dead.minors == ()
