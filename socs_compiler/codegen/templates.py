"""Where the Jinja2 templates of the generated files are (``templates/``).

A module of its own, without the code generators: the compile cache hashes the
templates into its key, and a cache hit must not import the compiler.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path


def template_dir() -> Path:
    """templates/ of the installed package, or of the source tree (editable installs)."""
    try:
        res = importlib.resources.files("socs_compiler") / "templates"
        if res.is_dir():
            return Path(str(res))
    except (ModuleNotFoundError, TypeError):       # pragma: no cover
        pass
    return Path(__file__).resolve().parents[2] / "templates"
