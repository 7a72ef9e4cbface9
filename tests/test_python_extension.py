"""The C backend's call path: the generated CPython extension against ctypes.

Both call the same compiled NAME.c, so every result must be the same bits,
every status the same, every error the same exception with the same message;
the extension falls back to ctypes (with one warning) when it cannot be built,
and its cache follows the generated code.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import warnings

import numpy as np
import pytest

import socs_compiler
from socs_compiler.runtime import build
from socs_compiler.runtime.errors import BuildError, ExtensionWarning, ModelError
from socs_compiler.runtime.build import c_compiler

from conftest import SPECS_DIR

pytestmark = [pytest.mark.skipif(c_compiler() is None, reason="no C compiler"),
              pytest.mark.usefixtures("shared_compile_cache")]

SPECS = ["piston_dissipative", "pendulum_cartesian", "knife_edge", "wagon_bath",
         "heat_conduction_two_bodies"]




_SPECS: dict[str, socs_compiler.runtime.api.Spec] = {}


def spec(name):
    if name not in _SPECS:
        _SPECS[name] = socs_compiler.load(SPECS_DIR / f"{name}.socs")
    return _SPECS[name]


def pair(name):
    s = spec(name)
    ext, cty = s.compile("c", extension=True), s.compile("c", extension=False)
    assert ext.extension is not None and cty.extension is None
    return ext, cty


def same_bits(a, b, what=""):
    """Equal shapes and equal bits (NaN payloads included); tuples element by element."""
    if isinstance(a, tuple) or isinstance(b, tuple):
        assert isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b), what
        for u, v in zip(a, b):
            same_bits(u, v, what)
        return
    if isinstance(a, (int, np.integer)) and not isinstance(a, np.ndarray):
        assert type(a) is type(b) and a == b, what
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, (what, a.shape, b.shape, a.dtype, b.dtype)
    assert a.tobytes() == b.tobytes(), what


def arguments(m, rng, scale=0.01):
    y = m.initial_state * (1 + scale * rng.standard_normal(m.ny)) + scale
    yd = m.rhs(0.1, y)
    q, qd = m.coordinates(0.1, y)
    qdd = scale * rng.standard_normal(m.nq)
    return {"rhs": (y,), "jac": (y,), "jac_sparse": (y,), "coordinates": (y,),
            "invariants": (y,), "outputs": (y,), "residual": (y, yd), "residual_jac": (y, yd),
            "socs_residual": (q, qd, qdd), "socs_residual_jac": (q, qd, qdd)}


# --------------------------------------------------------------------------
# the same results, bit for bit
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", SPECS)
def test_every_function_gives_the_same_bits(name):
    ext, cty = pair(name)
    rng = np.random.default_rng(1)
    p = ext.parameter_defaults * (1 + 0.01 * rng.standard_normal(ext.np))
    for fn, args in arguments(cty, rng).items():
        for kw in ({}, {"with_status": True}):
            same_bits(getattr(ext, fn)(0.1, *args, **kw), getattr(cty, fn)(0.1, *args, **kw),
                      f"{name}.{fn} {kw}")
            same_bits(getattr(ext, fn)(0.1, *args, p, **kw), getattr(cty, fn)(0.1, *args, p, **kw),
                      f"{name}.{fn} p {kw}")
        # the raw extension function is what the model calls
        same_bits(getattr(ext.extension, fn)(0.1, *args, p), getattr(cty, fn)(0.1, *args, p), fn)
    for given in (dict(ext.initial_values), {}):
        if not given and ext.ninv == 0:
            continue
        same_bits(ext.init(given, with_status=True), cty.init(given, with_status=True),
                  f"{name}.init {given}")


@pytest.mark.parametrize("name", ["piston_dissipative", "pendulum_cartesian"])
def test_batches_give_the_same_bits(name):
    ext, cty = pair(name)
    rng = np.random.default_rng(2)
    n = 5
    Y = ext.initial_state[:, None] * (1 + 0.01 * rng.standard_normal((ext.ny, n)))
    Y[0, 3] = -1.0                                      # one column outside the domain, maybe
    P = ext.parameter_defaults[:, None] * np.ones((1, n))
    T = np.linspace(0, 1, n)
    for fn in ("rhs", "jac", "jac_sparse", "coordinates", "outputs", "invariants"):
        for t, p in ((0.1, None), (T, None), (0.1, P), (T, ext.parameter_defaults)):
            same_bits(getattr(ext, fn)(t, Y, p, with_status=True),
                      getattr(cty, fn)(t, Y, p, with_status=True), f"{name}.{fn} batch")
    yd = np.stack([ext.rhs(0.0, Y[:, k], with_status=True)[0] for k in range(n)], axis=1)
    same_bits(ext.residual(0.0, Y, yd, with_status=True),
              cty.residual(0.0, Y, yd, with_status=True), "residual batch")
    same_bits(ext.residual(0.0, Y, yd[:, 0], with_status=True),       # a 1-D yd is shared
              cty.residual(0.0, Y, yd[:, 0], with_status=True), "residual batch, shared yd")
    Yok = np.delete(Y, 3, axis=1)
    same_bits(ext.rhs(0.0, Yok), cty.rhs(0.0, Yok), "batch")


def test_other_inputs_are_converted_as_ctypes_does():
    ext, cty = pair("piston_dissipative")
    y = ext.initial_state
    wide = np.zeros((ext.ny, 2))
    wide[:, 0] = y
    cases = [list(y), tuple(y), y.astype(np.float32), np.asfortranarray(y), wide[:, 0],
             y.astype(">f8"), np.array(y, dtype=object), y.astype(np.int64) + 1,
             [str(v) for v in y]]
    for t in (0.1, 0, np.float64(0.1), np.float32(0.1), np.array(0.1), True):
        for yy in cases:
            same_bits(ext.rhs(t, yy), cty.rhs(t, yy), f"{t!r} {yy!r}")
            same_bits(ext.jac(t, yy, list(ext.parameter_defaults)),
                      cty.jac(t, yy, list(ext.parameter_defaults)), f"{t!r} {yy!r}")
    same_bits(ext.rhs(t=0.1, y=y, p=None), cty.rhs(0.1, y))         # keywords
    same_bits(ext.rhs(0.1, p=ext.parameter_defaults, y=y), cty.rhs(0.1, y))


# --------------------------------------------------------------------------
# the same statuses and errors
# --------------------------------------------------------------------------
def error_of(f, *args, **kw):
    try:
        f(*args, **kw)
    except Exception as exc:                         # noqa: BLE001 - compared below
        return type(exc), str(exc)
    return None


@pytest.mark.parametrize("name", ["piston_dissipative", "pendulum_cartesian"])
def test_statuses_and_errors_are_the_same(name):
    ext, cty = pair(name)
    y = ext.initial_state
    bad = y.copy()
    bad[0] = -1.0 if name == "piston_dissipative" else np.nan
    p_bad = ext.parameter_defaults.copy()
    p_bad[0] = -1.0
    calls = [("rhs", (0.0, bad)), ("jac", (0.0, bad)), ("outputs", (0.0, bad)),
             ("coordinates", (0.0, bad)), ("jac_sparse", (0.0, bad)),
             ("rhs", (0.0, y, p_bad)), ("residual", (0.0, bad, y)),
             ("rhs", (0.0, [1.0, 2.0])), ("rhs", (0.0, y, [1.0])), ("rhs", (0.0, y[None, :])),
             ("rhs", (0.0, np.zeros((ext.ny, 2, 2)))), ("rhs", ("zero", y)),
             ("rhs", (0.0, ["a"] * ext.ny)), ("rhs", (0.0, [1j] * ext.ny)),
             ("socs_residual", (0.0, y, y, y))]
    for fn, args in calls:
        a, b = error_of(getattr(ext, fn), *args), error_of(getattr(cty, fn), *args)
        assert a == b, (fn, args, a, b)
        if a is None:
            same_bits(getattr(ext, fn)(*args), getattr(cty, fn)(*args))
        if a is None or a[0] is ModelError:
            same_bits(getattr(ext, fn)(*args, with_status=True),
                      getattr(cty, fn)(*args, with_status=True), fn)
    f, status = ext.rhs(0.0, bad, with_status=True)
    assert status != 0 and np.all(np.isnan(f))
    with pytest.raises(ModelError) as exc:
        ext.rhs(0.0, bad)
    assert exc.value.function == "rhs" and exc.value.status == status
    with pytest.raises(ModelError, match="ERR_PARAMETER_DOMAIN"):
        ext.extension.rhs(0.0, y, p_bad)


def test_bad_calls_are_type_errors():
    ext, _ = pair("piston_dissipative")
    y = ext.initial_state
    for args, kw in (((0.0,), {}), ((0.0, y, None, True), {}), ((0.0, y), {"q": y}),
                     ((0.0, y), {"y": y}), ((), {"y": y})):
        with pytest.raises(TypeError):
            ext.rhs(*args, **kw)
    assert str(inspect.signature(ext.rhs)) == "(t, y, p=None, *, with_status=False)"
    assert str(inspect.signature(ext.socs_residual)) == \
        "(t, q, qd, qdd, p=None, *, with_status=False)"


def test_simulations_agree():
    ext, cty = pair("wagon_bath")
    a, b = ext.simulate(5, points=11), cty.simulate(5, points=11)
    same_bits(a.y, b.y)
    same_bits(a.out, b.out)
    assert a.summary_text().split("\n", 1)[1] == b.summary_text().split("\n", 1)[1]


# --------------------------------------------------------------------------
# the fallback to ctypes
# --------------------------------------------------------------------------
def fresh(name="wagon_isolated"):
    return socs_compiler.load(SPECS_DIR / f"{name}.socs")


def test_fallback_by_keyword_and_environment(monkeypatch):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # asking for ctypes warns of nothing
        assert fresh().compile("c", extension=False).extension is None
        monkeypatch.setenv("SOCS_EXTENSION", "0")
        m = fresh().compile("c")
        assert m.extension is None and m.backend == "c"
        monkeypatch.setenv("SOCS_EXTENSION", "1")
        assert fresh().compile("c").extension is not None
        monkeypatch.delenv("SOCS_EXTENSION")
        assert fresh().compile("c").extension is not None


def test_missing_headers_fall_back_with_one_warning(monkeypatch, tmp_path):
    monkeypatch.setattr(build.sysconfig, "get_paths", lambda: {"include": str(tmp_path)})
    with pytest.warns(ExtensionWarning, match="Python.h") as record:
        m = fresh().compile("c")
    assert len(record) == 1 and "ctypes" in str(record[0].message)
    assert m.extension is None and m.library.is_file()
    monkeypatch.undo()
    np.testing.assert_array_equal(m.rhs(0.0, m.initial_state),
                                  fresh().compile("c", extension=True).rhs(0.0, m.initial_state))


def test_build_failure_falls_back_with_one_warning(monkeypatch):
    real = build.extension_source

    def broken(generated, meta):
        module, text = real(generated, meta)
        return module, text + "\nthis is not C;\n"
    monkeypatch.setattr(build, "extension_source", broken)
    with pytest.warns(ExtensionWarning, match="compiler failed") as record:
        m = fresh().compile("c")
    assert len(record) == 1
    assert m.extension is None and m.rhs(0.0, m.initial_state).shape == (m.ny,)


def test_no_compiler_is_still_an_error(monkeypatch, tmp_path):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))        # no gcc, no cc
    with pytest.raises(BuildError, match="no C compiler"):
        fresh().compile("c")


# --------------------------------------------------------------------------
# the cache
# --------------------------------------------------------------------------
def test_cache_follows_the_generated_code(cache_dir):
    s = spec("wagon_isolated")
    path, module = build.build_python_extension(s.generated, s.meta)
    assert cache_dir in path.parents and path.name.startswith(module)
    mtime = path.stat().st_mtime_ns
    assert build.build_python_extension(s.generated, s.meta)[0] == path     # not rebuilt
    # a change of the generated C: a new module, the old one untouched
    name = s.name
    files = tuple((f, t + "\n/* changed */\n" if f == f"{name}.c" else t)
                  for f, t in s.generated.files)
    changed = dataclasses.replace(s.generated, files=files)
    other, _ = build.build_python_extension(changed, s.meta)
    assert other != path and other.is_file() and path.stat().st_mtime_ns == mtime
    # a change of the equations: both modules live in one process, each with its own code
    text = (SPECS_DIR / "wagon_isolated.socs").read_text().replace(
        "friction_work:       mu*x'*δx", "friction_work:       2*mu*x'*δx")
    m2 = socs_compiler.load(text).compile("c")
    m1 = s.compile("c")
    assert m2.library != m1.library and m2.extension is not m1.extension
    y = m1.initial_state
    f1, f2 = m1.rhs(0.0, y), m2.rhs(0.0, y)
    k = m1.state_names.index("x'")
    np.testing.assert_allclose(f2[k], 2 * f1[k], rtol=1e-14)
    # the wrapper's text (template, Python and numpy versions) is in the key
    module, wrapper = build.extension_source(s.generated, s.meta)
    assert np.__version__ in wrapper and f"PyInit_{module}" in wrapper


@pytest.mark.parametrize("name", ["piston_two_gases", "pendulum_cartesian", "heat_conduction_two_bodies"])
def test_the_default_flags_give_the_bits_of_the_suites_flags(name, monkeypatch):
    """The suite builds with SOCS_CFLAGS=-O0 (conftest); the default flags (-O2) build
    another library, whose every result is the same bits (no -ffast-math: IEEE
    arithmetic does not depend on the optimisation), so the suite's numbers are those
    of the shipped build. Logarithms, square roots, powers and Newton's iterations."""
    assert os.environ.get("SOCS_CFLAGS") == "-O0"
    suite = spec(name).compile("c", extension=False)
    monkeypatch.delenv("SOCS_CFLAGS")
    shipped = fresh(name).compile("c", extension=False)
    assert shipped.library != suite.library
    rng = np.random.default_rng(3)
    p = suite.parameter_defaults * (1 + 0.01 * rng.standard_normal(suite.np))
    for fn, args in arguments(suite, rng).items():
        same_bits(getattr(shipped, fn)(0.1, *args, p, with_status=True),
                  getattr(suite, fn)(0.1, *args, p, with_status=True), f"{name}.{fn}")
    given = dict(suite.initial_values)
    same_bits(shipped.init(given, with_status=True), suite.init(given, with_status=True), "init")


