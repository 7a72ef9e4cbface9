"""The outputs do not depend on Python's hash seed: a fresh interpreter with a seed other
than this one (tests/another_seed.py, one process for the three, issue 22) writes

- the paper page, docs/paper-reproduction.md, as committed (this process does not
  build it: the page is checked here only), with no transcription of the paper
  failing its recorded result;
- the goldens, generated/, as committed (test_codegen.test_goldens_are_up_to_date
  builds them with this process's seed);
- the C with cell loops of a chain of five cells, as this process generates it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, golden_differences

sys.path.insert(0, str(REPO / "benchmarks"))
import chain  # noqa: E402
from socs_compiler.driver import run  # noqa: E402

# one worker runs the module: its fixture is the whole cost
pytestmark = [pytest.mark.slow(seconds=60), pytest.mark.xdist_group("hash_seed")]


@pytest.fixture(scope="module")
def another_seed(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("another_seed")
    seed = "4243" if os.environ.get("PYTHONHASHSEED") == "4242" else "4242"
    proc = subprocess.run([sys.executable, str(REPO / "tests" / "another_seed.py"), str(out)],
                          cwd=REPO, env=dict(os.environ, PYTHONHASHSEED=seed),
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_the_paper_page_is_up_to_date(another_seed):
    page = (another_seed / "paper-reproduction.md").read_text(encoding="utf-8")
    assert page == (REPO / "docs" / "paper-reproduction.md").read_text(encoding="utf-8"), \
        "docs/paper-reproduction.md is out of date: run `python tools/paper_reproduction.py`"
    surprises = (another_seed / "surprises.txt").read_text(encoding="utf-8")
    assert not surprises, "a transcription of the paper no longer gives its recorded result:\n" + surprises


def test_the_goldens_are_the_committed_files(another_seed):
    problems = golden_differences(another_seed / "generated")
    assert not problems, ("under another hash seed the generated code differs from generated/: "
                          + ", ".join(problems))


def test_the_rolled_chain_is_this_process_code(another_seed, tmp_path):
    c = (another_seed / "chain_5" / "chain_5.c").read_text(encoding="utf-8")
    assert "for (int c_ = 0;" in c
    spec = tmp_path / "chain_5.socs"
    spec.write_text(chain.chain_spec(5), encoding="utf-8")
    assert c == run(str(spec), until="emit").generated.text("chain_5.c")
