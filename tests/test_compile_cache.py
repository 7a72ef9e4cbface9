"""The compile cache (socs_compiler.compile_cache): a hit gives the same files and
messages as a compilation, and anything that could change them misses."""

from __future__ import annotations

import json
import os
import shutil
import stat

import numpy as np
import pytest

from conftest import SPECS_DIR
from socs_compiler.runtime import build, compile_cache
from socs_compiler import driver
from socs_compiler.codegen import templates as codegen_templates
from socs_compiler.runtime.errors import LoadError
from socs_compiler.runtime.api import load
from socs_compiler.cli import main


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A cache folder of the test's own, with the cache on; returns its compilations folder."""
    monkeypatch.setenv("SOCS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("SOCS_COMPILE_CACHE", "1")
    return tmp_path / "cache" / "compilations"


def copy_spec(tmp_path, name: str):
    dest = tmp_path / f"{name}.socs"
    shutil.copy(SPECS_DIR / f"{name}.socs", dest)
    return dest


def entries(cache):
    return sorted(p.name for p in cache.iterdir()) if cache.exists() else []


def test_a_hit_gives_the_files_and_metadata_of_a_compilation(cache, tmp_path, monkeypatch):
    path = copy_spec(tmp_path, "wagon_isolated")
    first = load(path)
    assert not first.from_cache and len(entries(cache)) == 1
    fresh = load(path, cache=False)
    with monkeypatch.context() as m:
        m.setattr(driver, "run", lambda *a, **k: pytest.fail("the pipeline ran on a hit"))
        again = load(path)
    assert again.from_cache
    assert again.generated == first.generated == fresh.generated
    assert again.meta == first.meta and again.name == "wagon_isolated"
    # the IRs are computed when asked for, by the pipeline
    assert again.compilation.reduction.jet.names == first.compilation.reduction.jet.names
    y = np.asarray(first.meta["initial_state"])
    assert np.array_equal(again.compile("numpy").rhs(0.0, y), first.compile("numpy").rhs(0.0, y))
    assert not [p for p in cache.iterdir() if p.name.startswith(".tmp-")]


def test_the_cache_off_neither_reads_nor_writes(cache, tmp_path, monkeypatch):
    path = copy_spec(tmp_path, "wagon_isolated")
    load(path, cache=False)
    assert entries(cache) == []
    monkeypatch.setenv("SOCS_COMPILE_CACHE", "0")
    load(path)
    assert entries(cache) == []
    assert not compile_cache.enabled(None) and compile_cache.enabled(True)
    monkeypatch.setenv("SOCS_COMPILE_CACHE", "off")
    assert not compile_cache.enabled(None)
    monkeypatch.delenv("SOCS_COMPILE_CACHE")
    assert compile_cache.enabled(None)          # on by default


def test_text_path_and_sizes_are_in_the_key(cache, tmp_path):
    # the text and the path on the quickest spec to compile, the sizes on the chain
    path = copy_spec(tmp_path, "wagon_isolated")
    load(path)
    load(path)
    assert len(entries(cache)) == 1
    path.write_text(path.read_text(encoding="utf-8") + "# a comment\n", encoding="utf-8")
    assert not load(path).from_cache               # the text
    other = tmp_path / "copy.socs"
    shutil.copy(path, other)
    spec = load(other)
    assert not spec.from_cache                     # the path (it is in NAME.json and the messages)
    assert spec.meta["provenance"]["spec_file"].endswith("copy.socs")
    chain = copy_spec(tmp_path, "piston_chain")
    two = load(chain, sizes={"N": 2})
    assert not two.from_cache and two.meta["sizes"]["ny"] == 8
    assert load(chain, sizes={"N": 2}).from_cache
    assert not load(chain, sizes={"N": 3}).from_cache and len(entries(cache)) == 5


def test_the_compiler_itself_is_in_the_key(cache, tmp_path, monkeypatch):
    """A change of any template (or .py file) of the compiler changes the fingerprint."""
    before = compile_cache.fingerprint.__wrapped__()
    assert before == compile_cache.fingerprint()
    real_template_dir = codegen_templates.template_dir
    templates = tmp_path / "templates"
    shutil.copytree(codegen_templates.template_dir(), templates)
    monkeypatch.setattr(codegen_templates, "template_dir", lambda: templates)
    assert compile_cache.fingerprint.__wrapped__() == before
    model_c = templates / "model.c.j2"
    model_c.write_text(model_c.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    assert compile_cache.fingerprint.__wrapped__() != before
    monkeypatch.setattr(codegen_templates, "template_dir", real_template_dir)
    assert compile_cache.fingerprint.__wrapped__() == before
    with monkeypatch.context() as m:
        real_version = compile_cache._version                # the libraries' versions too
        m.setattr(compile_cache, "_version",
                  lambda name: "0.0-another" if name == "scipy" else real_version(name))
        assert compile_cache.fingerprint.__wrapped__() != before
    # and a different fingerprint misses
    path = copy_spec(tmp_path, "wagon_isolated")
    load(path)
    monkeypatch.setattr(compile_cache, "fingerprint", lambda: "another compiler")
    assert not load(path).from_cache
    assert len(entries(cache)) == 2


def test_warnings_come_back_on_a_hit_with_their_source_lines(cache, tmp_path):
    path = copy_spec(tmp_path, "pendulum_cartesian")
    first = load(path)
    assert any(d.severity == "warning" for d in first.diagnostics)
    again = load(path)
    assert again.from_cache
    assert [d.render() for d in again.diagnostics] == [d.render() for d in first.diagnostics]
    assert "^" in "\n".join(d.render() for d in again.diagnostics)


def test_specs_with_errors_are_not_kept(cache, tmp_path):
    path = copy_spec(tmp_path, "wagon_bath_no_fourier")
    with pytest.raises(LoadError) as first:
        load(path)
    assert entries(cache) == []
    with pytest.raises(LoadError) as again:
        load(path)
    assert str(again.value) == str(first.value)
    missing = tmp_path / "missing.socs"
    with pytest.raises(LoadError, match="no such file"):
        load(missing)
    assert entries(cache) == []


def test_a_damaged_entry_is_compiled_again_and_replaced(cache, tmp_path):
    path = copy_spec(tmp_path, "wagon_isolated")
    good = load(path).generated
    (entry,) = cache.iterdir()
    c_file = entry / "wagon_isolated.c"
    c_file.write_text("int broken;\n", encoding="utf-8")
    again = load(path)
    assert not again.from_cache and again.generated == good
    assert load(path).from_cache and c_file.read_text(encoding="utf-8") == good.text("wagon_isolated.c")
    (entry / compile_cache.MANIFEST).write_text("{not json", encoding="utf-8")
    assert not load(path).from_cache
    manifest = json.loads((entry / compile_cache.MANIFEST).read_text(encoding="utf-8"))
    assert manifest["format"] == compile_cache.FORMAT and manifest["name"] == "wagon_isolated"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="needs a folder this user cannot write")
def test_a_cache_that_cannot_be_written_is_skipped(cache, tmp_path):
    cache.mkdir(parents=True)
    cache.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        path = copy_spec(tmp_path, "wagon_isolated")
        assert not load(path).from_cache
        assert entries(cache) == []
    finally:
        cache.chmod(stat.S_IRWXU)


def test_a_cache_that_cannot_be_written_is_skipped_as_root_too(cache, tmp_path, monkeypatch):
    """The same, by making the cache folder a file (root can write any folder)."""
    cache.parent.mkdir(parents=True)
    cache.write_text("not a folder", encoding="utf-8")
    path = copy_spec(tmp_path, "wagon_isolated")
    spec = load(path)
    assert not spec.from_cache and spec.name == "wagon_isolated"
    assert cache.read_text(encoding="utf-8") == "not a folder"


def test_socs_compile_uses_the_cache_and_no_cache_bypasses_it(cache, tmp_path, monkeypatch, capsys):
    path = copy_spec(tmp_path, "pendulum_cartesian")
    assert main(["compile", str(path), "-o", str(tmp_path / "a")]) == 0
    first_err = capsys.readouterr().err
    calls = []
    real_run = driver.run

    def counting(*args, **kwargs):
        calls.append(args)
        return real_run(*args, **kwargs)
    monkeypatch.setattr(driver, "run", counting)
    assert main(["compile", str(path), "-o", str(tmp_path / "b")]) == 0
    assert calls == [] and capsys.readouterr().err == first_err     # the warning again
    assert main(["compile", "--no-cache", str(path), "-o", str(tmp_path / "c")]) == 0
    assert len(calls) == 1
    for name in ("pendulum_cartesian.c", "pendulum_cartesian.json"):
        a = (tmp_path / "a" / "pendulum_cartesian" / name).read_bytes()
        assert a == (tmp_path / "b" / "pendulum_cartesian" / name).read_bytes()
        assert a == (tmp_path / "c" / "pendulum_cartesian" / name).read_bytes()


def test_socs_simulate_no_cache(cache, tmp_path, monkeypatch, capsys):
    path = copy_spec(tmp_path, "wagon_isolated")
    assert main(["simulate", str(path), "--t-end", "1", "--backend", "numpy", "--no-cache"]) == 0
    assert entries(cache) == []
    assert main(["simulate", str(path), "--t-end", "1", "--backend", "numpy"]) == 0
    assert len(entries(cache)) == 1
    capsys.readouterr()
    monkeypatch.setattr(driver, "run", lambda *a, **k: pytest.fail("the pipeline ran on a hit"))
    assert main(["simulate", str(path), "--t-end", "1", "--backend", "numpy"]) == 0
    assert "wagon_isolated" in capsys.readouterr().out


def test_an_entry_written_meanwhile_by_another_process_is_kept(cache, tmp_path, monkeypatch):
    path = copy_spec(tmp_path, "wagon_isolated")
    load(path)
    (entry,) = cache.iterdir()
    mtime = (entry / compile_cache.MANIFEST).stat().st_mtime_ns
    # a second writer that missed before the first one renamed its entry into place:
    # its lookup finds nothing, its check before the rename finds the entry
    real, calls = compile_cache._lookup, []

    def late(*args):
        calls.append(args)
        return None if len(calls) == 1 else real(*args)
    with monkeypatch.context() as m:
        m.setattr(compile_cache, "_lookup", late)
        assert not load(path).from_cache
    assert len(calls) == 2
    assert (entry / compile_cache.MANIFEST).stat().st_mtime_ns == mtime
    assert not [p for p in cache.iterdir() if p.name.startswith(".tmp-")]
    assert load(path).from_cache


def test_folders_of_killed_writers_are_removed(cache, tmp_path):
    cache.mkdir(parents=True)
    old, fresh = cache / ".tmp-old", cache / ".tmp-fresh"
    for d in (old, fresh):
        d.mkdir()
        (d / "x.c").write_text("half", encoding="utf-8")
    os.utime(old, (0, 0))
    load(copy_spec(tmp_path, "wagon_isolated"))
    assert not old.exists() and fresh.exists()      # fresh: perhaps a live writer's


def test_cache_root_is_shared_with_the_shared_libraries(cache):
    assert compile_cache.folder() == build.cache_root() / "compilations"
