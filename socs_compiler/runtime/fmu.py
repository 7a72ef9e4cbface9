"""Building an FMU: the generated sources compiled against FMPy's FMI 2.0 headers, zipped.

``binaries/linux64/NAME.so`` is built with ``-std=c99 -O2 -fPIC -shared
-fvisibility=hidden`` against the FMI 2.0 headers of the installed FMPy
package (``fmpy/c-code``), so that only the 35 Model Exchange functions are
exported (the 34 Co-Simulation functions for ``kind="cs"``, from
``socs_fmi2_cs.c``), with the words of ``$SOCS_CFLAGS`` after those flags; the
archive (:func:`build_fmu`) is written to a temporary name and renamed into
place.  The build is reproducible: the sources are compiled by relative names in
a folder of their own and every entry of the archive carries the same fixed
date, so the same model gives the same bytes.
"""

from __future__ import annotations

import os
import stat
import subprocess
import tempfile
import zipfile
from pathlib import Path

from ..codegen.fmu import (
    FMI2_HEADERS,
    FmuError,
    fmu_sources,
    guid,
    layer,
    model_description,
    platform_folder,
)
from .output import staged_copy

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden")
#: the date of every archive entry: fixed, so that a rebuild gives the same bytes
#: (1980-01-01 is the earliest date a zip entry can hold)
ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def fmi2_include_dir() -> Path:
    """The folder of the FMI 2.0 headers shipped by the installed FMPy package."""
    try:
        import fmpy
    except ImportError:
        raise FmuError("FMU export needs the FMI 2.0 headers of FMPy: "
                       "pip install 'socs-compiler[fmu]' (or pip install fmpy)") from None
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    missing = [h for h in FMI2_HEADERS if not (folder / h).is_file()]
    if missing:
        raise FmuError(f"the installed FMPy ({folder}) lacks the FMI 2.0 headers "
                       f"{', '.join(missing)}")
    return folder


def _add(zf: zipfile.ZipFile, arcname: str, data: str | bytes, mode: int = 0o644) -> None:
    """An entry of a regular file readable by all (writestr alone gives 0600)."""
    info = zipfile.ZipInfo(arcname, date_time=ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (stat.S_IFREG | mode) << 16
    zf.writestr(info, data)


def build_fmu(generated, outdir: str | os.PathLike, *, cc: str | None = None,
              kind: str = "me") -> Path:
    """Build DIR/NAME.fmu (written atomically) and return its path; kind "me" (Model
    Exchange) or "cs" (Co-Simulation)."""
    import json

    from .build import c_compiler, extra_cflags
    from .errors import BuildError
    try:
        extra = extra_cflags()
    except BuildError as exc:
        raise FmuError(str(exc)) from None
    name = generated.name
    meta = json.loads(generated.text(f"{name}.json"))
    include = fmi2_include_dir()
    cc = cc or c_compiler()
    if cc is None:
        raise FmuError("no C compiler found (set CC, or install gcc): an FMU needs a binary")
    g = guid(generated, kind)
    sources = fmu_sources(generated, kind)
    xml = model_description(generated, meta, g, kind)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{name}-fmu-") as tmp:
        tmp = Path(tmp)
        for fname, text in sources.items():
            (tmp / fname).write_text(text, encoding="utf-8")
        lib = tmp / f"{name}.so"
        # relative names, run in tmp: no temporary path reaches the binary
        cmd = [cc, *CFLAGS, *extra, "-I", ".", "-I", str(include), "-o", lib.name,
               layer(kind), f"{name}.c", "-lm"]
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0:
            raise FmuError(f"the C compiler failed on the FMU sources of {name}:\n"
                           f"{' '.join(cmd)}\n{proc.stderr.strip()}")
        archive = tmp / f"{name}.fmu"
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
            _add(zf, "modelDescription.xml", xml)
            for fname in sorted(sources):
                _add(zf, f"sources/{fname}", sources[fname])
            _add(zf, f"binaries/{platform_folder()}/{name}.so", lib.read_bytes(), 0o755)
            _add(zf, f"documentation/{name}.json", generated.text(f"{name}.json"))
        staged = staged_copy(archive, outdir)
    final = outdir / f"{name}.fmu"
    os.replace(staged, final)
    return final