def test_socs_cflags_is_in_the_key_and_checked(monkeypatch, cache_dir):
    s = spec("wagon_isolated")
    monkeypatch.setenv("SOCS_CFLAGS", "-O0")
    lib = build.build_shared_library(s.generated)
    monkeypatch.setenv("SOCS_CFLAGS", "-O0 -DSOCS_TEST_FLAG='1'")
    assert build.extra_cflags() == ("-O0", "-DSOCS_TEST_FLAG=1")
    other = build.build_shared_library(s.generated)
    assert other != lib and cache_dir in other.parents
    # a compiled model is kept per value of the variable, in the process too
    model = fresh().compile("c", extension=False)
    assert model.library == other
    monkeypatch.setenv("SOCS_CFLAGS", "-O0")
    assert model.spec.compile("c", extension=False).library == lib
    monkeypatch.setenv("SOCS_CFLAGS", "-O0 '-DX=1")             # an unclosed quote
    with pytest.raises(BuildError, match="SOCS_CFLAGS=.* is not a list of compiler flags"):
        build.build_shared_library(s.generated)
    monkeypatch.setenv("SOCS_CFLAGS", "-fno-such-flag-socs")    # the compiler says what is wrong
    with pytest.raises(BuildError, match="no-such-flag-socs"):
        build.build_shared_library(s.generated)


