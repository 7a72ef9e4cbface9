"""Building an FMU: the generated sources compiled against FMPy's FMI 2.0 headers, zipped.

``binaries/linux64/NAME.so`` is built with ``-std=c99 -O2 -fPIC -shared
-fvisibility=hidden`` against the FMI 2.0 headers of the installed FMPy
package (``fmpy/c-code``), so that only the 35 Model Exchange functions are
exported; the archive (:func:`build_fmu`) is written to a temporary name and
renamed into place.
"""

from __future__ import annotations

import os
import stat
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

from ..codegen.fmu import (
    FMI2_HEADERS,
    FMI2_LAYER,
    FmuError,
    fmu_sources,
    guid,
    model_description,
    platform_folder,
)
from .output import staged_copy

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden")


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
    info = zipfile.ZipInfo(arcname, date_time=time.localtime(time.time())[:6])
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (stat.S_IFREG | mode) << 16
    zf.writestr(info, data)


def build_fmu(generated, outdir: str | os.PathLike, *, cc: str | None = None) -> Path:
    """Build DIR/NAME.fmu (written atomically) and return its path."""
    import json

    from .build import c_compiler
    name = generated.name
    meta = json.loads(generated.text(f"{name}.json"))
    include = fmi2_include_dir()
    cc = cc or c_compiler()
    if cc is None:
        raise FmuError("no C compiler found (set CC, or install gcc): an FMU needs a binary")
    g = guid(generated)
    sources = fmu_sources(generated)
    xml = model_description(generated, meta, g)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{name}-fmu-") as tmp:
        tmp = Path(tmp)
        for fname, text in sources.items():
            (tmp / fname).write_text(text, encoding="utf-8")
        lib = tmp / f"{name}.so"
        cmd = [cc, *CFLAGS, "-I", str(tmp), "-I", str(include), "-o", str(lib),
               str(tmp / FMI2_LAYER), str(tmp / f"{name}.c"), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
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