def test_each_compile_configures_its_own_module():
    a = fresh().compile("c")
    text = (SPECS_DIR / "wagon_isolated.socs").read_text().replace("mu > 0 = 0.5", "mu > 0 = 0.25")
    b = socs_compiler.load(text).compile("c")
    c = fresh().compile("c")
    assert a.extension is not c.extension and a.library == c.library
    y = a.initial_state
    np.testing.assert_array_equal(a.rhs(0.0, y), c.rhs(0.0, y))
    assert not np.array_equal(a.rhs(0.0, y), b.rhs(0.0, y))      # the defaults differ
    np.testing.assert_array_equal(b.rhs(0.0, y, a.parameter_defaults), a.rhs(0.0, y))


def test_metadata_without_the_newer_functions():
    """Without init_work and jac_sparse in NAME.json (older models) the wrapper calls
    NAME_init and wraps no jac_sparse; the results are those of init_work's."""
    s = spec("piston_dissipative")
    meta = dict(s.meta, functions=[f for f in s.meta["functions"]
                                   if f not in ("init_work", "jac_sparse")])
    module, text = build.extension_source(s.generated, meta)
    assert f"{s.name}_init_work(" not in text and f"{s.name}_init(" in text
    path, module = build.build_python_extension(s.generated, meta)
    old = build.import_extension(path, module)
    assert not hasattr(old, "jac_sparse")
    m = s.compile("c")
    target = np.full(2 * m.nq, np.nan)
    for k, v in m.initial_values.items():
        target[(m.coordinate_names + m.velocity_names).index(k)] = v
    mask = (~np.isnan(target)).astype(np.intc)
    args = (0.0, np.where(mask, target, 0.0), mask, m.parameter_defaults, m.initial_state * 1.1)
    same_bits(old.init(*args), m.extension.init(*args))
